"""The mechanisms written once and shared: the manifest-last folder, read_json, the stage timer,
the progress bar, the PNG encoder, the box area and the radar's lever arm."""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rvd import boxes as bx
from rvd import drive as d
from rvd import geometry, timing
from rvd.atomic import parse_json, read_json
from rvd.errors import DataError, UserError
from rvd.manifest import FolderKind, FolderWriter, open_folder, reopen
from rvd.model.box_coding import box_iou
from rvd.progress import is_terminal, progress
from rvd.timing import StageTimer

KIND = FolderKind("rvd-test", 3, "thing", {2: "the old one", 3: "the new one"}, fix_old="make it again",
                  lazy_suffixes=(".big",), markers=("meta.json",))


# --------------------------------------------------------------------------- manifest-last folders


def _folder(path: Path, **extra) -> dict:
    with FolderWriter(path, KIND) as w:
        w.put("meta.json", b'{"version": 3}')
        w.put("sub/small.txt", b"hello")
        with w.writing("data.big") as tmp:
            tmp.write_bytes(b"x" * 1000)
        (w.partial / "placed.txt").write_bytes(b"placed by the caller")  # hashed at close
    return json.loads((path / "manifest.json").read_text())


def test_folder_manifest_has_the_drives_keys_and_is_written_last(tmp_path):
    manifest = _folder(tmp_path / "f")
    assert (manifest["format"], manifest["version"]) == ("rvd-test", 3)
    assert sorted(manifest["files"]) == ["data.big", "meta.json", "placed.txt", "sub/small.txt"]
    for rel, entry in manifest["files"].items():
        data = (tmp_path / "f" / rel).read_bytes()
        assert entry == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    assert not (tmp_path / "f.partial").exists()
    folder = open_folder(tmp_path / "f", KIND)
    assert folder.read_bytes("sub/small.txt") == b"hello"


def test_folder_is_refused_naming_the_file(tmp_path):
    _folder(tmp_path / "f")
    small = tmp_path / "f" / "sub" / "small.txt"
    small.write_bytes(b"jello")  # same size, other bytes: hashed on open
    with pytest.raises(DataError, match=r"sub/small\.txt: sha256 does not match the manifest"):
        open_folder(tmp_path / "f", KIND)
    small.write_bytes(b"hello")
    big = tmp_path / "f" / "data.big"
    big.write_bytes(b"y" * 1000)  # a large file is hashed when first read
    folder = open_folder(tmp_path / "f", KIND)
    with pytest.raises(DataError, match=r"data\.big: sha256"):
        folder.file("data.big")
    with pytest.raises(DataError, match=r"data\.big: sha256"):
        open_folder(tmp_path / "f", KIND, verify_all=True)
    big.write_bytes(b"y" * 10)
    with pytest.raises(DataError, match=r"data\.big: size 10 bytes, the manifest says 1000"):
        open_folder(tmp_path / "f", KIND)


def test_folder_versions_and_old_layouts_are_refused_in_one_line(tmp_path):
    _folder(tmp_path / "f")
    mpath = tmp_path / "f" / "manifest.json"
    manifest = json.loads(mpath.read_text())
    mpath.write_text(json.dumps({**manifest, "version": 2}))
    with pytest.raises(DataError) as err:
        open_folder(tmp_path / "f", KIND)
    assert str(err.value) == (f"{mpath}: version: the thing is of format version 2; this rvd reads version 3 "
                              "(the new one): make it again")
    mpath.write_text(json.dumps({**manifest, "version": 4}))
    with pytest.raises(DataError, match="use the rvd that wrote it, or a newer one"):
        open_folder(tmp_path / "f", KIND)
    # no manifest, but a marker file of another version: the old layout, refused by its version
    mpath.unlink()
    (tmp_path / "f" / "meta.json").write_text('{"version": 1}')
    with pytest.raises(DataError, match=r"meta\.json: version: the thing is of format version 1"):
        open_folder(tmp_path / "f", KIND)
    (tmp_path / "f" / "meta.json").write_text('{"version": 3}')
    with pytest.raises(DataError, match=r"manifest\.json: missing: the thing is incomplete"):
        open_folder(tmp_path / "f", KIND)


