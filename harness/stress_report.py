"""The stress report (``DIR/report.md``) and its plots (``DIR/plots/``), from ``stress.json``'s content.

What it says, per class that has truth (docs/stress.md, "Reading the report"):

* **Headline**, one paragraph per system: at each level, the distance bin (going away from the camera)
  and the box-height bin (going down in size) at which recall at the operating precision first falls
  below :data:`HEADLINE_RECALL`, with the interval, and the bin before it.
* **Classes a system reports**: a system that made no detection of a class at any level (a people
  detector and vehicles) is not tabled for it; a note says so.
* **Identical systems once**: a system whose metrics equal an earlier one's in every cell of every
  level is not tabled again; a note says so.
* **Thin bins marked**: a cell with fewer than :data:`MIN_TRUTH` perceivable truth boxes is marked
  ``†`` (its interval is too wide to use), an empty bin is ``n/a``.
* **Leakage**: a system trained on the traffic of the scored frames is flagged above its tables.
* **Plots** where no line hides another: per system and binning, one line per level with its own
  marker and a small horizontal offset, 95 % intervals as bars; empty bins are gaps in the line (no
  truth there: nothing to measure), as the caption says.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rvd.detectors.scoring import results_identical

#: The recall the headline reads the limit at.
HEADLINE_RECALL = 0.5
#: Fewer perceivable truth boxes than this in a cell: its interval is too wide to use (marked †).
MIN_TRUTH = 30
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
_BINNINGS = (("depth_m", "distance"), ("height_px", "box height"))


def _fmt(value: float | None, ci: Sequence[float] | None) -> str:
    if value is None:
        return "n/a"
    return f"{value:.2f}" + ("" if ci is None else f" [{ci[0]:.2f}, {ci[1]:.2f}]")


def _cell(row: Mapping[str, Any], value: str, ci: str) -> str:
    text = _fmt(row[value], row[ci])
    return text + " †" if row[value] is not None and row["n_truth"] < MIN_TRUTH else text


def level_name(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in values.items())


def report_classes(result: Mapping[str, Any]) -> list[str]:
    """The classes with perceivable truth at some level (the truth is the same for every system)."""
    out: list[str] = []
    for level in result["levels"]:
        for system in level["systems"].values():
            for name, c in system["classes"].items():
                if c["all"]["n_truth"] > 0 and name not in out:
                    out.append(name)
            break
    return out


def reports_class(result: Mapping[str, Any], system: str, cls: str) -> bool:
    """Whether ``system`` made any detection of ``cls`` at some level (a people detector reports no vehicles:
    its vehicle rows would be zeros that say nothing about it)."""
    for level in result["levels"]:
        a = level["systems"][system]["classes"].get(cls, {}).get("all")
        if a is not None and (a["n_tp"] + a["n_fp"] > 0 or a["n_nonperceivable_found"] > 0):
            return True
    return False


def duplicates(result: Mapping[str, Any]) -> dict[str, str]:
    """{system: the earlier system it equals in every cell of every level}."""
    same: dict[str, str] = {}
    systems = result["systems"]
    for i, s in enumerate(systems):
        for t in systems[:i]:
            if t not in same and all(results_identical(lv["systems"][s], lv["systems"][t]) for lv in result["levels"]):
                same[s] = t
                break
    return same


def _limit(rows: Sequence[Mapping[str, Any]], order: Sequence[int]) -> str:
    """Where recall first falls below the headline level along ``order`` (indices of ``rows``)."""
    before = None
    for i in order:
        r = rows[i]
        if r["recall_at_precision"] is None:
            continue
        if r["recall_at_precision"] < HEADLINE_RECALL:
            shown = f"{r['bin']} ({_cell(r, 'recall_at_precision', 'recall_ci')})"
            if before is None:
                return f"below {HEADLINE_RECALL:g} already at {shown}"
            b = rows[before]
            after = f"{b['bin']} ({_cell(b, 'recall_at_precision', 'recall_ci')})"
            return f"below {HEADLINE_RECALL:g} from {shown}, after {after}"
        before = i
    if before is None:
        return "no truth in any bin"
    return f"never below {HEADLINE_RECALL:g} (last bin with truth: {rows[before]['bin']}, " \
           f"{_cell(rows[before], 'recall_at_precision', 'recall_ci')})"


def headline(result: Mapping[str, Any], system: str, cls: str) -> list[str]:
    p = result["metrics"]["precision"]
    lines = [f"**{system}**, {cls}, recall at precision {p:g}:", ""]
    for level in result["levels"]:
        c = level["systems"][system]["classes"].get(cls)
        if c is None:
            continue
        depth = c["bins"]["depth_m"]
        height = c["bins"]["height_px"]
        lines.append(f"- {level_name(level['values'])}: by distance {_limit(depth, range(len(depth)))}; "
                     f"by box height {_limit(height, range(len(height) - 1, -1, -1))}; "
                     f"all: {_cell(c['all'], 'recall_at_precision', 'recall_ci')}.")
    return [*lines, ""]


def _leak_lines(result: Mapping[str, Any], system: str) -> list[str]:
    shared, unknown = set(), False
    for level in result["levels"]:
        leak = level.get("leakage", {}).get(system, {"known": False, "shared": []})
        unknown |= not leak["known"]
        shared |= {f"{x['scenario']} seed {x['seed']}" for x in leak["shared"]}
    if shared:
        return [f"> **Leakage:** {system} was trained on drives of the same traffic as these frames "
                f"({', '.join(sorted(shared))}): its figures are not those of unseen traffic.", ""]
    if unknown:
        return [f"> {system} does not say what it was trained on: leakage unknown.", ""]
    return []


def _tables(result: Mapping[str, Any], system: str, cls: str) -> list[str]:
    p = result["metrics"]["precision"]
    lines: list[str] = []
    first = result["levels"][0]["systems"][system]["classes"].get(cls)
    if first is None:
        return lines
    for attribute, title in _BINNINGS:
        bins = [r["bin"] for r in first["bins"][attribute]]
        lines += [f"### {system}: {cls} by {title}", "",
                  "| level | metric | " + " | ".join(bins) + " | all |",
                  "|---|---|" + "---:|" * (len(bins) + 1)]
        for level in result["levels"]:
            c = level["systems"][system]["classes"][cls]
            rows = c["bins"][attribute]
            name = level_name(level["values"])
            lines.append(f"| {name} | recall@{p:g} | " + " | ".join(_cell(r, "recall_at_precision", "recall_ci")
                                                                   for r in rows)
                         + f" | {_cell(c['all'], 'recall_at_precision', 'recall_ci')} |")
            lines.append(f"| {name} | AP | " + " | ".join(_cell(r, "ap", "ap_ci") for r in rows)
                         + f" | {_cell(c['all'], 'ap', 'ap_ci')} |")
            lines.append(f"| {name} | truth (np/found) | " + " | ".join(
                f"{r['n_truth']} ({r['n_nonperceivable']}/{r['n_nonperceivable_found']})" for r in rows)
                + f" | {c['all']['n_truth']} ({c['all']['n_nonperceivable']}/{c['all']['n_nonperceivable_found']}) |")
        lines.append("")
    return lines


def report_markdown(result: Mapping[str, Any], figures: Mapping[str, Path]) -> str:
    """The report (module docstring)."""
    p = result["metrics"]["precision"]
    classes = report_classes(result)
    same = duplicates(result)
    shown = [s for s in result["systems"] if s not in same]
    lines = [f"# Stress test: {result['scenario']}, knobs {', '.join(result['knobs'])}", "",
             f"Seeds {result['seeds']}, {result['duration_s']:g} s per drive; {len(result['levels'])} levels; "
             f"systems {', '.join(result['systems'])}. Recall at precision {p:g} and VOC2012 AP at IoU 0.5 "
             f"against the truth, with 95 % image-level bootstrap intervals ({result['metrics']['resamples']} "
             f"resamples, seed {result['metrics']['seed']}). Truth that is not perceivable is not scored; its "
             "count is shown as `np` (found by the system: `found`). `†`: fewer than "
             f"{MIN_TRUTH} perceivable truth boxes in the cell, too few for a usable interval; `n/a`: no truth "
             "in the bin.", ""]
    for s, t in same.items():
        lines += [f"> {s} gives the same figures as {t} in every cell of every level: shown once, as {t}.", ""]
    for system in shown:
        silent = [cls for cls in classes if not reports_class(result, system, cls)]
        if silent:
            lines += [f"> {system} made no detection of {', '.join(silent)} at any level: not tabled for it.", ""]
    lines += ["## Headline", ""]
    for cls in classes:
        for system in shown:
            if reports_class(result, system, cls):
                lines += headline(result, system, cls)
    lines += ["## Tables", ""]
    for system in shown:
        lines += _leak_lines(result, system)
        for cls in classes:
            if reports_class(result, system, cls):
                lines += _tables(result, system, cls)
    for cls in classes:
        lines += _differences_markdown(result, cls)
    if figures:
        lines += ["## Plots", "", "One line per level, each with its own marker and a small horizontal offset so "
                  "that none hides another; bars are 95 % intervals. A gap in a line is a bin with no perceivable "
                  "truth at that level: there is nothing to measure there.", ""]
        for title, path in figures.items():
            lines += [f"![{title}]({path.parent.name}/{path.name})", ""]
    return "\n".join(lines)


def _differences_markdown(result: Mapping[str, Any], cls: str) -> list[str]:
    """Per compared pair: AP(a) - AP(b) by distance and level, with the interval and a verdict."""
    lines: list[str] = []
    pairs = list(result["levels"][0].get("differences", {})) if result["levels"] else []
    for pair in pairs:
        first = result["levels"][0]["differences"][pair].get(cls)
        if first is None:
            continue
        bins = [r["bin"] for r in first["bins"]]
        lines += [f"## Advantage {pair}: AP difference by distance ({cls})", "",
                  "Paired over the same images and resamples; **bold** where the 95 % interval excludes zero.", "",
                  "| level | " + " | ".join(bins) + " | all |", "|---|" + "---:|" * (len(bins) + 1)]
        for level in result["levels"]:
            d = level["differences"][pair][cls]
            cells = [_fmt_difference(r) for r in [*d["bins"], d["all"]]]
            lines.append(f"| {level_name(level['values'])} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _fmt_difference(row: Mapping[str, Any]) -> str:
    d, ci = row["difference"], row["ci"]
    if d is None:
        return "n/a"
    text = f"{d:+.2f}" if ci is None else f"{d:+.2f} [{ci[0]:+.2f}, {ci[1]:+.2f}]"
    return f"**{text}**" if row.get("established") else text


def _centre(row: Mapping[str, Any], attribute: str) -> float:
    """A bin's x position: its middle; an open last bin sits one step past its lower edge (geometric for
    heights, which are plotted on a log axis)."""
    lo, hi = row["lo"], row["hi"]
    if attribute == "height_px":
        return math.sqrt(lo * hi) if hi is not None else lo * math.sqrt(2.0)
    return (lo + hi) / 2 if hi is not None else lo + 12.5


def _recall_plot(plt: Any, result: Mapping[str, Any], system: str, cls: str, attribute: str, title: str,
                 path: Path) -> Path:
    from rvd.evaluation.plots import save_figure_png

    p = result["metrics"]["precision"]
    fig, ax = plt.subplots(figsize=(7, 4))
    n = len(result["levels"])
    for i, level in enumerate(result["levels"]):
        c = level["systems"][system]["classes"].get(cls)
        if c is None:
            continue
        rows = c["bins"][attribute]
        offset = (i - (n - 1) / 2) * 0.03  # a few per cent of a bin: no line hides another
        x = [_centre(r, attribute) * (1 + offset) if attribute == "height_px" else _centre(r, attribute) + 25 * offset
             for r in rows]
        y = [math.nan if r["recall_at_precision"] is None else r["recall_at_precision"] for r in rows]
        lo = [0 if r["recall_ci"] is None else max(0.0, y[k] - r["recall_ci"][0]) for k, r in enumerate(rows)]
        hi = [0 if r["recall_ci"] is None else max(0.0, r["recall_ci"][1] - y[k]) for k, r in enumerate(rows)]
        ax.errorbar(x, y, yerr=[lo, hi], marker=_MARKERS[i % len(_MARKERS)], capsize=3, markersize=5,
                    label=level_name(level["values"]))
    if attribute == "height_px":
        ax.set_xscale("log", base=2)
        ax.set_xlabel("box height in the dataset image (px, log scale)")
    else:
        ax.set_xlabel("distance (m)")
    ax.axhline(HEADLINE_RECALL, color="0.6", lw=0.8, ls=":")
    ax.set_ylabel(f"recall at precision {p:g}")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{system}: {cls} recall against {title} (gaps: no truth in the bin)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = save_figure_png(fig, path)
    plt.close(fig)
    return out


def plots(result: Mapping[str, Any], folder: Path) -> dict[str, Path]:
    """Per class and shown system: recall against distance and against box height, one line per level; and
    every shown system's overall AP against the levels (module docstring)."""
    from rvd.evaluation.plots import _figure, save_figure_png

    plt = _figure()
    out: dict[str, Path] = {}
    same = duplicates(result)
    shown = [s for s in result["systems"] if s not in same]
    for cls in report_classes(result):
        stem_cls = "" if cls == "vehicle" else f"_{cls}"
        for system in (s for s in shown if reports_class(result, s, cls)):
            stem = system.replace(":", "_")
            for attribute, title in _BINNINGS:
                suffix = "distance" if attribute == "depth_m" else "height"
                path = folder / f"{stem}{stem_cls}_recall_by_{suffix}.png"
                out[f"{system}: {cls} recall against {title}, per level"] = _recall_plot(
                    plt, result, system, cls, attribute, title, path)
        fig, ax = plt.subplots(figsize=(7, 4))
        names = [level_name(level["values"]) for level in result["levels"]]
        for i, system in enumerate(shown):
            ys, lo, hi = [], [], []
            for level in result["levels"]:
                a = level["systems"][system]["classes"].get(cls, {}).get("all", {})
                v = a.get("ap")
                ys.append(math.nan if v is None else v)
                ci = a.get("ap_ci")
                lo.append(0 if ci is None or v is None else max(0.0, v - ci[0]))
                hi.append(0 if ci is None or v is None else max(0.0, ci[1] - v))
            offset = (i - (len(shown) - 1) / 2) * 0.06
            ax.errorbar([x + offset for x in range(len(names))], ys, yerr=[lo, hi],
                        marker=_MARKERS[i % len(_MARKERS)], capsize=3, label=system)
        ax.set_xticks(range(len(names)), names, rotation=20, fontsize=7)
        ax.set_ylabel("AP (all distances)")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{cls} AP against the knob's levels")
        ax.legend(fontsize=8)
        fig.tight_layout()
        out[f"{cls} AP against the levels"] = save_figure_png(fig, folder / f"ap_by_level{stem_cls}.png")
        plt.close(fig)
    return out
