"""The telemetry scheduler (sans-IO): which message goes to which ground-station link, when.

:class:`TelemetryService` keeps every link's streams and their rates (ArduPilot Rover's
default stream rates, its REQUEST_DATA_STREAM groups, SET_MESSAGE_INTERVAL), answers
REQUEST_MESSAGE and TIMESYNC, and builds each due message once per snapshot with the
encoders of :mod:`mavlink_bridge.services.telemetry_messages`. It never changes vehicle state,
reads no clock and does no I/O: docs/architecture.md, Telemetry.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from autopilot.geodesy import GeoPoint
from autopilot.mavlink_enums import MavResult, MavSeverity
from mavlink_bridge.services.service import Outgoing, addressed_to_us
from mavlink_bridge.services.statustext import StatusTextSender
from mavlink_bridge.services.telemetry_messages import (
    ENCODERS,
    Identity,
    as_tuple,
    autopilot_version_for,
    system_time_for,
)
from mavlink_bridge.services.telemetry_snapshot import TelemetrySnapshot
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    Ahrs,
    Ahrs2,
    Attitude,
    AutopilotVersion,
    BatteryStatus,
    DistanceSensor,
    EkfStatusReport,
    ExtendedSysState,
    GlobalPositionInt,
    GpsRawInt,
    Heartbeat,
    HomePosition,
    LocalPositionNed,
    Meminfo,
    Message,
    MissionCurrent,
    NavControllerOutput,
    ObstacleDistance,
    ParamRequestList,
    PositionTargetGlobalInt,
    PowerStatus,
    RawImu,
    RcChannels,
    RcChannelsScaled,
    RequestDataStream,
    ServoOutputRaw,
    SimState,
    Simstate,
    SysStatus,
    SystemTime,
    Timesync,
    VfrHud,
    Vibration,
)

__all__ = [
    "DEFAULT_RATES_HZ",
    "HEARTBEAT_INTERVAL_US",
    "MAX_RATE_HZ",
    "STREAM_GROUPS",
    "STREAM_RATE_HZ",
    "TIMESYNC_PERIOD_S",
    "TelemetryService",
    "TelemetryStats",
]

HEARTBEAT_INTERVAL_US = 1_000_000
"""The heartbeat service's period, as GET_MESSAGE_INTERVAL reports it."""

MAX_RATE_HZ = 50.0
"""No stream goes faster, whatever a ground station asks."""

_RAW_SENSORS = (RawImu.MSG_ID,)
_EXTENDED_STATUS = (
    SysStatus.MSG_ID,
    PowerStatus.MSG_ID,
    Meminfo.MSG_ID,
    MissionCurrent.MSG_ID,
    GpsRawInt.MSG_ID,
    NavControllerOutput.MSG_ID,
    PositionTargetGlobalInt.MSG_ID,
)
_POSITION = (GlobalPositionInt.MSG_ID, LocalPositionNed.MSG_ID)
_RAW_CONTROLLER = (RcChannelsScaled.MSG_ID,)
_RC_CHANNELS = (ServoOutputRaw.MSG_ID, RcChannels.MSG_ID)
_EXTRA1 = (Attitude.MSG_ID, Simstate.MSG_ID, Ahrs2.MSG_ID)
_EXTRA2 = (VfrHud.MSG_ID,)
_EXTRA3 = (
    Ahrs.MSG_ID,
    DistanceSensor.MSG_ID,
    SystemTime.MSG_ID,
    BatteryStatus.MSG_ID,
    EkfStatusReport.MSG_ID,
    Vibration.MSG_ID,
    ObstacleDistance.MSG_ID,
)
#: Streamable, but off until asked for (SET_MESSAGE_INTERVAL), as in ArduPilot.
_ON_REQUEST = (ExtendedSysState.MSG_ID, SimState.MSG_ID)

STREAM_RATE_HZ = 1.0
"""ArduPilot 4.7's default for every stream group of every port (its MAVn_RAW_SENS,
MAVn_EXT_STAT, MAVn_RC_CHAN, MAVn_RAW_CTRL, MAVn_POSITION, MAVn_EXTRA1..3: 1 Hz)."""

