"""MAVLink FTP and component metadata in process: FILE_TRANSFER_PROTOCOL
requests packed and decoded by pymavlink, answered by the autopilot's core
(autopilot/ftp.py, autopilot/component_metadata.py), every opcode of the
spec (https://mavlink.io/en/services/ftp.html)."""
from __future__ import annotations

import json
import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.component_metadata import DIRECTORY, GENERAL, PARAMETERS
from autopilot.configuration import AutopilotConfig
from autopilot.core import AutopilotCore
from autopilot.ftp import MAX_DATA, Error, FtpServer, Opcode, Payload, StaticDirectory, VirtualTree, crc32
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink as M

GCS = (255, 190)


def _table_crc32(data: bytes) -> int:
    """The spec's CRC32 written out as PX4's crc32part (NuttX): reflected 0xEDB88320, from 0, no final XOR."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


class Client:
    """A ground station's FTP client: requests through pymavlink's encoder and decoder."""

    def __init__(self):
        self.core = AutopilotCore(AutopilotConfig.load(), Origin.load(), clock=lambda: 0.0)
        self.core.output()
        self.gcs = M.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
        self.vehicle = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.seq = 0

    def raw(self, request: Payload, target=(1, 1)) -> list[Payload]:
        msg = M.MAVLink_file_transfer_protocol_message(0, target[0], target[1], list(request.pack()))
        decoded = self.gcs.decode(bytearray(msg.pack(self.gcs)))
        replies = []
        for out in self.core.handle_gcs(decoded).gcs:
            if out.get_type() == "FILE_TRANSFER_PROTOCOL":
                wire = self.vehicle.decode(bytearray(out.pack(self.vehicle)))
                assert (wire.target_system, wire.target_component) == GCS
                replies.append(Payload.unpack(wire.payload))
        return replies

    def request(self, opcode: int, path: str = "", session: int = 0, offset: int = 0, size: int = 0,
                seq: int | None = None) -> list[Payload]:
        """One request (``size``: a read's count; a path's length is its own)."""
        self.seq = self.seq + 2 if seq is None else seq
        return self.raw(Payload(seq=self.seq, session=session, opcode=opcode, size=size, offset=offset,
                                data=path.encode()))

    def one(self, *args, **kwargs) -> Payload:
        (reply,) = self.request(*args, **kwargs)
        assert reply.seq == self.seq + 1  # the spec: the reply's seq is the request's + 1
        return reply


@pytest.fixture
def client():
    return Client()


def nak(reply: Payload) -> int:
    assert reply.opcode == Opcode.NAK and reply.size == 1, reply
    return reply.data[0]


def download(client: Client, path: str, burst: bool) -> bytes:
    opened = client.one(Opcode.OPEN_FILE_RO, path)
    assert opened.opcode == Opcode.ACK and opened.size == 4 and opened.req_opcode == Opcode.OPEN_FILE_RO
    (size,) = struct.unpack("<I", opened.data[:4])
    session, data = opened.session, b""
    while True:
        if burst:
            replies = client.request(Opcode.BURST_READ_FILE, session=session, offset=len(data), size=MAX_DATA)
            if replies[-1].opcode == Opcode.NAK:
                assert nak(replies[-1]) == Error.EOF and len(data) == size
                break
            assert [r.seq for r in replies] == list(range(client.seq + 1, client.seq + 1 + len(replies)))
            assert [r.burst_complete for r in replies] == [0] * (len(replies) - 1) + [1]
            for r in replies:
                assert r.opcode == Opcode.ACK and r.req_opcode == Opcode.BURST_READ_FILE and r.offset == len(data)
                data += r.data[:r.size]
        else:
            reply = client.one(Opcode.READ_FILE, session=session, offset=len(data), size=MAX_DATA)
            if reply.opcode == Opcode.NAK:
                assert nak(reply) == Error.EOF and len(data) == size
                break
            assert reply.offset == len(data) and 0 < reply.size <= MAX_DATA
            data += reply.data[:reply.size]
    assert client.one(Opcode.TERMINATE_SESSION, session=session).opcode == Opcode.ACK
    return data


def test_capability_bit_and_both_metadata_messages(client):
    core = client.core
    out = core.handle_gcs(client.gcs.decode(bytearray(M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION), *[0.0] * 6).pack(client.gcs))))
    (version,) = [m for m in out.gcs if m.get_type() == "AUTOPILOT_VERSION"]
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
    for msg_id, kind in ((397, "COMPONENT_METADATA"), (395, "COMPONENT_INFORMATION")):
        out = core.handle_gcs(client.gcs.decode(bytearray(M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, float(msg_id), *[0.0] * 6).pack(client.gcs))))
        (ack,) = [m for m in out.gcs if m.get_type() == "COMMAND_ACK"]
        assert ack.result == M.MAV_RESULT_ACCEPTED
        (msg,) = [m for m in out.gcs if m.get_type() == kind]
        wire = client.vehicle.decode(bytearray(msg.pack(client.vehicle)))  # through pymavlink's CRC check
        uri, crc = ((wire.uri, wire.file_crc) if kind == "COMPONENT_METADATA"
                    else (wire.general_metadata_uri, wire.general_metadata_file_crc))
        assert uri == f"mftp://{DIRECTORY}/{GENERAL}"
        assert crc == crc32(download(client, uri[len("mftp://"):], burst=False))


def test_list_directory_root_metadata_and_eof(client):
    root = client.one(Opcode.LIST_DIRECTORY, "/")
    assert root.opcode == Opcode.ACK and root.data[:root.size] == b"Dmetadata\x00"
    assert nak(client.one(Opcode.LIST_DIRECTORY, "/", offset=1)) == Error.EOF
    listing = client.one(Opcode.LIST_DIRECTORY, DIRECTORY)
    entries = listing.data[:listing.size].split(b"\x00")[:-1]
    files = client.core.metadata.files
    assert entries == [f"F{name}\t{len(files[name])}".encode() for name in (GENERAL, PARAMETERS)]
    second = client.one(Opcode.LIST_DIRECTORY, DIRECTORY, offset=1)
    assert second.data[:second.size] == entries[1] + b"\x00"
    assert nak(client.one(Opcode.LIST_DIRECTORY, DIRECTORY, offset=2)) == Error.EOF
    assert nak(client.one(Opcode.LIST_DIRECTORY, "/nowhere")) == Error.FILE_NOT_FOUND


@pytest.mark.parametrize("burst", [False, True])
def test_read_and_burst_read_give_the_served_bytes(client, burst):
    for name in (GENERAL, PARAMETERS):
        assert download(client, f"{DIRECTORY}/{name}", burst) == client.core.metadata.files[name]
    assert client.core.ftp.open_sessions == 0


def test_burst_longer_than_one_burst_continues_where_it_ended():
    tree = VirtualTree()
    data = bytes(range(256)) * 40
    tree.mount("/logs", StaticDirectory({"a.bin": data}))
    server = FtpServer(tree, burst_packets=3)
    opened = Payload.unpack(server.handle(Payload(seq=1, opcode=Opcode.OPEN_FILE_RO, data=b"/logs/a.bin").pack())[0])
    got, seq = b"", 3
    while True:
        replies = [Payload.unpack(r) for r in server.handle(Payload(
            seq=seq, session=opened.session, opcode=Opcode.BURST_READ_FILE, offset=len(got)).pack())]
        seq += 10
        if replies[0].opcode == Opcode.NAK:
            assert replies[0].data[0] == Error.EOF
            break
        assert len(replies) <= 3 and replies[-1].burst_complete == 1
        got += b"".join(r.data[:r.size] for r in replies)
    assert got == data


def test_calc_file_crc32_is_the_specs(client):
    for name in (GENERAL, PARAMETERS):
        data = client.core.metadata.files[name]
        reply = client.one(Opcode.CALC_FILE_CRC32, f"{DIRECTORY}/{name}")
        assert reply.opcode == Opcode.ACK and reply.size == 4
        (crc,) = struct.unpack("<I", reply.data[:4])
        assert crc == _table_crc32(data) == zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF
    assert _table_crc32(b"123456789") == crc32(b"123456789") == 0x2DFD2D88  # NuttX crc32part from 0
    assert nak(client.one(Opcode.CALC_FILE_CRC32, "/metadata/none.json")) == Error.FILE_NOT_FOUND


def test_sessions_bad_session_terminate_and_reset(client):
    path = f"{DIRECTORY}/{GENERAL}"
    sessions = [client.one(Opcode.OPEN_FILE_RO, path).session for _ in range(client.core.ftp.max_sessions)]
    assert len(set(sessions)) == len(sessions)
    assert nak(client.one(Opcode.OPEN_FILE_RO, path)) == Error.NO_SESSIONS_AVAILABLE
    assert client.one(Opcode.TERMINATE_SESSION, session=sessions[0]).opcode == Opcode.ACK
    for op in (Opcode.READ_FILE, Opcode.BURST_READ_FILE, Opcode.TERMINATE_SESSION):
        assert nak(client.one(op, session=sessions[0])) == Error.INVALID_SESSION
    assert nak(client.one(Opcode.READ_FILE, session=200)) == Error.INVALID_SESSION
    reset = client.one(Opcode.RESET_SESSIONS)
    assert reset.opcode == Opcode.ACK and reset.size == 0 and client.core.ftp.open_sessions == 0
    assert nak(client.one(Opcode.READ_FILE, session=sessions[1])) == Error.INVALID_SESSION
    assert nak(client.one(Opcode.OPEN_FILE_RO, "/metadata/none.json")) == Error.FILE_NOT_FOUND


def test_read_past_the_end_is_eof_and_a_short_read_says_its_size(client):
    data = client.core.metadata.files[GENERAL]
    session = client.one(Opcode.OPEN_FILE_RO, f"{DIRECTORY}/{GENERAL}").session
    tail = client.one(Opcode.READ_FILE, session=session, offset=len(data) - 5, size=100)
    assert tail.size == 5 and tail.data[:5] == data[-5:]
    assert nak(client.one(Opcode.READ_FILE, session=session, offset=len(data), size=100)) == Error.EOF
    assert nak(client.one(Opcode.BURST_READ_FILE, session=session, offset=len(data) + 7)) == Error.EOF


@pytest.mark.parametrize("opcode", sorted(o for o in Opcode if 6 <= o <= 13))
def test_writes_are_refused_file_protected(client, opcode):
    assert nak(client.one(opcode, f"{DIRECTORY}/{GENERAL}")) == Error.FILE_PROTECTED
    assert download(client, f"{DIRECTORY}/{GENERAL}", burst=False) == client.core.metadata.files[GENERAL]


@pytest.mark.parametrize("opcode", [16, 100, 127, 128, 129, 255])
def test_unknown_opcodes_are_nakked(client, opcode):
    assert nak(client.one(opcode)) == Error.UNKNOWN_COMMAND


def test_none_is_acked(client):
    reply = client.one(Opcode.NONE)
    assert reply.opcode == Opcode.ACK and reply.req_opcode == Opcode.NONE


def test_a_resend_is_answered_from_the_last_reply(client):
    path = f"{DIRECTORY}/{GENERAL}"
    first = client.request(Opcode.OPEN_FILE_RO, path, seq=40)
    again = client.request(Opcode.OPEN_FILE_RO, path, seq=40)
    assert again == first and client.core.ftp.open_sessions == 1  # not a second session
    session = first[0].session
    read = client.request(Opcode.READ_FILE, session=session, offset=0, size=50, seq=42)
    assert client.request(Opcode.READ_FILE, session=session, offset=0, size=50, seq=42) == read
    burst = client.request(Opcode.BURST_READ_FILE, session=session, offset=0, size=MAX_DATA, seq=44)
    assert client.request(Opcode.BURST_READ_FILE, session=session, offset=0, size=MAX_DATA, seq=44) == burst
    closed = client.request(Opcode.TERMINATE_SESSION, session=session, seq=200)
    assert closed[0].opcode == Opcode.ACK
    # the lost ACK of a TerminateSession: the resend is ACKed again, not NAKed InvalidSession
    assert client.request(Opcode.TERMINATE_SESSION, session=session, seq=200) == closed


def test_other_targets_get_no_answer(client):
    request = Payload(seq=1, opcode=Opcode.LIST_DIRECTORY, data=b"/")
    assert client.raw(request, target=(2, 1)) == [] and client.raw(request, target=(1, 100)) == []
    assert len(client.raw(request, target=(0, 0))) == 1


def test_parameter_metadata_covers_every_parameter(client):
    core = client.core
    general = json.loads(core.metadata.files[GENERAL])
    (entry,) = general["metadataTypes"]
    assert entry["type"] == 1 and entry["uri"] == f"mftp://{DIRECTORY}/{PARAMETERS}"
    assert entry["fileCrc"] == crc32(core.metadata.files[PARAMETERS])
    document = json.loads(core.metadata.files[PARAMETERS])
    assert document["version"] == 1
    entries = {p["name"]: p for p in document["parameters"]}
    assert list(entries) == [d.name for d in core.params.definitions]
    for d in core.params.definitions:
        p = entries[d.name]
        assert p["shortDesc"] and d.description.startswith(p["shortDesc"]) and p["longDesc"].startswith(d.description)
        assert p["shortDesc"].count("(") == p["shortDesc"].count(")"), p["shortDesc"]  # not cut inside "(eq. 22)"
        assert p["type"] == ("Int32" if d.type == M.MAV_PARAM_TYPE_INT32 else "Float")
        assert (p["default"], p["min"], p["max"], p["units"]) == (d.default, d.min, d.max, d.units)
        assert p["group"] == (d.key.split(".")[0] if d.key else "system")
        assert p["decimalPlaces"] == 0 if p["type"] == "Int32" else 1 <= p["decimalPlaces"] <= 6
        if d.choices is not None:
            assert p["values"] == [{"value": i, "description": c} for i, c in enumerate(d.choices)]
    assert entries["SMC_K1"]["shortDesc"] == "Sliding mode linear gain K1 (eq. 22; paper 50)"
    assert entries["SMC_K1"]["units"] == "kg" and entries["MPC_HORIZON"]["units"] == "steps"
    assert entries["CTL_TYPE"]["values"][0] == {"value": 0, "description": "fbstt"}
    assert entries["SYS_AUTOSTART"]["readOnly"] is True and entries["SYS_AUTOSTART"]["group"] == "system"


def _crc_extra(name: str, fields: list) -> int:
    """mavgen's CRC extra: x25 over the name and the wire-ordered fields' types, names and array lengths."""
    from pymavlink.generator.mavcrc import x25crc

    crc = x25crc()
    crc.accumulate_str(name + " ")
    for kind, field, length in fields:
        crc.accumulate_str(kind + " ")
        crc.accumulate_str(field + " ")
        if length:
            crc.accumulate([length])
    return (crc.crc & 0xFF) ^ (crc.crc >> 8)


def test_the_defined_messages_have_common_xmls_layout_and_crc_extra():
    # the method first on messages the dialect has, then on ours
    assert _crc_extra("FILE_TRANSFER_PROTOCOL", [("uint8_t", "target_network", 0), ("uint8_t", "target_system", 0),
                                                 ("uint8_t", "target_component", 0), ("uint8_t", "payload", 251)]) == 84
    for cls in (M.MAVLink_component_metadata_message, M.MAVLink_component_information_message,
                M.MAVLink_protocol_version_message):
        fields = [(kind, name, length) for kind, name, length in
                  zip([cls.fieldtypes[cls.fieldnames.index(n)] for n in cls.ordered_fieldnames],
                      cls.ordered_fieldnames, [cls.array_lengths[cls.ordered_fieldnames.index(n)]
                                               for n in cls.ordered_fieldnames])]
        assert _crc_extra(cls.msgname, fields) == cls.crc_extra, cls.msgname
    assert (M.MAVLink_component_metadata_message.id, M.MAVLink_component_metadata_message.crc_extra) == (397, 182)
    assert (M.MAVLink_component_information_message.id, M.MAVLink_component_information_message.crc_extra) == (395, 0)
    assert M.MAVLink_component_information_message.ordered_fieldnames == [
        "time_boot_ms", "general_metadata_file_crc", "peripherals_metadata_file_crc", "general_metadata_uri",
        "peripherals_metadata_uri"]
    mav = M.MAVLink(None, 1, 1)
    msg = M.MAVLink_component_metadata_message(7, 0xDEADBEEF, "mftp:///x.json")
    frame = msg.pack(mav)
    assert len(frame) == 12 + 4 + 4 + len("mftp:///x.json")  # MAVLink 2 trims the trailing zeros
    back = mav.decode(bytearray(frame))
    assert (back.time_boot_ms, back.file_crc, back.uri) == (7, 0xDEADBEEF, "mftp:///x.json")


class _ShortFile:
    """A provider's file that says it is longer than it is (a log cut while it is read)."""

    size = 1000

    def read(self, offset: int, count: int) -> bytes:
        return b"x" * max(0, min(count, 300 - offset))


