"""rvd.interrupts: a Ctrl-C is held back over a block that must not be cut, and never lost in a finaliser."""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rvd import interrupts


def _sigint_now() -> None:
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.05)  # the handler runs at the next bytecode boundary


def test_a_deferred_block_runs_to_its_end_and_says_an_interrupt_came():
    with interrupts.handling():
        finished = False
        with interrupts.deferred() as interrupted:
            _sigint_now()
            finished = True
        assert finished and interrupted() and interrupts.received()
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()
    assert not interrupts.received()  # the record ends with the command


def test_an_interrupt_a_finaliser_swallows_is_still_recorded_and_raised_again(monkeypatch):
    swallowed = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: swallowed.append(u.exc_type))

    class RaisesInDel:
        def __del__(self):
            _sigint_now()  # KeyboardInterrupt inside __del__: Python prints "Exception ignored" and goes on

    with interrupts.handling():
        obj = RaisesInDel()
        del obj
        gc.collect()
        assert swallowed == [KeyboardInterrupt]  # swallowed by Python ...
        assert interrupts.received()  # ... but not by rvd
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()


def test_without_an_interrupt_nothing_is_raised():
    with interrupts.handling(), interrupts.deferred() as interrupted:
        pass
    assert not interrupted()
    interrupts.check()


#: A child that catches a KeyboardInterrupt raised inside ``PyRun_String`` (as pybind11 runs code during torch's
#: import), then leaves with a status by ``EXIT``. Run as ``python -m`` (as the interrupt tests and torchrun run
#: rvd), CPython remembers the interrupt and, after sys.exit, ends the process by SIGINT instead.
_CAUGHT_IN_PYRUN = """
import atexit, ctypes, sys
sys.path.insert(0, {repo!r})
from rvd import interrupts
run = ctypes.pythonapi.PyRun_String
run.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.py_object, ctypes.py_object]
run.restype = ctypes.py_object
atexit.register(lambda: print("atexit ran", file=sys.stderr))
try:
    run(b"raise KeyboardInterrupt", 257, {{}}, {{}})
except KeyboardInterrupt:
    sys.stdout.write("caught")  # buffered: it must still be flushed
EXIT
"""


def _child(tmp_path, exit_line: str) -> subprocess.CompletedProcess[str]:
    repo = str(Path(__file__).resolve().parents[2])
    (tmp_path / "child.py").write_text(_CAUGHT_IN_PYRUN.format(repo=repo).replace("EXIT", exit_line))
    return subprocess.run([sys.executable, "-m", "child"], check=False, capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)


def test_sys_exit_after_an_interrupt_caught_inside_pyrun_string_dies_by_sigint(tmp_path):
    """The premise: CPython's own exit turns the chosen status into death by SIGINT (-2)."""
    done = _child(tmp_path, "sys.exit(130)")
    assert done.stdout == "caught"
    assert done.returncode == -signal.SIGINT


@pytest.mark.parametrize("status", [130, 0, 3])
def test_exit_with_leaves_with_exactly_the_chosen_status(tmp_path, status):
    done = _child(tmp_path, f"interrupts.exit_with({status})")
    assert done.returncode == status, done.stderr
    assert done.stdout == "caught" and "atexit ran" in done.stderr


def test_a_ctrl_c_during_the_way_out_is_130_not_a_success():
    repo = str(Path(__file__).resolve().parents[2])
    code = (f"import atexit, os, signal, sys, time\nsys.path.insert(0, {repo!r})\nfrom rvd import interrupts\n"
            "atexit.register(lambda: (os.kill(os.getpid(), signal.SIGINT), time.sleep(0.05)))\n"
            "interrupts.exit_with(0)\n")
    done = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=60)
    assert done.returncode == 130, done.stderr
