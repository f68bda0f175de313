"""``foamsim compare --out DIR``: compare.json, compare_report.md, errors_per_sensor.csv, PNGs.

Everything is written into a staging directory and moved into DIR only when complete.
Exit 2 on bad input, 1 when an FEM run fails (the failing configurations are named).
"""
from __future__ import annotations

import csv
import io
import sys
import warnings

import numpy as np


def add_parser(sub):
    p = sub.add_parser("compare", help="bound the spring model's sensor error against the FEM",
                       description="Run the FEM sweep over the envelope (cached), calibrate "
                                   "the spring model on the calibration set and report its "
                                   "error on the withheld set.")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--subset", default="full", choices=["full", "ci"],
                   help="full: the 34-configuration envelope (default); ci: 6 small ones")
    p.add_argument("--mesh-size", type=float, default=1.0, metavar="H",
                   help="FEM mesh size [mm] (default 1.0)")
    p.add_argument("--workers", type=int, default=2, help="parallel FEM processes (default 2)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="FEM result cache (default $FOAMSIM_FEM_CACHE or "
                        "~/.cache/foamsim/fem_results)")
    p.add_argument("--params", default=None, metavar="FILE",
                   help="parameter TOML for both models (default: built-in defaults)")
    p.add_argument("--no-renders", action="store_true", help="skip the pyvista renders")
    p.set_defaults(func=cmd_compare)
    return p


def _csv(res) -> str:
    from .metrics import entry_errors
    from .quantities import CLASSES, QUANTITIES
    A = res["_arrays"]
    buf = io.StringIO()
    w = csv.writer(buf)
    qs = [q for q in QUANTITIES if q not in ("radius", "rel_position")]
    w.writerow(["config", "set", "module", "sensor", "class", "level", "level_difference"]
               + [f"{q}_{s}" for q in qs for s in ("spring", "fem", "error")] + ["position_error_mm"])
    rows = [(cid, "calibration", m, r) for cid, m, r in
            zip(A["cal_ids"], A["cal_q"]["calibrated"], A["ref_cal"]["calibrated"])]
    rows += [(cid, "withheld", m, r) for cid, m, r in
             zip(A["held_ids"], A["held_q"]["calibrated"], A["ref_held"]["calibrated"])]
    for cid, which, m, r in rows:
        ctx = A["ctx"][cid]
        pe = entry_errors(m["rel_position"], r["rel_position"])
        M = ctx["level"].shape[0]
        for i in range(M):
            for j in range(6):
                row = [cid, which, i, j, CLASSES[ctx["sensor_class"][i, j]],
                       f"{ctx['level'][i, j]:.4f}", f"{ctx['level_difference'][i, j]:.4f}"]
                for q in qs:
                    a, b = m[q][i, j], r[q][i, j]
                    row += [f"{a:.6g}", f"{b:.6g}", f"{a - b:.6g}"]
                w.writerow(row + [f"{pe[i, j]:.6g}"])
    return buf.getvalue()


def cmd_compare(a) -> int:
    from spring_model.errors import InputError
    from spring_model.io import staged_dir, to_json
    from spring_model.params import default_params_text, load_params
    from . import compare, figures, report
    if not (a.workers >= 1):
        raise InputError(f"--workers {a.workers}: expected an integer >= 1")
    if not (0.05 <= a.mesh_size <= 2.0):
        raise InputError(f"--mesh-size {a.mesh_size}: expected a mesh size in [0.05, 2] mm")
    params = load_params(a.params)
    text = default_params_text() if a.params is None else open(a.params).read()
    try:
        res = compare.run(a.subset, h=a.mesh_size, workers=a.workers, cache_dir=a.cache,
                          params=params, params_text=text)
    except RuntimeError as e:
        print(f"foamsim compare: error: {e}", file=sys.stderr)
        return 1
    A = res["_arrays"]
    with staged_dir(a.out) as tmp:
        figures.error_map(tmp / "error_map.png", A["err_map"], A["held_ids"],
                          norm=_output_norm(A))
        hctx = [(i, A["ctx"][i]) for i in A["held_ids"]]
        figures.error_vs_level(tmp / "error_vs_level.png", A["held_q"]["calibrated"],
                               A["ref_held"]["calibrated"], hctx)
        figures.bound_bars(tmp / "bound.png", res["bound"],
                           ["membrane_strain", "hoop_force", "contact_force", "output"])
        files = ["error_map.png", "error_vs_level.png", "bound.png", "errors_per_sensor.csv"]
        if not a.no_renders:
            files += _renders(tmp, res, A, figures)
        (tmp / "errors_per_sensor.csv").write_text(_csv(res))
        res.pop("_arrays")
        res["files"] = files + ["compare.json", "compare_report.md"]
        (tmp / "compare.json").write_text(to_json(res) + "\n")
        (tmp / "compare_report.md").write_text(report.markdown(res))
    from pathlib import Path
    for old in Path(a.out).glob("render_*.png"):     # renders of an earlier run
        if old.name not in res["files"]:
            old.unlink()
    b = res["bound"]["withheld"]["output"]
    print(f"compare: withheld Eq. (1) output error max {b['max']:.3g}, p95 {b['p95']:.3g}, "
          f"rms {b['rms']:.3g} ({b['rms_relative']:.1%} of the FEM output RMS); "
          f"{res['seconds']:.0f} s -> {a.out}/compare_report.md")
    return 0


def _output_norm(A) -> float:
    v = np.concatenate([np.ravel(r["output"]) for r in A["ref_held"]["calibrated"]])
    return float(np.sqrt(np.mean(v ** 2))) or 1.0


def _renders(tmp, res, A, figures) -> list:
    from .calibrate import SpringEvaluator
    out = []
    for role in ("worst", "typical"):
        cid = res["renders"][role]
        if cid not in A["fields"]:
            continue
        cfg = A["by_id"][cid]
        ev = SpringEvaluator([cfg], A["params"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            q = ev.quantities(A["params"])[0]
        name = f"render_{role}_{cid}.png"
        figures.render_side_by_side(tmp / name, ev.x[0], ev.nets[0], q["output"],
                                    A["fields"][cid], title=f"{role} withheld: {cid}")
        out.append(name)
    res["renders"]["files"] = out
    return out
