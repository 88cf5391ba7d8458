"""The MAVLink mission protocol (upload, download, clear) over three stored plans, sans-IO.

:class:`MissionService` holds one validated :class:`~autopilot.mission.Mission` per plan
type (mission, fence, rally) and replaces one only by a complete, validated list, stored
first; each replacement, "go to" item and MISSION_SET_CURRENT is emitted as an event
(:mod:`mavlink_bridge.services.vehicle_events`). :func:`item_from_wire`, :func:`item_to_wire` and
:func:`as_ardupilot_sends` are the wire conversion. What it answers is in
docs/mavlink.md; how uploads and downloads are driven and retried on a lossy link is in
docs/architecture.md (the mission service).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import ClassVar

from autopilot.mavlink_enums import MavMissionResult, MavMissionType, MavSeverity
from autopilot.mission import (
    GLOBAL_FRAMES,
    MavCmd,
    MavFrame,
    Mission,
    MissionError,
    MissionItem,
    validate_item,
)
from autopilot.storage import StorageError
from mavlink_bridge.services.peer import Peer
from mavlink_bridge.services.service import Outgoing, addressed_to_us
from mavlink_bridge.services.statustext import StatusTextSender
from mavlink_bridge.services.vehicle_events import (
    EventLog,
    EventSink,
    GuidedTarget,
    PlanCommitted,
    SetCurrent,
)
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    Message,
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionRequest,
    MissionRequestInt,
    MissionRequestList,
    MissionSetCurrent,
    MissionWritePartialList,
)
from mavlink_bridge.wire.messages import MissionItem as MissionItemMsg
from mavlink_bridge.wire.messages import MissionItemInt as MissionItemIntMsg

__all__ = [
    "DOWNLOAD_ROUNDS",
    "ITEM_WARNING",
    "MAX_FOLLOWED",
    "MAX_ITEMS",
    "PLAN_TYPES",
    "PROBE_AFTER",
    "REQUEST_WARNING",
    "RETRY_FACTOR",
    "RETRY_FIRST_S",
    "RETRY_MAX_S",
    "RETRY_MIN_S",
    "UPLOAD_TIMEOUT_S",
    "MissionResult",
    "MissionService",
    "MissionStats",
    "as_ardupilot_sends",
    "item_from_wire",
    "item_int_to_legacy",
    "item_to_wire",
]

#: The repeat interval is ``RETRY_FACTOR`` x the link's smoothed round trip, kept within
#: ``RETRY_MIN_S`` and ``RETRY_MAX_S`` (ArduPilot's fixed interval); ``RETRY_FIRST_S``
#: until a round trip has been measured on that link (three tries within MAVSDK's 0.5 s).
RETRY_MIN_S = 0.05
RETRY_MAX_S = 1.0
RETRY_FIRST_S = 0.15
RETRY_FACTOR = 4.0
#: Repeats without any item from the uploader before probing below the item missing.
PROBE_AFTER = 6
#: An upload that makes no progress for this long is cancelled (ACK 15), as ArduPilot's.
UPLOAD_TIMEOUT_S = 8.0
#: Unanswered repeats of a download before it is left to the client's own retries.
DOWNLOAD_ROUNDS = 12
#: Downloads followed at once (one per ground station and plan type); the oldest goes.
MAX_FOLLOWED = 8
#: The longest list stored per plan type; a longer upload gets ACK 4 NO_SPACE at once.
MAX_ITEMS = 5000
_MISSION = MavMissionType.MISSION
_FENCE = MavMissionType.FENCE
_RALLY = MavMissionType.RALLY
#: MAV_MISSION_TYPE values stored: mission, fence, rally.
PLAN_TYPES = (_MISSION, _FENCE, _RALLY)
_MISSION_TYPE_ALL = MavMissionType.ALL
_PLAN_NAMES: dict[int, str] = {_MISSION: "Mission", _FENCE: "Fence", _RALLY: "Rally"}

#: ArduPilot's warnings for the legacy float forms, once per upload and per download.
ITEM_WARNING = "got MISSION_ITEM; GCS should send MISSION_ITEM_INT"
REQUEST_WARNING = "got MISSION_REQUEST; use MISSION_REQUEST_INT!"
_FENCE_COMMANDS = frozenset(range(5000, 5005))  # MAV_CMD_NAV_FENCE_*
_RALLY_COMMAND = MavCmd.NAV_RALLY_POINT
_RALLY_ALT_MAX_M = 32767.0  # ArduPilot keeps a rally altitude in an int16 of metres
#: The frame ArduPilot sends an item back in: its location's altitude reference, in the
#: float-frame numbering (GLOBAL, GLOBAL_RELATIVE_ALT, GLOBAL_TERRAIN_ALT).
_FRAME_SENT = {0: 0, 5: 0, 3: 3, 6: 3, 10: 10, 11: 10}

_CURRENT_GUIDED = 2
_CURRENT_CHANGE_ALT = 3
_DEG_E7 = 1e7
_INT32_MIN = -(2**31)
_INT32_MAX = 2**31 - 1


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT values (MAVLink common.xml)."""

    ACCEPTED = MavMissionResult.ACCEPTED
    ERROR = MavMissionResult.ERROR
    UNSUPPORTED_FRAME = MavMissionResult.UNSUPPORTED_FRAME
    UNSUPPORTED = MavMissionResult.UNSUPPORTED
    NO_SPACE = MavMissionResult.NO_SPACE
    INVALID = MavMissionResult.INVALID
    INVALID_PARAM1 = MavMissionResult.INVALID_PARAM1
    INVALID_PARAM2 = MavMissionResult.INVALID_PARAM2
    INVALID_PARAM3 = MavMissionResult.INVALID_PARAM3
    INVALID_PARAM4 = MavMissionResult.INVALID_PARAM4
    INVALID_PARAM5_X = MavMissionResult.INVALID_PARAM5_X
    INVALID_PARAM6_Y = MavMissionResult.INVALID_PARAM6_Y
    INVALID_PARAM7 = MavMissionResult.INVALID_PARAM7
    INVALID_SEQUENCE = MavMissionResult.INVALID_SEQUENCE
    DENIED = MavMissionResult.DENIED
    OPERATION_CANCELLED = MavMissionResult.OPERATION_CANCELLED


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionStats:
    """Counters since the service was made (a snapshot).

    ``uploads``: uploads committed (count 0 included). ``rejected``: uploads and guided
    targets refused by validation or for a frame. ``cancelled``: uploads given up
    (timeouts, the uploader's cancel). ``denied``: COUNTs refused while another sender
    was uploading.
    ``dropped_items``: items dropped (wrong seq or type, not from the uploader, no
    upload running). ``re_requests``: requests repeated after a timeout. ``downloads``:
    REQUEST_LISTs answered. ``items_sent``: MISSION_ITEM_INTs sent. ``out_of_range``:
    requests for a seq that does not exist. ``unsupported``: requests answered ACK 3
    (partial lists, unknown plan types, change-altitude). ``clears``: CLEAR_ALLs done.
    ``guided``: guided targets taken. ``not_for_us``: frames for another system or
    component, ignored. ``storage_failed``: uploads and clears refused with ACK 1
    because the plan could not be stored (the old one kept).
    """

    uploads: int
    rejected: int
    cancelled: int
    denied: int
    dropped_items: int
    re_requests: int
    downloads: int
    items_sent: int
    out_of_range: int
    unsupported: int
    clears: int
    guided: int
    not_for_us: int
    storage_failed: int = 0


