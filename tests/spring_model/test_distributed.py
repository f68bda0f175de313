"""MPI-distributed spring solves (``spring_model.distributed``, ``mpirun -n N foamsim solve``):
the partition's rows against the serial reduced Hessian, two ranks against the serial fast
solver at gtol 1e-9 N, the parallel certificate on definite and indefinite Hessians, the
refusals."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spring_model import layout as L
from spring_model import petsc_linalg
from spring_model import physics as P
from spring_model.distributed import local_module_term, hessian_data, node_owner, partition
from spring_model.network import build_network, lattice_positions, network_for
from spring_model.params import default_params
from spring_model.solvers import FastSolver

pytestmark = pytest.mark.skipif(not petsc_linalg.available(),
                                reason="petsc4py with MUMPS is not installed")
ROOT = Path(__file__).resolve().parents[2]
PARAMS = default_params()


def _mpirun(n, args, timeout=600):
    mpirun = shutil.which("mpirun")
    assert mpirun, "mpirun not found: install openmpi-bin (it comes with python3-dolfinx)"
    cmd = [mpirun, "--allow-run-as-root", "--oversubscribe", "-n", str(n), sys.executable,
           *args]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def _foamsim(args, n=None):
    if n is None:
        return subprocess.run([sys.executable, "-m", "foamsim.cli", *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=600,
                              env=dict(os.environ, PYTHONPATH=str(ROOT)))
    return _mpirun(n, ["-m", "foamsim.cli", *args])


def _gtol_params(tmp_path, gtol=1e-9, gas=None, link=False, preset=None):
    text = subprocess.run([sys.executable, "-m", "foamsim.cli", "params"]
                          + (["--preset", preset] if preset else []), cwd=ROOT,
                          capture_output=True, text=True, check=True).stdout
    lines = [f"gtol = {gtol:g}" if ln.startswith("gtol =") else ln for ln in text.splitlines()]
    if gas is not None:
        lines = [f"fraction = {gas:g}" if ln.startswith("fraction =") else ln for ln in lines]
    if link:
        lines = ['mode = "link"' if ln.startswith('mode = "shared"') else ln for ln in lines]
        assert 'mode = "link"' in lines
    p = tmp_path / "params.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


@pytest.mark.parametrize("size,model", [(2, "spring"), (3, "spring"), (2, "pneumatic"),
                                        (3, "pneumatic")])
def test_partition_rows_cover_the_serial_reduced_hessian(size, model):
    """The ranks' rows are disjoint, contiguous and balanced, and together they are the
    serial reduced Hessian (same gauge) at a deformed state, entry for entry; with the
    pneumatic model's per-module blocks (``modules=True``) too."""
    lay = L.sheet(7, 5)
    levels = np.random.default_rng(3).uniform(0.2, 0.8, lay.n_modules)
    params = PARAMS.replace(module={"model": model})
    modules = model == "pneumatic"
    net = network_for(lay, params, levels, sleeve=True)        # sleeve springs cross ranks
    ws = FastSolver(net)
    fixed = np.setdiff1d(np.arange(2 * net.n_nodes), ws.pattern.free)
    sc = P.spring_constants(net, levels, params)
    x = lattice_positions(net, 40.0) + np.random.default_rng(4).normal(0, 2.0, (net.n_nodes, 2))
    free = ws.pattern.free
    H = P.hessian(x, net, sc, P.hessian_pattern(net, free, modules=modules)).toarray()
    K = P.spring_hessian_blocks(x, net, sc)                     # (S, 2, 2)
    F = len(ws.pattern.free)
    pos = np.full(2 * net.n_nodes, -1)
    pos[ws.pattern.free] = np.arange(F)
    G = np.zeros((F, F))
    starts, seen = [], np.zeros(F, dtype=int)
    for r in range(size):
        pt = partition(net, fixed, r, size, modules=modules)
        starts.append((pt.rstart, pt.n_rows))
        assert pt.n_rows < 0.6 * pt.n_free if size == 2 else pt.n_rows < 0.45 * pt.n_free
        Kl = K[pt.spring_ids]
        blocks = np.concatenate([Kl[:, 0, 0], Kl[:, 0, 1], Kl[:, 1, 1]])
        data = hessian_data(pt, blocks)
        if modules:        # the local modules' blocks, evaluated on local positions
            local = local_module_term(sc, pt.mod_ids, pt.mod_nodes)
            mb = P.module_parts(x[pt.nodes], local).blocks
            data += np.bincount(pt.mod_slot, mb.reshape(-1)[pt.mod_src], len(data))
        # global row of the reduced system -> natural free index
        nat = np.full(pt.n_free, -1)
        dofs = (2 * pt.nodes[:, None] + np.arange(2)).ravel()
        ok = pt.gindex >= 0
        nat[pt.gindex[ok]] = pos[dofs[ok]]
        for i in range(pt.n_rows):
            cols = pt.indices[pt.indptr[i]:pt.indptr[i + 1]]
            row = nat[pt.rstart + i]
            seen[row] += 1
            G[row, pos_of(nat, cols)] = data[pt.indptr[i]:pt.indptr[i + 1]]
    assert (seen == 1).all()                                    # every row on one rank
    assert [s for s, _ in starts] == list(np.cumsum([0] + [n for _, n in starts])[:-1])
    assert np.abs(G - H).max() <= 1e-12 * np.abs(H).max()


