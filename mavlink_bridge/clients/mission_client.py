"""The ground-station side of the MAVLink mission protocol: upload and download, sans-IO.

:class:`MissionUploader` and :class:`MissionDownloader` are one transfer each, with the
:class:`~mavlink_bridge.services.service.Service` shape, to one vehicle component; each
ends ``done`` with ``result`` (the :class:`~autopilot.mission.Mission` moved) or
``error`` (one line saying why). Items cross the wire through the vehicle's own
conversion (:mod:`mavlink_bridge.services.mission_service`); the retries are
:class:`~mavlink_bridge.clients.retry_client.RetryClient`'s.

See docs/architecture.md, the ground-station clients (missions).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import ClassVar

from autopilot.mavlink_enums import MavSeverity
from autopilot.mission import Mission, MissionError, MissionItem
from mavlink_bridge.clients.retry_client import RetryClient
from mavlink_bridge.services.mission_service import (
    MissionResult,
    as_ardupilot_sends,
    item_from_wire,
    item_to_wire,
)
from mavlink_bridge.services.service import Outgoing
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    Message,
    MissionAck,
    MissionCount,
    MissionRequest,
    MissionRequestInt,
    MissionRequestList,
    Statustext,
)
from mavlink_bridge.wire.messages import MissionItem as MissionItemMsg
from mavlink_bridge.wire.messages import MissionItemInt as MissionItemIntMsg

__all__ = [
    "MAX_TRIES",
    "MAX_TRIES_ANSWERED",
    "PLAN_NAMES",
    "STATUSTEXT_GRACE_S",
    "TIMEOUT_S",
    "MissionDownloader",
    "MissionUploader",
    "Progress",
    "result_name",
]

#: Seconds without a reply before the last message is sent again (QGroundControl's).
TIMEOUT_S = 1.5
#: Sends of the first message without a reply before the transfer fails (QGroundControl's).
MAX_TRIES = 5
#: Sends of one message without progress once the vehicle has answered in the transfer.
MAX_TRIES_ANSWERED = 15
#: MAV_MISSION_TYPE names, as the commands print them.
PLAN_NAMES = {0: "mission", 1: "fence", 2: "rally"}

# Every MAV_MISSION_RESULT (MissionResult lists only the ones the vehicle sends).
_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "ERROR",
    2: "UNSUPPORTED_FRAME",
    3: "UNSUPPORTED",
    4: "NO_SPACE",
    5: "INVALID",
    6: "INVALID_PARAM1",
    7: "INVALID_PARAM2",
    8: "INVALID_PARAM3",
    9: "INVALID_PARAM4",
    10: "INVALID_PARAM5_X",
    11: "INVALID_PARAM6_Y",
    12: "INVALID_PARAM7",
    13: "INVALID_SEQUENCE",
    14: "DENIED",
    15: "OPERATION_CANCELLED",
}
_GCS_SYSTEM = 255
_GCS_COMPONENT = 190
_MAV_SEVERITY_WARNING = MavSeverity.WARNING

#: How long a refusal waits for the STATUSTEXT that says why (and how old one may be).
STATUSTEXT_GRACE_S = 0.25

_Reply = (
    MissionRequestInt
    | MissionRequest
    | MissionAck
    | MissionCount
    | MissionItemIntMsg
    | MissionItemMsg
)
_REPLIES = (
    MissionRequestInt,
    MissionRequest,
    MissionAck,
    MissionCount,
    MissionItemIntMsg,
    MissionItemMsg,
)


def result_name(code: int) -> str:
    """The MAV_MISSION_RESULT name of ``code`` (``"result 42"`` for an unknown one)."""
    return _RESULT_NAMES.get(code, f"result {code}")


@dataclass(frozen=True, slots=True, kw_only=True)
class Progress:
    """Items moved so far out of ``total`` (``None`` until a download learns the count)."""

    items: int
    total: int | None


def _check_ids(
    target_system: int, target_component: int, system_id: int, component_id: int
) -> None:
    if not 1 <= target_system <= 255 or not 0 <= target_component <= 255:
        raise ValueError(f"bad target {target_system}/{target_component}")
    if not 1 <= system_id <= 255 or not 0 <= component_id <= 255:
        raise ValueError(f"bad own ids {system_id}/{component_id}")


def _check_timing(timeout_s: float, max_tries: int, max_tries_answered: int) -> None:
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise ValueError(f"timeout_s must be positive, not {timeout_s!r}")
    if max_tries < 1:
        raise ValueError(f"max_tries must be at least 1, not {max_tries!r}")
    if max_tries_answered < 1:
        raise ValueError(f"max_tries_answered must be at least 1, not {max_tries_answered!r}")


class _Transfer(RetryClient["_Transfer"]):
    """What both directions share: the plan type, the replies' checks, the two budgets,
    the end. The transfer is its own one request (:class:`RetryClient` retries it)."""

    #: The messages :meth:`receive` acts on.
    HANDLES: ClassVar[tuple[type[Message], ...]] = (*_REPLIES, Statustext)

    def __init__(
        self,
        mission_type: int,
        target_system: int,
        target_component: int,
        now: float,
        *,
        system_id: int,
        component_id: int,
        timeout_s: float,
        max_tries: int,
        max_tries_answered: int,
        link: str | None,
    ) -> None:
        _check_ids(target_system, target_component, system_id, component_id)
        _check_timing(timeout_s, max_tries, max_tries_answered)
        if mission_type not in PLAN_NAMES:
            raise ValueError(f"unknown plan type {mission_type!r}")
        super().__init__(
            target_system, target_component, system_id=system_id, component_id=component_id
        )
        self.mission_type = mission_type
        self._timeout_s = timeout_s
        self._max_tries = max_tries
        self._max_tries_answered = max_tries_answered
        self._answered = False  # the vehicle has answered in this transfer
        self._link = link
        self._last: Message | None = None
        self.tries = 0  # sends of the last message
        self.due_s: float | None = now + timeout_s  # when it is sent again (None: never)
        self._done = False
        self._error: str | None = None
        self._refused: str | None = None  # a refusal waiting for its STATUSTEXT
        self._ignored = 0

    # -- what the shell reads ---------------------------------------------------------

    @property
    def done(self) -> bool:
        return self._done

    @property
    def error(self) -> str | None:
        """Why the transfer failed (one line), or None."""
        return self._error

    @property
    def ignored(self) -> int:
        """Frames ignored: other senders, other addressees, other plan types, bad replies."""
        return self._ignored

    # -- replies (the Service shape is RetryClient's) ----------------------------------

    def _foreign(self, message: Message) -> None:
        if not self._done and not isinstance(message, Statustext):
            self._ignored += 1

    def _handle(self, message: Message, link: str, now: float) -> None:
        if self._done or not isinstance(message, _REPLIES):
            return
        if (
            not self._addressed_to_us(message.target_system, message.target_component)
            or message.mission_type != self.mission_type
            or self._refused is not None
        ):
            self._ignored += 1
            return
        self._link = link
        if self._reply(message, now):
            self._answered = True
        else:
            self._ignored += 1

    def _on_warning(self, text: str, now: float) -> None:
        if not self._done and self._refused is not None:
            self._finish(f"{self._refused} ({text})")

    # -- the retries ------------------------------------------------------------------

    def _requests(self) -> tuple[_Transfer, ...]:
        return () if self._done else (self,)

    def _on_due(self, request: _Transfer, now: float) -> None:
        if self._refused is not None:
            self._finish(self._refused)  # no STATUSTEXT came to explain it
        else:
            super()._on_due(request, now)

    def _max_sends(self, request: _Transfer) -> int:
        return self._tries_limit

    def _resend(self, request: _Transfer, now: float) -> None:
        if self._last is None:
            self._give_up(now)
            return
        self.tries += 1
        self.due_s = now + self._timeout_s
        self._queue(self._last, self._link)

    def _expire(self, request: _Transfer, now: float) -> None:
        self._give_up(now)

    # -- for the two directions -------------------------------------------------------

    def _reply(self, message: _Reply, now: float) -> bool:
        """Handle a reply of the transfer; False if it was not one that fits (ignored)."""
        raise NotImplementedError

    def _give_up(self, now: float) -> None:
        raise NotImplementedError

    @property
    def _tries_limit(self) -> int:
        return self._max_tries_answered if self._answered else self._max_tries

    def _send(self, message: Message, now: float) -> None:
        """Send ``message`` in answer to progress: the one to repeat on timeout, tries anew."""
        self._last = message
        self.tries = 1
        self.due_s = now + self._timeout_s
        self._queue(message, self._link)

    def _ack(self, result: int) -> None:
        ack = MissionAck(
            target_system=self.target_system,
            target_component=self.target_component,
            type=result,
            mission_type=self.mission_type,
        )
        self._queue(ack, self._link)

    def _finish(self, error: str | None) -> None:
        self._done = True
        self._error = error
        self.due_s = None

    def _refuse(self, what: str, code: int, now: float) -> None:
        """Fail with ``code``'s name and the vehicle's reason (a STATUSTEXT) if it gives one.

        The vehicle may send its STATUSTEXT just before the ACK or just after it: one seen
        up to ``STATUSTEXT_GRACE_S`` before counts, else one is waited for that long.
        """
        error = f"{what}: {result_name(code)}"
        reason = self._reason(now, STATUSTEXT_GRACE_S)
        if reason is not None:
            self._finish(f"{error} ({reason})")
            return
        self._refused = error
        self.due_s = now + STATUSTEXT_GRACE_S


class MissionUploader(_Transfer):
    """Uploads ``mission`` as plan ``mission_type`` (0 mission, 1 fence, 2 rally).

    The MISSION_COUNT is queued at once (``now``). ``system_id``/``component_id`` are
    ours (replies addressed elsewhere are ignored); the defaults are QGroundControl's.
    Messages go on ``link`` (None: every link) until the vehicle is heard, then on the
    link it was last heard on.
    """

    def __init__(
        self,
        mission: Mission,
        mission_type: int,
        target_system: int,
        target_component: int,
        now: float,
        *,
        system_id: int = _GCS_SYSTEM,
        component_id: int = _GCS_COMPONENT,
        timeout_s: float = TIMEOUT_S,
        max_tries: int = MAX_TRIES,
        max_tries_answered: int = MAX_TRIES_ANSWERED,
        link: str | None = None,
    ) -> None:
        super().__init__(
            mission_type,
            target_system,
            target_component,
            now,
            system_id=system_id,
            component_id=component_id,
            timeout_s=timeout_s,
            max_tries=max_tries,
            max_tries_answered=max_tries_answered,
            link=link,
        )
        self._mission = mission
        self._highest_sent = -1
        self._last_item_sends = 0  # a request repeated by the link is answered each time
        #: Items sent for late copies of earlier requests after the last item had gone.
        self._sent_after_last = 0
        self._result: Mission | None = None
        self._verify: MissionDownloader | None = None  # reading back after a lost ACK
        count = MissionCount(
            target_system=target_system,
            target_component=target_component,
            count=len(mission),
            mission_type=mission_type,
        )
        self._send(count, now)

    @property
    def result(self) -> Mission | None:
        """The mission uploaded, once the vehicle accepted it."""
        return self._result

    @property
    def progress(self) -> Progress:
        total = len(self._mission)
        items = total if self._result is not None else self._highest_sent + 1
        return Progress(items=items, total=total)

    # While reading back, the downloader inside does the talking.

    def receive(self, frame: Frame, link: str, now: float) -> None:
        verify = self._verify
        if verify is None:
            super().receive(frame, link, now)
            return
        verify.receive(frame, link, now)
        self._check_verified()

    def messages_to_send(self, now: float) -> list[Outgoing]:
        out = super().messages_to_send(now)
        if self._verify is not None:
            out += self._verify.messages_to_send(now)
        return out

    def next_deadline(self) -> float | None:
        if self._verify is not None and not self._done:
            return self._verify.next_deadline()
        return super().next_deadline()

    def on_timer(self, now: float) -> None:
        verify = self._verify
        if verify is None:
            super().on_timer(now)
            return
        verify.on_timer(now)
        self._check_verified()

    def _check_verified(self) -> None:
        verify = self._verify
        if verify is None or not verify.done or self._done:
            return
        got = verify.result
        if got is None:
            self._finish(f"final ACK lost, and reading the plan back failed: {verify.error}")
        elif _same_plan(self._mission, got, self.mission_type):
            self._result = self._mission
            self._finish(None)
        else:
            self._finish("final ACK lost, and the vehicle does not hold the plan sent")

    def _reply(self, message: _Reply, now: float) -> bool:
        if isinstance(message, MissionRequestInt | MissionRequest):
            return self.handle_mission_request(message, now)
        if isinstance(message, MissionAck):
            return self.handle_mission_ack(message, now)
        return False

    def handle_mission_request(
        self, message: MissionRequestInt | MissionRequest, now: float
    ) -> bool:
        seq = message.seq
        if not 0 <= seq < len(self._mission):
            return False
        self._highest_sent = max(self._highest_sent, seq)
        if seq == len(self._mission) - 1:
            self._last_item_sends += 1
        elif self._last_item_sends:
            self._sent_after_last += 1
        item = item_to_wire(
            self._mission.items[seq],
            seq=seq,
            mission_type=self.mission_type,
            current=False,
            target_system=self.target_system,
            target_component=self.target_component,
        )
        self._send(item, now)  # repeats too: the vehicle is alive, it just lost one
        return True

    def handle_mission_ack(self, message: MissionAck, now: float) -> bool:
        last_sent_again = self._highest_sent + 1 == len(self._mission) and (
            self.tries > 1 or self._last_item_sends > 1 or self._sent_after_last > 0
        )
        if message.type == MissionResult.ERROR and last_sent_again:
            # The answer to an item sent after the last one had gone (the last again, by
            # our timer or for a request the link repeated; an earlier one, for a late
            # copy of its request): the upload ended, its ACK was lost.
            self._verify = MissionDownloader(
                self.mission_type,
                self.target_system,
                self.target_component,
                now,
                system_id=self._system_id,
                component_id=self._component_id,
                timeout_s=self._timeout_s,
                max_tries=self._max_tries_answered,
                max_tries_answered=self._max_tries_answered,
                link=self._link,
            )
            self.due_s = None
            return True
        if message.type != MissionResult.ACCEPTED:
            self._refuse("vehicle refused the upload", message.type, now)
            return True
        if self._highest_sent + 1 < len(self._mission):
            sent = self._highest_sent + 1
            self._finish(
                f"vehicle acknowledged after requesting {sent} of {len(self._mission)} items"
            )
            return True
        self._result = self._mission
        self._finish(None)
        return True

    def _give_up(self, now: float) -> None:
        if self._highest_sent < 0:
            what = "no reply to MISSION_COUNT"
        else:
            what = f"no reply after item {self._highest_sent}"
        self._ack(MissionResult.OPERATION_CANCELLED)
        self._finish(f"{what} after {self._tries_limit} tries")


def _same_plan(sent: Mission, got: Mission, mission_type: int) -> bool:
    """Whether ``got`` (read back) is ``sent`` as the vehicle sends it back: item 0 of a
    mission (its home) not compared, numbers as the wire carries them."""
    if len(sent) != len(got):
        return False
    first = 1 if mission_type == 0 else 0
    for seq in range(first, len(sent)):
        ours = _wire(as_ardupilot_sends(sent.items[seq], mission_type), seq, mission_type)
        theirs = _wire(got.items[seq], seq, mission_type)
        if ours != theirs:
            return False
    return True


def _wire(item: MissionItem, seq: int, mission_type: int) -> tuple[float | int, ...]:
    """An item's fields as a MISSION_ITEM_INT carries them (float32, degE7)."""
    m = item_to_wire(
        item, seq=seq, mission_type=mission_type, current=False, target_system=1, target_component=1
    )
    floats = struct.unpack("<5f", struct.pack("<5f", m.param1, m.param2, m.param3, m.param4, m.z))
    # NaN ("unset") equals itself here; an infinity is never stored, so it stands for it.
    same_nan = (math.inf if math.isnan(f) else f for f in floats)
    return (m.frame, m.command, m.autocontinue, m.x, m.y, *same_nan)


