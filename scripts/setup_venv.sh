#!/usr/bin/env bash
# Create (or reuse) the project venv in .venv and install fdi with the given extras.
# Usage: scripts/setup_venv.sh [extras]     e.g. scripts/setup_venv.sh dev
# The install goes through uv (from PyPI, into the venv itself; with the bytecode compiled as pip does, a fresh venv
# takes about 30 s here against pip's 70 s)
# and falls back to pip where uv cannot be had.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
extras=${1:-}
target="."
if [ -n "$extras" ]; then
  target=".[$extras]"
fi
if .venv/bin/python -m pip install --quiet --disable-pip-version-check uv >/dev/null 2>&1 \
   && .venv/bin/python -m uv pip install --quiet --python .venv/bin/python --upgrade pip \
   && .venv/bin/python -m uv pip install --quiet --compile-bytecode --python .venv/bin/python -e "$target"; then
  exit 0
fi
echo "setup_venv: uv did not install; using pip" >&2
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e "$target"
