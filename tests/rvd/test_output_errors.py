"""Outputs that cannot be written, and two writers of one folder (issue 16, the output side).

Every command turns an OS error on an output (a missing parent such as ``/proc/x``, a path under a
regular file, a read-only file system, a full disk) into one line naming the path and the reason, exit
status 1, and leaves nothing that looks complete. The full and read-only file systems are small tmpfs
mounts (skipped, with the reason, where mounting is not permitted). Two ``rvd simulate`` into one
``--out``: the second is refused naming the first's pid, and the first's drive verifies.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rvd.cli import main
from rvd.dataset import open_dataset
from rvd.drive import open_drive
from rvd.locks import lock_path, read_holder

SIMULATE = ["simulate", "ci-tiny", "--seconds", "2", "--render-frames", "selected", "--quiet"]


def _one_line(capsys: pytest.CaptureFixture, *parts: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    for part in parts:
        assert part in err, err
    return err


@contextlib.contextmanager
def _tmpfs(path: Path, size: str, *, read_only: bool = False) -> Iterator[Path]:
    """A tmpfs of ``size`` at ``path`` (read-only if asked); skips the test where mounting is not permitted."""
    path.mkdir()
    opts = f"size={size}" + (",ro" if read_only else "")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True,
                          check=False)
    if done.returncode != 0:
        pytest.skip("mounting a tmpfs is not permitted here (needs root): the full-disk and read-only cases")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ci-tiny drive written by ``rvd simulate`` while a second ``rvd simulate`` into the same --out was
    refused: the drive of the first, which must verify."""
    out = tmp_path_factory.mktemp("two") / "drive"
    cmd = [sys.executable, "-m", "rvd.cli", *SIMULATE, "--out", str(out)]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while (holder := read_holder(lock_path(out, sibling=True))) is None or holder["pid"] != first.pid:
            assert first.poll() is None and time.monotonic() < deadline, "the first rvd simulate never held the lock"
            time.sleep(0.05)
        second = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
        _, first_err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert second.returncode == 1, second.stderr
    assert second.stderr.strip() == (f"rvd simulate: error: {out}: locked by rvd simulate (pid {first.pid}); "
                                     "wait for it or stop it")
    assert first.returncode == 0, first_err[-2000:]
    return out


def test_two_simulates_into_one_out_the_second_is_refused_and_the_first_drive_verifies(drive):
    open_drive(drive).verify()  # every file hashed against the manifest
    assert not lock_path(drive, sibling=True).exists()  # released, and removed, by the first
    assert sorted(p.name for p in drive.parent.iterdir()) == ["drive"]  # no .partial, no .lock


@pytest.mark.parametrize("where", ["proc", "under_a_file"])
def test_simulate_and_label_into_a_path_that_cannot_be_made(drive, tmp_path, capsys, where):
    blocker = tmp_path / "file"
    blocker.write_text("in the way")
    out = Path("/proc/x") if where == "proc" else blocker / "out"
    reason = "No such file or directory" if where == "proc" else "Not a directory"
    assert main([*SIMULATE, "--out", str(out)]) == 1
    _one_line(capsys, f"rvd simulate: error: {out}: ", reason)
    assert main(["label", str(drive), "--out", str(out), "--quiet"]) == 1
    _one_line(capsys, f"rvd label: error: {out}: ", reason)
    assert blocker.read_text() == "in the way" and sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_a_missing_parent_folder_is_created_by_every_command(drive, tmp_path, capsys):
    """The one rule (README, "Errors"): missing parent folders of an output are made, as ``mkdir -p``; only a
    parent that cannot be made (the cases above) is refused."""
    new = tmp_path / "not" / "yet"
    assert main([*SIMULATE, "--out", str(new / "simulate" / "drive")]) == 0
    assert main(["label", str(drive), "--out", str(new / "label" / "ds"), "--quiet"]) == 0
    dataset = new / "label" / "ds"
    assert main(["label-quality", str(dataset), "--out", str(new / "lq" / "table")]) == 0
    assert main(["evaluate", "--labels", str(dataset / "truth" / "test.json"), "--detections",
                 str(dataset / "detections" / "test_wide.json"), "--json", str(new / "evaluate" / "ap.json")]) == 0
    assert main(["show", str(drive), "--frame", str(open_drive(drive).rendered_frames("camera_a")[0]),
                 "--out", str(new / "show" / "frame.png")]) == 0
    assert main(["export", str(dataset), "--format", "coco", "--out", str(new / "export" / "coco")]) == 0
    assert main(["export", str(drive), "--format", "mcap", "--out", str(new / "mcap" / "drive.mcap")]) == 0
    capsys.readouterr()
    made = {p.relative_to(new).parts[0] for p in new.glob("*/*")}
    assert made == {"simulate", "label", "lq", "evaluate", "show", "export", "mcap"}
    assert (new / "show" / "frame.png").stat().st_size > 0 and (new / "evaluate" / "ap.json").stat().st_size > 0


