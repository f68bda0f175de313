"""Shared test set-up. A required package that is missing fails the run loudly (no silent
skips: see shared/ENVIRONMENT.md)."""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