class _RoundTrip:
    """A link's smoothed request-to-answer time (RFC 6298's gain), and the repeat interval."""

    __slots__ = ("smoothed_s",)

    def __init__(self) -> None:
        self.smoothed_s: float | None = None

    def sample(self, seconds: float) -> None:
        if self.smoothed_s is None:
            self.smoothed_s = seconds
        else:
            self.smoothed_s += (seconds - self.smoothed_s) / 8.0

    def interval(self) -> float:
        if self.smoothed_s is None:
            return RETRY_FIRST_S
        return min(RETRY_MAX_S, max(RETRY_MIN_S, RETRY_FACTOR * self.smoothed_s))


@dataclass(slots=True)
class _Upload:
    """An upload running. ``pointer`` is one past the last item seq the uploader sent
    (what a client that keeps a send pointer, such as MAVSDK, answers from); ``asked_s``
    is when the item expected was first asked for (None once repeated: no round trip
    is measured on a repeat); ``repeats`` counts repeats since progress, ``silent``
    since the uploader last sent any item."""

    peer: Peer
    mission_type: int
    count: int
    items: list[MissionItem]
    due_s: float
    progress_s: float
    asked_s: float | None
    pointer: int = 0
    repeats: int = 0
    silent: int = 0


@dataclass(slots=True)
class _Download:
    """A download followed, so that the vehicle repeats what a silent client misses.

    ``asked`` is the highest seq requested (-1: none yet, the COUNT may be lost), ``sent``
    the highest seq sent, ``sent_s`` when item ``asked`` was sent; ``rounds`` repeats are
    left before the client's own retries are trusted alone, until it asks again
    (``due_s`` None meanwhile)."""

    count: int
    due_s: float | None
    asked: int = -1
    sent: int = -1
    sent_s: float | None = None
    rounds: int = DOWNLOAD_ROUNDS
    legacy: bool = False


# ---------------------------------------------------------------------------------------
# Wire conversion: the only place that knows degE7 and MISSION_ITEM's float degrees.


def _int32(value: float) -> int:
    """``value`` rounded into an int32 (NaN, MAVLink's "unset", becomes 0)."""
    if math.isnan(value):
        return 0
    if value >= _INT32_MAX:
        return _INT32_MAX
    if value <= _INT32_MIN:
        return _INT32_MIN
    return round(value)


