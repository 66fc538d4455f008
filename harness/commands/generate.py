"""``rvd generate SPEC --out DIR [--workers N] [--address ADDR] [--force] [--label]``: many drives.

Expands the SPEC (:mod:`harness.generation_spec`, docs/generation.md) and makes each drive in a Ray
worker process (:mod:`harness.generation`); ``--label`` then labels every complete drive into
``DIR/dataset`` on the same engine. A bad SPEC is one line and exit status 2; a run with failed
drives exits 1 after the others are made.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from harness.generation import format_summary, generate
from harness.generation_spec import load_spec
from rvd.engine import Outcome, parse_workers
from rvd.errors import UserError
from rvd.progress import progress
from rvd.storage import is_url, path_or_url


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "generate", help="make many drives from a SPEC (scenarios x overrides x seeds) on Ray",
        description="Make every drive a SPEC names (docs/generation.md), each in its own Ray worker process, "
                    "into DIR/drives/<name>/. Without --address a local Ray instance runs on this machine "
                    "(127.0.0.1, one worker per core). Rerunning resumes: complete drives are kept.")
    p.add_argument("spec", type=Path, metavar="SPEC", help="the generation SPEC (TOML)")
    p.add_argument("--out", required=True, type=path_or_url, metavar="DIR",
                   help="the output folder, or an s3:// (any fsspec) URL (docs/storage.md)")
    p.add_argument("--workers", help="drives made at once (default: the machine's or the cluster's CPUs)")
    p.add_argument("--address", metavar="ADDR",
                   help="join a running Ray cluster: 'auto' or HOST:PORT (default: start one here)")
    p.add_argument("--force", action="store_true", help="make every drive again, replacing those there")
    p.add_argument("--label", action="store_true", help="then label the drives into DIR/dataset")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    plan = load_spec(args.spec)
    workers = parse_workers(args.workers)
    bar = progress(total=len(plan.units), desc="generate", unit="drive", enabled=not args.quiet)

    def on_outcome(outcome: Outcome, done: int, total: int) -> None:
        bar.total = total
        bar.update(1)
        if not outcome.ok:
            print(f"rvd generate: {outcome.key}: failed: {outcome.error}", file=sys.stderr)

    if is_url(args.out):
        return _generate_to_url(args, plan, workers, on_outcome, bar)
    try:
        summary = generate(plan, args.out, workers=workers, address=args.address, force=args.force,
                           on_outcome=on_outcome)
    finally:
        bar.close()
    print(format_summary(summary, args.out))
    if args.label:
        from harness.generation import label_generated  # loads the labelling only when asked

        label_generated(args.out, workers=workers, address=args.address, quiet=args.quiet)
    return 1 if summary.failed else 0


def _generate_to_url(args: argparse.Namespace, plan, workers, on_outcome, bar) -> int:
    """``--out URL`` (docs/storage.md): the drives are made in a local staging folder that a stopped run resumes
    from, under the lock ``URL.lock``; then every complete drive (and the dataset) is published manifest-last,
    then plan.json, failures.json and summary.json (which keeps the figures of the runs before)."""
    from rvd.drive import DRIVE_KIND
    from rvd.storage import (
        fetch_bytes,
        fetch_file,
        fetch_folder,
        publish_tree,
        remote_complete,
        remote_lock,
        renamed,
        tree_staging_dir,
    )

    url = str(args.out)
    if args.address is not None:
        bar.close()
        raise UserError(f"--out: {url}: with --address, each machine's workers would write on their own disks; "
                        "generate into a shared folder, or on one machine (no --address)")
    local = tree_staging_dir(url)
    with remote_lock(url, "generate"):
        local.mkdir(parents=True, exist_ok=True)
        if not (local / "summary.json").is_file():
            fetch_file(url + "/summary.json", local / "summary.json")  # the earlier runs' figures

        def on_the_store(unit) -> tuple[str, dict | None]:
            """A drive complete on the store counts as made (its meta's scenario the SPEC's); labelling needs
            it here, so with --label it is fetched."""
            drive_url = f"{url}/drives/{unit.name}"
            if not remote_complete(drive_url):
                return "absent", None
            meta = json.loads(fetch_bytes(drive_url + "/meta.json"))
            if meta.get("scenario") != json.loads(json.dumps(unit.scenario.to_dict())):
                return "other", None
            if args.label:
                fetch_folder(drive_url, local / "drives" / unit.name, DRIVE_KIND)
            return "complete", meta

        try:
            summary = generate(plan, local, workers=workers, force=args.force, on_outcome=on_outcome,
                               elsewhere=on_the_store)
        except UserError as exc:  # named by its place on the store, not the staging folder's
            raise renamed(exc, {str(local): url}) from None
        finally:
            bar.close()
        print(format_summary(summary, url).replace(str(local), url))
        folders = [f"drives/{u.name}" for u in plan.units]
        if args.label:
            from harness.generation import label_generated  # loads the labelling only when asked

            label_generated(local, workers=workers, quiet=args.quiet)
            folders.append("dataset")
        publish_tree(local, url, folders, ["plan.json", "failures.json", "summary.json"], force=args.force,
                     say=None if args.quiet else lambda m: print(m, file=sys.stderr))
    if not summary.failed:
        shutil.rmtree(local, ignore_errors=True)
    return 1 if summary.failed else 0
