#!/usr/bin/env bash
# Set up the project in ./.venv: Python 3.11, the CPU build of torch, then the package
# with its test extras. Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi

# pip, quietly; on failure its output is shown (less the local index's noise about missing folders).
pip_install() {
    local log
    log=$(mktemp)
    if ! .venv/bin/pip install --quiet --disable-pip-version-check "$@" >"$log" 2>&1; then
        grep -v "^WARNING: Location" "$log" >&2
        rm -f "$log"
        echo "setup: pip install $* failed" >&2
        exit 1
    fi
    rm -f "$log"
}

# The CPU build first: the package's own requirement is a plain range (torch>=2.2,<3) that,
# with no torch installed, would pull a CUDA build of several GB.
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
    pip_install -c constraints.txt torch==2.13.0
fi
# constraints.txt pins every package to the version the suite last passed with (bash scripts/lock.sh
# refreshes it), so a fresh machine installs what was tested.
pip_install -c constraints.txt -e '.[test]'
.venv/bin/python -c "import rvd, sim, sensors, torch, pyrender, libsumo, highway_env" \
    || { echo "setup: the installed environment does not import" >&2; exit 1; }
