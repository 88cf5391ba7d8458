"""A campaign's results directory: parquet parts written atomically, resume, assembly.

Rows are buffered and written as whole part files (``DIR/parts/``); the run ids in the
parts are what is done, which a resume skips. One process at a time works in a
directory (``DIR/.lock``); ``DIR/runs.parquet`` is assembled from the parts at the end.

See docs/campaigns.md, "How rows are written" and "Resume".
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import secrets
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from autopilot.storage import atomic_write_bytes, atomic_write_text

MANIFEST = "campaign.json"
CAMPAIGN_COPY = "campaign.toml"
RUNS = "runs.parquet"
PARTS = "parts"
FORMAT = 1
#: Rows of runs.parquet assembled at once.
ASSEMBLY_SLICE = 65_536
#: The columns that come first in runs.parquet, in this order (then the campaign's own
#: set/swept/drawn columns, the metrics, and the rest).
LEADING = ("index", "run_id", "scenario", "replicate", "seed")
TRAILING = ("status", "error", "run_wall_s", "worker", "spec")


class StoreError(Exception):
    """A results directory that cannot be used; the message is one line."""


class CampaignChangedError(StoreError):
    """The directory holds another campaign's results (``previous``: its manifest)."""

    def __init__(self, message: str, previous: Mapping[str, Any]) -> None:
        super().__init__(message)
        self.previous = previous


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _infer(values: list[Any]) -> tuple[pa.DataType, list[Any]]:
    present = [v for v in values if v is not None]
    if not present:
        return pa.null(), values
    if all(isinstance(v, bool) for v in present):
        return pa.bool_(), values
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.int64(), values
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.float64(), [None if v is None else float(v) for v in values]
    if all(isinstance(v, str) for v in present):
        return pa.string(), values
    return pa.string(), [None if v is None else json.dumps(v) for v in values]


def rows_to_table(rows: Sequence[Mapping[str, Any]]) -> pa.Table:
    """A table of ``rows`` (their keys' union, in first-seen order; types inferred)."""
    names: dict[str, None] = {}
    for row in rows:
        names.update(dict.fromkeys(row))
    arrays = []
    for name in names:
        kind, values = _infer([row.get(name) for row in rows])
        arrays.append(pa.array(values, type=kind))
    return pa.Table.from_arrays(arrays, names=list(names))


