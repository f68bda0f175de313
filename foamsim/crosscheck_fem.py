"""The FEM cross-release check (``studies.fem_crosscheck``) as a command.

    python -m foamsim.crosscheck_fem --out FILE.json [--fresh] [--write-meshes DIR]

Solves the shipped-mesh cases (and, with ``--fresh``, the freshly meshed ones) and writes
the record that ``tests/fem_reference/test_fem_cross_release.py`` compares with the
committed Debian 12 record; ``--write-meshes`` first re-meshes the cases with this gmsh.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv=None) -> int:
    import argparse
    from studies import fem_crosscheck as crosscheck
    ap = argparse.ArgumentParser(prog="python -m foamsim.crosscheck_fem",
                                 description="FEM answers on the shipped meshes (and fresh "
                                             "ones) for the cross-release check")
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--fresh", action="store_true", help="also solve on freshly meshed cases")
    ap.add_argument("--write-meshes", metavar="DIR",
                    help="first mesh every case into DIR and solve on those meshes")
    a = ap.parse_args(argv)
    mesh_dir = None
    if a.write_meshes:
        crosscheck.write_meshes(a.write_meshes)
        mesh_dir = a.write_meshes
    rec = crosscheck.run(mesh_dir, fresh=a.fresh,
                         progress=lambda m: print(m, file=sys.stderr, flush=True))
    out = Path(a.out)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(json.dumps(rec, indent=1) + "\n")
    tmp.replace(out)
    print(f"crosscheck: {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
