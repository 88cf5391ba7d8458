"""The MAVLink parameter protocol over a :class:`ParameterStore`, sans-IO.

:class:`ParamService` answers PARAM_REQUEST_LIST (paced per link), PARAM_REQUEST_READ and
PARAM_SET (stored before it is echoed, to every link); the store owns the values and
checks every set, and a set that changes a value is emitted as a
:class:`~mavlink_bridge.services.vehicle_events.ParamsChanged` event. Its invariants, the float32
rounding of a set and the storage order are in docs/architecture.md (the parameter
service).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from autopilot.mavlink_enums import MavSeverity
from autopilot.parameters import ParameterError, ParameterStore, ParamSpec, ParamType
from autopilot.storage import StorageError
from mavlink_bridge.services.service import Outgoing, addressed_to_us
from mavlink_bridge.services.statustext import StatusTextSender
from mavlink_bridge.services.vehicle_events import EventLog, EventSink, ParamsChanged
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    Message,
    ParamRequestList,
    ParamRequestRead,
    ParamSet,
    ParamValue,
)

__all__ = ["MAV_PARAM_TYPE", "ParamService", "ParamStats"]

#: ParamType to MAV_PARAM_TYPE (MAVLink's enum values, checked against pymavlink in tests).
MAV_PARAM_TYPE: dict[ParamType, int] = {
    ParamType.INT8: 2,
    ParamType.INT16: 4,
    ParamType.INT32: 6,
    ParamType.REAL32: 9,
}

_MAX_PARAMS = 0xFFFF  # param_count is a uint16


@dataclass(frozen=True, slots=True, kw_only=True)
class ParamStats:
    """Counters since the service was made (a snapshot).

    ``lists``: PARAM_REQUEST_LISTs accepted (restarts included). ``reads``: READs
    answered. ``sets``: SETs whose value the store took (changed or not). ``refused``:
    SETs whose value the store refused. ``unknown``: READs and SETs naming no parameter
    (name or index). ``not_for_us``: frames of these
    messages addressed to another system or component, ignored. ``storage_failed``:
    SETs refused because the new value could not be stored (the old one kept).
    """

    lists: int
    reads: int
    sets: int
    refused: int
    unknown: int
    not_for_us: int
    storage_failed: int = 0


@dataclass(slots=True)
class _Stream:
    """One link's PARAM_REQUEST_LIST in progress."""

    next_index: int
    due_s: float


def _float32(value: float) -> float:
    """The float32 nearest ``value`` (what a C cast to float gives)."""
    result: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return result


def _typed_value(value: float) -> float:
    """The shortest decimal whose float32 is the float32 of ``value`` (0.1, not 0.1000000015).

    Values that are not finite float32 numbers are returned unchanged for the store to
    refuse.
    """
    if not math.isfinite(value):
        return value
    try:
        target = _float32(value)
    except OverflowError:
        return value
    for digits in range(1, 10):  # 9 significant digits always round-trip a float32
        candidate = float(f"{target:.{digits}g}")
        if _float32(candidate) == target:
            return candidate
    return target


