#!/usr/bin/env bash
# Set up (venv with the dev extra) and run the whole test suite on every core (pytest-xdist).
# Arguments go to pytest: `bash scripts/test.sh -m "not slow"` is the quick subset (about a minute),
# `bash scripts/test.sh -n 0 -k design` one process.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh dev
# Byte-compile the package once: the suite starts hundreds of processes that import it (CLI commands, FMU hosts,
# campaign workers), and where PYTHONDONTWRITEBYTECODE is set each would compile every module again (0.3-0.5 s).
.venv/bin/python -m compileall -q fdi >/dev/null
.venv/bin/python scripts/warm_kernels.py   # the Numba kernels into their disk cache, once (its docstring says why)
# --dist worksteal: test by test, an idle worker taking queued tests from the other (tests wait on timeouts and
# child processes: a whole module per worker left one idle for minutes); the FMUs are built once per run for both
# (tests/conftest.py, fmu_dir)
.venv/bin/python -m pytest -n auto --dist worksteal "$@"