def test_label_on_a_full_disk_is_one_line_leaves_nothing_and_the_rerun_works(drive, tmp_path, capsys):
    # A dataset of this drive is about 1 MB; the disk holds 256 kB. Arrays are written with plain writes,
    # so a full disk is ENOSPC (a memory-mapped writer would die by SIGBUS here).
    with _tmpfs(tmp_path / "disk", "256k") as disk:
        out = disk / "ds"
        assert main(["label", str(drive), "--out", str(out), "--quiet"]) == 1
        _one_line(capsys, f"rvd label: error: {out}.partial/", "No space left on device")
        assert list(disk.iterdir()) == []  # no dataset, no .partial, no *.npy.tmp, no lock
        subprocess.run(["mount", "-o", "remount,size=4m", str(disk)], check=True)
        assert main(["label", str(drive), "--out", str(out), "--quiet"]) == 0  # the rerun is not refused
        ds = open_dataset(out, verify_checksums=True)
        assert sum(ds.manifest["splits"].values()) >= 3
        assert sorted(p.name for p in disk.iterdir()) == ["ds"]


def test_outputs_on_a_read_only_file_system_are_one_line_each(drive, tmp_path, capsys):
    dataset = tmp_path / "ds"
    assert main(["label", str(drive), "--out", str(dataset), "--quiet"]) == 0
    capsys.readouterr()
    with _tmpfs(tmp_path / "ro", "1m", read_only=True) as ro:
        assert main(["label", str(drive), "--out", str(ro / "ds"), "--quiet"]) == 1
        _one_line(capsys, f"rvd label: error: {ro / 'ds'}: ", "Read-only file system")
        assert main(["label-quality", str(dataset), "--out", str(ro / "lq")]) == 1
        _one_line(capsys, f"rvd label-quality: error: {ro / 'lq'}: cannot be created: Read-only file system")
        assert main(["evaluate", "--labels", str(dataset / "truth" / "test.json"), "--detections",
                     str(dataset / "detections" / "test_wide.json"), "--json", str(ro / "ap.json")]) == 1
        _one_line(capsys, f"rvd evaluate: error: {ro / 'ap.json'}: cannot be written: Read-only file system")
        assert list(ro.iterdir()) == []


def test_a_skeleton_left_by_a_failed_labelling_is_replaced_without_force(drive, tmp_path, capsys):
    out = tmp_path / "ds"
    (out / "train").mkdir(parents=True)  # a dataset's entries, no manifest: no result to lose
    (out / "truth").mkdir()
    assert main(["label", str(drive), "--out", str(out), "--quiet"]) == 0
    open_dataset(out, verify_checksums=True)
    assert main(["label", str(drive), "--out", str(out), "--quiet"]) == 2  # a complete one still needs --force
    _one_line(capsys, f"{out}: a dataset exists here (use --force to replace it)")


@pytest.mark.parametrize(("argv", "out"), [
    (["generate", "specs/ci-haze-noise.toml", "--quiet"], "/proc/x"),
    (["stress", "specs/stress/haze.toml"], "/proc/x"),
    (["run", "--quiet"], "/proc/x"),
])
def test_the_other_commands_into_proc_are_one_line(argv, out, capsys, monkeypatch):
    monkeypatch.chdir(Path(__file__).parents[2])
    assert main([*argv, "--out", out]) == 1
    _one_line(capsys, f"rvd {argv[0]}: error: {out}: cannot be created: No such file or directory")


@pytest.mark.usefixtures("one_torch_thread")
def test_evaluate_files_results_by_dataset_and_refuses_a_second_evaluation(tmp_path, capsys):
    from test_train import H, W, write_dataset

    from rvd.evaluation.run_scoring import dataset_key, eval_dir, evaluation_lock

    ds1 = write_dataset(tmp_path / "ds1", n=(2, 1, 2), seed=1)
    ds2 = write_dataset(tmp_path / "ds2", n=(2, 1, 3), seed=2)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('iterations = 1\nbatch_size = 2\nnum_workers = 0\ncheckpoint_every = 1\nlog_every = 1\n'
                   f'device = "cpu"\n[model]\ninput_width_px = {W}\ninput_height_px = {H}\n')
    run = tmp_path / "run"
    assert main(["train", str(ds1), "--out", str(run), "--fusion", "none", "--config", str(cfg)]) == 0
    root = tmp_path / "evaluations"
    for ds in (ds1, ds2):
        assert main(["evaluate", str(run), str(ds), "--against", "truth", "--out", str(root)]) == 0
    assert not (run / "eval").exists()  # never into the run
    keys = sorted(p.name for p in root.iterdir())
    assert keys == sorted([dataset_key(ds1), dataset_key(ds2)]) and keys[0].startswith("ds1-")
    for ds, n_test in ((ds1, 2), (ds2, 3)):  # both kept: DS2 did not overwrite DS1
        out = eval_dir(run, ds, root)
        assert {r["image_id"] for r in json.loads((out / "test" / "detections.json").read_text())} <= \
            set(open_dataset(ds).split("test").image_ids.tolist())
        assert len(open_dataset(ds).split("test")) == n_test
        recorded = json.loads((out / "dataset.json").read_text())["path"]  # relative to the folder: portable
        assert not Path(recorded).is_absolute() and (out / recorded).resolve() == ds.resolve()
        assert (out / "test-truth" / "ap.json").is_file()
    # --compare DIR: which dataset's curves is ambiguous now
    assert main(["evaluate", "--compare", str(root), "--against", "truth", "--plot", str(tmp_path / "c.png")]) == 2
    _one_line(capsys, "test-truth was scored on 2 datasets")
    capsys.readouterr()
    with evaluation_lock(run, ds1, root):
        assert main(["evaluate", str(run), str(ds1), "--against", "truth", "--out", str(root)]) == 1
    _one_line(capsys, f"{eval_dir(run, ds1, root)}: locked by rvd evaluate (pid {os.getpid()}); wait for it or "
              "stop it")
