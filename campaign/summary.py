"""A campaign's summary: ``DIR/summary.html`` (self-contained) and ``DIR/summary.png``.

Read from ``runs.parquet`` after the campaign: the key metrics (:data:`KEY_METRICS`)
overall and per value of each swept or drawn key, and the worst runs, each with a
scenario file of its own in ``DIR/repro/`` and the ``rover sim`` command that
reproduces it.

See docs/campaigns.md, "Summary".
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import re
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.parquet as pq
from numpy.typing import NDArray

from autopilot.storage import atomic_write_bytes, atomic_write_text
from campaign import stats
from campaign.spec import Axis, Campaign, scenario_data
from campaign.store import RUNS

#: (column, label, "rate" or "mean", higher is better): the figures of every report.
KEY_METRICS: tuple[tuple[str, str, str, bool], ...] = (
    ("completed", "completion rate", "rate", True),
    ("collisions", "collisions per run", "mean", False),
    ("xtrack_rms_m", "cross-track RMS (m)", "mean", False),
    ("pose_pos_rmse_m", "estimator position error RMS (m)", "mean", False),
    ("extra_path_pct", "extra path (%)", "mean", False),
    ("duration_s", "mission time (s)", "mean", False),
)
#: Metrics that mean something only for a run that completed its mission.
COMPLETED_ONLY = frozenset({"extra_path_pct", "duration_s"})
WORST = 10
MAX_KEYS_PLOTTED = 8

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


# ---------------------------------------------------------------------------------------
# TOML out (the scenario files of the worst runs)


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{value} has no TOML form here")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        inner = ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
        return "{ " + inner + " }" if inner else "{}"
    raise TypeError(f"{type(value).__name__} has no TOML form")


def toml_dumps(data: Mapping[str, Any]) -> str:
    """TOML text that :func:`tomllib.loads` reads back as ``data`` (a scenario's shape:
    top-level scalars, then tables of scalars, lists and inline tables)."""
    lines = [
        f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, Mapping)
    ]
    for name, table in data.items():
        if isinstance(table, Mapping):
            lines.append(f"\n[{_toml_key(name)}]")
            lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items())
    return "\n".join(lines) + "\n"


def write_repro(out: Path, campaign: Campaign, spec: Mapping[str, Any], run_id: str) -> Path:
    """``DIR/repro/RUN_ID.toml``: the run's scenario, runnable alone by ``rover sim``."""
    base = next(s for s in campaign.scenarios if s.ref == spec["scenario"])
    overrides = {**spec["set"], **spec["point"], **spec["draws"]}
    data = scenario_data(base.data, overrides, int(spec["seed"]))
    repro = out / "repro"
    repro.mkdir(exist_ok=True)
    mission = f"{base.sha256[:8]}-{base.mission_name}"
    if not (repro / mission).exists():
        atomic_write_text(repro / mission, base.mission_text)
    data["mission"] = {**data.get("mission", {}), "file": mission}
    data["name"] = f"{base.ref}-{run_id[:12]}"
    path = repro / f"{run_id[:16]}.toml"
    header = f"# rover campaign {campaign.name}: run {run_id}\n"
    atomic_write_text(path, header + toml_dumps(data))
    return path


def repro_command(path: Path, run_id: str) -> str:
    return f"rover sim {shlex.quote(str(path))} --out {shlex.quote(f'sim-out/{run_id[:12]}')}"


# ---------------------------------------------------------------------------------------
# Reading


def _metric(table: pa.Table, name: str) -> NDArray[np.float64]:
    """A key metric's values: NaN where it does not apply (:data:`COMPLETED_ONLY`)."""
    values = _floats(table, name)
    if name == "completed":  # a run that failed or timed out did not complete
        return np.nan_to_num(values, nan=0.0)
    if name in COMPLETED_ONLY:
        values = np.where(_floats(table, "completed") > 0.5, values, math.nan)
    return values


def _floats(table: pa.Table, name: str) -> NDArray[np.float64]:
    if name not in table.column_names:
        return np.full(table.num_rows, math.nan)
    column = table.column(name)
    if pa.types.is_boolean(column.type):
        column = pc.cast(column, pa.float64())
    if not (pa.types.is_integer(column.type) or pa.types.is_floating(column.type)):
        return np.full(table.num_rows, math.nan)
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=float)


