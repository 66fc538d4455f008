"""Drives, datasets and exports on object storage (rvd.storage, docs/storage.md), against a local S3-compatible
server (moto's, started here on 127.0.0.1; never a real cloud): the round trip is byte for byte the local run,
a writer killed while it uploads leaves nothing readable, the lock refuses a second writer, bad URLs are one line."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

from rvd.cli import main
from rvd.dataset import DATASET_KIND
from rvd.drive import DRIVE_KIND
from rvd.errors import DataError
from rvd.storage import fetch_folder, publish_folder, remote_lock
from tests.faults import TIMEOUT_S, assert_identical_trees, rvd_command
from tests.rvd.test_label_pipeline import _write_drive

moto_server = pytest.importorskip("moto.server", reason="moto[server] (the test extras) serves S3 on 127.0.0.1")
s3fs = pytest.importorskip("s3fs", reason="s3fs (the rvd[s3] extra) is rvd's S3 backend")

BUCKET = "rvd-test"
#: Seconds the server waits before each server-side copy (CopyObject) while a test asks for a slow store, so
#: that a writer can be caught, and killed, in the middle of publishing.
SLOW_COPY_S = {"now": 0.0}


class _Server(moto_server.ThreadedMotoServer):
    """moto's threaded server with a switch that makes its copies slow (:data:`SLOW_COPY_S`)."""

    def _server_entry(self) -> None:
        from moto.moto_server.threaded_moto_server import MotoRequestHandler
        from moto.server import DomainDispatcherApplication, create_backend_app
        from werkzeug.serving import make_server

        app = DomainDispatcherApplication(create_backend_app)

        def slow_copies(environ, start_response):
            if SLOW_COPY_S["now"] and environ.get("HTTP_X_AMZ_COPY_SOURCE"):
                time.sleep(SLOW_COPY_S["now"])
            return app(environ, start_response)

        self._server = make_server(self._ip_address, self._port, slow_copies, True, request_handler=MotoRequestHandler)
        self._server_ready_event.set()
        self._server.serve_forever()


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """A moto S3 server on 127.0.0.1 (a free port), its credentials and endpoint in the environment of this
    process and of the commands it starts; yields an s3fs filesystem on it."""
    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # not a line per request
    server = _Server(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    assert host == "127.0.0.1"
    env = {"AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test", "AWS_DEFAULT_REGION": "us-east-1",
           "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}"}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    fs = s3fs.S3FileSystem(skip_instance_cache=True)
    fs.mkdir(BUCKET)
    staging = tmp_path_factory.mktemp("staging")
    os.environ["RVD_STAGING_DIR"] = str(staging)
    try:
        yield fs
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        os.environ.pop("RVD_STAGING_DIR", None)
        server.stop()


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    """A small synthetic drive (320 x 240, 11 frames, boxes on the truth): quick to move through the server."""
    return _write_drive(tmp_path_factory.mktemp("drive") / "drive")


def _keys(fs, prefix: str) -> list[str]:
    fs.invalidate_cache()
    try:
        return sorted(fs.find(f"{BUCKET}/{prefix}"))
    except FileNotFoundError:
        return []


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err, err
    return err


@pytest.fixture(scope="module")
def reference(drive, tmp_path_factory) -> Path:
    """The dataset as a local `rvd label` writes it, with the drive beside it as on the store (../drive)."""
    root = tmp_path_factory.mktemp("local")
    shutil.copytree(drive, root / "drive")  # a copy: labelling records the resolved path of a link
    assert main(["label", str(root / "drive"), "--out", str(root / "ds"), "--quiet"]) == 0
    return root / "ds"


def test_a_drive_and_its_dataset_round_trip_through_s3_byte_for_byte(s3, drive, reference, tmp_path, capsys):
    url = f"s3://{BUCKET}/rt"
    assert publish_folder(drive, f"{url}/drive", force=False) > 0
    assert publish_folder(drive, f"{url}/drive", force=False) is None  # the same drive: left as it is
    assert main(["label", f"{url}/drive", "--out", f"{url}/ds"]) == 0
    err = capsys.readouterr().err
    assert f"fetched {url}/drive" in err and f"published {url}/ds" in err
    assert not [k for k in _keys(s3, "") if k.endswith((".partial", ".lock")) or ".partial/" in k]
    back = fetch_folder(f"{url}/ds", tmp_path / "back", DATASET_KIND)
    assert_identical_trees(back, reference)  # the dataset's recorded drive path is ../drive on both
    # The exports read a dataset on the store and write onto it (a file and a folder).
    assert main(["export", f"{url}/ds", "--format", "coco", "--out", f"{url}/coco", "--quiet"]) == 0
    assert f"{BUCKET}/rt/coco/manifest.json" in _keys(s3, "rt/coco")
    assert main(["export", f"{url}/drive", "--format", "mcap", "--out", f"{url}/drive.mcap", "--quiet"]) == 0
    assert s3.cat_file(f"{BUCKET}/rt/drive.mcap")[:8] == b"\x89MCAP0\r\n"
    # An output there is not replaced without --force, and nothing is touched.
    before = {k: s3.info(k)["ETag"] for k in _keys(s3, "rt/ds")}
    assert main(["label", f"{url}/drive", "--out", f"{url}/ds"]) == 2
    assert _one_line(capsys) == f"rvd label: error: {url}/ds: a dataset exists here (use --force to replace it)"
    assert {k: s3.info(k)["ETag"] for k in _keys(s3, "rt/ds")} == before


def test_a_writer_killed_while_it_publishes_leaves_nothing_readable(s3, drive, reference, tmp_path, capsys):
    """Kill -9 `rvd label --out s3://...` once its upload has begun (OUT.partial/ has objects) and once it
    is copying into OUT/ (objects, no manifest); the reader refuses what is left; the rerun is the local run."""
    url = f"s3://{BUCKET}/killed"
    publish_folder(drive, f"{url}/drive", force=False)
    phases = {"uploading": lambda keys: any("/killed/ds.partial/" in k for k in keys),
              "committing": lambda keys: any("/killed/ds/" in k for k in keys)
              and f"{BUCKET}/killed/ds/manifest.json" not in keys}
    caught = []
    SLOW_COPY_S["now"] = 0.05  # a slow store: each file's copy into OUT/ takes 50 ms
    for phase, when in phases.items():
        if s3.exists(f"{BUCKET}/killed/ds"):
            s3.rm(f"{BUCKET}/killed/ds", recursive=True)  # else the same dataset is kept, with nothing to copy
        proc = subprocess.Popen(rvd_command(["label", f"{url}/drive", "--out", f"{url}/ds", "--force", "--quiet"]),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + TIMEOUT_S
        while proc.poll() is None and time.monotonic() < deadline:
            if when(_keys(s3, "killed")):
                os.killpg(proc.pid, signal.SIGKILL)
                caught.append(phase)
                break
        proc.wait(timeout=TIMEOUT_S)
        if phase in caught:
            refused = r"killed/ds: (no manifest\.json: the dataset is incomplete|no dataset here)"
            with pytest.raises(DataError, match=refused):
                fetch_folder(f"{url}/ds", tmp_path / phase, DATASET_KIND)
            assert main(["export", f"{url}/ds", "--format", "yolo", "--out", str(tmp_path / f"{phase}-yolo")]) == 1
            assert "killed/ds" in _one_line(capsys)
            assert not (tmp_path / f"{phase}-yolo").exists()
        # The next run takes over the dead writer's lock (same host, pid gone) and finishes the dataset.
        assert main(["label", f"{url}/drive", "--out", f"{url}/ds", "--force", "--quiet"]) == 0
        assert_identical_trees(fetch_folder(f"{url}/ds", tmp_path / f"{phase}-after", DATASET_KIND), reference)
        assert not [k for k in _keys(s3, "killed") if ".partial" in k or k.endswith(".lock")]
    SLOW_COPY_S["now"] = 0.0
    assert caught == list(phases), f"the writer was caught only while {caught}"


def test_the_lock_refuses_a_second_writer_and_a_dead_writers_lock_is_taken_over(s3, drive, capsys):
    url = f"s3://{BUCKET}/locked"
    publish_folder(drive, f"{url}/drive", force=False)
    with remote_lock(f"{url}/ds", "label"):
        assert main(["label", f"{url}/drive", "--out", f"{url}/ds", "--quiet"]) == 1
        message = _one_line(capsys)
        assert message.startswith(f"rvd label: error: {url}/ds: locked by rvd label (pid {os.getpid()} on "
                                  f"{socket.gethostname()}, since ")
        assert message.endswith(f"wait for it, or delete {url}/ds.lock if that writer is gone")
    assert not _keys(s3, "locked/ds")  # nothing was written, and the lock is released
    # A lock of this host whose process is gone (a pid above Linux's largest, 2 ** 22): taken over.
    s3.pipe_file(f"{BUCKET}/locked/ds.lock", json.dumps({"command": "label", "pid": 2 ** 22 + 17,
                                                          "host": socket.gethostname()}).encode())
    assert main(["label", f"{url}/drive", "--out", f"{url}/ds", "--quiet"]) == 0
    assert f"{BUCKET}/locked/ds/manifest.json" in _keys(s3, "locked/ds")
    s3.pipe_file(f"{BUCKET}/locked/ds.lock", json.dumps({"command": "generate", "pid": 7, "host": "elsewhere",
                                                          "started_unix_s": 0}).encode())
    assert main(["label", f"{url}/drive", "--out", f"{url}/ds", "--force", "--quiet"]) == 1
    assert "locked by rvd generate (pid 7 on elsewhere, since 1970-01-01 00:00:00 UTC)" in _one_line(capsys)
    s3.rm_file(f"{BUCKET}/locked/ds.lock")


@pytest.mark.parametrize(("argv", "code", "expected"), [
    (["label", "s3://rvd-test/nothing-here", "--out", "{tmp}/ds"], 1, "s3://rvd-test/nothing-here: no drive here"),
    (["label", "nope://x/drive", "--out", "{tmp}/ds"], 2, "nope://x/drive: not a storage URL fsspec knows"),
    (["export", "s3://rvd-test/nothing-here", "--format", "coco", "--out", "{tmp}/c"], 1,
     "s3://rvd-test/nothing-here: no dataset here"),
])
def test_what_is_not_there_is_one_line_naming_the_url(s3, tmp_path, capsys, argv, code, expected):
    assert main([a.format(tmp=tmp_path) for a in argv]) == code
    assert expected in _one_line(capsys)
    assert list(tmp_path.iterdir()) == []


def test_an_incomplete_folder_on_the_store_is_refused(s3, drive, tmp_path):
    url = f"s3://{BUCKET}/half"
    publish_folder(drive, f"{url}/drive", force=False)
    s3.rm_file(f"{BUCKET}/half/drive/manifest.json")  # as a writer killed before its manifest leaves it
    with pytest.raises(DataError, match=r"^s3://rvd-test/half/drive: no manifest\.json: the drive is incomplete"):
        fetch_folder(f"{url}/drive", tmp_path / "d", DRIVE_KIND)
    assert not (tmp_path / "d").exists()


def test_generate_writes_its_drives_onto_the_store_and_resumes(s3, tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text('seconds = 2\n[[drives]]\nscenario = "ci-tiny"\nseeds = [4]\n')
    url = f"s3://{BUCKET}/gen"
    assert main(["generate", str(spec), "--out", url, "--workers", "1", "--quiet"]) == 0
    keys = _keys(s3, "gen")
    assert f"{BUCKET}/gen/drives/ci-tiny-s4/manifest.json" in keys and f"{BUCKET}/gen/summary.json" in keys
    assert main(["simulate", "ci-tiny", "--seed", "4", "--seconds", "2", "--out", str(tmp_path / "ref"),
                 "--quiet"]) == 0
    assert_identical_trees(fetch_folder(f"{url}/drives/ci-tiny-s4", tmp_path / "got", DRIVE_KIND), tmp_path / "ref")
    # Again: nothing to make; the drive on the store is kept, and summary.json keeps both runs.
    assert main(["generate", str(spec), "--out", url, "--workers", "1", "--quiet"]) == 0
    runs = json.loads(s3.cat_file(f"{BUCKET}/gen/summary.json"))["runs"]
    assert [r["made"] for r in runs] == [1, 0]
    assert main(["generate", str(spec), "--out", url, "--address", "auto"]) == 2
    assert "with --address, each machine's workers would write on their own disks" in _one_line(capsys)
