"""Cut the test excerpts of the shared real recordings (see README.md beside this file).

Run from anywhere, once, when the excerpts need remaking::

    python tests/data/real/make_excerpts.py [--data ../shared/data/real]

It reads the shared recordings (``../shared/data/real/`` beside the project by
default) and writes, next to this script:

- ``husky_40s.bag``: the first 40 s (by the bag's receive time) of
  ``husky_parking_lot.bag``, every message of the three topics copied as its
  raw ROS 1 bytes with the original connection's type, definition and MD5 sum
  (``rosbags``' ROS 1 writer, chunks compressed with bz2 as the original's
  are), so that the readers meet the same bytes they would in the full bag;
- ``wid_car_trial00_3000.csv``: the header and the first 3,000 rows (30 s) of
  ``wid_car_trial00.csv``, copied line for line: 10 s at rest (the fix
  repeated for up to 1.2 s), then pulling away and turning.

The output is deterministic: running it again gives the same bytes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: ``<project>/../shared/data/real``: this file is ``<project>/tests/data/real/``.
DEFAULT_DATA = HERE.parents[2].parent / "shared" / "data" / "real"
HUSKY_SOURCE = "husky_parking_lot.bag"
HUSKY_EXCERPT = "husky_40s.bag"
HUSKY_SECONDS = 40.0
CAR_SOURCE = "wid_car_trial00.csv"
CAR_EXCERPT = "wid_car_trial00_3000.csv"
CAR_ROWS = 3000


def cut_bag(source: Path, target: Path, seconds: float) -> int:
    """Copy the messages of the first ``seconds`` of ``source`` into a new bag; their count."""
    from rosbags.rosbag1 import Reader, Writer

    target.unlink(missing_ok=True)
    count = 0
    with Reader(source) as reader:
        end_ns = reader.start_time + round(seconds * 1e9)
        writer = Writer(target)
        writer.set_compression(Writer.CompressionFormat.BZ2)
        writer.open()
        try:
            out = {
                c.id: writer.add_connection(
                    c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest
                )
                for c in reader.connections
            }
            for connection, stamp_ns, raw in reader.messages():
                if stamp_ns >= end_ns:
                    break
                writer.write(out[connection.id], stamp_ns, raw)
                count += 1
        finally:
            writer.close()
    return count


def cut_csv(source: Path, target: Path, rows: int) -> int:
    """The header and the first ``rows`` data lines of ``source``, byte for byte."""
    with source.open("rb") as f:
        lines = [f.readline() for _ in range(rows + 1)]
    lines = [line for line in lines if line]
    target.write_bytes(b"".join(lines))
    return len(lines) - 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared recordings")
    args = parser.parse_args(argv)
    data: Path = args.data
    for name in (HUSKY_SOURCE, CAR_SOURCE):
        if not (data / name).is_file():
            print(f"no {name} in {data}", file=sys.stderr)
            return 2
    messages = cut_bag(data / HUSKY_SOURCE, HERE / HUSKY_EXCERPT, HUSKY_SECONDS)
    rows = cut_csv(data / CAR_SOURCE, HERE / CAR_EXCERPT, CAR_ROWS)
    for name, what in ((HUSKY_EXCERPT, f"{messages} messages"), (CAR_EXCERPT, f"{rows} rows")):
        size = (HERE / name).stat().st_size
        print(f"{HERE / name}: {what}, {size / 1024:.0f} KiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
