"""End to end on a shipped scenario: `rvd simulate ci-tiny` -> `rvd label` -> label quality.

The paper's Table I: combined labels recover the truth far better than the wide camera alone
(0.118 -> 0.360 AP), the gain coming from small objects that only the long camera resolves.
The drive is simulated in a subprocess (the renderer's GL context and the traffic backend stay
out of the test process), rendering only the frames labelling selects.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rvd.dataset import open_dataset
from rvd.labelling.pipeline import label_drives
from rvd.labelling.quality import label_quality

SECONDS = 8


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("e2e") / "drive"
    cmd = [sys.executable, "-m", "rvd.cli", "simulate", "ci-tiny", "--out", str(out), "--seconds", str(SECONDS),
           "--render-frames", "selected", "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


@pytest.mark.slow
def test_combined_labels_beat_wide_only_most_on_small_objects(simulated: Path, tmp_path: Path) -> None:
    manifest = label_drives([simulated], tmp_path / "ds")
    ds = open_dataset(tmp_path / "ds")
    assert (ds.width_px, ds.height_px) == (320, 128)  # ci-tiny's half-resolution rig
    assert sum(manifest["splits"].values()) >= 10
    stats = manifest["statistics"]["all"]
    # the long camera provides most of the small labels, the wide camera the large ones
    by_src = stats["by_source_and_size"]
    assert by_src["B"]["small"] > 3 * by_src["A"]["small"]
    assert by_src["A"]["large"] >= by_src["B"]["large"]

    q = label_quality(ds, "all")  # every frame has truth: use them all, there are few
    a_all, b_all = q.ap("wide_vs_truth"), q.ap("combined_vs_truth")
    a_small, b_small = q.ap("wide_vs_truth", size="small"), q.ap("combined_vs_truth", size="small")
    assert a_all is not None and b_all is not None and a_small is not None and b_small is not None
    assert b_all > a_all + 0.1, (a_all, b_all)
    assert b_small > a_small + 0.15, (a_small, b_small)
    # relative to where it starts, small objects gain the most
    assert b_small / max(a_small, 1e-3) > b_all / a_all
    # the labels are precise: wide-only detections agree with them better than with the truth
    assert q.ap("wide_vs_combined") > a_all
