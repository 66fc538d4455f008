#!/usr/bin/env bash
# Refresh constraints.txt, the exact versions scripts/setup.sh installs, from the working .venv.
# Run it after the suite passes with newer packages (e.g. after `pip install -U ...` in .venv):
#   bash scripts/lock.sh && bash scripts/test.sh
# The package itself (pyproject.toml) keeps its version ranges for users who install it elsewhere.
set -euo pipefail
cd "$(dirname "$0")/.."
{
    echo "# The exact versions the test suite last passed with; scripts/setup.sh installs with -c this file."
    echo "# Refresh with: bash scripts/lock.sh (from a .venv whose suite passes)."
    # The CPU build's local label (+cpu) is dropped: 'torch==2.13.0' matches it, and the same line
    # works where only the plain wheel exists.
    .venv/bin/pip freeze --exclude-editable --disable-pip-version-check | grep -v '^rvd[= @]' | sed -E 's/\+cpu$//'
} > constraints.txt.tmp
mv constraints.txt.tmp constraints.txt
echo "wrote constraints.txt ($(grep -vc '^#' constraints.txt) packages)"
