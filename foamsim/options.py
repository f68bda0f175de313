"""Options that several commands take, each defined once as an argparse parent parser
(``parents=[...]``; a parser lists its parents' options before its own). ``parent`` makes
one; the parents here are the developer tools' (``python -m foamsim.X``, docs/cli.md), the
subcommands' are in ``cli`` beside their argument types."""
from __future__ import annotations

import argparse


def parent(*flags, **kw) -> argparse.ArgumentParser:
    """A parent parser holding one option (``add_argument(*flags, **kw)``)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument(*flags, **kw)
    return p


FORCE = parent("--force", action="store_true", help="recompute even if cached")
WORKERS = parent("--workers", type=int, default=2)
MESH_SIZE = parent("--mesh-size", type=float, default=1.0)
LEVEL = parent("--level", type=float, default=0.5)
