#!/usr/bin/env bash
# The GPU path seen working (issue 18), from a fresh checkout on a GPU machine, in at most ~10 minutes:
#
#   bash scripts/gpu_check.sh            # results in $OUT (if set) or ./gpu-check/: gpu_check.log, summary.txt
#
#   1. set-up: a venv whose torch sees CUDA. Taken as found if .venv has one; else a python on the machine
#      whose torch has CUDA (a CUDA image, conda) lends it through --system-site-packages and the rest is
#      installed beside it; else a CUDA build of torch==2.13.0 is installed from PyPI (Linux wheels are CUDA
#      builds; download.pytorch.org's cu128/cu126 indexes as fallbacks), then scripts/setup.sh as usual.
#   2. the CUDA tests (CPU against CUDA on the same batches, mixed precision, DDP on 2 GPUs where present);
#   3. benchmarks/bench_train.py --device cuda at 640x256 batch 16: images/s and the ratio to the bare
#      ResNet-18, fp32 and mixed precision, and the DataLoader with 6 workers beside the step;
#   4. a two-process DDP run (rvd train --nproc 2) where the machine has two GPUs, and one process beside it;
#   5. rvd run ci-tiny --config paper --variants concat --iterations 500 (simulation, labelling, training on
#      the GPU, evaluation), with whatever time is left.
# Every step runs under `timeout` against one total budget (GPU_CHECK_BUDGET_S, default 570 s); a step that
# does not fit in what is left is skipped and says so. The exit code is that of the first failed step.
set -uo pipefail
cd "$(dirname "$0")/.."

BUDGET_S=${GPU_CHECK_BUDGET_S:-570}
RESULTS=${OUT:-gpu-check}
mkdir -p "$RESULTS"
LOG="$RESULTS/gpu_check.log"
SUMMARY="$RESULTS/summary.txt"
: >"$LOG"
: >"$SUMMARY"
T0=$SECONDS
FAILED=0
export PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl}
export PIP_DISABLE_PIP_VERSION_CHECK=1

left() { echo $((BUDGET_S - (SECONDS - T0))); }
say() { echo "$*" | tee -a "$LOG" >>"$SUMMARY"; }

# step NAME MIN_SECONDS COMMAND...: run COMMAND with what is left of the budget (skipped below MIN_SECONDS).
step() {
    local name=$1 need=$2 t rc
    shift 2
    local l
    l=$(left)
    if ((l < need)); then
        say "SKIPPED $name: ${l} s left of the budget, it needs ${need} s"
        return 0
    fi
    echo "=== $name ($(date +%T), ${l} s left)" | tee -a "$LOG"
    t=$SECONDS
    timeout --kill-after=15 "$l" "$@" >>"$LOG" 2>&1
    rc=$?
    if ((rc == 0)); then
        say "ok     $name ($((SECONDS - t)) s)"
    else
        say "FAILED $name: exit $rc after $((SECONDS - t)) s$( ((rc == 124)) && echo ' (out of time)')"
        ((FAILED == 0)) && FAILED=$rc
    fi
    return $rc
}

cuda_python() {  # a python whose torch sees a GPU
    "$1" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" >/dev/null 2>&1
}

setup() {
    if [ -x .venv/bin/python ] && cuda_python .venv/bin/python; then
        echo "setup: .venv has a CUDA torch"
    else
        local py="" cand
        for cand in python3.11 python3 /opt/conda/bin/python /usr/bin/python3; do
            if command -v "$cand" >/dev/null 2>&1 && cuda_python "$cand" \
                && "$cand" -c "import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)"; then
                py=$(command -v "$cand")
                break
            fi
        done
        if [ -n "$py" ]; then  # the machine's own CUDA torch, seen from the venv
            echo "setup: using the CUDA torch of $py"
            rm -rf .venv
            "$py" -m venv --system-site-packages .venv || return 1
        else
            py=$(command -v python3.11 || command -v python3)
            [ -x .venv/bin/python ] || "$py" -m venv .venv || return 1
            if ! cuda_python .venv/bin/python; then
                echo "setup: installing a CUDA build of torch==2.13.0"
                .venv/bin/pip uninstall -y -q torch >/dev/null 2>&1
                .venv/bin/pip install -q torch==2.13.0 \
                    || .venv/bin/pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cu128 \
                    || .venv/bin/pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126 \
                    || return 1
            fi
        fi
    fi
    # the rest at the tested versions, torch left as it is (the constraints pin the CPU build's version)
    grep -v '^torch==' constraints.txt >"$RESULTS/constraints-gpu.txt"
    .venv/bin/pip install -q -c "$RESULTS/constraints-gpu.txt" -e '.[test]' || return 1
    .venv/bin/python -c "import torch; print('torch', torch.__version__, 'CUDA', torch.version.cuda, \
'devices', [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())], \
'bf16', torch.cuda.is_bf16_supported())"
    cuda_python .venv/bin/python
}

