"""MAVLink telemetry logged to MCAP that Foxglove opens (docs/architecture.md).

Writing: :class:`McapLogger`
----------------------------
Every MAVLink message given to :meth:`McapLogger.write` goes on a channel per
source and type, topic ``/mavlink/{sysid}/{compid}/{TYPE}``, as JSON
(message encoding ``json``) with a JSON Schema (schema encoding
``jsonschema``, schema name ``mavlink.{TYPE}``) derived from the pymavlink
definition of the message (:func:`mavlink_json_schema`): integers with the
range of their C type, ``char[N]`` as strings, arrays with their fixed length,
and the field descriptions, units and enums of the dialect's XML where
pymavlink ships it.  A record keeps the message's fields plus ``_seq`` (the
MAVLink sequence number), ``_sysid``, ``_compid`` and, for the types that
have a time field, ``_vehicle_time_us`` (``time_usec``, ``time_boot_ms`` *
1000 or ``usec``, the first the message has; absent for the other types).

**JSON has no NaN**, and Foxglove's JSON Schema parser takes one ``"type"``
string per field (``["number", "null"]`` makes it refuse the channel), so a
non-finite float (NaN, +-inf) is written as:

* ``null`` inside a float array: the array's schema is ``"items":
  {"type": "number"}`` for Foxglove and ``"prefixItems"`` of ``{"type":
  ["number", "null"]}`` for each of its fixed N elements for a validator;
* an absent key for a scalar float field (``{"type": "number"}``, not in
  ``"required"``).

The reader's :meth:`LogContents.mavlink` turns both back into NaN, so the
sign of an infinity is the only thing lost.

MCAP ``log_time`` is the receive time (wall clock, ns since the Unix epoch);
``publish_time`` is the vehicle time (ns) when the message carries one, else
the receive time; the MCAP ``sequence`` is the channel's message counter.

Derived channels, in Foxglove's well-known JSON schemas, so the 3D, plot and
log panels work without set-up (their ``timestamp`` is the receive time, the
playback clock; ``publish_time`` the vehicle time):

===========================  ========================  ==========================================
topic                        schema                    from
===========================  ========================  ==========================================
``/vehicle/pose_truth``      foxglove.PoseInFrame      HIL_STATE_QUATERNION (lat/lon/alt -> NED by
                                                       the origin; needs ``origin``)
``/vehicle/pose_estimate``   foxglove.PoseInFrame      ODOMETRY x, y, z, q (frame MAV_FRAME_LOCAL_NED,
                                                       all finite)
``/vehicle/pose_reference``  foxglove.PoseInFrame      POSITION_TARGET_LOCAL_NED x, y, z, yaw
                                                       (identity orientation if yaw is ignored)
``/log``                     foxglove.Log              STATUSTEXT (MAV_SEVERITY -> foxglove level)
``/tf``                      foxglove.FrameTransform   ``world`` (ENU, z up) -> ``ned`` (constant,
                                                       repeated every second) and ``ned`` ->
                                                       ``base_link`` (the truth pose)
===========================  ========================  ==========================================

All poses are in frame ``ned`` (local NED metres from the origin; quaternions
body FRD -> NED as MAVLink gives them, reordered to x, y, z, w).

With ``scene=`` (a :class:`gcs_tools.foxglove_scene.SceneBuilder`) the log
also has the 3-D scene, ``/scene/...`` channels of ``foxglove.SceneUpdate``
in frame ``ned`` (see that module): these are protobuf (message encoding
``protobuf``, the schema the foxglove-sdk class gives), the only channels
that are not JSON; :meth:`LogContents.messages` reads the JSON channels.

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
message of every complete chunk (CRC-checked) is kept.
:meth:`LogContents.mavlink` yields :class:`LoggedMessage` objects that read
like pymavlink messages, so :func:`gcs_tools.flight_record.record_from_messages`
runs on a log.
"""
from __future__ import annotations

import atexit
import collections
import functools
import io
import json
import math
import os
import re
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink

