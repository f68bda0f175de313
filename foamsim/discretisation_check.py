"""The FEM discretisation error at h, h/2 and h/4 (``comparisons.bound.discretisation``) as a
cached command; `foamsim compare` embeds its result when the FEM code version matches.

    python -m foamsim.discretisation_check [--config ID] [--h 1.0] [--out FILE.json]

Default configuration: ``compare.DISC_WORST``, the worst sleeved configuration (with contact)
of the full envelope; default output ``docs/data/discretisation_check.json``. When FILE
holds a result of the same configuration, h and FEM code version it prints "cached" and exits.
The three FEM runs go through the compare sweep's result cache ($FOAMSIM_FEM_CACHE).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "data" / "discretisation_check.json"


def main(argv=None) -> int:
    import argparse
    from comparisons.bound import compare
    from comparisons.bound.configs import envelope
    from comparisons.bound.discretisation import study
    from comparisons.bound.fem_sweep import code_version, default_cache_dir, run_sweep
    from spring_model.params import default_params, default_params_text
    from .outputs import cached_record, check_output_file, write_text
    from .progress import Progress
    from .options import FORCE
    ap = argparse.ArgumentParser(prog="python -m foamsim.discretisation_check", parents=[FORCE])
    ap.add_argument("--config", default=compare.DISC_WORST)
    ap.add_argument("--h", type=float, default=1.0, help="coarsest mesh size [mm] (default 1)")
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    a = ap.parse_args(argv)
    cfgs = {c.id: c for c in envelope()}
    if a.config not in cfgs:
        ap.error(f"--config {a.config!r}: expected a configuration of the envelope "
                 f"({', '.join(sorted(cfgs))})")
    if not (0.05 <= a.h <= 2.0):
        ap.error(f"--h {a.h}: expected a mesh size in [0.05, 2] mm")
    out = check_output_file(a.out)
    if not a.force and cached_record(out, lambda r: (
            r.get("code_version") == code_version() and r.get("h") == a.h
            and r.get("configuration", {}).get("id") == a.config)):
        print(f"discretisation_check: cached ({out})", file=sys.stderr)
        return 0
    rec = study(cfgs[a.config], h=a.h, params=default_params(),
                params_text=default_params_text(), run_sweep=run_sweep,
                cache_dir=default_cache_dir(), workers=1, progress=Progress())
    write_text(out, json.dumps(rec, indent=1) + "\n")
    for q, r in rec["quantities"].items():
        p = r["observed_order"]
        e = r["error_at_h"]
        print(f"{q:16s} order {'-' if p is None else f'{p:5.2f}'}  error at h "
              f"{'none (not asymptotic)' if e is None else f'{e:.4g}'}")
    print(f"discretisation_check: {a.config} at h = {a.h}, {a.h / 2}, {a.h / 4} -> {out}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    from .outputs import exit_status
    sys.exit(exit_status(main))
