#!/usr/bin/env python3
"""Does the MCAP logger keep up with the lockstep loop, and what do the log's encodings cost?

Runs ``uuv-gcs demo`` (simulator, autopilot and the ground station logging
every message to MCAP, lockstep at full speed) and, from that one run:

1. the logger against the loop: the messages the autopilot sent to the
   ground station against those the log holds, per wall second, and the
   sequence-number gaps the report found;
2. the log's encodings side by side on the same flight (issue 23): the
   flight's MAVLink messages, rebuilt as the ground station received them,
   written as the JSON the logs had before (``gcs_tools.mcap_json``: JSON
   Schema, JSON records; the derived poses, ``/tf`` and ``/log`` as the same
   JSON) and as the protobuf they have now (``uuv_core.mavlink.protobuf``;
   the derived channels as the foxglove-sdk's protobuf), each with mcap's
   writer at the logger's settings (32 KiB chunks, zstd); the 3-D scene,
   protobuf in both, copied as logged.  Sizes, the encoding cost per MAVLink
   message (what ``McapLogger.write`` does for its channel), the decoding
   cost per message, and ``read_log(path).mavlink()`` on each file (what
   ``uuv-gcs report`` reads), each the best of three interleaved runs.

Usage: python -m bench.bench_logger
"""
from __future__ import annotations

import argparse
import ast
import json
import math
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from gcs_tools.mcap_json import dumps, json_decoder, json_fields, mavlink_json_schema, mavlink_record
from gcs_tools.mcap_log import LIBRARY, read_log
from studies.results import results_argument, run_with_results
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.protobuf import DescriptorSet, message_type

ROOT = Path(__file__).resolve().parent.parent
CHUNK_SIZE = 32 * 1024  # McapLogger's default
REPEATS = 3


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    results_argument(parser)
    args = parser.parse_args(argv)
    return run_with_results("logger", "The MCAP logger against the loop and its encodings (bench_logger)", _run,
                            args)


def _run(args) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        start = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "gcs_tools", "demo", "--out", str(out), "--no-noise"],
                              capture_output=True, text=True, cwd=ROOT)
        wall = time.monotonic() - start
        if done.returncode != 0:
            print(done.stdout + done.stderr, file=sys.stderr)
            return 1
        stopped = re.search(r"stopped: (\{.*\})", (out / "autopilot.log").read_text())
        sent = ast.literal_eval(stopped.group(1))["sent_gcs"] if stopped else float("nan")
        log = read_log(out / "demo.mcap")
        mavlink_count = sum(info.count for topic, info in log.channels.items() if topic.startswith("/mavlink/"))
        derived = log.message_count - mavlink_count
        span = (log.recovered_until_ns - log.start_ns) * 1e-9
        summary = json.loads((out / "summary.json").read_text())
        lost = sum(entry["lost"] for entry in summary["link"].values())
        print("\n## MCAP logger against the lockstep loop (one run of uuv-gcs demo)\n")
        print("| | messages | per wall second of logging |")
        print("|---|---|---|")
        print(f"| sent by the autopilot to the ground station | {sent} | {sent / span:.0f} |")
        print(f"| MAVLink messages in the log | {mavlink_count} | {mavlink_count / span:.0f} |")
        print(f"| derived Foxglove records in the log | {derived} | {derived / span:.0f} |")
        print(f"\nlogged / sent = {mavlink_count / sent:.4f}; sequence gaps found by the report: {lost}; "
              f"log spans {span:.1f} s of wall time (demo {wall:.1f} s in all)")
        _encodings(out / "demo.mcap", out)
    return 0


# ----------------------------------------------------------------------------------------------
# The encodings, side by side
# ----------------------------------------------------------------------------------------------


def _flight(path: Path) -> list[tuple]:
    """The log's messages in file order: ("mavlink", pymavlink message as
    received, log time, publish time) or ("other", topic, schema, log time,
    publish time, data)."""
    encoders: dict[tuple[int, int], object] = {}
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    pools: dict[int, DescriptorSet] = {}
    classes = {cls.msgname: cls for cls in mavlink.mavlink_map.values()}
    out = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if not channel.topic.startswith("/mavlink/"):
                out.append(("other", channel.topic, schema, message.log_time, message.publish_time, message.data))
                continue
            pool = pools.get(schema.id) or pools.setdefault(schema.id, DescriptorSet(schema.data))
            record = pool.decoder(schema.name)(message.data)
            cls = classes[schema.name.split(".", 1)[1]]
            values = {}
            for name, ctype in zip(cls.fieldnames, cls.fieldtypes):
                value = record[name]
                values[name] = value.encode() if ctype == "char" else (list(value) if isinstance(value, bytes)
                                                                      else value)
            source = (record["_sysid"], record["_compid"])
            mav = encoders.get(source) or encoders.setdefault(
                source, mavlink.MAVLink(None, srcSystem=source[0], srcComponent=source[1]))
            mav.seq = record["_seq"]
            (rx,) = parser.parse_buffer(bytearray(cls(**values).pack(mav)))
            out.append(("mavlink", rx, message.log_time, message.publish_time))
    return out


