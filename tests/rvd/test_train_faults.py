"""Training under faults (issue 16): kill -9 leaves no process behind, a resumed run writes the bytes of an
uninterrupted one, a run resumes only on its own dataset, one writer per run folder, the CPU default."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from test_train import tiny_config, write_dataset

from rvd.cli import main
from rvd.dataset import open_dataset
from rvd.training import FrameSource, train
from rvd.training.loop import dataset_identity

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/rvd/conftest.py

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("faults")
    return write_dataset(base / "ds_a", seed=0), write_dataset(base / "ds_b", seed=1)


def _files(run: Path) -> dict[str, bytes]:
    return {rel: (run / rel).read_bytes() for rel in ("model.pt", "checkpoints/last.pt", "run.json")}


def test_a_resumed_run_writes_the_bytes_of_an_uninterrupted_one_and_only_on_its_dataset(tmp_path, datasets, capsys):
    ds_a, ds_b = datasets
    # 4 iterations, a checkpoint every 2, the model at 64x64 (the frames are resized to it)
    cfg = tiny_config(model=replace(tiny_config().model, input_width_px=64))
    train(ds_a, tmp_path / "clean", cfg, progress=False)

    def kill_at_3(it: int, _v: dict[str, float]) -> None:
        if it == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(ds_a, tmp_path / "resumed", cfg, progress=False, callback=kill_at_3)
    train(ds_a, tmp_path / "resumed", cfg, progress=False)  # from the checkpoint of iteration 2, in this process
    clean, resumed = _files(tmp_path / "clean"), _files(tmp_path / "resumed")
    for rel in clean:
        assert resumed[rel] == clean[rel], rel  # byte for byte: no temporary name or PID inside the archives
    assert b".tmp-" not in clean["model.pt"] and b"archive/data.pkl" in clean["model.pt"]
    log = [json.loads(line)["iteration"] for line in (tmp_path / "resumed" / "log.jsonl").read_text().splitlines()]
    assert log == [1, 2, 3, 4]  # the killed run's line of iteration 3 was dropped, not logged twice

    # The run records its dataset's identity; resuming it on another dataset is refused in one line.
    info = json.loads((tmp_path / "clean" / "run.json").read_text())
    sha_a, sha_b = dataset_identity(open_dataset(ds_a)), dataset_identity(open_dataset(ds_b))
    assert info["dataset"]["manifest_sha256"] == sha_a != sha_b
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text('iterations = 5\nbatch_size = 2\nnum_workers = 0\ncheckpoint_every = 2\nlog_every = 1\n'
                        'device = "cpu"\n[model]\nfusion = "concat"\ninput_width_px = 64\ninput_height_px = 64\n'
                        '[optim]\nlr = 1e-3\n')
    capsys.readouterr()
    assert main(["train", str(ds_b), "--out", str(tmp_path / "clean"), "--config", str(cfg_file)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"rvd train: error: {tmp_path / 'clean' / 'run.json'}: dataset.manifest_sha256: the run was "
                   f"trained on {ds_a.resolve()} (manifest sha256 {sha_a[:16]}), this is {ds_b.resolve()} "
                   f"({sha_b[:16]}); resume on the same dataset or use a new --out")
    assert (tmp_path / "clean" / "model.pt").read_bytes() == clean["model.pt"]  # left as it was


def _session(sid: int) -> list[tuple[int, int, str]]:
    """(pid, ppid, command line) of the live (not zombie) processes of session ``sid``."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()  # state ppid pgrp session ...
        if int(fields[3]) == sid and fields[0] != "Z":
            out.append((int(entry), int(fields[1]), cmdline))
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; the parent-death signal is Linux's")
def test_kill_9_of_rvd_train_leaves_no_process_and_a_second_writer_is_refused(tmp_path, datasets, capsys):
    ds_a, _ = datasets
    cfg_file = tmp_path / "long.toml"
    cfg_file.write_text('iterations = 100000\nbatch_size = 2\nnum_workers = 1\ncheckpoint_every = 100000\n'
                        'log_every = 1\ndevice = "cpu"\ntorch_threads = 1\n'
                        '[model]\ninput_width_px = 64\ninput_height_px = 64\n')
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "rvd", "train", str(ds_a), "--out", str(run), "--config",
                             str(cfg_file), "--no-progress"], start_new_session=True, cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"})
    try:
        log = run.with_name("run.partial") / "log.jsonl"
        deadline = time.monotonic() + 300
        # training steps on batches from the loader worker: the worker, the forkserver and the tracker exist
        while not (log.is_file() and log.read_text().strip()):
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "rvd train did not start training"
            time.sleep(0.2)
        helpers = [p for p in _session(proc.pid) if p[0] != proc.pid]
        assert sum("forkserver" in cmd for _, _, cmd in helpers) >= 2, helpers  # the forkserver and a worker

        # a second writer of the same run is refused at once, naming the first's pid
        capsys.readouterr()
        assert main(["train", str(ds_a), "--out", str(run), "--config", str(cfg_file)]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"rvd train: error: {run}: locked by rvd train (pid {proc.pid}); wait for it or stop it"]

        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        killed = time.monotonic()
        while (left := _session(proc.pid)) and time.monotonic() - killed < 5.0:
            time.sleep(0.1)
        assert left == [], f"still running {time.monotonic() - killed:.1f} s after kill -9: {left}"
    finally:
        for pid, _, _ in _session(proc.pid):
            os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
        if proc.stderr:
            proc.stderr.close()
    # killed, not finished: the partial folder is there to resume, and the lock is free again
    assert not run.exists() and (run.with_name("run.partial") / "run.json").is_file()


def test_without_cuda_rvd_train_takes_the_cpu_setting_and_says_so(tmp_path, monkeypatch, capsys):
    missing = tmp_path / "no-dataset"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main(["train", str(missing), "--out", str(tmp_path / "r")]) == 1  # the dataset is refused after the line
    out = capsys.readouterr()
    assert out.out.splitlines() == ["rvd train: no CUDA device: the CPU setting (cpu: 320x128, 300 iterations); "
                                    "--config paper for the paper's 640x256 and 50000 iterations (about 40 h on 2 "
                                    "CPU cores)"]
    assert str(missing) in out.err
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda _i=0: "Test GPU")
    assert main(["train", str(missing), "--out", str(tmp_path / "r")]) == 1
    assert capsys.readouterr().out.splitlines() == [
        "rvd train: CUDA device Test GPU: the paper setting (paper: 640x256, 50000 iterations); --config cpu for the "
        "short CPU setting"]
    # a config named on the command line is taken as it is, without a word
    assert main(["train", str(missing), "--out", str(tmp_path / "r"), "--config", "cpu"]) == 1
    assert capsys.readouterr().out == ""


def test_the_frames_without_a_dataset_have_an_identity_too(datasets):
    """Frames handed to train_source without a dataset are identified by their ids, boxes and labels."""
    from rvd.training.loop import _source_identity

    ds_a, ds_b = datasets
    a = FrameSource.from_split(open_dataset(ds_a).split("train"), [1])
    b = FrameSource.from_split(open_dataset(ds_b).split("train"), [1])
    assert _source_identity(a, None) == _source_identity(a, {}) != _source_identity(b, None)
    assert _source_identity(a, {"manifest_sha256": "ab" * 32}) == "manifest sha256 " + "ab" * 8