def _keys(campaign: Campaign) -> list[tuple[str, Axis | None]]:
    keys: list[tuple[str, Axis | None]] = []
    if len(campaign.scenarios) > 1:
        keys.append(("scenario", None))
    keys.extend((a.key, a) for a in campaign.axes if not (a.kind == "values" and len(a.values) < 2))
    return keys[:MAX_KEYS_PLOTTED]


def _groups(table: pa.Table, key: str) -> list[tuple[Any, NDArray[np.bool_]]]:
    values = table.column(key).to_pylist()
    seen = list(dict.fromkeys(values))
    array = np.array([repr(v) for v in values])
    return [(v, array == repr(v)) for v in seen]


def _estimate(kind: str, values: NDArray[np.float64]) -> stats.Estimate:
    return stats.rate(values) if kind == "rate" else stats.mean(values)


def _fmt(value: float, digits: int = 3) -> str:
    if not math.isfinite(value):
        return "–"
    return f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:.0f}"


def _fmt_estimate(e: stats.Estimate, kind: str) -> str:
    if e.n == 0:
        return "–"
    if kind == "rate":
        return f"{100 * e.value:.1f} % [{100 * e.low:.1f}, {100 * e.high:.1f}]"
    if not math.isfinite(e.low):
        return _fmt(e.value)
    return f"{_fmt(e.value)} [{_fmt(e.low)}, {_fmt(e.high)}]"


# ---------------------------------------------------------------------------------------
# The figure


def _figure(table: pa.Table, keys: Sequence[tuple[str, Axis | None]]) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = keys or [("status", None)]
    rows = len(KEY_METRICS)
    fig, axes = plt.subplots(
        rows, len(columns), figsize=(3.4 * len(columns) + 0.6, 2.1 * rows), squeeze=False
    )
    for j, (key, axis) in enumerate(columns):
        for i, (metric, label, kind, _) in enumerate(KEY_METRICS):
            ax = axes[i][j]
            y = _metric(table, metric)
            drawn_number = axis is not None and axis.kind == "random"
            if drawn_number:
                x = _floats(table, key)
                ax.plot(x, y, ".", markersize=3, alpha=0.5)
            else:
                groups = _groups(table, key)
                estimates = [_estimate(kind, y[mask]) for _, mask in groups]
                xs = np.arange(len(groups))
                centre = np.array([e.value for e in estimates])
                low = np.array([e.low for e in estimates])
                high = np.array([e.high for e in estimates])
                err = np.clip(np.nan_to_num(np.vstack([centre - low, high - centre])), 0.0, None)
                ax.errorbar(xs, centre, yerr=err, fmt="o", capsize=3)
                ax.set_xticks(xs, [str(v) for v, _ in groups], fontsize=7, rotation=20)
                ax.set_xlim(-0.5, len(groups) - 0.5)
            if j == 0:
                ax.set_ylabel(label, fontsize=7)
            if i == rows - 1:
                ax.set_xlabel(key, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, alpha=0.3)
    fig.suptitle("per value: mean and 95 % interval (drawn numbers: each run)", fontsize=9)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    return buffer.getvalue()


# ---------------------------------------------------------------------------------------
# The report


def _worst(table: pa.Table, count: int) -> list[int]:
    """Row numbers of the worst runs: timed out, failed, collided, not completed, off track."""
    status = np.array(table.column("status").to_pylist())
    rank = np.where(status == "timeout", 0, np.where(status == "failed", 1, 2))
    collisions = np.nan_to_num(_floats(table, "collisions"), nan=0.0)
    completed = np.nan_to_num(_floats(table, "completed"), nan=0.0)
    xtrack = np.nan_to_num(_floats(table, "xtrack_max_m"), nan=0.0)
    order = np.lexsort((-xtrack, completed, -collisions, rank))
    return [int(i) for i in order[:count]]


