"""What the ground-station clients of one vehicle component share, sans-IO.

:class:`RetryClient` is the :class:`~mavlink_bridge.services.service.Service` shape the
command, parameter and mission clients build on: the target filter, the outbox, one
deadline per request in flight, the resends until a request's sends run out, and the
vehicle's last warning STATUSTEXT as the reason of a refusal.

See docs/architecture.md, the ground-station clients (the shared retry loop).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import ClassVar, Generic, Protocol, TypeVar

from autopilot.mavlink_enums import MavSeverity
from mavlink_bridge.services.service import Outgoing, addressed_to_us
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import Message, Statustext

__all__ = ["SEVERITY_WARNING", "Request", "RetryClient", "printable"]

#: A STATUSTEXT this severe or worse may explain a refusal.
SEVERITY_WARNING = MavSeverity.WARNING


def printable(text: str) -> str:
    """``text`` as one printable ASCII line (anything else a ``?``), trimmed."""
    return "".join(c if " " <= c <= "~" else "?" for c in text).strip()


class Request(Protocol):
    """One request in flight, as the retry loop reads it."""

    @property
    def done(self) -> bool: ...

    @property
    def tries(self) -> int:
        """Sends so far."""
        ...

    @property
    def due_s(self) -> float | None:
        """When it is next due (None: not timed now)."""
        ...


_R = TypeVar("_R", bound=Request)


class RetryClient(Generic[_R]):
    """Requests to one vehicle component and their retries (docs/architecture.md, the clients)."""

    #: The messages :meth:`receive` passes on (STATUSTEXT is kept for reasons if named).
    HANDLES: ClassVar[tuple[type[Message], ...]] = ()

    def __init__(
        self, target_system: int, target_component: int, *, system_id: int, component_id: int
    ) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self._system_id = system_id
        self._component_id = component_id
        self._outbox: list[Outgoing] = []
        self._warning: tuple[str, float] | None = None  # the target's last warning, when

    # -- the Service shape ------------------------------------------------------------

    def receive(self, frame: Frame, link: str, now: float) -> None:
        message = frame.message
        if not isinstance(message, self.HANDLES):
            return  # telemetry and heartbeats: nothing to do with the requests
        if not self._from_target(frame):
            self._foreign(message)
            return
        if isinstance(message, Statustext):
            if message.severity <= SEVERITY_WARNING:
                text = printable(message.text)
                self._warning = (text, now)
                self._on_warning(text, now)
            return
        self._handle(message, link, now)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        out, self._outbox = self._outbox, []
        return out

    def next_deadline(self) -> float | None:
        dues = [r.due_s for r in self._requests() if not r.done and r.due_s is not None]
        return min(dues, default=None)

    def on_timer(self, now: float) -> None:
        for request in list(self._requests()):
            due = request.due_s
            if not request.done and due is not None and now >= due:
                self._on_due(request, now)
        self._prune()

    # -- the retry shape --------------------------------------------------------------

    def _on_due(self, request: _R, now: float) -> None:
        """A request whose deadline came: sent again, or given up once out of sends."""
        if request.tries >= self._max_sends(request):
            self._expire(request, now)
        else:
            self._resend(request, now)

    # -- what a client says -----------------------------------------------------------

    def _requests(self) -> Iterable[_R]:
        raise NotImplementedError

    def _max_sends(self, request: _R) -> int:
        raise NotImplementedError

    def _resend(self, request: _R, now: float) -> None:
        raise NotImplementedError

    def _expire(self, request: _R, now: float) -> None:
        raise NotImplementedError

    def _handle(self, message: Message, link: str, now: float) -> None:
        """A message of ``HANDLES`` (not a STATUSTEXT) from the target."""
        raise NotImplementedError

    def _foreign(self, message: Message) -> None:
        """A message of ``HANDLES`` from someone else (ignored by default)."""

    def _on_warning(self, text: str, now: float) -> None:
        """A STATUSTEXT of warning or worse from the target (kept by default)."""

    def _prune(self) -> None:
        """After the timers ran: forget requests that ended (nothing by default)."""

    # -- for the clients --------------------------------------------------------------

    def _queue(self, message: Message, to: str | None = None) -> None:
        """Send ``message`` (on link ``to``; None: on every link)."""
        self._outbox.append(Outgoing(message=message, to=to))

    def _reason(self, now: float, within_s: float) -> str | None:
        """The target's last warning if it came within ``within_s`` of ``now``."""
        warning = self._warning
        if warning is not None and now - warning[1] <= within_s:
            return warning[0]
        return None

    def _from_target(self, frame: Frame) -> bool:
        return frame.src_system == self.target_system and (
            self.target_component == 0 or frame.src_component == self.target_component
        )

    def _addressed_to_us(self, target_system: int, target_component: int) -> bool:
        return addressed_to_us(target_system, target_component, self._system_id, self._component_id)
