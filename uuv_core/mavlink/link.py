"""Thin helpers over pymavlink for the programs' UDP links (MAVLink 2).

- :func:`udp_server` binds a local port and answers whoever talks to it
  (pymavlink's ``udpin``: replies go to the last sender);
- :func:`udp_client` sends to a fixed peer from an ephemeral port
  (``udpout``) on the address that routes to it (loopback for a loopback
  peer) and receives the peer's replies on it;
- :func:`receive` drains what has arrived, never raising on malformed input:
  pymavlink's robust parser turns bad bytes into ``BAD_DATA`` messages, which
  are counted and dropped.
"""
from __future__ import annotations

import os
import select
import socket
import struct
import time

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink picks its wire version

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

class ProtocolVersionMessage(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (id 300), which QGroundControl requests at connect;
    the pymavlink dialect in use does not define it, so it is defined here
    on pymavlink's own message machinery (fields and CRC extra as in
    MAVLink's minimal.xml) and registered with the dialect."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict = {}
    fieldenums_by_name: dict = {}
    fieldunits_by_name: dict = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int, spec_version_hash, library_version_hash):
        mavlink.MAVLink_message.__init__(self, ProtocolVersionMessage.id, ProtocolVersionMessage.msgname)
        self._fieldnames = ProtocolVersionMessage.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash, self.library_version_hash = list(spec_version_hash), list(library_version_hash)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.version, self.min_version, self.max_version,
                                                                  *self.spec_version_hash, *self.library_version_hash),
                          force_mavlink1=force_mavlink1)


if not hasattr(mavlink, "MAVLINK_MSG_ID_PROTOCOL_VERSION"):
    mavlink.MAVLINK_MSG_ID_PROTOCOL_VERSION = ProtocolVersionMessage.id
    mavlink.MAVLink_protocol_version_message = ProtocolVersionMessage
    mavlink.mavlink_map[ProtocolVersionMessage.id] = ProtocolVersionMessage


def _uint32_and_text_message(msg_id: int, name: str, fields: tuple, crc_extra: int):
    """A message of uint32 fields and char[100] texts (COMPONENT_METADATA,
    COMPONENT_INFORMATION) on pymavlink's machinery, as common.xml defines it:
    ``fields`` in the XML's order as (name, "uint32_t" or "char[100]"); the
    wire order puts the uint32s first (MAVLink sorts fields by size, stably).
    A text is given as str or bytes and read back as str."""
    numbers = [f for f, kind in fields if kind == "uint32_t"]
    texts = [f for f, kind in fields if kind == "char[100]"]
    ordered = numbers + texts
    names = [f for f, _ in fields]

    def __init__(self, *values):
        mavlink.MAVLink_message.__init__(self, msg_id, name)
        self._fieldnames, self._instance_field, self._instance_offset = names, None, -1
        for field, value in zip(names, values):
            if field in texts:
                raw = value.encode("ascii") if isinstance(value, str) else bytes(value)
                setattr(self, "_raw_" + field, raw)
                value = raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")
            setattr(self, field, value)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        body = [getattr(self, f) for f in numbers] + [getattr(self, "_raw_" + f) for f in texts]
        return self._pack(mav, crc_extra, self.unpacker.pack(*body), force_mavlink1=force_mavlink1)

    layout = "<" + "I" * len(numbers) + "100s" * len(texts)
    cls = type(f"{name.title().replace('_', '')}Message", (mavlink.MAVLink_message,), {
        "id": msg_id, "msgname": name, "fieldnames": names, "ordered_fieldnames": ordered,
        "fieldtypes": ["uint32_t" if kind == "uint32_t" else "char" for _, kind in fields],
        "fielddisplays_by_name": {}, "fieldenums_by_name": {}, "fieldunits_by_name": {"time_boot_ms": "ms"},
        "native_format": bytearray(layout.replace("100s", "c").encode()),
        "orders": [ordered.index(f) for f in names], "lengths": [1] * len(fields),
        "array_lengths": [0] * len(numbers) + [100] * len(texts), "crc_extra": crc_extra,
        "unpacker": struct.Struct(layout), "instance_field": None, "instance_offset": -1,
        "__init__": __init__, "pack": pack})
    if not hasattr(mavlink, f"MAVLINK_MSG_ID_{name}"):
        setattr(mavlink, f"MAVLINK_MSG_ID_{name}", msg_id)
        setattr(mavlink, f"MAVLink_{name.lower()}_message", cls)
        mavlink.mavlink_map[msg_id] = cls
    return getattr(mavlink, f"MAVLink_{name.lower()}_message")


