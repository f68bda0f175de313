#!/usr/bin/env bash
# Set up everything (idempotent) and run the main job: results/ with figures and an index.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/foamsim demo --out "${1:-results}"
