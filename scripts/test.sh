#!/usr/bin/env bash
# Set up (venv with the dev extra) and run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh dev
.venv/bin/python -m pytest "$@"
