"""MAVLink FTP (FILE_TRANSFER_PROTOCOL), read-only, sans-IO, as ArduPilot serves it.

:class:`FtpService` serves ``@PARAM/param.pck`` (:func:`pack_params`, :func:`unpack_params`)
and the logs of :class:`~mavlink_bridge.services.log_service.LogDirectory`, in ArduPilot's single
session. The paths and NAK codes are in docs/mavlink.md (logs and MAVLink FTP); the
packed format and the pacing are in docs/architecture.md (the FTP service).
"""

from __future__ import annotations

import struct
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Protocol

from autopilot.mavlink_enums import MavFtpErr, MavFtpOpcode
from autopilot.parameters import ParameterStore, ParamType
from mavlink_bridge.services.log_service import (
    DEFAULT_BATCH_S,
    DEFAULT_RATE_BYTES_PER_S,
    LogFile,
    LogFiles,
    Pacer,
)
from mavlink_bridge.services.service import Outgoing, addressed_to_us
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import FileTransferProtocol, Message

__all__ = ["FtpService", "pack_params", "unpack_params"]

PAYLOAD_BYTES = 251
HEADER = struct.Struct("<HBBBBBBI")
DATA_BYTES = PAYLOAD_BYTES - HEADER.size  # 239

# Opcodes
OP_NONE = MavFtpOpcode.NONE
OP_TERMINATE_SESSION = MavFtpOpcode.TERMINATESESSION
OP_RESET_SESSIONS = MavFtpOpcode.RESETSESSION
OP_LIST_DIRECTORY = MavFtpOpcode.LISTDIRECTORY
OP_OPEN_FILE_RO = MavFtpOpcode.OPENFILERO
OP_READ_FILE = MavFtpOpcode.READFILE
OP_CREATE_FILE = MavFtpOpcode.CREATEFILE
OP_WRITE_FILE = MavFtpOpcode.WRITEFILE
OP_REMOVE_FILE = MavFtpOpcode.REMOVEFILE
OP_CREATE_DIRECTORY = MavFtpOpcode.CREATEDIRECTORY
OP_REMOVE_DIRECTORY = MavFtpOpcode.REMOVEDIRECTORY
OP_OPEN_FILE_WO = MavFtpOpcode.OPENFILEWO
OP_TRUNCATE_FILE = MavFtpOpcode.TRUNCATEFILE
OP_RENAME = MavFtpOpcode.RENAME
OP_CALC_FILE_CRC32 = MavFtpOpcode.CALCFILECRC
OP_BURST_READ_FILE = MavFtpOpcode.BURSTREADFILE
OP_ACK = MavFtpOpcode.ACK
OP_NAK = MavFtpOpcode.NAK

# NAK codes
ERR_FAIL = MavFtpErr.FAIL
ERR_FAIL_ERRNO = MavFtpErr.FAILERRNO
ERR_INVALID_DATA_SIZE = MavFtpErr.INVALIDDATASIZE
ERR_INVALID_SESSION = MavFtpErr.INVALIDSESSION
ERR_NO_SESSIONS_AVAILABLE = MavFtpErr.NOSESSIONSAVAILABLE
ERR_EOF = MavFtpErr.EOF
ERR_UNKNOWN_COMMAND = MavFtpErr.UNKNOWNCOMMAND
ERR_FILE_EXISTS = MavFtpErr.FILEEXISTS
ERR_FILE_PROTECTED = MavFtpErr.FILEPROTECTED
ERR_FILE_NOT_FOUND = MavFtpErr.FILENOTFOUND

EINVAL = 22
EROFS = 30

SESSION_TIMEOUT_S = 3.0
BURST_REPLIES = 2000
MAX_QUEUED = 32