def test_partition_puts_the_capped_springs_first():
    """Every spring touching an owned node once, the capped ones (not links) a leading
    slice: the trust region reads them as views (``DistributedSolver._change``)."""
    from spring_model.network import LINK
    net = build_network(L.sheet(6, 4), attachment="link")
    assert (net.kind == LINK).any()
    fixed = [0, 1, 3]
    for size in (1, 2):
        seen = []
        for r in range(size):
            pt = partition(net, fixed, r, size)
            kind = net.kind[pt.spring_ids]
            assert (kind[:pt.n_capped] != LINK).all() and (kind[pt.n_capped:] == LINK).all()
            assert 0 < pt.n_capped < len(kind)
            seen.append(pt.spring_ids[pt.counted])
        assert np.array_equal(np.sort(np.concatenate(seen)), np.arange(len(net.kind)))


def pos_of(nat, cols):
    out = nat[cols]
    assert (out >= 0).all()
    return out


def test_node_owner_blocks_and_bad_rank_count():
    """Module ids in equal blocks; a perimeter node goes to the lowest block using it."""
    net = build_network(L.sheet(4, 3))
    own = node_owner(net, 3)
    block = np.repeat([0, 1, 2], 4)                              # one row each
    assert (own[net.centre] == block).all()
    users = {}
    for m in range(net.n_modules):
        for n in net.perimeter[m]:
            users.setdefault(int(n), []).append(block[m])
    assert all(own[n] == min(b) for n, b in users.items())
    assert any(len(set(b)) > 1 for b in users.values())          # shared across blocks
    from spring_model.errors import InputError
    with pytest.raises(InputError, match="13 MPI ranks for 12 modules"):
        node_owner(net, 13)


@pytest.mark.parametrize("case", ["bent_sleeve_19x11", "random_30x20", "link_6x4",
                                  "bent_100x100", "pneumatic_bent_19x11",
                                  "pneumatic_random_30x20", "gas_random_30x20"])
def test_two_ranks_agree_with_the_serial_solver(tmp_path, case):
    """``mpirun -n 2 foamsim solve`` and a plain ``foamsim solve`` at gtol = 1e-9 N: every
    module centre to 1e-8 mm (the bent 100 x 100 sheet has a minimum with module 0's centre
    outside its hexagon next to the one both find); each rank holds < 60 % of the rows; one
    result written. With a per-module term (pneumatic, gas) the two may take different
    numbers of Newton steps (whether CG meets the air's negative curvature depends on the
    preconditioner), the answer is the same here; not on every layout: the sleeved bent
    pneumatic 19x11 sheet is multistable, and on Debian 12's PETSc the 2-rank path ends in
    another certified minimum (docs/performance.md, "The pneumatic module model")."""
    module_term = case.startswith(("pneumatic", "gas"))
    params = _gtol_params(tmp_path, link=case == "link_6x4",
                          gas=0.5 if case.startswith("gas") else None,
                          preset="pneumatic" if case.startswith("pneumatic") else None)
    case = case.split("_", 1)[1] if module_term else case
    if case == "link_6x4":      # magnet links: zero-length springs at the start
        args = ["--layout", "sheet:6x4", "--setpoints", "bent"]
    elif case == "bent_100x100":
        args = ["--layout", "sheet:100x100", "--setpoints", "bent"]
    elif case == "bent_sleeve_19x11":
        args = ["--layout", "sheet:19x11", "--setpoints", "bent", "--sleeve"]
    elif case == "bent_19x11":
        args = ["--layout", "sheet:19x11", "--setpoints", "bent"]
    else:
        lv = np.random.default_rng(11).uniform(0.2, 0.8, 600)
        (tmp_path / "levels.txt").write_text("\n".join(f"{v:.17g}" for v in lv) + "\n")
        args = ["--layout", "sheet:30x20", "--setpoints", str(tmp_path / "levels.txt")]
    args += ["--params", str(params)]
    ser = _foamsim(["solve", *args, "--out", str(tmp_path / "serial.json")])
    assert ser.returncode == 0, ser.stderr
    par = _foamsim(["solve", *args, "--out", str(tmp_path / "two.json")], n=2)
    assert par.returncode == 0, par.stderr[-3000:]
    assert par.stdout.count("solve:") == 1 and "petsc on 2 MPI ranks" in par.stdout
    a = json.loads((tmp_path / "serial.json").read_text())
    b = json.loads((tmp_path / "two.json").read_text())
    assert a["solver"] == "fast" and b["solver"] == "petsc"
    assert a["gradient_norm"] <= 1e-9 and b["gradient_norm"] <= 1e-9
    assert a["in_regime"] == b["in_regime"]
    assert module_term or a["iterations"] == b["iterations"]
    ca = np.array([m["center"] for m in a["modules"]])
    cb = np.array([m["center"] for m in b["modules"]])
    d = np.abs(ca - cb).max()
    print(f"{case}: max |serial - 2 ranks| = {d:.2e} mm")
    assert d < 1e-8
    dist = b["distributed"]
    assert dist["ranks"] == 2 and sum(dist["rows_per_rank"]) == dist["unknowns"]
    assert max(dist["rows_per_rank"]) < 0.6 * dist["unknowns"]
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".json") == [
        "serial.json", "two.json"]


