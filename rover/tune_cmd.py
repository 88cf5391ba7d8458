"""``rover tune``: Optuna over a campaign's swept parameters, on the campaign's cluster.

``rover tune FILE --out DIR`` reads a tune file (a campaign file with a ``[tune]``
table, docs/campaigns.md), asks Optuna for trials in batches, runs each batch's runs
on a LocalCluster (``--workers``) or the cluster of ``--scheduler`` exactly as
``rover campaign`` does, and prints the best trial's values; ``DIR/tuned.parm`` holds
its vehicle parameters, ``DIR/trials.csv`` every trial, ``DIR/runs.parquet`` every
run. Run it again after a crash or Ctrl-C: the recorded runs are not run again.
Exit codes: 0 a best trial, 1 no trial met the requirements, 2 bad input,
130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rover import options
from rover.campaign_cmd import add_cluster_arguments, check_cluster_arguments
from rover.errors import UsageError

if TYPE_CHECKING:
    from campaign.store import Store
    from campaign.tune import Trial, Tune


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "tune",
        help="search a campaign's swept parameters with Optuna on a Dask cluster",
        description=(
            "Search the [sweep] of the tune FILE (a campaign file with a [tune] table, "
            "docs/campaigns.md) for the best objective, each trial a campaign of its "
            "runs on a Dask cluster; print the best values and write DIR/tuned.parm "
            "(ArduPilot's NAME VALUE format). Run it again to resume."
        ),
    )
    p.add_argument("file", type=Path, metavar="FILE", help="tune file (.toml)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="results directory")
    add_cluster_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_cluster_arguments(args)
    options.check_input(args.file, "campaign")
    options.check_output_dir(args.out, "--out")
    from campaign.spec import CampaignError
    from campaign.tune import load_tune

    try:
        tune = load_tune(args.file)
    except CampaignError as exc:
        raise UsageError(str(exc)) from None
    try:
        import optuna  # noqa: F401 - only to say so now if it is missing
    except ImportError:
        raise UsageError("rover tune needs Optuna: pip install optuna") from None

    from campaign.store import CampaignChangedError, Store, StoreError

    store = Store(args.out)
    try:
        previous = store.open(
            name=tune.campaign.name,
            file=args.file,
            file_text=args.file.read_text(encoding="utf-8"),
            sha256=tune.sha256,
            total_runs=tune.trials * tune.runs_per_trial,
            force=False,
        )
        assert previous is None  # not forced: another tune's directory is refused
        return _tune(args, tune, store)
    except CampaignChangedError as exc:
        old = exc.previous
        raise UsageError(
            f"{args.out} holds the results of another campaign or tune ({old.get('file')}, "
            f"{str(old.get('campaign_sha256'))[:12]}; this one is {tune.sha256[:12]}): the "
            "tune file or a scenario it names changed; use another --out"
        ) from None
    except StoreError as exc:
        raise UsageError(str(exc)) from None
    finally:
        store.close()


def _recorded(store: Store, wanted: set[str]) -> dict[str, dict[str, Any]]:
    """The recorded rows, their run id, status and ``wanted`` columns only."""
    import pyarrow.parquet as pq

    rows: dict[str, dict[str, Any]] = {}
    for part in store.parts():
        names = pq.read_schema(part).names
        columns = [n for n in ("run_id", "status", *sorted(wanted)) if n in names]
        for row in pq.read_table(part, columns=columns).to_pylist():
            rows[row["run_id"]] = row
    return rows


def _tune(args: argparse.Namespace, tune: Tune, store: Store) -> int:
    from campaign import client as dc
    from campaign import tune as tn
    from campaign.spec import CampaignError

    wanted = {tune.metric, *(q.metric for q in tune.requirements)}
    rows = _recorded(store, wanted)
    goal = f"{tune.direction} mean {tune.metric}"
    needs = "; ".join(q.text() for q in tune.requirements) or "none"
    print(
        f"{tune.campaign.name}: {tune.trials} trials of {tune.runs_per_trial} runs, "
        f"{tune.batch} at a time ({tune.sampler}); {goal}; requirements: {needs}"
    )
    if rows:
        print(f"{len(rows)} runs already recorded in {args.out}")
    study = tn.make_study(tune)
    trials: list[Trial] = []
    cluster: tuple[Any, Any] | None = None

    def keep(row: Mapping[str, Any]) -> None:
        rows[str(row["run_id"])] = {k: row.get(k) for k in ("run_id", "status", *wanted)}

    try:
        for numbers in tn.batches(tune):
            try:
                asked = [tn.ask(study, tune, n) for n in numbers]
            except CampaignError as exc:  # a value inside the ranges the scenario refuses
                raise UsageError(str(exc)) from None
            todo, queued = [], set()
            for _, trial, campaign in asked:
                for run in tn.trial_runs(tune, trial.number, campaign):
                    if run.run_id not in rows and run.run_id not in queued:
                        queued.add(run.run_id)
                        todo.append(run)
            if todo:
                if cluster is None:
                    cluster = _connect(args)
                stream = dc.default_stream()
                tty = dc.is_tty(stream)
                progress = dc.Progress(
                    total=len(todo), already=0, stream=stream, tty=tty, every=args.every
                )
                dc.run_campaign(cluster[0], tune.campaign, iter(todo), store, progress, on_row=keep)
                progress.close()
            for handle, trial, _ in asked:
                tn.reduce(tune, trial, rows)
                tn.tell(study, tune, handle, trial)
                trials.append(trial)
                print(tn.trial_line(tune, trial), flush=True)
            tn.write_outputs(args.out, tune, trials)
    except KeyboardInterrupt:
        print(
            f"interrupted after {len(trials)} of {tune.trials} trials; "
            "run the same command again to go on",
            file=sys.stderr,
        )
        return 130
    finally:
        if cluster is not None:
            cluster[0].close()
            if cluster[1] is not None:
                cluster[1].close()
    store.assemble(tune.trials * tune.runs_per_trial, tune.campaign.columns)
    found = tn.best(tune, trials)
    if found is None:
        print(f"no trial of {len(trials)} met the requirements ({needs}): no {tn.PARM} written")
        return 1
    print(
        f"best: trial {found.number}: {tn.describe_values(found.values)}: "
        f"mean {tune.metric} {found.value:.4g} over {len(found.run_ids)} runs"
    )
    print(f"parameters: {args.out / tn.PARM} (ArduPilot NAME VALUE; MAVProxy: param load)")
    return 0


def _connect(args: argparse.Namespace) -> tuple[Any, Any]:
    from campaign import client as dc

    try:
        client, cluster = dc.connect(args.scheduler, args.workers)
    except (OSError, TimeoutError, ValueError) as exc:
        where = f"--scheduler {args.scheduler}" if args.scheduler else "LocalCluster"
        raise UsageError(f"{where}: cannot connect: {exc}") from None
    where = args.scheduler or f"LocalCluster of {args.workers} workers"
    print(f"cluster: {where}; dashboard: {dc.dashboard(client)}", flush=True)
    return client, cluster