DEFAULT_RATES_HZ: dict[int, float] = {
    **{
        msg_id: STREAM_RATE_HZ
        for msg_id in _RAW_SENSORS
        + _EXTENDED_STATUS
        + _POSITION
        + _RAW_CONTROLLER
        + _RC_CHANNELS
        + _EXTRA1
        + _EXTRA2
        + _EXTRA3
    },
    # In no group, as in ArduPilot, which sends it only when home is set or moves; here
    # also at 1 Hz: MAVSDK's home subscription takes only a HOME_POSITION that arrives.
    HomePosition.MSG_ID: STREAM_RATE_HZ,
    **{msg_id: 0.0 for msg_id in _ON_REQUEST},
}
"""Every streamed message and its default rate on a new link (0: off until asked for),
in sending order: ArduPilot Rover's stream groups in its order, each at 1 Hz."""

STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    0: _RAW_SENSORS
    + _EXTENDED_STATUS
    + _POSITION
    + _RAW_CONTROLLER
    + _RC_CHANNELS
    + _EXTRA1
    + _EXTRA2
    + _EXTRA3,  # MAV_DATA_STREAM_ALL
    1: _RAW_SENSORS,
    2: _EXTENDED_STATUS,
    3: _RC_CHANNELS,
    4: _RAW_CONTROLLER,
    6: _POSITION,
    10: _EXTRA1,
    11: _EXTRA2,
    12: _EXTRA3,
}
"""REQUEST_DATA_STREAM stream id to the messages it sets: ArduPilot Rover's STREAM_*
lists (``Rover/GCS_Mavlink.cpp``) for the messages this vehicle has."""

TIMESYNC_PERIOD_S = 10.0
"""How often each link gets our own TIMESYNC request (ArduPilot's 10 s), the first one
this long after the link starts."""

_SLACK_S = 1e-9
"""A grid point counts as reached this early, so float rounding of ``start + n * period``
never pushes a message that is due exactly now to the caller's next step."""

_INT64_MAX = 0x7FFF_FFFF_FFFF_FFFF
_TIMESYNC_ID = Timesync.MSG_ID


@dataclass(frozen=True, slots=True, kw_only=True)
class TelemetryStats:
    """Counters since the service was made (a snapshot).

    ``sent``: streamed messages returned (one per link). ``requested``: request_message
    calls accepted. ``broadcasts``: send_now and home-change copies returned.
    ``data_stream_requests``: REQUEST_DATA_STREAMs applied. ``refused``: intervals,
    requests and send_now calls refused (unknown message, nonsense interval, nothing to
    send), and REQUEST_DATA_STREAMs with an unknown stream id or start_stop.
    ``not_for_us``: REQUEST_DATA_STREAMs addressed to another system or component.
    """

    sent: int
    requested: int
    broadcasts: int
    data_stream_requests: int
    refused: int
    not_for_us: int


@dataclass(slots=True)
class _Stream:
    """One message on one link: the grid ``start_s + n * period_s`` (period None: off)."""

    period_s: float | None
    start_s: float
    n: int
    due_s: float


def _new_stream(period_s: float | None, now: float) -> _Stream:
    return _Stream(
        period_s=period_s, start_s=now, n=0, due_s=now if period_s is not None else math.inf
    )


