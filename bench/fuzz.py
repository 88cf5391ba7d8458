"""Fuzzing every way in: the ground-station and board links, mission files, scenarios, parameters.

Run: ``python -m bench.fuzz [--inputs 1000000] [--seed N] [--target NAME ...]``
(the long run; ``tests/test_fuzz.py`` runs a short one in CI). Targets ``gcs``,
``board``, ``mission``, ``scenario``, ``params``; printed per target: inputs, defects,
what was refused or counted, the slowest input, inputs per second, memory. What each
target may answer and how inputs are mutated is in docs/benches.md.
"""

from __future__ import annotations

import argparse
import math
import random
import struct
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as dialect
from pymavlink.generator.mavcrc import x25crc

from autopilot.mission_files import MissionFileError, parse_plan, parse_wpl
from autopilot.parameters import ParameterError
from bench.mavlink_common import rss_mb
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    CommandInt,
    CommandLong,
    Heartbeat,
    ManualControl,
    Message,
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionItemInt,
    MissionRequestInt,
    MissionRequestList,
    MissionSetCurrent,
    ParamRequestList,
    ParamRequestRead,
    ParamSet,
    RequestDataStream,
    SetMode,
    SetPositionTargetGlobalInt,
    SetPositionTargetLocalNed,
)
from sitl.mavlink_sitl import LockstepSitl, protocol_device
from sitl.scenario import ScenarioError, load_scenario, parse_scenario
from sitl.scenarios import bundled

SCENARIOS_DIR = Path(bundled()["default"]).parent
SLOW_INPUT_S = 1.0


@dataclass(slots=True)
class TargetResult:
    name: str
    inputs: int = 0
    defects: list[str] = field(default_factory=list)
    refused: int = 0
    slowest_s: float = 0.0
    wall_s: float = 0.0
    rss_before_mb: float = 0.0
    rss_after_mb: float = 0.0
    counted: dict[str, int] = field(default_factory=dict)


# -- mutation -----------------------------------------------------------------------


def _recrc(frame: bytearray) -> bytes:
    """A MAVLink 2 frame with its checksum made right for its (possibly new) payload."""
    if len(frame) < 12 or frame[0] != 0xFD:
        return bytes(frame)
    length = frame[1]
    end = 10 + length
    if len(frame) < end + 2:
        return bytes(frame)
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    entry = dialect.mavlink_map.get(msgid)
    if entry is None:
        return bytes(frame)
    crc = x25crc(bytes(frame[1:end]))
    crc.accumulate(bytes([entry.crc_extra]))
    return bytes(frame[:end]) + struct.pack("<H", crc.crc) + bytes(frame[end + 2 :])


def mutate(data: bytes, rng: random.Random, corpus: list[bytes], mavlink: bool) -> bytes:
    """One mutation of ``data`` (sometimes two), drawn from the list in the module doc."""
    out = bytearray(data)
    for _ in range(1 + (rng.random() < 0.3)):
        kind = rng.randrange(8 if mavlink else 7)
        if kind == 0 and out:  # bit flips
            for _ in range(rng.randrange(1, 4)):
                i = rng.randrange(len(out))
                out[i] ^= 1 << rng.randrange(8)
        elif kind == 1:  # inserted bytes
            i = rng.randrange(len(out) + 1)
            out[i:i] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 9)))
        elif kind == 2 and out:  # deleted bytes
            i = rng.randrange(len(out))
            del out[i : i + rng.randrange(1, 9)]
        elif kind == 3 and out:  # a repeated slice
            i = rng.randrange(len(out))
            j = min(len(out), i + rng.randrange(1, 17))
            out[j:j] = out[i:j] * rng.randrange(1, 4)
        elif kind == 4 and out:  # cut short
            del out[rng.randrange(len(out)) :]
        elif kind == 5:  # spliced with another input
            other = rng.choice(corpus)
            cut = rng.randrange(len(out) + 1)
            out = out[:cut] + bytearray(other[rng.randrange(len(other) + 1) :])
        elif kind == 6:  # interesting values: extremes and NaN-ish bytes
            if out:
                i = rng.randrange(len(out))
                value = rng.choice([b"\x00", b"\xff", b"\x7f", b"\x80", b"\x00\x00\xc0\x7f"])
                out[i : i + len(value)] = value
        elif kind == 7 and len(out) > 12:  # random payload, valid checksum
            length = out[1]
            for i in range(10, min(10 + length, len(out))):
                if rng.random() < 0.5:
                    out[i] = rng.randrange(256)
            out = bytearray(_recrc(out))
    if mavlink and rng.random() < 0.5:
        # Half the frames get their checksum made right again: their damage reaches the
        # handlers, not only the checksum test.
        return _recrc(out)
    return bytes(out)


# -- corpora ----------------------------------------------------------------------------


