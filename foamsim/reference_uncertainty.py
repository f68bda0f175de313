"""The FEM reference's uncertainty study (``comparisons.bound.uncertainty``) as a cached
command; `foamsim compare` embeds its result when the FEM code version matches.

    python -m foamsim.reference_uncertainty [--out FILE.json] [--workers 2] [--force]

Default output ``docs/data/reference_uncertainty.json``. When FILE holds a result of the
current FEM code and study version it prints "cached" and exits; the single solves are cached
too ($FOAMSIM_FEM_CACHE/reference_uncertainty), so an interrupted run resumes.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "data" / "reference_uncertainty.json"


def main(argv=None) -> int:
    import argparse
    from comparisons.bound import uncertainty as un
    from comparisons.bound.configs import envelope
    from comparisons.bound.fem_sweep import code_version, default_cache_dir
    from spring_model.params import default_params
    from .outputs import cached_record, check_output_file, write_text
    from .progress import Progress
    from .options import FORCE, WORKERS
    ap = argparse.ArgumentParser(prog="python -m foamsim.reference_uncertainty",
                                 parents=[WORKERS, FORCE])
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    a = ap.parse_args(argv)
    if not 1 <= a.workers <= 64:
        ap.error(f"--workers {a.workers}: expected 1 .. 64")
    out = check_output_file(a.out)
    if not a.force and cached_record(out, lambda r: (
            r.get("code_version") == code_version()
            and r.get("study_version") == un.source_hash() and not r.get("failed"))):
        print(f"reference_uncertainty: cached ({out})", file=sys.stderr)
        return 0
    cfgs = {c.id: c for c in envelope()}
    configs = [cfgs[i] for i in un.CONFIG_IDS]
    sweep = un.run_study(configs, cache_dir=default_cache_dir(), workers=a.workers,
                         progress=Progress())
    if sweep["failed"]:             # nothing written: the solves that ended are cached
        for k, v in sweep["failed"].items():
            print(f"reference_uncertainty: failed {k}: {v}", file=sys.stderr)
        return 3
    rec = un.study_record(configs, sweep, default_params())
    write_text(out, json.dumps(rec, indent=1) + "\n")
    shown = ("radius", "membrane_strain", "hoop_force", "stretch_force", "squeeze_force")
    print("largest change per input: " + ", ".join(shown))
    for inp, per_q in rec["by_input"].items():
        print(f"{inp:24s} " + "  ".join(f"{per_q[q]['max']:9.3g}" if q in per_q else
                                        f"{'-':>9s}" for q in shown), flush=True)
    print(f"reference_uncertainty: {len(configs)} configurations, "
          f"{sum(len(r) for r in sweep['records'].values())} solves, {sweep['seconds']:.0f} s "
          f"-> {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    from .outputs import exit_status
    sys.exit(exit_status(main))
