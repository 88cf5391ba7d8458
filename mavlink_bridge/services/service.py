"""The shape every MAVLink service has: sans-IO, message in, messages out, one deadline.

Theory of operation
-------------------
A service (parameters, missions, commands, heartbeat, telemetry) is a state
machine that never touches a socket or a clock. The runner, which owns the
links, calls:

- ``receive(frame, link, now)`` for every decoded frame, with the name of the
  link it arrived on (replies go back on that link);
- ``messages_to_send(now)`` after every call, and sends what it returns;
- ``next_deadline()`` to learn when the service next needs ``on_timer``
  (``None``: not until something arrives), and ``on_timer(now)`` then.

Each service declares the message types it handles (``HANDLES``), so that a
runner can hand a frame only to the services that want it. Timeouts and losses
are tested by not delivering a frame and jumping ``now`` to the next deadline.
Services filter frames addressed to someone else themselves, with
:func:`addressed_to_us`. A service that changes the vehicle without waiting for
an answer (parameters, missions) emits what it accepted as an event of
:mod:`mavlink_bridge.services.vehicle_events` through its ``emit`` sink, at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol

from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import Message


@dataclass(frozen=True, slots=True, kw_only=True)
class Outgoing:
    """A message to send: on the link ``to``, or on every link when ``to`` is None."""

    message: Message
    to: str | None = None


class Service(Protocol):
    #: The message types ``receive`` acts on; a runner may hand it only those.
    HANDLES: ClassVar[tuple[type[Message], ...]]

    def receive(self, frame: Frame, link: str, now: float) -> None: ...
    def messages_to_send(self, now: float) -> list[Outgoing]: ...
    def next_deadline(self) -> float | None: ...
    def on_timer(self, now: float) -> None: ...


def addressed_to_us(
    target_system: int, target_component: int, system_id: int, component_id: int
) -> bool:
    """MAVLink addressing: 0 is everyone, otherwise it must be our id."""
    return target_system in (0, system_id) and target_component in (0, component_id)
