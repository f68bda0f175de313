#!/usr/bin/env bash
# Install everything foamsim needs on Debian 12 or 13, as root: Debian's scientific stack
# (dolfinx, gmsh, meshio, numpy, scipy, matplotlib, pytest) and a venv on /usr/bin/python3
# (the only interpreter that sees dolfinx) with pyvista, vtk, dask.distributed and
# scikit-sparse from PyPI, pinned to Debian's numpy/scipy (numpy 2 breaks Debian's
# petsc4py/dolfinx).
# Idempotent: each step is skipped when its result is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

# libopenblas0-serial: Debian's optimised BLAS/LAPACK in place of the reference BLAS, through
# the alternatives system (numpy, scipy, CHOLMOD, PETSc/MUMPS all use it); single-threaded, so
# the FEM sweep's parallel processes and MPI ranks do not oversubscribe the cores. Measured:
# 10k-module cold spring solve 3.0-3.6 s -> 2.1-2.2 s, hex7 FEM 7.1 s -> 6.2 s.
APT_PKGS=(python3-dolfinx python3-gmsh python3-meshio python3-scipy python3-pytest
          python3-venv python3-dev python3-matplotlib libsuitesparse-dev gcc
          libegl1 libegl-mesa0 libgl1-mesa-dri libopenblas0-serial)

missing=()
for p in "${APT_PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: apt-get install ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q --no-install-recommends "${missing[@]}"
else
  echo "setup: apt packages present"
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv on /usr/bin/python3"
  /usr/bin/python3 -m venv --system-site-packages .venv
fi
/usr/bin/python3 -c "import numpy,scipy;print(f'numpy=={numpy.__version__}');print(f'scipy=={scipy.__version__}')" > .venv/constraints.txt

stamp=.venv/.foamsim-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ scripts/setup.sh -nt "$stamp" ]; then
  echo "setup: pip install pyvista vtk dask[distributed] scikit-sparse, and foamsim (editable)"
  .venv/bin/pip install -q --disable-pip-version-check -c .venv/constraints.txt pyvista vtk \
    "dask[distributed]>=2024.8"
  # CHOLMOD (scikit-sparse, built against Debian's SuiteSparse) makes the fast solver several
  # times faster on large sheets; without it the solver falls back to SuperLU. < 0.5: 0.5
  # replaced the analyze()/factor API the solver uses (it is what pip picks on Debian 13).
  if ! .venv/bin/pip install -q --disable-pip-version-check -c .venv/constraints.txt "scikit-sparse<0.5"; then
    echo "setup: WARNING: scikit-sparse failed to build; the fast solver will use SuperLU" >&2
  fi
  .venv/bin/pip install -q --disable-pip-version-check -c .venv/constraints.txt -e .
  .venv/bin/pip install -q --disable-pip-version-check "ruff==0.17.7"   # scripts/test.sh's lint, pinned
  .venv/bin/python -c "import numpy, scipy, pyvista, gmsh, meshio, matplotlib, dolfinx, distributed" \
    || { echo "setup: a required package does not import" >&2; exit 1; }
  touch "$stamp"
else
  echo "setup: venv up to date"
fi
# Which sparse Cholesky the fast spring solver will use (foamsim bench prints it too).
if .venv/bin/python -c "import sys, spring_model.solvers as s; sys.exit(not s.HAVE_CHOLMOD)"; then
  echo "setup: fast solver linear algebra: CHOLMOD (scikit-sparse)"
else
  echo "setup: WARNING: fast solver linear algebra: SuperLU fallback (CHOLMOD not usable)" >&2
fi