if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi -L >/dev/null 2>&1; then
    say "no NVIDIA GPU here (nvidia-smi -L fails): nothing to check"
    exit 1
fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG" \
    | sed 's/^/GPU    /' >>"$SUMMARY"
NGPU=$(nvidia-smi -L | wc -l)

step "set-up (venv with a CUDA torch)" 60 bash -c "$(declare -f cuda_python setup); RESULTS='$RESULTS' setup" \
    || { say "set-up failed: see $LOG"; exit 1; }
PY=.venv/bin/python
grep -m1 '^torch ' "$LOG" | sed 's/^/       /' >>"$SUMMARY"

step "CUDA tests" 60 "$PY" -m pytest -q -p no:cacheprovider tests/rvd/test_train.py tests/rvd/test_ddp.py -k cuda -rs

step "bench_train --device cuda (640x256, batch 16, fp32 and mixed precision, loader 6 workers)" 90 \
    "$PY" benchmarks/bench_train.py --device cuda --sizes 640x256 --batch 16 --rounds 10 \
    --precision fp32 "$("$PY" -c 'import torch; print("bf16" if torch.cuda.is_bf16_supported() else "fp16")')" \
    --loader 6
grep -E 'img/s' "$LOG" | grep -E '640x256' | sed 's/^/       /' >>"$SUMMARY"

# A synthetic dataset at the paper's size for the DDP run (no simulation needed).
DS="$RESULTS/ddp-dataset"
if ((NGPU >= 2)); then
    step "synthetic 640x256 dataset" 30 "$PY" -c "
import sys; sys.path[:0] = ['.', 'tests/rvd']
from pathlib import Path
from test_train import write_dataset
import shutil; shutil.rmtree('$DS', ignore_errors=True)
write_dataset(Path('$DS'), n=(64, 4, 4), w=640, h=256)"
    for n in 1 2; do
        rm -rf "$RESULTS/ddp-$n" "$RESULTS/ddp-$n.partial"
        step "rvd train --nproc $n (paper setting, 200 iterations)" 60 \
            "$PY" -m rvd train "$DS" --out "$RESULTS/ddp-$n" --config paper --iterations 200 --nproc "$n" --no-progress
        [ -f "$RESULTS/ddp-$n/log.jsonl" ] && say "       $n process(es): $(tail -1 "$RESULTS/ddp-$n/log.jsonl")"
    done
else
    say "SKIPPED two-process DDP: this machine has $NGPU GPU"
fi

rm -rf "$RESULTS/study"
step "rvd run ci-tiny --config paper --variants concat --iterations 500" 240 \
    .venv/bin/rvd run ci-tiny --out "$RESULTS/study" --config paper --variants concat --iterations 500
if [ -f "$RESULTS/study/report/report.md" ]; then
    grep -A6 -E 'Table II|Table III' "$RESULTS/study/report/report.md" | sed 's/^/       /' >>"$SUMMARY"
    tail -1 "$RESULTS/study/runs/concat/log.jsonl" | sed 's/^/       concat at 500: /' >>"$SUMMARY"
fi

say "total $((SECONDS - T0)) s of a budget of $BUDGET_S s"
cat "$SUMMARY"
exit "$FAILED"
