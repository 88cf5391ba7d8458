"""The scripted sessions: one function each, the same script for both peers.

A session drives one :class:`~bench.conformance.client.Station` (or a real client of its
own: MAVProxy, MAVSDK) and records observations (``step → what was seen``). Setup that is
not the point of a session (disarming, a mode to start from, a mission to fly) runs with
recording off, so only what the session is about is compared.
"""

from __future__ import annotations

import contextlib
import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

from autopilot.mavlink_enums import EkfStatusFlags, MavSysStatusSensor
from bench.conformance import normalise as n
from bench.conformance.client import SessionError, Station, field_is, mavlink

HOME_LAT, HOME_LON, HOME_ALT = 40.95585, -76.8845, 140.0
#: Metres to degrees of latitude and (at home) longitude.
DEG_PER_M_LAT = 1.0 / 111_132.0
DEG_PER_M_LON = 1.0 / (111_320.0 * math.cos(math.radians(HOME_LAT)))
#: Every ArduRover mode number ArduPilot and the vehicle list (INITIALISING included).
MODE_NUMBERS = (0, 1, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15, 16)
MANUAL, HOLD, AUTO, GUIDED = 0, 4, 10, 15
PREARM_CHECK = int(MavSysStatusSensor.PREARM_CHECK)
EKF_POS_HORIZ_ABS = int(EkfStatusFlags.POS_HORIZ_ABS)
FORCE = 21196
#: SET_POSITION_TARGET type_mask: position only (velocity, acceleration, yaw and yaw
#: rate ignored), velocity only, yaw only.
TYPE_MASK_POSITION = 3576
TYPE_MASK_VELOCITY = 3527
TYPE_MASK_YAW = 2559


def offset(north_m: float, east_m: float) -> tuple[float, float]:
    return HOME_LAT + north_m * DEG_PER_M_LAT, HOME_LON + east_m * DEG_PER_M_LON


@contextlib.contextmanager
def quiet(s: Station) -> Iterator[None]:
    """Setup that is not compared: nothing is recorded meanwhile."""
    s.recording = False
    try:
        yield
    finally:
        s.recording = True


def command(s: Station, cmd: int, *params: float, timeout_s: float = 3.0) -> Any:
    """COMMAND_LONG ``cmd`` with up to seven parameters; its COMMAND_ACK (or None)."""
    p = [*params, *([0.0] * (7 - len(params)))]
    message = s.conn.mav.command_long_encode(1, 1, cmd, 0, *p)
    reply, _ = s.request(message, ["COMMAND_ACK"], timeout_s, lambda m: m.command == cmd)
    return reply


def command_int(
    s: Station,
    cmd: int,
    frame: int,
    params: tuple[float, float, float, float],
    x: int,
    y: int,
    z: float,
) -> Any:
    message = s.conn.mav.command_int_encode(1, 1, frame, cmd, 0, 0, *params, x, y, z)
    reply, _ = s.request(message, ["COMMAND_ACK"], 3.0, lambda m: m.command == cmd)
    return reply


def mode_of(s: Station, timeout_s: float = 2.0) -> Any:
    return s.recv(["HEARTBEAT"], timeout_s)


def set_mode(s: Station, mode: int) -> Any:
    return command(s, 176, 1, mode)


def wait_mode(s: Station, mode: int, timeout_s: float = 3.0) -> Any:
    return s.recv(["HEARTBEAT"], timeout_s, lambda m: m.custom_mode == mode)


def wait_armable(s: Station, timeout_s: float = 90.0) -> None:
    """Until SYS_STATUS says PREARM_CHECK healthy; else the refusal the vehicle gives."""
    texts: list[str] = []

    def armable(m: Any) -> bool:
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
            return False
        return bool(m.onboard_control_sensors_health & PREARM_CHECK)

    if s.recv(["SYS_STATUS", "STATUSTEXT"], timeout_s, armable) is None:
        ack = command(s, 400, 1)
        refused = s.recv(["STATUSTEXT"], 1.0)
        why = refused.text if refused is not None else (texts[-1] if texts else "no text")
        raise SessionError(
            f"the vehicle did not become armable within {timeout_s:g} s "
            f"(arm: {n.ack(ack)}, {why!r})"
        )


def wait_ready(s: Station, timeout_s: float = 90.0) -> None:
    """Past INITIALISING (the boot mode) and with a position."""
    if wait_until(s, ["HEARTBEAT"], lambda m: m.custom_mode != 16, timeout_s) is None:
        raise SessionError("the vehicle stayed INITIALISING")
    home = s.recv(["GLOBAL_POSITION_INT"], timeout_s, lambda m: m.lat != 0)
    if home is None:
        raise SessionError("no position from the vehicle")
    # An absolute horizontal position (EKF_STATUS_REPORT's POS_HORIZ_ABS): ArduPilot
    # arms before its EKF uses GPS, and refuses AUTO and GUIDED until it does.
    absolute = s.recv(["EKF_STATUS_REPORT"], timeout_s, lambda m: bool(m.flags & EKF_POS_HORIZ_ABS))
    if absolute is None:
        raise SessionError("EKF_STATUS_REPORT never showed an absolute horizontal position")


