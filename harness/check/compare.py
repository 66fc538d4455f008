"""The gate's rule: a metric now against the baseline, with the bootstrap interval of the difference.

**The rule** (docs/ci.md). For a metric where higher is better, ``g = now - baseline`` (``baseline - now``
where lower is better), so a drop is ``g < 0``. The metric is a **regression** only when both

1. the drop exceeds the metric's tolerance: ``g < -tolerance``; and
2. the bootstrap interval of ``g`` lies wholly below zero (the drop is established, not noise);

an **improvement** when ``g > tolerance`` and the interval lies wholly above zero (reported, never failed);
otherwise **unchanged**. A metric without resamples (a timing) has no interval: rule 1 alone decides.

**Paired or unpaired.** When the world is the same (the drives' hashes equal the baseline's, so the
images and scans are the same), baseline and now are resampled with the same weights: the interval is
that of the difference on the same images. When the world changed, each side is resampled on its own
(independent draws) and the interval is that of the difference of two independent estimates: wider.

**The false-alarm rate.** The interval's level is ``1 - 2 alpha / M`` for ``M`` gated metric rows and the
suite's family-wise rate ``alpha`` (``false_alarm_rate``, default 0.05): each one-sided test errs with
probability at most ``alpha / M`` on a change that does not move the metric's expectation, so, by
Bonferroni, the whole check declares a false regression with probability at most ``alpha`` (as far as the
percentile bootstrap's coverage holds: docs/evaluation.md measured 92-95 % at 60-100 images). Identical
code on identical drives gives differences of exactly zero and never alarms.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.check.metrics import CaseEvidence, MetricSpec, rows_of, values
from harness.check.suite import CheckSettings, MetricRule
from rvd.evaluation.bootstrap import image_resamples

REGRESSION, IMPROVED, UNCHANGED, NOT_COMPARABLE, NO_VALUE = (
    "regression", "improved", "unchanged", "not comparable", "no value")
#: The now-side weights of an unpaired comparison come from the suite's seed plus this.
UNPAIRED_SEED_OFFSET = 1_000_003


@dataclass(frozen=True)
class Comparison:
    """One metric row of one case: the values, the difference now - baseline, its interval and the verdict."""

    case: str
    key: str
    row: str
    higher_is_better: bool
    tolerance: float
    gated: bool
    baseline: float | None
    now: float | None
    difference: float | None
    interval: tuple[float, float] | None
    paired: bool
    verdict: str

    @property
    def metric(self) -> str:
        return f"{self.key}/{self.row}" if self.row else self.key

    def to_json(self) -> dict[str, Any]:
        def r(v: float | None) -> float | None:
            return None if v is None else round(float(v), 6)

        return {"case": self.case, "metric": self.metric, "higher_is_better": self.higher_is_better,
                "tolerance": self.tolerance, "gated": self.gated, "baseline": r(self.baseline), "now": r(self.now),
                "difference": r(self.difference),
                "interval": None if self.interval is None else [r(self.interval[0]), r(self.interval[1])],
                "paired": self.paired, "verdict": self.verdict}


def gate_level(settings: CheckSettings, n_gated: int) -> float:
    """The two-sided level of each metric's interval: ``1 - 2 alpha / M`` (module docstring)."""
    return 1.0 - 2.0 * settings.false_alarm_rate / max(n_gated, 1)


def verdict(g: float | None, g_resampled: np.ndarray | None, tolerance: float, level: float
            ) -> tuple[str, tuple[float, float] | None]:
    """The verdict for an oriented difference ``g`` (positive: better) and its resamples, with the interval of
    ``g`` at ``level`` (None without at least two finite resamples)."""
    interval = None
    if g_resampled is not None:
        finite = g_resampled[np.isfinite(g_resampled)]
        if finite.size >= 2:
            lo, hi = np.percentile(finite, [50.0 * (1.0 - level), 50.0 * (1.0 + level)])
            interval = (float(lo), float(hi))
    if g is None:
        return NO_VALUE, interval
    if interval is None:
        if g_resampled is not None:  # resamples were asked for but none had a value: nothing is established
            return UNCHANGED, None
        return (REGRESSION if g < -tolerance else IMPROVED if g > tolerance else UNCHANGED), None
    if g < -tolerance and interval[1] < 0:
        return REGRESSION, interval
    if g > tolerance and interval[0] > 0:
        return IMPROVED, interval
    return UNCHANGED, interval


def unit_weights(ev: CaseEvidence, resamples: int, seed: int) -> dict[str, np.ndarray]:
    """(B, n) resample weights per unit kind of ``ev``: images from ``seed``, scans from ``seed + 1``."""
    n = ev.n_units
    return {"images": image_resamples(n["images"], resamples, seed),
            "scans": image_resamples(n["scans"], resamples, seed + 1)}


def compare_case(case: str, specs: Sequence[tuple[MetricSpec, MetricRule]], base: CaseEvidence, now: CaseEvidence,
                 *, paired: bool, settings: CheckSettings, level: float) -> list[Comparison]:
    """Every metric row of ``specs`` on one case, baseline against now (module docstring's rule)."""
    w_base = unit_weights(base, settings.resamples, settings.seed)
    w_now = w_base if paired else unit_weights(now, settings.resamples, settings.seed + UNPAIRED_SEED_OFFSET)
    out = []
    for spec, rule in specs:
        for row in rows_of(spec, now):
            wb = None if spec.units is None else w_base[spec.units]
            wn = None if spec.units is None else w_now[spec.units]
            try:
                b, b_res = values(spec, row, base, wb, precision=settings.precision)
            except KeyError:  # a system the baseline has no results of: named by the caller's suite check
                b, b_res = None, None
            n, n_res = values(spec, row, now, wn, precision=settings.precision)
            sign = 1.0 if spec.higher_is_better else -1.0
            if b is None or n is None:
                verdict_ = NO_VALUE if b is None and n is None else NOT_COMPARABLE
                out.append(Comparison(case, spec.key, row, spec.higher_is_better, rule.tolerance, rule.gate, b, n,
                                      None, None, paired, verdict_))
                continue
            g = sign * (n - b)
            g_res = None if b_res is None or n_res is None else sign * (n_res - b_res)
            v, interval = verdict(g, g_res, rule.tolerance, level)
            diff_interval = None if interval is None else (
                interval if sign > 0 else (-interval[1], -interval[0]))
            out.append(Comparison(case, spec.key, row, spec.higher_is_better, rule.tolerance, rule.gate, b, n, n - b,
                                  diff_interval, paired, v))
    return out
