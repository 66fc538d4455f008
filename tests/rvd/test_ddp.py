"""Data-parallel training on the CPU: two gloo processes on loopback against one process (issue 18).

The two ranks are started as torchrun starts them (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
``MASTER_ADDR=127.0.0.1``, ``MASTER_PORT``), each running this file as a script (``_rank_main``): one
20-iteration run whose state at iteration 10 is copied aside (what a kill after the checkpoint at 10
leaves), then two runs the ranks disagree on. The module's fixture starts them once; the tests read
what they left.

Float tolerance, stated: every iteration's loss within 2e-5 (relative) of one process's, and the
change of the weights over the 20 iterations within 2 % (the norm of the difference over the norm of
the change). Training from scratch is chaotic: one process run with 1 or 2 threads (float summation
order only) differs by 1e-6 in the loss of iteration 2 and by 30 % in the weights' change after 20
iterations at lr 1e-3, the difference growing some 10x per iteration through hard-negative ranking,
batch norm of the 1x1 maps and Adam's sign-like first steps. So the test config trains with lr 1e-6
and Adam eps 1e-2 (a parameter whose gradient is float noise then stays put instead of moving by +-lr
at random): 1 against 2 threads then differ by at most 4e-6 in any loss and 0.5 % in the parameters'
change, which is the floor these tolerances sit above; a DDP that normalised the loss per rank, or
did not synchronise batch norm, is off by far more (the first loss alone, for batch norm).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
if __name__ == "__main__":  # a rank process: this file run as a script
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "tests" / "rvd"))

from rvd.cli import main  # noqa: E402
from rvd.training import load_train_config, train  # noqa: E402
from rvd.training.data import IterationBatches  # noqa: E402

W, H = 64, 64  # the smallest input of the architecture: these tests time the mechanism, not the model
ITERATIONS = 20
SNAPSHOT_AT = 15
BATCH = 4  # the global batch: 2 per rank


def config_text(**overrides: object) -> str:
    keys = {"iterations": ITERATIONS, "batch_size": BATCH, "num_workers": 0, "checkpoint_every": SNAPSHOT_AT,
            "log_every": 1, "device": '"cpu"', "seed": 3, **overrides}
    return ("\n".join(f"{k} = {v}" for k, v in keys.items())
            + f"\n[model]\nfusion = \"concat\"\ninput_width_px = {W}\ninput_height_px = {H}\n"
            + "[optim]\nlr = 1e-6\neps = 1e-2\n")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rank_env(rank: int, world: int, port: int) -> dict[str, str]:
    return {**os.environ, "RANK": str(rank), "WORLD_SIZE": str(world), "LOCAL_RANK": str(rank),
            "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "OMP_NUM_THREADS": "1",
            "PYTHONPATH": str(REPO)}


def _rank_main(dataset: str, other_dataset: str, out: str) -> None:
    """One rank: the 20-iteration run (rank 0 copies its state at iteration 10 aside), then the refusals."""
    from rvd.training.distributed import AllRanksError, finish, init_from_env

    world = init_from_env("cpu")
    torch.set_num_threads(1)
    out_dir = Path(out)
    config = load_train_config(out_dir / "ddp.toml")

    def snapshot(it: int, _values: dict[str, float]) -> None:
        if it == SNAPSHOT_AT and world.main:
            shutil.copytree(out_dir / "ddp.partial", out_dir / "snap.partial")

    train(dataset, out_dir / "ddp", config, progress=False, callback=snapshot)
    refusals = {}
    lr = config.optim.lr * (1 + world.rank)  # rank 1 asks for another learning rate
    bad = load_train_config(out_dir / ("ddp.toml" if world.rank == 0 else "lr.toml"))
    assert bad.optim.lr == lr
    for what, args in {"config": (dataset, bad), "dataset": (other_dataset if world.rank else dataset, config)}.items():
        try:
            train(args[0], out_dir / f"refused-{what}", args[1], progress=False)
        except AllRanksError as exc:
            refusals[what] = str(exc)
    (out_dir / f"rank{world.rank}.json").write_text(json.dumps(refusals))
    finish(world)


@pytest.fixture(scope="module")
def world_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The datasets, the two ranks' runs and the one-process reference run (trained here)."""
    from test_train import write_dataset

    base = tmp_path_factory.mktemp("ddp")
    dataset = write_dataset(base / "ds", n=(6, 1, 1), seed=4, w=W, h=H)
    other = write_dataset(base / "ds2", n=(6, 1, 1), seed=5, w=W, h=H)
    out = base / "runs"
    out.mkdir()
    (out / "ddp.toml").write_text(config_text())
    (out / "lr.toml").write_text(config_text().replace("lr = 1e-6", "lr = 2e-6"))
    port = _free_port()
    ranks = [subprocess.Popen([sys.executable, __file__, str(dataset), str(other), str(out)], env=rank_env(r, 2, port),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for r in range(2)]
    # meanwhile, the same config in this process: one process, the whole global batch
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train(dataset, out / "one", load_train_config(out / "ddp.toml"), progress=False)
    finally:
        torch.set_num_threads(threads)
    for r, p in enumerate(ranks):
        stdout, stderr = p.communicate(timeout=600)
        wrote = (out / f"rank{r}.json").is_file()  # written just before the rank leaves the group
        assert p.returncode == 0, (f"rank {r} (its results {'written' if wrote else 'not written'}): "
                                   f"{stderr[-3000:]} {stdout[-1000:]}")
    return {"dataset": dataset, "other": other, "out": out}


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)