PARAM_MAGIC = 0x671B
PARAM_MAGIC_DEFAULTS = 0x671C
_PARAM_FILE = "@PARAM/param.pck"
_LOGS = "logs"
_TYPE_CODES: dict[ParamType, tuple[int, str]] = {
    ParamType.INT8: (1, "<b"),
    ParamType.INT16: (2, "<h"),
    ParamType.INT32: (3, "<i"),
    ParamType.REAL32: (4, "<f"),
}
_CODE_FORMATS = {code: fmt for code, fmt in _TYPE_CODES.values()}
_WRITES = (
    OP_CREATE_FILE,
    OP_REMOVE_FILE,
    OP_CREATE_DIRECTORY,
    OP_REMOVE_DIRECTORY,
    OP_OPEN_FILE_WO,
    OP_RENAME,
)


# -- the packed parameter file ---------------------------------------------------------


def pack_params(
    store: ParameterStore,
    read_size: int = DATA_BYTES,
    *,
    with_defaults: bool = False,
    start: int = 0,
    count: int = 0,
) -> bytes:
    """``@PARAM/param.pck`` for ``store`` read ``read_size`` bytes at a time (module doc)."""
    if read_size <= 0:
        raise ValueError("read_size must be positive")
    specs = store.specs
    total = len(specs)
    chosen = specs[start : start + count] if count else specs[start:]
    out = bytearray(
        struct.pack(
            "<HHH", PARAM_MAGIC_DEFAULTS if with_defaults else PARAM_MAGIC, len(chosen), total
        )
    )
    last = b""
    for spec in chosen:
        code, fmt = _TYPE_CODES[spec.type]
        name = spec.name.encode("ascii")
        common = 0
        while common < min(len(name), len(last), 15) and name[common] == last[common]:
            common += 1
        if common == len(name):  # a name that is the start of the previous one
            common -= 1
        rest = name[common:]
        value = _typed(fmt, store[spec.name])
        default = _typed(fmt, spec.default)
        add_default = with_defaults and value != default
        body = struct.pack(fmt, value) + (struct.pack(fmt, default) if add_default else b"")
        entry = bytes([code | (int(add_default) << 4), common | ((len(rest) - 1) << 4)])
        entry += rest + body
        type_len = struct.calcsize(fmt)
        if type_len > 1:
            end = len(out) + len(entry)
            over = end % read_size
            if 0 < over < type_len:
                out += bytes(type_len - over)
        out += entry
        last = name
    return bytes(out)


def _typed(fmt: str, value: float) -> float:
    """``value`` as the C type stores it (float32 rounding; integers exact)."""
    if fmt == "<f":
        result: float = struct.unpack("<f", struct.pack("<f", value))[0]
        return result
    return int(value)


def unpack_params(data: bytes) -> tuple[int, dict[str, tuple[float, float | None]]]:
    """(total parameters, name → (value, default or None)) of a packed file.

    Raises ValueError for a file that is not one.
    """
    if len(data) < 6:
        raise ValueError("too short for a param.pck header")
    magic, count, total = struct.unpack_from("<HHH", data)
    if magic not in (PARAM_MAGIC, PARAM_MAGIC_DEFAULTS):
        raise ValueError(f"bad magic 0x{magic:04x}")
    params: dict[str, tuple[float, float | None]] = {}
    offset, last = 6, b""
    while offset < len(data) and len(params) < count:
        if data[offset] == 0:
            offset += 1  # padding
            continue
        if offset + 2 > len(data):
            raise ValueError("truncated entry")
        kind, lengths = data[offset], data[offset + 1]
        code, flags = kind & 0x0F, kind >> 4
        common, length = lengths & 0x0F, (lengths >> 4) + 1
        fmt = _CODE_FORMATS.get(code)
        if fmt is None:
            raise ValueError(f"unknown type {code} at byte {offset}")
        size = struct.calcsize(fmt)
        name = last[:common] + data[offset + 2 : offset + 2 + length]
        offset += 2 + length
        (value,) = struct.unpack_from(fmt, data, offset)
        offset += size
        default: float | None = None
        if flags & 1:
            (default,) = struct.unpack_from(fmt, data, offset)
            offset += size
        params[name.decode("ascii")] = (value, default)
        last = name
    if len(params) != count:
        raise ValueError(f"{len(params)} parameters where the header says {count}")
    return total, params