def gcs_corpus() -> list[bytes]:
    """Valid frames of every kind a ground station sends, from 255/190."""
    codec = Codec(255, 190)
    commands = [400, 176, 300, 20, 192, 179, 178, 511, 512, 520, 246, 2500, 0xFFFF]
    messages: list[Message] = [
        Heartbeat(type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4,
                  mavlink_version=3),
        ParamRequestList(target_system=1, target_component=1),
        ParamRequestRead(target_system=1, target_component=1, param_id="WP_SPEED",
                         param_index=-1),
        ParamSet(target_system=1, target_component=1, param_id="CRUISE_SPEED",
                 param_value=2.5, param_type=9),
        MissionRequestList(target_system=1, target_component=1, mission_type=0),
        MissionCount(target_system=1, target_component=1, count=3, mission_type=0),
        MissionItemInt(target_system=1, target_component=1, seq=0, frame=3, command=16,
                       current=0, autocontinue=1, param1=0.0, param2=0.0, param3=0.0,
                       param4=0.0, x=409558500, y=-768845000, z=0.0, mission_type=0),
        MissionRequestInt(target_system=1, target_component=1, seq=0, mission_type=0),
        MissionAck(target_system=1, target_component=1, type=0, mission_type=0),
        MissionClearAll(target_system=1, target_component=1, mission_type=1),
        MissionSetCurrent(target_system=1, target_component=1, seq=1),
        SetMode(target_system=1, base_mode=1, custom_mode=10),
        RequestDataStream(target_system=1, target_component=1, req_stream_id=0,
                          req_message_rate=10, start_stop=1),
        ManualControl(target=1, x=0, y=0, z=500, r=100, buttons=0),
        SetPositionTargetGlobalInt(time_boot_ms=0, target_system=1, target_component=1,
                                   coordinate_frame=6, type_mask=0xFF8, lat_int=409559000,
                                   lon_int=-768845000, alt=0.0, vx=0.0, vy=0.0, vz=0.0,
                                   afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0),
        SetPositionTargetLocalNed(time_boot_ms=0, target_system=1, target_component=1,
                                  coordinate_frame=1, type_mask=0xFF8, x=5.0, y=1.0, z=0.0,
                                  vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0,
                                  yaw=0.0, yaw_rate=0.0),
    ]  # fmt: skip
    for cmd in commands:
        messages.append(CommandLong(target_system=1, target_component=1, command=cmd,
                                    confirmation=0, param1=1.0, param2=10.0, param3=0.0,
                                    param4=0.0, param5=0.0, param6=0.0, param7=0.0))  # fmt: skip
        messages.append(CommandInt(target_system=1, target_component=1, frame=6, command=cmd,
                                   current=0, autocontinue=0, param1=1.0, param2=0.0,
                                   param3=0.0, param4=0.0, x=409559000, y=-768845000,
                                   z=0.0))  # fmt: skip
    return [codec.encode(m) for m in messages]


def board_corpus() -> list[bytes]:
    """What a simulated board sends in its first seconds, frame by frame."""
    sitl = LockstepSitl(load_scenario(bundled()["default"]), device=protocol_device)
    device = sitl.device
    assert device is not None
    frames: list[bytes] = []
    codec = Codec(1, 1)
    for _ in range(100):
        device.advance(0.02)
        frames.extend(f.raw for f in codec.parse(device.read()))
    return frames[:400]


def _text_corpus(*suffixes: str) -> list[bytes]:
    return [
        p.read_bytes()
        for p in sorted(SCENARIOS_DIR.iterdir())
        if p.suffix in suffixes and p.stat().st_size < 200_000
    ]


# -- targets ----------------------------------------------------------------------------


def fuzz_gcs(n: int, rng: random.Random, result: TargetResult) -> None:
    sitl = LockstepSitl(load_scenario(bundled()["square_ideal"]))
    gcs = sitl.connect("gcs")  # a ground station beside the fuzzed link, reading as it goes

    def step() -> None:
        sitl.step(0.02)
        gcs.take()

    def feed(data: bytes) -> None:
        sitl.shell.data_in("fuzz", data, sitl.now)

    _drive(n, rng, result, gcs_corpus(), True, feed, step=step)
    stats = sitl.shell.codec_stats("fuzz")
    result.counted = {"frames": stats.frames, "bad_crc": stats.bad_crc, "unknown": stats.unknown}


def fuzz_board(n: int, rng: random.Random, result: TargetResult) -> None:
    sitl = LockstepSitl(load_scenario(bundled()["default"]), device=protocol_device)
    link = sitl.board_link
    assert link is not None
    corpus = board_corpus()
    _drive(
        n,
        rng,
        result,
        corpus,
        True,
        lambda data: link.receive(data, sitl.now),
        step=lambda: sitl.step(0.02),
    )
    result.counted = {
        "frames": link.stats.frames,
        "bad": link.codec_bad_frames,
        "ignored": link.stats.ignored,
        "invalid": link.stats.invalid,
    }


def fuzz_mission(n: int, rng: random.Random, result: TargetResult) -> None:
    corpus = _text_corpus(".plan", ".waypoints")

    def one(data: bytes) -> None:
        text = data.decode("utf-8", "replace")
        parse = parse_plan if text.lstrip().startswith("{") else parse_wpl
        try:
            parse(text, "fuzz")
        except MissionFileError:
            result.refused += 1

    _drive(n, rng, result, corpus, False, one)