@pytest.mark.parametrize("model", ["spring", "pneumatic", "gas"])
def test_one_rank_petsc_solver_agrees_with_fast(tmp_path, model):
    params = _gtol_params(tmp_path, gas=0.5 if model == "gas" else None,
                          preset="pneumatic" if model == "pneumatic" else None)
    lv = np.array([0.6, 1.0, 0.3, 0.6, 0.6, 0.8, 0.6])
    (tmp_path / "levels.txt").write_text("\n".join(f"{v:.17g}" for v in lv) + "\n")
    args = ["--layout", "hex7", "--setpoints", str(tmp_path / "levels.txt"), "--sleeve",
            "--params", str(params)]
    assert _foamsim(["solve", *args, "--out", str(tmp_path / "a.json")]).returncode == 0
    r = _foamsim(["solve", *args, "--solver", "petsc", "--out", str(tmp_path / "b.json")])
    assert r.returncode == 0, r.stderr
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert b["distributed"]["ranks"] == 1 and a["model"] == b["model"]
    assert np.abs(np.array([m["center"] for m in a["modules"]])
                  - np.array([m["center"] for m in b["modules"]])).max() < 1e-8
    pa = np.array([m["pressure"] for m in a["modules"]], dtype=float)
    pb = np.array([m["pressure"] for m in b["modules"]], dtype=float)
    if model == "pneumatic":
        assert np.abs(pa - pb).max() < 1e-9 and (pa > 0).all()
    else:
        assert np.isnan(pa).all() and np.isnan(pb).all()      # JSON null: no air reported


def test_large_sheets_take_the_distributed_path_on_one_rank(monkeypatch):
    """From LARGE_SHEET_MODULES modules a cold fast solve without a workspace is the
    distributed solver on this process alone (the threshold lowered here to a 7x5 sheet):
    the serial fast solver's minimum; with a workspace or the gas term, the serial solver;
    ``foamsim bench``'s large rows take the same path."""
    from studies import bench
    from spring_model import equilibrium as S
    from spring_model.solvers import FastSolver
    lay = L.sheet(7, 5)
    levels = np.random.default_rng(5).uniform(0.2, 0.8, lay.n_modules)
    params = PARAMS.replace(solver={"gtol": 1e-9})
    net = network_for(lay, params, levels, sleeve=True)
    ref = S.solve_equilibrium(net, levels, params)
    assert ref.solver == "fast"
    monkeypatch.setattr(S, "LARGE_SHEET_MODULES", lay.n_modules)
    res = S.solve_equilibrium(net, levels, params)
    assert res.solver == "petsc" and res.gradient_norm <= 1e-9
    assert np.abs(res.x - ref.x).max() < 1e-8
    assert S.solve_equilibrium(net, levels, params,
                               workspace=FastSolver(net)).solver == "fast"
    gas = params.replace(gas={"fraction": 0.5})
    assert S.solve_equilibrium(network_for(lay, gas, levels), levels, gas).solver == "fast"
    monkeypatch.setattr(S, "LARGE_SHEET_MODULES", 2)
    row = bench.bench_large(30, timeout=300)              # a forked child: the same path
    assert row["backend"] == "petsc" and 0 < row["certificate_seconds"] < row["solve_cold"]
    monkeypatch.setattr(S, "LARGE_SHEET_MODULES", 10 ** 9)
    assert bench.bench_large(30, timeout=300)["backend"] == "cholmod"
    assert bench.bench_large(30, timeout=300, backend="petsc")["backend"] == "petsc"


