"""The cross-look study (issue 29): what training on varied or randomised looks buys on looks it never saw.

Trains rvd's detector (the same config, iterations and training frames) on drives of the plain, the varied
and the randomised look (``specs/looks/train.toml``), and scores the three runs on held-out traffic under
held-out looks and a held-out scenario (``specs/looks/test.toml``): AP by distance with 95 % intervals and
each run's paired difference against the plain-trained one (``rvd evaluate --binned --ci``). Every step is
a ``rvd`` command; a stopped study resumes (drives and runs resume, datasets and evaluations already made
are kept). Writes ``OUT/report.md`` and ``OUT/summary.json`` (strict JSON).

    python scripts/cross_look_study.py --out out/cross-look                 # the documented study (~1 h, 2 cores)
    python scripts/cross_look_study.py --out /tmp/x --seconds 1.5 --test-seconds 1.5 --seeds 1 \
        --iterations 1 --resamples 50                                        # a smoke run (CI's)
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rvd.atomic import write_json_atomic, write_text_atomic  # noqa: E402
from rvd.cli import main as rvd  # noqa: E402

LOOKS = ("plain", "varied", "randomised")
CONDITIONS = ("plain", "night", "rain", "paint", "scenario")


def _run(args: list[str]) -> None:
    print("$ rvd " + " ".join(args), flush=True)
    code = rvd(args)
    if code != 0:
        raise SystemExit(f"cross-look study: `rvd {' '.join(args)}` exited {code}")


def _spec_copy(spec: Path, copy: Path, seconds: float | None, seeds: int | None) -> Path:
    """The shipped SPEC, copied into the study (its record of what was run) with ``seconds`` replaced and
    each entry's ``seeds = "A-B"`` cut to its first ``seeds``."""
    text = spec.read_text()
    if seconds is not None:
        text, n = re.subn(r"^seconds = .*$", f"seconds = {seconds!r}", text, count=1, flags=re.MULTILINE)
        if n != 1:
            raise SystemExit(f"{spec}: seconds: no top-level `seconds = ...` line to replace")
    if seeds is not None:
        def first(m: re.Match[str]) -> str:
            lo, hi = int(m.group(1)), int(m.group(2))
            return f'seeds = "{lo}-{min(hi, lo + seeds - 1)}"'
        text = re.sub(r'^seeds = "(\d+)-(\d+)"$', first, text, flags=re.MULTILINE)
    copy.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(copy, text)
    return copy


def _label(drives: list[Path], out: Path) -> None:
    if (out / "manifest.json").is_file():
        print(f"kept {out} (labelled before)", flush=True)
        return
    _run(["label", *map(str, drives), "--out", str(out), "--quiet"])


