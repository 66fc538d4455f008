#!/usr/bin/env bash
# Set up (scripts/setup.sh), lint with ruff, run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
export PYOPENGL_PLATFORM=egl
exec .venv/bin/python -m pytest "$@"
