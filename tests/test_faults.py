"""Fault tests: ``rvd simulate``, ``rvd label`` and ``rvd train`` killed (SIGKILL, SIGINT) after a seeded
random delay, then rerun (:mod:`tests.faults`): the result is complete and identical to an uninterrupted
run, or refused in one line and identical after ``--force``; what a killed run leaves is never accepted as
complete by its reader.

Each command has one uninterrupted reference run (module-scoped, a subprocess like the others) and two
faults, SIGKILL and SIGINT, at delays drawn from seeds as fractions of the reference's wall time; the two
faults of a command run side by side (each is one process at a time, and CI has two cores). The inputs
chain: the simulated drive (ci-tiny, 2 s) is labelled, the dataset is trained on (a tiny config: 6
iterations of batch 2 at 160x64, a checkpoint every 2).
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from faults import FaultOutcome, interrupt_and_rerun, kill_delay_s, run_rvd, tree_digests

from rvd.dataset import open_dataset
from rvd.drive import open_drive
from rvd.training import load_trained_model

#: (seed of the delay, signal) of each command's two faults.
FAULTS = ((11, signal.SIGKILL), (12, signal.SIGINT))

TINY_TRAIN = ('iterations = 6\nbatch_size = 2\nnum_workers = 0\ncheckpoint_every = 2\nlog_every = 1\n'
              'device = "cpu"\n[model]\ninput_width_px = 160\ninput_height_px = 64\n')


@dataclass(frozen=True)
class Reference:
    """An uninterrupted run: its command line (without ``--out``), its output and its wall-clock seconds."""

    args: tuple[str, ...]
    out: Path
    wall_s: float


@pytest.fixture(scope="module")
def env() -> dict[str, str]:
    # One intra-op thread everywhere: the same arithmetic in every run (and no oversubscribed cores).
    return {**os.environ, "PYOPENGL_PLATFORM": "egl", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _reference(root: Path, args: tuple[str, ...], name: str, env: dict[str, str]) -> Reference:
    out = root / name
    proc, wall = run_rvd([*args, "--out", str(out)], env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return Reference(args=args, out=out, wall_s=wall)


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("faults")


@pytest.fixture(scope="module")
def simulated(root: Path, env: dict[str, str]) -> Reference:
    return _reference(root, ("simulate", "ci-tiny", "--seconds", "2", "--quiet"), "drive", env)


@pytest.fixture(scope="module")
def labelled(root: Path, simulated: Reference, env: dict[str, str]) -> Reference:
    return _reference(root, ("label", str(simulated.out), "--quiet"), "dataset", env)


@pytest.fixture(scope="module")
def trained(root: Path, labelled: Reference, env: dict[str, str]) -> Reference:
    config = root / "tiny.toml"
    config.write_text(TINY_TRAIN)
    return _reference(root, ("train", str(labelled.out), "--config", str(config), "--no-progress"), "run", env)


def _faults(ref: Reference, name: str, reader: Callable[[Path], Any], env: dict[str, str],
            compare: Callable[[Path, Path], None] | None = None, window: tuple[float, float] = (0.3, 0.95)
            ) -> list[FaultOutcome]:
    """Both faults of one command, side by side; each into its own folder beside the reference."""
    def one(fault: tuple[int, signal.Signals]) -> FaultOutcome:
        seed, sig = fault
        out = ref.out.with_name(f"{name}-{sig.name}")
        delay = kill_delay_s(seed, window[0] * ref.wall_s, window[1] * ref.wall_s)
        extra = {} if compare is None else {"compare": compare}
        return interrupt_and_rerun([*ref.args, "--out", str(out)], out, ref.out, sig=sig, delay_s=delay,
                                   reader=reader, env=env, **extra)

    with ThreadPoolExecutor(max_workers=len(FAULTS)) as pool:
        outcomes = list(pool.map(one, FAULTS))
    # The faults must have hit running commands (a delay past the end tests nothing).
    assert any(o.interrupted for o in outcomes), outcomes
    return outcomes


def test_simulate_killed_and_rerun_gives_the_same_drive(simulated: Reference, env: dict[str, str]) -> None:
    for o in _faults(simulated, "drive", open_drive, env):
        if not o.complete:  # killed before the drive was complete: the rerun removes DIR.partial
            assert o.rerun_returncode == 0 and not o.forced, o
        else:  # complete before the signal: the rerun refuses to replace it without --force
            assert o.forced and "--force" in o.rerun_stderr, o


def test_label_killed_and_rerun_gives_the_same_dataset(labelled: Reference, env: dict[str, str]) -> None:
    for o in _faults(labelled, "dataset", open_dataset, env):
        if not o.complete:
            assert o.rerun_returncode == 0 and not o.forced, o
        else:
            assert o.forced and "--force" in o.rerun_stderr, o


def _tensors_equal(a: Any, b: Any, where: str) -> None:
    """``a`` and ``b`` (state dicts, checkpoints: nested dicts, lists, tensors, numbers) are equal; tensors bit
    for bit."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _tensors_equal(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert isinstance(b, list | tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _tensors_equal(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):  # the RNG states of a checkpoint
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b), where
    else:
        assert type(a) is type(b) and a == b, where


def _log_rows(run: Path) -> list[dict[str, Any]]:
    rows = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k != "images_per_s"} for r in rows]  # the measured speed differs


#: Checkpoint entries that differ between any two runs, interrupted or not: the process-global numpy and
#: Python RNG states, unseeded in each process (batches are keyed, so the weights never depend on them).
_PROCESS_RNGS = ("numpy", "python")


def assert_same_training(out: Path, reference: Path) -> None:
    """The same trained run: every file byte-identical (model.pt, run.json, ...) but three. The log carries its
    measured speed (its rows are compared without it) and the manifest hashes the log; the checkpoint holds
    the process-global RNG states (:data:`_PROCESS_RNGS`), so its model, optimiser, iteration and torch RNG
    are compared tensor for tensor, bit for bit."""
    got, want = tree_digests(out), tree_digests(reference)
    assert sorted(got) == sorted(want)
    differ = {k for k in want if got[k] != want[k]} - {"log.jsonl", "manifest.json", "checkpoints/last.pt"}
    assert not differ, f"files that differ from the uninterrupted run: {sorted(differ)}"
    a, b = (torch.load(p / "checkpoints" / "last.pt", map_location="cpu", weights_only=False) for p in (out, reference))
    for key in _PROCESS_RNGS:
        a["rng"].pop(key), b["rng"].pop(key)
    _tensors_equal(a, b, "checkpoints/last.pt")
    assert _log_rows(out) == _log_rows(reference)


def test_train_killed_and_resumed_reaches_the_same_weights(trained: Reference, env: dict[str, str]) -> None:
    for o in _faults(trained, "run", load_trained_model, env, compare=assert_same_training, window=(0.5, 0.95)):
        # killed: resumed from RUN.partial's last checkpoint; complete before the signal: left as it is
        assert o.rerun_returncode == 0 and not o.forced, o
