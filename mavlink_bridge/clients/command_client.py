"""The ground-station side of the MAVLink command protocol, sans-IO.

:class:`CommandClient` sends COMMAND_LONG and COMMAND_INT to one vehicle component,
retries them and matches each COMMAND_ACK to its command; each command is a
:class:`CommandOp` that ends ``done`` with the MAV_RESULT and one line of error. The
retry loop, the target filter and the vehicle's last warning are
:class:`~mavlink_bridge.clients.retry_client.RetryClient`'s.

See docs/architecture.md, the ground-station clients (commands).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace

from autopilot.mavlink_enums import MavResult
from mavlink_bridge.clients.retry_client import RetryClient
from mavlink_bridge.wire.messages import CommandAck, CommandInt, CommandLong, Message, Statustext

__all__ = [
    "IN_PROGRESS_S",
    "MAX_TRIES",
    "RESULT_NAMES",
    "TIMEOUT_S",
    "CommandClient",
    "CommandOp",
]

TIMEOUT_S = 1.0
MAX_TRIES = 3
IN_PROGRESS_S = 3.0
#: How long a STATUSTEXT explains a refusal (before or after the ACK).
REASON_S = 0.3

RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
_ACCEPTED = MavResult.ACCEPTED
_IN_PROGRESS = MavResult.IN_PROGRESS


class CommandOp:
    """One command in flight."""

    def __init__(self, message: CommandLong | CommandInt, now: float) -> None:
        self.message = message
        self.command = message.command
        self.tries = 0
        self.due_s = now
        self.done = False
        self.result: int | None = None
        self.error: str | None = None
        self._refused_s: float | None = None  # refused: waiting this long for a reason
        self._refusal: tuple[int, str] = (0, "")

    def finish(self, result: int | None, error: str | None) -> None:
        self.done = True
        self.result = result
        self.error = error


class CommandClient(RetryClient[CommandOp]):
    """Commands to one vehicle component and their ACKs (docs/architecture.md, the clients)."""

    HANDLES = (CommandAck, Statustext)

    def __init__(
        self, target_system: int, target_component: int, *, system_id: int, component_id: int
    ) -> None:
        super().__init__(
            target_system, target_component, system_id=system_id, component_id=component_id
        )
        self._ops: dict[int, CommandOp] = {}

    def long(self, command: int, now: float, *params: float) -> CommandOp:
        """COMMAND_LONG ``command`` with up to seven params (the rest 0)."""
        if len(params) > 7:
            raise ValueError("COMMAND_LONG has seven params")
        p = [*params, *([0.0] * (7 - len(params)))]
        message = CommandLong(
            target_system=self.target_system,
            target_component=self.target_component,
            command=command,
            confirmation=0,
            param1=p[0],
            param2=p[1],
            param3=p[2],
            param4=p[3],
            param5=p[4],
            param6=p[5],
            param7=p[6],
        )
        return self._start(message, now)

    def int_(
        self,
        command: int,
        now: float,
        *,
        frame: int,
        params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        x: int = 0,
        y: int = 0,
        z: float = 0.0,
    ) -> CommandOp:
        """COMMAND_INT ``command`` (x/y degE7 in the global frames)."""
        message = CommandInt(
            target_system=self.target_system,
            target_component=self.target_component,
            frame=frame,
            command=command,
            current=0,
            autocontinue=0,
            param1=params[0],
            param2=params[1],
            param3=params[2],
            param4=params[3],
            x=x,
            y=y,
            z=z,
        )
        return self._start(message, now)

    def _start(self, message: CommandLong | CommandInt, now: float) -> CommandOp:
        op = CommandOp(message, now)
        if message.command in self._ops:
            op.finish(None, f"command {message.command} is already waiting for its answer")
            return op
        self._ops[message.command] = op
        self._send(op, now)
        return op

    # -- replies ----------------------------------------------------------------------

    def _handle(self, message: Message, link: str, now: float) -> None:
        if isinstance(message, CommandAck):
            self.handle_command_ack(message, now)

    def _on_warning(self, text: str, now: float) -> None:
        """A refusal waiting for its reason takes this one."""
        for op in list(self._ops.values()):
            if op._refused_s is not None and now - op._refused_s <= REASON_S:
                result, name = op._refusal
                op.finish(result, f"{name} ({text})")
                self._end(op)

    def handle_command_ack(self, message: CommandAck, now: float) -> None:
        op = self._ops.get(message.command)
        if op is None or op._refused_s is not None:
            return
        # ArduPilot fills the ACK's target fields; older vehicles leave them 0.
        if not self._addressed_to_us(message.target_system, message.target_component):
            return
        if message.result == _IN_PROGRESS:
            op.due_s = now + IN_PROGRESS_S
            return
        if message.result == _ACCEPTED:
            op.finish(_ACCEPTED, None)
            self._end(op)
            return
        name = RESULT_NAMES.get(message.result, f"result {message.result}")
        reason = self._reason(now, REASON_S)
        if reason is not None:
            op.finish(message.result, f"{name} ({reason})")
            self._end(op)
        else:  # wait a moment for the vehicle's reason
            op._refused_s = now
            op._refusal = (message.result, name)
            op.due_s = now + REASON_S

    # -- the retries ------------------------------------------------------------------

    def _requests(self) -> Iterable[CommandOp]:
        return self._ops.values()

    def _on_due(self, request: CommandOp, now: float) -> None:
        if request._refused_s is not None:  # no reason came: the refusal as it was
            request.finish(*request._refusal)
            self._end(request)
        else:
            super()._on_due(request, now)

    def _max_sends(self, request: CommandOp) -> int:
        return MAX_TRIES

    def _resend(self, request: CommandOp, now: float) -> None:
        self._send(request, now)

    def _expire(self, request: CommandOp, now: float) -> None:
        request.finish(None, f"no answer after {request.tries} tries")
        self._end(request)

    def fail_all(self, error: str) -> None:
        for op in list(self._ops.values()):
            op.finish(None, error)
        self._ops.clear()

    # -- inside -----------------------------------------------------------------------

    def _end(self, op: CommandOp) -> None:
        op.done = True
        if self._ops.get(op.command) is op:
            del self._ops[op.command]

    def _send(self, op: CommandOp, now: float) -> None:
        message = op.message
        if isinstance(message, CommandLong) and op.tries > 0:
            message = replace(message, confirmation=min(op.tries, 255))
        op.tries += 1
        op.due_s = now + TIMEOUT_S
        self._queue(message)