def wait_until(s: Station, types: list[str], cond: Callable[[Any], bool], timeout_s: float) -> Any:
    return s.recv(types, timeout_s, cond)


def reset(s: Station) -> None:
    """Disarmed in MANUAL, whatever the previous session left."""
    with quiet(s):
        streams_for_scripts(s)
        command(s, 400, 0, FORCE)
        set_mode(s, MANUAL)
        wait_mode(s, MANUAL)


# -- mission protocol --------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Item:
    command: int
    frame: int
    lat: float
    lon: float
    alt: float
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


def mission_items() -> list[Item]:
    """Home and two waypoints 20 m away (frame GLOBAL_RELATIVE_ALT, as QGC sends)."""
    a, b = offset(20.0, 0.0), offset(20.0, 15.0)
    return [
        Item(16, 0, HOME_LAT, HOME_LON, HOME_ALT),
        Item(16, 3, *a, 0.0),
        Item(16, 3, *b, 0.0),
    ]


def fence_items() -> list[Item]:
    """An inclusion polygon of four vertices round home and an exclusion circle."""
    corners = [offset(-60, -60), offset(-60, 60), offset(60, 60), offset(60, -60)]
    polygon = [Item(5001, 0, lat, lon, 0.0, (4, 0, 0, 0)) for lat, lon in corners]
    return [*polygon, Item(5004, 0, *offset(40.0, -40.0), 0.0, (5, 0, 0, 0))]


def rally_items() -> list[Item]:
    return [Item(5100, 3, *offset(-10.0, 10.0), 5.0), Item(5100, 3, *offset(10.0, -10.0), 5.0)]


def item_message(s: Station, seq: int, it: Item, mission_type: int, as_int: bool) -> Any:
    current = 1 if seq == 0 and mission_type == 0 else 0
    if as_int:
        return s.conn.mav.mission_item_int_encode(
            1, 1, seq, it.frame, it.command, current, 1, *it.params,
            round(it.lat * 1e7), round(it.lon * 1e7), it.alt, mission_type,
        )  # fmt: skip
    return s.conn.mav.mission_item_encode(
        1, 1, seq, it.frame, it.command, current, 1, *it.params, it.lat, it.lon, it.alt,
        mission_type,
    )  # fmt: skip


REQUESTS = ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"]
ITEMS = ["MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_ACK"]


def seq_or_ack(seq: int) -> Callable[[Any], bool]:
    """Item ``seq`` or an ACK: a late copy of another item is not the answer (as in QGC)."""
    return lambda m: m.get_type() == "MISSION_ACK" or m.seq == seq


def upload(s: Station, step: str, items: list[Item], mission_type: int, as_int: bool) -> None:
    """MISSION_COUNT, then each requested item; every request and the final ACK observed."""
    reply, _ = s.request(
        s.conn.mav.mission_count_encode(1, 1, len(items), mission_type), REQUESTS, 5.0
    )
    answered: set[int] = set()
    for _ in range(4 * len(items) + 4):
        # A repeated request is the vehicle's retry (its timers run at the speed-up): it is
        # answered, as a ground station does, but only new requests are compared.
        if reply is None or reply.get_type() == "MISSION_ACK" or reply.seq not in answered:
            s.observe(f"{step}.reply", n.request(reply))
        if reply is None or reply.get_type() == "MISSION_ACK":
            # What the vehicle still says to the retries answered (repeated final ACKs, an
            # ERROR for a repeated last item) is not the next operation's reply.
            s.wait(1.0)
            s.drain()
            return
        if not 0 <= reply.seq < len(items):
            return
        answered.add(reply.seq)
        message = item_message(s, reply.seq, items[reply.seq], mission_type, as_int)
        reply, _ = s.request(message, REQUESTS, 5.0)


def download(s: Station, step: str, mission_type: int, as_int: bool) -> None:
    """MISSION_REQUEST_LIST, each item with MISSION_REQUEST(_INT), then our final ACK."""
    reply, _ = s.request(
        s.conn.mav.mission_request_list_encode(1, 1, mission_type),
        ["MISSION_COUNT", "MISSION_ACK"],
        5.0,
    )
    if reply is None or reply.get_type() != "MISSION_COUNT":
        s.observe(f"{step}.count", n.mission_ack(reply) if reply is not None else n.NONE)
        return
    s.observe(f"{step}.count", f"{n.count(reply)} count={reply.count}")
    for seq in range(reply.count):
        if as_int:
            ask = s.conn.mav.mission_request_int_encode(1, 1, seq, mission_type)
        else:
            ask = s.conn.mav.mission_request_encode(1, 1, seq, mission_type)
        item, _ = s.request(ask, ITEMS, 5.0, seq_or_ack(seq))
        # Item 0 of a mission is home: where the vehicle is, not what was uploaded.
        described = n.item(item)
        if seq == 0 and mission_type == 0 and item is not None and item.get_type() != "MISSION_ACK":
            described = f"{item.get_type()} seq=0 home frame={n.enum_name('MAV_FRAME', item.frame)}"
        s.observe(f"{step}.item{seq}", described)
    s.send(s.conn.mav.mission_ack_encode(1, 1, 0, mission_type))