def item_from_wire(message: MissionItemIntMsg | MissionItemMsg) -> MissionItem:
    """The stored form of a received item; :class:`MissionError` for an unknown frame.

    MISSION_ITEM_INT: x/y of every global frame are degE7 (QGroundControl sends frames
    0/3/10 that way too), of frame 2 raw integers. MISSION_ITEM: floats as they are.
    """
    try:
        frame = MavFrame(message.frame)
    except ValueError:
        raise MissionError(f"unsupported frame {message.frame}", message.seq, "frame") from None
    x = float(message.x)
    y = float(message.y)
    if isinstance(message, MissionItemIntMsg) and frame in GLOBAL_FRAMES:
        x /= _DEG_E7
        y /= _DEG_E7
    return MissionItem(
        command=message.command,
        frame=int(frame),
        param1=message.param1,
        param2=message.param2,
        param3=message.param3,
        param4=message.param4,
        x=x,
        y=y,
        z=message.z,
        autocontinue=bool(message.autocontinue),
    )


def item_to_wire(
    item: MissionItem,
    *,
    seq: int,
    mission_type: int,
    current: bool,
    target_system: int,
    target_component: int,
) -> MissionItemIntMsg:
    """``item`` as the MISSION_ITEM_INT a download sends (degE7 for global frames)."""
    scale = _DEG_E7 if item.frame in GLOBAL_FRAMES else 1.0
    return MissionItemIntMsg(
        target_system=target_system,
        target_component=target_component,
        seq=seq,
        frame=item.frame,
        command=item.command,
        current=int(current),
        autocontinue=int(item.autocontinue),
        param1=item.param1,
        param2=item.param2,
        param3=item.param3,
        param4=item.param4,
        x=_int32(item.x * scale),
        y=_int32(item.y * scale),
        z=item.z,
        mission_type=mission_type,
    )


def item_int_to_legacy(message: MissionItemIntMsg) -> MissionItemMsg:
    """A MISSION_ITEM_INT as the legacy MISSION_ITEM (float degrees for global frames)."""
    scale = 1.0 / _DEG_E7 if message.frame in GLOBAL_FRAMES else 1.0
    return MissionItemMsg(
        target_system=message.target_system,
        target_component=message.target_component,
        seq=message.seq,
        frame=message.frame,
        command=message.command,
        current=message.current,
        autocontinue=message.autocontinue,
        param1=message.param1,
        param2=message.param2,
        param3=message.param3,
        param4=message.param4,
        x=message.x * scale,
        y=message.y * scale,
        z=message.z,
        mission_type=message.mission_type,
    )


def as_ardupilot_sends(item: MissionItem, mission_type: int) -> MissionItem:
    """``item`` as ArduPilot sends it back in a download.

    ArduPilot keeps a location's altitude reference, not the frame, so the _INT frames
    come back as their float-frame twins (5 as 0, 6 as 3, 11 as 10) and an item without
    a location (frame 2 MISSION, x = y = 0) as frame 0. Fence items come back in frame 0
    with no altitude, fence and rally items with autocontinue 0, mission items with 1
    (ArduPilot keeps no such flag, and the executor always goes on).
    """
    frame, autocontinue, z = _as_sent(item, mission_type)
    if (frame, autocontinue, z) == (item.frame, item.autocontinue, item.z):
        return item
    return replace(item, frame=frame, autocontinue=autocontinue, z=z)


def _as_sent(item: MissionItem, mission_type: int) -> tuple[int, bool, float]:
    """The frame, autocontinue and z :func:`as_ardupilot_sends` gives ``item``."""
    if mission_type == _FENCE:
        return MavFrame.GLOBAL, False, 0.0
    frame = _FRAME_SENT.get(item.frame, item.frame)
    if item.frame == MavFrame.MISSION and item.x == 0.0 and item.y == 0.0:
        frame = MavFrame.GLOBAL
    return frame, mission_type == _MISSION, item.z


def _check_plan_item(mission_type: int, item: MissionItem, seq: int) -> None:
    """ArduPilot's checks of one fence or rally item as it comes: its command
    (UNSUPPORTED otherwise), a global frame (UNSUPPORTED_FRAME), a rally altitude it can
    store (INVALID_PARAM7)."""
    if mission_type == _MISSION:
        return
    allowed = _FENCE_COMMANDS if mission_type == _FENCE else frozenset({_RALLY_COMMAND})
    name = _PLAN_NAMES[mission_type].lower()
    if item.command not in allowed:
        raise MissionError(f"command {item.command} is not a {name} item", seq, "command")
    if item.frame not in GLOBAL_FRAMES:
        raise MissionError(f"{name} item needs a global frame, not {item.frame}", seq, "frame")
    if mission_type == _RALLY and not abs(item.z) <= _RALLY_ALT_MAX_M:
        raise MissionError(f"altitude {item.z:g} out of range", seq, "z")


#: ArduPilot's code for a field at fault (AP_Mission: a latitude off the Earth is
#: INVALID_PARAM5_X, a longitude PARAM6_Y, an altitude PARAM7).
_BY_FIELD = {
    "param1": MissionResult.INVALID_PARAM1,
    "param2": MissionResult.INVALID_PARAM2,
    "param3": MissionResult.INVALID_PARAM3,
    "param4": MissionResult.INVALID_PARAM4,
    "x": MissionResult.INVALID_PARAM5_X,
    "y": MissionResult.INVALID_PARAM6_Y,
    "z": MissionResult.INVALID_PARAM7,
}


