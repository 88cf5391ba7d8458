"""``rover campaign``: thousands of lockstep missions on a Dask cluster, resumable.

``rover campaign FILE --out DIR`` expands the campaign file (docs/campaigns.md) into
runs, runs those not yet recorded in DIR on a LocalCluster (``--workers``) or on the
cluster of ``--scheduler``, and writes ``DIR/runs.parquet``. The campaign modules,
Dask and pyarrow are imported once the arguments are parsed (not for ``--help``).
Exit codes: 0 every run ok, 1 some run failed or timed out (they are rows of the
table, not errors), 2 bad input, 130 interrupted (run the same command to resume).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rover import options
from rover.errors import UsageError

if TYPE_CHECKING:
    from campaign.client import Counts
    from campaign.spec import Campaign
    from campaign.store import Store

DEFAULT_WORKERS = 2
MAX_WORKERS = 1024


def count_type(option: str, high: int) -> object:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} must be an integer, got {text!r}") from None
        if not 1 <= value <= high:
            raise argparse.ArgumentTypeError(f"{option} must be in [1, {high}], got {value}")
        return value

    parse.__name__ = option
    return parse


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "campaign",
        help="run thousands of simulated missions on a Dask cluster (resumable)",
        usage="rover campaign FILE --out DIR [options]\n       rover campaign compare A B",
        description=(
            "Run the campaign FILE (docs/campaigns.md) into --out DIR on a Dask cluster: "
            "a LocalCluster of --workers processes, or --scheduler ADDRESS. Run it again "
            "after a crash or Ctrl-C to run only what is missing. "
            "'rover campaign compare A B' compares two results directories' key metrics "
            "(95 % intervals of B - A, and a verdict per metric)."
        ),
    )
    p.add_argument("file", metavar="FILE", help="campaign file (.toml), or: compare A B")
    p.add_argument("others", nargs="*", help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, help="results directory (required to run)")
    add_cluster_arguments(p)
    p.add_argument("--keep-tracks", action="store_true", help="write DIR/tracks/RUN_ID.csv")
    p.add_argument(
        "--force",
        action="store_true",
        help="run a changed campaign in a DIR of the old one (shared runs are kept)",
    )
    p.add_argument("--no-summary", action="store_true", help="skip summary.html and summary.png")
    p.add_argument(
        "--flush-every",
        type=count_type("--flush-every", 10**6),  # type: ignore[arg-type]
        default=100,
        metavar="N",
        help="write a results part every N runs (default 100; also every 30 s)",
    )
    p.set_defaults(func=run)


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """The cluster and progress options, shared with ``rover tune``."""
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a Dask scheduler's address (tcp://host:8786) or scheduler file; "
        "default: a LocalCluster on this machine",
    )
    p.add_argument(
        "--workers",
        type=count_type("--workers", MAX_WORKERS),  # type: ignore[arg-type]
        metavar="N",
        help=f"LocalCluster worker processes (default {DEFAULT_WORKERS}; not with --scheduler)",
    )
    p.add_argument(
        "--every",
        type=count_type("--every", 10**9),  # type: ignore[arg-type]
        default=50,
        metavar="N",
        help="without a terminal, a progress line every N runs (default 50)",
    )


def check_cluster_arguments(args: argparse.Namespace) -> None:
    """``--workers`` only for the LocalCluster; its default filled in."""
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers sizes the LocalCluster: the --scheduler's cluster has its own")
    if args.workers is None:
        args.workers = DEFAULT_WORKERS


def run(args: argparse.Namespace) -> int:
    if args.file == "compare":
        return compare(args)
    if args.others:
        raise UsageError(f"one campaign FILE at a time, got also {' '.join(args.others)}")
    if args.out is None:
        raise UsageError("--out DIR is required")
    check_cluster_arguments(args)
    args.file = Path(args.file)
    options.check_input(args.file, "campaign")
    options.check_output_dir(args.out, "--out")
    # Numerics, Dask and pyarrow: once the arguments are known good.
    from campaign.spec import CampaignError, load_campaign

    try:
        campaign = load_campaign(args.file)
    except CampaignError as exc:
        raise UsageError(str(exc)) from None
    for warning in campaign.warnings:
        print(f"rover campaign: warning: {warning}", file=sys.stderr)

    from campaign.store import Store, StoreError

    store = Store(args.out, flush_every=args.flush_every)
    try:
        return _run(args, campaign, store)
    except StoreError as exc:
        raise UsageError(str(exc)) from None
    finally:
        store.close()


def _run(args: argparse.Namespace, campaign: Campaign, store: Store) -> int:
    from campaign import client as dc
    from campaign.spec import describe
    from campaign.spec import iter_runs as expand

    text = args.file.read_text(encoding="utf-8")
    previous = store.open(
        name=campaign.name,
        file=args.file,
        file_text=text,
        sha256=campaign.sha256,
        total_runs=campaign.total_runs,
        force=args.force,
    )
    print(describe(campaign))
    if previous is not None:
        kept = store.keep_only({run.run_id: run.index for run in expand(campaign)})
        print(f"--force: the campaign changed; {kept} recorded runs it shares are kept")
    done = store.done_ids()
    total = campaign.total_runs
    if done:
        print(f"{len(done)} of {total} runs already recorded in {args.out}")
    counts = dc.Counts()
    if len(done) < total:
        stream = dc.default_stream()
        progress = dc.Progress(
            total=total, already=len(done), stream=stream, tty=dc.is_tty(stream), every=args.every
        )
        try:
            client, cluster = dc.connect(args.scheduler, args.workers)
        except (OSError, TimeoutError, ValueError) as exc:
            where = f"--scheduler {args.scheduler}" if args.scheduler else "LocalCluster"
            raise UsageError(f"{where}: cannot connect: {exc}") from None
        except KeyboardInterrupt:
            print("interrupted while connecting: nothing ran", file=sys.stderr)
            return 130
        try:
            where = args.scheduler or f"LocalCluster of {args.workers} workers"
            print(f"cluster: {where}; dashboard: {dc.dashboard(client)}", flush=True)
            todo = (run for run in expand(campaign) if run.run_id not in done)
            try:
                counts = dc.run_campaign(
                    client,
                    campaign,
                    todo,
                    store,
                    progress,
                    tracks_dir=args.out / "tracks" if args.keep_tracks else None,
                )
            except KeyboardInterrupt:
                progress.close()
                recorded = len(store.done_ids())
                print(
                    f"interrupted: {recorded} of {total} runs recorded in {args.out}; "
                    "run the same command again to run the rest",
                    file=sys.stderr,
                )
                store.assemble(total, campaign.columns)
                return 130
            progress.close()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    path = store.assemble(total, campaign.columns)
    code = _report(path, counts, total)
    if path is not None and not args.no_summary:
        from campaign.summary import write_summary

        html_path, _ = write_summary(args.out, campaign)
        print(f"summary: {html_path}")
    return code


def _report(path: Path | None, counts: Counts, total: int) -> int:
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    if path is None:
        print("no runs recorded")
        return 1
    status = pq.read_table(path, columns=["status"]).column("status")
    tally = {s: int(pc.sum(pc.equal(status, s)).as_py() or 0) for s in ("ok", "failed", "timeout")}
    print(
        f"{len(status)} of {total} runs: {tally['ok']} ok, {tally['failed']} failed, "
        f"{tally['timeout']} timeout -> {path}"
    )
    return 0 if tally["ok"] == total else 1


def compare_parser() -> argparse.ArgumentParser:
    """The parser of ``rover campaign compare A B`` (its own usage, help and errors)."""
    p = argparse.ArgumentParser(
        prog="rover campaign compare",
        description=(
            "Compare two campaigns' results directories: the 95 % interval of B - A on "
            "each key metric (paired by scenario, point and seed when they share runs) "
            "and a verdict per metric (better / worse / no evidence)."
        ),
    )
    p.add_argument("a", metavar="A", help="the reference results directory")
    p.add_argument("b", metavar="B", help="the results directory compared with A")
    return p


#: The options of a campaign run, none of which ``compare`` takes.
_RUN_ONLY = {
    "--out": "out",
    "--scheduler": "scheduler",
    "--workers": "workers",
    "--keep-tracks": "keep_tracks",
    "--force": "force",
    "--no-summary": "no_summary",
}


def compare(args: argparse.Namespace) -> int:
    """``rover campaign compare A B``: A and B are results directories."""
    given = [opt for opt, dest in _RUN_ONLY.items() if getattr(args, dest) not in (None, False)]
    if given:
        raise UsageError(f"compare takes two results directories only, not {given[0]}")
    sides = compare_parser().parse_args(args.others)
    from campaign.compare import CompareError
    from campaign.compare import compare as compare_sides

    try:
        lines = compare_sides(sides.a, sides.b)
    except CompareError as exc:
        raise UsageError(str(exc)) from None
    print("\n".join(lines))
    return 0