class _ShortDirectory:
    def files(self):
        return {"cut.bin": 1000}

    def open(self, name):
        return _ShortFile() if name == "cut.bin" else None


def test_a_file_shorter_than_it_said_ends_with_eof():
    tree = VirtualTree()
    tree.mount("/logs", _ShortDirectory())
    server = FtpServer(tree)
    session = Payload.unpack(server.handle(Payload(seq=1, opcode=Opcode.OPEN_FILE_RO, data=b"logs/cut.bin").pack())[0])
    burst = [Payload.unpack(r) for r in server.handle(Payload(seq=3, session=session.session,
                                                              opcode=Opcode.BURST_READ_FILE).pack())]
    assert sum(r.size for r in burst) == 300 and burst[-1].burst_complete == 1
    for seq, op in ((5, Opcode.BURST_READ_FILE), (7, Opcode.READ_FILE)):
        (reply,) = [Payload.unpack(r) for r in server.handle(Payload(
            seq=seq, session=session.session, opcode=op, offset=300, size=100).pack())]
        assert reply.opcode == Opcode.NAK and reply.data[0] == Error.EOF


@settings(max_examples=400, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=260), min_size=1, max_size=12))
def test_any_payloads_get_well_formed_answers(payloads):
    """Outside input: whatever the bytes, the server answers each request
    with ACKs or one NAK of a spec error, seq + 1, and never raises."""
    tree = VirtualTree()
    tree.mount("/metadata", StaticDirectory({"a.json": b"{}" * 300}))
    server = FtpServer(tree)
    for raw in payloads:
        request = Payload.unpack(raw)
        replies = [Payload.unpack(r) for r in server.handle(raw)]
        assert replies and all(len(r) == 251 for r in server.handle(raw))
        assert replies[0].seq == (request.seq + 1) & 0xFFFF
        for r in replies:
            assert r.opcode in (Opcode.ACK, Opcode.NAK) and r.req_opcode == request.opcode
            if r.opcode == Opcode.NAK:
                assert len(replies) == 1 and r.size == 1 and r.data[0] in set(Error)
