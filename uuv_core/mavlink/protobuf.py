"""MAVLink messages as protobuf, with descriptors generated at run time from
the pymavlink dialect's message classes: the encoding of the MAVLink channels
of the ground station's MCAP log (``gcs_tools.mcap_log``) and its live view,
and, later, of the vehicle's own onboard log.  Nothing here needs the
``protobuf`` package: the descriptors and the messages are written, and read
back, by the few lines of the protobuf wire format below; Foxglove, mcap's
``mcap-protobuf-support`` and ``google.protobuf`` read them as any other.

Schemas
-------
One ``google.protobuf.FileDescriptorSet`` per message type (:func:`message_type`:
``.name``, ``.descriptor``), an MCAP schema of encoding ``protobuf`` named
``mavlink.{TYPE}``: file ``mavlink/{TYPE}.proto``, package ``mavlink``,
``syntax = "proto3"``, one message ``{TYPE}`` whose fields are the MAVLink
fields in the XML's order (``fieldnames``, extensions last), numbered from 1:

=====================================  ===========================================
C type (pymavlink)                     protobuf
=====================================  ===========================================
``float``, ``double``                  ``float``, ``double``
``uint8_t`` ... ``uint32_t``           ``fixed32``
``int8_t`` ... ``int32_t``             ``sfixed32``
``uint64_t``, ``int64_t``              ``fixed64``, ``sfixed64``
``char[N]``                            ``string`` (UTF-8, the NUL padding stripped)
``uint8_t[N]``                         ``bytes`` (N bytes)
any other ``T[N]``                     ``repeated T`` (packed, N elements)
=====================================  ===========================================

then the record's own fields: ``_seq = 1001``, ``_sysid = 1002``,
``_compid = 1003`` (``fixed32``: the MAVLink sequence number and source).
The vehicle time (``time_usec``, ``time_boot_ms`` * 1000 or ``usec``, the
first the message has: :func:`time_field`) is the message's own field; the
encoder returns it for the container (an MCAP ``publish_time``) rather than
write it twice.

Fixed-width integers (Foxglove's own ``foxglove.Log.line`` is a ``fixed32``)
make every message of a type the same layout, strings aside: one
``struct.pack`` writes it and one ``struct.unpack_from`` reads it, and the
zeros a varint would save are what zstd removes anyway.  Floats travel as
their IEEE bits, so NaN and +-inf round-trip exactly (the JSON logs had
``null`` for them).

**Documentation.**  The field descriptions, units, enums and display hints of
the dialect's XML (where pymavlink ships it, else the class docstring) are
kept as the descriptor's *comments*, in ``FileDescriptorProto.source_code_info``
as protoc writes them (``--include_source_info``): a location per message and
per field (path ``[4, 0]``, ``[4, 0, 2, i]``) whose ``leading_comments`` are,
for a field, the XML text then ``Units: ...``, ``Enum: ...``, ``Display:
...`` and ``C type ...``, and whose span is the line of the ``.proto`` text
:attr:`MessageType.source` (what protoc would compile to the same
descriptor).  Foxglove ignores comments; ``google.protobuf``'s
``FileDescriptorProto``, ``buf`` and ``protoc --decode`` read them.

Encoding and decoding
---------------------
:meth:`MessageType.encode` gives a pymavlink message's bytes and its vehicle
time.  The signing key of SETUP_SIGNING is never written (the MAVLink
spec's key management rules): the message is kept, its ``secret_key``
zeroed.  A message built by hand with values the wire cannot carry (an array
of the wrong length, an int out of its C type's range, a float beyond
float32) is written as pymavlink would have sent it were it lenient: arrays
padded or cut to N, ints wrapped to the C type's width, floats beyond
float32's range as +-inf.

:class:`DescriptorSet` reads any ``FileDescriptorSet`` (these, and the
foxglove-sdk's) and :meth:`DescriptorSet.decoder` gives, for a message
type, a function from its bytes to a dict: every field by name, in the
descriptor's order, with proto3's default where the message omits it,
repeated fields as lists, nested messages as dicts (None when absent),
enums as ints, ``bytes`` as bytes.  It reads any valid encoding (fields in
any order, packed or not, unknown fields skipped); for a layout it has seen
before (the first message of a channel teaches it) it takes the fast path
of one ``struct.unpack_from``, checked byte for byte on every tag and length.
"""
from __future__ import annotations

