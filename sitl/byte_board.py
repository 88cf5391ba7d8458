"""A board that speaks the board protocol, in this process, behind the companion's link.

Theory of operation
-------------------
The simulated board over the protocol (:class:`sitl.protocol_board.ProtocolBoard`) and
the compiled firmware under the emulator (:class:`sitl.firmware_board.FirmwareBoard`)
are both a :class:`ByteBoard`: bytes in (the companion's, on the board's UART0), bytes
out, and a world stepped by ``advance``. :class:`LocalBoard` joins one to a
:class:`~mavlink_bridge.board.board_link.BoardLink` in the same process, so the shell drives
the link exactly as it drives a board on a serial port: the link's commands are
written to the board at once, and what the board sent during a step reaches the link
stamped with the board's clock at the end of the step (in this process both clocks
are the simulated time). :class:`FaultyWire` stands between the two when a test cuts
the wire in one direction or the other (the failsafe matrix's board-link faults).
"""

from __future__ import annotations

from typing import Protocol

from mavlink_bridge.board.board_link import BoardLink
from sitl.board import LinkFaults


class ByteBoard(Protocol):
    @property
    def time_s(self) -> float: ...
    def write(self, data: bytes) -> None: ...
    def advance(self, dt_s: float) -> None: ...
    def read(self) -> bytes: ...
    def close(self) -> None:
        """Stop whatever runs the board (a child process); nothing for a pure one."""
        ...


class LocalBoard:
    def __init__(self, board: ByteBoard, link: BoardLink) -> None:
        self.board = board
        self.link = link
        link.attach(self._write)

    def _write(self, data: bytes) -> bool:
        self.board.write(data)
        return True

    def advance(self, dt_s: float) -> None:
        """Step the board's world; what it said meanwhile goes to the link."""
        board = self.board
        board.advance(dt_s)
        data = board.read()
        if data:
            self.link.receive(data, board.time_s)


class FaultyWire:
    """A byte-speaking board behind a wire whose directions :attr:`faults` can cut.

    What the board sends while ``reports_lost`` is lost (read, then dropped); what the
    companion writes while ``commands_lost`` never reaches the board.
    """

    def __init__(self, board: ByteBoard, faults: LinkFaults | None = None) -> None:
        self.board = board
        self.faults = faults or LinkFaults()
        #: Bytes dropped, each way.
        self.reports_dropped_bytes = 0
        self.commands_dropped_bytes = 0

    @property
    def time_s(self) -> float:
        return self.board.time_s

    def write(self, data: bytes) -> None:
        if self.faults.commands_lost:
            self.commands_dropped_bytes += len(data)
            return
        self.board.write(data)

    def advance(self, dt_s: float) -> None:
        self.board.advance(dt_s)

    def read(self) -> bytes:
        data = self.board.read()
        if self.faults.reports_lost:
            self.reports_dropped_bytes += len(data)
            return b""
        return data

    def close(self) -> None:
        self.board.close()
