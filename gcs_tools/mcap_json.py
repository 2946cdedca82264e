"""The JSON encoding of the MAVLink channels that the logs had before they
moved to protobuf (issue 23): kept to read those logs
(:func:`gcs_tools.mcap_log.read_log` reads both) and as the baseline the
bench measures against (bench/bench_logger.py).  Nothing writes it any more.

A channel ``/mavlink/{sysid}/{compid}/{TYPE}`` of message encoding ``json``
with a JSON Schema (schema encoding ``jsonschema``, schema name
``mavlink.{TYPE}``) derived from the pymavlink definition of the message
(:func:`mavlink_json_schema`): integers with the range of their C type,
``char[N]`` as strings, arrays with their fixed length, and the field
descriptions, units and enums of the dialect's XML.  A record keeps the
message's fields plus ``_seq``, ``_sysid``, ``_compid`` and, for the types
that have a time field, ``_vehicle_time_us``.

**JSON has no NaN**, and Foxglove's JSON Schema parser takes one ``"type"``
string per field, so a non-finite float (NaN, +-inf) was written as ``null``
inside a float array and as an absent key for a scalar float field;
:func:`json_fields` turns both back into NaN (the sign of an infinity is lost).
"""
from __future__ import annotations

import functools
import json
import math
from typing import Any

from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.protobuf import field_layout, is_mavlink_class, message_docs, time_field

__all__ = ["mavlink_json_schema", "mavlink_record", "dumps", "json_decoder", "json_fields", "SCHEMA_ENCODING",
           "MESSAGE_ENCODING"]

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

_INT_RANGES = {
    "int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}
_FLOAT_TYPES = {"float", "double"}
_K_PLAIN, _K_FLOAT, _K_FLOATS, _K_STRING, _K_INTS = range(5)
_META_SCHEMA = {
    "_seq": {"type": "integer", "minimum": 0, "maximum": 255, "description": "MAVLink packet sequence number"},
    "_sysid": {"type": "integer", "minimum": 0, "maximum": 255, "description": "MAVLink source system id"},
    "_compid": {"type": "integer", "minimum": 0, "maximum": 255, "description": "MAVLink source component id"},
}
_VEHICLE_TIME_SCHEMA = {"type": "integer", "minimum": 0,
                        "description": "the message's own time (time_usec, time_boot_ms * 1000 or usec), us"}
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)  # NaN never reaches it: null


def dumps(obj) -> bytes:
    """Compact JSON (as the logger wrote it)."""
    return _ENCODER.encode(obj).encode()


@functools.lru_cache(maxsize=None)
def mavlink_json_schema(cls) -> dict:
    """The JSON Schema of the JSON records of a pymavlink message class (module docstring)."""
    msg_doc, field_docs = message_docs(cls)
    units = dict(getattr(cls, "fieldunits_by_name", {}) or {})
    enums = dict(getattr(cls, "fieldenums_by_name", {}) or {})
    displays = dict(getattr(cls, "fielddisplays_by_name", {}) or {})
    properties: dict[str, Any] = {}
    optional = set()
    for name, ctype, length in field_layout(cls):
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
    if time_field(cls) is not None:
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


@functools.lru_cache(maxsize=None)
def _kinds(cls) -> tuple[list[tuple[str, int, int]], tuple[str, int] | None]:
    out = []
    for name, ctype, length in field_layout(cls):
        if ctype == "char":
            out.append((name, _K_STRING, max(length, 1)))
        elif ctype in _FLOAT_TYPES:
            out.append((name, _K_FLOATS if length else _K_FLOAT, length))
        else:
            out.append((name, _K_INTS if length else _K_PLAIN, length))
    return out, time_field(cls)


def mavlink_record(msg) -> tuple[dict, int | None]:
    """The JSON record of a pymavlink message (module docstring) and its
    vehicle time in us (None without a time field)."""
    cls = type(msg)
    if not is_mavlink_class(cls):
        raise ValueError(f"not a MAVLink message: {msg!r}")
    kinds, time = _kinds(cls)
    rec = {}
    isfinite = math.isfinite
    for name, kind, length in kinds:
        v = getattr(msg, name)
        if kind == _K_PLAIN:
            rec[name] = int(v)
        elif kind == _K_FLOAT:
            if isfinite(v):
                rec[name] = float(v)
        elif kind == _K_FLOATS:
            rec[name] = [float(x) if isfinite(x) else None for x in v]
        elif kind == _K_STRING:
            rec[name] = decode_text(v)[:length]
        else:
            rec[name] = [int(x) for x in v]
    if cls is mavlink.MAVLink_setup_signing_message:
        rec["secret_key"] = [0] * 32
    rec["_seq"] = int(msg.get_seq())
    rec["_sysid"] = int(msg.get_srcSystem())
    rec["_compid"] = int(msg.get_srcComponent())
    vehicle_us = None
    if time is not None:
        vehicle_us = rec["_vehicle_time_us"] = int(getattr(msg, time[0])) * time[1]
    return rec, vehicle_us


def json_decoder(schema: dict | None) -> tuple[list[str], set[str], set[str]]:
    """From a channel's JSON Schema: (field names in order, float scalars --
    absent when non-finite --, float arrays -- null elements for non-finite)."""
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


def json_fields(rec: dict, names: list[str], scalars: set[str], arrays: set[str]) -> dict:
    """A JSON record's MAVLink fields with the non-finite floats back as NaN."""
    nan = math.nan
    fields = {}
    for name in names or [k for k in rec if not k.startswith("_")]:
        value = rec.get(name)
        if value is None:
            value = nan if name in scalars else value
        elif name in arrays and None in value:
            value = [nan if x is None else x for x in value]
        fields[name] = value
    return fields
