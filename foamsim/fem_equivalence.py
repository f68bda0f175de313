"""Do two versions of the FEM give the same answers? The compare sweep run by each, compared.

    python -m foamsim.fem_equivalence sweep --code-root DIR --cache CACHE [--workers 2]
    python -m foamsim.fem_equivalence check OLD_CACHE NEW_CACHE [--out report.json]

``sweep`` runs the FEM sweep of ``foamsim compare`` (the full envelope at h = 1 mm with the
load cell, and its discretisation configuration at h = 0.5 mm; default parameters) with the
code checked out at ``--code-root`` (e.g. ``git archive <commit> | tar -x -C DIR``), into
``CACHE``, and prints its wall time. ``check`` pairs the records of two caches by
configuration and compares every sensor's membrane strain and every contact force
(per sensor and per module), each within

    tol = max(1e-6 |old|, 0.01 * discretisation error estimate of that quantity)

with the estimates of ``docs/data/compare_full/compare.json`` (``fem_discretisation_error``:
the absolute membrane-strain error, and the contact-force error of the discretisation
configuration). Exit 1, naming the worst entries, when any entry is outside its tolerance,
a configuration is missing from either cache, or the load-cell records differ beyond 1e-6
relative; exit 2 when every compared entry agrees but a sweep has not finished (only the
configurations in both caches compared).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
COMPARE_JSON = ROOT / "docs" / "data" / "compare_full" / "compare.json"
REL = 1e-6
DISC_SHARE = 0.01

SWEEP_SCRIPT = """
import json, sys, time
from comparisons.bound.compare import (select_configs, LOADCELL_LEVELS, DISC_CONFIG)
from comparisons.bound.configs import Config
from comparisons.bound.fem_sweep import run_sweep
from spring_model.params import default_params_text
cache, workers = sys.argv[1], int(sys.argv[2])
text = default_params_text()
cfgs = select_configs("full")
lc = Config("loadcell", "loadcell", "single", LOADCELL_LEVELS, False)
t0 = time.perf_counter()
a = run_sweep([lc] + cfgs, h=1.0, params_text=text, cache_dir=cache, workers=workers)
d = [c for c in cfgs if c.id == DISC_CONFIG]
b = run_sweep(d, h=0.5, params_text=text, cache_dir=cache, workers=1)
sec = time.perf_counter() - t0
index = {"h1": a["keys"], "h0.5": b["keys"], "code_version": a["code_version"],
         "seconds": sec, "failed": {**a["failed"], **b["failed"]},
         "computed": len(a["computed"]) + len(b["computed"])}
open(cache + "/index.json", "w").write(json.dumps(index, indent=1))
print(f"FEM sweep: {len(cfgs) + 2} runs ({index['computed']} computed), {sec:.1f} s, "
      f"code {a['code_version']}, failed: {sorted(index['failed']) or 'none'}")