def write_table_atomic(table: pa.Table, path: Path) -> None:
    """``table`` as the parquet file ``path``: whole or not at all (a part is small:
    it is encoded in memory, then stored by :func:`autopilot.storage.atomic_write_bytes`)."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    atomic_write_bytes(path, sink.getvalue().to_pybytes())


class Store:
    """The results directory of one campaign, opened by one process."""

    def __init__(self, out: Path, *, flush_every: int = 100, flush_s: float = 30.0) -> None:
        self.out = out
        self.parts_dir = out / PARTS
        self.flush_every = flush_every
        self.flush_s = flush_s
        self._buffer: list[dict[str, Any]] = []
        self._last_flush = time.monotonic()
        self._lock_fd: int | None = None
        self._seq = 0

    # -- opening -------------------------------------------------------------------

    def open(
        self,
        *,
        name: str,
        file: Path,
        file_text: str,
        sha256: str,
        total_runs: int,
        force: bool,
    ) -> Mapping[str, Any] | None:
        """Lock the directory and check or write the manifest.

        Returns the previous manifest if it was another campaign's (only when ``force``:
        the caller then calls :meth:`keep_only`), else None.
        """
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self.parts_dir.mkdir(exist_ok=True)
        except OSError as exc:
            raise StoreError(f"--out {self.out}: {exc.strerror or exc}") from None
        fd = os.open(self.out / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StoreError(f"{self.out} is in use by another rover campaign") from None
        self._lock_fd = fd
        for stale in [*self.parts_dir.glob(".*.tmp"), *self.out.glob(f".{RUNS}.*.tmp")]:
            stale.unlink()  # a write that a crash cut short
        self._seq = 1 + max((self._part_seq(p) for p in self.parts()), default=0)
        manifest_path = self.out / MANIFEST
        previous: Mapping[str, Any] | None = None
        if manifest_path.exists():
            try:
                old = json.loads(manifest_path.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise StoreError(f"{manifest_path}: unreadable manifest: {exc}") from None
            if old.get("campaign_sha256") != sha256:
                if not force:
                    raise CampaignChangedError(
                        f"{self.out} holds the results of another campaign "
                        f"({old.get('file')}, {str(old.get('campaign_sha256'))[:12]}; this one "
                        f"is {sha256[:12]}): the campaign file or a scenario it names changed. "
                        "Use --force to run it there (the runs both share are kept), "
                        "or another --out",
                        old,
                    )
                previous = old
        elif any(self.parts()):
            raise StoreError(
                f"{self.out} has result parts but no {MANIFEST}: not a campaign of ours"
            )
        elif self.out.exists() and any(p.name not in {PARTS, ".lock"} for p in self.out.iterdir()):
            raise StoreError(f"{self.out} is not empty and holds no campaign: choose another --out")
        manifest = {
            "format": FORMAT,
            "name": name,
            "file": str(file),
            "campaign_sha256": sha256,
            "total_runs": total_runs,
        }
        atomic_write_text(manifest_path, json.dumps(manifest, indent=2) + "\n")
        atomic_write_text(self.out / CAMPAIGN_COPY, file_text)
        return previous

    def close(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    # -- reading -------------------------------------------------------------------

    def parts(self) -> list[Path]:
        return sorted(self.parts_dir.glob("part-*.parquet"))

    @staticmethod
    def _part_seq(path: Path) -> int:
        try:
            return int(path.name.split("-")[1])
        except (IndexError, ValueError):
            return 0

    def done_ids(self) -> set[str]:
        """The run ids recorded in the parts."""
        done: set[str] = set()
        for part in self.parts():
            done.update(pq.read_table(part, columns=["run_id"]).column("run_id").to_pylist())
        return done

    def keep_only(self, index_of: Mapping[str, int]) -> int:
        """Rewrite the parts to the rows whose run id is in ``index_of``, with that
        index (after a forced change of campaign); returns the rows kept."""
        kept = 0
        runs = self.out / RUNS
        if runs.exists():
            runs.unlink()
        for part in self.parts():
            table = pq.read_table(part)
            ids = table.column("run_id").to_pylist()
            mask = [i in index_of for i in ids]
            if all(mask) and all(
                index_of[i] == x
                for i, x in zip(ids, table.column("index").to_pylist(), strict=True)
            ):
                kept += len(ids)
                continue
            table = table.filter(pa.array(mask, type=pa.bool_()))
            if table.num_rows == 0:
                part.unlink()
                continue
            new_index = pa.array(
                [index_of[i] for i in table.column("run_id").to_pylist()], pa.int64()
            )
            table = table.set_column(table.schema.get_field_index("index"), "index", new_index)
            write_table_atomic(table, part)
            kept += table.num_rows
        _fsync_dir(self.parts_dir)
        return kept

    # -- writing -------------------------------------------------------------------

    def add(self, row: dict[str, Any], now: float | None = None) -> bool:
        """Buffer one row; write a part when the buffer is due. True if it wrote one."""
        self._buffer.append(row)
        now = time.monotonic() if now is None else now
        if len(self._buffer) >= self.flush_every or now - self._last_flush >= self.flush_s:
            self.flush(now)
            return True
        return False

    def flush(self, now: float | None = None) -> None:
        """Write the buffered rows as one part (nothing if the buffer is empty)."""
        self._last_flush = time.monotonic() if now is None else now
        if not self._buffer:
            return
        table = rows_to_table(self._buffer)
        path = self.parts_dir / f"part-{self._seq:06d}-{secrets.token_hex(4)}.parquet"
        write_table_atomic(table, path)
        self._seq += 1
        self._buffer.clear()

    def assemble(self, total_runs: int, first_columns: Iterable[str] = ()) -> Path | None:
        """``DIR/runs.parquet`` from the parts, ordered by index; None if no part."""
        parts = self.parts()
        target = self.out / RUNS
        if not parts:
            return None
        schemas = [pq.read_schema(p) for p in parts]
        unified = pa.unify_schemas(schemas, promote_options="permissive")
        order = [*LEADING, *first_columns]
        names = [n for n in order if n in unified.names]
        names += [n for n in unified.names if n not in names and n not in TRAILING]
        names += [n for n in TRAILING if n in unified.names]
        schema = pa.schema([unified.field(n) for n in names])
        dataset = ds.dataset([str(p) for p in parts], schema=schema, format="parquet")
        temp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
        try:
            with pq.ParquetWriter(temp, schema, compression="zstd") as writer:
                for low in range(0, max(total_runs, 1), ASSEMBLY_SLICE):
                    index = ds.field("index")
                    chunk = dataset.to_table(
                        filter=(index >= low) & (index < low + ASSEMBLY_SLICE)
                    ).sort_by("index")
                    if chunk.num_rows:
                        writer.write_table(chunk)
            with open(temp, "rb") as stream:
                os.fsync(stream.fileno())
            os.replace(temp, target)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(temp)
            raise
        _fsync_dir(self.out)
        return target
