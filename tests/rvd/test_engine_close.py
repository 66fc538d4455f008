"""Closing rvd's own Ray instance: the autoscaler monitor is killed before the shutdown, which would give it a
second to exit after a SIGTERM, in vain (rvd.engine._stop_autoscaler_monitor), and nothing is left running."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[2]

# In a process of its own: the test session's shared instance (tests/conftest.py) is not one Engine owns.
SCRIPT = """
import json
from ray._private import node as node_module, worker
from rvd.engine import Engine

calls = []  # each kill: the process type, whether gracefully (SIGTERM and up to a second's wait), alive before it
kill = node_module.Node._kill_process_impl

def recorded(self, process_type, allow_graceful=False, check_alive=True, wait=False):
    alive = any(info.process.poll() is None for info in self.all_processes.get(process_type, []))
    calls.append([process_type, allow_graceful, alive])
    return kill(self, process_type, allow_graceful=allow_graceful, check_alive=check_alive, wait=wait)

node_module.Node._kill_process_impl = recorded
with Engine(workers=1) as engine:
    node = worker._global_node
    processes = {kind: [info.process for info in infos] for kind, infos in node.all_processes.items()}
print(json.dumps({"calls": calls,
                  "processes": {kind: [[p.pid, p.poll()] for p in ps] for kind, ps in processes.items()}}))
"""


def test_close_kills_the_monitor_and_leaves_no_process():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", SCRIPT], check=False, capture_output=True, text=True, env=env,
                          timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    processes, calls = report["processes"], report["calls"]
    assert "monitor" in processes and "raylet" in processes and "gcs_server" in processes, processes
    # The monitor went first, by SIGKILL (no graceful wait); when the shutdown came to it, it was gone.
    monitor = [call for call in calls if call[0] == "monitor"]
    assert monitor[0] == ["monitor", False, True], calls
    assert all(not alive for _, graceful, alive in monitor[1:]), calls
    assert [code for _, code in processes["monitor"]] == [-9]
    # The shutdown stopped every other process gracefully, as before.
    assert {kind for kind, graceful, alive in calls if graceful and alive} >= {"raylet", "gcs_server"}, calls
    # Every process the instance started has exited (a returncode, none None), and none is still alive.
    for kind, items in processes.items():
        for pid, code in items:
            assert code is not None, f"{kind} (pid {pid}) still running after close"
            assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
