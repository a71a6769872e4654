#!/usr/bin/env bash
# The main job: set up, build the FMUs, co-simulate the paper's seven fault scenarios and write the report.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh
out=${1:-out/paper}
.venv/bin/fdi demo --out "$out"
echo "report written to $out"
