#!/usr/bin/env bash
# Set up everything (idempotent) and run the whole test suite; with no arguments also the
# mutation check (scripts/mutation_check.py: each mutant must fail its named tests) and the
# lint (ruff).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pytest "$@"
if [ "$#" -eq 0 ]; then
    .venv/bin/python scripts/mutation_check.py
    .venv/bin/ruff check .
fi
