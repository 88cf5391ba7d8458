"""``rover campaign compare A B``: two campaigns' key metrics side by side, with verdicts.

Paired when the runs match one to one, unpaired (Welch, Newcombe) otherwise; the
verdict is ``better``, ``worse`` or ``no evidence`` from the 95 % interval of B - A.

See docs/campaigns.md, "Comparing two campaigns".
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from campaign import stats
from campaign.spec import canonical_json
from campaign.store import RUNS
from campaign.summary import COMPLETED_ONLY, KEY_METRICS

FAILED_SHARE = ("_failed", "runs failed or timed out", "rate", False)


class CompareError(Exception):
    """A side that cannot be read; one line."""


@dataclass(frozen=True, slots=True)
class Side:
    path: Path
    table: pa.Table
    keys: list[str]

    @property
    def ok(self) -> NDArray[np.bool_]:
        ok: NDArray[np.bool_] = np.array(self.table.column("status").to_pylist()) == "ok"
        return ok

    def values(self, metric: str) -> NDArray[np.float64]:
        if metric == "_failed":
            return (~self.ok).astype(float)
        if metric not in self.table.column_names:
            return np.full(self.table.num_rows, math.nan)
        column = self.table.column(metric)
        if pa.types.is_boolean(column.type):
            values = np.array([bool(v) for v in column.to_pylist()], dtype=float)
            return values  # completion: a failed run (null) did not complete
        if not (pa.types.is_integer(column.type) or pa.types.is_floating(column.type)):
            return np.full(self.table.num_rows, math.nan)
        values = np.asarray(column.to_numpy(zero_copy_only=False), dtype=float)
        keep = self.ok
        if metric in COMPLETED_ONLY and "completed" in self.table.column_names:
            keep = keep & np.array([v is True for v in self.table.column("completed").to_pylist()])
        return np.where(keep, values, math.nan)


def load_side(name: str) -> Side:
    path = Path(name)
    file = path / RUNS if path.is_dir() else path
    if not file.is_file():
        raise CompareError(f"{name}: no {RUNS} (a rover campaign --out directory)")
    wanted = ["scenario", "replicate", "seed", "status", "spec"]
    wanted += [m for m, *_ in KEY_METRICS]
    try:
        names = pq.read_schema(file).names
        table = pq.read_table(file, columns=[n for n in wanted if n in names])
    except (OSError, pa.ArrowInvalid) as exc:
        raise CompareError(f"{file}: not a results table: {exc}") from None
    if "status" not in table.column_names or "spec" not in table.column_names:
        raise CompareError(f"{file}: not a rover campaign results table")
    keys = []
    for text in table.column("spec").to_pylist():
        spec = json.loads(text)
        keys.append(
            (spec["scenario"], spec["replicate"], spec["seed"], sorted(spec["point"].items()))
        )
    return Side(
        path=path, table=table.drop_columns(["spec"]), keys=[canonical_json(k) for k in keys]
    )


def _pairs(a: Side, b: Side) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """Row numbers of the matched pairs, if B matches A one to one; else None."""

    def shared(keys: list[str], drop: set[str]) -> list[str]:
        out = []
        for key in keys:
            scenario, replicate, seed, point = json.loads(key)
            point = [kv for kv in point if kv[0] not in drop]
            out.append(canonical_json([scenario, replicate, seed, point]))
        return out

    point_a = {k for k, _ in json.loads(a.keys[0])[3]} if a.keys else set()
    point_b = {k for k, _ in json.loads(b.keys[0])[3]} if b.keys else set()
    drop = point_a ^ point_b
    ka, kb = shared(a.keys, drop), shared(b.keys, drop)
    if len(set(ka)) != len(ka) or len(set(kb)) != len(kb):
        return None
    where = {k: i for i, k in enumerate(kb)}
    matched = [(i, where[k]) for i, k in enumerate(ka) if k in where]
    if len(matched) < 2 or len(matched) < 0.5 * max(len(ka), len(kb)):
        return None
    ia, ib = zip(*matched, strict=True)
    return np.array(ia, dtype=np.int64), np.array(ib, dtype=np.int64)


def _show(e: float, kind: str) -> str:
    if not math.isfinite(e):
        return "–"
    return f"{100 * e:.1f} %" if kind == "rate" else f"{e:.4g}"


def _show_diff(d: stats.Estimate, kind: str) -> str:
    if not math.isfinite(d.value):
        return "–"
    scale, unit = (100.0, " pts") if kind == "rate" else (1.0, "")
    if not math.isfinite(d.low):
        return f"{scale * d.value:+.3g}{unit}"
    return f"{scale * d.value:+.3g} [{scale * d.low:+.3g}, {scale * d.high:+.3g}]{unit}"


def compare(a_name: str, b_name: str) -> list[str]:
    """The lines of the comparison (header, one per metric)."""
    a, b = load_side(a_name), load_side(b_name)
    pairs = _pairs(a, b)
    lines = [
        f"A: {a.path}: {a.table.num_rows} runs ({int(a.ok.sum())} ok)",
        f"B: {b.path}: {b.table.num_rows} runs ({int(b.ok.sum())} ok)",
        "paired: "
        + (
            f"{len(pairs[0])} runs with the same scenario, point and seed in both"
            if pairs is not None
            else "no (the runs do not match one to one): means compared unpaired"
        ),
    ]
    rows: list[Sequence[str]] = [("metric", "A", "B", "B - A [95 % CI]", "verdict")]
    for metric, label, kind, higher_is_better in (FAILED_SHARE, *KEY_METRICS):
        va, vb = a.values(metric), b.values(metric)
        ea = stats.rate(va) if kind == "rate" else stats.mean(va)
        eb = stats.rate(vb) if kind == "rate" else stats.mean(vb)
        if pairs is not None:
            diff = stats.paired_difference(va[pairs[0]], vb[pairs[1]])
        elif kind == "rate":
            diff = stats.rate_difference(va, vb)
        else:
            diff = stats.mean_difference(va, vb)
        word = stats.verdict(diff, higher_is_better=higher_is_better)
        rows.append(
            (label, _show(ea.value, kind), _show(eb.value, kind), _show_diff(diff, kind), word)
        )
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        lines.append("  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip())
    return lines
