"""``rvd run --seeds``: the study per seed on the engine, and the tables as mean and spread over seeds."""

from __future__ import annotations

import json
import statistics

import numpy as np
import pytest

from harness.seed_study import mean_sd, parse_seed_list
from rvd.cli import main
from rvd.errors import UserError


@pytest.mark.parametrize(("text", "seeds"), [("1-3", [1, 2, 3]), ("4,2", [4, 2]), ("1-2,9", [1, 2, 9]), ("7", [7])])
def test_seed_lists(text, seeds):
    assert parse_seed_list(text) == seeds


@pytest.mark.parametrize(("text", "reason"), [("3-1", "ends before it starts"), ("1,1", "more than once"),
                                              ("a", "expected an integer"), ("", "at least one seed")])
def test_bad_seed_lists_are_one_line(text, reason):
    with pytest.raises(UserError, match=reason):
        parse_seed_list(text)


def test_mean_sd_skips_undefined_values():
    assert mean_sd([None, None]) == (None, None, 0)
    assert mean_sd([0.5]) == (0.5, 0.0, 1)
    m, sd, n = mean_sd([0.2, None, 0.4])
    assert (round(m, 12), round(sd, 12), n) == (0.3, round(statistics.stdev([0.2, 0.4]), 12), 2)


def test_run_seeds_gives_one_study_per_seed_and_the_spread(tmp_path, ray_session, capsys):
    out = tmp_path / "study"
    assert main(["run", "ci-tiny", "--seeds", "1-2", "--seconds", "3", "--iterations", "1",
                 "--variants", "none,concat", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [1, 2]
    for seed in (1, 2):
        meta = json.loads((out / f"seed-{seed}" / "drive" / "meta.json").read_text())
        assert meta["seed"] == seed
        assert (out / f"seed-{seed}" / "report" / "report.md").is_file()
        for fusion in ("none", "concat"):
            assert (out / f"seed-{seed}" / "runs" / fusion / "manifest.json").is_file()
    # every cell of the summary is the mean +- sd of the seeds' own values
    per_seed = summary["per_seed"]
    md = (out / "summary.md").read_text()
    assert md in printed
    for variant in ("RGB only", "RGB + radar, concatenation"):
        values = [per_seed[str(s)]["table_iii"][variant]["vehicle"]["all"] for s in (1, 2)]
        defined = [v for v in values if v is not None]
        if len(defined) == 2:
            cell = f"{np.mean(defined):.3f} +- {statistics.stdev(defined):.3f}"
            assert f"| {variant} | {cell} |" in md.split("## Table III")[1]