def test_folder_writer_replaces_only_with_force_and_an_interruption_leaves_only_partial(tmp_path):
    path = tmp_path / "f"
    with pytest.raises(KeyboardInterrupt), FolderWriter(path, KIND) as w:
        w.put("meta.json", b"{}")
        raise KeyboardInterrupt
    assert not path.exists() and not (tmp_path / "f.partial").exists()
    w = FolderWriter(path, KIND)
    w.put("meta.json", b"{}")  # a hard kill here leaves f.partial, which is never opened as a thing
    with pytest.raises(DataError, match=r"no such thing \(an incomplete f\.partial exists"):
        open_folder(path, KIND)
    _folder(path)
    with pytest.raises(UserError, match="a thing exists here"):
        FolderWriter(path, KIND)
    with FolderWriter(path, KIND, force=True) as w:
        w.put("meta.json", b'{"version": 3}')
    assert sorted(open_folder(path, KIND).files) == ["meta.json"]
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(UserError, match="not a thing"):
        FolderWriter(other, KIND, force=True)
    assert (other / "keep.txt").exists()


def test_folder_can_be_reopened_and_resumed(tmp_path):
    path = tmp_path / "f"
    _folder(path)
    w = reopen(path, KIND)  # a complete folder becomes partial again
    assert not path.exists() and (tmp_path / "f.partial" / "sub" / "small.txt").exists()
    (w.partial / "stale.tmp").write_bytes(b"left by a killed writer")
    w.put("sub/small.txt", b"hello again")
    manifest = w.close()
    assert "stale.tmp" not in manifest["files"] and not (path / "stale.tmp").exists()
    assert open_folder(path, KIND).read_bytes("sub/small.txt") == b"hello again"
    assert open_folder(path, KIND).read_bytes("placed.txt") == b"placed by the caller"  # hashed again at close


# --------------------------------------------------------------------------- read_json


def test_read_json_refuses_in_one_line_naming_the_file(tmp_path):
    p = tmp_path / "x.json"
    with pytest.raises(DataError) as err:
        read_json(p, what="run `make x` first")
    assert str(err.value) == f"{p}: missing: run `make x` first"
    p.write_bytes(b'{"a": "\xff"}')
    with pytest.raises(DataError, match=r"x\.json: not UTF-8 text") as err:
        read_json(p)
    p.write_text('{"a": 1,')
    with pytest.raises(DataError, match=r"x\.json: not valid JSON \(corrupt\?\): .* line 1 column 9") as err:
        read_json(p)
    assert "\n" not in str(err.value)
    with pytest.raises(DataError, match="is a folder"):
        read_json(tmp_path)
    p.write_text('{"a": [1, 2]}')
    assert read_json(p) == {"a": [1, 2]}
    assert parse_json(b'[1]', source="mem") == [1]
    with pytest.raises(DataError, match=r"^mem: not valid JSON"):
        parse_json("nope", source="mem")


