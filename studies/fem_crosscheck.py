"""Cross-release check: the FEM answers on dolfinx 0.5.2 (Debian 12) and 0.9 (Debian 13).

Two parts:

- **shipped**: the same ``.msh`` files (``tests/fem_reference/data``, meshed once with gmsh
  4.8.4 on Debian 12) read by either release: hex7 at level 0.5 without and with the sleeve
  (sensor strains, hoop and contact forces, radii) and the virtual load cell on the single
  module (k(s) at three levels). The answers must agree to round-off (1e-6 relative; k to
  1e-4), since only the dolfinx/ufl/ffcx/PETSc stack differs.
- **fresh**: the same two hex7 cases meshed by this release's gmsh (4.8.4 on Debian 12,
  4.13.1 on Debian 13): different meshes, so the answers may differ by the discretisation
  error, bounded by the FEM's own estimate (``convergence.error_estimate``) on each side.

    python -m foamsim.crosscheck_fem --out FILE.json [--fresh] [--write-meshes DIR]

writes the record (with the versions that produced it) that the test compares with the
committed Debian 12 record ``tests/fem_reference/data/cross_release_debian12.json``.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

H = 1.5                 # [mm] mesh size of every case (the test suite's size)
LEVEL = 0.5
LOADCELL = {"levels": [0.25, 0.5, 0.75], "max_compression": 3.0, "n_steps": 3}
CASES = {"hex7": False, "hex7_sleeve": True}   # name -> sleeve
DATA = Path(__file__).resolve().parent.parent / "tests" / "fem_reference" / "data"
SENSOR_KEYS = ("membrane_strain", "surface_strain", "hoop_force", "contact_force",
               "squeeze_force")


def versions() -> dict:
    import dolfinx
    import gmsh
    import petsc4py
    import ufl
    return {"dolfinx": dolfinx.__version__, "ufl": ufl.__version__, "gmsh": gmsh.__version__,
            "petsc4py": petsc4py.__version__, "numpy": np.__version__,
            "debian": _debian_version()}


def _debian_version() -> str:
    try:
        return Path("/etc/debian_version").read_text().strip()
    except OSError:
        return "unknown"


def mesh_specs() -> dict:
    """name -> MeshSpec of every shipped mesh (hex7 cases and the load cell's single module)."""
    from meshes.geometry import spec_for_layout
    from spring_model.layout import parse_layout
    from spring_model.params import load_params
    r = load_params(None).module.r_min
    out = {n: spec_for_layout(parse_layout("hex7"), sleeve=sl, r_out=r, h=H)
           for n, sl in CASES.items()}
    out["single"] = spec_for_layout(parse_layout("single"), r_out=r, h=H)
    return out


def write_meshes(directory) -> list[Path]:
    """Mesh every case with this machine's gmsh into ``directory`` (name.msh)."""
    from meshes.builder import build_mesh
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    return [build_mesh(spec, cache=False, path=d / f"{name}.msh")
            for name, spec in mesh_specs().items()]


def _summary(rec: dict) -> dict:
    mods = rec["modules"]
    out = {k: [[s[k] for s in m["sensors"]] for m in mods] for k in SENSOR_KEYS}
    out["radius"] = [m["radius"] for m in mods]
    out["pressure"] = [m["pressure"] for m in mods]
    out["sleeve_contact_force"] = [m["sleeve_contact_force"] for m in mods]
    out["dofs"] = rec["dofs"]
    return out


def run(mesh_dir=None, *, fresh: bool = False, progress=None) -> dict:
    """Solve every case on the meshes in ``mesh_dir`` (default: the shipped ones) and, with
    ``fresh``, on meshes made by this machine's gmsh. Returns the record described above."""
    from fem_reference.loadcell import loadcell_fem
    from fem_reference.run import run_configuration
    from fem_reference.convergence import error_estimate
    say = progress or (lambda msg: None)
    mesh_dir = Path(mesh_dir) if mesh_dir is not None else DATA
    rec = {"h": H, "level": LEVEL, "versions": versions(), "shipped": {}, "seconds": {}}
    for name, sleeve in CASES.items():
        t0 = time.perf_counter()
        say(f"crosscheck: {name} on the shipped mesh")
        r, _ = run_configuration("hex7", np.full(7, LEVEL), sleeve=sleeve, h=H,
                                 mesh_file=mesh_dir / f"{name}.msh")
        rec["shipped"][name] = _summary(r)
        rec["seconds"][f"shipped_{name}"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    say("crosscheck: load cell on the shipped single-module mesh")
    lc = loadcell_fem(LOADCELL["levels"], h=H, max_compression=LOADCELL["max_compression"],
                      n_steps=LOADCELL["n_steps"], mesh_file=mesh_dir / "single.msh")
    rec["shipped"]["loadcell"] = {"levels": lc["levels"], "k_module": lc["k_module"],
                                  "k_membrane": lc["k_membrane"]}
    rec["seconds"]["shipped_loadcell"] = time.perf_counter() - t0
    if fresh:
        rec["fresh"] = {}
        for name, sleeve in CASES.items():
            t0 = time.perf_counter()
            say(f"crosscheck: {name} on a fresh mesh (gmsh {rec['versions']['gmsh']})")
            r, _ = run_configuration("hex7", np.full(7, LEVEL), sleeve=sleeve, h=H)
            rec["fresh"][name] = _summary(r)
            rec["seconds"][f"fresh_{name}"] = time.perf_counter() - t0
        rec["fresh_error_estimate"] = error_estimate(H)
    return rec


def relative_difference(a, b) -> float:
    """max |a - b| / max |b| over one quantity's array (0 when both are 0)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = np.abs(b).max()
    return float(np.abs(a - b).max() / scale) if scale > 0 else float(np.abs(a).max())
