"""Ctrl-C as a terminal sends it, at a chosen moment of a command: for the interrupt tests of ``rvd generate``
and ``rvd label --workers`` (issue 28: exit 130, no crash, no process left, nothing that looks complete).

A command is started in its own session (:func:`start`), so that its process group can be signalled as a
terminal signals it and every process it leaves can be found by session id afterwards
(:func:`tests.listening.session_processes`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from tests.listening import session_processes

#: Moments shared by the commands that start Ray: once numpy's core is loaded (the commands' modules are
#: importing), once Ray's core library is loaded (`import ray`), while Ray starts (its raylet is up and starts
#: Ray's agents while ray.init waits for it; "gcs-up", its GCS alone up, is earlier).
START_MOMENTS = ("imports", "import-ray", "raylet-up")
_LOADED = {"imports": "_multiarray_umath", "import-ray": "_raylet"}
_STARTED = {"gcs-up": "gcs_server", "raylet-up": "raylet"}
REPO = Path(__file__).resolve().parents[1]


def seeded_delay_s(moment: str, low: float = 0.7, high: float = 12.0) -> float:
    """The delay of a ``"seed-N"`` moment: uniform in [low, high] seconds, drawn from seed N."""
    return float(np.random.default_rng(int(moment.split("-", 1)[1])).uniform(low, high))


def start(args: Sequence[str]) -> subprocess.Popen:
    """``python -m rvd.cli ARGS`` in its own session, with SIGINT's default disposition.

    A suite started in the background by a non-interactive shell (`cmd &`) runs with SIGINT ignored, which
    exec keeps, so the child would never see the signal; a handled signal is reset to the default at exec.
    """
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return subprocess.Popen([sys.executable, "-m", "rvd.cli", *args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
    finally:
        signal.signal(signal.SIGINT, previous)


def await_moment(proc: subprocess.Popen, moment: str, reached: Callable[[], bool] | None = None,
                 timeout_s: float = 120.0) -> None:
    """Return at ``moment`` of ``proc`` (a :data:`START_MOMENTS` entry, ``"seed-N"``, or any other name whose
    ``reached()`` says so), or when it has ended."""
    if moment.startswith("seed-"):
        time.sleep(seeded_delay_s(moment))
        return
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if moment in _LOADED and _LOADED[moment] in Path(f"/proc/{proc.pid}/maps").read_text():
                return
        except OSError:  # it ended meanwhile
            return
        if moment in _STARTED and any(c == _STARTED[moment] for _, c in session_processes(proc.pid)):
            return
        if reached is not None and reached():
            return
        time.sleep(0.02)


def interrupt_and_check(proc: subprocess.Popen) -> bool:
    """SIGINT to ``proc``'s process group (unless it has ended); then: exit 130 (0 when it had finished first),
    no crash or traceback, no process of its session left after 30 s. Returns whether it had finished first."""
    finished_first = proc.poll() is not None
    if not finished_first:
        os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == (0 if finished_first else 130), err[-2000:]
    assert "Segmentation fault" not in err and "Traceback" not in err, err[-2000:]
    deadline = time.monotonic() + 30
    while session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.5)
    left = session_processes(proc.pid)
    for pid, _ in left:  # never leave them to the next test
        os.kill(pid, signal.SIGKILL)
    assert not left, f"processes outlived the interrupted command by 30 s: {left}"
    return finished_first