sys.exit(1 if index["failed"] else 0)
"""


def run_code_sweep(code_root, cache, workers=2) -> int:
    """Run the compare sweep with the sources at ``code_root`` into ``cache`` (a subprocess
    whose imports resolve to ``code_root``)."""
    code_root = Path(code_root).resolve()
    if not (code_root / "fem_reference" / "problem.py").is_file():
        raise SystemExit(f"--code-root {code_root}: expected a foamsim source tree "
                         "(fem_reference/problem.py missing)")
    Path(cache).mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(code_root))
    return subprocess.call([sys.executable, "-c", SWEEP_SCRIPT, str(Path(cache).resolve()),
                            str(workers)], cwd=str(code_root), env=env)


def _load(cache: Path) -> tuple[dict, bool]:
    """{"<config id>@h<h>": record} of a cache written by ``sweep``, and whether the sweep
    finished (its index.json written). Records are found by the ids they carry, so that a
    sweep still running can be checked on the configurations it has done."""
    out = {}
    for f in sorted(cache.glob("*.json")):
        if f.name == "index.json":
            continue
        r = json.loads(f.read_text())
        h = r.get("mesh", {}).get("h", 1.0) if "modules" in r else 1.0
        out[f"{r.get('config_id')}@h{float(h):g}"] = r
    return out, (cache / "index.json").exists()


def tolerances(compare_json=COMPARE_JSON) -> dict:
    """Absolute floors from the discretisation error estimates: {quantity: 1 % of it}."""
    d = json.loads(Path(compare_json).read_text())["fem_discretisation_error"]
    q = d["quantities"]
    return {"membrane_strain": DISC_SHARE * float(q["membrane_strain"]["max"]),
            "contact_force": DISC_SHARE * float(q["contact_force"]["max"])}


def _entries(rec: dict):
    """(name, kind, value) of the compared quantities of one fem.json record."""
    for m in rec["modules"]:
        i = m["id"]
        yield f"m{i}.module_contact_force", "contact_force", m["module_contact_force"]
        yield f"m{i}.sleeve_contact_force", "contact_force", m["sleeve_contact_force"]
        for s in m["sensors"]:
            j = s["index"]
            yield f"m{i}.s{j}.membrane_strain", "membrane_strain", s["membrane_strain"]
            yield f"m{i}.s{j}.contact_force", "contact_force", s["contact_force"]


def _flat_numbers(x, prefix=""):
    if isinstance(x, dict):
        for k, v in x.items():
            if k not in ("seconds",):
                yield from _flat_numbers(v, f"{prefix}.{k}")
    elif isinstance(x, list):
        for k, v in enumerate(x):
            yield from _flat_numbers(v, f"{prefix}[{k}]")
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        yield prefix, float(x)


def compare(old: dict, new: dict, floors: dict) -> dict:
    """Per configuration: the worst entry as a share of its tolerance (<= 1 passes)."""
    rows, problems = {}, []
    for cid in sorted(set(old) | set(new)):
        a, b = old.get(cid), new.get(cid)
        if a is None or b is None:
            problems.append(f"{cid}: missing in {'old' if a is None else 'new'} cache")
            continue
        worst = (0.0, None, 0.0, 0.0)
        if cid.startswith("loadcell"):
            fa, fb = dict(_flat_numbers(a)), dict(_flat_numbers(b))
            for k in fa:
                if k not in fb:
                    problems.append(f"{cid}: {k} missing in the new record")
                    continue
                tol = max(REL * abs(fa[k]), 1e-12)
                r = abs(fb[k] - fa[k]) / tol
                if r > worst[0]:
                    worst = (r, k, fa[k], fb[k])
        else:
            eb = {n: v for n, _, v in _entries(b)}
            for name, kind, va in _entries(a):
                vb = eb[name]
                tol = max(REL * abs(va), floors[kind])
                r = abs(vb - va) / tol
                if r > worst[0]:
                    worst = (r, name, va, vb)
        rows[cid] = {"worst_share_of_tolerance": worst[0], "entry": worst[1],
                     "old": worst[2], "new": worst[3],
                     "seconds_old": a.get("seconds"), "seconds_new": b.get("seconds"),
                     "newton_old": a.get("newton_iterations"),
                     "newton_new": b.get("newton_iterations")}
        if worst[0] > 1.0:
            problems.append(f"{cid}: {worst[1]} {worst[2]!r} -> {worst[3]!r} "
                            f"({worst[0]:.3g} x its tolerance)")
    return {"rows": rows, "problems": problems, "floors": floors, "rel": REL}


def main(argv=None) -> int:
    import argparse
    from .options import WORKERS
    ap = argparse.ArgumentParser(prog="python -m foamsim.fem_equivalence")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("sweep", parents=[WORKERS])
    p.add_argument("--code-root", default=str(ROOT))
    p.add_argument("--cache", required=True)
    p = sub.add_parser("check")
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.cmd == "sweep":
        return run_code_sweep(a.code_root, a.cache, a.workers)
    (old, done_old), (new, done_new) = _load(Path(a.old)), _load(Path(a.new))
    partial = not (done_old and done_new)
    if partial:
        common = set(old) & set(new)
        print(f"PARTIAL: a sweep has not finished; comparing the {len(common)} configurations "
              f"in both ({len(old)} old, {len(new)} new)")
        old = {k: v for k, v in old.items() if k in common}
        new = {k: v for k, v in new.items() if k in common}
    res = compare(old, new, tolerances())
    res["partial"] = partial
    for cid, r in res["rows"].items():
        print(f"{cid:34s} worst {r['worst_share_of_tolerance']:.3g} x tol ({r['entry']}); "
              f"Newton {r['newton_old']} -> {r['newton_new']}")
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=1))
    if res["problems"]:
        print(f"NOT EQUAL: {len(res['problems'])} problem(s):")
        for s in res["problems"][:20]:
            print("  " + s)
        return 1
    print(f"equal: {len(res['rows'])} configurations within max({REL:g} relative, "
          f"{DISC_SHARE:g} x the discretisation error estimate)"
          + (" (PARTIAL: not every configuration compared)" if partial else ""))
    return 2 if partial else 0


if __name__ == "__main__":
    sys.exit(main())
