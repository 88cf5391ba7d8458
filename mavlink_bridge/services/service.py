"""The shape every MAVLink service has: sans-IO, message in, messages out, one deadline.

:class:`Service` is that shape (``HANDLES``, ``receive(frame, link, now)``,
``messages_to_send(now)``, ``next_deadline()``, ``on_timer(now)``), :class:`Outgoing` a
message to send on one link or every link, and :func:`addressed_to_us` the addressing
test every service applies to the frames it handles.

See docs/architecture.md, the service shape.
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
