"""rvd.interrupts: a Ctrl-C is held back over a block that must not be cut, and never lost in a finaliser."""

from __future__ import annotations

import gc
import os
import signal
import sys
import time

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