def _result_for(error: MissionError, mission_type: int = 0) -> int:
    """The MISSION_ACK code for a refused list, from the field MissionError names.

    As ArduPilot: a frame it cannot read is UNSUPPORTED_FRAME, a command the plan type
    does not take UNSUPPORTED; every other fault of a fence (its geometry, a position off
    the Earth) is ERROR, as ArduPilot's fence validation says.
    """
    field = error.field
    if field == "frame":
        return MissionResult.UNSUPPORTED_FRAME
    if mission_type in (_FENCE, _RALLY) and field == "command":
        return MissionResult.UNSUPPORTED
    if mission_type == _FENCE:
        return MissionResult.ERROR
    if field in _BY_FIELD:
        return _BY_FIELD[field]
    # Positions and the other per-item faults: the item as a whole is invalid.
    return MissionResult.INVALID if error.index is not None else MissionResult.ERROR


_Addressed = (
    MissionCount
    | MissionItemIntMsg
    | MissionItemMsg
    | MissionRequestInt
    | MissionRequest
    | MissionRequestList
    | MissionAck
    | MissionClearAll
    | MissionSetCurrent
    | MissionWritePartialList
)
_ADDRESSED = (
    MissionCount,
    MissionItemIntMsg,
    MissionItemMsg,
    MissionRequestInt,
    MissionRequest,
    MissionRequestList,
    MissionAck,
    MissionClearAll,
    MissionSetCurrent,
    MissionWritePartialList,
)


