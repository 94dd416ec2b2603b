#!/usr/bin/env bash
# Set up on a fresh machine and run the whole test suite: the layering contract, then pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/system-deps.sh
bash scripts/setup.sh test
.venv/bin/lint-imports
exec .venv/bin/python -m pytest "$@"