#: COMPONENT_METADATA (397) and COMPONENT_INFORMATION (395, deprecated, for
#: older QGroundControl), which the dialect in use lacks: fields and CRC
#: extras of common.xml (a test derives the
#: extras from these layouts as mavgen does: tests/protocol/test_ftp.py)
ComponentMetadataMessage = _uint32_and_text_message(
    397, "COMPONENT_METADATA", (("time_boot_ms", "uint32_t"), ("file_crc", "uint32_t"), ("uri", "char[100]")), 182)
ComponentInformationMessage = _uint32_and_text_message(
    395, "COMPONENT_INFORMATION", (("time_boot_ms", "uint32_t"), ("general_metadata_file_crc", "uint32_t"),
                                   ("general_metadata_uri", "char[100]"),
                                   ("peripherals_metadata_file_crc", "uint32_t"),
                                   ("peripherals_metadata_uri", "char[100]")), 0)

__all__ = ["mavlink", "mavutil", "udp_server", "udp_client", "receive", "parse_address", "DatagramReader",
           "bind_to_route", "send_batched", "DatagramBatcher", "MAX_BATCH"]

#: larger datagrams are refused unparsed (a MAVLink 2 frame is at most 280 bytes)
MAX_DATAGRAM = 16384
#: the most bytes of MAVLink frames :func:`send_batched` puts in one datagram:
#: within an Ethernet frame's UDP payload (1472 bytes, so no IP
#: fragmentation off loopback) and the 2048-byte receive buffers common in
#: MAVLink tools
MAX_BATCH = 1400


