"""An end-to-end test of a change to labelling, with rvd's pytest plugin (docs/ci.md).

Copy it into your tests; the drives are recorded once into the drive cache and served from it afterwards.
"""

import dataclasses

from rvd.dataset import open_dataset
from rvd.labelling.combine import CombineSettings
from rvd.labelling.pipeline import LabelSettings
from rvd.labelling.quality import label_quality


def test_the_long_camera_makes_the_labels_better_than_the_wide_camera_alone(rvd_dataset):
    dataset = open_dataset(rvd_dataset("ci-tiny", seeds=[8], seconds=10))
    table = label_quality(dataset, split="all")  # Table I against the simulator's truth
    assert table.ap("combined_vs_truth") > table.ap("wide_vs_truth") + 0.1


def test_a_stricter_score_threshold_keeps_fewer_labels(rvd_dataset):
    default = open_dataset(rvd_dataset("ci-tiny", seeds=[8], seconds=10))
    stricter = LabelSettings(combine=dataclasses.replace(CombineSettings(), score_threshold=0.6))
    strict = open_dataset(rvd_dataset("ci-tiny", seeds=[8], seconds=10, settings=stricter))  # the same drive
    assert strict.statistics["all"]["labels"] < default.statistics["all"]["labels"]


def test_my_change_passes_the_gate(rvd_check, pytestconfig):
    root = pytestconfig.rootpath
    outcome = rvd_check(root / "suites" / "smoke.toml", root / "suites" / "smoke.baseline.npz")
    assert outcome.exit_code == 0, outcome.markdown
    assert outcome.metric("transfer/within_bound")["now"] >= 0.95