def _old_json(value):
    """A foxglove-sdk message, decoded to a dict, as the JSON the logger
    wrote before: the same fields in the same order, a Timestamp as
    ``{"sec", "nsec"}``."""
    if isinstance(value, dict):
        if set(value) == {"seconds", "nanos"}:
            return {"sec": value["seconds"], "nsec": value["nanos"]}
        return {k: _old_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_old_json(v) for v in value]
    return value


def _write(path: Path, flight: list[tuple], encoding: str, mavlink_only: bool) -> None:
    """The flight as a log: MAVLink channels in ``encoding`` ("json" or
    "protobuf"), the derived channels likewise (JSON as the logger wrote
    them, or the SDK's protobuf as logged), the scene as logged; with
    ``encoding`` "empty", every payload empty but the scene's (what both
    logs have alike: MCAP's framing and indexes, and the scene)."""
    pools: dict[int, DescriptorSet] = {}
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile="", library=LIBRARY)
        schemas: dict[object, int] = {}
        channels: dict[object, int] = {}
        counts: dict[int, int] = {}
        for entry in flight:
            if entry[0] == "mavlink":
                _, msg, log_time, publish_time = entry
                cls = type(msg)
                key = (msg.get_srcSystem(), msg.get_srcComponent(), cls.msgname)
                if encoding == "json":
                    data = dumps(mavlink_record(msg)[0])
                    schema = (f"mavlink.{cls.msgname}", "jsonschema", dumps(mavlink_json_schema(cls)))
                elif encoding == "empty":
                    data, schema = b"", (f"mavlink.{cls.msgname}", "protobuf", b"")
                else:
                    mtype = message_type(cls)
                    data = mtype.encode(msg)[0]
                    schema = (mtype.name, "protobuf", mtype.descriptor)
                topic = "/mavlink/%d/%d/%s" % key
            else:
                if mavlink_only:
                    continue
                _, topic, sdk_schema, log_time, publish_time, data = entry
                key = topic
                schema = (sdk_schema.name, sdk_schema.encoding, sdk_schema.data)
                if encoding == "empty" and not topic.startswith("/scene/"):
                    data = b""
                elif encoding == "json" and not topic.startswith("/scene/"):
                    pool = pools.get(sdk_schema.id) or pools.setdefault(sdk_schema.id, DescriptorSet(sdk_schema.data))
                    data = dumps(_old_json(pool.decoder(sdk_schema.name)(data)))
                    # (the logger's hand-written JSON Schemas, ~1 kB each, are not rebuilt here)
                    schema = (sdk_schema.name, "jsonschema", dumps({"title": sdk_schema.name, "type": "object"}))
            channel = channels.get(key)
            if channel is None:
                schema_id = schemas.get(schema[0]) or schemas.setdefault(schema[0], writer.register_schema(*schema))
                message_encoding = "json" if schema[1] == "jsonschema" else "protobuf"
                channel = channels[key] = writer.register_channel(topic, message_encoding, schema_id)
                counts[channel] = 0
            writer.add_message(channel, log_time=log_time, data=data, publish_time=publish_time,
                               sequence=counts[channel])
            counts[channel] += 1
        writer.finish()


def _best(fn, repeats: int = REPEATS) -> float:
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def _inf_as_nan(value):
    """What the JSON logs could hold of a value: an infinity as NaN."""
    if isinstance(value, float) and math.isinf(value):
        return math.nan
    if isinstance(value, list):
        return [_inf_as_nan(v) for v in value]
    return value