class DatagramReader:
    """``recv_msg()`` for :func:`receive`, one UDP datagram at a time, each
    parsed by itself; every message gets ``_hil_from`` (the sender's address).
    A datagram with anything bad in it yields one BAD_DATA.

    pymavlink's connection objects parse the socket as one byte stream, so an
    incomplete frame at the end of one bad datagram would swallow the good
    datagrams after it; a datagram is a frame boundary on UDP, and here it is
    treated as one.

    ``signing`` (a :class:`uuv_core.signing.LinkSigning`, optional) checks
    every frame's signature; its state (the key, the streams' last
    timestamps) is the link's, not the parser's, so no input can reset the
    replay protection.  The parser keeps no other state between datagrams:
    each frame is decoded on its own (:meth:`_frames`).
    """

    def __init__(self, sock: socket.socket, signing=None):
        self.sock = sock
        self.signing = signing
        #: the messages of the datagram being read, decoded as they are taken
        self._current = None
        #: decodes one frame at a time (:meth:`_frames`), checking signatures when signing is on
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        if signing is not None:
            signing.install(self._parser)

    def recv_msg(self):
        """The next message, decoded when asked for: the messages of one
        datagram are decoded one at a time, so a caller that acts on each as
        it comes (the autopilot answering a HIL_SENSOR) does not wait for the
        decoding of the frames after it."""
        while True:
            if self._current is not None:
                msg = next(self._current, None)
                if msg is not None:
                    return msg
                self._current = None
            self._current = self.next_datagram()
            if self._current is None:
                return None

    def next_datagram(self):
        """The messages of the next datagram waiting on the socket, an
        iterator that decodes them as they are taken (:meth:`_messages`), or
        None when none is waiting."""
        try:
            data, address = self.sock.recvfrom(65536)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as exc:  # e.g. ECONNREFUSED reported by the kernel
            return iter([mavlink.MAVLink_bad_data(bytearray(), f"socket error: {exc}")])
        return self._messages(data, address)

    def _messages(self, data: bytes, address):
        """The datagram's valid messages, each with ``_hil_from``, as they are
        decoded; then one BAD_DATA if anything in it was bad."""
        if len(data) > MAX_DATAGRAM:
            yield mavlink.MAVLink_bad_data(bytearray(data[:16]), "datagram too large")
            return
        bad = False
        for msg in self._frames(data):
            if msg is None or msg.get_type() == "BAD_DATA":  # None: the datagram ended inside a frame
                bad = True
            elif self.signing is not None and not self.signing.accepts(msg):
                bad = True  # unsigned, or an unknown id pymavlink never checked
            else:
                msg._hil_from = address
                yield msg
        if bad:
            yield mavlink.MAVLink_bad_data(bytearray(data[:16]), "bad datagram")

    def _frames(self, data: bytes):
        """The datagram's frames, each decoded by pymavlink's ``MAVLink.decode``
        (header, CRC with the message's extra, signature, payload) or a
        BAD_DATA for one that fails it, as pymavlink's robust stream parser
        yields them, one at a time; then None if the datagram ends inside a
        frame.

        The frames are cut here, from the MAVLink 1/2 headers' lengths: the
        stream parser's byte-by-byte state machine, which a datagram (whole
        frames, never one split across two) does not need, is half the time
        of a small message's parse.  Garbage between frames is skipped to the
        next frame marker and reported as a BAD_DATA (garbage before the
        first frame too).
        """
        i, n = 0, len(data)
        decode = self._parser.decode
        while i < n:
            marker = data[i]
            if marker == _MARKER_V2 and n - i >= 3:
                length = _V2_OVERHEAD + data[i + 1]
                flags = data[i + 2]
                if flags & mavlink.MAVLINK_IFLAG_SIGNED:
                    length += mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
            elif marker == _MARKER_V1 and n - i >= 2:
                length, flags = _V1_OVERHEAD + data[i + 1], 0
            elif marker in (_MARKER_V1, _MARKER_V2):
                yield None  # a header cut short
                return
            else:  # not a frame: skip to the next marker
                nxt = [j for j in (data.find(b"\xfd", i), data.find(b"\xfe", i)) if j >= 0]
                j = min(nxt) if nxt else n
                yield mavlink.MAVLink_bad_data(bytearray(data[i:j]), "Bad prefix")
                i = j
                continue
            if i + length > n:
                yield None  # a frame cut short: the datagram ends inside it
                return
            frame = bytearray(data[i:i + length])
            i += length
            try:
                if marker == _MARKER_V2 and flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
                    raise mavlink.MAVError(f"invalid incompat_flags 0x{flags:x}")
                msg = decode(frame)
            except Exception as exc:  # noqa: BLE001 -- pymavlink raises assorted errors on garbage
                msg = mavlink.MAVLink_bad_data(frame, getattr(exc, "message", repr(exc)))
            yield msg


_MARKER_V1, _MARKER_V2 = mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2
#: bytes of a frame besides its payload: header and CRC (and the signature, when signed)
_V1_OVERHEAD, _V2_OVERHEAD = mavlink.HEADER_LEN_V1 + 2, mavlink.HEADER_LEN_V2 + 2


