#!/usr/bin/env bash
# Set up (scripts/setup.sh), lint with ruff, run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
export PYOPENGL_PLATFORM=egl
# Two pytest workers (pytest-xdist), each test file whole to one worker, so module fixtures (the
# end-to-end study, the SUMO runs) are built once: much of the suite waits on single-threaded
# simulators and child processes, and one process kept the 2 cores about half idle.
# RVD_TEST_WORKERS=0 runs everything in this one process.
# One OpenMP (torch) thread per process: two workers with two threads each oversubscribed the
# 2 cores (the suite took 21 min; with one thread, 14.4 min, the end-to-end study 359 s, not 508).
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
# One drive cache for the whole suite (harness/check/cache.py, docs/ci.md): a drive the regression gate, the
# pytest plugin's fixtures and the end-to-end study need is recorded once, by whichever worker asks first.
export RVD_CACHE_DIR=${RVD_CACHE_DIR:-$PWD/.rvd-cache}
exec .venv/bin/python -m pytest -n "${RVD_TEST_WORKERS:-2}" --dist loadfile --no-loadscope-reorder "$@"