def fuzz_scenario(n: int, rng: random.Random, result: TargetResult) -> None:
    corpus = _text_corpus(".toml")

    def one(data: bytes) -> None:
        try:
            parse_scenario(tomllib.loads(data.decode("utf-8", "replace")), "fuzz", SCENARIOS_DIR)
        except (tomllib.TOMLDecodeError, ScenarioError):
            result.refused += 1

    _drive(n, rng, result, corpus, False, one)


def fuzz_params(n: int, rng: random.Random, result: TargetResult) -> None:
    sitl = LockstepSitl(load_scenario(bundled()["default"]))
    store = sitl.vehicle.params
    specs = list(store.specs)
    names = [s.name for s in specs]
    by_name = {s.name: s for s in specs}
    specials = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308, 5e-324, 2**31, -(2**31)]
    start = time.perf_counter()
    for i in range(n):
        name = names[i % len(names)]
        spec = by_name[name]
        value = (
            rng.choice(specials)
            if rng.random() < 0.3
            else rng.uniform(spec.min - abs(spec.min) - 10.0, spec.max + abs(spec.max) + 10.0)
        )
        t0 = time.perf_counter()
        try:
            stored = store.set(name, value)
            if not spec.min <= stored <= spec.max:
                result.defects.append(f"{name}={value!r} stored {stored!r} out of range")
            store.set(name, spec.default)
        except ParameterError:
            result.refused += 1
        except Exception as exc:  # a defect: reported
            result.defects.append(f"{name}={value!r}: {type(exc).__name__}: {exc}")
        result.slowest_s = max(result.slowest_s, time.perf_counter() - t0)
        result.inputs += 1
    result.wall_s = time.perf_counter() - start


def _drive(
    n: int,
    rng: random.Random,
    result: TargetResult,
    corpus: list[bytes],
    mavlink: bool,
    feed: Callable[[bytes], None],
    step: Callable[[], None] | None = None,
) -> None:
    start = time.perf_counter()
    for i in range(n):
        data = (
            mutate(rng.choice(corpus), rng, corpus, mavlink)
            if rng.random() < 0.95
            else (bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300))))
        )
        t0 = time.perf_counter()
        try:
            feed(data)
            if step is not None and i % 10 == 9:
                step()
        except Exception as exc:  # a defect: reported with its input
            result.defects.append(f"{type(exc).__name__}: {exc} on {data[:64].hex()}")
        result.slowest_s = max(result.slowest_s, time.perf_counter() - t0)
        result.inputs += 1
    result.wall_s = time.perf_counter() - start


TARGETS: dict[str, Callable[[int, random.Random, TargetResult], None]] = {
    "gcs": fuzz_gcs,
    "board": fuzz_board,
    "mission": fuzz_mission,
    "scenario": fuzz_scenario,
    "params": fuzz_params,
}
#: The share of the inputs each target gets.
SHARES = {"gcs": 0.35, "board": 0.25, "mission": 0.15, "scenario": 0.1, "params": 0.15}


def run(inputs: int, seed: int, targets: list[str]) -> list[TargetResult]:
    total = sum(SHARES[t] for t in targets)
    results = []
    for name in targets:
        result = TargetResult(name=name, rss_before_mb=rss_mb() or math.nan)
        TARGETS[name](max(1, round(inputs * SHARES[name] / total)), random.Random(seed), result)
        result.rss_after_mb = rss_mb() or math.nan
        results.append(result)
    return results


def report(results: list[TargetResult]) -> list[str]:
    lines = [
        f"{'target':10}{'inputs':>10}{'defects':>9}{'refused':>9}{'slowest':>10}"
        f"{'inputs/s':>10}{'RSS MB':>16}  counted"
    ]
    for r in results:
        rate = r.inputs / r.wall_s if r.wall_s > 0 else float("nan")
        counted = ", ".join(f"{k} {v}" for k, v in r.counted.items())
        hang = "" if r.slowest_s < SLOW_INPUT_S else " SLOW"
        lines.append(
            f"{r.name:10}{r.inputs:>10,}{len(r.defects):>9}{r.refused:>9,}"
            f"{r.slowest_s * 1000:>8.1f}ms{hang}{rate:>10,.0f}"
            f"{r.rss_before_mb:>8.1f}→{r.rss_after_mb:<7.1f}  {counted}"
        )
    total = sum(r.inputs for r in results)
    defects = sum(len(r.defects) for r in results)
    lines.append(f"{'total':10}{total:>10,}{defects:>9}")
    for r in results:
        for defect in r.defects[:5]:
            lines.append(f"  {r.name}: {defect}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--inputs", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--target", action="append", choices=list(TARGETS))
    args = parser.parse_args()
    results = run(args.inputs, args.seed, args.target or list(TARGETS))
    for line in report(results):
        print(line)
    if any(r.defects for r in results):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
