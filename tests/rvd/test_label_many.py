"""Labelling several drives: whole drives to each split, the same drive never twice, and the
engine's workers give the dataset the inline labelling gives, byte for byte."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rvd.cli import main
from rvd.dataset import SPLITS, open_dataset
from rvd.engine import Engine
from rvd.errors import UserError
from rvd.labelling.pipeline import label_drives
from rvd.labelling.splits import drive_splits
from tests.interrupting import START_MOMENTS
from tests.rvd.test_label_pipeline import _write_drive


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    root = tmp_path_factory.mktemp("many")
    return [_write_drive(root / f"drive{k}", seed=20 + k) for k in range(3)]


def _frames_by_split(dataset) -> dict[str, set[str]]:
    return {s: {f["drive"] for f in dataset.split(s).frames} for s in SPLITS}


def test_three_drives_go_whole_to_train_val_test(drives, tmp_path):
    manifest = label_drives(drives, tmp_path / "ds")
    ds = open_dataset(tmp_path / "ds", verify_checksums=True)
    by_split = _frames_by_split(ds)
    assert by_split == {"train": {"drive0"}, "val": {"drive1"}, "test": {"drive2"}}
    assert [d["splits"] for d in manifest["drives"]] == [
        {"train": n, "val": 0, "test": 0} if k == 0 else
        {"train": 0, "val": n, "test": 0} if k == 1 else {"train": 0, "val": 0, "test": n}
        for k, n in enumerate(d["used_frames"] for d in manifest["drives"])]
    for s in SPLITS:  # each drive's frames stay in time order
        t = [f["t_ns"] for f in ds.split(s).frames]
        assert np.all(np.diff(t) > 0)


def test_two_drives_give_train_and_test(drives, tmp_path):
    label_drives(drives[:2], tmp_path / "ds")
    assert _frames_by_split(open_dataset(tmp_path / "ds")) == {"train": {"drive0"}, "val": set(), "test": {"drive1"}}


@pytest.mark.parametrize(("n", "counts"), [(1, (1, 0, 0)), (2, (1, 0, 1)), (3, (1, 1, 1)), (5, (3, 1, 1)),
                                           (10, (7, 1, 2)), (40, (28, 4, 8))])
def test_drive_split_counts(n, counts):
    got = drive_splits(n)
    assert tuple(got.count(s) for s in SPLITS) == counts
    assert got == sorted(got, key=SPLITS.index)  # in the order given: train, then val, then test


def test_the_same_drive_twice_is_refused(drives, tmp_path, capsys):
    assert main(["label", str(drives[0]), str(drives[0]), "--out", str(tmp_path / "ds"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "the same drive is given twice" in err
    copy = tmp_path / "copy"
    shutil.copytree(drives[0], copy)
    with pytest.raises(UserError, match="is a copy of drive"):
        label_drives([drives[0], copy], tmp_path / "ds2")
    assert not (tmp_path / "ds").exists() and not (tmp_path / "ds2").exists()


def test_engine_labelling_gives_the_inline_dataset(drives, tmp_path, ray_session):
    inline = label_drives(drives, tmp_path / "inline")
    with Engine(workers=2) as engine:
        parallel = label_drives(drives, tmp_path / "parallel", engine=engine)
    assert parallel["files"] == inline["files"]  # every file's sha256
    assert parallel["statistics"] == inline["statistics"]
    assert json.loads((tmp_path / "parallel" / "manifest.json").read_text())["splits"] == inline["splits"]


def test_a_ray_client_address_is_refused_in_one_line(tmp_path, capsys):
    """``ray://`` needs ray[client], which rvd does not install: one line, exit 2, nothing written."""
    code = main(["label", str(tmp_path / "drive"), "--out", str(tmp_path / "ds"), "--address", "ray://127.0.0.1:10001"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Ray Client addresses are not supported" in err
    assert not (tmp_path / "ds").exists()


@pytest.mark.slow
@pytest.mark.parametrize("moment", [*START_MOMENTS, "labelling", "seed-58"])
def test_ctrl_c_while_labelling_on_the_engine_exits_130_and_leaves_no_dataset(drives, tmp_path, moment):
    """`rvd label` of three drives on two Ray workers, SIGINT to its process group at a moment of Ray's start,
    once the dataset's partial folder exists, or at a seeded delay (4.2 s): exit 130 (0 had it
    finished), no process left, and the output is either no dataset at all or the dataset an uninterrupted
    run writes."""
    from rvd.errors import DataError
    from tests.interrupting import await_moment, interrupt_and_check, start

    out = tmp_path / "ds"
    proc = start(["label", *map(str, drives), "--out", str(out), "--workers", "2", "--quiet"])
    await_moment(proc, moment, lambda: out.with_name(out.name + ".partial").exists())
    finished_first = interrupt_and_check(proc)
    try:
        open_dataset(out)  # complete: written whole before the signal came (or it had finished)
    except DataError:
        assert not finished_first
        return
    label_drives(drives, tmp_path / "reference")
    assert (out / "manifest.json").read_bytes() == (tmp_path / "reference" / "manifest.json").read_bytes()
