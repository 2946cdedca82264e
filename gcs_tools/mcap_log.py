"""MAVLink telemetry logged to MCAP that Foxglove opens (docs/architecture.md, docs/foxglove.md).

Writing: :class:`McapLogger`
----------------------------
Every MAVLink message given to :meth:`McapLogger.write` goes on a channel per
source and type, topic ``/mavlink/{sysid}/{compid}/{TYPE}``, as **protobuf**
(message and schema encoding ``protobuf``, schema name ``mavlink.{TYPE}``)
with a descriptor generated at run time from the pymavlink class of the
message by :mod:`uuv_core.mavlink.protobuf` (the vehicle's own log can take
the same): the message's fields with their C types' widths, ``char[N]`` as
``string``, ``uint8_t[N]`` as ``bytes``, other arrays as packed ``repeated``
fields, the XML's descriptions, units and enums as the descriptor's comments,
plus ``_seq``, ``_sysid`` and ``_compid``.  Floats keep their IEEE bits:
NaN and +-inf are written and read back as they came.  A SETUP_SIGNING's key is
written as zeros.

MCAP ``log_time`` is the receive time (wall clock, ns since the Unix epoch);
``publish_time`` is the vehicle time (ns) when the message carries one
(``time_usec``, ``time_boot_ms`` * 1000 or ``usec``, the first the message
has), else the receive time; the MCAP ``sequence`` is the channel's message
counter.

The derived channels (:mod:`gcs_tools.foxglove_derived`: ``/vehicle/pose_truth``,
``/vehicle/pose_estimate``, ``/vehicle/pose_reference`` as
``foxglove.PoseInFrame``, ``/tf`` as ``foxglove.FrameTransform``, ``/log`` as
``foxglove.Log``) and, with ``scene=`` (a
:class:`gcs_tools.foxglove_scene.SceneBuilder`), the 3-D scene's
``/scene/...`` channels (``foxglove.SceneUpdate``) are foxglove-sdk
messages, encoded by the SDK as protobuf with the SDK's schemas: the same
types the live view serves.

Durability: chunks are small (``chunk_size``) and the chunk in progress is
forced out -- mcap's ``Writer.flush()``, which finalizes the open chunk and
flushes the stream (on an mcap without it, the same two private steps) --
and the file fsync'ed at most ``flush_interval`` seconds after the oldest
message in it was given to :meth:`McapLogger.write`, also when writes stop.
A killed logger so loses at most the last ``flush_interval`` seconds.

Threads and signals: :meth:`McapLogger.write` encodes in the caller's thread
and queues without a lock; one writer thread owns the mcap ``Writer``.
:meth:`McapLogger.close` writes what is queued, the last chunk, the summary
(statistics, schema and channel repeats, chunk and message indexes) and the
footer; it is idempotent, thread-safe and safe from a signal handler (Python
runs handlers in the main thread, never in the middle of the writer thread's
record writing).

Reading: :func:`read_log`
-------------------------
Opens a complete file through its summary, and recovers a file that a killed
logger left (truncated anywhere, no summary or footer) by streaming its
records and stopping cleanly at the first incomplete or corrupt one: every
message of every complete chunk (CRC-checked) is kept.  The records are
parsed here (the MCAP format's few record layouts), and a message is sliced
out of its chunk only when it is asked for.
:meth:`LogContents.messages` decodes every channel it can: protobuf by the
channel's own descriptor (:class:`uuv_core.mavlink.protobuf.DescriptorSet`),
JSON by ``json``.  :meth:`LogContents.mavlink` yields :class:`LoggedMessage`
objects that read like pymavlink messages, so
:func:`gcs_tools.flight_record.record_from_messages` runs on a log; it reads
the protobuf logs and the JSON logs written before them
(:mod:`gcs_tools.mcap_json`: NaN and +-inf there were ``null`` or absent, read
back as NaN).
"""
from __future__ import annotations

import atexit
import collections
import io
import json
import os
import re
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from mcap.reader import make_reader
from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer

from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.protobuf import TIME_FIELDS, T_BYTES, DescriptorSet, MessageType, is_mavlink_class, message_type

from .foxglove_derived import (
    FRAME_BASE_LINK, FRAME_NED, FRAME_WORLD, SEVERITY_TO_FOXGLOVE_LEVEL, TOPIC_LOG, TOPIC_POSE_ESTIMATE,
    TOPIC_POSE_REFERENCE, TOPIC_POSE_TRUTH, TOPIC_TF, DerivedBuilder,
)
from .mcap_json import json_decoder, json_fields

