"""``check.md``: the verdict, the world, the code, and one row per metric (baseline, now, difference and interval)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from harness.check.compare import IMPROVED, REGRESSION, Comparison
from harness.check.suite import Suite


def _num(v: float | None) -> str:
    if v is None:
        return "-"
    v = v + 0.0  # no "-0"
    return f"{v:.4g}" if abs(v) < 1000 else f"{v:.0f}"


def _code(code: Mapping[str, Any] | None) -> str:
    if not code:
        return "-"
    commit = (code.get("git_commit") or "unknown commit")[:12]
    dirty = " (with uncommitted changes)" if code.get("git_dirty") else ""
    source, drive = str(code.get("source_sha256"))[:12], str(code.get("drive_code_sha256"))[:12]
    return f"{commit}{dirty}, source {source}, drive code {drive}"


def _headline(payload: Mapping[str, Any]) -> str:
    s = payload["summary"]
    if payload["update"]:
        return "**BASELINE WRITTEN** (`--update`): nothing was gated."
    if s["exit_code"] == 2:
        return "**REFUSED**: the world changed and the suite's rule is `strict` (exit 2)."
    if s["regressions"]:
        return f"**FAIL**: {s['regressions']} regression(s) established (exit 1)."
    return f"**PASS**: no regression (exit 0); {s['improvements']} improvement(s)."


def _world(payload: Mapping[str, Any]) -> list[str]:
    changed = payload["world"]["changed"]
    if not changed:
        return ["**The world**: every drive is byte for byte the baseline's: comparisons are paired (the same "
                "images, the same resamples).", ""]
    lines = ["**THE WORLD CHANGED**: the drives differ from the baseline's, so the simulator, a scenario or a "
             "library changed, not only the system under test. Rule "
             f"`{payload['world']['rule']}`: " + ("refused." if payload["world"]["rule"] == "strict" else
                                                   "compared unpaired (each side resampled on its own)."), "",
             "| case | drive | parts that differ |", "|---|---|---|"]
    for case, changes in changed.items():
        lines += [f"| {case} | {c['drive']} | {', '.join(c['parts'])} |" for c in changes]
    return [*lines, ""]


def check_markdown(suite: Suite, payload: Mapping[str, Any], comparisons: Sequence[Comparison]) -> str:
    """The report of a check (the payload of ``check.json`` and its comparisons)."""
    s = payload["summary"]
    level = s.get("level")
    lines = [f"# Check: {suite.name}", "", _headline(payload), ""]
    if suite.description:
        lines += [suite.description, ""]
    lines += _world(payload)
    lines += [f"**Code**: now {_code(payload['code']['now'])}; baseline {_code(payload['code']['baseline'])}.", ""]
    if comparisons:
        pct = f"{100 * level:.2f} %" if level is not None else "-"
        lines += [
            f"A regression is a drop beyond the tolerance whose {pct} bootstrap interval excludes zero "
            f"(family-wise false-alarm rate {suite.settings.false_alarm_rate:g} over {s['gated_rows']} gated rows, "
            "Bonferroni; docs/ci.md). Improvements are reported, never failed.", "",
            f"| case | metric | baseline | now | difference [{pct} interval] | tolerance | verdict |",
            "|---|---|---|---|---|---|---|"]
        for c in comparisons:
            diff = _num(c.difference)
            if c.interval is not None:
                diff += f" [{_num(c.interval[0])}, {_num(c.interval[1])}]"
            verdict = c.verdict if c.gated else f"{c.verdict} (not gated)"
            if c.verdict == REGRESSION and c.gated:
                verdict = f"**{verdict.upper()}**"
            elif c.verdict == IMPROVED:
                verdict = f"*{verdict}*"
            better = "higher" if c.higher_is_better else "lower"
            lines.append(f"| {c.case} | `{c.metric}` ({better} is better) | {_num(c.baseline)} | {_num(c.now)} | "
                         f"{diff} | {c.tolerance:g} | {verdict} |")
        lines.append("")
    secs = s["seconds"]
    lines += [f"Time: {secs['total']:.1f} s in all, of which the comparison {secs['compare']:.2f} s.", ""]
    return "\n".join(lines)