class MissionDownloader(_Transfer):
    """Downloads plan ``mission_type`` (0 mission, 1 fence, 2 rally) into ``result``.

    MISSION_REQUEST_LIST is queued at once (``now``). Ids as for :class:`MissionUploader`.
    """

    def __init__(
        self,
        mission_type: int,
        target_system: int,
        target_component: int,
        now: float,
        *,
        system_id: int = _GCS_SYSTEM,
        component_id: int = _GCS_COMPONENT,
        timeout_s: float = TIMEOUT_S,
        max_tries: int = MAX_TRIES,
        max_tries_answered: int = MAX_TRIES_ANSWERED,
        link: str | None = None,
    ) -> None:
        super().__init__(
            mission_type,
            target_system,
            target_component,
            now,
            system_id=system_id,
            component_id=component_id,
            timeout_s=timeout_s,
            max_tries=max_tries,
            max_tries_answered=max_tries_answered,
            link=link,
        )
        self._count: int | None = None
        self._error_seq: int | None = None  # the item an ERROR answered, asked again
        self._items: list[MissionItem] = []
        self._result: Mission | None = None
        request = MissionRequestList(
            target_system=target_system,
            target_component=target_component,
            mission_type=mission_type,
        )
        self._send(request, now)

    @property
    def result(self) -> Mission | None:
        """The mission downloaded (item 0 is home for a mission), once complete."""
        return self._result

    @property
    def progress(self) -> Progress:
        return Progress(items=len(self._items), total=self._count)

    def _reply(self, message: _Reply, now: float) -> bool:
        if isinstance(message, MissionCount):
            return self.handle_mission_count(message, now)
        if isinstance(message, MissionItemIntMsg | MissionItemMsg):
            return self.handle_mission_item(message, now)
        if isinstance(message, MissionAck):
            return self.handle_mission_ack(message, now)
        return False

    def handle_mission_count(self, message: MissionCount, now: float) -> bool:
        if self._count is not None:
            # The answer to a repeated REQUEST_LIST: harmless if it agrees.
            return message.count == self._count
        self._count = message.count
        self._request_next(now)
        return True

    def handle_mission_item(self, message: MissionItemIntMsg | MissionItemMsg, now: float) -> bool:
        count = self._count
        if count is None or message.seq != len(self._items):
            return False  # before the count, or a stale duplicate of an earlier request
        try:
            item = item_from_wire(message)
        except MissionError as error:
            self._ack(MissionResult.UNSUPPORTED_FRAME)
            self._finish(f"vehicle sent an unreadable item: {error}")
            return True
        self._items.append(item)
        self._request_next(now)
        return True

    def handle_mission_ack(self, message: MissionAck, now: float) -> bool:
        if message.type == MissionResult.ACCEPTED:
            return False  # no ACCEPTED belongs in a download
        if message.type == MissionResult.ERROR:
            if self._count is None:
                return False  # an upload's stale answer: never one to MISSION_REQUEST_LIST
            seq = len(self._items)
            if self._error_seq != seq:
                self._error_seq = seq  # maybe stale too: a real refusal says it again
                self._request_next(now)
                return True
        self._refuse("vehicle refused the download", message.type, now)
        return True

    def _request_next(self, now: float) -> None:
        count = self._count
        assert count is not None
        seq = len(self._items)
        if seq < count:
            request = MissionRequestInt(
                target_system=self.target_system,
                target_component=self.target_component,
                seq=seq,
                mission_type=self.mission_type,
            )
            self._send(request, now)
            return
        try:
            mission = Mission.from_items(self._items)
        except MissionError as error:
            self._ack(MissionResult.INVALID)
            self._finish(f"vehicle sent a list that cannot be stored: {error}")
            return
        self._ack(MissionResult.ACCEPTED)
        self._result = mission
        self._finish(None)

    def _give_up(self, now: float) -> None:
        if self._count is None:
            what = "no reply to MISSION_REQUEST_LIST"
        else:
            what = f"no item {len(self._items)} of {self._count}"
        self._finish(f"{what} after {self._tries_limit} tries")
