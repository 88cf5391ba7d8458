"""``track.csv`` as :func:`sitl.report.track_csv` writes it, against the per-row formatter
it replaced (``csv.writer`` and ``format(v, ".6g")``, empty for NaN and infinities).

The probe values are the ones a vectorised formatter gets wrong first: signed zeros, the
switch between fixed and exponent notation (1e-05, 0.0001, 999999.5, 1e+06), ties at the
sixth digit, subnormals and the largest doubles, integers as floats, yaw columns turned
into degrees and arbitrary bit patterns. Whole runs' CSV text is checked against the
golden file (``tests/test_loop_golden.py``).
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from sitl.report import track_csv
from sitl.runner import LOG_COLUMNS, RunLog

PROBES = (
    0.0,
    -0.0,
    1.0,
    -1.0,
    1e-05,
    -1e-05,
    1.5e-05,
    9.9999995e-05,
    0.0001,
    0.00012345678,
    0.1,
    0.5,
    2.5,
    123456.0,
    123456.5,
    1234565.0,
    999999.4,
    999999.5,
    1e06,
    1e16,
    1e-300,
    5e-324,
    2.2250738585072014e-308,
    1.7976931348623157e308,
    -1.7976931348623157e308,
    math.pi,
    -math.pi,
    180.0,
    -179.99999,
    359.9999995,
    math.nan,
    -math.nan,
    math.inf,
    -math.inf,
    50.0,
    3.0,
    10.0,
)


def reference_csv(log: RunLog) -> str:
    """The formatter ``track_csv`` had before it was vectorised, row by row."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    header = [c.replace("_rad", "_deg") if c.endswith("yaw_rad") else c for c in LOG_COLUMNS]
    writer.writerow(header)
    table = np.column_stack([log[c] for c in LOG_COLUMNS])
    yaw_cols = [i for i, c in enumerate(LOG_COLUMNS) if c.endswith("yaw_rad")]
    table[:, yaw_cols] = np.degrees(table[:, yaw_cols])
    for row in table:
        writer.writerow(["" if not math.isfinite(v) else f"{v:.6g}" for v in row])
    return buffer.getvalue()


def log_of(table: np.ndarray) -> RunLog:
    return RunLog(
        columns={name: table[:, i] for i, name in enumerate(LOG_COLUMNS)},
        completed=True,
        collisions=0,
        waypoints_reached=0,
        gps_errors_m=np.zeros(0),
        planned_ne_m=np.zeros((1, 2)),
        status_texts=(),
        duration_s=0.0,
        pose_source="ekf",
    )


def probe_table(rng: np.random.Generator, rows: int) -> np.ndarray:
    """Rows of probe values (each in every column, yaw columns included), ties, numbers
    near the notation switches, and doubles of arbitrary bits."""
    width = len(LOG_COLUMNS)
    probes = np.array(PROBES)
    values = [np.tile(probes, width)]
    # Ties and near-ties at the sixth significant digit, over many decades.
    digits = rng.integers(100_000, 1_000_000, 20_000).astype(float)
    scale = 10.0 ** rng.integers(-12, 12, digits.size).astype(float)
    values.append((digits + 0.5) * scale)
    values.append(np.nextafter((digits + 0.5) * scale, math.inf))
    values.append(-np.nextafter((digits + 0.5) * scale, -math.inf))
    # Either side of 1e-4 and 1e6 (fixed against exponent notation), and of 10**k.
    edges = np.array([1e-4, 1e6, 1e-5, 1e5] + [10.0**k for k in range(-30, 30)])
    near = edges[:, None] * (1.0 + np.linspace(-1e-6, 1e-6, 41))[None, :]
    values.append(near.ravel())
    values.append(-near.ravel())
    # Small integers, and radians whose degrees land on round numbers.
    values.append(rng.integers(-1000, 1000, 2000).astype(float))
    values.append(np.radians(rng.integers(-180, 181, 2000).astype(float)))
    bits = rng.integers(0, 2**63, 20_000, dtype=np.uint64) * np.uint64(2)
    bits += rng.integers(0, 2, bits.size, dtype=np.uint64)
    values.append(bits.view(np.float64))
    flat = np.concatenate(values)
    flat = np.concatenate([flat, np.full(-flat.size % width, math.nan)])
    table = rng.permutation(flat).reshape(-1, width)
    return np.concatenate([probes[:, None].repeat(width, axis=1), table[:rows]])


