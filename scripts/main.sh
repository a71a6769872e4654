#!/usr/bin/env bash
# The main job: set up, then co-simulate the paper's seven fault scenarios and write the report.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh
out=${1:-out/paper}
if .venv/bin/fdi demo --help >/dev/null 2>&1; then
  .venv/bin/fdi demo --out "$out"
else
  .venv/bin/fdi paper --out "$out"
fi
echo "report written to $out"
