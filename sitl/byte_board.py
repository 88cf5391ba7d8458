"""A board that speaks the board protocol, in this process, behind the companion's link.

Theory of operation
-------------------
The simulated board over the protocol (:class:`sitl.protocol_board.ProtocolBoard`) and
the compiled firmware under the emulator (:class:`sitl.firmware_board.FirmwareBoard`)
are both a :class:`ByteBoard`: bytes in (the companion's, on the board's UART0), bytes
out, and a world stepped by ``advance``. :class:`LocalBoard` joins one to a
:class:`~mavlink_bridge.board_link.BoardLink` in the same process, so the shell drives
the link exactly as it drives a board on a serial port: the link's commands are
written to the board at once, and what the board sent during a step reaches the link
stamped with the board's clock at the end of the step (in this process both clocks
are the simulated time).
"""

from __future__ import annotations

from typing import Protocol

from mavlink_bridge.board_link import BoardLink


class ByteBoard(Protocol):
    @property
    def time_s(self) -> float: ...
    def write(self, data: bytes) -> None: ...
    def advance(self, dt_s: float) -> None: ...
    def read(self) -> bytes: ...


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