CERT_SCRIPT = """
import json, sys, warnings
import numpy as np
from spring_model import layout as L, newton, physics as P
from spring_model.distributed import DistributedSolver, world
from spring_model.equilibrium import solve_equilibrium_distributed
from spring_model.errors import ConvergenceError
from spring_model.network import build_network, lattice_positions
from spring_model.params import default_params
comm = world()
params = default_params()
net = build_network(L.hex7())
levels = np.full(7, 1.0)
ws = DistributedSolver(net, comm)
pt = ws.part
sc = P.spring_constants(net, levels, params)
out = {}
x = lattice_positions(net, 30.0)
st = ws.state_at(x, sc)
out["squeezed"] = ws.hessian_positive_definite(st, keep=False)
v, q = ws.negative_curvature(st)
out["rayleigh"] = q
out["unit"] = ws.dot(v, v) ** 0.5
esc = newton.escape(ws, st, (v, q))
out["escape"] = [st.E, esc.E]
res = solve_equilibrium_distributed(net, levels, params, workspace=ws)
st = ws.state_at(ws.to_internal(res.x), sc)
out["answer"] = ws.hessian_positive_definite(st, keep=False)
# a stationary point taken for a saddle
ws.hessian_positive_definite = lambda st, keep: False
ws.positive_definite = lambda blocks, keep: False
ws.certificate.reset()
try:
    solve_equilibrium_distributed(net, levels, params, workspace=ws)
    out["refused"] = None
except ConvergenceError as e:
    out["refused"] = str(e)
if comm.rank == 0:
    open(sys.argv[1], "w").write(json.dumps(out))
"""


def test_parallel_certificate_escape_and_refusal_on_two_ranks(tmp_path):
    """On 2 ranks: the MUMPS inertia says the squeezed hex7 (compressed springs) is not
    positive definite and the solved one is; the negative-curvature search and the escape
    work on the squeezed state; a stationary point without negative curvature that fails
    the certificate is refused."""
    script = tmp_path / "cert.py"
    script.write_text(CERT_SCRIPT)
    r = _mpirun(2, ["-m", "mpi4py", str(script), str(tmp_path / "out.json")])
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["squeezed"] is False and out["answer"] is True
    assert out["refused"] and "not a minimum" in out["refused"]
    # the squeezed Hessian is indeed indefinite (dense eigenvalues, serial, the same gauge);
    # the direction found has a negative Rayleigh quotient, bounded below by the lowest
    # eigenvalue; the escape along it lowers the energy
    net = build_network(L.hex7())
    sc = P.spring_constants(net, np.full(7, 1.0), PARAMS)
    ws = FastSolver(net)
    H = P.hessian(lattice_positions(net, 30.0), net, sc, ws.pattern).toarray()
    lo = np.linalg.eigvalsh(H).min()
    assert lo < 0
    assert out["unit"] == pytest.approx(1.0, abs=1e-12)
    assert lo - 1e-9 <= out["rayleigh"] < -1e-9 * np.abs(np.diag(H)).max()
    assert out["escape"][1] < out["escape"][0]


def test_refusals_are_one_line_with_status_2_and_no_output(tmp_path):
    out = tmp_path / "r.json"
    r = _foamsim(["solve", "--layout", "hex7", "--solver", "trf", "--out", str(out)], n=2)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("foamsim:")]
    assert lines == ["foamsim: error: --solver trf under mpirun with 2 ranks: the paper's "
                     "solver is serial; expected --solver fast or petsc (distributed)"]
    assert not out.exists()
    r = _foamsim(["solve", "--layout", "single", "--out", str(out)], n=2)
    assert r.returncode == 2 and "2 MPI ranks for 1 modules" in r.stderr
    assert not out.exists()


def test_bench_mpi_rows_on_one_and_two_ranks(tmp_path):
    """``python -m foamsim.bench_mpi``: one row per rank count, the rows splitting the
    unknowns, the seeded cold solve converged; a bad --sizes is one usage error, status 2."""
    out = tmp_path / "b.json"
    r = subprocess.run([sys.executable, "-m", "foamsim.bench_mpi", "--sizes", "60",
                        "--ranks", "1,2", "--out", str(out)], cwd=ROOT, capture_output=True,
                       text=True, timeout=600, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 0, r.stdout + r.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    assert [row["ranks"] for row in rows] == [1, 2]
    for row in rows:
        assert "error" not in row
        assert sum(row["rows_per_rank"]) == row["unknowns"] == rows[0]["unknowns"]
        assert row["gradient_norm"] <= 1e-5 and row["certificates"] >= 1
        assert 0 < row["certificate_seconds"] < row["solve_seconds"]
        assert len(row["peak_rss_mb_per_rank"]) == row["ranks"]
    assert r.stdout.count("modules (") == 2
    bad = subprocess.run([sys.executable, "-m", "foamsim.bench_mpi", "--sizes", "0"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert bad.returncode == 2 and "expected comma-separated module counts >= 2" in bad.stderr
