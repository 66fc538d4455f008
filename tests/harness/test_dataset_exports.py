"""``rvd export DATASET --format coco|yolo|webdataset`` read back by the libraries their users use (pycocotools,
the webdataset package; the Ultralytics label format by a reader written from its description) equal the
dataset's boxes and images; the dataset card's counts equal the dataset's; bad input is one line.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rvd.atomic import read_json
from rvd.cli import main
from rvd.dataset import SPLITS, open_dataset
from rvd.drive import png_rgb


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("exports")
    drive, dataset = root / "drives" / "tiny", root / "dataset"
    assert main(["simulate", "ci-tiny", "--out", str(drive), "--seconds", "3", "--seed", "8", "--quiet"]) == 0
    assert main(["label", str(drive), "--out", str(dataset), "--quiet"]) == 0
    return {"root": root, "drive": drive, "dataset": dataset}


def _truth(ds, split: str) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for a in read_json(ds.truth_path(split))["annotations"]:
        out.setdefault(int(a["image_id"]), []).append(a)
    return out


def test_coco_export_loads_in_pycocotools_and_equals_the_dataset(work):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    out = work["root"] / "coco"
    assert main(["export", str(work["dataset"]), "--format", "coco", "--out", str(out), "--quiet"]) == 0
    ds = open_dataset(work["dataset"])
    n_crowd = 0
    for split in SPLITS:
        if not ds.manifest["splits"][split]:
            continue
        coco = COCO(str(out / "annotations" / f"instances_{split}.json"))
        sp = ds.split(split)
        truth = _truth(ds, split)
        assert sorted(coco.getImgIds()) == sorted(sp.image_ids.tolist())
        assert {c["name"] for c in coco.loadCats(coco.getCatIds())} == {"vehicle", "pedestrian_cyclist"}
        for i, image_id in enumerate(sp.image_ids.tolist()):
            img = coco.loadImgs(image_id)[0]
            np.testing.assert_array_equal(png_rgb((out / "images" / split / img["file_name"]).read_bytes()), sp.rgb[i])
            np.testing.assert_array_equal(np.load(out / img["radar_file"]), sp.radar[i])
            anns = coco.loadAnns(coco.getAnnIds(imgIds=[image_id], iscrowd=None))
            want = truth.get(image_id, [])
            assert [a["bbox"] for a in anns] == [a["bbox"] for a in want]  # exact
            assert [a["iscrowd"] for a in anns] == [0 if a["perceivable"] else 1 for a in want]
            n_crowd += sum(a["iscrowd"] for a in anns)
        info = coco.dataset["info"]
        assert info["dataset"] == "dataset" and len(info["dataset_manifest_sha256"]) == 64
        # the truth scored as its own detections: COCO's AP is 1 (crowd boxes are ignore regions)
        dets = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
                for a in coco.dataset["annotations"] if not a["iscrowd"]]
        if dets:
            ev = COCOeval(coco, coco.loadRes(dets), "bbox")
            ev.params.areaRng = [[0, 1e10]]
            ev.params.areaRngLbl = ["all"]
            ev.evaluate()
            ev.accumulate()
            assert ev.eval["precision"][0, :, :, 0, -1].max() == pytest.approx(1.0)
    assert (out / "README.md").read_text().startswith("# Dataset card (coco export of dataset dataset)")
    assert str(work["root"]) not in (out / "annotations" / "instances_train.json").read_text()


def _read_yolo(path: Path, width: int, height: int) -> list[tuple[int, list[float]]]:
    """A YOLO label file as Ultralytics describes it: ``class cx cy w h`` per line, normalised; boxes as x, y, w, h."""
    out = []
    for line in path.read_text().splitlines():
        c, cx, cy, w, h = line.split()
        cx, cy, w, h = float(cx) * width, float(cy) * height, float(w) * width, float(h) * height
        out.append((int(c), [cx - w / 2, cy - h / 2, w, h]))
    return out


def test_yolo_export_is_the_ultralytics_layout_of_the_datasets_boxes(work):
    import yaml

    out = work["root"] / "yolo"
    assert main(["export", str(work["dataset"]), "--format", "yolo", "--out", str(out), "--quiet"]) == 0
    ds = open_dataset(work["dataset"])
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert "path" not in data and data["names"] == {0: "vehicle", 1: "pedestrian_cyclist"} and data["nc"] == 2
    assert (data["train"], data["val"], data["test"]) == ("images/train", "images/val", "images/test")
    for split in SPLITS:
        if not ds.manifest["splits"][split]:
            continue
        sp = ds.split(split)
        truth = _truth(ds, split)
        for i, image_id in enumerate(sp.image_ids.tolist()):
            image = out / "images" / split / f"{image_id:06d}.png"
            label = Path(str(image).replace("/images/", "/labels/")).with_suffix(".txt")  # Ultralytics' rule
            np.testing.assert_array_equal(png_rgb(image.read_bytes()), sp.rgb[i])
            got = _read_yolo(label, ds.width_px, ds.height_px)
            want = [a for a in truth.get(image_id, []) if a["perceivable"]]  # no ignore regions in YOLO
            assert [c for c, _ in got] == [a["category_id"] - 1 for a in want]
            for (_, box), a in zip(got, want, strict=True):
                np.testing.assert_allclose(box, a["bbox"], rtol=1e-6, atol=1e-6)


def test_webdataset_export_streams_in_the_webdataset_loader_and_is_deterministic(work):
    import webdataset as wds

    out = work["root"] / "wds"
    assert main(["export", str(work["dataset"]), "--format", "webdataset", "--out", str(out), "--shard-size", "3",
                 "--quiet"]) == 0
    ds = open_dataset(work["dataset"])
    index = read_json(out / "shards.json")
    for split in SPLITS:
        n = ds.manifest["splits"][split]
        shards = index["splits"][split]
        assert sum(s["samples"] for s in shards) == n and all(s["samples"] <= 3 for s in shards)
        if not n:
            continue
        sp = ds.split(split)
        truth = _truth(ds, split)
        labels: dict[int, list[dict]] = {}
        for a in read_json(ds.labels_path(split))["annotations"]:
            labels.setdefault(int(a["image_id"]), []).append(a)
        rows = {int(i): k for k, i in enumerate(sp.image_ids.tolist())}
        seen = []
        loader = wds.WebDataset([str(out / s["file"]) for s in shards], shardshuffle=False).decode("rgb8")
        for sample in loader:
            frame = sample["frame.json"]
            k = rows[frame["image_id"]]
            assert frame["split"] == split and frame["frame_index"] == sp.frames[k]["frame_index"]
            np.testing.assert_array_equal(sample["png"], sp.rgb[k])
            np.testing.assert_array_equal(sample["radar.npy"], sp.radar[k])
            assert [a["bbox"] for a in sample["truth.json"]] == [a["bbox"] for a in truth.get(frame["image_id"], [])]
            assert sample["labels.json"] == labels.get(frame["image_id"], [])
            seen.append(frame["image_id"])
        assert seen == sp.image_ids.tolist()
    again = work["root"] / "wds-again"
    assert main(["export", str(work["dataset"]), "--format", "webdataset", "--out", str(again), "--shard-size", "3",
                 "--quiet"]) == 0
    for tar in sorted(out.glob("*.tar")):
        assert tar.read_bytes() == (again / tar.name).read_bytes()


def test_the_dataset_card_counts_are_the_datasets(work):
    ds = open_dataset(work["dataset"])
    card = (work["dataset"] / "README.md").read_text()
    assert card.startswith("# Dataset card\n")
    for split in SPLITS:
        n_truth = len(read_json(ds.truth_path(split))["annotations"])
        row = f"| {split} | {ds.manifest['splits'][split]} | {ds.statistics[split]['labels']} | {n_truth} |"
        assert row in card
    assert "| tiny | ci-tiny | 8 | 3 s |" in card and "## Label quality" in card
    assert "rvd label tiny --out DATASET" in card and "Distant Vehicle Detection Using Radar and Vision" in card
    assert ds.manifest["files"]["README.md"]["size"] == len(card.encode())  # part of the dataset, hashed


def test_an_export_over_a_non_empty_folder_or_of_an_old_dataset_is_one_line_and_writes_nothing(work, tmp_path,
                                                                                                  capsys):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    for fmt in ("coco", "yolo", "webdataset"):
        assert main(["export", str(work["dataset"]), "--format", fmt, "--out", str(busy), "--quiet"]) != 0
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and str(busy) in err, err
        assert sorted(p.name for p in busy.iterdir()) == ["notes.txt"]
    old = tmp_path / "old"
    shutil.copytree(work["dataset"], old)
    manifest = json.loads((old / "manifest.json").read_text())
    manifest["version"] = 1
    (old / "manifest.json").write_text(json.dumps(manifest))
    assert main(["export", str(old), "--format", "coco", "--out", str(tmp_path / "c"), "--quiet"]) != 0
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "version: the dataset is of format version 1" in err
    assert not (tmp_path / "c").exists() and not list(tmp_path.glob("c.partial*"))


def test_ray_data_reads_the_webdataset_shards(work, ray_session):
    """``ray.data.read_webdataset`` (Ray Data, the engine's own loader) streams the shards: every frame, its
    image decoded to the dataset's pixels, its identity and radar channels."""
    import ray.data

    out = work["root"] / "wds-ray"
    assert main(["export", str(work["dataset"]), "--format", "webdataset", "--out", str(out), "--quiet"]) == 0
    rows = ray.data.read_webdataset(sorted(str(p) for p in out.glob("*.tar"))).take_all()
    ds = open_dataset(work["dataset"])
    assert len(rows) == sum(ds.manifest["splits"].values())
    for row in rows:
        frame = row["frame.json"]
        sp = ds.split(frame["split"])
        k = sp.image_ids.tolist().index(frame["image_id"])
        assert row["__key__"] == f"{frame['image_id']:06d}"
        np.testing.assert_array_equal(row["png"], sp.rgb[k])
        np.testing.assert_array_equal(row["radar.npy"], sp.radar[k])