class ParamService:
    """Serves ``store`` as the parameters of ``system_id``/``component_id``.

    ``burst`` PARAM_VALUEs at most per ``interval_s`` seconds on each link while a list
    is being sent. The store's list of parameters must not change afterwards.
    ``emit`` receives a :class:`ParamsChanged` for every set that changed a value, once
    it is stored (default: :attr:`kept`, read by :meth:`take_changed`).
    """

    #: The messages :meth:`receive` acts on (a runner may pass only these).
    HANDLES: ClassVar[tuple[type[Message], ...]] = (
        ParamRequestList,
        ParamRequestRead,
        ParamSet,
    )

    def __init__(
        self,
        store: ParameterStore,
        system_id: int = 1,
        component_id: int = 1,
        *,
        burst: int = 10,
        interval_s: float = 0.01,
        texts: StatusTextSender | None = None,
        emit: EventSink | None = None,
    ) -> None:
        specs = store.specs
        if not specs:
            # Old QGroundControl waits for parameters before it downloads the mission.
            raise ValueError("a vehicle must expose at least one parameter")
        if len(specs) > _MAX_PARAMS:
            raise ValueError(f"{len(specs)} parameters do not fit param_count (uint16)")
        unsupported = sorted({spec.type for spec in specs} - MAV_PARAM_TYPE.keys())
        if unsupported:
            raise ValueError(f"no MAV_PARAM_TYPE for {unsupported}")
        if not 1 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError(f"bad ids {system_id}/{component_id}")
        if burst < 1:
            raise ValueError(f"burst must be at least 1, not {burst}")
        if not (math.isfinite(interval_s) and interval_s > 0):
            raise ValueError(f"interval_s must be positive, not {interval_s}")
        self._store = store
        self._specs: tuple[ParamSpec, ...] = specs
        self._index = {spec.name: i for i, spec in enumerate(specs)}
        self._system_id = system_id
        self._component_id = component_id
        self._burst = burst
        self._interval_s = interval_s
        self._texts = texts or StatusTextSender()
        self._outbox: list[Outgoing] = []
        self._streams: dict[str, _Stream] = {}
        #: The events emitted while no other sink was given.
        self.kept = EventLog()
        self.emit: EventSink = emit or self.kept
        #: Makes the store durable (the vehicle's storage port), or raises StorageError;
        #: None: nothing is stored (a vehicle without a state directory).
        self.persist: Callable[[ParameterStore], None] | None = None
        self._storage_failed = 0
        self._lists = 0
        self._reads = 0
        self._sets = 0
        self._refused = 0
        self._unknown = 0
        self._not_for_us = 0

    @property
    def param_count(self) -> int:
        return len(self._specs)

    @property
    def stats(self) -> ParamStats:
        return ParamStats(
            lists=self._lists,
            reads=self._reads,
            sets=self._sets,
            refused=self._refused,
            unknown=self._unknown,
            not_for_us=self._not_for_us,
            storage_failed=self._storage_failed,
        )

    def take_changed(self) -> bool:
        """True if a PARAM_SET changed (and stored) a value since the last call (of the
        events :attr:`kept`: none when another sink was given)."""
        return bool(self.kept.take(ParamsChanged))

    # -- the Service protocol -------------------------------------------------------

    def receive(self, frame: Frame, link: str, now: float) -> None:
        message = frame.message
        if isinstance(message, ParamRequestList):
            if self._for_us(message.target_system, message.target_component):
                self.handle_param_request_list(link, now)
        elif isinstance(message, ParamRequestRead):
            if self._for_us(message.target_system, message.target_component):
                self.handle_param_request_read(message, link)
        elif isinstance(message, ParamSet) and self._for_us(
            message.target_system, message.target_component
        ):
            self.handle_param_set(message, link, now)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        out, self._outbox = self._outbox, []
        count = len(self._specs)
        for link, stream in list(self._streams.items()):
            if stream.due_s > now:
                continue
            end = min(stream.next_index + self._burst, count)
            out.extend(
                Outgoing(message=self._param_value(i), to=link)
                for i in range(stream.next_index, end)
            )
            if end == count:
                del self._streams[link]
            else:
                stream.next_index = end
                stream.due_s = now + self._interval_s
        return out

    def next_deadline(self) -> float | None:
        return min((stream.due_s for stream in self._streams.values()), default=None)

    def on_timer(self, now: float) -> None:
        """Nothing to do: ``messages_to_send(now)`` sends the bursts that are due."""

    # -- handlers -------------------------------------------------------------------

    def handle_param_request_list(self, link: str, now: float) -> None:
        self._lists += 1
        self._streams[link] = _Stream(next_index=0, due_s=now)

    def handle_param_request_read(self, message: ParamRequestRead, link: str) -> None:
        if message.param_index == -1:
            name = message.param_id.split("\x00", 1)[0]
            index = self._index.get(name)
            label = name
        else:
            in_range = 0 <= message.param_index < len(self._specs)
            index = message.param_index if in_range else None
            label = f"index {message.param_index}"
        if index is None:
            self._unknown += 1
            self._warn(f"Unknown parameter {label}", link)
            return
        self._reads += 1
        self._outbox.append(Outgoing(message=self._param_value(index), to=link))

    def handle_param_set(self, message: ParamSet, link: str, now: float) -> None:
        name = message.param_id.split("\x00", 1)[0]
        index = self._index.get(name)
        if index is None:
            self._unknown += 1
            self._warn(f"Unknown parameter {name}", link)
            return
        before = self._store[name]
        changed = False
        try:
            stored = self._store.coerce(name, _typed_value(message.param_value))
        except ParameterError as error:
            self._refused += 1
            self._warn(str(error), link)
        else:
            self._sets += 1
            changed = stored != before and self._commit(name, stored, before, link)
        self._outbox.append(Outgoing(message=self._param_value(index), to=None))
        if changed:
            self.emit(ParamsChanged(names=(name,)), now)

    def _commit(self, name: str, value: float, before: float, link: str) -> bool:
        """Store ``value`` (checked) and make it durable; on a storage failure put
        ``before`` back, so that the echo and memory say what a restart would load, and
        say False."""
        self._store.set(name, value)
        if self.persist is None:
            return True
        try:
            self.persist(self._store)
        except StorageError as error:
            self._store.set(name, before)
            self._storage_failed += 1
            self._warn(f"{name} not stored: {error}", link, MavSeverity.ERROR)
            return False
        return True

    # -- helpers --------------------------------------------------------------------

    def _for_us(self, target_system: int, target_component: int) -> bool:
        if addressed_to_us(target_system, target_component, self._system_id, self._component_id):
            return True
        self._not_for_us += 1
        return False

    def _param_value(self, index: int) -> ParamValue:
        spec = self._specs[index]
        return ParamValue(
            param_id=spec.name,
            param_value=_float32(self._store[spec.name]),
            param_type=MAV_PARAM_TYPE[spec.type],
            param_count=len(self._specs),
            param_index=index,
        )

    def _warn(self, text: str, link: str, severity: int = MavSeverity.WARNING) -> None:
        for message in self._texts.messages(severity, text):
            self._outbox.append(Outgoing(message=message, to=link))