def session_mission_protocol(s: Station) -> None:
    """Mission, fence and rally upload and download in every protocol form."""
    reset(s)
    with quiet(s):
        wait_ready(s)
        wait_armable(s)  # ArduPilot refuses uploads (NO_SPACE) for a while after boot
    for plan, items, mission_type in (
        ("mission", mission_items(), 0),
        ("fence", fence_items(), 1),
        ("rally", rally_items(), 2),
    ):
        for form, as_int in (("item_int", True), ("item", False)):
            upload(s, f"{plan}.upload_{form}", items, mission_type, as_int)
        for form, as_int in (("request_int", True), ("request", False)):
            download(s, f"{plan}.download_{form}", mission_type, as_int)
    # An item out of range and a clear.
    ask = s.conn.mav.mission_request_int_encode(1, 1, 99, 0)
    reply, _ = s.request(ask, ITEMS, 2.0, seq_or_ack(99))
    s.observe("mission.request_out_of_range", n.item(reply))
    for plan, mission_type in (("fence", 1), ("rally", 2)):
        reply, _ = s.request(
            s.conn.mav.mission_clear_all_encode(1, 1, mission_type), ["MISSION_ACK"], 3.0
        )
        s.observe(f"{plan}.clear", n.mission_ack(reply))


# -- connect as QGroundControl -----------------------------------------------------------


def capabilities(bits: int) -> dict[str, bool]:
    """Every MAV_PROTOCOL_CAPABILITY by name: whether ``bits`` has it."""
    return {
        entry.name.removeprefix("MAV_PROTOCOL_CAPABILITY_"): bool(value & bits)
        for value, entry in sorted(mavlink.enums["MAV_PROTOCOL_CAPABILITY"].items())
        if value != mavlink.MAV_PROTOCOL_CAPABILITY_ENUM_END
    }


def param_list(s: Station, step: str) -> None:
    """PARAM_REQUEST_LIST: every index once, a fixed count, missing ones read by index."""
    s.drain()
    s.send(s.conn.mav.param_request_list_encode(1, 1))
    seen: dict[int, str] = {}
    total = None
    while True:
        message = s.recv(["PARAM_VALUE"], 3.0)
        if message is None:
            break
        if message.param_index == 65535:  # a value sent on its own (ArduPilot's BARO_*)
            continue
        total = message.param_count if total is None else total
        if message.param_count != total and f"{step}.count_changed" not in s.observations:
            s.observe(f"{step}.count_changed", "param_count changed during the download")
        seen[message.param_index] = message.param_id
    if total is None:
        s.observe(f"{step}.result", n.NONE)
        return
    missing = [i for i in range(total) if i not in seen]
    for index in missing:
        reply, _ = s.request(
            s.conn.mav.param_request_read_encode(1, 1, b"", index),
            ["PARAM_VALUE"],
            2.0,
            field_is("param_index", index),
        )
        if reply is not None:
            seen[index] = reply.param_id
    complete = len(seen) == total and set(seen) == set(range(total))
    unique = len(set(seen.values())) == len(seen)
    s.observe(f"{step}.result", f"complete={complete} unique_names={unique}")