def test_the_cli_reports_a_bad_json_file_in_one_line(tmp_path, capsys):
    from rvd.cli import main

    gt = tmp_path / "gt.json"
    gt.write_bytes(b"\xfe\xff{}")
    assert main(["evaluate", "--labels", str(gt), "--detections", str(tmp_path / "none.json")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "gt.json: not UTF-8 text" in err


# --------------------------------------------------------------------------- the stage timer


def test_stage_timer_accumulates_and_gives_shares(monkeypatch):
    clock = iter([10.0, 10.5, 20.0, 21.5, 30.0, 30.5])
    monkeypatch.setattr(timing.time, "perf_counter", lambda: next(clock))
    t = StageTimer(("read", "write", "never"))
    with t.stage("read"):
        pass
    with pytest.raises(RuntimeError), t.stage("write"):  # a stage that fails is timed all the same
        raise RuntimeError
    with t.stage("read"):
        pass
    assert t.seconds == {"read": 1.0, "write": 1.5, "never": 0.0}
    assert t.total_s == 2.5
    assert t.shares() == {"read": 0.4, "write": 0.6, "never": 0.0}
    assert t.shares(5.0) == {"read": 0.2, "write": 0.3, "never": 0.0}
    assert t.summary() == "read 1.00 s (40 %), write 1.50 s (60 %), never 0.00 s (0 %)"
    assert t.summary(5.0).endswith("other 2.50 s (50 %)")
    t.add("render", 2.5)
    assert t.shares()["render"] == 0.5
    assert StageTimer().shares() == {} and StageTimer(("a",)).shares() == {"a": 0.0}


# --------------------------------------------------------------------------- progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_draws_only_on_a_terminal():
    tty = _Terminal()
    with progress(total=3, desc="work", stream=tty) as bar:
        bar.update(3)
    assert "\r" in tty.getvalue() and "work" in tty.getvalue()  # the bar itself, in a terminal
    for stream, enabled in ((io.StringIO(), True), (_Terminal(), False)):
        with progress(total=3, desc="work", stream=stream, enabled=enabled) as bar:
            bar.update(3)
            bar.set_postfix(loss="1.0")
        assert stream.getvalue() == ""
    assert list(progress(range(4), total=4, stream=io.StringIO())) == [0, 1, 2, 3]
    assert not is_terminal(io.StringIO())


# --------------------------------------------------------------------------- PNG, box area, lever arm


def test_one_png_encoder_and_decoder():
    rgb = np.random.default_rng(0).integers(0, 256, (7, 9, 3), dtype=np.uint8)
    data = d.png_bytes(rgb)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    np.testing.assert_array_equal(d.png_rgb(data), rgb)
    np.testing.assert_array_equal(d.png_rgb(d.png_bytes(rgb, compression=9)), rgb)
    with pytest.raises(DataError, match=r"^frame\.png: not a valid PNG"):
        d.png_rgb(b"not a png", source="frame.png")
    with pytest.raises(ValueError, match="compression"):
        d.png_bytes(rgb, compression=10)


def test_figures_go_through_the_png_encoder(tmp_path):
    from rvd.evaluation.plots import _figure, figure_rgb, save_figure_png

    plt = _figure()
    fig, ax = plt.subplots(figsize=(2, 1))
    ax.plot([0, 1], [0, 1])
    path = save_figure_png(fig, tmp_path / "f.png", dpi=50)
    rgb = figure_rgb(fig, 50)
    plt.close(fig)
    assert rgb.shape == (50, 100, 3)
    assert path.read_bytes() == d.png_bytes(rgb)


def test_box_area_is_one_formula_for_arrays_and_tensors():
    b = np.array([[0, 0, 2, 3], [1, 1, 1, 5], [4, 4, 2, 2]], dtype=np.float64)
    np.testing.assert_array_equal(bx.area(b), [6.0, 0.0, 0.0])
    assert bx.area(b.tolist()).dtype == np.float64
    t = torch.tensor(b, dtype=torch.float32, requires_grad=True)
    a = bx.area(t)
    assert isinstance(a, torch.Tensor) and a.dtype == torch.float32 and a.tolist() == [6.0, 0.0, 0.0]
    a.sum().backward()
    assert t.grad is not None
    batched = torch.tensor(b).reshape(1, 3, 4).repeat(2, 1, 1)
    assert bx.area(batched).shape == (2, 3)
    np.testing.assert_allclose(box_iou(torch.tensor(b[:1]), torch.tensor(b[:1]))[0, 0].item(), 1.0)
    np.testing.assert_allclose(box_iou(torch.tensor(b[:1]), torch.tensor(b[:1])).numpy(), bx.iou(b[:1], b[:1]))


def test_lever_arm_of_a_turning_body():
    # v + omega z x r: omega = 0.5 rad/s, r = (2, 1) m -> (-0.5, 1.0) m/s added
    np.testing.assert_allclose(geometry.point_velocity_on_rigid_body([10.0, 0.0, 0.3], 0.5, [2.0, 1.0, 0.7]),
                               [9.5, 1.0, 0.3])
    v = np.array([[10.0, 0.0, 0.0], [0.0, 5.0, 0.0]])
    out = geometry.point_velocity_on_rigid_body(v, np.array([0.5, -1.0]), [2.0, 1.0])
    np.testing.assert_allclose(out, [[9.5, 1.0, 0.0], [1.0, 3.0, 0.0]])
    np.testing.assert_array_equal(v, [[10.0, 0.0, 0.0], [0.0, 5.0, 0.0]])  # input untouched
    per_point = geometry.point_velocity_on_rigid_body(v, np.array([0.5, -1.0]), np.array([[2.0, 1.0], [0.0, 3.0]]))
    np.testing.assert_allclose(per_point, [[9.5, 1.0, 0.0], [3.0, 5.0, 0.0]])
    # the labelling's ego-motion subtraction uses the same lever arm
    from rvd.labelling.radar_channels import radar_velocity_ego

    np.testing.assert_array_equal(radar_velocity_ego(v, [0.5, -1.0], [2.0, 1.0, 0.5]), out)
