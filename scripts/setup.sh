#!/usr/bin/env bash
# Create ./.venv and install kilnd into it (editable) with the given extras, e.g. `setup.sh test`.
# Installs again only when pyproject.toml or the extras change, so a second run needs no network.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-}"
python3 -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
    || { echo "kilnd needs Python >= 3.11 (found $(python3 --version 2>&1))" >&2; exit 1; }
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv || { echo "python3 -m venv failed: install the venv module (Debian: python3-venv)" >&2; exit 1; }
fi
stamp=".venv/.kilnd-installed"
want="$(cat pyproject.toml setup.py | sha256sum | cut -d' ' -f1) [$extras]"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e ".${extras:+[$extras]}"
    echo "$want" > "$stamp"
fi
