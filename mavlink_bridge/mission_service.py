"""The MAVLink mission protocol (upload, download, clear) over three stored plans, sans-IO.

Theory of operation
-------------------
This service owns the wire side of missions and nothing else. It holds one validated
:class:`~autopilot.mission.Mission` per plan type (0 mission, 1 fence, 2 rally) and
replaces one only by a complete, validated list; the runner persists what
:meth:`MissionService.take_committed` names and hands it to the vehicle, and the
executor (not this module) decides what runs. The wire conversion lives in one place,
:func:`item_from_wire` and :func:`item_to_wire`.

Upload (one at a time, whatever the plan type). MISSION_COUNT(n) from a sender (its
link, system and component) starts it; the service asks for items strictly in order
with MISSION_REQUEST_INT addressed to that sender, and takes MISSION_ITEM_INT or
legacy MISSION_ITEM. An item with another seq (or plan type) is dropped and the
expected one asked for again at once: never ACK 13, which QGroundControl treats as
fatal from a non-ArduPilot vehicle. Without progress the request is repeated every
``RETRY_S`` (1 s, ArduPilot's interval: MAVSDK counts every repeat as one of its
retries); after ``MAX_RETRIES`` repeats the upload is cancelled with ACK 15 and a
STATUSTEXT. After the last item the whole list goes through
:meth:`Mission.from_items` (item 0 of a mission is the home slot, stored as sent) and
the reply is ACK 0, the moment the new list replaces the old one (atomic commit), or
the refusal code with a STATUSTEXT saying why, the old list kept. An item whose frame
the vehicle cannot read ends the upload at once with ACK 2. COUNT 0 clears the plan;
a COUNT above ``max_items`` gets ACK 4 (NO_SPACE) at once.
A new COUNT from the same sender restarts the upload; from anyone else while one is
running it gets ACK 14 and the running upload goes on. A MISSION_ACK with an error
from the uploader (MAVSDK's cancel) abandons the upload. If the uploader repeats the
last item because our final ACK was lost, the same ACK is sent again (not re-stored).

Download is stateless, so nothing can hang on the ground station's final ACK (MAVProxy
sends none): MISSION_REQUEST_LIST gets MISSION_COUNT, and every MISSION_REQUEST_INT or
legacy MISSION_REQUEST gets its MISSION_ITEM_INT on its own (MAVProxy keeps five in
flight); an out-of-range seq gets ACK 1. Seq 0 of the mission is home: the ``home``
callable's item when given (then even an empty mission lists one item, as ArduPilot).
The active item (``current_seq``, set by the runner) is sent with current=1.

Wire conversion (pitfall 6). In MISSION_ITEM_INT every global frame (0, 3, 10 and their
_INT forms 5, 6, 11) carries x/y as degrees x 1e7: QGroundControl sends frames 0/3/10
that way. In frame 2 (MISSION) x/y are raw integers. Legacy MISSION_ITEM carries
floats (degrees). z is kept unchanged. Downloads always use MISSION_ITEM_INT with the
stored frame, so a MISSION_ITEM_INT upload comes back bit for bit.

Other messages: MISSION_CLEAR_ALL clears (type 255: all three) and ACKs 0;
MISSION_SET_CURRENT (no ACK) is queued for the runner (:meth:`take_set_current`), which
answers with MISSION_CURRENT; MISSION_WRITE_PARTIAL_LIST gets ACK 3; an unknown plan
type gets ACK 3. QGroundControl's legacy "go to location", a MISSION_ITEM (or _INT)
with current=2, is a guided target (:meth:`take_guided_targets`), answered ACK 0;
current=3 (change altitude) gets ACK 3.

Every reply goes on the link the request came from, addressed to its sender, and
echoes its mission_type (QGroundControl and MAVProxy discard mismatches). Frames
addressed to another system or component are ignored; everything ignored or refused
is counted (:class:`MissionStats`). The service reads no clock (time is ``now``) and
never imports pymavlink or does I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import ClassVar

from autopilot.mission import (
    GLOBAL_FRAMES,
    MavCmd,
    MavFrame,
    Mission,
    MissionError,
    MissionItem,
    validate_item,
)
from mavlink_bridge.codec import Frame
from mavlink_bridge.messages import (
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
from mavlink_bridge.messages import MissionItem as MissionItemMsg
from mavlink_bridge.messages import MissionItemInt as MissionItemIntMsg
from mavlink_bridge.service import Outgoing, addressed_to_us
from mavlink_bridge.statustext import StatusTextSender

__all__ = [
    "MAX_ITEMS",
    "MAX_RETRIES",
    "PLAN_TYPES",
    "RETRY_S",
    "MissionResult",
    "MissionService",
    "MissionStats",
    "item_from_wire",
    "item_to_wire",
]

#: Seconds without the expected item before it is asked for again (ArduPilot's value).
RETRY_S = 1.0
#: Repeated requests without progress before the upload is cancelled.
MAX_RETRIES = 5
#: The longest list stored per plan type; a longer upload gets ACK 4 NO_SPACE at once.
MAX_ITEMS = 5000
#: MAV_MISSION_TYPE values stored: mission, fence, rally.
PLAN_TYPES = (0, 1, 2)
_MISSION_TYPE_ALL = 255
_PLAN_NAMES = {0: "Mission", 1: "Fence", 2: "Rally"}

_CURRENT_GUIDED = 2
_CURRENT_CHANGE_ALT = 3
_DEG_E7 = 1e7
_INT32_MIN = -(2**31)
_INT32_MAX = 2**31 - 1
_MAV_SEVERITY_WARNING = 4


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT values (MAVLink common.xml)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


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
    component, ignored.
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


@dataclass(frozen=True, slots=True)
class _Peer:
    """Who sent a frame: replies go on ``link``, addressed to ``system``/``component``."""

    link: str
    system: int
    component: int


@dataclass(slots=True)
class _Upload:
    peer: _Peer
    mission_type: int
    count: int
    items: list[MissionItem]
    due_s: float
    retries: int = 0


@dataclass(frozen=True, slots=True)
class _Final:
    """The last upload's final ACK, to repeat it if the uploader resends that item.

    Equality ignores ``result``: a resent item is matched on who, which plan, which seq.
    """

    peer: _Peer
    mission_type: int
    seq: int
    result: int = field(default=0, compare=False)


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


def _result_for(error: MissionError) -> int:
    """The MISSION_ACK code for a refused list, from the field MissionError names."""
    field = error.field
    if field == "frame":
        return MissionResult.UNSUPPORTED_FRAME
    by_param = {"param1": MissionResult.INVALID_PARAM1, "param2": MissionResult.INVALID_PARAM2}
    if field in by_param:
        return by_param[field]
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


class MissionService:
    """Serves the mission, fence and rally plans of ``system_id``/``component_id``.

    ``missions`` are the plans to start from (missing types start empty); ``home``
    gives the home item sent as seq 0 of the mission. ``validators`` check a complete
    list of a plan type beyond what every list must satisfy (the vehicle's fence
    geometry, say) and raise :class:`MissionError` to refuse it. The runner sets
    ``current_seq`` (an int, or a callable such as ``lambda: executor.current_seq``)
    to the active mission item.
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
        self._outbox: list[Outgoing] = []
        self._upload: _Upload | None = None
        self._final: _Final | None = None
        self._committed: list[int] = []
        self._guided: list[MissionItem] = []
        self._set_current: list[int] = []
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

    def take_committed(self) -> list[int]:
        """Plan types replaced since the last call, each once: persist them, then use them."""
        committed, self._committed = self._committed, []
        return committed

    def take_guided_targets(self) -> list[MissionItem]:
        """ "Go to location" items (MISSION_ITEM current=2) since the last call, in order."""
        targets, self._guided = self._guided, []
        return targets

    def take_set_current(self) -> list[int]:
        """Seqs asked for by MISSION_SET_CURRENT since the last call; the vehicle decides."""
        seqs, self._set_current = self._set_current, []
        return seqs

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
        peer = _Peer(link, frame.src_system, frame.src_component)
        self._dispatch(message, peer, now)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        out, self._outbox = self._outbox, []
        return out

    def next_deadline(self) -> float | None:
        return None if self._upload is None else self._upload.due_s

    def on_timer(self, now: float) -> None:
        upload = self._upload
        if upload is None or now < upload.due_s:
            return
        if upload.retries >= MAX_RETRIES:
            self._cancelled += 1
            self._upload = None
            self._ack(upload.peer, MissionResult.OPERATION_CANCELLED, upload.mission_type)
            name = _PLAN_NAMES[upload.mission_type]
            self._warn(f"{name} upload timed out at item {len(upload.items)}", upload.peer)
            return
        upload.retries += 1
        upload.due_s = now + RETRY_S
        self._re_requests += 1
        self._request(upload)

    # -- handlers -------------------------------------------------------------------

    def _dispatch(self, message: _Addressed, peer: _Peer, now: float) -> None:
        if isinstance(message, MissionCount):
            self.handle_mission_count(message, peer, now)
        elif isinstance(message, MissionItemIntMsg | MissionItemMsg):
            self.handle_mission_item(message, peer, now)
        elif isinstance(message, MissionRequestInt | MissionRequest):
            self.handle_mission_request(message, peer)
        elif isinstance(message, MissionRequestList):
            self.handle_mission_request_list(message, peer)
        elif isinstance(message, MissionAck):
            self.handle_mission_ack(message, peer)
        elif isinstance(message, MissionClearAll):
            self.handle_mission_clear_all(message, peer)
        elif isinstance(message, MissionSetCurrent):
            self._set_current.append(message.seq)
        else:
            self._unsupported += 1
            self._ack(peer, MissionResult.UNSUPPORTED, message.mission_type)

    def handle_mission_count(self, message: MissionCount, peer: _Peer, now: float) -> None:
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
        self._final = None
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
            self._commit(mission_type, Mission(), peer)
            return
        upload = _Upload(
            peer=peer, mission_type=mission_type, count=message.count, items=[], due_s=now + RETRY_S
        )
        self._upload = upload
        self._request(upload)

    def handle_mission_item(
        self, message: MissionItemIntMsg | MissionItemMsg, peer: _Peer, now: float
    ) -> None:
        if message.current == _CURRENT_GUIDED:
            self._guided_goto(message, peer)
            return
        upload = self._upload
        if upload is None or upload.peer != peer:
            final = self._final
            if (
                upload is None
                and final is not None
                and final == _Final(peer, message.mission_type, message.seq)
            ):
                self._ack(peer, final.result, final.mission_type)  # our final ACK was lost
            elif upload is None and message.current == _CURRENT_CHANGE_ALT:
                self._unsupported += 1
                self._ack(peer, MissionResult.UNSUPPORTED, message.mission_type)
            else:
                self._dropped_items += 1
            return
        if message.seq != len(upload.items) or message.mission_type != upload.mission_type:
            # Usually a duplicate after a repeated request: answering 13 would abort QGC.
            self._dropped_items += 1
            self._request(upload)
            return
        try:
            item = item_from_wire(message)
        except MissionError as error:
            self._reject(upload, error, message.seq)
            return
        upload.items.append(item)
        upload.retries = 0
        upload.due_s = now + RETRY_S
        if len(upload.items) < upload.count:
            self._request(upload)
            return
        self._upload = None
        try:
            mission = Mission.from_items(upload.items)
            check = self._validators.get(upload.mission_type)
            if check is not None:
                check(mission)
        except MissionError as error:
            self._reject(upload, error, message.seq)
            return
        self._commit(upload.mission_type, mission, upload.peer)
        self._final = _Final(peer, upload.mission_type, message.seq, MissionResult.ACCEPTED)

    def handle_mission_request(
        self, message: MissionRequestInt | MissionRequest, peer: _Peer
    ) -> None:
        mission_type = message.mission_type
        if mission_type not in PLAN_TYPES:
            self._unsupported += 1
            self._ack(peer, MissionResult.UNSUPPORTED, mission_type)
            return
        seq = message.seq
        if not 0 <= seq < self._download_count(mission_type):
            self._out_of_range += 1
            self._ack(peer, MissionResult.ERROR, mission_type)
            return
        if mission_type == 0 and seq == 0 and self._home is not None:
            item = self._home()
        else:
            item = self._missions[mission_type].items[seq]
        reply = item_to_wire(
            item,
            seq=seq,
            mission_type=mission_type,
            current=mission_type == 0 and seq == self._current_seq(),
            target_system=peer.system,
            target_component=peer.component,
        )
        self._items_sent += 1
        self._outbox.append(Outgoing(message=reply, to=peer.link))

    def handle_mission_request_list(self, message: MissionRequestList, peer: _Peer) -> None:
        mission_type = message.mission_type
        if mission_type not in PLAN_TYPES:
            self._unsupported += 1
            self._ack(peer, MissionResult.UNSUPPORTED, mission_type)
            return
        self._downloads += 1
        reply = MissionCount(
            target_system=peer.system,
            target_component=peer.component,
            count=self._download_count(mission_type),
            mission_type=mission_type,
        )
        self._outbox.append(Outgoing(message=reply, to=peer.link))

    def handle_mission_ack(self, message: MissionAck, peer: _Peer) -> None:
        """A download's final ACK needs nothing; an error from the uploader cancels."""
        upload = self._upload
        if (
            upload is not None
            and upload.peer == peer
            and message.mission_type == upload.mission_type
            and message.type != MissionResult.ACCEPTED
        ):
            self._cancelled += 1
            self._upload = None

    def handle_mission_clear_all(self, message: MissionClearAll, peer: _Peer) -> None:
        mission_type = message.mission_type
        if mission_type == _MISSION_TYPE_ALL:
            cleared: tuple[int, ...] = PLAN_TYPES
        elif mission_type in PLAN_TYPES:
            cleared = (mission_type,)
        else:
            self._unsupported += 1
            self._ack(peer, MissionResult.UNSUPPORTED, mission_type)
            return
        self._clears += 1
        for t in cleared:
            self._store(t, Mission())
        self._ack(peer, MissionResult.ACCEPTED, mission_type)

    # -- helpers --------------------------------------------------------------------

    def _guided_goto(self, message: MissionItemIntMsg | MissionItemMsg, peer: _Peer) -> None:
        try:
            item = item_from_wire(message)
            if item.frame not in GLOBAL_FRAMES:
                raise MissionError(f"command {item.command} needs a global frame", 1, "frame")
            # Checked as the waypoint it is a target for, whatever command it names.
            validate_item(replace(item, command=MavCmd.NAV_WAYPOINT, param1=0.0), 1)
        except MissionError as error:
            self._rejected += 1
            self._ack(peer, _result_for(error), message.mission_type)
            return
        self._guided_count += 1
        self._guided.append(item)
        self._ack(peer, MissionResult.ACCEPTED, message.mission_type)

    def _download_count(self, mission_type: int) -> int:
        count = len(self._missions[mission_type])
        if mission_type == 0 and self._home is not None:
            return max(count, 1)  # ArduPilot: the mission always has its home slot
        return count

    def _current_seq(self) -> int:
        current = self.current_seq
        return current() if callable(current) else current

    def _request(self, upload: _Upload) -> None:
        request = MissionRequestInt(
            target_system=upload.peer.system,
            target_component=upload.peer.component,
            seq=len(upload.items),
            mission_type=upload.mission_type,
        )
        self._outbox.append(Outgoing(message=request, to=upload.peer.link))

    def _reject(self, upload: _Upload, error: MissionError, seq: int) -> None:
        """End ``upload`` refused at item ``seq``, the stored plan untouched."""
        self._upload = None
        self._rejected += 1
        result = _result_for(error)
        self._ack(upload.peer, result, upload.mission_type)
        self._warn(f"{_PLAN_NAMES[upload.mission_type]} {error}", upload.peer)
        self._final = _Final(upload.peer, upload.mission_type, seq, result)

    def _commit(self, mission_type: int, mission: Mission, peer: _Peer) -> None:
        self._uploads += 1
        self._store(mission_type, mission)
        self._ack(peer, MissionResult.ACCEPTED, mission_type)

    def _store(self, mission_type: int, mission: Mission) -> None:
        self._missions[mission_type] = mission
        if mission_type not in self._committed:
            self._committed.append(mission_type)

    def _ack(self, peer: _Peer, result: int, mission_type: int) -> None:
        ack = MissionAck(
            target_system=peer.system,
            target_component=peer.component,
            type=result,
            mission_type=mission_type,
        )
        self._outbox.append(Outgoing(message=ack, to=peer.link))

    def _warn(self, text: str, peer: _Peer) -> None:
        for message in self._texts.messages(_MAV_SEVERITY_WARNING, text):
            self._outbox.append(Outgoing(message=message, to=peer.link))