__all__ = [
    "McapLogger", "read_log", "LogContents", "ChannelInfo", "LoggedMessage", "SEVERITY_TO_FOXGLOVE_LEVEL",
    "TOPIC_POSE_TRUTH", "TOPIC_POSE_ESTIMATE", "TOPIC_POSE_REFERENCE", "TOPIC_LOG", "TOPIC_TF", "FRAME_NED",
    "FRAME_WORLD", "FRAME_BASE_LINK", "MAVLINK_ENCODING",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""
LIBRARY = "falcon-uuv-hil gcs_tools.mcap_log"
#: the message (and schema) encoding of the MAVLink channels written
MAVLINK_ENCODING = "protobuf"


@dataclass
class _Item:
    """One received message, encoded by :meth:`McapLogger.write`, for the writer thread."""

    mtype: MessageType
    key: tuple  # (sysid, compid, TYPE)
    receive_ns: int
    publish_ns: int
    data: bytes
    derived: list  # [(topic, protobuf bytes)]
    queued_at: float  # time.monotonic() at write()


def _compression(name: str) -> CompressionType:
    try:
        return {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                "": CompressionType.NONE}[str(name).lower()]
    except KeyError:
        raise ValueError(f"compression must be zstd, lz4 or none, not {name!r}") from None


class McapLogger:
    """Logs MAVLink messages to an MCAP file (see the module docstring).

    :param path: the file to create (overwritten).
    :param origin: the local NED origin; without it there is no truth pose
        (HIL_STATE_QUATERNION carries lat/lon/alt).
    :param chunk_size: uncompressed bytes at which mcap closes a chunk.
    :param flush_interval: at most this many seconds pass between a message's
        :meth:`write` and its chunk reaching the file; ``None`` or 0 leaves
        chunking to ``chunk_size`` alone.
    :param compression: ``"zstd"``, ``"lz4"`` or ``"none"``.
    :param fsync: fsync the file after each forced flush (and on close).
    :param derived: write the derived Foxglove channels (``/vehicle/...``, ``/log``, ``/tf``).
    :param scene: a :class:`gcs_tools.foxglove_scene.SceneBuilder` whose
        scene messages are written too (``/scene/...``); None: no scene.
    :param metadata: extra ``str -> str`` for the file's ``falcon_uuv`` metadata record.
    :param max_backlog: :meth:`write` waits while this many messages are
        queued for the writer thread (back-pressure instead of unbounded memory).

    Threads and signals: :meth:`write` encodes the message in the caller's
    thread and queues it (``collections.deque.append``: atomic, no lock); one
    writer thread owns the mcap ``Writer`` (under ``self._lock``), registers
    schemas and channels, adds the messages and forces the flushes.  Python
    runs signal handlers in the main thread only, so a handler can never
    interrupt the mcap writer half-way through a record, and a handler that
    calls :meth:`close` in the middle of a :meth:`write` has no lock of its
    own thread to wait for.
    """

    def __init__(self, path, origin: Origin | None = None, chunk_size: int = 32 * 1024,
                 flush_interval: float | None = 0.5, compression: str = "zstd", fsync: bool = True,
                 derived: bool = True, metadata: dict[str, str] | None = None, max_backlog: int = 100_000,
                 scene=None):
        self.path = Path(path)
        self.origin = origin
        self.flush_interval = float(flush_interval) if flush_interval else None
        self._fsync = fsync
        self._builder = DerivedBuilder(origin) if derived else None
        self._scene = scene
        self._sdk_schemas: dict[str, tuple[str, str, bytes]] = {}  # derived/scene topic -> (name, encoding, data)
        self._max_backlog = int(max_backlog)
        self._idle_sleep = min(0.01, self.flush_interval / 10) if self.flush_interval else 0.01
        self._lock = threading.RLock()  # the mcap Writer and the file
        self._queue: collections.deque[_Item] = collections.deque()
        self._closing = False  # no more writes accepted
        self._finished = False  # finishing attempted, file closed
        self._complete = False  # summary and footer written
        self._error: BaseException | None = None
        self._flush_requests = 0
        self._flushes = 0
        self._pending_since: float | None = None  # queued_at of the oldest message in the open chunk
        self._types: dict[type, MessageType] = {}
        self._schema_ids: dict[object, int] = {}  # MAVLink schema name or ("sdk", Foxglove schema name) -> id
        self._channels: dict[object, int] = {}  # (sysid, compid, TYPE) or derived topic -> id
        self._topics: dict[int, str] = {}
        self._counts: dict[int, int] = {}
        self._mavlink_messages = 0
        self._derived_messages = 0
        self._skipped = 0
        self._after_close = 0
        self._file = open(self.path, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=int(chunk_size),
                                  compression=_compression(compression))
            self._writer.start(profile=PROFILE, library=LIBRARY)
            info = {"dialect": mavlink.__name__.rsplit(".", 1)[-1], "wire_protocol": mavlink.WIRE_PROTOCOL_VERSION,
                    "mavlink_encoding": f"{MAVLINK_ENCODING} (uuv_core.mavlink.protobuf)", "frame": FRAME_NED}
            if origin is not None:
                info.update(origin_latitude=repr(origin.latitude), origin_longitude=repr(origin.longitude),
                            origin_altitude=repr(origin.altitude))
            info.update({str(k): str(v) for k, v in (metadata or {}).items()})
            self._writer.add_metadata("falcon_uuv", info)
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._thread = threading.Thread(target=self._run, name=f"mcap-writer {self.path.name}", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    # -- the caller's side: encode and queue ----------------------------------------------------

    def write(self, msg, receive_time_ns: int | None = None) -> bool:
        """Log one pymavlink message received at ``receive_time_ns`` (wall
        clock, ns; default: now).  Returns False for what is not logged:
        BAD_DATA and unknown messages, and anything after :meth:`close`.
        Raises RuntimeError if the writer thread has failed (e.g. disk full)."""
        if receive_time_ns is None:
            receive_time_ns = time.time_ns()
        if self._error is not None:
            raise RuntimeError(f"MCAP logger {self.path} failed: {self._error!r}") from self._error
        if self._closing:
            self._after_close += 1
            return False
        cls = type(msg)
        mtype = self._types.get(cls)
        if mtype is None:
            if not is_mavlink_class(cls):
                self._skipped += 1
                return False
            mtype = self._types.setdefault(cls, message_type(cls))
        receive_ns = int(receive_time_ns)
        data, vehicle_us = mtype.encode(msg)
        publish_ns = vehicle_us * 1000 if vehicle_us is not None and vehicle_us >= 0 else receive_ns
        publish_ns = min(publish_ns, 2**64 - 1)
        derived = []
        if self._builder is not None:
            for topic, message, _ in self._builder.update(msg, receive_ns):
                derived.append((topic, self._sdk_encode(topic, message)))
        if self._scene is not None:
            for topic, message in self._scene.update(msg, receive_ns):
                derived.append((topic, self._sdk_encode(topic, message)))
        if len(self._queue) >= self._max_backlog:
            while len(self._queue) >= self._max_backlog and not self._closing and self._thread.is_alive():
                time.sleep(0.001)
        if self._closing:
            self._after_close += 1
            return False
        self._queue.append(_Item(mtype, (int(msg.get_srcSystem()), int(msg.get_srcComponent()), cls.msgname),
                                 receive_ns, publish_ns, data, derived, time.monotonic()))
        return True

    def _sdk_encode(self, topic: str, message) -> bytes:
        """A foxglove-sdk message's protobuf bytes; its schema noted for the topic."""
        if topic not in self._sdk_schemas:
            schema = type(message).get_schema()
            self._sdk_schemas[topic] = (schema.name, schema.encoding, bytes(schema.data))
        return message.encode()

    # -- the writer thread ---------------------------------------------------------------------

    def _run(self) -> None:
        queue = self._queue
        try:
            while True:
                if queue:
                    with self._lock:
                        for _ in range(min(len(queue), 2000)):
                            self._add_item(queue.popleft())
                        self._maybe_flush()
                    continue
                if self._closing:
                    break
                with self._lock:
                    self._maybe_flush()
                time.sleep(self._idle_sleep)
            with self._lock:
                while queue:
                    self._add_item(queue.popleft())
                self._finish_locked()
        except BaseException as exc:  # disk full, ...: write() reports it; close() still tries to finish
            self._error = exc

    def _add_item(self, item: _Item) -> None:
        channel_id = self._channels.get(item.key)
        if channel_id is None:
            mtype = item.mtype
            schema_id = self._schema_ids.get(mtype.name)
            if schema_id is None:
                schema_id = self._writer.register_schema(mtype.name, MAVLINK_ENCODING, mtype.descriptor)
                self._schema_ids[mtype.name] = schema_id
            sysid, compid, kind = item.key
            channel_id = self._register_channel(item.key, f"/mavlink/{sysid}/{compid}/{kind}", schema_id,
                                                MAVLINK_ENCODING)
        self._add(channel_id, item.receive_ns, item.publish_ns, item.data)
        self._mavlink_messages += 1
        for topic, data in item.derived:
            channel_id = self._channels.get(topic)
            if channel_id is None:
                name, encoding, schema_data = self._sdk_schemas[topic]
                schema_id = self._schema_ids.get(("sdk", name))
                if schema_id is None:
                    schema_id = self._writer.register_schema(name, encoding, schema_data)
                    self._schema_ids[("sdk", name)] = schema_id
                channel_id = self._register_channel(topic, topic, schema_id, encoding)
            self._add(channel_id, item.receive_ns, item.publish_ns, data)
            self._derived_messages += 1
        if self._pending_since is None or item.queued_at < self._pending_since:
            self._pending_since = item.queued_at

    def _register_channel(self, key, topic: str, schema_id: int, message_encoding: str) -> int:
        channel_id = self._writer.register_channel(topic, message_encoding, schema_id)
        self._channels[key] = channel_id
        self._topics[channel_id] = topic
        self._counts[channel_id] = 0
        return channel_id

    def _add(self, channel_id: int, log_time: int, publish_time: int, data: bytes) -> None:
        count = self._counts[channel_id]
        self._writer.add_message(channel_id, log_time=log_time, data=data, publish_time=publish_time,
                                 sequence=count & 0xFFFFFFFF)
        self._counts[channel_id] = count + 1

    def _maybe_flush(self) -> None:
        if self._flush_requests:
            self._flush_requests = 0
            self._flush_locked()
        elif (self.flush_interval and self._pending_since is not None
              and time.monotonic() - self._pending_since >= self.flush_interval - 2 * self._idle_sleep):
            self._flush_locked()

    def _flush_locked(self) -> None:
        """Force the open chunk out to the file and the file to the disk."""
        if self._finished:
            return
        writer_flush = getattr(self._writer, "flush", None)
        if writer_flush is not None:  # mcap >= 1.6: finishes the open chunk, flushes the stream
            writer_flush()
        else:  # older mcap: the same two private steps that Writer.flush() takes
            self._writer._Writer__finalize_chunk()
            self._writer._Writer__flush()
            self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._pending_since = None
        self._flushes += 1

    def _finish_locked(self) -> None:
        if self._finished:
            return
        self._finished = True
        try:
            self._writer.finish()
            self._file.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
            self._complete = True
        finally:
            self._file.close()

    # -- control -------------------------------------------------------------------------------

    def flush(self, timeout: float = 5.0) -> None:
        """Write what is queued and the chunk in progress to the file now (and fsync)."""
        if self._closing or not self._thread.is_alive():
            return
        target = self._flushes + 1
        self._flush_requests += 1
        deadline = time.monotonic() + timeout
        while self._flushes < target and self._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.001)

    def close(self, timeout: float = 30.0) -> bool:
        """Finish the file: what is queued, the last chunk, the summary and
        footer.  Idempotent, thread-safe, fine from a signal handler (see the
        class docstring).  Returns True once the file is finished with its
        summary; False if finishing failed (the file is then recoverable as a
        killed logger's) or did not end within ``timeout``."""
        self._closing = True
        thread = self._thread
        if thread is not threading.current_thread():
            thread.join(timeout)
        if not self._finished and not thread.is_alive():
            # the writer thread failed: finish what can be finished
            with self._lock:
                try:
                    while self._queue:
                        self._add_item(self._queue.popleft())
                except BaseException:
                    self._queue.clear()
                try:
                    self._finish_locked()
                except BaseException:
                    pass
        if self._finished:
            try:
                atexit.unregister(self.close)
            except Exception:
                pass
        return self._complete

    @property
    def closed(self) -> bool:
        return self._finished

    def stats(self) -> dict:
        """``messages`` written (``mavlink`` + ``derived``), per topic
        (``by_topic``), ``queued`` for the writer thread, ``skipped``
        (BAD_DATA, unknown), ``after_close``, ``flushes`` (forced), ``closed``."""
        counts, topics = dict(self._counts), dict(self._topics)
        return {
            "messages": self._mavlink_messages + self._derived_messages,
            "mavlink": self._mavlink_messages,
            "derived": self._derived_messages,
            "by_topic": {topics[c]: n for c, n in counts.items()},
            "queued": len(self._queue),
            "skipped": self._skipped,
            "after_close": self._after_close,
            "flushes": self._flushes,
            "closed": self._finished,
            "complete": self._complete,
        }

    def __enter__(self) -> "McapLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    schema_name: str
    schema: dict | None  #: the parsed JSON Schema (None if absent or not JSON)
    message_encoding: str
    count: int
    channel_id: int
    schema_encoding: str = ""  #: ``protobuf``, ``jsonschema`` (the JSON logs) or '' without a schema
    schema_data: bytes = b""  #: the schema as written (a FileDescriptorSet for protobuf)


class LoggedMessage:
    """A logged MAVLink message that reads like a pymavlink one: ``get_type()``,
    ``get_srcSystem()``, ``get_srcComponent()``, ``get_seq()``,
    ``get_fieldnames()``, ``to_dict()`` and the fields as attributes (arrays,
    ``uint8_t[N]`` among them, as lists of numbers, char fields as str).
    Also ``log_time_ns``, ``publish_time_ns``, ``vehicle_time_us`` and
    pymavlink's ``_timestamp`` (receive time, s)."""

    def __init__(self, kind: str, fields: dict, sysid: int, compid: int, seq: int, log_time_ns: int,
                 publish_time_ns: int, vehicle_time_us: int | None, names: tuple[str, ...] | None = None):
        self.__dict__.update(fields)
        self._mav_type = kind
        self._mav_fields = tuple(fields) if names is None else names
        self._mav_src = (sysid, compid)
        self._mav_seq = seq
        self.log_time_ns = log_time_ns
        self.publish_time_ns = publish_time_ns
        self.vehicle_time_us = vehicle_time_us
        self._timestamp = log_time_ns * 1e-9

    def get_type(self) -> str:
        return self._mav_type

    def get_srcSystem(self) -> int:
        return self._mav_src[0]

    def get_srcComponent(self) -> int:
        return self._mav_src[1]

    def get_seq(self) -> int:
        return self._mav_seq

    def get_msgId(self) -> int | None:
        return getattr(mavlink, f"MAVLINK_MSG_ID_{self._mav_type}", None)

    def get_fieldnames(self) -> list[str]:
        return list(self._mav_fields)

    def to_dict(self) -> dict:
        out = {"mavpackettype": self._mav_type}
        out.update({name: getattr(self, name) for name in self._mav_fields})
        return out

    def __repr__(self) -> str:
        body = ", ".join(f"{name} : {getattr(self, name)}" for name in self._mav_fields)
        return f"{self._mav_type} {{{body}}}"


_MAVLINK_TOPIC = re.compile(r"^/mavlink/(\d+)/(\d+)/([A-Z0-9_]+)$")

# the MCAP records (https://mcap.dev/spec), the opcodes read here
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_METADATA = 1, 2, 3, 4, 5, 6, 12
_OP_LAST = 15  # DATA_END: the last opcode the format defines
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


class _Corrupt(ValueError):
    """A record that is incomplete or not what the format allows."""


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise _Corrupt("a string runs past its record")
    return bytes(buf[pos:pos + n]).decode(), pos + n


def _string_map(buf, pos: int) -> tuple[dict[str, str], int]:
    (size,) = _U32.unpack_from(buf, pos)
    pos += 4
    end = pos + size
    if end > len(buf):
        raise _Corrupt("a map runs past its record")
    out = {}
    while pos < end:
        key, pos = _string(buf, pos)
        value, pos = _string(buf, pos)
        out[key] = value
    return out, pos


def _schema_record(buf) -> Schema:
    (schema_id,) = _U16.unpack_from(buf, 0)
    name, pos = _string(buf, 2)
    encoding, pos = _string(buf, pos)
    (n,) = _U32.unpack_from(buf, pos)
    if pos + 4 + n > len(buf):
        raise _Corrupt("schema data runs past its record")
    return Schema(id=schema_id, name=name, encoding=encoding, data=bytes(buf[pos + 4:pos + 4 + n]))


def _channel_record(buf) -> Channel:
    channel_id, schema_id = struct.unpack_from("<HH", buf, 0)
    topic, pos = _string(buf, 4)
    encoding, pos = _string(buf, pos)
    metadata, _ = _string_map(buf, pos)
    return Channel(id=channel_id, topic=topic, message_encoding=encoding, metadata=metadata, schema_id=schema_id)


def _chunk_records(buf) -> bytes:
    """A chunk record's records, decompressed and CRC-checked."""
    _, _, size, crc = _CHUNK_HEAD.unpack_from(buf, 0)
    compression, pos = _string(buf, _CHUNK_HEAD.size)
    (n,) = _U64.unpack_from(buf, pos)
    pos += 8
    if pos + n > len(buf):
        raise _Corrupt("chunk data runs past its record")
    data = buf[pos:pos + n]
    if compression == "zstd":
        import zstandard
        data = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame
        data = lz4.frame.decompress(data)
    elif compression:
        raise _Corrupt(f"unknown chunk compression {compression!r}")
    if len(data) != size:
        raise _Corrupt(f"chunk of {len(data)} bytes, its record says {size}")
    if crc and zlib.crc32(data) != crc:
        raise _Corrupt("chunk CRC mismatch")
    return data


@dataclass
class _ScanState:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    footer: bool = False
    stop_reason: str | None = None
    first_ns: int | None = None
    last_ns: int | None = None
    messages: int = 0


def _records(f, size: int) -> Iterator[tuple[int, int, bytes | None]]:
    """(offset, opcode, content) of the file's top-level records after the
    magic, up to the footer; content None for the records skipped here.
    Raises _Corrupt at the first incomplete or unknown one, or at the end
    of a file without a footer."""
    pos = len(MCAP_MAGIC)
    f.seek(pos)
    while pos < size:
        if size - pos < _RECORD_HEAD.size:
            raise _Corrupt(f"at byte {pos}: the file ends inside a record header")
        opcode, length = _RECORD_HEAD.unpack(f.read(_RECORD_HEAD.size))
        if not 1 <= opcode <= _OP_LAST:
            raise _Corrupt(f"at byte {pos}: no MCAP record has opcode {opcode:#x}")
        end = pos + _RECORD_HEAD.size + length
        if end > size:
            raise _Corrupt(f"at byte {pos}: the file ends inside a record (opcode {opcode:#x}, {length} bytes)")
        if opcode in (_OP_CHUNK, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_METADATA, _OP_FOOTER):
            content = f.read(length)
        else:
            f.seek(length, io.SEEK_CUR)
            content = None
        yield pos, opcode, content
        pos = end
        if opcode == _OP_FOOTER:
            return
    raise _Corrupt(f"at byte {pos}: the file ends without its footer (a logger killed or still writing)")


def _scan(path: Path, state: _ScanState, select: Callable[[Channel, Schema | None], Any] | None = None
          ) -> Iterator[tuple[Channel, Any, int, int, bytes]]:
    """Stream the file's records; stop cleanly at the first incomplete or
    corrupt one (recording why in ``state.stop_reason``; a chunk counts
    whole or not at all).  Every message is counted in ``state``; those of
    the channels that ``select(channel, schema)`` gives something for are
    yielded as (channel, that, log_time, publish_time, data)."""
    chosen: dict[int, Any] = {}
    schemas, channels, counts = state.schemas, state.channels, state.counts

    def pick(channel_id: int):
        channel = channels[channel_id]
        value = chosen[channel_id] = select(channel, schemas.get(channel.schema_id)) if select else None
        return value

    with open(path, "rb") as f:
        f.seek(0, io.SEEK_END)
        size = f.tell()
        f.seek(0)
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC[:len(head)]:
            raise ValueError(f"{path}: not an MCAP file")
        if len(head) < len(MCAP_MAGIC):
            state.stop_reason = "file ends inside the magic"
            return
        records = _records(f, size)
        while True:
            try:
                pos, opcode, content = next(records)
            except StopIteration:
                return
            except (_Corrupt, struct.error, OSError) as exc:
                state.stop_reason = str(exc)
                return
            try:
                if opcode == _OP_CHUNK:
                    out, counted = _read_chunk(_chunk_records(content), state, chosen, select is not None, pick)
                elif opcode == _OP_MESSAGE:  # a message outside any chunk
                    out, counted = _read_chunk(_RECORD_HEAD.pack(opcode, len(content)) + content, state, chosen,
                                               select is not None, pick)
                else:
                    out, counted = (), ()
                    if opcode == _OP_SCHEMA:
                        schema = _schema_record(content)
                        schemas.setdefault(schema.id, schema)
                    elif opcode == _OP_CHANNEL:
                        channel = _channel_record(content)
                        channels.setdefault(channel.id, channel)
                    elif opcode == _OP_METADATA:
                        name, p = _string(content, 0)
                        state.metadata[name], _ = _string_map(content, p)
                    elif opcode == _OP_FOOTER:
                        state.footer = True
            except Exception as exc:  # a truncated, corrupt or undecompressable chunk or record
                state.stop_reason = f"at byte {pos}: record dropped: {type(exc).__name__}: {exc}"
                return
            for channel_id, n, first, last in counted:
                counts[channel_id] = counts.get(channel_id, 0) + n
                state.messages += n
                if state.first_ns is None or first < state.first_ns:
                    state.first_ns = first
                if state.last_ns is None or last > state.last_ns:
                    state.last_ns = last
            yield from out


def _read_chunk(data: bytes, state: _ScanState, chosen: dict, selecting: bool, pick):
    """The records of a chunk: (the messages to yield, per channel (id,
    count, first and last log time)); its schemas and channels are
    registered with ``state`` as they come (a chunk that fails after them
    loses only its messages)."""
    out = []
    counted: dict[int, list] = {}
    pos, end = 0, len(data)
    head, message_head = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    channels = state.channels
    while pos < end:
        opcode, length = head(data, pos)
        body = pos + 9
        nxt = body + length
        if nxt > end:
            raise _Corrupt("a record runs past its chunk")
        if opcode == _OP_MESSAGE:
            if length < 22:
                raise _Corrupt("a message record too short")
            channel_id, _, log_time, publish_time = message_head(data, body)
            if channel_id in channels:
                entry = counted.get(channel_id)
                if entry is None:
                    counted[channel_id] = [1, log_time, log_time]
                else:
                    entry[0] += 1
                    if log_time < entry[1]:
                        entry[1] = log_time
                    elif log_time > entry[2]:
                        entry[2] = log_time
                if selecting:
                    what = chosen[channel_id] if channel_id in chosen else pick(channel_id)
                    if what is not None:
                        out.append((channels[channel_id], what, log_time, publish_time, data[body + 22:nxt]))
        elif opcode == _OP_SCHEMA:
            schema = _schema_record(data[body:nxt])
            state.schemas.setdefault(schema.id, schema)
        elif opcode == _OP_CHANNEL:
            channel = _channel_record(data[body:nxt])
            channels.setdefault(channel.id, channel)
        pos = nxt
    return out, [(cid, n, first, last) for cid, (n, first, last) in counted.items()]


def _parse_schema(schema: Schema | None) -> dict | None:
    if schema is None or schema.encoding != "jsonschema":
        return None
    try:
        return json.loads(schema.data)
    except ValueError:
        return None


def _channel_info(channel: Channel, schema: Schema | None, count: int) -> ChannelInfo:
    return ChannelInfo(channel.topic, schema.name if schema else "", _parse_schema(schema), channel.message_encoding,
                       int(count), channel.id, schema.encoding if schema else "", bytes(schema.data) if schema else b"")


def _json_decode(data: bytes):
    return json.loads(data)


class LogContents:
    """What :func:`read_log` found in a file.

    :ivar complete: the file has its summary and footer (a clean close).
    :ivar channels: topic -> :class:`ChannelInfo`, with the message count
        (from the summary's statistics, or counted while recovering).
    :ivar message_count: messages in the file (or recovered).
    :ivar start_ns: oldest log time (receive time, ns); None without messages.
    :ivar recovered_until_ns: newest log time in the file or recovered.
    :ivar metadata: the file's metadata records, by name.
    :ivar stop_reason: for an incomplete file, where and why recovery stopped.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.complete = False
        self.channels: dict[str, ChannelInfo] = {}
        self.message_count = 0
        self.start_ns: int | None = None
        self.recovered_until_ns: int | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        self.stop_reason: str | None = None

    def _load(self) -> "LogContents":
        summary = None
        with open(self.path, "rb") as f:
            f.seek(0, io.SEEK_END)
            size = f.tell()
            if size >= 2 * len(MCAP_MAGIC):
                f.seek(size - len(MCAP_MAGIC))
                if f.read() == MCAP_MAGIC:
                    f.seek(0)
                    try:
                        summary = make_reader(f).get_summary()
                    except Exception:  # a damaged tail: recover as if truncated
                        summary = None
        if summary is not None and summary.statistics is not None:
            self.complete = True
            stats = summary.statistics
            for channel in summary.channels.values():
                self.channels[channel.topic] = _channel_info(channel, summary.schemas.get(channel.schema_id),
                                                             stats.channel_message_counts.get(channel.id, 0))
            self.message_count = int(stats.message_count)
            if self.message_count:
                self.start_ns, self.recovered_until_ns = int(stats.message_start_time), int(stats.message_end_time)
            # metadata records sit in the data section: read the (small) head for them
            self.metadata = _read_metadata(self.path)
            return self
        state = _ScanState()
        for _ in _scan(self.path, state):
            pass
        self.stop_reason = state.stop_reason
        self.metadata = state.metadata
        for channel_id, channel in state.channels.items():
            self.channels[channel.topic] = _channel_info(channel, state.schemas.get(channel.schema_id),
                                                         state.counts.get(channel_id, 0))
        self.message_count = state.messages
        self.start_ns, self.recovered_until_ns = state.first_ns, state.last_ns
        return self

    def messages(self, topics: Iterable[str] | str | None = None) -> Iterator[tuple[str, int, int, dict]]:
        """(topic, log_time_ns, publish_time_ns, decoded message) of every
        channel (of ``topics`` if given) in file order (the order received),
        from every readable chunk: protobuf as a dict by the channel's
        descriptor (:meth:`uuv_core.mavlink.protobuf.DescriptorSet.decoder`:
        every field, proto3's defaults where omitted), JSON as parsed.
        Channels of another encoding are left out."""
        wanted = {topics} if isinstance(topics, str) else (set(topics) if topics is not None else None)
        pools: dict[int, DescriptorSet] = {}

        def select(channel: Channel, schema: Schema | None):
            if wanted is not None and channel.topic not in wanted:
                return None
            return _payload_decoder(channel, schema, pools)

        for channel, decode, log_time, publish_time, data in _scan(self.path, _ScanState(), select):
            yield channel.topic, log_time, publish_time, decode(data)

    def mavlink(self, types: Iterable[str] | str | None = None) -> Iterator[LoggedMessage]:
        """The logged MAVLink messages (of ``types`` if given) as
        :class:`LoggedMessage` objects, in the order received."""
        wanted = {types} if isinstance(types, str) else (set(types) if types is not None else None)

        def select(channel: Channel, schema: Schema | None):
            match = _MAVLINK_TOPIC.match(channel.topic)
            if not match or (wanted is not None and match.group(3) not in wanted):
                return None
            return _mavlink_reader(match.group(3), channel, schema)

        for _, read, log_time, publish_time, data in _scan(self.path, _ScanState(), select):
            yield read(data, log_time, publish_time)

    def origin(self) -> Origin | None:
        """The origin the logger was given, from the file's metadata."""
        info = self.metadata.get("falcon_uuv", {})
        try:
            return Origin(float(info["origin_latitude"]), float(info["origin_longitude"]),
                          float(info["origin_altitude"]))
        except (KeyError, ValueError):
            return None

    def __repr__(self) -> str:
        return (f"LogContents({str(self.path)!r}, complete={self.complete}, channels={len(self.channels)}, "
                f"messages={self.message_count})")


def _payload_decoder(channel: Channel, schema: Schema | None, pools: dict[int, DescriptorSet]):
    """bytes -> decoded message for the channel, or None (not decodable here)."""
    if channel.message_encoding == "json":
        return _json_decode
    if channel.message_encoding == "protobuf" and schema is not None and schema.encoding == "protobuf":
        pool = pools.get(schema.id)
        if pool is None:
            try:
                pool = pools[schema.id] = DescriptorSet(schema.data)
            except (ValueError, IndexError, UnicodeDecodeError):
                return None
        try:
            return pool.decoder(schema.name)
        except KeyError:
            return None
    return None


def _mavlink_reader(kind: str, channel: Channel, schema: Schema | None):
    """(bytes, log time, publish time) -> LoggedMessage for a MAVLink channel, or None."""
    if channel.message_encoding == "protobuf":
        decode = _payload_decoder(channel, schema, {})
        if decode is None:
            return None
        fields = DescriptorSet(schema.data).messages[schema.name.lstrip(".")]
        names = [f.name for f in fields if not f.name.startswith("_")]
        blobs = [f.name for f in fields if f.type == T_BYTES]  # uint8_t[N]: a list of ints, as pymavlink has them
        time_name, scale = next(((n, s) for n, s in TIME_FIELDS if n in names), (None, 1))

        meta = [f.name for f in fields if f.name.startswith("_")]
        names = tuple(names)

        def read(data: bytes, log_time: int, publish_time: int) -> LoggedMessage:
            values = decode(data)  # a new dict: its fields become the message's
            sysid, compid, seq = values["_sysid"], values["_compid"], values["_seq"]
            for name in meta:
                del values[name]
            for name in blobs:
                values[name] = list(values[name])
            return LoggedMessage(kind, values, sysid, compid, seq, log_time, publish_time,
                                 values[time_name] * scale if time_name is not None else None, names)
        return read
    if channel.message_encoding == "json":
        names, scalars, arrays = json_decoder(_parse_schema(schema))

        def read_json(data: bytes, log_time: int, publish_time: int) -> LoggedMessage:
            rec = json.loads(data)
            return LoggedMessage(kind, json_fields(rec, names, scalars, arrays), int(rec.get("_sysid") or 0),
                                 int(rec.get("_compid") or 0), int(rec.get("_seq") or 0), log_time, publish_time,
                                 rec.get("_vehicle_time_us"))
        return read_json
    return None


def _read_metadata(path: Path) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        try:
            for record in reader.iter_metadata():
                out[record.name] = dict(record.metadata)
        except Exception:
            pass
    return out


def read_log(path) -> LogContents:
    """Open an MCAP log: a complete one through its summary, an incomplete
    one (a killed logger's) by recovering every complete chunk."""
    return LogContents(Path(path))._load()