import functools
import math
import re
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .fields import decode_text

__all__ = [
    "MessageType", "FieldInfo", "DescriptorSet", "message_type", "is_mavlink_class", "field_layout",
    "message_docs", "time_field", "SCHEMA_ENCODING", "MESSAGE_ENCODING", "PACKAGE", "META_NUMBERS",
    "TIME_FIELDS", "T_BYTES", "T_STRING",
]

SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"
PACKAGE = "mavlink"
#: the record's own fields and their numbers (after any MAVLink message's fields)
META_NUMBERS = {"_seq": 1001, "_sysid": 1002, "_compid": 1003}
#: the time fields, first match wins, and their scale to microseconds
TIME_FIELDS = (("time_usec", 1), ("time_boot_ms", 1000), ("usec", 1))
#: fields never written, the value written instead
_REDACTED = {("SETUP_SIGNING", "secret_key")}

# FieldDescriptorProto.Type
T_DOUBLE, T_FLOAT, T_INT64, T_UINT64, T_INT32, T_FIXED64, T_FIXED32, T_BOOL, T_STRING, T_GROUP, T_MESSAGE, \
    T_BYTES, T_UINT32, T_ENUM, T_SFIXED32, T_SFIXED64, T_SINT32, T_SINT64 = range(1, 19)
LABEL_OPTIONAL, LABEL_REPEATED = 1, 3

#: C base type -> (protobuf type, its name in a .proto, struct code, wire type)
_SCALARS = {
    "float": (T_FLOAT, "float", "f", 5), "double": (T_DOUBLE, "double", "d", 1),
    "uint8_t": (T_FIXED32, "fixed32", "I", 5), "uint16_t": (T_FIXED32, "fixed32", "I", 5),
    "uint32_t": (T_FIXED32, "fixed32", "I", 5),
    "int8_t": (T_SFIXED32, "sfixed32", "i", 5), "int16_t": (T_SFIXED32, "sfixed32", "i", 5),
    "int32_t": (T_SFIXED32, "sfixed32", "i", 5),
    "uint64_t": (T_FIXED64, "fixed64", "Q", 1), "int64_t": (T_SFIXED64, "sfixed64", "q", 1),
}
_INT_BITS = {"int8_t": (8, True), "uint8_t": (8, False), "int16_t": (16, True), "uint16_t": (16, False),
             "int32_t": (32, True), "uint32_t": (32, False), "int64_t": (64, True), "uint64_t": (64, False)}
_FLOAT32_MAX = 3.4028234663852886e38

# ----------------------------------------------------------------------------------------------
# The wire format (https://protobuf.dev/programming-guides/encoding/), the parts used here
# ----------------------------------------------------------------------------------------------


def _varint(value: int) -> bytes:
    if value < 0:
        value += 1 << 64
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _key(number: int, wire_type: int) -> bytes:
    return _varint(number << 3 | wire_type)


def _len_field(number: int, payload: bytes) -> bytes:
    return _key(number, 2) + _varint(len(payload)) + payload


def _int_field(number: int, value: int) -> bytes:
    return _key(number, 0) + _varint(value)


def _packed_ints(number: int, values) -> bytes:
    return _len_field(number, b"".join(_varint(v) for v in values))


