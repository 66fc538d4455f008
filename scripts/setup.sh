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
# with no torch installed, would pull a CUDA build of several GB. pip takes it from this machine's
# disk (uv does not look there); its bytecode is compiled below, on both cores.
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
    pip_install --no-compile -c constraints.txt torch==2.13.0
fi
# constraints.txt pins every package to the version the suite last passed with (bash scripts/lock.sh
# refreshes it), so a fresh machine installs what was tested. uv installs them (about 30 s from a
# cold cache, bytecode included, where pip took 105 s); without uv, pip does.
if [ ! -x .venv/bin/uv ]; then  # (not pip_install: a failure here falls back to pip below)
    .venv/bin/pip install --quiet --disable-pip-version-check -c constraints.txt uv >/dev/null 2>&1 || true
fi
if ! { [ -x .venv/bin/uv ] && .venv/bin/uv pip install --quiet --compile-bytecode --python .venv/bin/python \
        -c constraints.txt -e '.[test]'; }; then
    [ -x .venv/bin/uv ] && echo "setup: uv could not install the packages; pip installs them" >&2
    pip_install -c constraints.txt -e '.[test]'
fi
# Bytecode for torch (installed without) and for the project's own packages: where the environment
# sets PYTHONDONTWRITEBYTECODE, as these machines do, every process would compile them again on import
# (the suite starts hundreds: `rvd` commands, Ray workers, DDP ranks).
# (One torch test helper is written for Python 3.12 and does not compile: left out.)
.venv/bin/python -m compileall -q -j 0 -x 'py312_intrinsics' .venv/lib/python3*/site-packages/torch \
    rvd sim sensors harness >/dev/null
.venv/bin/python -c "import rvd, sim, sensors, torch, pyrender, libsumo, highway_env" \
    || { echo "setup: the installed environment does not import" >&2; exit 1; }
