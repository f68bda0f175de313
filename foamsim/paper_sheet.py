"""The paper's sheet in the FEM under MPI, and how the FEM's cost grows with the sheet.

    python -m foamsim.paper_sheet --sheets 5x3,9x5 [--states bent,communication,proprioceptive]
        [--ranks 2] [--mesh-size 2] --out DIR [--allow-large]

For each sheet and state (``comparisons.paper_sheet``: bent, and each consensus law's end
state) it runs ``mpirun -n RANKS foamsim fem --layout sheet:CxR --setpoints FILE`` (plain
``foamsim fem`` for one rank), timing the run and sampling the summed RSS of its processes,
then compares the spring model with the FEM at the sensors as ``compare`` does. Writes
DIR/paper_sheet.json (per run: dofs, load steps, seconds, peak RSS, errors per quantity and
sensor class), DIR/scaling.png, and DIR/RUN/fem.json per run; nothing when a run fails.
The paper's 19x11 sheet needs ``--allow-large`` (more than 64 modules).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

SAMPLE_S = 0.5      # RSS sampling interval [s]


def _tree_rss(proc) -> int:
    """Summed RSS [bytes] of ``proc`` and its descendants (psutil, which dask brings)."""
    total = 0
    for p in [proc] + proc.children(recursive=True):
        try:
            total += p.memory_info().rss
        except Exception:          # a process that ended between listing and reading
            pass
    return total


def run_fem(layout: str, setpoints: Path, out: Path, *, ranks: int, h: float,
            allow_large: bool) -> dict:
    """One ``foamsim fem`` run (under mpirun for ranks > 1): wall seconds, peak summed RSS
    [MB], and its fem.json record. Its progress lines go to our stderr."""
    import psutil
    from spring_model.errors import ConvergenceError, InputError
    cmd = [sys.executable, "-m", "foamsim", "fem", "--layout", layout, "--setpoints",
           str(setpoints), "--mesh-size", str(h), "--no-png", "--out", str(out)]
    if allow_large:
        cmd.append("--allow-large")
    if ranks > 1:
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            raise InputError(f"--ranks {ranks}: mpirun not found; expected Open MPI "
                             "(Debian's openmpi-bin, which python3-dolfinx brings)")
        root = ["--allow-run-as-root"] if os.geteuid() == 0 else []
        cmd = [mpirun, *root, "-n", str(ranks), *cmd]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL)
    try:
        ps = psutil.Process(p.pid)
        peak = 0
        while p.poll() is None:
            peak = max(peak, _tree_rss(ps))
            time.sleep(SAMPLE_S)
    finally:
        if p.poll() is None:
            p.terminate()
            p.wait()
    seconds = time.perf_counter() - t0
    if p.returncode != 0:
        err = ConvergenceError if p.returncode == 3 else RuntimeError
        raise err(f"foamsim fem --layout {layout} (ranks {ranks}) failed with exit "
                  f"{p.returncode}")
    rec = json.loads((out / "fem.json").read_text())
    return {"wall_seconds": seconds, "peak_rss_mb": peak / 2 ** 20, "record": rec}


def _sheet(spec: str) -> tuple[int, int]:
    from .commands import sheet_shape
    return sheet_shape(spec, "--sheets")


def _plot(path: Path, runs: list) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    for state in sorted({r["state"] for r in runs}):
        rs = sorted((r for r in runs if r["state"] == state), key=lambda r: r["dofs"])
        d = [r["dofs"] for r in rs]
        ax[0].plot(d, [r["fem_seconds"] for r in rs], "o-", label=state)
        ax[1].plot(d, [r["peak_rss_mb"] / 1024 for r in rs], "o-", label=state)
        ax[2].plot([r["modules"] for r in rs],
                   [r["errors"]["membrane_strain"]["all"]["max"] for r in rs], "o-", label=state)
    ax[0].set(xscale="log", yscale="log", xlabel="FEM dofs", ylabel="FEM run [s]")
    ax[1].set(xscale="log", yscale="log", xlabel="FEM dofs", ylabel="peak RSS, all ranks [GB]")
    ax[2].set(xlabel="modules", ylabel="max |membrane strain error|")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("foamsim fem on sheets (bent and consensus end states), "
                 f"{runs[0]['ranks']} MPI rank(s), h = {runs[0]['h']} mm", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(argv=None) -> int:
    from comparisons.paper_sheet import STATES, compare_state, sheet_states
    from spring_model.errors import InputError
    from spring_model.params import default_params
    from .cli import ArgumentParser, bounded_int, finite_float
    from .outputs import staged_dir
    from .progress import Progress
    ap = ArgumentParser(prog="python -m foamsim.paper_sheet")
    ap.add_argument("--sheets", default="5x3", help="comma-separated CxR (default 5x3)")
    ap.add_argument("--states", default=",".join(STATES))
    ap.add_argument("--ranks", type=bounded_int(1, 64), default=2)
    ap.add_argument("--mesh-size", type=finite_float(0.05, 2.0), default=2.0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--allow-large", action="store_true",
                    help="pass --allow-large to foamsim fem (sheets over 64 modules)")
    a = ap.parse_args(argv)
    sheets = [_sheet(s) for s in a.sheets.split(",")]
    states = [s.strip() for s in a.states.split(",")]
    bad = [s for s in states if s not in STATES]
    if bad:
        raise InputError(f"--states {','.join(bad)}: expected some of {','.join(STATES)}")
    params = default_params()
    progress = Progress()
    runs = []
    t0 = time.perf_counter()
    with staged_dir(a.out) as tmp:
        for cols, rows in sheets:
            sts = sheet_states(cols, rows, params, states, progress=progress)
            for state in states:
                s = sts[state]
                name = f"sheet{cols}x{rows}_{state}"
                sp = tmp / f"{name}.levels"
                sp.write_text("".join(f"{v:.17g}\n" for v in s["levels"]))
                progress("paper sheet", len(runs), len(sheets) * len(states),
                         f"{name}: FEM on {a.ranks} rank(s)")
                r = run_fem(f"sheet:{cols}x{rows}", sp, tmp / name, ranks=a.ranks,
                            h=a.mesh_size, allow_large=a.allow_large)
                rec = r["record"]
                cmp = compare_state(cols, rows, s["levels"], rec, params)
                runs.append({"run": name, "sheet": f"{cols}x{rows}", "modules": cols * rows,
                             "state": state, "consensus_iterations": s["iterations"],
                             "consensus_stop": s["stop_reason"], "ranks": a.ranks,
                             "h": a.mesh_size, "dofs": rec["dofs"],
                             "load_steps": rec["load_steps"], "fem_seconds": rec["seconds"],
                             "wall_seconds": r["wall_seconds"],
                             "peak_rss_mb": r["peak_rss_mb"], **cmp})
                e = cmp["errors"]["membrane_strain"]["all"]
                progress.message(f"{name}: {rec['dofs']} dofs, {rec['seconds']:.0f} s, peak "
                                 f"{r['peak_rss_mb']:.0f} MB; membrane strain error max "
                                 f"{e['max']:.3g}, rms {e['rms']:.3g}")
        out = {"command": "python -m foamsim.paper_sheet " + " ".join(argv or sys.argv[1:]),
               "note": "FEM plane strain (docs/fem.md) vs the spring model at the sensors, "
                       "nothing fitted; peak RSS summed over the run's processes, sampled "
                       f"every {SAMPLE_S} s",
               "seconds": time.perf_counter() - t0, "runs": runs}
        (tmp / "paper_sheet.json").write_text(json.dumps(out, indent=1) + "\n")
        _plot(tmp / "scaling.png", runs)
    progress.message(f"paper sheet: {len(runs)} runs -> {a.out}/paper_sheet.json, scaling.png")
    return 0


def main(argv=None) -> int:
    """``run`` under the command line's one error -> exit mapping (``cli.guarded``)."""
    from .cli import guarded
    try:
        return guarded(lambda: run(argv))
    except SystemExit as e:            # --help, or argparse's usage error
        return int(e.code or 0)


if __name__ == "__main__":
    sys.exit(main())
