"""The FEM mesh-convergence study (``studies.fem_convergence``) as a command.

    python -m foamsim.convergence_fem [--layout sheet:2x1] [--level 0.5] [--h 1.0]

prints its JSON record (per-mesh dofs, observed orders, error estimates).
"""
from __future__ import annotations

import json
import sys


def main(argv=None) -> int:
    import argparse
    from studies.fem_convergence import convergence_study
    from .options import LEVEL
    ap = argparse.ArgumentParser(prog="python -m foamsim.convergence_fem", parents=[LEVEL])
    ap.add_argument("--layout", default="sheet:2x1")
    ap.add_argument("--h", type=float, default=1.0)
    a = ap.parse_args(argv)
    r = convergence_study(a.layout, a.level, a.h)
    print(json.dumps({k: v for k, v in r.items() if k != "strains"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
