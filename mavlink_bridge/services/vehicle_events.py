"""What the protocol services tell the vehicle: small typed events, applied in one place.

A service that changes the vehicle and needs no answer from it (a parameter stored, a
plan committed, a "go to" item, MISSION_SET_CURRENT) emits one of these through its
``emit`` sink at the moment the change is accepted, with the ``now`` it happened at;
the node's :meth:`~mavlink_bridge.node.vehicle_node.VehicleNode.apply` is that sink, so the
vehicle takes each event as it happens, in order. A service used on its own keeps what
it emits in an :class:`EventLog` (its default sink). The flow is in
docs/architecture.md (the MAVLink bridge).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from autopilot.mavlink_enums import MavMissionType
from autopilot.mission import Mission, MissionItem

__all__ = [
    "EventLog",
    "EventSink",
    "GuidedTarget",
    "ParamsChanged",
    "PlanCommitted",
    "SetCurrent",
    "VehicleEvent",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class ParamsChanged:
    """Parameters whose new values are in the store (and stored, with a storage port)."""

    names: tuple[str, ...]


@dataclass(frozen=True, slots=True, kw_only=True)
class PlanCommitted:
    """A complete, validated plan of ``mission_type`` replaced the one in use (stored)."""

    mission_type: MavMissionType
    plan: Mission


@dataclass(frozen=True, slots=True, kw_only=True)
class GuidedTarget:
    """A "go to" item (MISSION_ITEM(_INT) with current 2), checked; global frame."""

    item: MissionItem

    @property
    def lat_deg(self) -> float:
        return self.item.x

    @property
    def lon_deg(self) -> float:
        return self.item.y


@dataclass(frozen=True, slots=True, kw_only=True)
class SetCurrent:
    """MISSION_SET_CURRENT asked for item ``seq``; the vehicle decides."""

    seq: int


VehicleEvent = ParamsChanged | PlanCommitted | GuidedTarget | SetCurrent
#: Where a service sends its events: ``sink(event, now)``.
EventSink = Callable[[VehicleEvent, float], None]

_E = TypeVar("_E", ParamsChanged, PlanCommitted, GuidedTarget, SetCurrent)


class EventLog:
    """A sink that keeps the events, oldest first, for a service read on its own."""

    __slots__ = ("_events",)

    def __init__(self) -> None:
        self._events: list[VehicleEvent] = []

    def __call__(self, event: VehicleEvent, now: float) -> None:
        self._events.append(event)

    def take(self, kind: type[_E]) -> list[_E]:
        """The events of ``kind`` kept so far, oldest first; they are kept no longer."""
        taken = [event for event in self._events if isinstance(event, kind)]
        if taken:
            self._events = [event for event in self._events if not isinstance(event, kind)]
        return taken
