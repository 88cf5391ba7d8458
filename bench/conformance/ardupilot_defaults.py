"""Regenerate tests/data/ardupilot_rover_defaults.json from ArduPilot Rover's SITL.

``python -m bench.conformance.ardupilot_defaults`` boots the binary with the defaults
files ``sim_vehicle.py`` passes for ``rover-skid`` (``rover.parm``, ``rover-skid.parm``),
waits until its parameter count stops growing (subsystems register theirs during
boot), reads the whole list with PARAM_REQUEST_LIST, asks for any index it missed by
index, and writes name → [value, MAV_PARAM_TYPE name], sorted by name; then boots it
again without the defaults files for the firmware's own defaults (name → value). Beside them it
writes the facts of ArduPilot's parameter metadata (``apm.pdef.json.gz``: units, range,
enum values, bitmask bits; no descriptions). Both are kept for the groups (a name's first
word: ``WP``, ``EK3``, ``RC1``) the vehicle's parameters belong to, and Rover's mode
groups, so the file stays small.
``tests/test_param_metadata.py`` checks the vehicle's specs against that file, so it
runs without the binary.
"""

from __future__ import annotations

import argparse
import contextlib
import gzip
import json
import sys
from pathlib import Path
from typing import Any

from autopilot.parameters import default_store
from bench.conformance import normalise, peers
from bench.conformance.client import Station, field_is

FIXTURE = peers.REPO / "tests" / "data" / "ardupilot_rover_defaults.json"
METADATA = peers.PEER_DIR / "apm.pdef.json.gz"
INSTANCE = 52


#: Groups kept beside the vehicle's own: Rover's mode parameters, and GPS1 (GPS1_DELAY_MS).
EXTRA_GROUPS = ("ACRO", "ATC", "CIRC", "GPS1", "INITIAL", "LOIT", "MIS", "PILOT", "RTL", "SRTL")


def group(name: str) -> str:
    """A parameter's group: its name up to the first underscore (RC1_MIN → RC1)."""
    return name.split("_")[0]


def groups_kept() -> list[str]:
    return sorted({group(spec.name) for spec in default_store().specs} | set(EXTRA_GROUPS))


def metadata_facts(words: list[str]) -> dict[str, dict[str, Any]]:
    """Units, range, values and bitmask bits of every parameter of the groups ``words``."""
    with gzip.open(METADATA, "rt", encoding="utf-8") as stream:
        groups = json.load(stream)
    everything: dict[str, Any] = {}
    for entries in groups.values():
        everything.update({k: v for k, v in entries.items() if isinstance(v, dict)})
    chosen = sorted(k for k in everything if group(k) in words)
    facts: dict[str, dict[str, Any]] = {}
    for name in chosen:
        entry = everything[name]
        fact: dict[str, Any] = {}
        if "Units" in entry:
            fact["units"] = entry["Units"]
        if "Range" in entry:
            fact["range"] = [float(entry["Range"]["low"]), float(entry["Range"]["high"])]
        if "Values" in entry:
            with contextlib.suppress(ValueError):
                fact["values"] = sorted(float(key) for key in entry["Values"])
        if "Bitmask" in entry:
            fact["bits"] = sorted(int(key) for key in entry["Bitmask"])
        facts[name] = fact
    return facts


def read_all(station: Station) -> dict[str, tuple[float, str]]:
    """Every parameter: the list, then the indices it missed, by index."""
    mav = station.conn.mav
    for _ in range(3):
        station.drain()
        station.send(mav.param_request_list_encode(1, 1))
        seen: dict[int, Any] = {}
        total = None
        while (message := station.recv(["PARAM_VALUE"], 3.0)) is not None:
            if message.param_index != 65535:
                total = message.param_count
                seen[message.param_index] = message
        if total is None:
            continue
        for index in [i for i in range(total) if i not in seen]:
            reply, _ = station.request(
                mav.param_request_read_encode(1, 1, b"", index),
                ["PARAM_VALUE"],
                3.0,
                field_is("param_index", index),
            )
            if reply is not None:
                seen[index] = reply
        if len(seen) == total:
            return {
                m.param_id: (
                    float(m.param_value),
                    normalise.enum_name("MAV_PARAM_TYPE", m.param_type),
                )
                for m in seen.values()
            }
    raise RuntimeError("could not read every parameter")


def dumps(document: dict[str, Any]) -> str:
    """JSON with one parameter a line, values as float32 shows them (7 digits)."""
    rows = [
        f"  {json.dumps(name)}: [{float(f'{value:.7g}')!r}, {json.dumps(kind)}]"
        for name, (value, kind) in document["params"].items()
    ]
    facts = [
        f"  {json.dumps(name)}: {json.dumps(fact)}" for name, fact in document["metadata"].items()
    ]
    return (
        f'{{\n "source": {json.dumps(document["source"])},\n'
        + f' "groups": {json.dumps(document["groups"])},\n "params": {{\n'
        + ",\n".join(rows)
        + '\n },\n "firmware": {\n'
        + ",\n".join(
            f"  {json.dumps(name)}: {float(f'{value:.7g}')!r}"
            for name, value in document["firmware"].items()
        )
        + '\n },\n "metadata": {\n'
        + ",\n".join(facts)
        + "\n }\n}\n"
    )


def read_booted(speedup: float, defaults_files: bool) -> dict[str, tuple[float, str]]:
    """Every parameter of a freshly wiped SITL, with or without SITL's defaults files."""
    with peers.ardupilot(speedup, INSTANCE, defaults_files=defaults_files) as peer:
        station = Station(peer.url, peer.speedup)
        station.recording = False
        station.recv(["HEARTBEAT"], 60.0, lambda m: m.custom_mode != 16)
        station.wait(10.0)  # past boot: the count no longer grows
        params = read_all(station)
        station.close()
    return params


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=FIXTURE)
    parser.add_argument("--speedup", type=float, default=10.0)
    args = parser.parse_args(argv)
    if peers.ardupilot_binary() is None:
        print(f"no ArduPilot Rover SITL at {peers.ardupilot_path()}", file=sys.stderr)
        return 2
    words = groups_kept()
    params = read_booted(args.speedup, defaults_files=True)
    firmware = read_booted(args.speedup, defaults_files=False)
    document = {
        "source": (
            "ArduPilot Rover SITL (ardurover 4.7.0-dev) --model rover-skid --defaults "
            "rover.parm,rover-skid.parm: its PARAM_VALUE list after boot (params), the "
            "firmware's own defaults, booted without the defaults files (firmware), and "
            "the facts of its apm.pdef.json (metadata), of the groups listed; regenerate with "
            "python -m bench.conformance.ardupilot_defaults"
        ),
        "groups": words,
        "params": {name: list(params[name]) for name in sorted(params) if group(name) in words},
        "firmware": {name: firmware[name][0] for name in sorted(firmware) if group(name) in words},
        "metadata": metadata_facts(words),
    }
    args.out.write_text(dumps(document), encoding="utf-8")
    print(f"{len(document['params'])} of {len(params)} parameters written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
