"""``rvd generate``: a SPEC's drives on Ray are the drives ``rvd simulate`` makes, byte for byte,
whatever the workers, the order they finish in, a worker killed mid-drive, or a second node."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.generation import generate
from harness.generation_spec import load_spec
from rvd.cli import main
from rvd.dataset import SPLITS
from rvd.errors import UserError
from rvd.locks import folder_lock
from tests.interrupting import START_MOMENTS, await_moment, interrupt_and_check, start
from tests.listening import listeners

SECONDS = 1.5
SEEDS = (1, 2, 3)


def _spec(tmp: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp / name
    path.write_text(text)
    return path


def _tiny_spec(tmp: Path, seeds: str = "[1, 2, 3]", name: str = "spec.toml", extra: str = "") -> Path:
    return _spec(tmp, f"seconds = {SECONDS}\n{extra}\n[[drives]]\nscenario = \"ci-tiny\"\nseeds = {seeds}\n", name)


def _manifest(drive: Path) -> bytes:
    return (drive / "manifest.json").read_bytes()


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[int, bytes]:
    """The three drives as three `rvd simulate` calls make them: seed -> manifest bytes (which hold
    every file's sha256, so equal manifests mean equal drives)."""
    root = tmp_path_factory.mktemp("reference")
    out = {}
    for seed in SEEDS:
        drive = root / f"s{seed}"
        assert main(["simulate", "ci-tiny", "--seconds", str(SECONDS), "--seed", str(seed), "--out", str(drive),
                     "--quiet"]) == 0
        out[seed] = _manifest(drive)
    return out


def _check_same(out: Path, reference: dict[int, bytes]) -> None:
    for seed, manifest in reference.items():
        drive = out / "drives" / f"ci-tiny-s{seed}"
        assert _manifest(drive) == manifest, f"{drive} differs from `rvd simulate --seed {seed}`"
        for name in sorted(drive.parent.iterdir()):
            assert not name.name.endswith(".partial"), name


@pytest.fixture(scope="module")
def generated(tmp_path_factory, ray_session) -> Path:
    """The three drives made by `rvd generate` on two workers (a folder the tests below copy)."""
    root = tmp_path_factory.mktemp("generated")
    summary = generate(load_spec(_tiny_spec(root)), root / "gen", workers=2,
                       on_outcome=lambda outcome, done, total: GENERATED_OUTCOMES.append(outcome))
    assert (summary.made, summary.failed, summary.reused) == (3, 0, 0)
    return root / "gen"


#: The outcomes of the `generated` fixture's run.
GENERATED_OUTCOMES: list = []


def test_each_worker_builds_its_render_contexts_once_and_reuses_them_for_its_next_drives(generated):
    """The warm pool (issue 28): a worker process keeps its GL contexts between drives. Whichever worker makes
    which drive, the run builds at most one set per worker process and every other drive reuses one."""
    values = [o.value for o in GENERATED_OUTCOMES]
    assert len(values) == 3 and all(o.ok for o in GENERATED_OUTCOMES)
    pids = {v["pid"] for v in values}
    built = sum(v["render_contexts"]["built"] for v in values)
    reused = sum(v["render_contexts"]["reused"] for v in values)
    assert all(v["render_contexts"]["built"] + v["render_contexts"]["reused"] >= 1 for v in values)
    assert built <= len(pids) and reused >= len(values) - len(pids)
    assert len(pids) <= 2  # two workers


@pytest.mark.parametrize(("workers", "seeds"), [(2, "[1, 2, 3]"), (1, "[3, 2, 1]")])
def test_spec_gives_the_drives_simulate_gives(tmp_path, ray_session, reference, generated, workers, seeds):
    if workers == 2:
        out = generated
    else:
        out = tmp_path / "gen"
        summary = generate(load_spec(_tiny_spec(tmp_path, seeds)), out, workers=workers)
        assert (summary.made, summary.failed, summary.reused) == (3, 0, 0)
    _check_same(out, reference)
    assert json.loads((out / "failures.json").read_text()) == {"failures": []}
    plan = json.loads((out / "plan.json").read_text())
    assert [d["seed"] for d in plan["drives"]] == json.loads(seeds)
    assert not list((out / "running").iterdir())
    saved = json.loads((out / "summary.json").read_text())
    assert saved["made"] == 3 and saved["simulated_s_per_wall_s"] > 0
    assert saved["camera_frames"] == sum(
        json.loads((out / "drives" / f"ci-tiny-s{s}" / "meta.json").read_text())["sensors"]["cameras"]["camera_a"][
            "n_frames"] * 2 for s in SEEDS)


def test_rerun_skips_complete_drives_and_remakes_a_damaged_one(tmp_path, ray_session, reference, generated):
    spec = load_spec(_tiny_spec(tmp_path))
    out = tmp_path / "gen"
    shutil.copytree(generated, out)
    first = json.loads((out / "summary.json").read_text())
    again = generate(spec, out, workers=2)
    assert (again.made, again.reused) == (0, 3)
    saved = json.loads((out / "summary.json").read_text())  # the first run's figures are kept, in "runs"
    assert saved["runs"][0]["made"] == first["made"] == 3 and saved["runs"][0]["wall_s"] == first["wall_s"]
    assert saved["made"] == 0 and saved["workers"] == 0 and saved["requested_workers"] == 2  # no engine started
    frame = next((out / "drives" / "ci-tiny-s2" / "cameras" / "camera_a" / "frames").glob("*.npy.zst"))
    frame.write_bytes(frame.read_bytes()[:-10])  # truncated: no longer verifies
    third = generate(spec, out, workers=2)
    assert (third.made, third.reused) == (1, 2)
    _check_same(out, reference)


def test_a_drive_of_another_scenario_is_not_overwritten_without_force(tmp_path, ray_session):
    out = tmp_path / "gen"
    generate(load_spec(_tiny_spec(tmp_path, seeds="[1]")), out, workers=1)
    changed = _spec(tmp_path, f"seconds = {SECONDS}\n[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1]\n"
                              "[drives.overrides]\n\"radar.range_rate_noise_mps\" = 0.5\n", "changed.toml")
    assert generate(load_spec(_tiny_spec(tmp_path, seeds="[1]")), out, workers=1).reused == 1
    with pytest.raises(UserError, match="another scenario, seed or override"):
        generate(load_spec(changed), out, workers=1)
    assert generate(load_spec(changed), out, workers=1, force=True).made == 1


def test_a_killed_worker_has_its_drive_made_again(tmp_path, ray_session, reference):
    out = tmp_path / "gen"
    spec = load_spec(_tiny_spec(tmp_path))
    result: dict = {}
    run = threading.Thread(target=lambda: result.setdefault("summary", generate(spec, out, workers=2)))
    run.start()
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and time.monotonic() < deadline and run.is_alive():
        for marker in (out / "running").glob("*.json") if (out / "running").exists() else ():
            try:
                pid = json.loads(marker.read_text())["pid"]
            except (OSError, ValueError):
                continue
            os.kill(pid, signal.SIGKILL)
            killed = marker.stem
            break
        time.sleep(0.05)
    run.join(timeout=300)
    assert killed is not None, "no drive was seen running"
    summary = result["summary"]
    assert (summary.made, summary.failed) == (3, 0)
    _check_same(out, reference)


def test_a_broken_entry_is_recorded_and_the_others_are_made(tmp_path, ray_session, reference):
    broken = tmp_path / "broken.net.xml"
    broken.write_text("<net> this is not a SUMO network")
    spec = _spec(tmp_path, f"seconds = {SECONDS}\n"
                           "[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1]\n"
                           "[[drives]]\nscenario = \"sumo-highway\"\nname = \"broken\"\nseeds = [5]\n"
                           f"[drives.overrides]\n\"traffic.sumo.network\" = \"file\"\n"
                           f"\"traffic.sumo.net_file\" = \"{broken}\"\n")
    out = tmp_path / "gen"
    assert main(["generate", str(spec), "--out", str(out), "--workers", "2", "--quiet", "--label"]) == 1
    failures = json.loads((out / "failures.json").read_text())["failures"]
    assert [f["drive"] for f in failures] == ["broken-s5"]
    assert "\n" not in failures[0]["reason"] and "sumo-highway.toml: traffic: sumo" in failures[0]["reason"]
    assert not (out / "drives" / "broken-s5").exists()
    assert _manifest(out / "drives" / "ci-tiny-s1") == reference[1]
    # --label labelled the drive that was made (several drives: tests/rvd/test_label_many.py)
    dataset = json.loads((out / "dataset" / "manifest.json").read_text())
    assert [d["name"] for d in dataset["drives"]] == ["ci-tiny-s1"]


def test_two_runs_into_one_folder_cannot_both_write(tmp_path, ray_session):
    out = tmp_path / "gen"
    refused = rf"{out}: locked by rvd generate \(pid {os.getpid()}\); wait for it or stop it"
    with folder_lock(out, "generate"), pytest.raises(UserError, match=refused):
        generate(load_spec(_tiny_spec(tmp_path, seeds="[1]")), out, workers=1)
    assert not (out / "drives").exists()


@pytest.mark.parametrize(("text", "key"), [
    ("[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1]\ncolour = 3\n", "drives[0].colour: unknown key"),
    ("[[drives]]\nscenario = \"ci-tiny\"\nseeds = [\"5-2\"]\n", "drives[0].seeds[0]: range '5-2' ends before"),
    ("[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1, 1]\n", "drives[0].seeds: seed 1 is given more than once"),
    ("[[drives]]\nscenario = \"ci-tiny\"\n", "drives[0].seeds: required key is missing"),
    ("[[drives]]\nscenario = \"no-such\"\nseeds = [1]\n", "drives[0].scenario: no such file"),
    ("[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1]\n[drives.matrix]\n\"radar.range_rate_noise_mps\" = [1.0, -2.0]\n",
     "drives[0].matrix.radar.range_rate_noise_mps: must be >= 0.0"),
    ("[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1]\n[drives.overrides]\n\"radar.no_such_knob\" = 1.0\n",
     "drives[0].overrides.radar.no_such_knob: unknown key"),
    ("[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1]\n[drives.overrides]\nseed = 4\n",
     "drives[0].overrides.seed: set by the SPEC's own key 'seeds'"),
    ("[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1]\n[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1]\n",
     "drives[1].name: drive 'ci-tiny-s1' is also made by drives[0]"),
    ("retries = -1\n[[drives]]\nscenario = \"ci-tiny\"\nseeds = [1]\n", "retries: expected an integer in [0, 10]"),
    ("drives = []\n", "drives: needs at least one"),
    ("[[drives]\n", "-: not valid TOML"),
])
def test_a_bad_spec_is_one_line_naming_file_and_key(tmp_path, capsys, text, key):
    spec = _spec(tmp_path, text)
    assert main(["generate", str(spec), "--out", str(tmp_path / "gen"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert f"{spec}: {key}" in err
    assert not (tmp_path / "gen").exists()


def test_matrix_expands_to_every_combination(tmp_path):
    spec = _spec(tmp_path, "[[drives]]\nscenario = \"ci-tiny\"\nname = \"noise\"\nseeds = \"7-8\"\n"
                           "[drives.matrix]\n\"radar.range_rate_noise_mps\" = [0.12, 1.0, 4.0]\n"
                           "radar.dropout_probability = [0.1, 0.5]\n")
    plan = load_spec(spec)
    assert len(plan.units) == 12
    assert plan.units[0].name == "noise-m0-s7" and plan.units[-1].name == "noise-m5-s8"
    got = {(u.scenario.radar.range_rate_noise_mps, u.scenario.radar.dropout_probability) for u in plan.units}
    assert got == {(a, b) for a in (0.12, 1.0, 4.0) for b in (0.1, 0.5)}
    assert {u.scenario.seed for u in plan.units} == {7, 8}


@pytest.mark.slow
def test_a_two_node_cluster_runs_a_spec_through_address(tmp_path, reference):
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, connect=False,
                      head_node_args={"num_cpus": 1, "node_ip_address": "127.0.0.1", "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        out = tmp_path / "gen"
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
        done = subprocess.run([sys.executable, "-m", "rvd.cli", "generate", str(_tiny_spec(tmp_path)), "--out",
                               str(out), "--address", cluster.address, "--quiet"],
                              check=False, capture_output=True, text=True, env=env, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        assert "3 made" in done.stdout and "on 2 worker(s)" in done.stdout
        _check_same(out, reference)
    finally:
        cluster.shutdown()
        shutil.rmtree(tmp_path / "gen", ignore_errors=True)


SPECS = sorted((Path(__file__).resolve().parents[2] / "specs").glob("*.toml"))


@pytest.fixture(scope="module")
def shipped(tmp_path_factory, ray_session):
    """Each shipped SPEC generated once for the file: (its summary, its folder)."""
    made: dict[Path, tuple[object, Path]] = {}

    def make(spec: Path) -> tuple[object, Path]:
        if spec not in made:
            out = tmp_path_factory.mktemp("shipped") / "gen"
            made[spec] = (generate(load_spec(spec), out, workers=2), out)
        return made[spec]
    return make


@pytest.mark.parametrize("spec", SPECS, ids=[p.stem for p in SPECS])
def test_every_shipped_spec_runs(shipped, spec):
    plan = load_spec(spec)
    summary, out = shipped(spec)
    assert (summary.made, summary.failed) == (len(plan.units), 0)
    for unit in plan.units:
        meta = json.loads((out / "drives" / unit.name / "meta.json").read_text())
        assert meta["seed"] == unit.seed
        for key, value in unit.overrides.items():  # the override is what the drive was made with
            section, _, field = key.rpartition(".")
            table = meta["scenario"]
            for part in section.split("."):
                table = table[part]
            assert table[field] == value, (unit.name, key)


def test_the_haze_noise_spec_labelled_keeps_each_traffic_on_one_side(tmp_path, shipped, capsys):
    """ci-haze-noise: 2 seeds x 4 looks. Labelled, the four drives of a seed go to one split together (issue 27:
    whole traffic to each split), so the test split's traffic is one that no training frame has seen; the
    assignment is printed; all four looks of one seed alone are refused in one line."""
    from rvd.dataset import open_dataset

    spec = Path(__file__).resolve().parents[2] / "specs" / "ci-haze-noise.toml"
    _, out = shipped(spec)  # the drives made once for the file; this run labels them
    assert main(["generate", str(spec), "--out", str(out), "--workers", "2", "--label"]) == 0
    printed = capsys.readouterr().out
    assert "split by traffic: train: ci-haze-noise-m0-s1 (traffic " in printed
    ds = open_dataset(out / "dataset")
    seed_of = {d["name"]: d["seed"] for d in ds.manifest["drives"]}
    seeds = {split: {seed_of[d["name"]] for d in ds.manifest["drives"] if d["splits"][split]} for split in SPLITS}
    assert seeds["train"] == {1} and seeds["test"] == {2} and not seeds["val"]
    assert ds.manifest["split_rule"]["rule"] == "traffic" and ds.manifest["split_rule"]["shared"] == []
    one_seed = sorted((out / "drives").glob("*-s1"))
    assert main(["label", *map(str, one_seed), "--out", str(tmp_path / "one"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "all 4 drives share one traffic" in err and "--allow-shared-traffic" in err
    assert not (tmp_path / "one").exists()
    assert main(["label", *map(str, one_seed), "--out", str(tmp_path / "one"), "--quiet", "--workers", "1",
                 "--allow-shared-traffic"]) == 0
    manifest = open_dataset(tmp_path / "one").manifest
    assert manifest["settings"]["allow_shared_traffic"] is True and manifest["split_rule"]["shared"]


def _ray_daemons() -> set[int]:
    out = subprocess.run(["ps", "-eo", "pid,comm"], capture_output=True, text=True, check=True).stdout
    return {int(line.split()[0]) for line in out.splitlines()[1:]
            if line.split()[-1] in ("raylet", "gcs_server")}


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_and_a_rerun_resumes(tmp_path, reference):
    """SIGINT to `rvd generate` (its own local Ray instance): exit 130, no Ray process left, and the
    same command again finishes the drives, identical to `rvd simulate`'s, every socket of its Ray instance
    listening on 127.0.0.1 meanwhile.

    Three drives on one worker, signalled once the first has started: two are still to come, so the
    signal always interrupts (with one drive, a quick machine sometimes finished it first: exit 0)."""
    before = _ray_daemons()
    out = tmp_path / "gen"
    spec = _tiny_spec(tmp_path)
    cmd = [sys.executable, "-m", "rvd.cli", "generate", str(spec), "--out", str(out), "--workers", "1", "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    # SIGINT as a terminal gives it: a suite started in the background by a non-interactive shell (`cmd &`)
    # runs with SIGINT ignored, and an ignored signal stays ignored across exec, so the child would never
    # see it (exit 0 after making every drive). A handled signal is reset to the default at exec.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                                start_new_session=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "running").exists() and any((out / "running").iterdir()):
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted" in err
    # Ray's daemons take a moment to exit after the driver (longer on a loaded machine): wait up to 30 s.
    deadline = time.monotonic() + 30
    while not _ray_daemons() <= before and time.monotonic() < deadline:
        time.sleep(0.5)
    assert _ray_daemons() <= before, "a Ray process outlived the interrupted command by 30 s"
    # The rerun, its process tree's listening sockets polled while it runs: all on loopback (issue 28).
    rerun = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    seen: set = set()
    while rerun.poll() is None:
        seen.update(listeners(rerun.pid))
        time.sleep(0.25)
    _, err = rerun.communicate(timeout=600)
    assert rerun.returncode == 0, err[-2000:]
    assert {"gcs_server", "raylet"} <= {item.command for item in seen}, seen
    assert all(item.loopback for item in seen), sorted(f"{i.command} {i.address}:{i.port}" for i in seen)
    _check_same(out, reference)
    assert sorted(p.name for p in (out / "drives").iterdir()) == [f"ci-tiny-s{s}" for s in SEEDS]


#: When the interrupt comes: the moments of Ray's start (tests/interrupting.py), once the first drive runs, and
#: at a seeded delay (seconds from the start, drawn in [0.7, 12]: 2.1 s).
INTERRUPT_MOMENTS = (*START_MOMENTS, "first-drive", "seed-44")


@pytest.mark.slow
@pytest.mark.parametrize("moment", INTERRUPT_MOMENTS)
def test_ctrl_c_at_any_moment_exits_130_and_leaves_nothing_running_or_half_made(tmp_path, reference, moment):
    """Ctrl-C as a terminal sends it (SIGINT to the whole process group) at a given or seeded moment: exit 130
    (0 when the run had finished first), no crash, no process of the command's session left after 30 s, and
    every drive that looks complete is the drive `rvd simulate` makes (the rest are not readable as drives)."""
    from rvd.drive import is_complete_drive

    out = tmp_path / "gen"
    proc = start(["generate", str(_tiny_spec(tmp_path)), "--out", str(out), "--workers", "1", "--quiet"])
    await_moment(proc, moment, lambda: (out / "running").exists() and any((out / "running").iterdir()))
    finished_first = interrupt_and_check(proc)
    made = sorted((out / "drives").iterdir()) if (out / "drives").exists() else []
    for drive in made:
        if is_complete_drive(drive):
            seed = int(drive.name.rsplit("-s", 1)[1])
            assert _manifest(drive) == reference[seed], drive
    if finished_first:
        assert sum(is_complete_drive(d) for d in made) == len(SEEDS)


def test_an_output_folder_that_cannot_be_made_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["generate", str(_tiny_spec(tmp_path, seeds="[1]")), "--out", str(blocker / "gen"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"{blocker / 'gen'}: cannot be created: Not a directory" in err


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(1, 4), min_size=1, max_size=3, unique=True),
       st.lists(st.sampled_from([400.0, 1000.0, 3000.0]), min_size=1, max_size=3, unique=True),
       st.lists(st.sampled_from([0.0, 0.1, 0.5]), min_size=1, max_size=2, unique=True))
def test_every_spec_matrix_keeps_each_seeds_traffic_on_one_side(tmp_path_factory, seeds, haze, dropout):
    """Over SPECs with matrices of look and sensor keys: every drive of one seed has one traffic identity, drives
    of different seeds have different ones, and the split plan never puts one traffic on two sides."""
    from rvd.labelling.splits import SharedTrafficError, traffic_identity, traffic_splits

    spec = tmp_path_factory.mktemp("spec") / "spec.toml"
    spec.write_text(f'seconds = 1.5\n[[drives]]\nscenario = "ci-tiny"\nseeds = {seeds}\n[drives.matrix]\n'
                    f'"cameras.haze_visibility_m" = {[[h, h] for h in haze]}\n'
                    f'"radar.dropout_probability" = {dropout}\n')
    plan = load_spec(spec)
    ids = [traffic_identity({"scenario": json.loads(json.dumps(u.scenario.to_dict())), "seed": u.seed})
           for u in plan.units]
    by_seed: dict[int, set[str]] = {}
    for u, i in zip(plan.units, ids, strict=True):
        by_seed.setdefault(u.seed, set()).add(i)
    assert all(len(v) == 1 for v in by_seed.values())
    assert len({next(iter(v)) for v in by_seed.values()}) == len(seeds)
    try:
        splits = traffic_splits(ids)
    except SharedTrafficError:
        assert len(seeds) == 1 and len(ids) > 1
        return
    side: dict[str, set[str]] = {}
    for i, s in zip(ids, splits, strict=True):
        side.setdefault(i, set()).add(s)
    assert all(len(v) == 1 for v in side.values())


def test_each_drive_unit_renders_on_its_share_of_the_cores(monkeypatch):
    """llvmpipe's threads per unit: the machine's cores among the local workers (a lone worker uses them all,
    as a plain loop does), never fewer than one; one on a cluster, whose nodes' cores are not known here."""
    from harness.generation import render_threads

    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    assert [render_threads(w, None) for w in (1, 2, 3, 8, 16)] == [8, 4, 2, 1, 1]
    assert render_threads(1, "auto") == render_threads(4, "127.0.0.1:6379") == 1
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert render_threads(1, None) == 1


def test_the_looks_spec_changes_images_and_contrast_never_a_truth_box(shipped):
    """ci-looks: one traffic under plain, varied and randomised (issue 29). The drives' truth boxes, ids and
    visible pixel counts are the same arrays; the frames and the contrast measured on them are not; each
    drive's meta says the look it drew."""
    from rvd.drive import open_drive

    spec = Path(__file__).resolve().parents[2] / "specs" / "ci-looks.toml"
    _, out = shipped(spec)
    drives = {p: open_drive(out / "drives" / f"ci-looks-m{m}-s4") for m, p in enumerate(("plain", "varied",
                                                                                       "randomised"))}
    plain = drives["plain"]
    for preset, d in drives.items():
        meta = json.loads((out / "drives" / f"ci-looks-m{list(drives).index(preset)}-s4" / "meta.json").read_text())
        assert meta["rendering"]["conditions"]["look"]["preset"] == preset
        for cam in ("camera_a", "camera_b"):
            a, b = plain.truth_camera(cam), d.truth_camera(cam)
            assert len(a.actor_id) > 0
            for column in ("frame_index", "actor_id", "boxes_xyxy_px", "visible_px", "visibility", "truncation"):
                assert np.array_equal(getattr(a, column), getattr(b, column)), (preset, cam, column)
            if preset != "plain":
                assert not np.array_equal(a.contrast, b.contrast)
                i = int(plain.rendered_frames(cam)[0])
                assert not np.array_equal(plain.frame(cam, i), d.frame(cam, i))