def wait_readable(fds, timeout: float, spin: float = 0.0) -> list:
    """The readable ones of ``fds`` (sockets or descriptors), waiting at most
    ``timeout`` s: first polling for ``spin`` s (at most ``timeout``), with
    the core yielded to whatever else is runnable between polls, then
    sleeping in ``select``.  A process that sleeps at once pays a scheduler
    wake-up when the datagram comes, on both ends of the wire; one that polls
    for a lockstep peer's answer, which usually comes within a millisecond,
    does not.  Raises what ``select`` raises (a closed socket)."""
    if spin > 0.0:
        end = time.perf_counter() + min(spin, timeout)
        while time.perf_counter() < end:
            os.sched_yield()
            ready = select.select(fds, [], [], 0.0)[0]
            if ready:
                return ready
    return select.select(fds, [], [], max(0.0, timeout))[0]


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'HOST:PORT' or 'PORT' -> (host, port), with a clear error."""
    host, _, port = text.rpartition(":")
    host = host or default_host
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"address {text!r}: port must be a number") from None
    if not 0 < number < 65536:
        raise ValueError(f"address {text!r}: port must be 1-65535")
    return host, number


def _connection(url: str, system: int, component: int):
    conn = mavutil.mavlink_connection(url, source_system=system, source_component=component,
                                      dialect="common", robust_parsing=True, autoreconnect=True)
    conn.mav.robust_parsing = True
    return conn


def udp_server(host: str, port: int, system: int, component: int):
    """A socket bound to host:port that replies to the last peer heard."""
    return _connection(f"udpin:{host}:{port}", system, component)


def udp_client(host: str, port: int, system: int, component: int):
    """A socket that sends to host:port (and gets its replies).

    Bound before its first send to the local address the kernel routes
    host:port from (127.0.0.1 for a loopback peer): an unbound UDP socket's
    first send binds it to 0.0.0.0, where anyone on any network could talk to
    it."""
    conn = _connection(f"udpout:{host}:{port}", system, component)
    bind_to_route(conn.port, host, port)
    return conn


def bind_to_route(sock: socket.socket, host: str, port: int) -> None:
    """Bind an unbound sending socket to the local address that routes to
    host:port (see :func:`udp_client`); left to the first send when there is
    no route yet."""
    try:
        sock.bind((_source_address(host, port), 0))
    except OSError:
        pass  # no route now: the first send binds it, as before


def _source_address(host: str, port: int) -> str:
    """The local address a datagram to host:port leaves from (no packet is sent)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.connect((host, port))
        return probe.getsockname()[0]


def receive(conn, limit: int = 1000):
    """Every message that has arrived on ``conn`` (non-blocking), valid ones only.

    Returns (messages, bad) where ``bad`` counts datagrams pymavlink could not
    parse (wrong CRC, truncated, unknown id...).
    """
    messages, bad = [], 0
    for _ in range(limit):
        try:
            msg = conn.recv_msg()
        except Exception:  # noqa: BLE001 -- pymavlink raises assorted errors on garbage
            bad += 1
            continue
        if msg is None:
            break
        if msg.get_type() == "BAD_DATA":
            bad += 1
            continue
        messages.append(msg)
    return messages, bad



class _Frames:
    """A pymavlink ``file`` that keeps what is written (one packed frame per write)."""

    def __init__(self):
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


class DatagramBatcher:
    """Frames packed by the pymavlink connection ``conn``, sent in as few UDP
    datagrams as fit, each at most ``limit`` bytes of whole frames.

    MAVLink over UDP allows several frames in one datagram (receivers parse
    each datagram as bytes of the stream; a frame never straddles two
    datagrams here).  Each message is packed by ``conn.mav`` when it is
    added, as ``MAVLink.send`` packs it (sequence number, signing), so the
    bytes are those one datagram per message would carry; only the number of
    send calls, and of the receiver's wake-ups, drops.  :meth:`add` sends
    each datagram as it fills; :meth:`flush` sends the rest.
    """

    def __init__(self, conn, limit: int = MAX_BATCH):
        self.conn = conn
        self.limit = limit
        self._frames: list[bytes] = []
        self._size = 0
        #: the caller's clock reading when the oldest unsent frame was added (None: nothing waits)
        self.since: float | None = None

    def add(self, messages, now: float | None = None) -> None:
        if not messages:
            return
        mav, collector = self.conn.mav, _Frames()
        mav.file = collector
        try:
            for msg in messages:
                mav.send(msg)
        finally:
            mav.file = self.conn
        for frame in collector.frames:
            if self._frames and self._size + len(frame) > self.limit:
                self.flush()
            if not self._frames:
                self.since = now
            self._frames.append(frame)
            self._size += len(frame)

    def flush(self) -> None:
        if self._frames:
            data, self._frames, self._size, self.since = b"".join(self._frames), [], 0, None
            self.conn.write(data)


def send_batched(conn, messages, limit: int = MAX_BATCH) -> None:
    """Send ``messages`` on ``conn`` now, in as few datagrams as fit
    (:class:`DatagramBatcher`)."""
    batcher = DatagramBatcher(conn, limit)
    batcher.add(messages)
    batcher.flush()
