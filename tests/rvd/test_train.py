"""Training: augmentation, normalisation, resume-after-kill equals uninterrupted, a tiny overfit, the commands."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from rvd.cli import main
from rvd.dataset import DatasetWriter, FrameBoxes, open_dataset
from rvd.errors import DataError, UserError
from rvd.evaluation.ap import evaluate_class
from rvd.evaluation.predict import predict_source
from rvd.model import ModelConfig
from rvd.training import (
    AugmentConfig,
    FrameSource,
    OptimConfig,
    TrainConfig,
    compute_normalisation,
    load_train_config,
    load_trained_model,
    resolve_device,
    train_source,
)
from rvd.training.augment import augment_frame
from rvd.training.data import TrainSamples
from rvd.training.loop import RUN_VERSION

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/rvd/conftest.py

W, H = 160, 64  # the dataset and model size of these tests: the same architecture, a small input


def synthetic_frame(rng, w=W, h=H):
    """A frame with 1-3 vehicles (bright boxes with a radar blob each) and maybe a pedestrian (class 2)."""
    rgb = rng.integers(60, 90, (h, w, 3), dtype=np.uint8)
    radar = np.zeros((h, w, 2), dtype=np.uint8)
    radar[..., 1] = 127
    boxes, cats = [], []
    for _ in range(int(rng.integers(1, 4))):
        bw, bh = int(rng.integers(w // 16, w // 4)), int(rng.integers(h // 8, h // 2))
        x, y = int(rng.integers(0, w - bw)), int(rng.integers(0, h - bh))
        rgb[y:y + bh, x:x + bw] = (220, 40, 40)
        cy, cx = y + bh // 2, x + bw // 2
        radar[max(cy - 1, 0):cy + 2, max(cx - 1, 0):cx + 2] = (200, 160)
        boxes.append([x, y, x + bw, y + bh])
        cats.append(1)
    if rng.random() < 0.5:
        x, y = int(rng.integers(0, w - 6)), int(rng.integers(0, h - 12))
        rgb[y:y + 12, x:x + 6] = (40, 200, 40)
        boxes.append([x, y, x + 6, y + 12])
        cats.append(2)
    return rgb, radar, np.array(boxes, dtype=np.float64), np.array(cats)


def write_dataset(path, n=(4, 1, 2), seed=0, w=W, h=H):
    rng = np.random.default_rng(seed)
    writer = DatasetWriter(path, width_px=w, height_px=h)
    for name, count in zip(("train", "val", "test"), n, strict=True):
        with writer.split(name, count) as s:
            for i in range(count):
                rgb, radar, boxes, cats = synthetic_frame(rng, w, h)
                fb = FrameBoxes(boxes, cats, np.full(len(cats), 0.9), {"source": ["A"] * len(cats)})
                s.add(rgb, radar, drive="synthetic", frame_index=i, t_ns=i * 1000, labels=fb, truth=fb)
    writer.finish(statistics={}, settings={}, drives=["synthetic"], seed=seed)
    return path


def tiny_config(**kw):
    model = ModelConfig(fusion=kw.pop("fusion", "concat"), input_width_px=W, input_height_px=H)
    base = TrainConfig(model=model, optim=OptimConfig(lr=1e-3), iterations=4, batch_size=2, num_workers=0,
                       checkpoint_every=2, log_every=1, device="cpu")
    return replace(base, **kw)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("ds") / "ds")


@pytest.fixture(scope="module")
def source(dataset):
    return FrameSource.from_split(open_dataset(dataset).split("train"), [1])


def test_source_keeps_only_the_trained_classes(dataset, source):
    split = open_dataset(dataset).split("train")
    for i in range(len(split)):
        n_vehicles = int((split.category_ids(i) == 1).sum())
        assert source.labels[i].tolist() == [1] * n_vehicles
        np.testing.assert_array_equal(source.boxes_xyxy_px[i], split.boxes_xyxy_px(i)[split.category_ids(i) == 1])


def test_flip_moves_boxes_and_radar_with_the_image():
    rng = np.random.default_rng(3)
    rgb, radar, boxes, _ = synthetic_frame(rng)
    labels = np.ones(len(boxes), dtype=np.int64)
    cfg = AugmentConfig(flip_p=1.0, crop_p=0.0, hue_max_deg=0.0, saturation_max_fraction=0.0)
    r2, a2, b2, l2 = augment_frame(rgb, radar, boxes.astype(np.float32), labels, np.random.default_rng(0), cfg, (W, H))
    np.testing.assert_array_equal(r2, rgb[:, ::-1])
    np.testing.assert_array_equal(a2, radar[:, ::-1])
    np.testing.assert_allclose(b2[:, [0, 2]], W - boxes[:, [2, 0]])
    np.testing.assert_array_equal(l2, labels)


def test_crop_resizes_back_and_keeps_boxes_on_their_objects():
    rng = np.random.default_rng(5)
    cfg = AugmentConfig(flip_p=0.0, crop_p=1.0, hue_max_deg=0.0, saturation_max_fraction=0.0)
    for seed in range(10):
        rgb, radar, boxes, _ = synthetic_frame(rng)
        keep = np.ones(len(boxes), dtype=np.int64)
        r2, a2, b2, _ = augment_frame(rgb, radar, boxes.astype(np.float32), keep, np.random.default_rng(seed), cfg,
                                      (W, H))
        assert r2.shape == (H, W, 3) and a2.shape == (H, W, 2)
        assert np.all(b2 >= 0) and np.all(b2[:, [0, 2]] <= W) and np.all(b2[:, [1, 3]] <= H)
        assert np.all(b2[:, 2] > b2[:, 0])
        # radar keeps only measured values under nearest-neighbour resizing
        assert set(np.unique(a2[..., 0]).tolist()) <= {0, 200}
        for b in b2:  # the centre of each kept box is still on a painted object (red or green)
            cx, cy = int((b[0] + b[2]) / 2), int((b[1] + b[3]) / 2)
            assert r2[cy, cx].max() > 150


def test_hue_saturation_touches_rgb_only_and_is_keyed():
    rng = np.random.default_rng(1)
    rgb, radar, boxes, _ = synthetic_frame(rng)
    lab = np.ones(len(boxes), dtype=np.int64)
    cfg = AugmentConfig(flip_p=0.0, crop_p=0.0, hue_max_deg=90.0, saturation_max_fraction=0.5)
    a = augment_frame(rgb, radar, boxes.astype(np.float32), lab, np.random.default_rng(7), cfg, (W, H))
    b = augment_frame(rgb, radar, boxes.astype(np.float32), lab, np.random.default_rng(7), cfg, (W, H))
    assert not np.array_equal(a[0], rgb)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], radar)


def test_samples_do_not_depend_on_order_or_worker(source):
    samples = TrainSamples(source, AugmentConfig(), (W, H), seed=3, batch_size=2)
    first = samples[(5, 1)]
    samples[(0, 0)]
    again = TrainSamples(source, AugmentConfig(), (W, H), seed=3, batch_size=2)[(5, 1)]
    for k in ("rgb", "radar", "boxes", "labels"):
        np.testing.assert_array_equal(first[k], again[k])
    # each epoch visits every frame once
    seen = sorted(samples.frame_index(it, s) for it in range(2) for s in range(2))
    assert seen == list(range(len(source)))


def test_normalisation_is_exact_per_channel(source):
    norm = compute_normalisation(source.rgb, source.radar)
    rgb = np.asarray(source.rgb, dtype=np.float64)
    np.testing.assert_allclose(norm.rgb_mean, rgb.reshape(-1, 3).mean(0))
    np.testing.assert_allclose(norm.rgb_std, rgb.reshape(-1, 3).std(0))
    np.testing.assert_allclose(norm.radar_mean, np.asarray(source.radar, np.float64).reshape(-1, 2).mean(0))


def _weights(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def test_resume_after_kill_gives_the_weights_of_an_uninterrupted_run(tmp_path, source):
    cfg = tiny_config()
    whole = train_source(source, tmp_path / "whole", cfg, category_ids=[1], progress=False)

    def kill_at_3(it, _losses):
        if it == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_source(source, tmp_path / "killed", cfg, category_ids=[1], progress=False, callback=kill_at_3)
    # an unfinished run is RUN.partial: no RUN, so nothing can mistake it for a trained one
    assert not (tmp_path / "killed").exists()
    with pytest.raises(DataError, match=r"no such run \(an incomplete killed\.partial exists"):
        load_trained_model(tmp_path / "killed")
    ckpt = torch.load(tmp_path / "killed.partial" / "checkpoints" / "last.pt", weights_only=False)
    assert ckpt["iteration"] == 2
    # resumed with a worker process this time: batches are keyed, not drawn from the worker's state
    resumed = train_source(source, tmp_path / "killed", replace(cfg, num_workers=1), category_ids=[1],
                           progress=False)
    a, b = _weights(whole), _weights(resumed)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert not (tmp_path / "killed.partial").exists()
    manifest = json.loads((tmp_path / "killed" / "manifest.json").read_text())
    assert (manifest["format"], manifest["version"]) == ("rvd-run", RUN_VERSION)
    assert {"run.json", "model.pt", "log.jsonl", "checkpoints/last.pt"} <= set(manifest["files"])
    data = (tmp_path / "killed" / "model.pt").read_bytes()
    assert manifest["files"]["model.pt"] == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    with pytest.raises(UserError, match=r"config\.optim\.lr: differs"):
        train_source(source, tmp_path / "killed", replace(cfg, optim=OptimConfig(lr=1e-2)), category_ids=[1],
                     progress=False)


def _ap_on(model, src, info_norm):
    dets = predict_source(model, src, info_norm, [1], batch_size=4)
    frac_d = (dets.boxes_xyxy_px[:, 2] - dets.boxes_xyxy_px[:, 0]) * (dets.boxes_xyxy_px[:, 3]
                                                                      - dets.boxes_xyxy_px[:, 1]) / (W * H)
    gt = np.concatenate(src.boxes_xyxy_px).astype(np.float64)
    gt_img = np.concatenate([np.full(len(b), k) for k, b in enumerate(src.boxes_xyxy_px)])
    index = {int(i): k for k, i in enumerate(src.image_ids)}
    det_img = np.array([index[int(i)] for i in dets.image_ids], dtype=np.int64)
    frac_g = (gt[:, 2] - gt[:, 0]) * (gt[:, 3] - gt[:, 1]) / (W * H)
    return evaluate_class(det_img, dets.boxes_xyxy_px, dets.scores, frac_d, gt_img, gt, frac_g,
                          n_images=len(src))["all"].ap


def test_tiny_overfit_loss_falls_and_ap_rises(tmp_path, source):
    cfg = tiny_config(iterations=150, batch_size=2, augment=AugmentConfig.off(), checkpoint_every=1000,
                      optim=OptimConfig(lr=2e-3))
    losses = []
    torch.manual_seed(cfg.seed)
    run = tmp_path / "overfit"
    train_source(source, run, cfg, category_ids=[1], progress=False, callback=lambda it, v: losses.append(v["loss"]))
    model, info = load_trained_model(run)
    ap_after = _ap_on(model, source, info.normalisation)
    torch.manual_seed(cfg.seed)
    from rvd.model import build_model

    untrained = build_model(cfg.model).eval()
    ap_before = _ap_on(untrained, source, info.normalisation)
    assert np.mean(losses[-10:]) < 0.3 * np.mean(losses[:10])
    assert ap_before < 0.2
    assert ap_after > 0.7
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert log[-1]["iteration"] == 150 and log[-1]["images_per_s"] > 0


def test_train_and_evaluate_commands(tmp_path, dataset, capsys):
    cfg_path = tmp_path / "tiny.toml"
    cfg_path.write_text(
        'iterations = 3\nbatch_size = 2\nnum_workers = 0\ncheckpoint_every = 2\nlog_every = 1\ndevice = "cpu"\n'
        f"[model]\ninput_width_px = {W}\ninput_height_px = {H}\n")
    run = tmp_path / "run"
    # with progress on (the default) but stderr not a terminal (captured): no bar, no carriage returns
    assert main(["train", str(dataset), "--out", str(run), "--fusion", "add", "--config", str(cfg_path)]) == 0
    info = json.loads((run / "run.json").read_text())
    assert info["config"]["model"]["fusion"] == "add" and info["category_ids"] == [1]
    assert len(info["normalisation"]["radar_mean"]) == 2
    out = tmp_path / "ap.json"
    root = tmp_path / "evaluations"
    assert main(["evaluate", str(run), str(dataset), "--split", "test", "--against", "truth",
                 "--json", str(out), "--out", str(root)]) == 0
    table = json.loads(out.read_text())
    assert set(table) == {"vehicle"} and set(table["vehicle"]) == {"all", "small", "medium", "large"}
    from rvd.evaluation.run_scoring import dataset_key

    scored = root / dataset_key(dataset)  # filed by the dataset's identity (docs/evaluation.md)
    assert not (run / "eval").exists()  # never into the run
    results = json.loads((scored / "test" / "detections.json").read_text())
    assert all(r["category_id"] == 1 for r in results)
    assert (scored / "test-truth" / "pr.png").stat().st_size > 1000
    assert json.loads((scored / "test-truth" / "ap.json").read_text()) == table
    assert main(["evaluate", "--compare", str(root), str(root), "--split", "test", "--against", "truth",
                 "--plot", str(tmp_path / "cmp.png")]) == 0
    assert (tmp_path / "cmp.png").stat().st_size > 1000
    captured = capsys.readouterr()
    assert "\r" not in captured.err and "\r" not in captured.out
    assert "trained add for 3 iterations" in captured.out
    assert main(["train", str(dataset), "--out", str(tmp_path / "r2"), "--config", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml" in capsys.readouterr().err


def test_shipped_configs_are_one_code_path():
    paper, cpu = load_train_config("paper"), load_train_config("cpu")
    assert (paper.model.input_width_px, paper.model.input_height_px) == (640, 256)
    assert (cpu.model.input_width_px, cpu.model.input_height_px) == (320, 128)
    assert paper.iterations == 50_000 and paper.batch_size == 16
    assert paper.optim == OptimConfig()  # Adam 0.9 / 0.999 / 1e-8, lr 1e-4, L2 1e-3 (paper V-A)
    assert paper.model.postprocess.nms_iou == 0.45 and paper.model.postprocess.max_detections == 200
    assert replace(cpu.model, input_width_px=640, input_height_px=256) == paper.model
    assert load_train_config("cpu", fusion="add", iterations=7).model.fusion == "add"


def test_device_auto_takes_cuda_only_where_present_and_cuda_without_it_is_a_clear_error():
    if torch.cuda.is_available():
        assert resolve_device("auto").type == "cuda"
    else:
        assert resolve_device("auto").type == "cpu"
        with pytest.raises(UserError, match="device: cuda asked for but no CUDA device is available"):
            resolve_device("cuda")
    assert resolve_device("cpu").type == "cpu"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (the GPU path of the same code)")
def test_training_on_cuda_follows_the_cpu_run_and_its_model_loads_anywhere(tmp_path, source):
    cfg = tiny_config(iterations=6, augment=AugmentConfig.off(), precision="fp32")
    losses = {"cpu": [], "cuda": []}
    for dev in losses:
        train_source(source, tmp_path / dev, replace(cfg, device=dev), category_ids=[1], progress=False,
                     callback=lambda it, v, d=dev: losses[d].append(v["loss"]))
    # the same batches and initial weights: the loss curves agree up to float (TF32) differences
    np.testing.assert_allclose(losses["cuda"], losses["cpu"], rtol=0.02)
    model, _ = load_trained_model(tmp_path / "cuda")
    assert all(p.device.type == "cpu" and torch.isfinite(p).all() for p in model.parameters())
    on_gpu, info = load_trained_model(tmp_path / "cuda", device=torch.device("cuda"))
    cpu_dets = predict_source(model, source, info.normalisation, [1], batch_size=2)
    gpu_dets = predict_source(on_gpu, source, info.normalisation, [1], batch_size=2)
    assert len(gpu_dets.scores) > 0
    np.testing.assert_allclose(np.sort(gpu_dets.scores)[-5:], np.sort(cpu_dets.scores)[-5:], rtol=1e-2)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (mixed precision is CUDA's)")
def test_mixed_precision_on_cuda_gives_the_cpu_loss_on_the_same_batch(source):
    """The same weights and batch: CUDA in fp32 within 1 % of the CPU's loss (TF32 convolutions), in bf16 / fp16
    autocast within 5 %; a mixed-precision step (fp16 with its gradient scaler) trains: finite, loss down."""
    from rvd.model import build_loss, build_model
    from rvd.training.data import TrainSamples, collate
    from rvd.training.loop import make_optimizer, resolve_precision, training_step

    cfg = tiny_config(augment=AugmentConfig.off())
    batch = collate([TrainSamples(source, cfg.augment, (W, H), seed=0, batch_size=4)[(0, s)] for s in range(4)])
    norm = compute_normalisation(source.rgb, source.radar)

    def loss_on(device, amp_dtype):
        torch.manual_seed(0)
        model = build_model(cfg.model).to(device).train()
        loss_fn = build_loss(cfg.model, model).to(device)
        b = batch.to(torch.device(device))
        rgb, radar = norm.apply(b.rgb, b.radar)
        with torch.autocast(device, dtype=amp_dtype, enabled=amp_dtype is not None):
            cls, box = model(rgb, radar)
        return float(loss_fn(cls, box, b.boxes, b.labels, b.mask)["loss"])

    cpu = loss_on("cpu", None)
    assert loss_on("cuda", None) == pytest.approx(cpu, rel=0.01)
    assert resolve_precision("auto", torch.device("cpu")) is None
    auto = resolve_precision("auto", torch.device("cuda"))
    assert auto in (torch.bfloat16, torch.float16)
    for dtype in {auto, torch.float16}:
        assert loss_on("cuda", dtype) == pytest.approx(cpu, rel=0.05), dtype
    torch.manual_seed(0)
    model = build_model(cfg.model).cuda().train()
    loss_fn, opt = build_loss(cfg.model, model).cuda(), make_optimizer(model, cfg)
    scaler = torch.amp.GradScaler("cuda")
    losses = [float(training_step(model, loss_fn, opt, norm, batch.to(torch.device("cuda")), amp_dtype=torch.float16,
                                  scaler=scaler)["loss"]) for _ in range(8)]
    assert all(np.isfinite(losses)) and losses[-1] < losses[0]
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_mixed_precision_is_refused_on_the_cpu_in_one_line():
    from rvd.training.loop import resolve_precision

    assert resolve_precision("fp32", torch.device("cpu")) is None
    with pytest.raises(UserError, match=r"^precision: bf16 is for CUDA; the CPU trains in fp32"):
        resolve_precision("bf16", torch.device("cpu"))


def test_a_run_of_another_layout_version_is_refused_in_one_line(tmp_path, dataset, source, capsys):
    run = tmp_path / "old"
    train_source(source, run, tiny_config(iterations=1), category_ids=[1], progress=False)
    # A run of version 2: the layout before manifests (run.json, model.pt, no manifest.json).
    (run / "manifest.json").unlink()
    info = json.loads((run / "run.json").read_text())
    info["version"] = 2
    (run / "run.json").write_text(json.dumps(info))
    assert main(["evaluate", str(run), str(dataset), "--split", "test"]) == DataError.exit_code
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "run.json: version: the run is of format version 2; this rvd reads version 3" in err
    assert "manifest.json" in err and "train again" in err  # what changed, and what to do
    with pytest.raises(DataError, match="format version 2"):  # resuming it is refused the same way
        train_source(source, run, tiny_config(iterations=2), category_ids=[1], progress=False)
    # A manifest of another version is refused by the manifest's version.
    run2 = tmp_path / "old2"
    train_source(source, run2, tiny_config(iterations=1), category_ids=[1], progress=False)
    manifest = json.loads((run2 / "manifest.json").read_text())
    manifest["version"] = 1
    (run2 / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=r"manifest\.json: version: the run is of format version 1;") as err:
        load_trained_model(run2)
    assert "\n" not in str(err.value)


def test_a_run_is_verified_on_open_and_a_finished_one_is_not_retrained(tmp_path, source):
    run = tmp_path / "run"
    cfg = tiny_config(iterations=2)
    final = train_source(source, run, cfg, category_ids=[1], progress=False)
    before = final.read_bytes()
    steps = []
    assert train_source(source, run, cfg, category_ids=[1], progress=False,
                        callback=lambda it, v: steps.append(it)) == final
    assert steps == [] and final.read_bytes() == before  # complete as asked: left alone
    # extended: reopened, trained on from its checkpoint, closed with a new manifest
    train_source(source, run, replace(cfg, iterations=3), category_ids=[1], progress=False,
                 callback=lambda it, v: steps.append(it))
    assert steps == [3] and json.loads((run / "run.json").read_text())["config"]["iterations"] == 3
    load_trained_model(run)
    weights = run / "model.pt"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(DataError, match=r"model\.pt: sha256 does not match the manifest"):
        load_trained_model(run)
