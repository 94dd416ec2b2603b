#!/usr/bin/env bash
# Set up on a fresh machine and run the tests: the layering contracts, lint, format and type
# checks, then pytest. `--fast` runs the unit tier only (no socket, no process; under a minute);
# other arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
fast=0
args=()
for a in "$@"; do
    if [ "$a" = "--fast" ]; then fast=1; else args+=("$a"); fi
done
[ "$fast" -eq 1 ] || bash scripts/system-deps.sh
bash scripts/setup.sh test
.venv/bin/lint-imports
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
if [ "$fast" -eq 1 ]; then
    exec .venv/bin/python -m pytest -m "unit and not slow" ${args[@]+"${args[@]}"}
fi
exec .venv/bin/python -m pytest ${args[@]+"${args[@]}"}
