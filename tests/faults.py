"""Fault injection for the commands' tests: start a command, kill it, rerun it, compare.

:func:`interrupt_and_rerun` starts ``rvd ARGS...`` as a subprocess in a session of its own
(``start_new_session=True``: it leads a new process group, so a signal sent to that group reaches the
command and its children, say a DataLoader worker or the SUMO process, and never the test runner),
waits a delay drawn from ``numpy.random.default_rng(seed)``, sends SIGKILL or SIGINT to the group,
waits for it, and then checks the three things a writer of a manifest-last folder promises:

1. what the killed run left is never accepted as complete: the folder's reader (``open_drive``,
   ``open_dataset``, ``load_trained_model``) either refuses it with a :class:`rvd.errors.DataError` or
   it is the complete, identical output (the kill came after the command had finished);
2. the rerun, without a kill, either finishes with an output identical to the uninterrupted
   reference run, or refuses in one line with exit status != 0, and then a ``--force`` rerun is
   identical;
3. nothing is left beside the output that looks complete (``OUT.partial`` is refused by the reader).

"Identical" is :func:`tree_digests` equality (every file byte for byte) unless the caller passes its
own comparison (a training run's log carries its measured speed, so its tensors and log rows are
compared instead).
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rvd.errors import DataError

#: Seconds a command may take to finish or to die after its signal before the test fails.
TIMEOUT_S = 300.0


def rvd_command(args: Sequence[str]) -> list[str]:
    """The command line that runs ``rvd ARGS...`` with this interpreter."""
    return [sys.executable, "-m", "rvd.cli", *args]


def run_rvd(args: Sequence[str], *, env: dict[str, str] | None = None
            ) -> tuple[subprocess.CompletedProcess[str], float]:
    """Run ``rvd ARGS...`` to its end; (the finished process, its wall-clock seconds)."""
    start = time.perf_counter()
    proc = subprocess.run(rvd_command(args), capture_output=True, text=True, env=env, timeout=TIMEOUT_S,
                          check=False)
    return proc, time.perf_counter() - start


def tree_digests(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root``, keyed by its path relative to ``root`` (POSIX)."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def assert_identical_trees(out: Path, reference: Path) -> None:
    """Every file of ``out`` is byte-identical to the same file of ``reference``, and no file is missing or extra."""
    got, want = tree_digests(out), tree_digests(reference)
    assert sorted(got) == sorted(want), (sorted(set(got) ^ set(want)))
    differ = [k for k in want if got[k] != want[k]]
    assert not differ, f"files that differ from the uninterrupted run: {differ}"


def kill_delay_s(seed: int, low_s: float, high_s: float) -> float:
    """The delay before the signal: uniform in [low_s, high_s), drawn from ``default_rng(seed)``."""
    return float(np.random.default_rng(seed).uniform(low_s, high_s))


@dataclass(frozen=True)
class FaultOutcome:
    """What one :func:`interrupt_and_rerun` saw.

    ``delay_s`` the delay drawn; ``interrupted`` whether the signal reached a running command (False: it
    had finished first); ``killed_returncode`` its exit status (negative: the signal's number, as
    subprocess reports a death by signal; 130: rvd's own exit after Ctrl-C); ``left`` what was at OUT and
    OUT.partial after it (their names); ``complete`` whether the reader accepted OUT after the kill (then it
    was identical to the reference: the signal came after the output was finished); ``rerun_returncode``
    the first rerun's exit status and ``rerun_stderr`` its stderr; ``forced`` whether a ``--force`` rerun
    was needed."""

    delay_s: float
    interrupted: bool
    killed_returncode: int
    left: tuple[str, ...]
    complete: bool
    rerun_returncode: int
    rerun_stderr: str
    forced: bool


def start_and_signal(args: Sequence[str], sig: signal.Signals, delay_s: float, *,
                     env: dict[str, str] | None = None) -> tuple[bool, int]:
    """Start ``rvd ARGS...`` in a new session, send ``sig`` to its process group after ``delay_s``.

    Returns (whether it was still running when signalled, its exit status)."""
    proc = subprocess.Popen(rvd_command(args), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                            start_new_session=True)
    try:
        proc.wait(timeout=delay_s)
        return False, proc.returncode
    except subprocess.TimeoutExpired:
        pass
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:  # it finished between the wait and the signal
        return False, proc.wait()
    try:
        code = proc.wait(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise AssertionError(f"rvd {' '.join(args)}: still running {TIMEOUT_S:g} s after {sig.name}") from None
    return True, code


def _partial(out: Path) -> Path:
    return out.with_name(out.name + ".partial")


def interrupt_and_rerun(args: Sequence[str], out: Path, reference: Path, *, sig: signal.Signals, delay_s: float,
                        reader: Callable[[Path], Any],
                        compare: Callable[[Path, Path], None] = assert_identical_trees,
                        env: dict[str, str] | None = None, force_flag: str = "--force") -> FaultOutcome:
    """Kill ``rvd ARGS...`` (writing ``out``) with ``sig`` after ``delay_s``, check what it left, rerun it and
    compare the result with the uninterrupted ``reference`` (see the module docstring); the outcome.

    ``reader(path)`` opens an output as its users would, raising :class:`DataError` for one that is not
    complete; ``compare(out, reference)`` asserts that ``out`` is the reference's result."""
    assert not out.exists() and not _partial(out).exists(), f"{out}: must not exist before the run"
    interrupted, code = start_and_signal(args, sig, delay_s, env=env)
    left = tuple(p.name for p in (out, _partial(out)) if p.exists())
    # 1. Never partial and accepted: OUT is either refused by its reader or already the complete result.
    accepted = True
    try:
        reader(out)
    except DataError:
        accepted = False
    if accepted:
        compare(out, reference)
    else:
        assert code != 0, f"exit status 0 but {out} is refused by its reader"
    if _partial(out).exists():  # a killed run's work in progress: never readable as complete
        try:
            reader(_partial(out))
        except DataError:
            pass
        else:
            raise AssertionError(f"{_partial(out)}: a killed run's partial folder is accepted by its reader")
    # 2. The rerun: complete and identical, or one line refusing it and a --force rerun identical.
    rerun, _ = run_rvd(args, env=env)
    forced = False
    if rerun.returncode != 0:
        lines = rerun.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in rerun.stderr, rerun.stderr[-2000:]
        assert lines[0].startswith("rvd "), lines[0]
        again, _ = run_rvd([*args, force_flag], env=env)
        assert again.returncode == 0, again.stderr[-2000:]
        forced = True
    compare(out, reference)
    reader(out)
    assert not _partial(out).exists(), f"{_partial(out)}: left behind by the rerun"
    return FaultOutcome(delay_s=delay_s, interrupted=interrupted, killed_returncode=code, left=left,
                        complete=accepted, rerun_returncode=rerun.returncode, rerun_stderr=rerun.stderr.strip(),
                        forced=forced)


__all__ = [
    "TIMEOUT_S",
    "FaultOutcome",
    "assert_identical_trees",
    "interrupt_and_rerun",
    "kill_delay_s",
    "run_rvd",
    "rvd_command",
    "start_and_signal",
    "tree_digests",
]