def _encodings(log_path: Path, tmp: Path) -> None:
    flight = _flight(log_path)
    messages = [entry[1] for entry in flight if entry[0] == "mavlink"]
    files = {}
    for encoding in ("json", "protobuf"):
        for mavlink_only in (True, False):
            path = tmp / f"{encoding}{'_mavlink' if mavlink_only else ''}.mcap"
            _write(path, flight, encoding, mavlink_only)
            files[encoding, mavlink_only] = path
    # the two logs hold the same messages: every field equal (NaN where JSON had null or nothing)
    pairs = zip(read_log(files["json", True]).mavlink(), read_log(files["protobuf", True]).mavlink())
    checked = 0
    for a, b in pairs:
        fields_b = {k: _inf_as_nan(v) for k, v in b.to_dict().items()}
        assert a.get_type() == b.get_type() and a.get_seq() == b.get_seq() and a.log_time_ns == b.log_time_ns
        assert all(_same(a.to_dict()[k], fields_b[k]) for k in fields_b), (a, b)
        checked += 1
    assert checked == len(messages)

    # the encoding step of McapLogger.write for a MAVLink channel, per message
    def encode_json():
        for msg in messages:
            dumps(mavlink_record(msg)[0])

    def encode_protobuf():
        for msg in messages:
            message_type(type(msg)).encode(msg)

    # the payloads' decoding into the MAVLink fields, per message
    json_payloads, pb_payloads = [], []
    for (encoding, target) in (("json", json_payloads), ("protobuf", pb_payloads)):
        with open(files[encoding, True], "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
                target.append((schema, message.data))
    json_decoders = {}
    for schema, _ in json_payloads:
        if schema.id not in json_decoders:
            json_decoders[schema.id] = json_decoder(json.loads(schema.data))
    pb_decoders = {}
    for schema, _ in pb_payloads:
        if schema.id not in pb_decoders:
            pb_decoders[schema.id] = DescriptorSet(schema.data).decoder(schema.name)

    def decode_json():
        for schema, data in json_payloads:
            json_fields(json.loads(data), *json_decoders[schema.id])

    def decode_protobuf():
        for schema, data in pb_payloads:
            pb_decoders[schema.id](data)

    def reader(path):
        return lambda: sum(1 for _ in read_log(path).mavlink())

    timings: dict[str, list[float]] = {}
    tasks = [("encode", encode_json, encode_protobuf), ("decode", decode_json, decode_protobuf),
             ("read_mavlink", reader(files["json", True]), reader(files["protobuf", True])),
             ("read_whole", reader(files["json", False]), reader(files["protobuf", False]))]
    for name, before, after in tasks:  # interleaved, the best of REPEATS each
        b, a = math.inf, math.inf
        for _ in range(REPEATS):
            b = min(b, _best(before, 1))
            a = min(a, _best(after, 1))
        timings[name] = [b, a]
    n = len(messages)
    size = {key: path.stat().st_size for key, path in files.items()}
    rows = [
        ("MAVLink channels alone, file size", f"{size['json', True] / 1e6:.3f} MB",
         f"{size['protobuf', True] / 1e6:.3f} MB", size["json", True] / size["protobuf", True]),
        ("whole log (+ derived poses, /tf, /log and the scene), file size", f"{size['json', False] / 1e6:.3f} MB",
         f"{size['protobuf', False] / 1e6:.3f} MB", size["json", False] / size["protobuf", False]),
        ("encode a MAVLink message (McapLogger.write's step), us", f"{timings['encode'][0] / n * 1e6:.2f}",
         f"{timings['encode'][1] / n * 1e6:.2f}", timings["encode"][0] / timings["encode"][1]),
        ("decode a MAVLink payload into its fields, us", f"{timings['decode'][0] / n * 1e6:.2f}",
         f"{timings['decode'][1] / n * 1e6:.2f}", timings["decode"][0] / timings["decode"][1]),
        ("read_log().mavlink() of the MAVLink-only file, s", f"{timings['read_mavlink'][0]:.3f}",
         f"{timings['read_mavlink'][1]:.3f}", timings["read_mavlink"][0] / timings["read_mavlink"][1]),
        ("read_log().mavlink() of the whole log (uuv-gcs report's read), s", f"{timings['read_whole'][0]:.3f}",
         f"{timings['read_whole'][1]:.3f}", timings["read_whole"][0] / timings["read_whole"][1]),
    ]
    print(f"\n## The log's encodings on the same flight ({n} MAVLink messages, "
          f"{len(flight) - n} derived and scene; mcap writer, {CHUNK_SIZE // 1024} KiB zstd chunks)\n")
    print("| | JSON (before) | protobuf (after) | before / after |")
    print("|---|---|---|---|")
    for label, before, after, ratio in rows:
        print(f"| {label} | {before} | {after} | {ratio:.2f}x |")
    empty = tmp / "empty.mcap"
    _write(empty, flight, "empty", False)
    common = empty.stat().st_size
    print(f"\nalike in both whole logs: {common / 1e6:.3f} MB (MCAP's framing and indexes, and the scene: the "
          f"whole protobuf log with every other payload empty); the rest {(size['json', False] - common) / 1e6:.3f}"
          f" MB as JSON, {(size['protobuf', False] - common) / 1e6:.3f} MB as protobuf "
          f"({(size['json', False] - common) / (size['protobuf', False] - common):.2f}x)")
    print(f"the logger's own file of this flight (protobuf, with its forced flushes): "
          f"{log_path.stat().st_size / 1e6:.3f} MB; the two logs decode to the same {checked} messages "
          f"(NaN where JSON had null; +-inf only in the protobuf one)")


if __name__ == "__main__":
    sys.exit(main())