def _initial_weights(out: Path) -> tuple[dict[str, torch.Tensor], set[str]]:
    """The weights training starts from (the config's seed, as the loop builds them) and the parameters' names."""
    from rvd.model import build_model

    config = load_train_config(out / "ddp.toml")
    torch.manual_seed(config.seed)
    model = build_model(config.model)
    return model.state_dict(), {name for name, _ in model.named_parameters()}


def _assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor],
                         init: tuple[dict[str, torch.Tensor], set[str]]) -> None:
    """Equal within the float tolerance of the module docstring: the parameters' change from the initial
    weights agrees within 2 %, the batch norms' running statistics within 1e-4, the integer buffers exactly."""
    start, params = init
    assert a.keys() == b.keys() == start.keys()
    sums = {True: [0.0, 0.0], False: [0.0, 0.0]}  # parameter?: [|a - b|^2, |a - start|^2]
    for k, va in a.items():
        if va.is_floating_point():
            s = sums[k in params]
            s[0] += float(((va - b[k]).double() ** 2).sum())
            s[1] += float(((va - start[k]).double() ** 2).sum())
        else:
            assert torch.equal(va, b[k]), k  # num_batches_tracked
    (dp, mp), (db, mb) = sums[True], sums[False]
    assert mp > 0 and mb > 0
    assert (dp / mp) ** 0.5 < 0.02, (dp / mp) ** 0.5
    assert (db / mb) ** 0.5 < 1e-4, (db / mb) ** 0.5


def _log(run: Path) -> list[dict[str, float]]:
    return [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]


def test_two_gloo_processes_train_the_weights_of_one_process(world_runs: dict[str, Path]) -> None:
    out = world_runs["out"]
    one, ddp = _weights(out / "one" / "model.pt"), _weights(out / "ddp" / "model.pt")
    _assert_same_weights(one, ddp, _initial_weights(out))
    # the loss of every iteration is the global batch's, as one process computes it
    log_one, log_ddp = _log(out / "one"), _log(out / "ddp")
    assert [r["iteration"] for r in log_ddp] == list(range(1, ITERATIONS + 1))
    np.testing.assert_allclose([r["loss"] for r in log_ddp], [r["loss"] for r in log_one], rtol=2e-5)
    assert [r["positives"] for r in log_ddp] == [r["positives"] for r in log_one]
    # rank 0 alone wrote the run: one run.json, the dataset identity recorded, the checkpoint of iteration 20
    info = json.loads((out / "ddp" / "run.json").read_text())
    assert len(info["dataset"]["manifest_sha256"]) == 64
    assert torch.load(out / "ddp" / "checkpoints" / "last.pt", weights_only=False)["iteration"] == ITERATIONS