__all__ = [
    "McapLogger", "read_log", "LogContents", "ChannelInfo", "LoggedMessage", "mavlink_json_schema", "mavlink_record",
    "FOXGLOVE_SCHEMAS", "SEVERITY_TO_FOXGLOVE_LEVEL", "TOPIC_POSE_TRUTH", "TOPIC_POSE_ESTIMATE",
    "TOPIC_POSE_REFERENCE", "TOPIC_LOG", "TOPIC_TF", "FRAME_NED", "FRAME_WORLD", "FRAME_BASE_LINK",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""
LIBRARY = "falcon-uuv-hil gcs_tools.mcap_log"

TOPIC_POSE_TRUTH = "/vehicle/pose_truth"
TOPIC_POSE_ESTIMATE = "/vehicle/pose_estimate"
TOPIC_POSE_REFERENCE = "/vehicle/pose_reference"
TOPIC_LOG = "/log"
TOPIC_TF = "/tf"
FRAME_WORLD = "world"
FRAME_NED = "ned"
FRAME_BASE_LINK = "base_link"

#: the rotation of ``ned`` in ``world`` (ENU): 180 deg about (1, 1, 0)/sqrt(2)
_NED_IN_WORLD = {"x": math.sqrt(0.5), "y": math.sqrt(0.5), "z": 0.0, "w": 0.0}
_WORLD_TF_PERIOD_NS = 1_000_000_000

# ----------------------------------------------------------------------------------------------
# JSON Schemas
# ----------------------------------------------------------------------------------------------

_INT_RANGES = {
    "int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}
_FLOAT_TYPES = {"float", "double"}
_BYTE = {"uint8_t": (0, 255)}

# field kinds, for the encoder
_K_PLAIN, _K_FLOAT, _K_FLOATS, _K_STRING, _K_INTS = range(5)

_META_SCHEMA = {
    "_seq": {"type": "integer", "minimum": 0, "maximum": 255, "description": "MAVLink packet sequence number"},
    "_sysid": {"type": "integer", "minimum": 0, "maximum": 255, "description": "MAVLink source system id"},
    "_compid": {"type": "integer", "minimum": 0, "maximum": 255, "description": "MAVLink source component id"},
}
_VEHICLE_TIME_SCHEMA = {"type": "integer", "minimum": 0,
                        "description": "the message's own time (time_usec, time_boot_ms * 1000 or usec), us"}
_TIME_FIELDS = (("time_usec", 1), ("time_boot_ms", 1000), ("usec", 1))


def _base_type(ctype: str) -> str:
    """'uint8_t_mavlink_version' -> 'uint8_t' (the generator's special case)."""
    match = re.match(r"(u?int(8|16|32|64)_t|float|double|char)", ctype)
    if not match:
        raise ValueError(f"unknown MAVLink field type {ctype!r}")
    return match.group(1)


@functools.lru_cache(maxsize=4)
def _xml_definitions(xml_path: str) -> dict[str, tuple[str, dict[str, dict[str, str]]]]:
    """{MESSAGE: (description, {field: {text, units, enum, display}})} from a
    dialect's XML and its includes; empty when the XML is not there."""
    out: dict[str, tuple[str, dict[str, dict[str, str]]]] = {}
    seen: set[str] = set()

    def load(path: Path) -> None:
        if str(path) in seen or not path.is_file():
            return
        seen.add(str(path))
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError:
            return
        for inc in root.findall("include"):
            if inc.text:
                load(path.parent / inc.text.strip())
        for msg in root.iter("message"):
            fields = {}
            for f in msg.findall("field"):
                info = {"text": " ".join((f.text or "").split())}
                for key in ("units", "enum", "display"):
                    if f.get(key):
                        info[key] = f.get(key)
                fields[f.get("name")] = info
            desc = msg.find("description")
            out[msg.get("name")] = (" ".join((desc.text or "").split()) if desc is not None else "", fields)

    load(Path(xml_path))
    return out


def _message_docs(cls) -> tuple[str, dict[str, dict[str, str]]]:
    module = __import__(cls.__module__, fromlist=["_"])
    source = getattr(module, "__file__", None)
    docs = _xml_definitions(str(Path(source).with_suffix(".xml"))) if source else {}
    if cls.msgname in docs:
        return docs[cls.msgname]
    return " ".join((cls.__doc__ or "").split()), {}


def _is_mavlink_class(cls) -> bool:
    own = vars(cls)
    return "fieldtypes" in own and "msgname" in own and "ordered_fieldnames" in own


def _field_layout(cls) -> list[tuple[str, str, int]]:
    """(name, C base type, array length or 0) in ``fieldnames`` order.

    pymavlink lists ``fieldtypes`` in ``fieldnames`` (XML) order but
    ``array_lengths`` in ``ordered_fieldnames`` (wire) order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return [(name, _base_type(ctype), int(lengths.get(name, 0)))
            for name, ctype in zip(cls.fieldnames, cls.fieldtypes)]


@functools.lru_cache(maxsize=None)
def mavlink_json_schema(cls) -> dict:
    """The JSON Schema of the JSON records :class:`McapLogger` writes for a
    pymavlink message class (see the module docstring)."""
    msg_doc, field_docs = _message_docs(cls)
    units = dict(getattr(cls, "fieldunits_by_name", {}) or {})
    enums = dict(getattr(cls, "fieldenums_by_name", {}) or {})
    displays = dict(getattr(cls, "fielddisplays_by_name", {}) or {})
    properties: dict[str, Any] = {}
    optional = set()
    for name, ctype, length in _field_layout(cls):
        if ctype == "char":
            prop: dict[str, Any] = {"type": "string", "maxLength": max(length, 1)}
        elif ctype in _FLOAT_TYPES:
            if length:
                prop = {"type": "array", "items": {"type": "number"},
                        "prefixItems": [{"type": ["number", "null"]} for _ in range(length)],
                        "minItems": length, "maxItems": length}
            else:
                prop = {"type": "number"}
                optional.add(name)
        else:
            lo, hi = _INT_RANGES[ctype]
            item = {"type": "integer", "minimum": lo, "maximum": hi}
            prop = {"type": "array", "items": item, "minItems": length, "maxItems": length} if length else item
        doc = field_docs.get(name, {})
        parts = [doc.get("text", "")]
        unit = units.get(name) or doc.get("units")
        if unit:
            parts.append(f"Units: {unit}.")
        enum = enums.get(name) or doc.get("enum")
        if enum:
            parts.append(f"Enum: {enum}.")
        display = displays.get(name) or doc.get("display")
        if display:
            parts.append(f"Display: {display}.")
        if ctype in _FLOAT_TYPES:
            nan = "a NaN or +-inf element is null" if length else "absent when NaN or +-inf"
            parts.append(f"C type {ctype}{f'[{length}]' if length else ''}; {nan}.")
        else:
            parts.append(f"C type {ctype}{f'[{length}]' if length else ''}.")
        prop["description"] = " ".join(p for p in parts if p)
        properties[name] = prop
    properties.update(json.loads(json.dumps(_META_SCHEMA)))
    if any(n in cls.fieldnames for n, _ in _TIME_FIELDS):
        properties["_vehicle_time_us"] = dict(_VEHICLE_TIME_SCHEMA)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"mavlink.{cls.msgname}",
        "description": f"MAVLink {cls.msgname} (id {cls.id}). {msg_doc}".strip(),
        "type": "object",
        "properties": properties,
        "required": [name for name in properties if name not in optional],
        "additionalProperties": False,
    }


def _time_schema(description: str) -> dict:
    return {"type": "object", "title": "time", "description": description,
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
            "required": ["sec", "nsec"]}


def _vector3_schema(description: str) -> dict:
    return {"title": "foxglove.Vector3", "description": description, "type": "object",
            "properties": {k: {"type": "number", "description": f"{k} coordinate length"} for k in "xyz"},
            "required": list("xyz")}


def _quaternion_schema(description: str) -> dict:
    return {"title": "foxglove.Quaternion", "description": description, "type": "object",
            "properties": {k: {"type": "number", "description": f"{k} value"} for k in "xyzw"},
            "required": list("xyzw")}


def _foxglove_schemas() -> dict[str, dict]:
    pose = {"title": "foxglove.Pose", "description": "Pose in 3D space", "type": "object",
            "properties": {"position": _vector3_schema("Point denoting position in 3D space"),
                           "orientation": _quaternion_schema("Quaternion denoting orientation in 3D space")},
            "required": ["position", "orientation"]}
    levels = [("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4), ("FATAL", 5)]
    return {
        "foxglove.PoseInFrame": {
            "title": "foxglove.PoseInFrame",
            "description": "A timestamped pose for an object or reference frame in 3D space",
            "type": "object",
            "properties": {"timestamp": _time_schema("Timestamp of pose"),
                           "frame_id": {"type": "string",
                                        "description": "Frame of reference for pose position and orientation"},
                           "pose": pose},
            "required": ["timestamp", "frame_id", "pose"],
        },
        "foxglove.Log": {
            "title": "foxglove.Log", "description": "A log message", "type": "object",
            "properties": {
                "timestamp": _time_schema("Timestamp of log message"),
                "level": {"title": "foxglove.LogLevel", "description": "Log level",
                          "oneOf": [{"title": name, "const": value} for name, value in levels]},
                "message": {"type": "string", "description": "Log message"},
                "name": {"type": "string", "description": "Process or node name"},
                "file": {"type": "string", "description": "Filename"},
                "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
            },
            "required": ["timestamp", "level", "message", "name", "file", "line"],
        },
        "foxglove.FrameTransform": {
            "title": "foxglove.FrameTransform",
            "description": "A transform between two reference frames in 3D space",
            "type": "object",
            "properties": {
                "timestamp": _time_schema("Timestamp of transform"),
                "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
                "child_frame_id": {"type": "string", "description": "Name of the child frame"},
                "translation": _vector3_schema("Translation component of the transform"),
                "rotation": _quaternion_schema("Rotation component of the transform"),
            },
            "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
        },
    }


#: the Foxglove well-known JSON schemas of the derived channels, by schema name
FOXGLOVE_SCHEMAS: dict[str, dict] = _foxglove_schemas()

_DERIVED_TOPICS = {
    TOPIC_POSE_TRUTH: "foxglove.PoseInFrame",
    TOPIC_POSE_ESTIMATE: "foxglove.PoseInFrame",
    TOPIC_POSE_REFERENCE: "foxglove.PoseInFrame",
    TOPIC_LOG: "foxglove.Log",
    TOPIC_TF: "foxglove.FrameTransform",
}

#: MAV_SEVERITY -> foxglove.LogLevel (EMERGENCY/ALERT/CRITICAL are FATAL, NOTICE is INFO)
SEVERITY_TO_FOXGLOVE_LEVEL = {
    mavlink.MAV_SEVERITY_EMERGENCY: 5, mavlink.MAV_SEVERITY_ALERT: 5, mavlink.MAV_SEVERITY_CRITICAL: 5,
    mavlink.MAV_SEVERITY_ERROR: 4, mavlink.MAV_SEVERITY_WARNING: 3, mavlink.MAV_SEVERITY_NOTICE: 2,
    mavlink.MAV_SEVERITY_INFO: 2, mavlink.MAV_SEVERITY_DEBUG: 1,
}

# ----------------------------------------------------------------------------------------------
# Encoding
# ----------------------------------------------------------------------------------------------


def _text(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("utf-8", errors="replace")
    return str(raw).rstrip("\x00")


class _TypeSpec:
    """How :class:`McapLogger` encodes one message class."""

    def __init__(self, cls):
        self.kinds = _kinds(cls)
        names = set(cls.fieldnames)
        self.time_field = next(((n, scale) for n, scale in _TIME_FIELDS if n in names), None)
        schema = mavlink_json_schema(cls)
        self.schema = (schema["title"], "jsonschema", _dumps(schema))


def _kinds(cls) -> list[tuple[str, int, int]]:
    """(name, kind, length) per field; a char field's length is its maxLength."""
    out = []
    for name, ctype, length in _field_layout(cls):
        if ctype == "char":
            out.append((name, _K_STRING, max(length, 1)))
        elif ctype in _FLOAT_TYPES:
            out.append((name, _K_FLOATS if length else _K_FLOAT, length))
        else:
            out.append((name, _K_INTS if length else _K_PLAIN, length))
    return out


@functools.lru_cache(maxsize=None)
def _type_spec(cls) -> _TypeSpec:
    return _TypeSpec(cls)


def mavlink_record(msg) -> tuple[dict, int | None]:
    """The JSON record :class:`McapLogger` writes for a pymavlink message
    (its fields, ``_seq``, ``_sysid``, ``_compid`` and ``_vehicle_time_us``
    where the type has a time field; see the module docstring) and the
    vehicle time in us (None without a time field).  Its schema is
    :func:`mavlink_json_schema` of the message's class."""
    cls = type(msg)
    if not _is_mavlink_class(cls):
        raise ValueError(f"not a MAVLink message: {msg!r}")
    spec = _type_spec(cls)
    rec = _encode_fields(msg, spec.kinds)
    if cls is mavlink.MAVLink_setup_signing_message:
        # a signing key is never written to a log (the MAVLink spec's key
        # management rules): the message is kept, its secret zeroed
        rec["secret_key"] = [0] * 32
    vehicle_us = None
    rec["_seq"] = int(msg.get_seq())
    rec["_sysid"] = int(msg.get_srcSystem())
    rec["_compid"] = int(msg.get_srcComponent())
    if spec.time_field is not None:
        name, scale = spec.time_field
        vehicle_us = rec["_vehicle_time_us"] = int(getattr(msg, name)) * scale
    return rec, vehicle_us


def _encode_fields(msg, kinds) -> dict:
    rec = {}
    isfinite = math.isfinite
    for name, kind, length in kinds:
        v = getattr(msg, name)
        if kind == _K_PLAIN:
            rec[name] = int(v)
        elif kind == _K_FLOAT:
            if isfinite(v):  # else absent (see the module docstring)
                rec[name] = float(v)
        elif kind == _K_FLOATS:
            rec[name] = [float(x) if isfinite(x) else None for x in v]
        elif kind == _K_STRING:
            rec[name] = _text(v)[:length]  # as the wire would truncate a longer str
        else:
            rec[name] = [int(x) for x in v]
    return rec


def _stamp(ns: int) -> dict:
    sec, nsec = divmod(max(int(ns), 0), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _pose(frame: str, stamp: dict, x: float, y: float, z: float, q_wxyz) -> dict | None:
    qw, qx, qy, qz = (float(c) for c in q_wxyz)
    values = (x, y, z, qw, qx, qy, qz)
    if not all(math.isfinite(v) for v in values):
        return None
    return {"timestamp": stamp, "frame_id": frame,
            "pose": {"position": {"x": float(x), "y": float(y), "z": float(z)},
                     "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}}


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)  # NaN never reaches it: null


def _dumps(obj) -> bytes:
    return _ENCODER.encode(obj).encode()


@dataclass
class _Item:
    """One received message, encoded by :meth:`McapLogger.write`, for the writer thread."""

    cls: type
    key: tuple  # (sysid, compid, TYPE)
    receive_ns: int
    publish_ns: int
    data: bytes
    derived: list  # [(topic, json bytes)]
    queued_at: float  # time.monotonic() at write()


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
    :param derived: write the Foxglove channels (``/vehicle/...``, ``/log``, ``/tf``).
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
        self._derived = derived
        self._scene = scene
        self._scene_schemas: dict[str, tuple[str, str, bytes]] = {}  # scene topic -> (name, encoding, data)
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
        self._specs: dict[type, _TypeSpec] = {}
        self._schema_ids: dict[object, int] = {}  # message class or Foxglove schema name -> id
        self._channels: dict[object, int] = {}  # (sysid, compid, TYPE) or derived topic -> id
        self._topics: dict[int, str] = {}
        self._counts: dict[int, int] = {}
        self._mavlink_messages = 0
        self._derived_messages = 0
        self._skipped = 0
        self._after_close = 0
        self._last_world_tf_ns: int | None = None
        self._file = open(self.path, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=int(chunk_size),
                                  compression=self._compression(compression))
            self._writer.start(profile=PROFILE, library=LIBRARY)
            info = {"dialect": mavlink.__name__.rsplit(".", 1)[-1], "wire_protocol": mavlink.WIRE_PROTOCOL_VERSION,
                    "nan_encoding": "scalar absent, array element null", "frame": FRAME_NED}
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

    @staticmethod
    def _compression(name: str) -> CompressionType:
        try:
            return {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                    "": CompressionType.NONE}[str(name).lower()]
        except KeyError:
            raise ValueError(f"compression must be zstd, lz4 or none, not {name!r}") from None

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
        spec = self._specs.get(cls)
        if spec is None:
            if not _is_mavlink_class(cls):
                self._skipped += 1
                return False
            spec = self._specs.setdefault(cls, _type_spec(cls))
        receive_ns = int(receive_time_ns)
        sysid, compid = int(msg.get_srcSystem()), int(msg.get_srcComponent())
        rec, vehicle_us = mavlink_record(msg)
        publish_ns = vehicle_us * 1000 if vehicle_us is not None and vehicle_us >= 0 else receive_ns
        publish_ns = min(publish_ns, 2**64 - 1)
        derived = self._derive(cls.msgname, msg, sysid, compid, receive_ns) if self._derived else []
        if self._scene is not None:
            for topic, scene_msg in self._scene.update(msg, receive_ns):
                if topic not in self._scene_schemas:
                    schema = type(scene_msg).get_schema()
                    self._scene_schemas[topic] = (schema.name, schema.encoding, bytes(schema.data))
                derived.append((topic, scene_msg.encode()))
        if len(self._queue) >= self._max_backlog:
            while len(self._queue) >= self._max_backlog and not self._closing and self._thread.is_alive():
                time.sleep(0.001)
        if self._closing:
            self._after_close += 1
            return False
        self._queue.append(_Item(cls, (sysid, compid, cls.msgname), receive_ns, publish_ns, _dumps(rec),
                                 derived, time.monotonic()))
        return True

    def _derive(self, kind: str, msg, sysid: int, compid: int, receive_ns: int) -> list:
        """The derived (topic, JSON) of one message, in Foxglove's schemas."""
        out: list[tuple[str, bytes]] = []

        def pose_out(topic: str, pose: dict | None) -> None:
            if pose is None:
                return
            last = self._last_world_tf_ns
            if last is None or receive_ns - last >= _WORLD_TF_PERIOD_NS:
                self._last_world_tf_ns = receive_ns
                out.append((TOPIC_TF, _dumps({
                    "timestamp": pose["timestamp"], "parent_frame_id": FRAME_WORLD, "child_frame_id": FRAME_NED,
                    "translation": {"x": 0.0, "y": 0.0, "z": 0.0}, "rotation": _NED_IN_WORLD})))
            out.append((topic, _dumps(pose)))

        if kind == "HIL_STATE_QUATERNION":
            if self.origin is None:
                return out
            n, e, d = self.origin.to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
            pose = _pose(FRAME_NED, _stamp(receive_ns), n, e, d, msg.attitude_quaternion)
            pose_out(TOPIC_POSE_TRUTH, pose)
            if pose is not None:
                out.append((TOPIC_TF, _dumps({
                    "timestamp": pose["timestamp"], "parent_frame_id": FRAME_NED,
                    "child_frame_id": FRAME_BASE_LINK, "translation": pose["pose"]["position"],
                    "rotation": pose["pose"]["orientation"]})))
        elif kind == "ODOMETRY":
            if int(msg.frame_id) == mavlink.MAV_FRAME_LOCAL_NED:
                pose_out(TOPIC_POSE_ESTIMATE, _pose(FRAME_NED, _stamp(receive_ns), msg.x, msg.y, msg.z, msg.q))
        elif kind == "POSITION_TARGET_LOCAL_NED":
            mask = int(msg.type_mask)
            ignored = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
            if int(msg.coordinate_frame) == mavlink.MAV_FRAME_LOCAL_NED and not mask & ignored:
                yaw = float(msg.yaw)
                if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE or not math.isfinite(yaw):
                    q = (1.0, 0.0, 0.0, 0.0)
                else:
                    q = (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))
                pose_out(TOPIC_POSE_REFERENCE, _pose(FRAME_NED, _stamp(receive_ns), msg.x, msg.y, msg.z, q))
        elif kind == "STATUSTEXT":
            out.append((TOPIC_LOG, _dumps({
                "timestamp": _stamp(receive_ns), "level": SEVERITY_TO_FOXGLOVE_LEVEL.get(int(msg.severity), 0),
                "message": _text(msg.text), "name": f"mavlink/{sysid}/{compid}", "file": "", "line": 0})))
        return out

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
            schema_id = self._schema_ids.get(item.cls)
            if schema_id is None:
                schema_id = self._writer.register_schema(*self._specs[item.cls].schema)
                self._schema_ids[item.cls] = schema_id
            sysid, compid, kind = item.key
            channel_id = self._register_channel(item.key, f"/mavlink/{sysid}/{compid}/{kind}", schema_id)
        self._add(channel_id, item.receive_ns, item.publish_ns, item.data)
        self._mavlink_messages += 1
        for topic, data in item.derived:
            channel_id = self._channels.get(topic)
            if channel_id is None:
                scene_schema = self._scene_schemas.get(topic)
                if scene_schema is not None:  # a foxglove-sdk message: its own schema and encoding
                    name, key = scene_schema[0], ("sdk", scene_schema[0])
                    schema, encoding = scene_schema, scene_schema[1]
                else:
                    name = key = _DERIVED_TOPICS[topic]
                    schema, encoding = (name, "jsonschema", _dumps(FOXGLOVE_SCHEMAS[name])), "json"
                schema_id = self._schema_ids.get(key)
                if schema_id is None:
                    schema_id = self._writer.register_schema(*schema)
                    self._schema_ids[key] = schema_id
                channel_id = self._register_channel(topic, topic, schema_id, encoding)
            self._add(channel_id, item.receive_ns, item.publish_ns, data)
            self._derived_messages += 1
        if self._pending_since is None or item.queued_at < self._pending_since:
            self._pending_since = item.queued_at

    def _register_channel(self, key, topic: str, schema_id: int, message_encoding: str = "json") -> int:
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


class LoggedMessage:
    """A logged MAVLink message that reads like a pymavlink one: ``get_type()``,
    ``get_srcSystem()``, ``get_srcComponent()``, ``get_seq()``,
    ``get_fieldnames()``, ``to_dict()`` and the fields as attributes (arrays as
    lists, char fields as str, non-finite floats as NaN).  Also
    ``log_time_ns``, ``publish_time_ns``, ``vehicle_time_us`` and pymavlink's
    ``_timestamp`` (receive time, s)."""

    def __init__(self, kind: str, fields: dict, sysid: int, compid: int, seq: int, log_time_ns: int,
                 publish_time_ns: int, vehicle_time_us: int | None):
        self.__dict__.update(fields)
        self._mav_type = kind
        self._mav_fields = tuple(fields)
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
_META = ("_seq", "_sysid", "_compid", "_vehicle_time_us")


def _decoder(schema: dict | None) -> tuple[list[str], set[str], set[str]]:
    """From a channel's schema: (field names in order, float scalars -- absent
    when non-finite --, float arrays -- null elements for non-finite)."""
    names, scalars, arrays = [], set(), set()
    for name, prop in ((schema or {}).get("properties") or {}).items():
        if name.startswith("_"):
            continue
        names.append(name)
        kind = prop.get("type")
        if kind == "number" or (isinstance(kind, list) and "number" in kind):
            scalars.add(name)
        elif kind == "array" and (prop.get("items") or {}).get("type") == "number":
            arrays.add(name)
    return names, scalars, arrays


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


def _scan(path: Path, state: _ScanState) -> Iterator[tuple[Channel, Message]]:
    """Stream the file's records; stop cleanly at the first incomplete or
    corrupt one (recording why in ``state.stop_reason``)."""
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC[:len(head)]:
            raise ValueError(f"{path}: not an MCAP file")
        if len(head) < len(MCAP_MAGIC):
            state.stop_reason = "file ends inside the magic"
            return
        f.seek(0)
        records = StreamReader(f, emit_chunks=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # EndOfFile, a short or garbled record, a bad length...
                state.stop_reason = f"at byte {f.tell()}: {type(exc).__name__}: {exc}"
                return
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:  # truncated, corrupt or undecompressable chunk
                    state.stop_reason = f"at byte {f.tell()}: chunk dropped: {type(exc).__name__}: {exc}"
                    return
            else:
                inner = (record,)
            for rec in inner:
                if isinstance(rec, Message):
                    channel = state.channels.get(rec.channel_id)
                    if channel is None:
                        continue
                    state.counts[rec.channel_id] = state.counts.get(rec.channel_id, 0) + 1
                    state.messages += 1
                    if state.first_ns is None or rec.log_time < state.first_ns:
                        state.first_ns = rec.log_time
                    if state.last_ns is None or rec.log_time > state.last_ns:
                        state.last_ns = rec.log_time
                    yield channel, rec
                elif isinstance(rec, Schema):
                    state.schemas.setdefault(rec.id, rec)
                elif isinstance(rec, Channel):
                    state.channels.setdefault(rec.id, rec)
                elif isinstance(rec, Metadata):
                    state.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    state.footer = True


def _parse_schema(schema: Schema | None) -> dict | None:
    if schema is None or schema.encoding != "jsonschema":
        return None
    try:
        return json.loads(schema.data)
    except ValueError:
        return None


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
                schema = summary.schemas.get(channel.schema_id)
                self.channels[channel.topic] = ChannelInfo(
                    channel.topic, schema.name if schema else "", _parse_schema(schema), channel.message_encoding,
                    int(stats.channel_message_counts.get(channel.id, 0)), channel.id)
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
            schema = state.schemas.get(channel.schema_id)
            self.channels[channel.topic] = ChannelInfo(
                channel.topic, schema.name if schema else "", _parse_schema(schema), channel.message_encoding,
                state.counts.get(channel_id, 0), channel_id)
        self.message_count = state.messages
        self.start_ns, self.recovered_until_ns = state.first_ns, state.last_ns
        return self

    def messages(self, topics: Iterable[str] | str | None = None) -> Iterator[tuple[str, int, int, dict]]:
        """(topic, log_time_ns, publish_time_ns, decoded JSON) of the JSON
        channels in file order (the order received), from every readable
        chunk (the protobuf scene channels are for Foxglove and mcap's readers)."""
        wanted = {topics} if isinstance(topics, str) else (set(topics) if topics is not None else None)
        for channel, message in _scan(self.path, _ScanState()):
            if (wanted is not None and channel.topic not in wanted) or channel.message_encoding != "json":
                continue
            yield channel.topic, message.log_time, message.publish_time, json.loads(message.data)

    def mavlink(self, types: Iterable[str] | str | None = None) -> Iterator[LoggedMessage]:
        """The logged MAVLink messages (of ``types`` if given) as
        :class:`LoggedMessage` objects, in the order received."""
        wanted = {types} if isinstance(types, str) else (set(types) if types is not None else None)
        decoders: dict[str, tuple] = {}
        for topic, info in self.channels.items():
            match = _MAVLINK_TOPIC.match(topic)
            if match and (wanted is None or match.group(3) in wanted):
                decoders[topic] = (match.group(3),) + _decoder(info.schema)
        if not decoders:
            return
        nan = math.nan
        for topic, log_ns, publish_ns, rec in self.messages(decoders):
            kind, names, scalars, arrays = decoders[topic]
            fields = {}
            for name in names or [k for k in rec if not k.startswith("_")]:
                value = rec.get(name)
                if value is None:
                    value = nan if name in scalars else value
                elif name in arrays and None in value:
                    value = [nan if x is None else x for x in value]
                fields[name] = value
            meta = [rec.get(k) for k in _META]
            yield LoggedMessage(kind, fields, int(meta[1] or 0), int(meta[2] or 0), int(meta[0] or 0), log_ns,
                                publish_ns, meta[3])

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
