"""Options that several commands take, each defined once as an argparse parent parser
(``parents=[...]``; a parser lists its parents' options before its own). ``parent`` makes
one; the subcommands' parents are in ``cli`` beside their argument types."""
from __future__ import annotations

import argparse


def parent(*flags, **kw) -> argparse.ArgumentParser:
    """A parent parser holding one option (``add_argument(*flags, **kw)``)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument(*flags, **kw)
    return p
