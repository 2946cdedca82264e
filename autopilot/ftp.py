"""The vehicle side of MAVLink FTP (https://mavlink.io/en/services/ftp.html), no I/O.

:class:`FtpServer` takes the 251-byte payload of one FILE_TRANSFER_PROTOCOL
request and returns the payloads of its replies (the core wraps them,
:meth:`autopilot.core.AutopilotCore.handle_gcs`).  It is read-only: it opens
sessions (OpenFileRO), reads (ReadFile, BurstReadFile), lists
(ListDirectory), checksums (CalcFileCRC32), and terminates or resets
sessions; every write, create, remove, rename or truncate gets NAK
FileProtected, an unknown opcode NAK UnknownCommand.

A request with the sequence number *and* the bytes of the last one is a
resend (the client lost our reply): the last replies are sent again, not
recomputed (the spec: "the drone must re-send its response").  Replies
carry the request's seq + 1, a burst's packets seq + 1, + 2, ...

What it serves is a :class:`VirtualTree` of directories, each a
:class:`Directory` provider mounted at a path (the component metadata at
``/metadata``, :mod:`autopilot.component_metadata`; the onboard logs can be
mounted the same way).

The CRC32 of CalcFileCRC32 is PX4's ``crc32part`` from 0 (NuttX's CRC-32:
the reflected polynomial 0xEDB88320, initial value 0, no final XOR), which
MAVSDK's ``are_files_identical`` and QGroundControl compare with: in
:mod:`zlib`'s terms ``zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF``
(:func:`crc32`).
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum
from typing import Callable, Mapping, Protocol

#: FILE_TRANSFER_PROTOCOL.payload: uint8[251]
PAYLOAD_LEN = 251
#: seq (uint16), session, opcode, size, req_opcode, burst_complete, padding (uint8), offset (uint32)
HEADER = struct.Struct("<HBBBBBBI")
#: bytes of data after the header
MAX_DATA = PAYLOAD_LEN - HEADER.size


class Opcode(IntEnum):
    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    ACK = 128
    NAK = 129


class Error(IntEnum):
    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


#: the operations a read-only server refuses with FileProtected
WRITES = frozenset({Opcode.CREATE_FILE, Opcode.WRITE_FILE, Opcode.REMOVE_FILE, Opcode.CREATE_DIRECTORY,
                    Opcode.REMOVE_DIRECTORY, Opcode.OPEN_FILE_WO, Opcode.TRUNCATE_FILE, Opcode.RENAME})


def crc32(data: bytes) -> int:
    """MAVLink FTP's (PX4's) CRC32 of ``data`` (see the module docstring)."""
    return zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF


@dataclass
class Payload:
    """One FILE_TRANSFER_PROTOCOL payload, decoded."""

    seq: int = 0
    session: int = 0
    opcode: int = 0
    size: int = 0
    req_opcode: int = 0
    burst_complete: int = 0
    offset: int = 0
    data: bytes = b""

    @classmethod
    def unpack(cls, raw) -> "Payload":
        raw = bytes(raw).ljust(PAYLOAD_LEN, b"\x00")[:PAYLOAD_LEN]
        seq, session, opcode, size, req_opcode, burst, _, offset = HEADER.unpack_from(raw)
        return cls(seq, session, opcode, size, req_opcode, burst, offset, raw[HEADER.size:])

    def pack(self) -> bytes:
        """The 251 bytes; ``size`` is the data's length, or without data
        ``size`` as given (a ReadFile request's count)."""
        size = len(self.data) if self.data else self.size
        head = HEADER.pack(self.seq & 0xFFFF, self.session, self.opcode, size, self.req_opcode,
                           self.burst_complete, 0, self.offset & 0xFFFFFFFF)
        return (head + self.data).ljust(PAYLOAD_LEN, b"\x00")

    @property
    def path(self) -> str:
        """The data as a path (``size`` bytes, up to a NUL)."""
        return self.data[:min(self.size, MAX_DATA)].split(b"\x00", 1)[0].decode("utf-8", errors="replace")


class File(Protocol):
    """An open file: its size and its bytes by range."""

    size: int

    def read(self, offset: int, count: int) -> bytes: ...


class Directory(Protocol):
    """A provider of one directory's files, asked each time it is listed or
    a file is opened (a log directory can change between two listings)."""

    def files(self) -> Mapping[str, int]:
        """name -> size, in listing order."""

    def open(self, name: str) -> File | None:
        """The file, or None if there is none by that name."""


class BytesFile:
    def __init__(self, data: bytes):
        self.data = bytes(data)
        self.size = len(self.data)

    def read(self, offset: int, count: int) -> bytes:
        return self.data[offset:offset + count]


class StaticDirectory:
    """Files held in memory (``contents``: name -> bytes, or a callable giving them)."""

    def __init__(self, contents: Mapping[str, bytes] | Callable[[], Mapping[str, bytes]]):
        self._contents = contents

    def _now(self) -> Mapping[str, bytes]:
        return self._contents() if callable(self._contents) else self._contents

    def files(self) -> Mapping[str, int]:
        return {name: len(data) for name, data in self._now().items()}

    def open(self, name: str) -> File | None:
        data = self._now().get(name)
        return None if data is None else BytesFile(data)


class VirtualTree:
    """Directories mounted at absolute paths ("/metadata"); the root lists them.
    Paths are read as PX4 reads them: with or without the leading "/"."""

    def __init__(self):
        self._mounts: dict[str, Directory] = {}

    def mount(self, path: str, directory: Directory) -> None:
        self._mounts[_normal(path)] = directory

    def entries(self, path: str) -> list[tuple[str, int | None]] | None:
        """(name, size; None for a directory) of ``path``'s entries, None if it is no directory."""
        path = _normal(path)
        if path in self._mounts:
            return list(self._mounts[path].files().items())
        prefix = "/" if path == "/" else path + "/"
        subdirs = sorted({m[len(prefix):].split("/", 1)[0] for m in self._mounts
                          if m.startswith(prefix) and m != path})
        if not subdirs:
            return None
        return [(name, None) for name in subdirs]

    def open(self, path: str) -> File | None:
        folder, _, name = _normal(path).rpartition("/")
        directory = self._mounts.get(folder or "/")
        return None if directory is None or not name else directory.open(name)


def _normal(path: str) -> str:
    parts = [p for p in path.strip().split("/") if p and p != "."]
    return "/" + "/".join(parts)


class FtpServer:
    """See the module docstring.  ``sessions``: how many files may be open at
    once; ``burst_packets``: the most packets one BurstReadFile answers with
    (its last one has burst_complete 1; the client asks again from where it
    ended)."""

    def __init__(self, tree: VirtualTree, sessions: int = 4, burst_packets: int = 1000):
        self.tree = tree
        self.max_sessions = sessions
        self.burst_packets = burst_packets
        self._sessions: dict[int, File] = {}
        self._last: tuple[bytes, list[bytes]] | None = None  # (request, replies)

    @property
    def open_sessions(self) -> int:
        return len(self._sessions)

    def handle(self, raw) -> list[bytes]:
        """The reply payloads to one request payload."""
        raw = bytes(raw).ljust(PAYLOAD_LEN, b"\x00")[:PAYLOAD_LEN]
        if self._last is not None and self._last[0] == raw:
            return list(self._last[1])  # a resend: our reply was lost
        request = Payload.unpack(raw)
        replies = [r.pack() for r in self._answer(request)]
        self._last = (raw, replies)
        return list(replies)

    # -- the operations ----------------------------------------------------------
    def _answer(self, q: Payload) -> list[Payload]:
        op = q.opcode
        if op == Opcode.NONE:
            return [self._ack(q)]
        if op == Opcode.TERMINATE_SESSION:
            if self._sessions.pop(q.session, None) is None:
                return [self._nak(q, Error.INVALID_SESSION)]
            return [self._ack(q)]
        if op == Opcode.RESET_SESSIONS:
            self._sessions.clear()
            return [self._ack(q)]
        if op == Opcode.LIST_DIRECTORY:
            return [self._list(q)]
        if op == Opcode.OPEN_FILE_RO:
            return [self._open(q)]
        if op == Opcode.READ_FILE:
            return [self._read(q)]
        if op == Opcode.BURST_READ_FILE:
            return self._burst(q)
        if op == Opcode.CALC_FILE_CRC32:
            f = self.tree.open(q.path)
            if f is None:
                return [self._nak(q, Error.FILE_NOT_FOUND)]
            return [self._ack(q, struct.pack("<I", crc32(f.read(0, f.size))))]
        if op in WRITES:
            return [self._nak(q, Error.FILE_PROTECTED)]
        return [self._nak(q, Error.UNKNOWN_COMMAND)]

    def _list(self, q: Payload) -> Payload:
        entries = self.tree.entries(q.path)
        if entries is None:
            return self._nak(q, Error.FILE_NOT_FOUND)
        if q.offset >= len(entries):
            return self._nak(q, Error.EOF)
        data = b""
        for name, size in entries[q.offset:]:
            entry = (f"D{name}" if size is None else f"F{name}\t{size}").encode("utf-8") + b"\x00"
            if len(data) + len(entry) > MAX_DATA:
                break
            data += entry
        if not data:
            return self._nak(q, Error.FAIL)  # an entry too long for one packet
        return self._ack(q, data, offset=q.offset)

    def _open(self, q: Payload) -> Payload:
        f = self.tree.open(q.path)
        if f is None:
            return self._nak(q, Error.FILE_NOT_FOUND)
        free = [s for s in range(self.max_sessions) if s not in self._sessions]
        if not free:
            return self._nak(q, Error.NO_SESSIONS_AVAILABLE)
        self._sessions[free[0]] = f
        return self._ack(q, struct.pack("<I", f.size), session=free[0])

    def _read(self, q: Payload) -> Payload:
        f = self._sessions.get(q.session)
        if f is None:
            return self._nak(q, Error.INVALID_SESSION)
        if q.offset >= f.size:
            return self._nak(q, Error.EOF)
        count = min(q.size or MAX_DATA, MAX_DATA)
        data = f.read(q.offset, count)
        return self._ack(q, data, offset=q.offset) if data else self._nak(q, Error.EOF)

    def _burst(self, q: Payload) -> list[Payload]:
        f = self._sessions.get(q.session)
        if f is None:
            return [self._nak(q, Error.INVALID_SESSION)]
        if q.offset >= f.size:
            return [self._nak(q, Error.EOF)]
        chunk = min(q.size or MAX_DATA, MAX_DATA)
        replies, offset = [], q.offset
        while offset < f.size and len(replies) < self.burst_packets:
            data = f.read(offset, chunk)
            if not data:  # a provider's file shorter than it said
                break
            replies.append(self._ack(q, data, offset=offset, seq=q.seq + 1 + len(replies)))
            offset += len(data)
        if not replies:
            return [self._nak(q, Error.EOF)]
        replies[-1].burst_complete = 1
        return replies

    # -- replies -------------------------------------------------------------------
    @staticmethod
    def _ack(q: Payload, data: bytes = b"", offset: int = 0, session: int | None = None,
             seq: int | None = None) -> Payload:
        return Payload(seq=q.seq + 1 if seq is None else seq, session=q.session if session is None else session,
                       opcode=Opcode.ACK, req_opcode=q.opcode, offset=offset, data=data)

    @staticmethod
    def _nak(q: Payload, error: Error) -> Payload:
        return Payload(seq=q.seq + 1, session=q.session, opcode=Opcode.NAK, req_opcode=q.opcode,
                       data=bytes([error]))