def _ap_rows(evaluation: dict[str, Any]) -> list[dict[str, Any]]:
    """Flat rows of a binned evaluation.json (``rvd evaluate --binned --ci``), vehicles: per system and
    distance bin (first "all"), the truth count, AP, its interval, and the paired difference against the
    first system (plain) with its interval and verdict."""
    first = next(iter(evaluation["systems"]))
    rows = []
    for system, result in evaluation["systems"].items():
        vehicle = result["classes"]["vehicle"]
        pair = evaluation.get("differences", {}).get(f"{system} - {first}", {}).get("vehicle", {})
        paired_bins = {b["bin"]: b for b in pair.get("bins", [])}
        for b in [vehicle["all"], *vehicle["bins"]["depth_m"]]:
            d = pair.get("all") if b["bin"] == "all" else paired_bins.get(b["bin"])
            rows.append({"trained_on": system.removeprefix("model:"), "distance": b["bin"], "n_truth": b["n_truth"],
                         "ap": b["ap"], "ap_ci": b["ap_ci"],
                         "vs_plain": None if d is None else {"difference": d["difference"], "ci": d["ci"],
                                                             "established": d["established"]}})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="study folder (made, or resumed)")
    parser.add_argument("--seconds", type=float, default=None, help="seconds of each training drive (SPEC: 60)")
    parser.add_argument("--test-seconds", type=float, default=None, help="seconds of each test drive (SPEC: 40)")
    parser.add_argument("--iterations", type=int, default=None, help="training iterations (config: cpu 300)")
    parser.add_argument("--workers", type=int, default=2, help="generation workers (default 2)")
    parser.add_argument("--seeds", type=int, default=None, help="the first N seeds of each SPEC entry (all)")
    parser.add_argument("--resamples", type=int, default=1000, help="bootstrap resamples of the intervals (1000)")
    args = parser.parse_args(argv)
    out: Path = args.out
    t0 = time.perf_counter()
    specs = ROOT / "specs" / "looks"

    for part, seconds in (("train", args.seconds), ("test", args.test_seconds)):
        spec = _spec_copy(specs / f"{part}.toml", out / "specs" / f"{part}.toml", seconds, args.seeds)
        _run(["generate", str(spec), "--out", str(out / part), "--workers", str(args.workers), "--quiet"])

    for look in LOOKS:
        _label(sorted((out / "train" / "drives").glob(f"{look}-s*")), out / "datasets" / f"train-{look}")
    for cond in CONDITIONS:
        _label(sorted((out / "test" / "drives").glob(f"heldout-{cond}-s*")), out / "datasets" / f"test-{cond}")

    for look in LOOKS:
        train = ["train", str(out / "datasets" / f"train-{look}"), "--out", str(out / "runs" / look)]
        _run(train + ([] if args.iterations is None else ["--iterations", str(args.iterations)]))

    summary: dict[str, Any] = {"looks": list(LOOKS), "conditions": {}}
    for cond in CONDITIONS:
        result = out / "eval" / f"{cond}.json"
        if not result.is_file():
            models = [a for look in LOOKS for a in ("--model", str(out / "runs" / look))]
            _run(["evaluate", str(out / "datasets" / f"test-{cond}"), *models, "--split", "all", "--binned", "--ci",
                  "--resamples", str(args.resamples), "--json", str(result)])
        summary["conditions"][cond] = _ap_rows(json.loads(result.read_text()))
    summary["wall_s"] = round(time.perf_counter() - t0, 1)
    write_json_atomic(out / "summary.json", summary)
    write_text_atomic(out / "report.md", _report(summary))
    print(f"cross-look study: {out / 'report.md'} ({summary['wall_s']:.0f} s)", flush=True)
    return 0


def _fmt(v: Any) -> str:
    return "-" if v is None else f"{v:.3f}"


def _report(summary: dict[str, Any]) -> str:
    lines = ["# The cross-look study", "",
             "AP at IoU 0.5 by distance (vehicles, every frame of the held-out drives) with 95 % image-level",
             "intervals; `vs plain`: the paired difference against the run trained on the plain look, its",
             "interval, and `*` where the interval excludes zero.", ""]
    for cond, rows in summary["conditions"].items():
        lines += [f"## Held out: {cond}", "", "| distance | truth | " + " | ".join(
            f"{look} AP [95 %]" + ("" if look == "plain" else f" | {look} vs plain") for look in summary["looks"])
            + " |", "|---" * (1 + 1 + len(summary["looks"]) * 2 - 1) + "|"]
        by_bin: dict[str, dict[str, Any]] = {}
        for r in rows:
            by_bin.setdefault(r["distance"], {})[r["trained_on"]] = r
        for name, cells in by_bin.items():
            n = next(iter(cells.values()))["n_truth"]
            parts = []
            for look in summary["looks"]:
                r = cells.get(look)
                if r is None:
                    parts.append("-" if look == "plain" else "- | -")
                    continue
                ci = r["ap_ci"] or [None, None]
                parts.append(f"{_fmt(r['ap'])} [{_fmt(ci[0])}, {_fmt(ci[1])}]")
                if look != "plain":
                    d = r["vs_plain"]
                    dci = (d or {}).get("ci") or [None, None]  # no interval where too few images define one
                    parts.append("-" if d is None else f"{_fmt(d['difference'])} [{_fmt(dci[0])}, "
                                 f"{_fmt(dci[1])}]{' *' if d['established'] else ''}")
            lines.append(f"| {name} | {n} | " + " | ".join(parts) + " |")
        lines.append("")
    lines.append(f"Wall time of this run: {summary['wall_s']:.0f} s.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except OSError as exc:  # an --out that cannot be made or written: one line, not a traceback
        raise SystemExit(f"cross-look study: {exc.filename or '--out'}: {exc.strerror or exc}") from None