def _repeat_seq(expected: int, pointer: int, count: int, repeats: int, silent: int) -> int:
    """The seq the ``repeats``-th repeat since progress asks for, ``silent`` of them since
    the uploader last sent any item.

    ``expected`` is the item missing, ``pointer`` one past the last item seen (or where
    a probe would have moved it). In turn: the lower of the two, the one after it
    (where a pointer client is once the first was served) and the pointer if it is
    further ahead (where it is if the first was lost). After ``PROBE_AFTER`` silent
    repeats every third one is a probe, one further below the item missing each time.
    """
    if silent >= PROBE_AFTER and (silent - PROBE_AFTER) % 3 == 0:
        return max(0, expected - 1 - (silent - PROBE_AFTER) // 3)
    low = min(pointer, expected)
    asks = list(dict.fromkeys(seq for seq in (low, low + 1, pointer) if seq < count))
    return asks[(repeats - 1) % len(asks)]


class MissionService:
    """Serves the mission, fence and rally plans of ``system_id``/``component_id``.

    ``missions`` are the plans to start from (missing types start empty); ``home``
    gives the home item sent as seq 0 of the mission. ``validators`` check a complete
    list of a plan type beyond what every list must satisfy (the vehicle's fence
    geometry, say) and raise :class:`MissionError` to refuse it. The runner sets
    ``current_seq`` (an int, or a callable such as ``lambda: executor.current_seq``)
    to the active mission item. ``emit`` receives, as they happen, a :class:`PlanCommitted`
    for every plan replaced (once stored), a :class:`GuidedTarget` for every "go to"
    item taken and a :class:`SetCurrent` for every MISSION_SET_CURRENT (default:
    :attr:`kept`, read by the ``take_*`` methods).
    """

    #: The messages :meth:`receive` acts on (a runner may pass only these).
    HANDLES: ClassVar[tuple[type[Message], ...]] = (*_ADDRESSED,)

    def __init__(
        self,
        system_id: int = 1,
        component_id: int = 1,
        *,
        missions: dict[int, Mission] | None = None,
        home: Callable[[], MissionItem] | None = None,
        validators: dict[int, Callable[[Mission], None]] | None = None,
        texts: StatusTextSender | None = None,
        max_items: int = MAX_ITEMS,
        emit: EventSink | None = None,
    ) -> None:
        if not 1 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError(f"bad ids {system_id}/{component_id}")
        given = dict(missions or {})
        unknown = sorted(set(given) - set(PLAN_TYPES))
        if unknown:
            raise ValueError(f"unknown plan types {unknown}")
        self._system_id = system_id
        self._component_id = component_id
        self._home = home
        self._validators = dict(validators or {})
        self._texts = texts or StatusTextSender()
        self._max_items = max_items
        self._missions: dict[int, Mission] = {t: given.get(t, Mission()) for t in PLAN_TYPES}
        self.current_seq: int | Callable[[], int] = 0
        #: Makes a plan durable (the vehicle's storage port) or raises StorageError;
        #: None: nothing is stored. Called before a plan replaces the one in use.
        self.persist: Callable[[int, Mission], None] | None = None
        self._storage_failed = 0
        self._outbox: list[Outgoing] = []
        self._upload: _Upload | None = None
        self._warned_item: set[int] = set()  # plan types whose upload had ITEM_WARNING
        self._warned_request: set[int] = set()  # plan types REQUEST_WARNING was sent for
        self._followed: dict[tuple[Peer, int], _Download] = {}
        self._round_trips: dict[str, _RoundTrip] = {}
        #: The events emitted while no other sink was given.
        self.kept = EventLog()
        self.emit: EventSink = emit or self.kept
        self._uploads = 0
        self._rejected = 0
        self._cancelled = 0
        self._denied = 0
        self._dropped_items = 0
        self._re_requests = 0
        self._downloads = 0
        self._items_sent = 0
        self._out_of_range = 0
        self._unsupported = 0
        self._clears = 0
        self._guided_count = 0
        self._not_for_us = 0

    # -- what the runner reads ------------------------------------------------------

    def current(self, mission_type: int) -> Mission:
        """The stored plan of ``mission_type`` (0 mission, 1 fence, 2 rally)."""
        if mission_type not in self._missions:
            raise ValueError(f"unknown plan type {mission_type}")
        return self._missions[mission_type]

    # Readers of the events :attr:`kept` (none are kept when another sink was given).

    def take_committed(self) -> list[MavMissionType]:
        """Plan types replaced (and stored) since the last call, each once."""
        return list(dict.fromkeys(event.mission_type for event in self.kept.take(PlanCommitted)))

    def take_guided_targets(self) -> list[MissionItem]:
        """ "Go to location" items (MISSION_ITEM current=2) since the last call, in order."""
        return [event.item for event in self.kept.take(GuidedTarget)]

    def take_set_current(self) -> list[int]:
        """Seqs asked for by MISSION_SET_CURRENT since the last call; the vehicle decides."""
        return [event.seq for event in self.kept.take(SetCurrent)]

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    @property
    def stats(self) -> MissionStats:
        return MissionStats(
            uploads=self._uploads,
            rejected=self._rejected,
            cancelled=self._cancelled,
            denied=self._denied,
            dropped_items=self._dropped_items,
            re_requests=self._re_requests,
            downloads=self._downloads,
            items_sent=self._items_sent,
            out_of_range=self._out_of_range,
            unsupported=self._unsupported,
            clears=self._clears,
            guided=self._guided_count,
            not_for_us=self._not_for_us,
            storage_failed=self._storage_failed,
        )

    # -- the Service protocol -------------------------------------------------------

    def receive(self, frame: Frame, link: str, now: float) -> None:
        message = frame.message
        if not isinstance(message, _ADDRESSED):
            return
        if not addressed_to_us(
            message.target_system, message.target_component, self._system_id, self._component_id
        ):
            self._not_for_us += 1
            return
        peer = Peer(link, frame.src_system, frame.src_component)
        self._dispatch(message, peer, now)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        out, self._outbox = self._outbox, []
        return out

    def next_deadline(self) -> float | None:
        deadlines = [d.due_s for d in self._followed.values() if d.due_s is not None]
        if self._upload is not None:
            deadlines.append(self._upload.due_s)
        return min(deadlines, default=None)

    def on_timer(self, now: float) -> None:
        upload = self._upload
        if upload is not None and now >= upload.due_s:
            self._repeat_request(upload, now)
        for key, download in list(self._followed.items()):
            if download.due_s is not None and now >= download.due_s:
                self._repeat_download(key, download, now)

    # -- handlers -------------------------------------------------------------------

    def _dispatch(self, message: _Addressed, peer: Peer, now: float) -> None:
        if isinstance(message, MissionCount):
            self.handle_mission_count(message, peer, now)
        elif isinstance(message, MissionItemIntMsg | MissionItemMsg):
            self.handle_mission_item(message, peer, now)
        elif isinstance(message, MissionRequestInt | MissionRequest):
            self.handle_mission_request(message, peer, now)
        elif isinstance(message, MissionRequestList):
            self.handle_mission_request_list(message, peer, now)
        elif isinstance(message, MissionAck):
            self.handle_mission_ack(message, peer)
        elif isinstance(message, MissionClearAll):
            self.handle_mission_clear_all(message, peer, now)
        elif isinstance(message, MissionSetCurrent):
            self.emit(SetCurrent(seq=message.seq), now)
        else:
            self._unsupported += 1
            self._ack(peer, MissionResult.UNSUPPORTED, message.mission_type)

    def handle_mission_count(self, message: MissionCount, peer: Peer, now: float) -> None:
        mission_type = message.mission_type
        if mission_type not in PLAN_TYPES:
            self._unsupported += 1
            self._ack(peer, MissionResult.UNSUPPORTED, mission_type)
            return
        running = self._upload
        if running is not None and running.peer != peer:
            self._denied += 1
            self._ack(peer, MissionResult.DENIED, mission_type)
            return
        self._warned_item.discard(mission_type)
        self._warned_request.discard(mission_type)  # ArduPilot warns again after an upload
        if message.count > self._max_items:
            self._rejected += 1
            self._ack(peer, MissionResult.NO_SPACE, mission_type)
            self._warn(
                f"{_PLAN_NAMES[mission_type]}: {message.count} items, at most {self._max_items}",
                peer,
            )
            return
        if message.count == 0:
            self._upload = None
            if self._stored(mission_type, Mission(), peer):
                self._commit(mission_type, Mission(), peer, now)
            return
        upload = _Upload(
            peer=peer,
            mission_type=mission_type,
            count=message.count,
            items=[],
            due_s=now + self._round_trip(peer.link).interval(),
            progress_s=now,
            asked_s=now,
        )
        self._upload = upload
        self._request(upload, 0)

    def handle_mission_item(
        self, message: MissionItemIntMsg | MissionItemMsg, peer: Peer, now: float
    ) -> None:
        if message.current == _CURRENT_GUIDED:
            self._guided_goto(message, peer, now)
            return
        upload = self._upload
        if upload is None or message.mission_type != upload.mission_type:
            # ArduPilot: no upload of that plan type running, MAV_MISSION_ERROR (a repeat of
            # the last item after a lost final ACK included); change-altitude unsupported.
            self._dropped_items += 1
            unsupported = upload is None and message.current == _CURRENT_CHANGE_ALT
            if unsupported:
                self._unsupported += 1
            code = MissionResult.UNSUPPORTED if unsupported else MissionResult.ERROR
            self._ack(peer, code, message.mission_type)
            return
        expected = len(upload.items)
        if upload.peer != peer:
            # ArduPilot checks the seq first, then who sends it.
            self._dropped_items += 1
            code = MissionResult.DENIED
            if message.seq != expected:
                code = MissionResult.INVALID_SEQUENCE
            self._ack(peer, code, message.mission_type)
            return
        upload.silent = 0
        if message.seq != expected:
            # A duplicate, or the answer to a repeat: never ACK 13 (QGC aborts on it).
            self._dropped_items += 1
            if message.seq + 1 != upload.pointer:  # a copy of the last one: already asked
                upload.pointer = message.seq + 1
                self._request(upload, min(upload.pointer, expected))
            return
        if isinstance(message, MissionItemMsg) and upload.mission_type not in self._warned_item:
            self._warned_item.add(upload.mission_type)
            self._warn(ITEM_WARNING, peer)
        try:
            item = item_from_wire(message)
            _check_plan_item(upload.mission_type, item, message.seq)
        except MissionError as error:
            self._reject(upload, error)
            return
        if upload.asked_s is not None:
            self._round_trip(peer.link).sample(now - upload.asked_s)
        upload.items.append(item)
        upload.pointer = message.seq + 1
        upload.repeats = 0
        upload.progress_s = now
        upload.asked_s = now
        upload.due_s = now + self._round_trip(peer.link).interval()
        if len(upload.items) < upload.count:
            self._request(upload, len(upload.items))
            return
        self._upload = None
        try:
            mission = Mission.from_items(upload.items)
            check = self._validators.get(upload.mission_type)
            if check is not None:
                check(mission)
        except MissionError as error:
            self._reject(upload, error)
            return
        if self._stored(upload.mission_type, mission, upload.peer):
            self._commit(upload.mission_type, mission, upload.peer, now)

    def handle_mission_request(
        self, message: MissionRequestInt | MissionRequest, peer: Peer, now: float
    ) -> None:
        mission_type = message.mission_type
        if mission_type not in PLAN_TYPES:
            self._unsupported += 1
            self._ack(peer, MissionResult.UNSUPPORTED, mission_type)
            return
        if self._receiving(mission_type):
            self._denied += 1
            self._ack(peer, MissionResult.DENIED, mission_type)  # ArduPilot: not while receiving
            return
        seq = message.seq
        legacy = isinstance(message, MissionRequest)
        count = self._download_count(mission_type)
        if not 0 <= seq < count:
            # ArduPilot: INVALID_SEQUENCE, after the real size for a MISSION_REQUEST_INT.
            self._out_of_range += 1
            if not legacy:
                self._send_count(peer, mission_type, count)
            self._ack(peer, MissionResult.INVALID_SEQUENCE, mission_type)
            return
        self._send_item(peer, mission_type, seq, legacy=legacy)
        if legacy and mission_type not in self._warned_request:
            self._warned_request.add(mission_type)
            self._warn(REQUEST_WARNING, peer)
        download = self._followed.get((peer, mission_type))
        if download is None:
            return
        if seq > download.asked:
            if seq == download.asked + 1 and download.sent_s is not None:
                self._round_trip(peer.link).sample(now - download.sent_s)
            download.asked = seq
        download.rounds = DOWNLOAD_ROUNDS
        if seq == download.asked:
            download.sent_s = now
        download.sent = max(download.sent, seq)
        download.legacy = legacy
        if download.asked == download.count - 1:
            download.due_s = None  # all asked for and sent: the client's own retries remain
        else:
            download.due_s = now + self._round_trip(peer.link).interval()

    def handle_mission_request_list(
        self, message: MissionRequestList, peer: Peer, now: float
    ) -> None:
        mission_type = message.mission_type
        if mission_type not in PLAN_TYPES:
            self._unsupported += 1
            self._ack(peer, MissionResult.UNSUPPORTED, mission_type)
            return
        if self._receiving(mission_type):
            self._denied += 1
            self._ack(peer, MissionResult.DENIED, mission_type)  # ArduPilot: not while receiving
            return
        self._downloads += 1
        count = self._download_count(mission_type)
        self._send_count(peer, mission_type, count)
        key = (peer, mission_type)
        self._followed.pop(key, None)
        if count == 0:
            return
        if len(self._followed) >= MAX_FOLLOWED:
            del self._followed[next(iter(self._followed))]
        self._followed[key] = _Download(
            count=count, due_s=now + self._round_trip(peer.link).interval()
        )

    def handle_mission_ack(self, message: MissionAck, peer: Peer) -> None:
        """A download's final ACK ends following it; an error from the uploader cancels."""
        self._followed.pop((peer, message.mission_type), None)
        upload = self._upload
        if (
            upload is not None
            and upload.peer == peer
            and message.mission_type == upload.mission_type
            and message.type != MissionResult.ACCEPTED
        ):
            self._cancelled += 1
            self._upload = None

    def handle_mission_clear_all(self, message: MissionClearAll, peer: Peer, now: float) -> None:
        mission_type = message.mission_type
        if mission_type == _MISSION_TYPE_ALL:
            cleared: tuple[int, ...] = PLAN_TYPES
        elif mission_type in PLAN_TYPES:
            cleared = (mission_type,)
        else:
            self._unsupported += 1
            self._ack(peer, MissionResult.UNSUPPORTED, mission_type)
            return
        upload = self._upload
        if upload is not None and upload.mission_type in cleared:
            # ArduPilot Rover 4.7's SITL: a clear, from the uploader or anyone else, ends
            # the upload of that plan (its later items get ERROR) and clears.
            self._cancelled += 1
            self._upload = None
            name = _PLAN_NAMES[upload.mission_type]
            self._warn(f"{name} upload cancelled by a clear", upload.peer)
        for t in cleared:
            # Type by type, each stored before it is in use: a failure leaves the types
            # cleared so far cleared (stored so) and the rest as they were.
            if not self._stored(t, Mission(), peer, mission_type):
                return
            self._store(t, Mission(), now)
        self._clears += 1
        self._ack(peer, MissionResult.ACCEPTED, mission_type)

    # -- helpers --------------------------------------------------------------------

    def _guided_goto(
        self, message: MissionItemIntMsg | MissionItemMsg, peer: Peer, now: float
    ) -> None:
        try:
            item = item_from_wire(message)
            if item.frame not in GLOBAL_FRAMES:
                raise MissionError(f"command {item.command} needs a global frame", 1, "frame")
            # Checked as the waypoint it is a target for, whatever command it names.
            validate_item(replace(item, command=MavCmd.NAV_WAYPOINT, param1=0.0), 1)
        except MissionError as error:
            self._rejected += 1
            self._ack(peer, _result_for(error), message.mission_type)
            self._warn(f"Go to refused: {error.detail}", peer)
            return
        self._guided_count += 1
        self._ack(peer, MissionResult.ACCEPTED, message.mission_type)
        self.emit(GuidedTarget(item=item), now)

    def _download_count(self, mission_type: int) -> int:
        count = len(self._missions[mission_type])
        if mission_type == _MISSION and self._home is not None:
            return max(count, 1)  # ArduPilot: the mission always has its home slot
        return count

    def _current_seq(self) -> int:
        current = self.current_seq
        return current() if callable(current) else current

    def _round_trip(self, link: str) -> _RoundTrip:
        found = self._round_trips.get(link)
        if found is None:
            if len(self._round_trips) >= 2 * MAX_FOLLOWED:  # links come and go (UDP peers)
                del self._round_trips[next(iter(self._round_trips))]
            found = self._round_trips[link] = _RoundTrip()
        return found

    def _request(self, upload: _Upload, seq: int) -> None:
        # ArduPilot asks with MISSION_REQUEST, whatever the plan type; both forms answer.
        request = MissionRequest(
            target_system=upload.peer.system,
            target_component=upload.peer.component,
            seq=seq,
            mission_type=upload.mission_type,
        )
        self._outbox.append(Outgoing(message=request, to=upload.peer.link))

    def _repeat_request(self, upload: _Upload, now: float) -> None:
        """Ask again for what did not come (which seq: :func:`_repeat_seq`); cancel once
        nothing has come for too long. After a probe the pointer is taken to be just past
        it, and the turns start again from there."""
        if now - upload.progress_s >= UPLOAD_TIMEOUT_S:
            self._cancelled += 1
            self._upload = None
            self._ack(upload.peer, MissionResult.OPERATION_CANCELLED, upload.mission_type)
            name = _PLAN_NAMES[upload.mission_type]
            self._warn(f"{name} upload timeout", upload.peer)  # ArduPilot's words
            return
        upload.repeats += 1
        upload.silent += 1
        expected = len(upload.items)
        seq = _repeat_seq(expected, upload.pointer, upload.count, upload.repeats, upload.silent)
        if seq < min(upload.pointer, expected):  # a probe: ask next where it leaves MAVSDK
            upload.pointer = seq + 1
            upload.repeats = 0
        upload.asked_s = None
        upload.due_s = now + self._round_trip(upload.peer.link).interval()
        self._re_requests += 1
        self._request(upload, seq)

    def _receiving(self, mission_type: int) -> bool:
        upload = self._upload
        return upload is not None and upload.mission_type == mission_type

    def _send_item(self, peer: Peer, mission_type: int, seq: int, *, legacy: bool) -> None:
        if mission_type == _MISSION and seq == 0 and self._home is not None:
            item = self._home()
        else:
            item = self._missions[mission_type].items[seq]
        frame, autocontinue, z = _as_sent(item, mission_type)  # as_ardupilot_sends, inline
        scale = _DEG_E7 if item.frame in GLOBAL_FRAMES else 1.0
        reply = MissionItemIntMsg(
            target_system=peer.system,
            target_component=peer.component,
            seq=seq,
            frame=frame,
            command=item.command,
            # ArduPilot compares the item's command number with the active item's seq.
            current=int(mission_type == _MISSION and item.command == self._current_seq()),
            autocontinue=int(autocontinue),
            param1=item.param1,
            param2=item.param2,
            param3=item.param3,
            param4=item.param4,
            x=_int32(item.x * scale),
            y=_int32(item.y * scale),
            z=z,
            mission_type=mission_type,
        )
        self._items_sent += 1
        if legacy:
            self._outbox.append(Outgoing(message=item_int_to_legacy(reply), to=peer.link))
            return
        self._outbox.append(Outgoing(message=reply, to=peer.link))

    def _send_count(self, peer: Peer, mission_type: int, count: int) -> None:
        reply = MissionCount(
            target_system=peer.system,
            target_component=peer.component,
            count=count,
            mission_type=mission_type,
        )
        self._outbox.append(Outgoing(message=reply, to=peer.link))

    def _repeat_download(self, key: tuple[Peer, int], download: _Download, now: float) -> None:
        """A followed download gone quiet: send again what the client can be missing.

        With no request yet that is the COUNT; then every item from the highest one asked
        for up to one past the highest sent (a client that got that one asks for the next,
        and that request may be what was lost). Clients take the item they wait for and
        drop the rest. After ``DOWNLOAD_ROUNDS`` quiet repeats the client's own retries
        are left to do the rest until it asks again.
        """
        peer, mission_type = key
        if download.rounds <= 0:
            download.due_s = None
            return
        download.rounds -= 1
        download.due_s = now + self._round_trip(peer.link).interval()
        download.sent_s = None
        if download.asked < 0:
            self._send_count(peer, mission_type, download.count)
            return
        last = min(download.sent + 1, download.count - 1)
        for seq in range(download.asked, last + 1):
            self._send_item(peer, mission_type, seq, legacy=download.legacy)
        download.sent = last

    def _reject(self, upload: _Upload, error: MissionError) -> None:
        """End ``upload`` refused, the stored plan untouched."""
        self._upload = None
        self._rejected += 1
        result = _result_for(error, upload.mission_type)
        self._ack(upload.peer, result, upload.mission_type)
        self._warn(f"{_PLAN_NAMES[upload.mission_type]} {error}", upload.peer)

    def _stored(
        self, mission_type: int, plan: Mission, peer: Peer, ack_type: int | None = None
    ) -> bool:
        """Make ``plan`` durable before it replaces the one in use; on a storage failure
        refuse with ACK 1 (ERROR, ``ack_type`` echoed) and a text, and say False."""
        if self.persist is None:
            return True
        try:
            self.persist(mission_type, plan)
        except StorageError as error:
            self._storage_failed += 1
            self._ack(peer, MissionResult.ERROR, mission_type if ack_type is None else ack_type)
            name = _PLAN_NAMES[mission_type]
            self._warn(f"{name} not stored: {error}", peer, MavSeverity.ERROR)
            return False
        return True

    def _commit(self, mission_type: int, mission: Mission, peer: Peer, now: float) -> None:
        self._uploads += 1
        self._store(mission_type, mission, now)
        self._ack(peer, MissionResult.ACCEPTED, mission_type)

    def _store(self, mission_type: int, mission: Mission, now: float) -> None:
        """Put a stored plan in use, and tell the vehicle."""
        self._missions[mission_type] = mission
        for key in [key for key in self._followed if key[1] == mission_type]:
            del self._followed[key]  # the list it was reading is gone
        self.emit(PlanCommitted(mission_type=MavMissionType(mission_type), plan=mission), now)

    def _ack(self, peer: Peer, result: int, mission_type: int) -> None:
        ack = MissionAck(
            target_system=peer.system,
            target_component=peer.component,
            type=result,
            mission_type=mission_type,
        )
        self._outbox.append(Outgoing(message=ack, to=peer.link))

    def _warn(self, text: str, peer: Peer, severity: int = MavSeverity.WARNING) -> None:
        for message in self._texts.messages(severity, text):
            self._outbox.append(Outgoing(message=message, to=peer.link))
