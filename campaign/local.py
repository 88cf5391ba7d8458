"""A small campaign in one call: its rows, in campaign order, from a LocalCluster.

Theory of operation
-------------------
The benches that are campaigns (``bench/campaigns/*.toml``: ``bench.avoidance``,
``bench.failsafe_matrix``, each with a ``[campaign] runner``) print a table that needs
every row at once. :func:`load_with` reads such a file with changes to its
``[campaign]`` table (a bench's ``--worlds`` is the campaign's ``runs``), checked as
any campaign file is; :func:`run_rows` runs it on a Dask ``LocalCluster`` and returns
the rows. Everything is held in memory: for a bench's table, not for a campaign of any
size, which is ``rover campaign``'s (its results directory, resume, summary).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from campaign.spec import Campaign, CampaignError, iter_runs, parse_campaign


def load_with(
    path: Path, changes: Mapping[str, Any] | None = None, sweep: Mapping[str, Any] | None = None
) -> Campaign:
    """The campaign file ``path``, its ``[campaign]`` keys updated with ``changes`` and
    its ``[sweep]`` keys with ``sweep``."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise CampaignError(f"{path}: {exc}") from None
    head = data.get("campaign")
    if not isinstance(head, dict):
        raise CampaignError(f"{path}: [campaign]: table is required")
    head.update(changes or {})
    if sweep:
        data["sweep"] = {**data.get("sweep", {}), **sweep}
    return parse_campaign(data, path)


def run_rows(campaigns: Sequence[Campaign], workers: int) -> list[list[dict[str, Any]]]:
    """Every run's row of each campaign, in campaign order, from one LocalCluster of
    ``workers``."""
    from campaign.client import connect, task_of
    from campaign.run import run_task

    client, cluster = connect(None, workers)
    try:
        futures = [
            client.map(
                run_task,
                [task_of(run, campaign, keep_track=False) for run in iter_runs(campaign)],
                pure=False,
            )
            for campaign in campaigns
        ]
        rows: list[list[dict[str, Any]]] = [client.gather(f) for f in futures]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return rows
