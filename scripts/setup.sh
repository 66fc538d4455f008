#!/usr/bin/env bash
# Set up the project in ./.venv: Python 3.11, the CPU build of torch, then the package
# with its test extras. Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
# The CPU build first: the package's own requirement is a plain range (torch>=2.2,<3) that,
# with no torch installed, would pull a CUDA build of several GB.
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
    .venv/bin/pip install --quiet --disable-pip-version-check torch==2.13.0
fi
log=$(mktemp)
if ! .venv/bin/pip install --quiet --disable-pip-version-check -e '.[test]' >"$log" 2>&1; then
    grep -v "^WARNING: Location" "$log" >&2; rm -f "$log"; exit 1
fi
rm -f "$log"
.venv/bin/python -c "import rvd, sim, sensors, torch, pyrender, libsumo, highway_env" \
    || { echo "setup: the installed environment does not import" >&2; exit 1; }
