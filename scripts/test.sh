#!/usr/bin/env bash
# Set up (venv with the dev extra) and run the whole test suite on every core (pytest-xdist).
# Arguments go to pytest: `bash scripts/test.sh -m "not slow"` is the quick subset (about a minute),
# `bash scripts/test.sh -n 0 -k design` one process.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh dev
.venv/bin/python -m pytest -n auto "$@"