def test_a_ddp_run_resumed_on_one_process_reaches_the_uninterrupted_weights(world_runs: dict[str, Path]) -> None:
    out = world_runs["out"]
    snap = torch.load(out / "snap.partial" / "checkpoints" / "last.pt", weights_only=False)
    assert snap["iteration"] == SNAPSHOT_AT
    steps: list[int] = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:  # another number of processes: one
        train(world_runs["dataset"], out / "snap", load_train_config(out / "ddp.toml"), progress=False,
              callback=lambda it, _v: steps.append(it))
    finally:
        torch.set_num_threads(threads)
    assert steps == list(range(SNAPSHOT_AT + 1, ITERATIONS + 1))  # from the checkpoint, not from the start
    _assert_same_weights(_weights(out / "ddp" / "model.pt"), _weights(out / "snap" / "model.pt"), _initial_weights(out))
    # the resumed log is the uninterrupted one's, each iteration once
    assert [r["iteration"] for r in _log(out / "snap")] == list(range(1, ITERATIONS + 1))


def test_ranks_that_disagree_are_refused_on_every_rank_in_one_line(world_runs: dict[str, Path]) -> None:
    out = world_runs["out"]
    r0, r1 = (json.loads((out / f"rank{r}.json").read_text()) for r in range(2))
    assert r0 == r1  # the same message on every rank (rank 0 prints it; the command keeps the others quiet)
    assert r0["config"] == "rank 1: config.optim.lr: 2e-06 is not rank 0's (1e-06): every process must train " \
                           "the same config"
    assert r0["dataset"].startswith("rank 1: dataset: manifest sha256 ") and "is not rank 0's (manifest sha256 " \
        in r0["dataset"]
    a, b = (part.split()[2] for part in r0["dataset"].split(" is not "))
    assert a != b and "\n" not in r0["dataset"]
    assert not (out / "refused-config").exists() and not (out / "refused-config.partial").exists()


def test_nproc_launches_the_ranks_and_a_refusal_is_one_line(world_runs: dict[str, Path], capfd) -> None:
    """`rvd train --nproc 2` (torch's elastic launcher): resuming the two-process run on the other dataset is
    refused by rank 0, broadcast to rank 1, and printed once; the exit code is rank 0's."""
    out = world_runs["out"]
    code = main(["train", str(world_runs["other"]), "--out", str(out / "ddp"), "--config", str(out / "ddp.toml"),
                 "--iterations", str(ITERATIONS + 5), "--nproc", "2", "--no-progress"])
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"rvd train: error: {out / 'ddp' / 'run.json'}: dataset.manifest_sha256: the run was "
                               f"trained on {world_runs['dataset']} (manifest sha256 ")
    assert (out / "ddp" / "manifest.json").is_file()  # left as it was


def test_the_global_batch_is_split_into_the_ranks_slots() -> None:
    one = list(IterationBatches(3, 6, 6))
    parts = [list(IterationBatches(3, 6, 6, rank=r, world_size=3)) for r in range(3)]
    for k, batch in enumerate(one):
        assert [key for part in parts for key in part[k]] == batch
    with pytest.raises(ValueError, match="batch_size: 6 does not divide among 4 processes"):
        IterationBatches(0, 1, 6, rank=0, world_size=4)


@pytest.mark.skipif(torch.cuda.device_count() < 2, reason="needs two CUDA devices (NCCL data parallel)")
def test_two_nccl_processes_on_two_gpus_follow_one_gpu(tmp_path: Path) -> None:
    """`rvd train --nproc 2` on CUDA: NCCL, one GPU per process, torch's SyncBatchNorm; the losses follow one
    GPU's within 1e-3 (cuDNN's kernels are not bitwise deterministic, TF32 convolutions)."""
    from test_train import write_dataset

    dataset = write_dataset(tmp_path / "ds", n=(8, 1, 1), seed=4, w=W, h=H)
    cfg = tmp_path / "cuda.toml"
    cfg.write_text(config_text(device='"cuda"', precision='"fp32"'))
    for n in (1, 2):
        assert main(["train", str(dataset), "--out", str(tmp_path / f"gpu{n}"), "--config", str(cfg), "--nproc", str(n),
                     "--no-progress"]) == 0
    two, one = _log(tmp_path / "gpu2"), _log(tmp_path / "gpu1")
    np.testing.assert_allclose([r["loss"] for r in two], [r["loss"] for r in one], rtol=1e-3)


if __name__ == "__main__":
    _rank_main(*sys.argv[1:4])
