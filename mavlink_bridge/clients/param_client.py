"""The ground-station side of the MAVLink parameter protocol, sans-IO.

:class:`ParamClient` keeps the table of one vehicle component's parameters as the
vehicle reports them (name to value, type and index) and runs requests on it, each a
:class:`ParamOp`: ``fetch`` (the whole list), ``read`` (one by name) and ``set`` (whose
echo is the outcome). The retry loop, the target filter and the vehicle's last warning
are :class:`~mavlink_bridge.clients.retry_client.RetryClient`'s.

See docs/architecture.md, the ground-station clients (parameters).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from autopilot.mavlink_enums import MavParamType
from mavlink_bridge.clients.retry_client import RetryClient
from mavlink_bridge.wire.messages import (
    Message,
    ParamRequestList,
    ParamRequestRead,
    ParamSet,
    ParamValue,
    Statustext,
)

__all__ = [
    "GAP_S",
    "MAX_TRIES",
    "PARAM_TYPE_NAMES",
    "READ_BATCH",
    "TIMEOUT_S",
    "Param",
    "ParamClient",
    "ParamOp",
]

#: Seconds without a reply before a read or a set is sent again (MAVProxy's 1 s, a bit more).
TIMEOUT_S = 1.5
#: Silence during a fetch after which the missing indices are asked for.
GAP_S = 0.7
#: Sends of one request before it fails.
MAX_TRIES = 5
#: Missing indices asked for at once.
READ_BATCH = 10

#: MAV_PARAM_TYPE numbers to names (the types parameters may have).
PARAM_TYPE_NAMES = {
    1: "UINT8",
    2: "INT8",
    3: "UINT16",
    4: "INT16",
    5: "UINT32",
    6: "INT32",
    9: "REAL32",
}
_REAL32 = MavParamType.REAL32
#: How old a STATUSTEXT may be to explain a refused set.
REASON_S = 0.5


OpKind = Literal["fetch", "read", "set"]


@dataclass(frozen=True, slots=True, kw_only=True)
class Param:
    """One parameter as the vehicle reported it."""

    name: str
    value: float
    type: int
    index: int


def _f32(value: float) -> float:
    result: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return result


class ParamOp:
    """One request in flight; ``done`` with ``error`` (None: success) and ``value``."""

    def __init__(self, kind: OpKind, name: str, value: float, now: float) -> None:
        self.kind = kind
        self.name = name
        self.sent_value = value
        self.value: float | None = None
        self.done = False
        self.error: str | None = None
        self.tries = 0
        self.due_s = now
        self.progress_s = now

    def finish(self, error: str | None, value: float | None = None) -> None:
        self.done = True
        self.error = error
        self.value = value


class ParamClient(RetryClient[ParamOp]):
    """The parameters of one vehicle component, and the requests about them."""

    HANDLES = (ParamValue, Statustext)

    def __init__(
        self, target_system: int, target_component: int, *, system_id: int, component_id: int
    ) -> None:
        if not 1 <= target_system <= 255 or not 0 <= target_component <= 255:
            raise ValueError(f"bad target {target_system}/{target_component}")
        super().__init__(
            target_system, target_component, system_id=system_id, component_id=component_id
        )
        self.params: dict[str, Param] = {}
        self._by_index: dict[int, str] = {}
        self.count: int | None = None
        self._ops: list[ParamOp] = []

    # -- requests ---------------------------------------------------------------------

    def fetch(self, now: float) -> ParamOp:
        """Ask for the whole list (one fetch at a time: a second one joins the first)."""
        for op in self._ops:
            if op.kind == "fetch":
                return op
        op = ParamOp("fetch", "", math.nan, now)
        self._ops.append(op)
        self._send_list(op, now)
        return op

    def read(self, name: str, now: float) -> ParamOp:
        op = ParamOp("read", _check_name(name), math.nan, now)
        self._ops.append(op)
        self._send_read(op, now)
        return op

    def set(self, name: str, value: float, now: float) -> ParamOp:
        """PARAM_SET ``name`` to ``value``; the type is the one the table knows (else REAL32)."""
        name = _check_name(name)
        if not math.isfinite(value):
            raise ValueError(f"{name}: {value!r} is not a number")
        op = ParamOp("set", name, value, now)
        self._ops.append(op)
        self._send_set(op, now)
        return op

    @property
    def missing(self) -> list[int]:
        count = self.count
        if count is None:
            return []
        return [i for i in range(count) if i not in self._by_index]

    # -- replies ----------------------------------------------------------------------

    def _handle(self, message: Message, link: str, now: float) -> None:
        if isinstance(message, ParamValue):
            self.handle_param_value(message, now)

    def handle_param_value(self, message: ParamValue, now: float) -> None:
        name = message.param_id
        if not name or not math.isfinite(message.param_value):
            return
        if message.param_count not in (0, 65535) and self.count != message.param_count:
            self.count = message.param_count
        index = message.param_index
        if index == 65535:  # ArduPilot's "-1" in answers to reads by name and sets
            known = self.params.get(name)
            index = known.index if known is not None else -1
        param = Param(name=name, value=message.param_value, type=message.param_type, index=index)
        self.params[name] = param
        if index >= 0:
            self._by_index[index] = name
        for op in self._ops:
            if op.done:
                continue
            if op.kind == "fetch":
                op.progress_s = now
                op.tries = 0
                op.due_s = now + GAP_S
                if self.count is not None and not self.missing:
                    op.finish(None)
            elif op.name == name:
                if op.kind == "set" and _f32(op.sent_value) != _f32(message.param_value):
                    op.finish(self._refusal(name, message.param_value, now), message.param_value)
                else:
                    op.finish(None, message.param_value)
        self._ops = [op for op in self._ops if not op.done]

    def _refusal(self, name: str, kept: float, now: float) -> str:
        """Why a set did not take: the value kept, and the vehicle's reason when it gave
        one (a STATUSTEXT naming the parameter just before the echo, as this vehicle and
        ArduPilot send it)."""
        error = f"{name}: the vehicle kept {kept:g}"
        reason = self._reason(now, REASON_S)
        if reason is not None and name in reason:
            error += f" ({reason})"
        return error

    # -- the retries ------------------------------------------------------------------

    def _requests(self) -> Iterable[ParamOp]:
        return self._ops

    def _max_sends(self, request: ParamOp) -> int:
        return MAX_TRIES

    def _resend(self, request: ParamOp, now: float) -> None:
        if request.kind == "fetch":
            missing = self.missing
            if self.count is None:
                self._send_list(request, now)
            elif missing:
                self._send_missing(request, missing, now)
            else:
                request.finish(None)
        elif request.kind == "read":
            self._send_read(request, now)
        else:
            self._send_set(request, now)

    def _expire(self, request: ParamOp, now: float) -> None:
        request.finish(self._timeout_text(request))

    def _prune(self) -> None:
        self._ops = [op for op in self._ops if not op.done]

    def fail_all(self, error: str) -> None:
        """End every request (the vehicle went away)."""
        for op in self._ops:
            op.finish(error)
        self._ops = []

    # -- inside -----------------------------------------------------------------------

    def _timeout_text(self, op: ParamOp) -> str:
        if op.kind == "fetch":
            if self.count is None:
                return f"no reply to PARAM_REQUEST_LIST after {op.tries} tries"
            return f"{len(self.missing)} of {self.count} parameters never arrived"
        return f"{op.name}: no reply after {op.tries} tries"

    def _send_list(self, op: ParamOp, now: float) -> None:
        op.tries += 1
        op.due_s = now + TIMEOUT_S
        request = ParamRequestList(
            target_system=self.target_system, target_component=self.target_component
        )
        self._queue(request)

    def _send_missing(self, op: ParamOp, missing: list[int], now: float) -> None:
        op.tries += 1
        op.due_s = now + GAP_S
        for index in missing[:READ_BATCH]:
            request = ParamRequestRead(
                target_system=self.target_system,
                target_component=self.target_component,
                param_id="",
                param_index=index,
            )
            self._queue(request)

    def _send_read(self, op: ParamOp, now: float) -> None:
        op.tries += 1
        op.due_s = now + TIMEOUT_S
        request = ParamRequestRead(
            target_system=self.target_system,
            target_component=self.target_component,
            param_id=op.name,
            param_index=-1,
        )
        self._queue(request)

    def _send_set(self, op: ParamOp, now: float) -> None:
        op.tries += 1
        op.due_s = now + TIMEOUT_S
        known = self.params.get(op.name)
        request = ParamSet(
            target_system=self.target_system,
            target_component=self.target_component,
            param_id=op.name,
            param_value=op.sent_value,
            param_type=known.type if known is not None else _REAL32,
        )
        self._queue(request)


def _check_name(name: str) -> str:
    if not 0 < len(name) <= 16 or not name.isascii() or not name.isprintable():
        raise ValueError(f"a parameter name is 1-16 printable ASCII characters, not {name!r}")
    return name