# -- files ------------------------------------------------------------------------------


class _FtpError(Exception):
    def __init__(self, code: int, errno: int | None = None) -> None:
        super().__init__(code)
        self.code = code
        self.errno = errno


class _OpenFile(Protocol):
    size_bytes: int

    def read(self, offset: int, count: int) -> bytes: ...


class _ParamFile:
    def __init__(self, store: ParameterStore, query: dict[str, int]) -> None:
        self._store = store
        self._start = query.get("start", 0)
        self._count = query.get("count", 0)
        self._defaults = query.get("withdefaults", 0) == 1
        if self._start >= len(store.specs):
            raise _FtpError(ERR_FAIL_ERRNO, EINVAL)
        self._content: bytes | None = None
        self._read_size = 0
        # The size of the file read 239 bytes at a time (what clients do); ArduPilot
        # announces an estimate, 12 bytes a parameter, which a file with defaults or
        # long names can exceed.
        self.size_bytes = len(self.content(DATA_BYTES))
        self._content = None

    def content(self, read_size: int) -> bytes:
        if self._content is None:
            self._read_size = read_size
            self._content = pack_params(
                self._store,
                read_size,
                with_defaults=self._defaults,
                start=self._start,
                count=self._count,
            )
        return self._content

    def read(self, offset: int, count: int) -> bytes:
        if self._content is not None and count != self._read_size:
            raise _FtpError(ERR_FAIL_ERRNO, EINVAL)
        return self.content(count)[offset : offset + count]


class _LogFileReader:
    def __init__(self, files: LogFiles, name: str, size: int) -> None:
        self._files = files
        self._name = name
        self.size_bytes = size

    def read(self, offset: int, count: int) -> bytes:
        if offset >= self.size_bytes:
            return b""
        try:
            return self._files.read(self._name, offset, min(count, self.size_bytes - offset))
        except OSError as exc:
            raise _FtpError(ERR_FAIL_ERRNO, (exc.errno or 5) & 0xFF) from exc


@dataclass(slots=True)
class _Request:
    seq: int
    session: int
    opcode: int
    size: int
    offset: int
    data: bytes
    sysid: int
    compid: int
    link: str


@dataclass(slots=True)
class _Burst:
    request: _Request
    file: _OpenFile
    max_read: int
    index: int = 0
    seq: int = 0