#: Degrees of the largest doubles overflow to inf (an empty field), as they always did.
OVERFLOW = pytest.mark.filterwarnings("ignore:overflow encountered in degrees:RuntimeWarning")


@OVERFLOW
def test_probe_values_print_as_the_row_formatter_printed_them() -> None:
    table = probe_table(np.random.default_rng(15), rows=50_000)
    log = log_of(table)
    assert track_csv(log) == reference_csv(log)


@OVERFLOW
def test_probe_values_in_a_column_of_their_own() -> None:
    """Each probe along a whole column (every value of a column alike is its own case)."""
    for value in PROBES:
        log = log_of(np.full((3, len(LOG_COLUMNS)), value))
        assert track_csv(log) == reference_csv(log), value


def test_the_formatter_empties_non_finite_fields_only() -> None:
    table = np.zeros((2, len(LOG_COLUMNS)))
    table[0, :3] = (math.nan, math.inf, -math.inf)
    table[1, :3] = (-0.0, 1e-05, np.radians(-90.0))
    lines = track_csv(log_of(table)).splitlines()
    assert lines[1].startswith(",,,0,")
    assert lines[2].startswith("-0,1e-05,-1.5708,")
    yaw = LOG_COLUMNS.index("true_yaw_rad")
    assert lines[0].split(",")[yaw] == "true_yaw_deg"


def test_an_empty_log_is_its_header() -> None:
    log = log_of(np.zeros((0, len(LOG_COLUMNS))))
    assert track_csv(log) == reference_csv(log)
    assert track_csv(log).count("\n") == 1


def test_arbitrary_bits_are_doubles() -> None:
    """The bit patterns above are doubles of every kind (the test sees what it means to)."""
    values = probe_table(np.random.default_rng(3), rows=10_000).ravel()
    kinds: dict[str, int] = {
        "subnormal": int(
            np.count_nonzero((values != 0) & (np.abs(values) < 2.2250738585072014e-308))
        ),
        "nan": int(np.count_nonzero(np.isnan(values))),
        "huge": int(np.count_nonzero(np.abs(values) > 1e300)),
        "negative zero": sum(1 for v in values if v == 0.0 and math.copysign(1.0, v) < 0),
    }
    assert all(count > 0 for count in kinds.values()), kinds


@OVERFLOW
def test_steady_columns_print_as_the_row_formatter_printed_them() -> None:
    """Columns that hold a value for runs of rows (a mode, a leg's length) are written once
    per run into its template: runs of probes, -0.0 next to 0.0, NaN next to NaN, runs
    shorter and longer than a block, and columns that change every row beside them."""
    rng = np.random.default_rng(16)
    table = probe_table(rng, rows=50_000)
    rows = table.shape[0]
    probes = np.array(PROBES)
    for column in range(0, len(LOG_COLUMNS), 2):
        cuts = np.sort(rng.choice(np.arange(1, rows), size=int(rng.integers(1, 40)), replace=False))
        values = rng.choice(probes, size=cuts.size + 1)
        table[:, column] = np.repeat(values, np.diff(np.concatenate(([0], cuts, [rows]))))
    table[: rows // 2, 1] = -0.0
    table[rows // 2 :, 1] = 0.0
    log = log_of(table)
    assert track_csv(log) == reference_csv(log)
    # The steady columns were taken as steady (or this test would test the blocks only).
    from sitl.report import _steady_columns

    steady, starts = _steady_columns(table)
    assert 1 in steady and len(steady) >= 5 and 1 < len(starts) <= rows // 64
