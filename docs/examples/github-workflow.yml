# rvd's regression gate on GitHub Actions (docs/ci.md, "CI recipe"). Copy to .github/workflows/rvd-check.yml.
name: rvd check

on:
  push:
    branches: [main]
  pull_request:

permissions:
  contents: read
  pull-requests: write   # to post check.md on the pull request

jobs:
  check:
    runs-on: ubuntu-24.04
    timeout-minutes: 60
    env:
      PYOPENGL_PLATFORM: egl          # headless rendering through EGL with Mesa's llvmpipe
      RVD_CACHE_DIR: .rvd-cache       # the drive cache (harness/check/cache.py)
      # The CPU build of torch (the set-up installs torch==2.13.0; from PyPI alone that is a CUDA build of GBs).
      PIP_EXTRA_INDEX_URL: https://download.pytorch.org/whl/cpu
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Mesa (EGL, llvmpipe) for headless rendering
        run: sudo apt-get update && sudo apt-get install -y libegl1 libgl1-mesa-dri libgles2
      - name: Cache the venv
        uses: actions/cache@v4
        with:
          path: .venv
          key: venv-${{ runner.os }}-py3.11-${{ hashFiles('pyproject.toml', 'constraints.txt', 'scripts/setup.sh') }}
      - name: Cache the drives
        uses: actions/cache@v4
        with:
          path: .rvd-cache
          # The cache's own keys cover the code that makes a drive: an older cache restored here never
          # serves a stale drive, it only saves the ones that are still current.
          key: rvd-drives-${{ hashFiles('sim/**/*.py', 'sensors/**/*.py', 'harness/*.py', 'rvd/*.py', 'scenarios/**') }}
          restore-keys: rvd-drives-
      - name: Set up (the README's set-up command)
        run: bash scripts/setup.sh
      - name: The regression gate
        run: .venv/bin/rvd check suites/smoke.toml --baseline suites/smoke.baseline.npz --out check-out
      - name: Keep check.md
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: rvd-check
          path: |
            check-out/check.md
            check-out/check.json
      - name: Post check.md
        if: always()
        env:
          GH_TOKEN: ${{ github.token }}
        run: |
          test -f check-out/check.md || exit 0
          cat check-out/check.md >> "$GITHUB_STEP_SUMMARY"
          if [ "${{ github.event_name }}" = "pull_request" ]; then
            gh pr comment "${{ github.event.pull_request.number }}" --body-file check-out/check.md
          fi
