"""rvd's own Ray instance listens on loopback only: every TCP socket of the process tree (the GCS, the raylet
with its object manager, the workers, the runtime-env agent, this driver) on 127.0.0.1 (issue 28)."""

from __future__ import annotations

import os
import time

from rvd.engine import Engine
from tests.listening import listeners


def test_every_socket_of_the_local_instance_is_on_loopback(ray_session):
    """The session's instance is started by Engine (tests/conftest.py), as `rvd generate` starts its own."""
    with Engine(workers=2) as engine:
        units = [(str(i), (0.5,)) for i in range(2)]
        pids = [o.value for o in engine.map_unordered(lambda s: (time.sleep(s), os.getpid())[1], units)]
        assert all(isinstance(pid, int) for pid in pids)
        found = listeners(os.getpid())
    commands = {item.command for item in found}
    assert {"gcs_server", "raylet"} <= commands, commands  # else the listing saw nothing: the test would be empty
    assert any(item.pid in pids for item in found), "no worker's socket was seen"
    exposed = [f"{item.command} (pid {item.pid}) on {item.address}:{item.port}" for item in found if not item.loopback]
    assert not exposed, exposed
