"""``python -m foamsim``: the command line."""
from foamsim.cli import entry

entry()