class FtpService:
    """Serves the parameters and the logs over MAVLink FTP.

    Paths and NAKs: docs/mavlink.md, logs and MAVLink FTP; the packed format and the pacing:
    docs/architecture.md, the FTP service.
    """

    HANDLES: ClassVar[tuple[type[Message], ...]] = (FileTransferProtocol,)

    def __init__(
        self,
        store: ParameterStore,
        system_id: int,
        component_id: int,
        *,
        rate_bytes_per_s: float = DEFAULT_RATE_BYTES_PER_S,
        batch_s: float = DEFAULT_BATCH_S,
        on_reply: Callable[[float], None] | None = None,
    ) -> None:
        self.store = store
        self.system_id = system_id
        self.component_id = component_id
        self.logs: LogFiles | None = None
        self._pacer = Pacer(rate_bytes_per_s, batch_s)
        self._out: list[Outgoing] = []
        self._queue: deque[tuple[_Request, float]] = deque()
        self._burst: _Burst | None = None
        self._file: _OpenFile | None = None
        self._session = -1
        self._last_activity = 0.0
        self._last_reply: tuple[_Request, FileTransferProtocol, int] | None = None
        self._on_reply = on_reply
        #: Counters: requests handled, NAKs sent, requests dropped (queue full), resends.
        self.requests = 0
        self.naks = 0
        self.dropped = 0
        self.resent = 0

    # -- the Service shape ------------------------------------------------------------

    def receive(self, frame: Frame, link: str, now: float) -> None:
        message = frame.message
        if not isinstance(message, FileTransferProtocol):
            return
        if not addressed_to_us(
            message.target_system, message.target_component, self.system_id, self.component_id
        ):
            return
        raw = bytes(message.payload).ljust(PAYLOAD_BYTES, b"\x00")
        seq, session, opcode, size, _req, _burst, _pad, offset = HEADER.unpack_from(raw)
        if opcode in (OP_ACK, OP_NAK):
            return  # replies are never answered
        request = _Request(
            seq=seq,
            session=session,
            opcode=opcode,
            size=size,
            offset=offset,
            data=raw[HEADER.size :],
            sysid=frame.src_system,
            compid=frame.src_component,
            link=link,
        )
        if self._burst is not None:
            if len(self._queue) >= MAX_QUEUED:
                self.dropped += 1
                return
            self._queue.append((request, now))
            return
        self._handle(request, now)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        while self._burst is not None:
            if not self._send_burst(now):
                break
            while self._burst is None and self._queue:
                request, _ = self._queue.popleft()
                self._handle(request, now)
        out, self._out = self._out, []
        return out

    def next_deadline(self) -> float | None:
        if self._burst is None:
            return None
        return self._pacer.next_due(PAYLOAD_BYTES)

    def on_timer(self, now: float) -> None:
        """Nothing: a burst's replies go out in :meth:`messages_to_send`."""

    # -- requests ---------------------------------------------------------------------

    def _handle(self, request: _Request, now: float) -> None:
        self.requests += 1
        last = self._last_reply
        if (
            last is not None
            and last[0].sysid == request.sysid
            and last[0].compid == request.compid
            and last[0].session == request.session
            and (request.seq + 1) & 0xFFFF == last[2]
        ):
            self.resent += 1
            self._emit(request, last[1], now)
            return
        try:
            self._dispatch(request, now)
        except _FtpError as error:
            self._nak(request, error.code, error.errno, now)

    def _dispatch(self, request: _Request, now: float) -> None:
        opcode = request.opcode
        if request.size > DATA_BYTES:
            raise _FtpError(ERR_INVALID_DATA_SIZE)
        other_session = request.session != self._session
        if opcode in (OP_TERMINATE_SESSION, OP_RESET_SESSIONS):
            if not other_session or self._file is None:
                self._close()
            self._ack(request, now)
            return
        if self._file is not None and other_session:
            if now - self._last_activity < SESSION_TIMEOUT_S:
                if opcode in (OP_OPEN_FILE_RO, OP_READ_FILE, OP_BURST_READ_FILE, OP_WRITE_FILE):
                    raise _FtpError(ERR_INVALID_SESSION)
            else:
                self._close()  # the old session was idle: the new one takes over
        if opcode == OP_NONE:
            self._ack(request, now)
        elif opcode == OP_LIST_DIRECTORY:
            self._list_directory(request, now)
        elif opcode == OP_OPEN_FILE_RO:
            self._open(request, now)
        elif opcode == OP_READ_FILE:
            self._read(request, now)
        elif opcode == OP_BURST_READ_FILE:
            self._start_burst(request, now)
        elif opcode == OP_CALC_FILE_CRC32:
            self._crc32(request, now)
        elif opcode == OP_WRITE_FILE:
            raise _FtpError(ERR_FILE_NOT_FOUND if self._file is None else ERR_FAIL)
        elif opcode in _WRITES:
            self._refuse_write(request)
        else:  # TruncateFile and anything unknown, as ArduPilot
            raise _FtpError(ERR_FAIL)

    def _path(self, request: _Request) -> str:
        """The request's path (ArduPilot's length check), without query."""
        data = request.data
        length = data.find(b"\x00")
        length = len(data) if length < 0 else length
        size = request.size
        if size == 0 or not (length == size or (size - length == 1 and data[-1] == 0)):
            raise _FtpError(ERR_INVALID_DATA_SIZE)
        return data[:length].decode("utf-8", "replace")

    @staticmethod
    def _normal(path: str) -> str:
        path = path.strip()
        while path.startswith("./"):
            path = path[2:]
        path = path.lstrip("/")
        if len(path) > 1:
            path = path.rstrip("/")
        return "" if path == "." else path

    def _list_directory(self, request: _Request, now: float) -> None:
        path = self._normal(self._path(request))
        if path == "":
            entries = [b"D.", b"D..", b"D" + _LOGS.encode()]
        elif path == _LOGS:
            entries = [b"D.", b"D.."]
            for log in self._log_list():
                entries.append(f"F{log.name}\t{log.size_bytes}".encode())
        else:
            raise _FtpError(ERR_FILE_NOT_FOUND)
        skip = request.offset
        chosen = bytearray()
        for entry in entries[skip:]:
            piece = entry + b"\x00\x00"  # ArduPilot's entries end in two NULs
            if len(chosen) + len(piece) - 1 >= DATA_BYTES:
                break
            chosen += piece
        if skip > len(entries) or not chosen:
            raise _FtpError(ERR_EOF)
        self._reply(request, OP_ACK, bytes(chosen), now)

    def _log_list(self) -> list[LogFile]:
        if self.logs is None:
            return []
        try:
            return list(self.logs.logs())
        except OSError as exc:
            raise _FtpError(ERR_FAIL_ERRNO, (exc.errno or 5) & 0xFF) from exc

    def _lookup(self, path: str) -> _OpenFile:
        name, _, query = path.partition("?")
        if name == _PARAM_FILE:
            return _ParamFile(self.store, _query(query))
        directory, _, base = name.rpartition("/")
        if directory == _LOGS and self.logs is not None:
            for log in self._log_list():
                if log.name == base:
                    return _LogFileReader(self.logs, base, log.size_bytes)
        raise _FtpError(ERR_FILE_NOT_FOUND)

    def _open(self, request: _Request, now: float) -> None:
        if self._file is not None and now - self._last_activity > SESSION_TIMEOUT_S:
            self._close()  # idle for 3 s: its client gave up on it (ArduPilot's rule)
        if self._file is not None:
            raise _FtpError(ERR_FAIL)
        opened = self._lookup(self._normal(self._path(request)))
        self._file = opened
        self._session = request.session
        self._reply(request, OP_ACK, struct.pack("<I", min(opened.size_bytes, 0xFFFFFFFF)), now)

    def _read(self, request: _Request, now: float) -> None:
        opened = self._file
        if opened is None:
            raise _FtpError(ERR_FILE_NOT_FOUND)
        data = opened.read(request.offset, min(DATA_BYTES, request.size))
        if not data:
            raise _FtpError(ERR_EOF)
        self._reply(request, OP_ACK, data, now, offset=request.offset)

    def _start_burst(self, request: _Request, now: float) -> None:
        opened = self._file
        if opened is None:
            raise _FtpError(ERR_FILE_NOT_FOUND)
        max_read = request.size or DATA_BYTES
        self._burst = _Burst(request=request, file=opened, max_read=max_read, seq=request.seq)
        self._pacer.start(now)
        self._send_burst(now)

    def _send_burst(self, now: float) -> bool:
        """Send what the pace allows of the burst; True when it ended."""
        burst = self._burst
        assert burst is not None
        allowed = self._pacer.take(now, PAYLOAD_BYTES)
        request = burst.request
        for _ in range(allowed):
            offset = request.offset + burst.index * burst.max_read
            try:
                data = burst.file.read(offset, burst.max_read)
            except _FtpError as error:
                self._burst = None
                self._nak(request, error.code, error.errno, now, seq=burst.seq + 1, offset=offset)
                return True
            if not data:
                self._burst = None
                self._nak(request, ERR_EOF, None, now, seq=burst.seq + 1, offset=offset)
                return True
            burst.seq = (burst.seq + 1) & 0xFFFF
            complete = len(data) < burst.max_read or burst.index == BURST_REPLIES - 1
            self._reply(
                request, OP_ACK, data, now, offset=offset, seq=burst.seq, burst=int(complete)
            )
            burst.index += 1
            if burst.index == BURST_REPLIES:
                self._burst = None
                return True
            if len(data) < burst.max_read:
                # ArduPilot's next read finds the end: a NAK EOF follows at once.
                self._nak(
                    request,
                    ERR_EOF,
                    None,
                    now,
                    seq=burst.seq + 1,
                    offset=offset + len(data),
                    burst=1,
                )
                self._burst = None
                return True
        return False

    def _crc32(self, request: _Request, now: float) -> None:
        opened = self._lookup(self._normal(self._path(request)))
        crc = 0
        offset = 0
        chunk = 64 * 1024 if isinstance(opened, _LogFileReader) else DATA_BYTES
        while True:
            data = opened.read(offset, chunk)
            if not data:
                break
            crc = zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF
            offset += len(data)
        self._reply(request, OP_ACK, struct.pack("<I", crc), now)

    def _refuse_write(self, request: _Request) -> None:
        if request.opcode in (OP_CREATE_FILE, OP_OPEN_FILE_WO) and self._file is not None:
            raise _FtpError(ERR_FAIL)
        if request.opcode == OP_RENAME:
            path = request.data.split(b"\x00", 1)[0].decode("utf-8", "replace")
            if not path:
                raise _FtpError(ERR_INVALID_DATA_SIZE)
        else:
            path = self._path(request)
        path = self._normal(path)
        if request.opcode in (OP_CREATE_FILE, OP_CREATE_DIRECTORY) or self._exists(path):
            raise _FtpError(ERR_FAIL_ERRNO, EROFS)
        raise _FtpError(ERR_FILE_NOT_FOUND)

    def _exists(self, path: str) -> bool:
        if path in ("", _LOGS, "@PARAM"):
            return True
        try:
            self._lookup(path)
        except _FtpError:
            return False
        return True

    # -- replies ----------------------------------------------------------------------

    def _close(self) -> None:
        self._file = None
        self._session = -1
        self._burst = None

    def _ack(self, request: _Request, now: float) -> None:
        self._reply(request, OP_ACK, b"", now)

    def _nak(
        self,
        request: _Request,
        code: int,
        errno: int | None,
        now: float,
        *,
        seq: int | None = None,
        offset: int = 0,
        burst: int = 0,
    ) -> None:
        self.naks += 1
        data = bytes([code]) if errno is None else bytes([code, errno])
        self._reply(request, OP_NAK, data, now, offset=offset, seq=seq, burst=burst)

    def _reply(
        self,
        request: _Request,
        opcode: int,
        data: bytes,
        now: float,
        *,
        offset: int = 0,
        seq: int | None = None,
        burst: int = 0,
    ) -> None:
        reply_seq = (request.seq + 1) & 0xFFFF if seq is None else seq & 0xFFFF
        header = HEADER.pack(
            reply_seq,
            request.session,
            opcode,
            len(data),
            request.opcode,
            burst,
            0,
            offset & 0xFFFFFFFF,
        )
        message = FileTransferProtocol(
            target_network=0,
            target_system=request.sysid,
            target_component=request.compid,
            payload=tuple((header + data).ljust(PAYLOAD_BYTES, b"\x00")),
        )
        self._last_reply = (request, message, reply_seq)
        self._emit(request, message, now)

    def _emit(self, request: _Request, message: FileTransferProtocol, now: float) -> None:
        self._last_activity = now
        self._out.append(Outgoing(message=message, to=request.link))
        if self._on_reply is not None:
            self._on_reply(now)


def _query(text: str) -> dict[str, int]:
    """``start=N&count=C&withdefaults=1`` (ArduPilot's limits: below 65535, 0 or 1)."""
    values: dict[str, int] = {}
    for part in text.split("&") if text else ():
        key, _, value = part.partition("=")
        if key not in ("start", "count", "withdefaults"):
            continue
        digits = value.strip()
        number = int(digits) if digits.isdigit() else 0
        if number >= 0xFFFF or (key == "withdefaults" and number > 1):
            raise _FtpError(ERR_FAIL_ERRNO, EINVAL)
        values[key] = number
    return values