def session_qgc_connect(s: Station) -> None:
    """QGroundControl's initial connection (InitialConnectStateMachine), then its loads."""
    with quiet(s):
        wait_ready(s)
    hb = mode_of(s)
    s.observe("heartbeat", f"type={hb.type} autopilot={hb.autopilot} mavlink={hb.mavlink_version}")
    s.observe("heartbeat.base_mode_custom", str(bool(hb.base_mode & 1)))
    # REQUEST_MESSAGE(AUTOPILOT_VERSION) to component 1: the ACK and the message.
    s.drain()
    s.send(s.conn.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
    got: dict[str, Any] = {}
    for _ in range(2):
        m = s.recv(["COMMAND_ACK", "AUTOPILOT_VERSION"], 3.0)
        if m is not None:
            got[m.get_type()] = m
    s.observe("autopilot_version.ack", n.ack(got.get("COMMAND_ACK")))
    version = got.get("AUTOPILOT_VERSION")
    if version is None:
        s.observe("autopilot_version", n.NONE)
    else:
        sw = version.flight_sw_version
        # One step per bit, so that a deliberate difference names the bit it is about.
        for name, present in capabilities(version.capabilities).items():
            s.observe(f"autopilot_version.capability.{name}", str(present))
        s.observe("autopilot_version.version", f"{sw >> 24}.{(sw >> 16) & 0xFF}")
        s.observe("autopilot_version.type", str(sw & 0xFF))
        custom = bytes(version.flight_custom_version).rstrip(b"\0")
        s.observe("autopilot_version.custom_is_ascii", str(custom.isascii() and len(custom) == 8))
        s.observe("autopilot_version.uid_set", str(version.uid != 0))
    # QGC's ArduPilot plugin asks for HOME_POSITION and EXTENDED_SYS_STATE at 1 Hz.
    for name, msgid in (("home_position", 242), ("extended_sys_state", 245)):
        s.observe(f"interval_{name}.ack", n.ack(command(s, 511, msgid, 1_000_000)))
    # PROTOCOL_VERSION (QGC skips it for ArduPilot; older stations ask).
    s.drain()
    s.send(s.conn.mav.command_long_encode(1, 1, 512, 0, 300, 0, 0, 0, 0, 0, 0))
    ack = s.recv(["COMMAND_ACK"], 3.0, lambda m: m.command == 512)
    s.observe("protocol_version.ack", n.ack(ack))
    # AVAILABLE_MODES (QGC's standard modes) and component information.
    for name, msgid in (("available_modes", 435), ("component_metadata", 397)):
        ack = command(s, 512, msgid)
        s.observe(f"{name}.ack", n.ack(ack))
    param_list(s, "params")
    for plan, mission_type in (("mission", 0), ("fence", 1), ("rally", 2)):
        reply, _ = s.request(
            s.conn.mav.mission_request_list_encode(1, 1, mission_type),
            ["MISSION_COUNT", "MISSION_ACK"],
            3.0,
        )
        s.observe(
            f"{plan}.list",
            n.count(reply)
            if reply is not None and reply.get_type() == "MISSION_COUNT"
            else n.mission_ack(reply),
        )
        if reply is not None and reply.get_type() == "MISSION_COUNT":
            for seq in range(reply.count):
                s.request(
                    s.conn.mav.mission_request_int_encode(1, 1, seq, mission_type),
                    ITEMS,
                    2.0,
                    seq_or_ack(seq),
                )
            s.send(s.conn.mav.mission_ack_encode(1, 1, 0, mission_type))


# -- modes, arming, a mission ------------------------------------------------------------


def session_modes(s: Station) -> None:
    """DO_SET_MODE to every mode number, disarmed: the ACK and the next heartbeat's mode."""
    reset(s)
    with quiet(s):
        wait_ready(s)
        wait_armable(s)
    for mode in MODE_NUMBERS:
        ack = set_mode(s, mode)
        hb = s.recv(["HEARTBEAT"], 1.5, field_is("custom_mode", mode))
        s.observe(f"mode{mode}.ack", n.ack(ack))
        s.observe(f"mode{mode}.heartbeat", "shows it" if hb is not None else "not shown")
        with quiet(s):
            set_mode(s, MANUAL)
            wait_mode(s, MANUAL)
    # The legacy SET_MODE message: no ACK, the heartbeat shows it.
    s.drain()
    s.send(s.conn.mav.set_mode_encode(1, 1, HOLD))
    hb = wait_mode(s, HOLD, 2.0)
    s.observe("set_mode_message.heartbeat", "shows it" if hb is not None else "not shown")
    reset(s)


def session_mission_flight(s: Station) -> None:
    """Arm, AUTO, a two-waypoint mission flown to its end, and what is seen meanwhile."""
    reset(s)
    with quiet(s):
        wait_ready(s)
        wait_armable(s)
        upload(s, "setup", mission_items(), 0, True)
        s.observations.clear()
    s.drain()
    mark = len(s.transcript)  # every STATUSTEXT from the arm command on
    ack = command(s, 400, 1)
    s.observe("arm.ack", n.ack(ack))
    hb = s.recv(["HEARTBEAT"], 1.5, lambda m: bool(m.base_mode & 128))
    s.observe("arm.heartbeat", "armed" if hb is not None else "not shown")
    s.drain()
    s.send(s.conn.mav.command_long_encode(1, 1, 176, 0, 1, AUTO, 0, 0, 0, 0, 0))
    texts: list[str] = []
    reached: list[int] = []
    states: list[str] = []
    modes: list[int] = []
    ack_seen = False
    finished_at = None
    start = s.now()
    while s.now() - start < 180.0:
        m = s.recv(None, 1.0)  # type: ignore[arg-type]
        if m is None:
            continue
        kind = m.get_type()
        if kind == "COMMAND_ACK" and m.command == 176 and not ack_seen:
            s.observe("auto.ack", n.ack(m))
            ack_seen = True
        elif kind == "MISSION_ITEM_REACHED":
            if not reached or reached[-1] != m.seq:
                reached.append(m.seq)
        elif kind == "MISSION_CURRENT" and AUTO in modes:  # once AUTO shows (not before)
            state = f"{m.seq}:{m.mission_state}"
            # A NOT_STARTED (2) that comes just after the heartbeat showing AUTO was sent
            # before the switch or after it as the two streams happen to fall: not kept.
            if not states and m.mission_state == 2:
                continue
            if not states or states[-1] != state:
                states.append(state)
        elif kind == "HEARTBEAT" and (not modes or modes[-1] != m.custom_mode):
            modes.append(m.custom_mode)
        if finished_at is None and reached and reached[-1] == 2:
            finished_at = s.now()
        if finished_at is not None and s.now() - finished_at > 4.0:
            break
    if not ack_seen:
        s.observe("auto.ack", n.NONE)
    s.observe("mission.reached", ",".join(map(str, reached)) or "none")
    s.observe("mission.current_states", " ".join(states))
    s.observe("mission.modes", ",".join(map(str, modes)))
    for entry in s.transcript[mark:]:
        if entry["dir"] == "in" and entry["msg"] == "STATUSTEXT" and entry["src"] == [1, 1]:
            t = n.text(SimpleNamespace(severity=entry["severity"], text=entry["text"]))
            if t not in texts:
                texts.append(t)
    s.observe("mission.texts", " | ".join(texts))
    ack = command(s, 400, 0)
    s.observe("disarm.ack", n.ack(ack))
    reset(s)


# -- guided setpoints --------------------------------------------------------------------


def position(s: Station) -> Any:
    """The next GLOBAL_POSITION_INT; asked for once more if the stream is late (a loaded
    machine can stall a peer's stream past its interval)."""
    found = s.recv(["GLOBAL_POSITION_INT"], 2.0)
    if found is None:
        command(s, 512, 33)  # MAV_CMD_REQUEST_MESSAGE
        found = s.recv(["GLOBAL_POSITION_INT"], 5.0)
    return found


def moved_m(a: Any, b: Any) -> float:
    dn = (b.lat - a.lat) * 1e-7 / DEG_PER_M_LAT
    de = (b.lon - a.lon) * 1e-7 / DEG_PER_M_LON
    return math.hypot(dn, de)


def turned_deg(a: Any, b: Any) -> float:
    return float(((b.hdg - a.hdg) / 100.0 + 180.0) % 360.0 - 180.0)


def response(s: Station, send: Callable[[], None], seconds: float = 8.0) -> str:
    """Stream a setpoint at 4 Hz for ``seconds``: did the rover move, turn, leave GUIDED?

    Eight seconds, since a skid-steering ArduPilot pivots towards a target before it drives.
    """
    before = position(s)
    start = s.now()
    left_guided = False
    while s.now() - start < seconds:
        send()
        hb = s.recv(["HEARTBEAT"], 0.25)
        if hb is not None and hb.custom_mode != GUIDED:
            left_guided = True
    after = position(s)
    if before is None or after is None:
        return "no position"
    moved = moved_m(before, after) > 1.0
    turned = abs(turned_deg(before, after)) > 20.0
    parts = ["moves" if moved else "stays", "turns" if turned else "keeps heading"]
    if left_guided:
        parts.append("left GUIDED")
    return ", ".join(parts)


def hold_still(s: Station) -> None:
    with quiet(s):
        set_mode(s, HOLD)
        wait_mode(s, HOLD)
        s.wait(2.0)
        set_mode(s, GUIDED)
        wait_mode(s, GUIDED)


def session_guided(s: Station) -> None:
    """GUIDED, armed: every kind of setpoint, and whether the rover obeys."""
    reset(s)
    with quiet(s):
        wait_ready(s)
        wait_armable(s)
        set_mode(s, GUIDED)
        wait_mode(s, GUIDED)
    s.observe("arm.ack", n.ack(command(s, 400, 1)))
    mav = s.conn.mav
    here = position(s)
    if here is None:
        raise SessionError("no position")

    def boot_ms() -> int:
        return int(s.now() * 1000)

    ned_pos, ned_vel, yaw_only = TYPE_MASK_POSITION, TYPE_MASK_VELOCITY, TYPE_MASK_YAW
    cases: list[tuple[str, Callable[[], None]]] = [
        ("local_position", lambda: s.send(mav.set_position_target_local_ned_encode(
            boot_ms(), 1, 1, 1, ned_pos, 10, 5, 0, 0, 0, 0, 0, 0, 0, 0, 0))),
        ("local_velocity", lambda: s.send(mav.set_position_target_local_ned_encode(
            boot_ms(), 1, 1, 1, ned_vel, 0, 0, 0, 1.5, 0, 0, 0, 0, 0, 0, 0))),
        ("local_yaw", lambda: s.send(mav.set_position_target_local_ned_encode(
            boot_ms(), 1, 1, 1, yaw_only, 0, 0, 0, 0, 0, 0, 0, 0, 0, math.pi, 0))),
        ("global_position", lambda: s.send(mav.set_position_target_global_int_encode(
            boot_ms(), 1, 1, 6, ned_pos, round(offset(-15, 10)[0] * 1e7),
            round(offset(-15, 10)[1] * 1e7), 0, 0, 0, 0, 0, 0, 0, 0, 0))),
        ("global_velocity", lambda: s.send(mav.set_position_target_global_int_encode(
            boot_ms(), 1, 1, 6, ned_vel, 0, 0, 0, -1.5, 0, 0, 0, 0, 0, 0, 0))),
        ("attitude_target", lambda: s.send(mav.set_attitude_target_encode(
            boot_ms(), 1, 1, 0b0000_0111, _yaw_quaternion(math.pi / 2), 0, 0, 0, 0.3))),
    ]  # fmt: skip
    for name, send in cases:
        hold_still(s)
        s.observe(f"{name}", response(s, send))
    hold_still(s)
    lat, lon = offset(10.0, -10.0)
    ack = command_int(s, 192, 6, (-1, 1, 0, 0), round(lat * 1e7), round(lon * 1e7), 0)
    s.observe("reposition.ack", n.ack(ack))
    s.observe("reposition", response(s, lambda: None))
    s.observe("disarm.ack", n.ack(command(s, 400, 0, FORCE)))
    reset(s)


def _yaw_quaternion(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


# -- parameters ----------------------------------------------------------------------------


def session_params(s: Station) -> None:
    """Parameters by name and by index, PARAM_SET and its echo, unknown names."""
    mav = s.conn.mav

    def read(name: str, index: int = -1) -> Any:
        reply, _ = s.request(
            mav.param_request_read_encode(1, 1, name.encode(), index),
            ["PARAM_VALUE"],
            2.0,
            (lambda m: m.param_id == name) if index < 0 else (lambda m: m.param_index == index),
        )
        return reply

    for name in ("WP_RADIUS", "CRUISE_SPEED", "FS_ACTION", "MAV_SYSID", "FRAME_CLASS"):
        # The value is the parameter-metadata test's business (defaults differ by design).
        reply = read(name)
        s.observe(f"read.{name}", n.param(reply, value=False))
        if reply is not None:
            s.observe(f"read.{name}.index", n.param_index(reply))
    first = read("", 0)
    s.observe("read.index0", "index 0" if first is not None and first.param_index == 0 else n.NONE)
    if first is not None:
        again = read(first.param_id)
        s.observe("read.index0_by_name", "answered" if again is not None else n.NONE)
        if again is not None:
            s.observe("read.index0_by_name.index", n.param_index(again))
    s.observe("read.unknown", n.param(read("NO_SUCH_PARAM")))

    def set_(name: str, value: float, kind: int) -> Any:
        reply, latency = s.request(
            mav.param_set_encode(1, 1, name.encode(), value, kind),
            ["PARAM_VALUE"],
            2.0,
            lambda m: m.param_id == name,
        )
        return reply, latency

    real32, int8 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT8
    for step, name, value, kind in (
        ("set.real", "WP_RADIUS", 3.5, real32),
        ("set.real_same", "WP_RADIUS", 3.5, real32),
        ("set.real_back", "WP_RADIUS", 2.0, real32),
        ("set.int", "FS_ACTION", 1, int8),
        ("set.int_back", "FS_ACTION", 2, int8),
        ("set.unknown", "NO_SUCH_PARAM", 1, real32),
    ):
        reply, latency = set_(name, value, kind)
        s.observe(step, n.param(reply))
        if reply is not None:
            s.observe(f"{step}.index", n.param_index(reply))
            s.observe(f"{step}.timing", n.latency(latency))


# -- commands ----------------------------------------------------------------------------

#: The commands docs/mavlink.md lists as answered, with the parameters a station sends.
COMMANDS: tuple[tuple[str, int, tuple[float, ...]], ...] = (
    ("disarm_when_disarmed", 400, (0,)),
    ("arm_force_disarm", 400, (0, FORCE)),
    ("do_set_mode_hold", 176, (1, HOLD)),
    ("do_set_mode_manual", 176, (1, MANUAL)),
    ("mission_start", 300, (0, 0)),
    ("return_to_launch", 20, ()),
    ("do_change_speed", 178, (1, 1.5, -1)),
    ("do_set_home_current", 179, (1,)),
    ("do_set_home_location", 179, (0, 0, 0, 0, HOME_LAT, HOME_LON, HOME_ALT)),
    ("do_set_mission_current", 224, (1,)),
    ("request_message_autopilot_version", 512, (148,)),
    ("request_message_home_position", 512, (242,)),
    ("request_message_unknown", 512, (60000,)),
    ("request_autopilot_capabilities", 520, (1,)),
    ("get_home_position", 410, ()),
    ("set_message_interval", 511, (30, 200000)),
    ("set_message_interval_default", 511, (30, 0)),
    ("get_message_interval", 510, (30,)),
    ("request_protocol_version", 519, (1,)),
    ("preflight_storage_read", 245, (0,)),
    ("reboot_do_nothing", 246, (0,)),
    ("unknown_command", 31337, ()),
)


def session_commands(s: Station) -> None:
    """Every command the vehicle lists, disarmed in MANUAL: each ACK's result."""
    reset(s)
    with quiet(s):
        wait_ready(s)
        wait_armable(s)
        upload(s, "setup", mission_items(), 0, True)
        s.observations.clear()
    for name, cmd, params in COMMANDS:
        ack = command(s, cmd, *params)
        s.observe(name, n.ack(ack))
        if ack is not None:
            s.observe(f"{name}.timing", n.latency(s.last_latency_s))
        with quiet(s):
            set_mode(s, MANUAL)
    lat, lon = offset(5.0, 5.0)
    s.observe(
        "do_reposition_int_disarmed",
        n.ack(command_int(s, 192, 6, (-1, 1, 0, 0), round(lat * 1e7), round(lon * 1e7), 0)),
    )
    s.observe(
        "do_set_home_int",
        n.ack(
            command_int(
                s, 179, 0, (0, 0, 0, 0), round(HOME_LAT * 1e7), round(HOME_LON * 1e7), HOME_ALT
            )
        ),
    )
    reset(s)


# -- streams -----------------------------------------------------------------------------

STREAM_WINDOW_S = 6.0
#: Simulated seconds waited after connecting before the default rates are measured.
STREAM_SETTLE_S = 10.0


def rates(s: Station, step: str, types: list[str] | None = None) -> None:
    """Each message type's rate over the next window, from the intervals between copies
    (so where the window falls does not move a 1 Hz stream to "~0.5 Hz")."""
    mark = len(s.transcript)
    s.collect(STREAM_WINDOW_S, types)
    times: dict[str, list[float]] = {}
    for entry in s.transcript[mark:]:
        if entry["dir"] == "in" and entry["src"] == [1, 1]:
            times.setdefault(entry["msg"], []).append(entry["t"])
    shown = sorted(types) if types is not None else sorted(times)
    for kind in shown:
        if kind in ("STATUSTEXT", "COMMAND_ACK", "PARAM_VALUE", "TIMESYNC"):
            continue
        stamps = times.get(kind, [])
        s.observe(f"{step}.{kind}", n.interval_rate_class(stamps, STREAM_WINDOW_S))


def session_streams(s: Station) -> None:
    """Stream rates by default, after REQUEST_DATA_STREAM, after SET_MESSAGE_INTERVAL."""
    # Past the peer's first seconds: a peer started beside another, sped up, may still
    # be catching up on the time its start took, and a burst of its streams would read
    # as a faster rate on the station's clock (simulated time from the wall between the
    # peer's time stamps).
    s.wait(STREAM_SETTLE_S)
    rates(s, "default")
    s.send(s.conn.mav.request_data_stream_encode(1, 1, 0, 4, 1))  # all streams at 4 Hz
    s.wait(2.0)
    rates(s, "all_4hz")
    s.send(s.conn.mav.request_data_stream_encode(1, 1, 10, 10, 1))  # EXTRA1 (ATTITUDE) 10 Hz
    s.wait(2.0)
    rates(s, "extra1_10hz", ["ATTITUDE"])
    ack = command(s, 511, 33, 500000)  # GLOBAL_POSITION_INT at 2 Hz
    s.observe("interval.ack", n.ack(ack))
    s.wait(2.0)
    rates(s, "interval_2hz", ["GLOBAL_POSITION_INT"])
    s.observe("interval_off.ack", n.ack(command(s, 511, 33, -1)))
    s.wait(2.0)
    rates(s, "interval_off", ["GLOBAL_POSITION_INT"])
    s.observe("interval_default.ack", n.ack(command(s, 511, 33, 0)))
    s.wait(2.0)
    rates(s, "interval_default", ["GLOBAL_POSITION_INT"])
    with quiet(s):
        streams_for_scripts(s)


def streams_for_scripts(s: Station) -> None:
    """What the later sessions read, at rates both peers can give (ArduPilot's SERIAL0
    streams at 1 Hz unless asked): position and heartbeat-independent status at 4 Hz."""
    for msgid in (33, 1, 42):  # GLOBAL_POSITION_INT, SYS_STATUS, MISSION_CURRENT
        command(s, 511, msgid, 250000)


# -- logs, FTP, TIMESYNC, MAVLink 1 ------------------------------------------------------


def session_logs(s: Station) -> None:
    """LOG_REQUEST_LIST, LOG_REQUEST_DATA of the newest log, LOG_REQUEST_END."""
    mav = s.conn.mav
    entries = s.replies(mav.log_request_list_encode(1, 1, 0, 0xFFFF), ["LOG_ENTRY"], 5.0)
    s.observe("list", "LOG_ENTRY" if entries else n.NONE)
    if not entries:
        return
    ids = sorted({e.id for e in entries})
    total = entries[0].num_logs
    s.observe(
        "list.consistent", str(len(ids) == total and all(e.num_logs == total for e in entries))
    )
    newest = max(entries, key=lambda e: e.id)
    s.observe("list.newest_has_size", str(newest.size > 0))
    data, _ = s.request(mav.log_request_data_encode(1, 1, newest.id, 0, 90), ["LOG_DATA"], 3.0)
    if data is None:
        s.observe("data", n.NONE)
    else:
        s.observe(
            "data", f"LOG_DATA ofs={data.ofs} count={data.count} id_matches={data.id == newest.id}"
        )
    s.send(mav.log_request_end_encode(1, 1))
    s.wait(1.0)


FTP_NAMES = {0: "None", 128: "ACK", 129: "NAK"}
FTP_ERRORS = {
    0: "None", 1: "Fail", 2: "FailErrno", 3: "InvalidDataSize", 4: "InvalidSession",
    5: "NoSessionsAvailable", 6: "EOF", 7: "UnknownCommand", 8: "FileExists",
    9: "FileProtected", 10: "FileNotFound",
}  # fmt: skip


def ftp(
    s: Station,
    seq: int,
    opcode: int,
    session: int,
    offset_: int,
    data: bytes,
    size: int | None = None,
) -> Any:
    header = struct.pack(
        "<HBBBBBxI", seq, session, opcode, len(data) if size is None else size, 0, 0, offset_
    )
    payload = (header + data).ljust(251, b"\0")
    reply, _ = s.request(
        s.conn.mav.file_transfer_protocol_encode(0, 1, 1, list(payload)),
        ["FILE_TRANSFER_PROTOCOL"],
        3.0,
    )
    return reply


def ftp_reply(reply: Any) -> tuple[str, bytes, int]:
    if reply is None:
        return n.NONE, b"", 0
    payload = bytes(reply.payload)
    _seq, _session, opcode, size, _req, _burst, offset_ = struct.unpack("<HBBBBBxI", payload[:12])
    data = payload[12 : 12 + size]
    name = FTP_NAMES.get(opcode, str(opcode))
    if opcode == 129 and data:
        name += f" {FTP_ERRORS.get(data[0], str(data[0]))}"
    return name, data, offset_


def session_ftp(s: Station) -> None:
    """MAVLink FTP: reset, list a directory, read @PARAM/param.pck's first block."""
    s.observe("reset", ftp_reply(ftp(s, 1, 2, 0, 0, b""))[0])
    s.observe("list_root", ftp_reply(ftp(s, 2, 3, 0, 0, b"/\0"))[0])
    s.observe("list_param", ftp_reply(ftp(s, 3, 3, 0, 0, b"@PARAM\0"))[0])
    name = ftp_reply(ftp(s, 4, 4, 0, 0, b"@PARAM/param.pck\0"))[0]
    s.observe("open_param_pck", name)
    if name == "ACK":
        session = 0
        read_name, block, _ = ftp_reply(ftp(s, 5, 5, session, 0, b"", size=239))
        magic = struct.unpack("<H", block[:2])[0] if len(block) >= 2 else None
        s.observe("read_param_pck", f"{read_name} magic={'0x671b' if magic == 0x671B else magic}")
        s.observe("terminate", ftp_reply(ftp(s, 6, 1, session, 0, b""))[0])
    s.observe("unknown_opcode", ftp_reply(ftp(s, 7, 99, 0, 0, b""))[0])


def session_timesync(s: Station) -> None:
    """TIMESYNC: the reply to a request, and whether the vehicle starts its own."""
    ts1 = 1_234_567_890_123
    reply, latency = s.request(
        s.conn.mav.timesync_encode(0, ts1), ["TIMESYNC"], 2.0, lambda m: m.ts1 == ts1
    )
    if reply is None:
        s.observe("reply", n.NONE)
    else:
        s.observe("reply", f"ts1 echoed, tc1 set={reply.tc1 != 0}")
        s.observe("reply.timing", n.latency(latency))
    own = s.collect(12.0, ["TIMESYNC"])
    requests = [m for m in own if m.tc1 == 0]
    s.observe("vehicle_requests", "sends its own" if requests else "none in 12 s")


def session_mavlink1(s: Station) -> None:
    """A station that sends only MAVLink 1 frames: what comes back, and in which version."""
    s.mavlink1 = True
    s.wait(3.0)  # our heartbeats, MAVLink 1 only, meanwhile
    heartbeat = s.recv(["HEARTBEAT"], 2.0)
    s.observe("heartbeat_version", _versioned(heartbeat, "HEARTBEAT"))
    reply, _ = s.request(
        s.conn.mav.param_request_read_encode(1, 1, b"WP_RADIUS", -1),
        ["PARAM_VALUE"],
        2.0,
        lambda m: m.param_id == "WP_RADIUS",
    )
    s.observe("param_read", _versioned(reply, n.param(reply)))
    if reply is not None:
        s.observe("param_read.index", n.param_index(reply))
    ack = command(s, 512, 148)
    s.observe("command_ack", _versioned(ack, n.ack(ack)))
    reply, _ = s.request(
        s.conn.mav.mission_request_list_encode(1, 1, 0), ["MISSION_COUNT", "MISSION_ACK"], 2.0
    )
    s.observe("mission_list", _versioned(reply, reply.get_type() if reply is not None else n.NONE))
    reply, _ = s.request(
        s.conn.mav.mission_request_list_encode(1, 1, 1), ["MISSION_COUNT", "MISSION_ACK"], 2.0
    )
    s.observe(
        "fence_list",
        _versioned(
            reply,
            n.count(reply)
            if reply is not None and reply.get_type() == "MISSION_COUNT"
            else n.mission_ack(reply),
        ),
    )


def _versioned(message: Any, described: str) -> str:
    if message is None:
        return described
    buf = message.get_msgbuf()
    return f"{described} (v{2 if buf and buf[0] == 0xFD else 1})"


#: Every session run on a Station of its own, in this order.
SESSIONS: dict[str, Callable[[Station], None]] = {
    "streams": session_streams,  # first: the defaults before any station asks for more
    "qgc_connect": session_qgc_connect,
    "params": session_params,
    "mission_protocol": session_mission_protocol,
    "modes": session_modes,
    "mission_flight": session_mission_flight,
    "guided": session_guided,
    "commands": session_commands,
    "timesync": session_timesync,
    "mavlink1": session_mavlink1,
    "ftp": session_ftp,
    "logs": session_logs,
}
