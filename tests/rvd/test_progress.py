"""Progress: a tqdm bar on a terminal; in a log (stderr not a terminal) a plain line at least every
interval with the stage, done/total, rate and ETA, never a carriage return (issue 28, item 6)."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import time

import pytest

from rvd.errors import UserError
from rvd.progress import LogProgress, format_duration, log_interval_s, progress

LINE = re.compile(r"^(?P<desc>[^:]+): (?P<n>\d+)/(?P<total>\d+) (?P<unit>[a-z ]+) \((?P<pct>\d+) %\), "
                  r"(?:[0-9.e+]+ [a-z ]+/s|no [a-z ]+ done yet), "
                  r"(?:ETA [0-9.]+ (?:s|min|h), )?elapsed [0-9.]+ (?:s|min|h)"
                  r"(?: \[.*\])?$")


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_lines_with_stage_count_rate_and_eta(monkeypatch):
    monkeypatch.setenv("RVD_PROGRESS_INTERVAL", "0.05")
    out = io.StringIO()
    with progress(total=60, desc="label train", unit="frame", stream=out) as bar:
        assert isinstance(bar, LogProgress)
        for _ in range(12):
            bar.update(1)
        bar.set_postfix(loss="3.412")
        deadline = time.monotonic() + 10
        while bar.lines < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) >= 3, text  # at least two beats and the last line
    for line in lines[:-1]:
        m = LINE.match(line)
        assert m, line
        assert (m["desc"], m["n"], m["total"], m["unit"], m["pct"]) == ("label train", "12", "60", "frames", "20")
        assert "ETA " in line and line.endswith("[loss=3.412]")
    assert lines[-1].startswith("label train: 12/60 frames (20 %), ") and "done in " in lines[-1]


def test_a_short_run_prints_nothing_and_quiet_never_does(monkeypatch):
    out = io.StringIO()
    with progress(total=3, desc="fast", unit="frame", stream=out) as bar:
        bar.update(3)
    assert out.getvalue() == ""  # ended within the 30-s interval
    monkeypatch.setenv("RVD_PROGRESS_INTERVAL", "0.01")
    with progress(total=3, desc="quiet", unit="frame", stream=out, enabled=False) as bar:
        time.sleep(0.1)
        bar.update(3)
    assert out.getvalue() == ""


def test_a_terminal_gets_tqdms_bar():
    from tqdm import tqdm

    term = _Terminal()
    with progress(total=5, desc="bar", unit="frame", stream=term) as bar:
        assert isinstance(bar, tqdm) and not bar.disable
        bar.update(5)
    assert "\r" in term.getvalue() and "5/5" in term.getvalue()


def test_iteration_counts_and_closes(monkeypatch):
    monkeypatch.setenv("RVD_PROGRESS_INTERVAL", "0.02")
    out = io.StringIO()
    bar = progress(range(4), desc="evaluate", unit="batch", stream=out)
    seen = []
    for i in bar:
        seen.append(i)
        time.sleep(0.05)
    assert seen == [0, 1, 2, 3] and bar.n == 4 and bar.total == 4
    assert out.getvalue().splitlines()[-1].startswith("evaluate: 4/4 batches (100 %), ")
    settled = out.getvalue()
    time.sleep(0.1)
    assert out.getvalue() == settled  # closed: no line after the end


def test_the_interval_variable_is_checked(monkeypatch):
    monkeypatch.setenv("RVD_PROGRESS_INTERVAL", "soon")
    with pytest.raises(UserError, match="RVD_PROGRESS_INTERVAL: must be a positive number of seconds, got 'soon'"):
        log_interval_s()
    monkeypatch.setenv("RVD_PROGRESS_INTERVAL", "2.5")
    assert log_interval_s() == 2.5
    assert (format_duration(42), format_duration(450), format_duration(9000)) == ("42 s", "7.5 min", "2.5 h")


def test_a_piped_command_says_where_it_is(tmp_path):
    """`rvd simulate` piped into a log, as in CI: progress lines on stderr (here every 0.3 s, 30 s by
    default), no carriage return, and the last one says it is done."""
    env = {**os.environ, "RVD_PROGRESS_INTERVAL": "0.3", "PYOPENGL_PLATFORM": "egl"}
    done = subprocess.run([sys.executable, "-m", "rvd.cli", "simulate", "ci-tiny", "--seconds", "3", "--seed", "4",
                           "--out", str(tmp_path / "drive")], capture_output=True, text=True, env=env, timeout=300,
                          check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "\r" not in done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("simulate ci-tiny: ")]
    assert len(lines) >= 2, done.stderr
    assert all(LINE.match(line) for line in lines[:-1]), lines
    assert "done in" in lines[-1] and "/s" in lines[-1]
    # the same drive shown as a video and exported to MCAP, piped: a line per interval from each
    env["RVD_PROGRESS_INTERVAL"] = "0.05"
    for args, prefix in ((["show", str(tmp_path / "drive"), "--out", str(tmp_path / "drive.mp4")], "show drive: "),
                         (["export", str(tmp_path / "drive"), "--format", "mcap", "--out", str(tmp_path / "d.mcap")],
                          "mcap drive, seconds of driving: ")):
        run = subprocess.run([sys.executable, "-m", "rvd.cli", *args], capture_output=True, text=True, env=env,
                             timeout=300, check=False)
        assert run.returncode == 0, run.stderr[-2000:]
        lines = [line for line in run.stderr.splitlines() if line.startswith(prefix)]
        assert lines and "\r" not in run.stderr and "done in" in lines[-1], run.stderr
