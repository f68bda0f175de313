"""The 3D plane-strain check (``studies.plane_strain_check``) as a cached command.

    python -m foamsim.plane_strain_check --out FILE.json [--force] [--quick]

When FILE exists with the current sources' code_hash it prints "cached" and exits.
"""
from __future__ import annotations

import json
import sys
import time


def main(argv=None) -> int:
    import argparse
    from studies.plane_strain_check import code_hash, run_study
    from spring_model.errors import ConvergenceError
    from .outputs import cached_record, check_output_file, write_text
    from .options import FORCE
    ap = argparse.ArgumentParser(prog="python -m foamsim.plane_strain_check", parents=[FORCE])
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true", help="3 levels, coarse mesh only")
    a = ap.parse_args(argv)
    out = check_output_file(a.out)
    h = code_hash()
    if not a.force and cached_record(out, lambda r: r.get("code_hash") == h):
        print(f"plane_strain_check: cached ({out}, code_hash {h[:12]})", file=sys.stderr)
        return 0

    def progress(msg):
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)
    try:
        rec = run_study(quick=a.quick, progress=progress)
    except (ValueError, ConvergenceError) as e:
        print(f"plane_strain_check: error: {e}", file=sys.stderr)
        return 2
    write_text(out, json.dumps(rec, indent=1) + "\n")
    progress(f"wrote {out} in {rec['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    from .outputs import exit_status
    sys.exit(exit_status(main))