def write_summary(out: Path, campaign: Campaign) -> tuple[Path, Path]:
    """Write ``summary.png`` and ``summary.html`` from ``DIR/runs.parquet``."""
    path = out / RUNS
    schema = pq.read_schema(path)
    keys = [(k, a) for k, a in _keys(campaign) if k in schema.names]
    wanted = {"run_id", "index", "status", "error", "xtrack_max_m", *(k for k, _ in keys)}
    wanted |= {m for m, *_ in KEY_METRICS}
    table = pq.read_table(path, columns=[n for n in schema.names if n in wanted])
    png = _figure(table, keys)
    png_path = out / "summary.png"
    atomic_write_bytes(png_path, png)

    status = table.column("status").to_pylist()
    counts = {s: status.count(s) for s in ("ok", "failed", "timeout")}
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>rover campaign {html.escape(campaign.name)}</title>",
        "<style>body{font-family:sans-serif;margin:2em;max-width:80em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
        "padding:.2em .5em;font-size:90%;text-align:right}th{background:#eee}"
        "td.l,th.l{text-align:left}code{font-size:85%}</style></head><body>",
        f"<h1>Campaign {html.escape(campaign.name)}</h1>",
        f"<p>{table.num_rows} of {campaign.total_runs} runs recorded: {counts['ok']} ok, "
        f"{counts['failed']} failed, {counts['timeout']} timeout. Seed {campaign.seed}; "
        f"scenarios {html.escape(', '.join(s.ref for s in campaign.scenarios))}.</p>",
    ]
    parts.append("<h2>All runs</h2>" + _table(table, None))
    for key, _ in keys:
        axis = next((a for k, a in keys if k == key), None)
        if axis is not None and axis.kind == "random":
            continue
        parts.append(f"<h2>Per {html.escape(key)}</h2>" + _table(table, key))
    encoded = base64.b64encode(png).decode("ascii")
    parts.append(f"<h2>Figures</h2><img alt='summary' src='data:image/png;base64,{encoded}'>")
    parts.append(_worst_html(out, campaign, table))
    parts.append("</body></html>")
    html_path = out / "summary.html"
    atomic_write_text(html_path, "\n".join(parts) + "\n")
    return html_path, png_path


def _table(table: pa.Table, key: str | None) -> str:
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label, _, _ in KEY_METRICS)
    first = f"<th class='l'>{html.escape(key)}</th>" if key else ""
    rows = [f"<table><tr>{first}<th>runs</th>{head}</tr>"]
    groups = _groups(table, key) if key else [(None, np.ones(table.num_rows, dtype=bool))]
    for value, mask in groups:
        cells = "".join(
            f"<td>{_fmt_estimate(_estimate(kind, _metric(table, m)[mask]), kind)}</td>"
            for m, _, kind, _ in KEY_METRICS
        )
        label = f"<td class='l'>{html.escape(str(value))}</td>" if key else ""
        rows.append(f"<tr>{label}<td>{int(np.count_nonzero(mask))}</td>{cells}</tr>")
    rows.append("</table>")
    return "".join(rows)


def _worst_html(out: Path, campaign: Campaign, table: pa.Table) -> str:
    chosen = _worst(table, WORST)
    ids = [table.column("run_id")[i].as_py() for i in chosen]
    if not ids:
        return ""
    specs = {
        row["run_id"]: json.loads(row["spec"])
        for row in ds.dataset(str(out / RUNS), format="parquet")
        .to_table(columns=["run_id", "spec"], filter=ds.field("run_id").isin(ids))
        .to_pylist()
    }
    lines = [
        "<h2>Worst runs</h2><p>Each runs alone, with its exact scenario, by the command "
        "under it.</p><table><tr><th class='l'>run</th><th class='l'>status</th>"
        "<th>collisions</th><th>completed</th><th>cross-track max (m)</th>"
        "<th class='l'>values</th></tr>"
    ]
    for i, run_id in zip(chosen, ids, strict=True):
        spec = specs[run_id]
        values = {**spec["set"], **spec["point"], **spec["draws"]}
        shown = ", ".join(f"{k} = {v}" for k, v in values.items())
        row = table.slice(i, 1).to_pylist()[0]
        error = (
            f"<br><small>{html.escape(str(row.get('error')))}</small>" if row.get("error") else ""
        )
        xtrack = row.get("xtrack_max_m")
        repro = write_repro(out, campaign, spec, run_id)
        note = " (without the campaign's hook)" if spec.get("hook") else ""
        if spec.get("runner"):
            note = (
                f" (the scenario alone: its run was made by the runner {spec['runner']}, "
                "which rover sim does not call)"
            )
        lines.append(
            f"<tr><td class='l'><code>{run_id[:12]}</code><br>{html.escape(spec['scenario'])} "
            f"#{spec['replicate']}</td><td class='l'>{html.escape(str(row['status']))}{error}</td>"
            f"<td>{row.get('collisions', '–')}</td><td>{row.get('completed', '–')}</td>"
            f"<td>{_fmt(math.nan if xtrack is None else float(xtrack))}</td>"
            f"<td class='l'>{html.escape(shown)}</td></tr>"
            f"<tr><td colspan='6' class='l'><code>{html.escape(repro_command(repro, run_id))}"
            f"</code>{note}</td></tr>"
        )
    lines.append("</table>")
    return "".join(lines)
