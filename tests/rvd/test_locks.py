"""rvd.locks.folder_lock: one writer per folder, the refusal names the holder, a dead holder's lock is taken over."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from rvd.errors import LockedError, OutputError, UserError
from rvd.locks import folder_lock, lock_path, read_holder

_HOLDER = textwrap.dedent("""
    import sys, time
    from rvd.locks import folder_lock
    with folder_lock(sys.argv[1], "simulate", sibling=sys.argv[2] == "1"):
        print("locked", flush=True)
        time.sleep(60)
""")


def _start_holder(folder, sibling: bool) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(folder), "1" if sibling else "0"],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    folder = tmp_path / "run"
    with folder_lock(folder, "rvd train") as path:
        assert path == folder / ".lock"
        holder = read_holder(path)
        assert holder is not None and holder["pid"] == os.getpid() and holder["command"] == "train"
        with pytest.raises(LockedError) as info, folder_lock(folder, "train"):
            pass
    assert str(info.value) == f"{folder}: locked by rvd train (pid {os.getpid()}); wait for it or stop it"
    assert info.value.exit_code == 1 and isinstance(info.value, UserError)
    with folder_lock(folder, "train"):  # released: free again
        pass
    assert (folder / ".lock").exists()  # an in-place folder keeps its lock file


def test_a_sibling_lock_is_removed_on_release_and_does_not_touch_the_folder(tmp_path):
    folder = tmp_path / "drive"
    with folder_lock(folder, "simulate", sibling=True) as path:
        assert path == tmp_path / "drive.lock" == lock_path(folder, sibling=True)
        assert path.exists() and not folder.exists()
    assert not path.exists()


@pytest.mark.parametrize("sibling", [False, True])
def test_a_lock_of_a_process_killed_by_sigkill_is_taken_over(tmp_path, sibling):
    folder = tmp_path / "ds"
    proc = _start_holder(folder, sibling)
    try:
        refused = rf"{folder}: locked by rvd simulate \(pid {proc.pid}\); wait for it"
        with pytest.raises(LockedError, match=refused), folder_lock(folder, "label", sibling=sibling):
            pass
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    path = lock_path(folder, sibling=sibling)
    stale = read_holder(path)
    assert stale is not None and stale["pid"] == proc.pid  # left behind by the dead holder
    with folder_lock(folder, "label", sibling=sibling):
        holder = read_holder(path)
        assert holder is not None and holder["pid"] == os.getpid() and holder["command"] == "label"


def test_a_lock_that_cannot_be_made_is_one_output_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("in the way")
    with pytest.raises(OutputError) as info, folder_lock(blocker / "run", "train"):
        pass
    assert str(info.value) == f"{blocker / 'run'}: cannot be created: Not a directory"
    assert info.value.exit_code == 1
    with pytest.raises(OutputError, match=r"^/proc/x: cannot be created: "), folder_lock("/proc/x", "train"):
        pass