class TelemetryService:
    """Streams :class:`TelemetrySnapshot`s to ground-station links (docs/architecture.md).

    ``now`` is the time of construction: requests made before any other call with a
    time (:meth:`set_message_interval` on a new link) start from it.
    """

    #: The messages :meth:`receive` acts on (a runner may pass only these).
    HANDLES: ClassVar[tuple[type[Message], ...]] = (RequestDataStream, Timesync, ParamRequestList)

    def __init__(
        self, identity: Identity, now: float, *, system_id: int = 1, component_id: int = 1
    ) -> None:
        if not 1 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError(f"bad ids {system_id}/{component_id}")
        self._system_id = system_id
        self._component_id = component_id
        self._autopilot_version = autopilot_version_for(identity)
        self._banner = identity.banner
        self._texts = StatusTextSender()
        self._now_s = now
        self._snapshot: TelemetrySnapshot | None = None
        #: The vehicle's time (s) as a wall-clock stamp (us since 1970), when the shell
        #: running it knows one: SYSTEM_TIME's time_unix_usec, as ArduPilot's SITL
        #: fills it from its simulated clock (None: 0, the core has no wall clock).
        self.unix_time_us: Callable[[float], int] | None = None
        #: How to build this cycle's snapshot, until something needs it (None: built).
        self._pending: Callable[[], TelemetrySnapshot] | None = None
        self._built: dict[int, tuple[Message, ...]] = {}
        self._home: GeoPoint | None = None
        self._links: dict[str, dict[int, _Stream]] = {}
        #: The rate REQUEST_DATA_STREAM last gave a message's group on a link: what
        #: SET_MESSAGE_INTERVAL's "default" (0) goes back to there, as in ArduPilot.
        self._group_hz: dict[tuple[str, int], float] = {}
        self._requests: list[Outgoing] = []
        self._broadcast: dict[int, None] = {}  # an ordered set of message ids
        self._next_due_s = math.inf
        self._sent = 0
        self._requested = 0
        self._broadcasts = 0
        self._data_stream_requests = 0
        self._refused = 0
        self._not_for_us = 0

    @property
    def stats(self) -> TelemetryStats:
        return TelemetryStats(
            sent=self._sent,
            requested=self._requested,
            broadcasts=self._broadcasts,
            data_stream_requests=self._data_stream_requests,
            refused=self._refused,
            not_for_us=self._not_for_us,
        )

    @property
    def links(self) -> tuple[str, ...]:
        return tuple(self._links)

    # -- Links ------------------------------------------------------------------------

    def add_link(self, link: str, now: float) -> None:
        """Stream to ``link`` at the default rates, from ``now``; a known link is kept."""
        self._now_s = now
        if link in self._links:
            return
        streams = {
            msg_id: _new_stream(1.0 / rate_hz if rate_hz > 0 else None, now)
            for msg_id, rate_hz in DEFAULT_RATES_HZ.items()
        }
        streams[_TIMESYNC_ID] = _Stream(
            period_s=TIMESYNC_PERIOD_S, start_s=now, n=1, due_s=now + TIMESYNC_PERIOD_S
        )
        self._links[link] = streams
        self._next_due_s = min(self._next_due_s, now)

    def remove_link(self, link: str) -> None:
        """Stop everything for ``link``, requested copies included."""
        if self._links.pop(link, None) is None:
            return
        self._group_hz = {key: hz for key, hz in self._group_hz.items() if key[0] != link}
        self._requests = [o for o in self._requests if o.to != link]
        self._refresh_deadline()

    # -- State in ---------------------------------------------------------------------

    def update(self, snapshot: TelemetrySnapshot, now: float) -> None:
        """The vehicle's state this cycle; a new or moved home is broadcast at once."""
        self._pending = None
        self._snapshot = snapshot
        self._new_cycle(snapshot.home, now)

    def update_lazily(
        self, build: Callable[[], TelemetrySnapshot], home: GeoPoint | None, now: float
    ) -> None:
        """As :meth:`update`, the snapshot made by ``build`` only if a message needs it.

        ``home`` is the snapshot's ``home`` (so a moved home is broadcast at once
        without building the rest). ``build`` is called at most once, before the next
        update; call :meth:`capture` before the state it reads changes.
        """
        self._pending = build
        self._new_cycle(home, now)

    def capture(self) -> None:
        """Build the pending snapshot now: what it says must be this cycle's state."""
        build = self._pending
        if build is not None:
            self._pending = None
            self._snapshot = build()

    def amend(self, change: Callable[[TelemetrySnapshot], TelemetrySnapshot]) -> None:
        """This cycle's snapshot with ``change`` made to it: what a command changed that a
        message sent now must say (the mission's current item after a set-current, as
        ArduPilot's MISSION_CURRENT says the new one)."""
        self.capture()
        if self._snapshot is not None:
            self._snapshot = change(self._snapshot)
            self._built.clear()

    def _new_cycle(self, home: GeoPoint | None, now: float) -> None:
        self._now_s = now
        if self._built:
            self._built.clear()
        if home is not self._home:  # the same record every cycle until home moves
            if home is not None and home != self._home:
                self._broadcast[HomePosition.MSG_ID] = None
            self._home = home

    # -- Rates and requests (the command service's 511, 512, 410, 520) -----------------

    def set_message_interval(
        self, message_id: int, interval_us: float, link: str, *, now: float | None = None
    ) -> int:
        """SET_MESSAGE_INTERVAL for ``link`` only; returns the MAV_RESULT to ACK.

        -1 stops the message, 0 restores its default, > 0 is the interval in
        microseconds (no faster than MAX_RATE_HZ). 3 UNSUPPORTED for a message we do not
        stream (AUTOPILOT_VERSION included: only on request), 2 DENIED for NaN, infinity
        or a negative interval other than -1. An unknown link is added first.
        """
        default_hz = DEFAULT_RATES_HZ.get(message_id)
        if default_hz is None:
            self._refused += 1
            return MavResult.UNSUPPORTED
        if interval_us == -1:
            period_s: float | None = None
        elif interval_us == 0:
            rate_hz = self._group_hz.get((link, message_id), default_hz)
            period_s = 1.0 / rate_hz if rate_hz > 0 else None
        elif interval_us > 0 and math.isfinite(interval_us):
            period_s = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
        else:
            self._refused += 1
            return MavResult.DENIED
        self._set_period(link, message_id, period_s, self._now_s if now is None else now)
        return MavResult.ACCEPTED

    def interval_us(self, message_id: int, link: str) -> int:
        """MESSAGE_INTERVAL's value for ``link``: -1 off, 0 not streamed, else µs."""
        stream = self._links.get(link, {}).get(message_id)
        if stream is None:
            return 0
        if stream.period_s is None:
            return -1
        return round(stream.period_s * 1e6)

    def message_interval(self, message_id: int, link: str) -> int | None:
        """GET_MESSAGE_INTERVAL's answer for ``link``, as ArduPilot gives it.

        The interval in microseconds of a message streamed there (a link not yet heard
        has the defaults; HEARTBEAT is 1 s), -1 for a message we send but not streamed
        there now (off, or sent only on request or on change), None for one we never
        send (the command is then FAILED, with interval 0).
        """
        if message_id == Heartbeat.MSG_ID:
            return HEARTBEAT_INTERVAL_US
        if message_id == _TIMESYNC_ID:
            return None  # a protocol of its own, not a stream (ArduPilot: FAILED)
        streams = self._links.get(link)
        stream = streams.get(message_id) if streams is not None else None
        if stream is not None:
            return -1 if stream.period_s is None else round(stream.period_s * 1e6)
        default_hz = DEFAULT_RATES_HZ.get(message_id) if streams is None else None
        if default_hz:
            return round(1e6 / default_hz)
        if message_id == AutopilotVersion.MSG_ID or message_id in ENCODERS:
            return -1
        return None

    def request_message(self, message_id: int, link: str) -> int:
        """REQUEST_MESSAGE: queue one copy for ``link``; returns the MAV_RESULT to ACK.

        0 and the message goes out with the next ``messages_to_send``; 4 FAILED for a
        message we do not send (as ArduPilot, for an id it has no sender of) and when
        it cannot be built now (HOME_POSITION before a home, GLOBAL_POSITION_INT without
        a position, anything before the first snapshot but AUTOPILOT_VERSION). An
        unknown link is added first.
        """
        if message_id == AutopilotVersion.MSG_ID:
            messages: tuple[Message, ...] = (self._autopilot_version,)
        elif message_id in ENCODERS:
            messages = self._build(message_id)
        else:
            self._refused += 1
            return MavResult.FAILED
        if not messages:
            self._refused += 1
            return MavResult.FAILED
        self.add_link(link, self._now_s)
        self._requests.extend(Outgoing(message=m, to=link) for m in messages)
        self._requested += 1
        return MavResult.ACCEPTED

    def send_now(self, message_id: int) -> None:
        """Broadcast ``message_id`` with the next ``messages_to_send``, built then.

        Hand in the snapshot that holds the change first (:meth:`update`). Unknown
        messages are counted as refused; one that cannot be built then is not sent.
        """
        if message_id != AutopilotVersion.MSG_ID and message_id not in ENCODERS:
            self._refused += 1
            return
        self._broadcast[message_id] = None

    # -- Service ----------------------------------------------------------------------

    def receive(self, frame: Frame, link: str, now: float) -> None:
        self._now_s = now
        self.add_link(link, now)
        message = frame.message
        if isinstance(message, RequestDataStream):
            self.handle_request_data_stream(message, link, now)
        elif isinstance(message, Timesync):
            self.handle_timesync(message, link, now)
        elif isinstance(message, ParamRequestList):
            self.handle_param_request_list(message, link)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        self._now_s = now
        horizon_s = now + _SLACK_S
        if horizon_s < self._next_due_s and not self._requests and not self._broadcast:
            return []
        out, self._requests = self._requests, []
        queued = {(o.to, type(o.message).MSG_ID) for o in out}
        for msg_id in self._broadcast:
            messages = self._build_any(msg_id)
            for message in messages:
                out.append(Outgoing(message=message, to=None))
            if messages:
                queued.add((None, msg_id))
                self._broadcasts += 1
        self._broadcast.clear()
        next_due_s = math.inf
        for link, streams in self._links.items():
            for msg_id, stream in streams.items():
                due_s = stream.due_s
                if due_s <= horizon_s:
                    _advance(stream, now)
                    due_s = stream.due_s
                    if msg_id == _TIMESYNC_ID:
                        request = Timesync(tc1=0, ts1=self._timesync_ts1(now))
                        out.append(Outgoing(message=request, to=link))
                    elif not queued or (
                        (None, msg_id) not in queued and (link, msg_id) not in queued
                    ):
                        for message in self._build(msg_id):
                            out.append(Outgoing(message=message, to=link))
                            self._sent += 1
                if due_s < next_due_s:
                    next_due_s = due_s
        self._next_due_s = next_due_s
        return out

    def next_deadline(self) -> float | None:
        """When a message is next due (the last time seen if copies are queued)."""
        if self._requests or self._broadcast:
            return self._now_s
        return None if math.isinf(self._next_due_s) else self._next_due_s

    def on_timer(self, now: float) -> None:
        # messages_to_send checks the grid itself, so a late or missed timer loses
        # nothing; there is nothing else to time out.
        return None

    def handle_timesync(self, message: Timesync, link: str, now: float) -> None:
        """A request (tc1 0) is answered on its link with tc1 our time in ns and ts1
        echoed, as ArduPilot does; a reply to our own requests needs nothing (ArduPilot
        only logs the round trip)."""
        if message.tc1 != 0:
            return
        tc1 = max(1, round(now * 1e6)) * 1000  # microseconds, as ArduPilot's clock
        reply = Timesync(tc1=min(tc1, _INT64_MAX), ts1=message.ts1)
        self._requests.append(Outgoing(message=reply, to=link))

    def _timesync_ts1(self, now: float) -> int:
        """Our request's ts1: our time in ns plus our system id, as ArduPilot marks its own."""
        return min(max(0, round(now * 1e6)) * 1000 + self._system_id, _INT64_MAX)

    def handle_param_request_list(self, message: ParamRequestList, link: str) -> None:
        """ArduPilot answers a parameter download with its banner first (``send_banner``)."""
        if not self._banner or not addressed_to_us(
            message.target_system, message.target_component, self._system_id, self._component_id
        ):
            return
        for text in self._texts.messages(MavSeverity.INFO, self._banner):
            self._requests.append(Outgoing(message=text, to=link))

    def handle_request_data_stream(self, message: RequestDataStream, link: str, now: float) -> None:
        if not addressed_to_us(
            message.target_system, message.target_component, self._system_id, self._component_id
        ):
            self._not_for_us += 1
            return
        members = STREAM_GROUPS.get(message.req_stream_id)
        if members is None or message.start_stop not in (0, 1):
            self._refused += 1
            return
        rate_hz = min(float(message.req_message_rate), MAX_RATE_HZ) if message.start_stop else 0.0
        period_s = 1.0 / rate_hz if rate_hz > 0 else None
        for msg_id in members:
            self._group_hz[(link, msg_id)] = rate_hz
            self._set_period(link, msg_id, period_s, now)
        self._data_stream_requests += 1

    # -- Internals --------------------------------------------------------------------

    def _set_period(self, link: str, msg_id: int, period_s: float | None, now: float) -> None:
        self.add_link(link, now)
        streams = self._links[link]
        if streams[msg_id].period_s == period_s:
            return  # the rate in force: keep the grid (ground stations repeat requests)
        streams[msg_id] = _new_stream(period_s, now)
        self._refresh_deadline()

    def _refresh_deadline(self) -> None:
        self._next_due_s = min(
            (s.due_s for streams in self._links.values() for s in streams.values()),
            default=math.inf,
        )

    def _build(self, msg_id: int) -> tuple[Message, ...]:
        """The message(s) from the current snapshot, built once per snapshot."""
        messages = self._built.get(msg_id)
        if messages is not None:
            return messages
        if self._pending is not None:
            self.capture()
        snapshot = self._snapshot
        clock = self.unix_time_us
        if snapshot is None:
            messages = ()
        elif msg_id == SystemTime.MSG_ID and clock is not None:
            messages = (system_time_for(snapshot, clock(snapshot.time_boot_s)),)
        else:
            messages = as_tuple(ENCODERS[msg_id](snapshot))
        self._built[msg_id] = messages
        return messages

    def _build_any(self, msg_id: int) -> tuple[Message, ...]:
        if msg_id == AutopilotVersion.MSG_ID:
            return (self._autopilot_version,)
        return self._build(msg_id)


def _advance(stream: _Stream, now: float) -> None:
    """Move a due stream to its first grid point after ``now`` (one copy, never a burst)."""
    period_s = stream.period_s
    if period_s is None:
        stream.due_s = math.inf
        return
    n = math.floor((now + _SLACK_S - stream.start_s) / period_s) + 1
    stream.n = max(stream.n + 1, n)
    stream.due_s = stream.start_s + stream.n * period_s