def _read_varint(data, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        b = data[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift >= 70:
            raise ValueError("varint too long")


# ----------------------------------------------------------------------------------------------
# The pymavlink classes: fields, their C types and their documentation
# ----------------------------------------------------------------------------------------------


def is_mavlink_class(cls) -> bool:
    """A pymavlink message class (not BAD_DATA, not the base class)."""
    own = vars(cls)
    return "fieldtypes" in own and "msgname" in own and "ordered_fieldnames" in own


def _base_type(ctype: str) -> str:
    """'uint8_t_mavlink_version' -> 'uint8_t' (the generator's special case)."""
    match = re.match(r"(u?int(8|16|32|64)_t|float|double|char)", ctype)
    if not match:
        raise ValueError(f"unknown MAVLink field type {ctype!r}")
    return match.group(1)


def field_layout(cls) -> list[tuple[str, str, int]]:
    """(name, C base type, array length or 0) in ``fieldnames`` (XML) order.

    pymavlink lists ``fieldtypes`` in ``fieldnames`` order but
    ``array_lengths`` in ``ordered_fieldnames`` (wire) order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return [(name, _base_type(ctype), int(lengths.get(name, 0)))
            for name, ctype in zip(cls.fieldnames, cls.fieldtypes)]


def time_field(cls) -> tuple[str, int] | None:
    """(name, scale to us) of the message's time field, or None."""
    names = set(cls.fieldnames)
    return next(((n, scale) for n, scale in TIME_FIELDS if n in names), None)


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


def message_docs(cls) -> tuple[str, dict[str, dict[str, str]]]:
    """(the message's description, {field: {text, units, enum, display}})
    from the dialect's XML next to the class's module; the docstring and no
    field texts when there is none."""
    module = __import__(cls.__module__, fromlist=["_"])
    source = getattr(module, "__file__", None)
    docs = _xml_definitions(str(Path(source).with_suffix(".xml"))) if source else {}
    if cls.msgname in docs:
        return docs[cls.msgname]
    return " ".join((cls.__doc__ or "").split()), {}


def _field_comment(cls, name: str, ctype: str, length: int, doc: dict[str, str]) -> str:
    units = dict(getattr(cls, "fieldunits_by_name", {}) or {})
    enums = dict(getattr(cls, "fieldenums_by_name", {}) or {})
    displays = dict(getattr(cls, "fielddisplays_by_name", {}) or {})
    text = doc.get("text", "")
    parts = [text + "." if text and text[-1] not in ".!?:)" else text]
    unit = units.get(name) or doc.get("units")
    if unit:
        parts.append(f"Units: {unit}.")
    enum = enums.get(name) or doc.get("enum")
    if enum:
        parts.append(f"Enum: {enum}.")
    display = displays.get(name) or doc.get("display")
    if display:
        parts.append(f"Display: {display}.")
    parts.append(f"C type {ctype}{f'[{length}]' if length else ''}.")
    if (cls.msgname, name) in _REDACTED:
        parts.append("Never logged: written as zeros.")
    return " ".join(p for p in parts if p)


# ----------------------------------------------------------------------------------------------
# One message type: its descriptor and its encoder
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FieldInfo:
    """A field of a generated message: the MAVLink field (``ctype``, ``length``
    0 for a scalar) or a record field (``ctype`` '' for ``_seq`` ...)."""

    name: str
    number: int
    proto_type: int
    label: int
    proto_name: str  #: the type in the .proto text
    ctype: str
    length: int
    comment: str


class MessageType:
    """A pymavlink message class as a protobuf message (module docstring)."""

    def __init__(self, cls):
        if not is_mavlink_class(cls):
            raise ValueError(f"not a pymavlink message class: {cls!r}")
        self.cls = cls
        self.msgname = cls.msgname
        self.name = f"{PACKAGE}.{cls.msgname}"  #: the fully qualified message name, the MCAP schema name
        self.time_field = time_field(cls)
        msg_doc, field_docs = message_docs(cls)
        self.description = f"MAVLink {cls.msgname} (id {cls.id}). {msg_doc}".strip()
        fields = []
        for number, (name, ctype, length) in enumerate(field_layout(cls), start=1):
            comment = _field_comment(cls, name, ctype, length, field_docs.get(name, {}))
            if ctype == "char":
                fields.append(FieldInfo(name, number, T_STRING, LABEL_OPTIONAL, "string", ctype, length, comment))
            elif ctype == "uint8_t" and length:
                fields.append(FieldInfo(name, number, T_BYTES, LABEL_OPTIONAL, "bytes", ctype, length, comment))
            else:
                ptype, pname = _SCALARS[ctype][:2]
                label = LABEL_REPEATED if length else LABEL_OPTIONAL
                fields.append(FieldInfo(name, number, ptype, label, f"repeated {pname}" if length else pname,
                                        ctype, length, comment))
        fields += [
            FieldInfo("_seq", META_NUMBERS["_seq"], T_FIXED32, LABEL_OPTIONAL, "fixed32", "", 0,
                      "MAVLink packet sequence number, 0..255."),
            FieldInfo("_sysid", META_NUMBERS["_sysid"], T_FIXED32, LABEL_OPTIONAL, "fixed32", "", 0,
                      "MAVLink source system id."),
            FieldInfo("_compid", META_NUMBERS["_compid"], T_FIXED32, LABEL_OPTIONAL, "fixed32", "", 0,
                      "MAVLink source component id."),
        ]
        self.fields: tuple[FieldInfo, ...] = tuple(fields)
        self.source, lines = self._proto_source()
        self.descriptor: bytes = self._descriptor(lines)
        self._encode, self.encoder_source = self._compile_encoder()

    # -- the descriptor ------------------------------------------------------------------------

    def _proto_source(self) -> tuple[str, dict]:
        """The .proto text and, per location path, (line, column, end column, comment)."""
        text, where = [], {}
        text.append(f"// {self.name}: generated at run time from the pymavlink class "
                    f"{self.cls.__module__}.{self.cls.__name__} by uuv_core.mavlink.protobuf.")
        text += ['syntax = "proto3";', "", f"package {PACKAGE};", ""]
        text.append(f"// {self.description}")
        decl = f"message {self.msgname} {{"
        where[(4, 0)] = (len(text), 0, len(decl), self.description)
        text.append(decl)
        for i, f in enumerate(self.fields):
            text.append(f"  // {f.comment}")
            decl = f"{f.proto_name} {f.name} = {f.number};"
            where[(4, 0, 2, i)] = (len(text), 2, 2 + len(decl), f.comment)
            text.append("  " + decl)
        text.append("}")
        where[(4, 0)] = where[(4, 0)][:2] + (len(text) - 1, 1) + where[(4, 0)][3:]  # a multi-line span
        return "\n".join(text) + "\n", where

    def _descriptor(self, where: dict) -> bytes:
        field_protos = []
        for f in self.fields:
            proto = (_len_field(1, f.name.encode()) + _int_field(3, f.number) + _int_field(4, f.label)
                     + _int_field(5, f.proto_type))
            field_protos.append(_len_field(2, proto))
        message = _len_field(1, self.msgname.encode()) + b"".join(field_protos)
        locations = []
        for path, loc in where.items():
            if len(loc) == 5:  # the message: start line, column, end line, end column
                span, comment = loc[:4], loc[4]
            else:
                span, comment = loc[:3], loc[3]
            locations.append(_len_field(1, _packed_ints(1, path) + _packed_ints(2, span)
                                        + _len_field(3, f" {comment}\n".encode())))
        source_info = b"".join(locations)
        file_proto = (_len_field(1, f"{PACKAGE}/{self.msgname}.proto".encode()) + _len_field(2, PACKAGE.encode())
                      + _len_field(4, message) + _len_field(9, source_info) + _len_field(12, b"proto3"))
        return _len_field(1, file_proto)

    # -- the encoder ---------------------------------------------------------------------------

    def _compile_encoder(self):
        """A function ``m -> (bytes, vehicle time us or None)``: the fixed-size
        fields in one ``struct.pack`` (each preceded by its key, and an
        array by its length), then the strings."""
        fmt, args, strings = ["<"], [], []
        for f in self.fields:
            if f.proto_type == T_STRING:
                strings.append(f)
                continue
            if f.name.startswith("_"):
                value = {"_seq": "m.get_seq()", "_sysid": "m.get_srcSystem()", "_compid": "m.get_srcComponent()"}[f.name]
                key = _key(f.number, 5)
                fmt.append(f"{len(key)}sI")
                args += [repr(key), value]
                continue
            redacted = (self.msgname, f.name) in _REDACTED
            if f.proto_type == T_BYTES:
                key = _key(f.number, 2) + _varint(f.length)
                fmt.append(f"{len(key)}s{f.length}s")
                args += [repr(key), repr(bytes(f.length)) if redacted else f"_bytes(m.{f.name})"]
            elif f.length:
                code = _SCALARS[f.ctype][2]
                key = _key(f.number, 2) + _varint(f.length * struct.calcsize(code))
                fmt.append(f"{len(key)}s{f.length}{code}")
                args += [repr(key), f"*({'(0,) * ' + str(f.length) if redacted else 'm.' + f.name})"]
            else:
                code, wire = _SCALARS[f.ctype][2:]
                key = _key(f.number, wire)
                fmt.append(f"{len(key)}s{code}")
                args += [repr(key), "0" if redacted else f"m.{f.name}"]
        lines = ["def encode(m):"]
        if self.time_field is not None:
            name, scale = self.time_field
            lines.append(f"    t = m.{name}" + (f" * {scale}" if scale != 1 else ""))
        else:
            lines.append("    t = None")
        body = f"_pack({', '.join(args)})"
        for f in strings:
            key = _key(f.number, 2)
            body += f" + _string({key!r}, m.{f.name}, {f.length})"
        lines.append(f"    return {body}, t")
        source = "\n".join(lines) + "\n"
        namespace = {"_pack": struct.Struct("".join(fmt)).pack, "_bytes": _as_bytes, "_string": _string_field}
        exec(compile(source, f"<protobuf encoder {self.name}>", "exec"), namespace)
        return namespace["encode"], source

    def encode(self, msg) -> tuple[bytes, int | None]:
        """(the protobuf bytes of ``msg``, its vehicle time in us or None)."""
        try:
            return self._encode(msg)
        except (struct.error, OverflowError, TypeError, ValueError, AttributeError):
            return self._encode(_Lenient(msg, self))

    def proto_field(self, name: str) -> FieldInfo:
        return next(f for f in self.fields if f.name == name)


def _as_bytes(value) -> bytes:
    return value if isinstance(value, bytes) else bytes(value)


def _string_field(key: bytes, value, limit: int) -> bytes:
    """A char[N] field: UTF-8 of the text up to the NUL padding, as the wire
    would cut it; nothing for an empty one (proto3's default)."""
    value = decode_text(value)[:limit]
    if not value:
        return b""
    data = value.encode("utf-8", errors="replace")
    return key + _varint(len(data)) + data


class _Lenient:
    """A message's values made what the wire can carry (module docstring)."""

    def __init__(self, msg, mtype: MessageType):
        self._src = (int(msg.get_seq()) & 0xFF, int(msg.get_srcSystem()) & 0xFF, int(msg.get_srcComponent()) & 0xFF)
        for f in mtype.fields:
            if f.name.startswith("_"):
                continue
            value = getattr(msg, f.name)
            if f.proto_type == T_STRING:
                setattr(self, f.name, value)
            elif f.length:
                items = list(value)[:f.length]
                items += [0] * (f.length - len(items))
                setattr(self, f.name, [_lenient(f.ctype, v) for v in items])
            else:
                setattr(self, f.name, _lenient(f.ctype, value))

    def get_seq(self) -> int:
        return self._src[0]

    def get_srcSystem(self) -> int:
        return self._src[1]

    def get_srcComponent(self) -> int:
        return self._src[2]


def _lenient(ctype: str, value):
    if ctype in ("float", "double"):
        value = float(value)
        if ctype == "float" and math.isfinite(value) and abs(value) > _FLOAT32_MAX:
            value = math.copysign(math.inf, value)
        return value
    value = float(value) if not isinstance(value, int) else value
    if isinstance(value, float):
        value = int(value) if math.isfinite(value) else 0
    bits, signed = _INT_BITS[ctype]
    value &= (1 << bits) - 1
    if signed and value >= 1 << (bits - 1):
        value -= 1 << bits
    return value


@functools.lru_cache(maxsize=None)
def message_type(cls) -> MessageType:
    """The :class:`MessageType` of a pymavlink message class (cached)."""
    return MessageType(cls)


# ----------------------------------------------------------------------------------------------
# Reading: any FileDescriptorSet, any message of it
# ----------------------------------------------------------------------------------------------

_FIXED = {T_DOUBLE: ("d", 8), T_FLOAT: ("f", 4), T_FIXED64: ("Q", 8), T_SFIXED64: ("q", 8),
          T_FIXED32: ("I", 4), T_SFIXED32: ("i", 4)}
_VARINT_TYPES = {T_INT64, T_UINT64, T_INT32, T_BOOL, T_UINT32, T_ENUM, T_SINT32, T_SINT64}
_DEFAULTS = {T_DOUBLE: 0.0, T_FLOAT: 0.0, T_STRING: "", T_BYTES: b"", T_BOOL: False, T_MESSAGE: None,
             T_GROUP: None}


def _fields_of(data, pos: int = 0, end: int | None = None):
    """(number, wire type, value) of a serialized message: a varint's int, a
    fixed field's bytes, a length-delimited field's bytes."""
    end = len(data) if end is None else end
    while pos < end:
        key, pos = _read_varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _read_varint(data, pos)
        elif wire == 1:
            value, pos = data[pos:pos + 8], pos + 8
        elif wire == 5:
            value, pos = data[pos:pos + 4], pos + 4
        elif wire == 2:
            n, pos = _read_varint(data, pos)
            value, pos = data[pos:pos + n], pos + n
        else:
            raise ValueError(f"wire type {wire} is not read here")
        if pos > end:
            raise ValueError("truncated protobuf message")
        yield number, wire, value


@dataclass
class _Field:
    name: str
    number: int
    type: int
    repeated: bool
    type_name: str


class DescriptorSet:
    """The message types of a serialized ``FileDescriptorSet`` (module docstring)."""

    def __init__(self, data: bytes):
        self.messages: dict[str, list[_Field]] = {}  # full name (no leading dot) -> fields in order
        for number, _, file_data in _fields_of(bytes(data)):
            if number != 1:
                continue
            package = ""
            messages = []
            for n, _, value in _fields_of(file_data):
                if n == 2:
                    package = value.decode()
                elif n == 4:
                    messages.append(value)
            for message in messages:
                self._add_message(package, message)
        self._decoders: dict[str, Callable[[bytes], dict]] = {}

    def _add_message(self, scope: str, data: bytes) -> None:
        name, fields, nested = "", [], []
        for n, _, value in _fields_of(data):
            if n == 1:
                name = value.decode()
            elif n == 2:
                fields.append(value)
            elif n == 3:
                nested.append(value)
        full = f"{scope}.{name}" if scope else name
        parsed = []
        for field_data in fields:
            f = _Field("", 0, 0, False, "")
            for n, _, value in _fields_of(field_data):
                if n == 1:
                    f.name = value.decode()
                elif n == 3:
                    f.number = value
                elif n == 4:
                    f.repeated = value == LABEL_REPEATED
                elif n == 5:
                    f.type = value
                elif n == 6:
                    f.type_name = value.decode().lstrip(".")
            parsed.append(f)
        self.messages[full] = parsed
        for inner in nested:
            self._add_message(full, inner)

    def decoder(self, name: str) -> Callable[[bytes], dict]:
        """bytes -> dict for the message type ``name`` (fully qualified, e.g. ``mavlink.ATTITUDE``)."""
        name = name.lstrip(".")
        decoder = self._decoders.get(name)
        if decoder is None:
            if name not in self.messages:
                raise KeyError(f"no message type {name!r} in the descriptor set")
            decoder = self._decoders[name] = _MessageDecoder(self, name)
        return decoder


class _MessageDecoder:
    """One message type's decoder: the generic path and the learned fast path."""

    def __init__(self, pool: DescriptorSet, name: str):
        self.pool = pool
        self.name = name
        self.fields = pool.messages[name]
        self.by_number = {f.number: f for f in self.fields}
        self._fast: tuple | None = None  # (length, mask, expected, unpack, build)
        self._learned = False

    def __call__(self, data) -> dict:
        fast = self._fast
        if fast is not None:
            n, mask, expected, unpack, build = fast
            if len(data) >= n and int.from_bytes(data[:n], "little") & mask == expected:
                out = build(unpack(data))
                if len(data) > n:
                    self._tail(out, data, n)
                return out
        elif not self._learned:
            self._learned = True
            try:
                self._fast = self._learn(data)
            except Exception:  # an odd first message: the generic path for all
                self._fast = None
            if self._fast is not None:
                return self(data)
        return self.generic(data)

    def _defaults(self) -> dict:
        out = {}
        for f in self.fields:
            if f.repeated:
                out[f.name] = []
            else:
                out[f.name] = _DEFAULTS.get(f.type, 0)
        return out

    def generic(self, data) -> dict:
        out = self._defaults()
        self._merge(out, data, 0)
        return out

    def _tail(self, out: dict, data, pos: int) -> None:
        """The rest after the fast path's fixed part: short strings (one-byte
        key and length) here, anything else by :meth:`_merge`."""
        end = len(data)
        by_number = self.by_number
        while pos < end:
            key = data[pos]
            if key >= 0x80 or key & 7 != 2 or pos + 1 >= end or data[pos + 1] >= 0x80:
                break
            f = by_number.get(key >> 3)
            if f is None or f.type != T_STRING or f.repeated:
                break
            stop = pos + 2 + data[pos + 1]
            if stop > end:
                raise ValueError("truncated protobuf message")
            out[f.name] = bytes(data[pos + 2:stop]).decode("utf-8", errors="replace")
            pos = stop
        if pos < end:
            self._merge(out, data, pos)

    def _merge(self, out: dict, data, pos: int) -> None:
        by_number = self.by_number
        for number, wire, value in _fields_of(data, pos):
            f = by_number.get(number)
            if f is None:
                continue
            t = f.type
            if wire == 2 and t not in (T_STRING, T_BYTES, T_MESSAGE):
                if not f.repeated:
                    raise ValueError(f"{self.name}.{f.name}: a length-delimited value for a scalar")
                out[f.name].extend(_unpack_packed(t, value))
                continue
            if t in _FIXED:
                code, size = _FIXED[t]
                if len(value) != size or wire not in (1, 5):
                    raise ValueError(f"{self.name}.{f.name}: wire type {wire} for a fixed field")
                v = struct.unpack("<" + code, value)[0]
            elif t in _VARINT_TYPES:
                if wire != 0:
                    raise ValueError(f"{self.name}.{f.name}: wire type {wire} for a varint field")
                v = _from_varint(t, value)
            elif t == T_STRING:
                v = bytes(value).decode("utf-8", errors="replace")
            elif t == T_BYTES:
                v = bytes(value)
            elif t == T_MESSAGE:
                sub = self.pool.decoder(f.type_name)
                if f.repeated:
                    v = sub.generic(value)
                else:
                    current = out[f.name]
                    if current is None:
                        v = sub.generic(value)
                    else:  # a message field seen twice merges
                        sub._merge(current, value, 0)
                        v = current
            else:
                raise ValueError(f"{self.name}.{f.name}: type {t} is not read here")
            if f.repeated:
                out[f.name].append(v)
            else:
                out[f.name] = v

    def _learn(self, data):
        """The fast path for this message's layout: the run of fixed-size
        fields at its start (scalars, packed arrays, bytes), read with one
        struct, its keys and lengths checked through a byte mask."""
        fmt, segments, mask_bytes, pos = ["<"], [], bytearray(), 0
        seen = set()
        while pos < len(data):
            start = pos
            key, pos = _read_varint(data, pos)
            number, wire = key >> 3, key & 7
            f = self.by_number.get(number)
            if f is None or number in seen:
                pos = start
                break
            if not f.repeated and f.type in _FIXED and wire == _wire_of(f.type):
                code, size = _FIXED[f.type]
                header = pos - start
                fmt.append(f"{header}x{code}")
                segments.append((f, 1, None))
                pos += size
            elif wire == 2 and (f.type == T_BYTES or (f.repeated and f.type in _FIXED)):
                n, pos = _read_varint(data, pos)
                header = pos - start
                if f.type == T_BYTES:
                    fmt.append(f"{header}x{n}s")
                    segments.append((f, 1, "bytes"))
                else:
                    code, size = _FIXED[f.type]
                    if n % size:
                        pos = start
                        break
                    fmt.append(f"{header}x{n // size}{code}")
                    segments.append((f, n // size, "list"))
                pos += n
            else:
                pos = start
                break
            if pos > len(data):
                return None
            mask_bytes += b"\xff" * header + b"\x00" * (pos - start - header)
            seen.add(number)
        if not segments:
            return None
        n = pos
        mask = int.from_bytes(bytes(mask_bytes), "little")
        expected = int.from_bytes(bytes(data[:n]), "little") & mask
        unpack = struct.Struct("".join(fmt)).unpack_from
        # the dict, in the descriptor's order, built by generated code
        index, slots = 0, {}
        for f, count, kind in segments:
            if kind == "list":
                slots[f.name] = f"list(v[{index}:{index + count}])"
            else:
                slots[f.name] = f"v[{index}]"
            index += count
        items = []
        for f in self.fields:
            if f.name in slots:
                items.append(f"{f.name!r}: {slots[f.name]}")
            elif f.repeated:
                items.append(f"{f.name!r}: []")
            else:
                items.append(f"{f.name!r}: {_DEFAULTS.get(f.type, 0)!r}")
        source = "def build(v):\n    return {" + ", ".join(items) + "}\n"
        namespace: dict = {}
        exec(compile(source, f"<protobuf decoder {self.name}>", "exec"), namespace)
        return n, mask, expected, unpack, namespace["build"]


def _wire_of(proto_type: int) -> int:
    return 1 if _FIXED[proto_type][1] == 8 else 5


def _from_varint(proto_type: int, value: int):
    if proto_type in (T_INT64, T_INT32, T_ENUM):
        if value >= 1 << 63:
            value -= 1 << 64
        if proto_type != T_INT64 and value >= 0:
            value &= 0xFFFFFFFF
            if value >= 1 << 31:
                value -= 1 << 32
        return value
    if proto_type == T_UINT32:
        return value & 0xFFFFFFFF
    if proto_type in (T_SINT32, T_SINT64):
        return (value >> 1) ^ -(value & 1)
    if proto_type == T_BOOL:
        return bool(value)
    return value


def _unpack_packed(proto_type: int, data) -> list:
    if proto_type in _FIXED:
        code, size = _FIXED[proto_type]
        if len(data) % size:
            raise ValueError("packed field of a wrong length")
        return list(struct.unpack(f"<{len(data) // size}{code}", data))
    out, pos = [], 0
    while pos < len(data):
        value, pos = _read_varint(data, pos)
        out.append(_from_varint(proto_type, value))
    return out


if __name__ == "__main__":  # python -m uuv_core.mavlink.protobuf ATTITUDE: the generated .proto
    import sys

    from .link import mavlink as _mavlink

    for _name in sys.argv[1:] or ["HEARTBEAT"]:
        _cls = _mavlink.mavlink_map[getattr(_mavlink, f"MAVLINK_MSG_ID_{_name.upper()}")]
        print(message_type(_cls).source)
