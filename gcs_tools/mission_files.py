"""Mission files: QGroundControl's ``.plan`` (JSON) and the ``QGC WPL 110``
waypoint text format (MAVProxy, Mission Planner, pymavlink's ``mavwp``).

API
---
* :func:`write_plan` (path, items, home) / :func:`read_plan` (path) -> items;
  :func:`read_plan_home` (path) -> :class:`~uuv_core.geodesy.Origin`.
* :func:`write_wpl` (path, items) / :func:`read_wpl` (path) -> items.
* :func:`write_survey_plan` (path, spec, home) -> the items it holds.

Items in memory are MISSION_ITEM_INT messages, what
:class:`gcs_tools.vehicle_link.VehicleLink` uploads and downloads (the readers
address them to ``target``, (1, 1) by default).  The writers also take
:class:`autopilot.mission_protocol.MissionItem` objects or legacy
MISSION_ITEM messages; all conversion goes through ``MissionItem``, whose
integer encoding is the one the autopilot stores.  ``items[i].seq`` must be
``i`` and every item must be of mission type MISSION (fence and rally points
are not mission items).

Item 0 is the first mission item
--------------------------------
Our autopilot is generic/PX4-like: the mission it flies starts at item 0 and
there is no home item.  Both files hold exactly the uploaded items, item 0
first, nothing added:

* ``.plan``: as QGroundControl itself writes plans for PX4: home is only
  ``mission.plannedHomePosition`` (the origin given to :func:`write_plan`:
  latitude, longitude and its altitude, the surface's height, which QGC
  shows as the AMSL home altitude that relative altitudes refer to), and
  QGC uploads ``items`` as seq 0..n-1 for a non-ArduPilot vehicle.
* WPL: line *i* after the header is mission item *i*, with no ArduPilot home
  row.  MAVProxy's ``wp load`` reads the file with pymavlink's
  ``MAVWPLoader`` and uploads every line, in order, as one item, so it
  uploads exactly our mission.  The cost: tools that apply ArduPilot's
  convention to a WPL 110 file (Mission Planner; QGroundControl, which takes
  row 0 of a ``QGC WPL 110`` file for the planned home) would take our first
  waypoint for home.  Give QGroundControl the ``.plan``.  To import an
  ArduPilot-style file, ``read_wpl(path, home_row=True)`` drops row 0 and
  renumbers (DO_JUMP targets too).

Frames
------
The files use the float frames QGroundControl and MAVProxy write:
MAV_FRAME_GLOBAL_RELATIVE_ALT (3) for MISSION_ITEM_INT's
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6), GLOBAL (0) for GLOBAL_INT (5),
GLOBAL_TERRAIN_ALT (10) for its _INT (11); other frames are written as they
are.  Reading maps 0/3/10 back to the _INT frames, so a file reads back as
the messages it was written from (an item that had a non-_INT frame number
reads back with the _INT number; the autopilot takes both alike).
MAVProxy keeps the file's frame (3) when it uploads, in MISSION_ITEM_INT with
degE7 coordinates, which the autopilot reads as frame 6.

Coordinates, digits and rounding
--------------------------------
x/y are decimal degrees in global frames (MISSION_ITEM_INT degE7 / 1e7),
metres in local frames (LOCAL_NED, LOCAL_ENU: MISSION_ITEM_INT metres * 1e4)
and the integers themselves in other frames (MAV_FRAME_MISSION: 0).  Readers
round to the nearest integer of the encoding (degE7, 1e-4 m), exactly, from
the decimal text.  Writers print the integer exactly with 7 (global) or 4
(local) decimals and then the digits ``05``: 44.6000123 deg (446000123 degE7)
is written ``44.600012305`` -- that is 0.05 of the last unit (0.5 mm) away
from zero.  Rounding readers (ours, pymavlink's MISSION_ITEM conversion in
the autopilot) are unaffected, and so are the *truncating* ones:
QGroundControl (``param5 * 1e7`` assigned to an int32) and MAVProxy
(``int(x * 1.0e7)``) upload the degE7 integer we wrote, where ``%.7f``
digits would lose one degE7 (1 cm) on about 6 % of coordinates to the
binary representation (44.6000123 * 1e7 = 446000122.99999994).  Zero is
written ``0.000000000`` (JSON ``0.0``).

Other numbers (param1-4, z/altitude) are written with Python's shortest
round-trip representation of the double, so they read back bit-identical.
NaN (QGroundControl's "no change" yaw of waypoints) is JSON ``null`` in a
``.plan``, as QGroundControl writes it, and ``nan`` in WPL, as pymavlink's
``MAVWPLoader.save`` writes it (``"%f" % nan``) and ``float()`` reads it;
readers also take NaN/Infinity tokens.  x/y must be finite (they are
integers on the wire).  A ``.plan`` cannot hold infinite params (QGC would
write them as null): :func:`write_plan` refuses them, WPL writes ``inf``.

``.plan`` details
-----------------
``fileType`` "Plan", ``version`` 1, ``groundStation`` "uuv-gcs"; ``mission``
version 2, ``firmwareType`` 0 (MAV_AUTOPILOT_GENERIC, our HEARTBEAT),
``vehicleType`` 12 (MAV_TYPE_SUBMARINE), ``cruiseSpeed``/``hoverSpeed``
(QGC's planning defaults), ``plannedHomePosition``; empty ``geoFence``
(version 2) and ``rallyPoints`` (version 2).  Each item is a "SimpleItem"
with ``command``, ``frame``, ``params`` (7), ``autoContinue`` and
``doJumpId`` = seq + 1 (QGC numbers items from 1, home being 0; a DO_JUMP's
param1 holds its target's doJumpId, converted from/to the target's seq);
items in global frames also carry QGC's altitude keys ``Altitude`` (= z),
``AltitudeMode`` (1 relative, 2 absolute, 4 terrain frame) and
``AMSLAltAboveTerrain`` (null).  Reading takes z from params[6] and ignores
the altitude keys, geofence and rally points.  A plan has no ``current``
flag: items read back with current = 1 on item 0 only (what QGC uploads,
and what :func:`gcs_tools.vehicle_link.waypoint_item` builds).  Complex
items are QGC's generators: a Survey is expanded into the items it flies
(the Items QGC stored in it, or, without them, QGC's lawnmower computed from
its polygon: :func:`expand_complex_item`, :mod:`gcs_tools.survey`), a
CorridorScan into its stored Items; a Structure Scan or an unknown type is
refused, naming the item.  :func:`write_survey_plan` writes a Survey complex
item with its generated Items.  JSON is written as QGroundControl writes it
(4-space indent, sorted keys, final newline), so that ``write -> read ->
write`` gives the same bytes.

WPL details
-----------
Header ``QGC WPL 110``, then one line per item: seq, current, frame,
command, param1-4, x, y, z, autocontinue, tab-separated, ``\\n`` line ends.
Readers take any whitespace between fields, ``\\r\\n`` line ends, blank lines
and ``#`` comment lines (which ``MAVWPLoader`` accepts).

Commands the autopilot does not fly (e.g. a takeoff from a QGroundControl
plan) are kept as items: the autopilot refuses them at upload
(MAV_MISSION_UNSUPPORTED).  Malformed files raise ValueError naming the file
and the line (WPL) or the item (``mission.items[i]``).
"""
from __future__ import annotations

import json
import math
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path
from typing import Any, Iterable

from uuv_core.mavlink.mission import MissionItem
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import mavlink

__all__ = ["write_plan", "read_plan", "read_plan_home", "write_wpl", "read_wpl", "write_survey_plan",
           "expand_complex_item", "read_mission_file", "WPL_HEADER", "GROUND_STATION"]

_M = mavlink
WPL_HEADER = "QGC WPL 110"
GROUND_STATION = "uuv-gcs"
_PLAN_VERSION = 1
_MISSION_VERSION = 2
_FENCE_VERSION = 2
_RALLY_VERSION = 2

#: MISSION_ITEM_INT frame -> the frame written to files, and back.
_TO_FILE_FRAME = {
    _M.MAV_FRAME_GLOBAL_INT: _M.MAV_FRAME_GLOBAL,
    _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: _M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    _M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: _M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
_FROM_FILE_FRAME = {v: k for k, v in _TO_FILE_FRAME.items()}
#: Frames whose x, y are latitude, longitude (degE7 on the wire).
_DEGREE_FRAMES = frozenset(_TO_FILE_FRAME) | frozenset(_FROM_FILE_FRAME)
#: Frames whose x, y are metres (metres * 1e4 on the wire).
_METRE_FRAMES = frozenset({_M.MAV_FRAME_LOCAL_NED, _M.MAV_FRAME_LOCAL_ENU})
#: QGroundControl's AltitudeMode for the file frames that have an altitude.
_ALTITUDE_MODE = {
    _M.MAV_FRAME_GLOBAL_RELATIVE_ALT: 1,  # AltitudeModeRelative
    _M.MAV_FRAME_GLOBAL: 2,               # AltitudeModeAbsolute
    _M.MAV_FRAME_GLOBAL_TERRAIN_ALT: 4,   # AltitudeModeTerrainFrame
}
_INT32 = (-(2 ** 31), 2 ** 31 - 1)


def _decimals(frame: int) -> int:
    """Decimal digits of the integer x/y encoding of ``frame`` (degE7: 7, 1e-4 m: 4)."""
    if frame in _DEGREE_FRAMES:
        return 7
    if frame in _METRE_FRAMES:
        return 4
    return 0


def _format_xy(value: int, decimals: int) -> str:
    """The integer ``value`` / 10**decimals, exactly, plus ``05`` (see module docstring)."""
    if decimals == 0:
        return str(value)
    whole, frac = divmod(abs(value), 10 ** decimals)
    sign = "-" if value < 0 else ""
    return f"{sign}{whole}.{frac:0{decimals}d}{'05' if value else '00'}"


def _parse_xy(text: Any, decimals: int, frame: int, what: str) -> int:
    """Nearest integer of the encoding for a decimal (str, Decimal or int);
    ValueError(reason) if it is not a finite number or does not fit."""
    try:
        number = text if isinstance(text, Decimal) else Decimal(str(text) if isinstance(text, int) else text)
    except (InvalidOperation, TypeError, ValueError):
        raise ValueError(f"{what} {text!r} is not a number") from None
    if not number.is_finite():
        raise ValueError(f"{what} {text} is not finite")
    value = int(number.scaleb(decimals).to_integral_value(rounding=ROUND_HALF_EVEN))
    if frame in _DEGREE_FRAMES:
        limit = 900_000_000 if what == "latitude" else 1_800_000_000
        if abs(value) > limit:
            raise ValueError(f"{what} {text} out of range (+-{limit // 10_000_000} deg)")
    elif not _INT32[0] <= value <= _INT32[1]:
        raise ValueError(f"{what} {text} does not fit MISSION_ITEM_INT")
    return value


def _labels(frame: int) -> tuple[str, str]:
    return ("latitude", "longitude") if frame in _DEGREE_FRAMES else ("x", "y")


def _as_mission_items(items: Iterable, path: Path) -> list[MissionItem]:
    out = []
    for index, item in enumerate(items):
        mi = item if isinstance(item, MissionItem) else MissionItem.from_message(item)
        if mi.seq != index:
            raise ValueError(f"{path}: item {index} has seq {mi.seq} (items must be numbered 0..n-1)")
        if mi.mission_type != _M.MAV_MISSION_TYPE_MISSION:
            raise ValueError(f"{path}: item {index} has mission_type {mi.mission_type}, not MISSION")
        out.append(mi)
    return out


def _jump_target(item: MissionItem, count: int, path: Path) -> int:
    p1 = item.param1
    if not (math.isfinite(p1) and p1 == int(p1) and 0 <= p1 < count):
        raise ValueError(f"{path}: item {item.seq}: DO_JUMP target {p1} is not an item of the mission")
    return int(p1)


def _message(mi: MissionItem, target: tuple[int, int]):
    return mi.to_int_message(target[0], target[1])


# -- .plan ---------------------------------------------------------------------
def _plan_param(value: float, path: Path, seq: int, index: int):
    if math.isnan(value):
        return None
    if math.isinf(value):
        raise ValueError(f"{path}: item {seq}: param{index} is infinite, which a .plan cannot hold")
    return float(value)


def write_plan(path, items, home: Origin, *, cruise_speed: float = 1.0, hover_speed: float = 1.0) -> None:
    """Write ``items`` (MISSION_ITEM_INT messages or MissionItem) as a
    QGroundControl .plan with ``home`` as its planned home position."""
    path = Path(path)
    mission = _as_mission_items(items, path)
    home_values = (home.latitude, home.longitude, home.altitude)
    if not all(math.isfinite(v) for v in home_values):
        raise ValueError(f"{path}: home {home_values} is not finite")
    json_items = [_plan_entry(mi, len(mission), path) for mi in mission]
    _write_plan_json(path, json_items, home_values, cruise_speed, hover_speed)


def _plan_entry(mi: MissionItem, count: int, path: Path, altitude_keys: bool = True, jump_id: int | None = None):
    """A MissionItem as a .plan SimpleItem (QGC's keys; without the
    Altitude keys for the items inside a complex item, as QGC writes those)."""
    frame = _TO_FILE_FRAME.get(mi.frame, mi.frame)
    params = [_plan_param(p, path, mi.seq, i + 1)
              for i, p in enumerate((mi.param1, mi.param2, mi.param3, mi.param4))]
    if mi.command == _M.MAV_CMD_DO_JUMP:
        params[0] = _jump_target(mi, count, path) + 1  # -> the target's doJumpId
    decimals = _decimals(frame)
    if decimals:
        x, y = float(_format_xy(mi.x, decimals)), float(_format_xy(mi.y, decimals))
    else:
        x, y = mi.x, mi.y
    z = _plan_param(mi.z, path, mi.seq, 7)
    entry: dict[str, Any] = {
        "autoContinue": bool(mi.autocontinue),
        "command": mi.command,
        "doJumpId": mi.seq + 1 if jump_id is None else jump_id,
        "frame": frame,
        "params": params + [x, y, z],
        "type": "SimpleItem",
    }
    if altitude_keys and frame in _ALTITUDE_MODE:
        entry.update({"AMSLAltAboveTerrain": None, "Altitude": z, "AltitudeMode": _ALTITUDE_MODE[frame]})
    return entry


def _write_plan_json(path: Path, json_items: list, home_values, cruise_speed: float, hover_speed: float) -> None:
    plan = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": _FENCE_VERSION},
        "groundStation": GROUND_STATION,
        "mission": {
            "cruiseSpeed": float(cruise_speed),
            "firmwareType": _M.MAV_AUTOPILOT_GENERIC,
            "hoverSpeed": float(hover_speed),
            "items": json_items,
            "plannedHomePosition": [float(v) for v in home_values],
            "vehicleType": _M.MAV_TYPE_SUBMARINE,
            "version": _MISSION_VERSION,
        },
        "rallyPoints": {"points": [], "version": _RALLY_VERSION},
        "version": _PLAN_VERSION,
    }
    text = json.dumps(plan, indent=4, sort_keys=True, allow_nan=False) + "\n"
    path.write_text(text, encoding="utf-8", newline="\n")


def write_survey_plan(path, spec, home: Origin, *, speed: float | None = None) -> list:
    """Write a .plan holding one QGroundControl Survey complex item for
    ``spec`` (:class:`gcs_tools.survey.SurveySpec`) with its generated
    ``Items``, preceded by a DO_CHANGE_SPEED SimpleItem when ``speed`` (m/s)
    is given; return the mission items the file holds (MissionItem, seq
    0..n-1), what :func:`read_plan` reads back.

    The Survey keeps the polygon, angle and spacing, so QGroundControl opens
    it as a Survey to re-edit; until it is edited QGC uploads the stored
    Items, which are built by its own rules (:mod:`gcs_tools.survey`)."""
    from .survey import CAMERA_MANUAL, survey_item_entries, survey_points

    path = Path(path)
    home_values = (home.latitude, home.longitude, home.altitude)
    if not all(math.isfinite(v) for v in home_values):
        raise ValueError(f"{path}: home {home_values} is not finite")
    items: list[MissionItem] = []
    json_items: list = []
    if speed is not None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed {speed} must be a positive number of m/s")
        mi = MissionItem(0, _M.MAV_FRAME_MISSION, _M.MAV_CMD_DO_CHANGE_SPEED, 1, 1, 1.0, float(speed), -1.0, 0.0,
                         0, 0, 0.0)
        items.append(mi)
    first = len(items)
    for i, e in enumerate(survey_item_entries(spec)):
        mi = _parse_simple(_to_json_numbers(e), f"survey item {i}")
        items.append(_renumbered(mi, len(items)))
    for mi in items[:first]:
        json_items.append(_plan_entry(mi, len(items), path))
    inner_items = [_plan_entry(mi, len(items), path, altitude_keys=False) for mi in items[first:]]
    visual = [[float(_format_xy(round(lat * 1e7), 7)), float(_format_xy(round(lon * 1e7), 7))]
              for lat, lon, _ in survey_points(spec)]
    json_items.append({
        "TransectStyleComplexItem": {
            "CameraCalc": {
                "AdjustedFootprintFrontal": float(spec.trigger_distance),
                "AdjustedFootprintSide": float(spec.spacing),
                "CameraName": CAMERA_MANUAL,
                "DistanceMode": int(spec.distance_mode),
                "DistanceToSurface": float(spec.altitude),
                "version": 2,
            },
            "CameraShots": 0,
            "CameraTriggerInTurnAround": bool(spec.trigger_in_turnaround),
            "HoverAndCapture": bool(spec.hover_and_capture),
            "Items": inner_items,
            "Refly90Degrees": bool(spec.refly_90),
            "TurnAroundDistance": float(spec.turnaround),
            "VisualTransectPoints": visual,
            "version": 2,
        },
        "angle": float(spec.angle),
        "complexItemType": "survey",
        "entryLocation": int(spec.entry_location),
        "flyAlternateTransects": bool(spec.fly_alternate),
        "polygon": [[float(lat), float(lon)] for lat, lon in spec.polygon],
        "splitConcavePolygons": False,
        "type": "ComplexItem",
        "version": 5,
    })
    cruise = float(speed) if speed is not None else 1.0
    _write_plan_json(path, json_items, home_values, cruise, cruise)
    return items


def _load_plan(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text file ({exc})") from None
    try:
        plan = json.loads(text, parse_float=Decimal, parse_constant=Decimal)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    if not isinstance(plan, dict):
        raise ValueError(f"{path}: not a .plan file (the top level is not a JSON object)")
    _require(plan, ("fileType", "version", "mission"), path, "the file")
    if plan["fileType"] != "Plan":
        raise ValueError(f"{path}: fileType is {plan['fileType']!r}, not 'Plan'")
    if plan["version"] != _PLAN_VERSION:
        raise ValueError(f"{path}: plan version {plan['version']} not supported (only {_PLAN_VERSION})")
    mission = plan["mission"]
    if not isinstance(mission, dict):
        raise ValueError(f"{path}: 'mission' is not an object")
    _require(mission, ("version", "firmwareType", "items", "plannedHomePosition"), path, "'mission'")
    if mission["version"] != _MISSION_VERSION:
        raise ValueError(f"{path}: mission version {mission['version']} not supported (only {_MISSION_VERSION})")
    if not isinstance(mission["items"], list):
        raise ValueError(f"{path}: mission.items is not a list")
    return plan


def _require(obj: dict, keys, path: Path, where: str) -> None:
    missing = [k for k in keys if k not in obj]
    if missing:
        raise ValueError(f"{path}: {where} lacks key(s) {', '.join(repr(k) for k in missing)}")


def _json_int(value, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, Decimal)):
        raise ValueError(f"{where} is not an integer ({value!r})")
    if isinstance(value, Decimal):
        if not value.is_finite() or value != value.to_integral_value():
            raise ValueError(f"{where} is not an integer ({value})")
        value = int(value)
    return value


def _json_float(value, where: str) -> float:
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, Decimal)):
        raise ValueError(f"{where} is not a number or null ({value!r})")
    return float(value)


def _parse_simple(entry, where: str) -> MissionItem:
    """A SimpleItem dict (QGC's MissionItem JSON) -> MissionItem with seq 0;
    ValueError naming ``where``."""
    if not isinstance(entry, dict):
        raise ValueError(f"{where} is not an object")
    missing = [k for k in ("command", "frame", "params", "autoContinue") if k not in entry]
    if missing:
        raise ValueError(f"{where} lacks key(s) {', '.join(repr(k) for k in missing)}")
    command = _json_int(entry["command"], f"{where}: command")
    frame = _json_int(entry["frame"], f"{where}: frame")
    if not 0 <= command <= 65535:
        raise ValueError(f"{where}: command {command} out of range")
    if not 0 <= frame <= 255:
        raise ValueError(f"{where}: frame {frame} out of range")
    if not isinstance(entry["autoContinue"], bool):
        raise ValueError(f"{where}: autoContinue is not true/false ({entry['autoContinue']!r})")
    params = entry["params"]
    if not isinstance(params, list) or len(params) != 7:
        raise ValueError(f"{where}: params must be a list of 7 values")
    p = [_json_float(params[i], f"{where}: params[{i}]") for i in (0, 1, 2, 3, 6)]
    decimals = _decimals(frame)
    xs = []
    for i, label in zip((4, 5), _labels(frame)):
        value = params[i]
        if value is None or isinstance(value, bool) or not isinstance(value, (int, Decimal)):
            raise ValueError(f"{where}: {label} (params[{i}]) is not a finite number ({value!r})")
        try:
            xs.append(_parse_xy(value, decimals, frame, label))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    return MissionItem(0, _FROM_FILE_FRAME.get(frame, frame), command, 0, int(entry["autoContinue"]),
                       p[0], p[1], p[2], p[3], xs[0], xs[1], p[4])


def read_plan(path, target: tuple[int, int] = (1, 1)) -> list:
    """The mission items of a QGroundControl .plan as MISSION_ITEM_INT messages.

    SimpleItems are read as they are; a Survey (and a CorridorScan) complex
    item is expanded into the items it flies (:func:`expand_complex_item`),
    numbered on from the items before it, as QGroundControl numbers them
    when it uploads."""
    path = Path(path)
    plan = _load_plan(path)
    raw = plan["mission"]["items"]
    items: list[MissionItem] = []
    jump_ids: dict[int, tuple[int, int]] = {}  # doJumpId -> (seq, index in mission.items)
    jumps: list[tuple[int, float, str]] = []
    for index, entry in enumerate(raw):
        where = f"{path}: mission.items[{index}]"
        if not isinstance(entry, dict):
            raise ValueError(f"{where} is not an object")
        _require(entry, ("type",), path, f"mission.items[{index}]")
        if entry["type"] == "ComplexItem":
            for mi in expand_complex_item(entry, where, len(items)):
                items.append(_renumbered(mi, len(items)))
            continue
        if entry["type"] != "SimpleItem":
            raise ValueError(f"{where} (seq {len(items)}): item type {entry['type']!r} not supported "
                             f"(SimpleItem or ComplexItem)")
        mi = _parse_simple(entry, where)
        seq = len(items)
        if "doJumpId" in entry:
            jump_id = _json_int(entry["doJumpId"], f"{where}: doJumpId")
            if jump_id in jump_ids:
                raise ValueError(f"{where}: doJumpId {jump_id} repeats mission.items[{jump_ids[jump_id][1]}]")
            jump_ids[jump_id] = (seq, index)
        if mi.command == _M.MAV_CMD_DO_JUMP:
            jumps.append((seq, mi.param1, where))
        items.append(_renumbered(mi, seq))
    for seq, target_id, where in jumps:
        if not (math.isfinite(target_id) and target_id == int(target_id) and int(target_id) in jump_ids):
            raise ValueError(f"{where}: DO_JUMP target doJumpId {target_id} is not in the plan")
        old = items[seq]
        items[seq] = MissionItem(old.seq, old.frame, old.command, old.current, old.autocontinue,
                                 float(jump_ids[int(target_id)][0]), old.param2, old.param3, old.param4,
                                 old.x, old.y, old.z)
    return [_message(mi, target) for mi in items]


def _renumbered(mi: MissionItem, seq: int) -> MissionItem:
    return MissionItem(seq, mi.frame, mi.command, 1 if seq == 0 else 0, mi.autocontinue, mi.param1, mi.param2,
                       mi.param3, mi.param4, mi.x, mi.y, mi.z)


# -- complex items -------------------------------------------------------------
def _as_number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, Decimal)):
        raise ValueError(f"{where} is not a number ({value!r})")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{where} is not finite ({value})")
    return number


def _as_bool(obj: dict, key: str, where: str, default: bool | None = None) -> bool:
    if key not in obj:
        if default is None:
            raise ValueError(f"{where} lacks key {key!r}")
        return default
    if not isinstance(obj[key], bool):
        raise ValueError(f"{where}: {key} is not true/false ({obj[key]!r})")
    return obj[key]


def _camera_calc(inner: dict, where: str) -> tuple[float, int, float, float]:
    """(DistanceToSurface, DistanceMode, AdjustedFootprintSide, AdjustedFootprintFrontal)
    of a TransectStyleComplexItem's CameraCalc (version 1's DistanceToSurfaceRelative too)."""
    calc = inner.get("CameraCalc")
    if not isinstance(calc, dict):
        raise ValueError(f"{where}: TransectStyleComplexItem lacks its CameraCalc object")
    cw = f"{where}: CameraCalc"
    for key in ("DistanceToSurface", "AdjustedFootprintSide", "AdjustedFootprintFrontal"):
        if key not in calc:
            raise ValueError(f"{cw} lacks key {key!r}")
    if "DistanceMode" in calc:
        mode = _json_int(calc["DistanceMode"], f"{cw}: DistanceMode")
    elif "DistanceToSurfaceRelative" in calc:  # CameraCalc version 1
        mode = 1 if _as_bool(calc, "DistanceToSurfaceRelative", cw) else 2
        if inner.get("FollowTerrain") is True:
            mode = 3
    else:
        raise ValueError(f"{cw} lacks DistanceMode (or version 1's DistanceToSurfaceRelative)")
    return (_as_number(calc["DistanceToSurface"], f"{cw}: DistanceToSurface"), mode,
            _as_number(calc["AdjustedFootprintSide"], f"{cw}: AdjustedFootprintSide"),
            _as_number(calc["AdjustedFootprintFrontal"], f"{cw}: AdjustedFootprintFrontal"))


def _vertices(value, key: str, where: str) -> list[tuple[float, float]]:
    from .survey import polygon_problem

    if key == "polygon":
        problem = polygon_problem(value)
        if problem:
            raise ValueError(f"{where}: {problem}")
    elif not isinstance(value, list) or len(value) < 2 or not all(
            isinstance(v, list) and len(v) in (2, 3) and all(isinstance(c, (int, Decimal)) and
                                                          not isinstance(c, bool) for c in v[:2]) for v in value):
        raise ValueError(f"{where}: {key} is not a list of 2 or more [latitude, longitude] vertices")
    return [(float(v[0]), float(v[1])) for v in value]


def _stored_items(inner: dict, where: str, frame: int | None, altitude: float | None, near) -> list[MissionItem]:
    """The Items QGC stored, each read as a SimpleItem, checked against the
    complex item's own fields: waypoints in the CameraCalc's frame at its
    altitude, and ``near(lat, lon)`` None (else its reason)."""
    stored = inner["Items"]
    if not isinstance(stored, list) or not stored:
        raise ValueError(f"{where}: TransectStyleComplexItem.Items is not a list of mission items")
    out = []
    waypoints = 0
    for i, entry in enumerate(stored):
        iw = f"{where}: Items[{i}]"
        if not isinstance(entry, dict) or entry.get("type") != "SimpleItem":
            raise ValueError(f"{iw} is not a SimpleItem")
        mi = _parse_simple(entry, iw)
        if mi.command == _M.MAV_CMD_NAV_WAYPOINT:
            waypoints += 1
            if frame is not None and _TO_FILE_FRAME.get(mi.frame, mi.frame) != frame:
                raise ValueError(f"{iw}: waypoint frame {_TO_FILE_FRAME.get(mi.frame, mi.frame)}, but the "
                                 f"CameraCalc's DistanceMode gives frame {frame}: Items do not match the item "
                                 f"(open and save the plan in QGroundControl again)")
            if altitude is not None and not math.isclose(mi.z, altitude, rel_tol=1e-9, abs_tol=1e-3):
                raise ValueError(f"{iw}: waypoint altitude {mi.z:g} m, but DistanceToSurface is {altitude:g} m: "
                                 f"Items do not match the item (open and save the plan in QGroundControl again)")
            if mi.frame in _DEGREE_FRAMES:
                reason = near(mi.x * 1e-7, mi.y * 1e-7)
                if reason:
                    raise ValueError(f"{iw}: waypoint {reason}: Items do not match the item "
                                     f"(open and save the plan in QGroundControl again)")
        out.append(mi)
    if waypoints == 0:
        raise ValueError(f"{where}: TransectStyleComplexItem.Items has no waypoint")
    return out


def _survey_spec(entry: dict, inner: dict, where: str):
    from .survey import SurveySpec

    for key in ("polygon", "angle", "entryLocation"):
        if key not in entry:
            raise ValueError(f"{where} lacks key {key!r}")
    polygon = _vertices(entry["polygon"], "polygon", where)
    altitude, mode, spacing, trigger = _camera_calc(inner, where)
    entry_location = _json_int(entry["entryLocation"], f"{where}: entryLocation")
    if not 0 <= entry_location <= 3:
        raise ValueError(f"{where}: entryLocation {entry_location} is not 0-3")
    turnaround = _as_number(inner.get("TurnAroundDistance", 0), f"{where}: TurnAroundDistance")
    return SurveySpec(polygon=tuple(polygon), angle=_as_number(entry["angle"], f"{where}: angle"),
                      spacing=spacing, altitude=altitude, distance_mode=mode, trigger_distance=trigger,
                      entry_location=entry_location,
                      fly_alternate=_as_bool(entry, "flyAlternateTransects", where, False),
                      refly_90=_as_bool(inner, "Refly90Degrees", where, False), turnaround=turnaround,
                      trigger_in_turnaround=_as_bool(inner, "CameraTriggerInTurnAround", where, True),
                      hover_and_capture=_as_bool(inner, "HoverAndCapture", where, False))


def _to_json_numbers(entry: dict) -> dict:
    """Floats -> Decimal (their shortest repr), as the JSON reader gives them."""
    return {**entry, "params": [None if v is None else Decimal(repr(float(v))) for v in entry["params"]]}


def expand_complex_item(entry: dict, where: str, seq: int) -> list[MissionItem]:
    """The mission items a .plan ComplexItem flies (seq 0..; the caller renumbers).

    * ``survey``: the items QGroundControl stored in the plan
      (``TransectStyleComplexItem.Items``) when they are there: they are what
      QGC itself uploads for the item (``appendMissionItems`` uses the loaded
      items until the survey is edited), so they are flown as QGC would fly
      them.  They must agree with the item's own fields (waypoints in the
      CameraCalc's frame and at its DistanceToSurface, within
      TurnAroundDistance + 1 m of the polygon); a plan whose Items contradict
      its polygon is refused rather than guessed at.  Without Items (a plan
      written by hand or by another tool) the lawnmower is computed from the
      polygon, angle, spacing and options by QGC's rules
      (:mod:`gcs_tools.survey`).
    * ``CorridorScan``: its stored Items, checked the same way against its
      polyline (within CorridorWidth / 2 + TurnAroundDistance + 1 m); without
      Items it is refused.
    * ``StructureScan`` and any other type: refused.

    Altitudes follow the SimpleItem convention exactly: each item keeps the
    frame and z QGC gives it (DistanceMode 1, relative: frame 3, z =
    DistanceToSurface, which the vehicle reads as minus the depth).  Camera
    items (DO_SET_CAM_TRIGG_DIST, IMAGE_START_CAPTURE) are kept: the vehicle
    accepts or refuses them at upload.  Errors name the item (its index in
    ``mission.items``, its first seq and its type) and what is wrong.
    """
    from .survey import distance_outside, distance_to_polyline, survey_item_entries

    kind = entry.get("complexItemType")
    where = f"{where} (seq {seq}, ComplexItem {kind!r})"
    if kind == "StructureScan":
        raise ValueError(f"{where}: Structure Scan is not supported (it circles a structure in layers of "
                         f"altitude; convert it to waypoints in QGroundControl)")
    if kind not in ("survey", "CorridorScan"):
        raise ValueError(f"{where}: complexItemType {kind!r} is not supported (only 'survey' and 'CorridorScan')")
    inner = entry.get("TransectStyleComplexItem")
    if not isinstance(inner, dict):
        raise ValueError(f"{where} lacks its TransectStyleComplexItem object")
    if kind == "survey":
        spec = _survey_spec(entry, inner, where)
        frame_altitude = _frame_altitude(spec.distance_mode, spec.altitude)
        slack = spec.turnaround + 1.0

        def near(lat, lon):
            off = distance_outside(spec.polygon, lat, lon)
            return None if off <= slack else f"{off:.1f} m outside the polygon (TurnAroundDistance {spec.turnaround:g} m)"

        if "Items" in inner:
            return _stored_items(inner, where, *frame_altitude, near)
        try:
            computed = survey_item_entries(spec)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        return [_parse_simple(_to_json_numbers(e), f"{where}: computed item {i}") for i, e in enumerate(computed)]
    # CorridorScan
    if "polyline" not in entry:
        raise ValueError(f"{where} lacks key 'polyline'")
    polyline = _vertices(entry["polyline"], "polyline", where)
    if "Items" not in inner:
        raise ValueError(f"{where}: a CorridorScan without its generated Items is not computed here "
                         f"(open and save the plan in QGroundControl, which stores them)")
    altitude, mode, _, _ = _camera_calc(inner, where)
    width = _as_number(entry.get("CorridorWidth", 0), f"{where}: CorridorWidth")
    slack = width / 2.0 + _as_number(inner.get("TurnAroundDistance", 0), f"{where}: TurnAroundDistance") + 1.0

    def near_line(lat, lon):
        off = distance_to_polyline(polyline, lat, lon)
        return None if off <= slack else f"{off:.1f} m from the corridor's polyline (allowed {slack:g} m)"

    return _stored_items(inner, where, *_frame_altitude(mode, altitude), near_line)


def _frame_altitude(mode: int, altitude: float) -> tuple[int | None, float | None]:
    """The file frame and z of a transect item's waypoints for CameraCalc.DistanceMode
    (mode 3, calculated above terrain: frame 0, z varying with the terrain)."""
    from .survey import FRAME_OF_DISTANCE_MODE

    if mode == 3:
        return _M.MAV_FRAME_GLOBAL, None
    return FRAME_OF_DISTANCE_MODE.get(mode), altitude if mode in FRAME_OF_DISTANCE_MODE else None


def read_plan_home(path) -> Origin:
    """A .plan's planned home position (latitude, longitude, altitude)."""
    path = Path(path)
    home = _load_plan(path)["mission"]["plannedHomePosition"]
    if not isinstance(home, list) or len(home) != 3:
        raise ValueError(f"{path}: mission.plannedHomePosition must be [latitude, longitude, altitude]")
    values = [_json_float(v, f"{path}: mission.plannedHomePosition[{i}]") for i, v in enumerate(home)]
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{path}: mission.plannedHomePosition {home} is not finite")
    if not (-90.0 <= values[0] <= 90.0 and -180.0 <= values[1] <= 180.0):
        raise ValueError(f"{path}: mission.plannedHomePosition {values[:2]} out of range")
    return Origin(*values)


# -- QGC WPL 110 ---------------------------------------------------------------
def _wpl_float(value: float) -> str:
    return repr(float(value))  # 'nan', 'inf', '-inf' as float() reads them


def write_wpl(path, items) -> None:
    """Write ``items`` (MISSION_ITEM_INT messages or MissionItem) as a
    ``QGC WPL 110`` file, line i = item i (no home row)."""
    path = Path(path)
    mission = _as_mission_items(items, path)
    lines = [WPL_HEADER]
    for mi in mission:
        frame = _TO_FILE_FRAME.get(mi.frame, mi.frame)
        if mi.command == _M.MAV_CMD_DO_JUMP:
            _jump_target(mi, len(mission), path)
        decimals = _decimals(frame)
        fields = [str(mi.seq), str(mi.current), str(frame), str(mi.command),
                  *(_wpl_float(p) for p in (mi.param1, mi.param2, mi.param3, mi.param4)),
                  _format_xy(mi.x, decimals), _format_xy(mi.y, decimals), _wpl_float(mi.z),
                  str(mi.autocontinue)]
        lines.append("\t".join(fields))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8", newline="\n")


def _wpl_int(text: str, where: str, name: str, low: int, high: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{where}: {name} {text!r} is not an integer") from None
    if not low <= value <= high:
        raise ValueError(f"{where}: {name} {value} out of range {low}..{high}")
    return value


def _wpl_number(text: str, where: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{where}: {name} {text!r} is not a number") from None


def read_wpl(path, target: tuple[int, int] = (1, 1), home_row: bool = False) -> list:
    """The items of a ``QGC WPL 110`` file as MISSION_ITEM_INT messages.

    ``home_row=True`` reads an ArduPilot-style file (Mission Planner, MAVProxy
    talking to ArduPilot) whose row 0 is the home position: that row is
    dropped, the others renumbered from 0, DO_JUMP targets with them."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text file ({exc})") from None
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        found = lines[0].strip() if lines else ""
        raise ValueError(f"{path}: line 1: header {found[:40]!r} is not {WPL_HEADER!r}")
    items: list[MissionItem] = []
    for lineno, line in enumerate(lines[1:], start=2):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        where = f"{path}: line {lineno}"
        fields = stripped.split()
        if len(fields) != 12:
            raise ValueError(f"{where}: {len(fields)} columns, expected 12 (seq current frame command "
                             f"param1-4 x y z autocontinue)")
        seq = _wpl_int(fields[0], where, "seq", 0, 65535)
        if seq != len(items):
            raise ValueError(f"{where}: seq {seq}, expected {len(items)} (items numbered 0..n-1 in order)")
        current = _wpl_int(fields[1], where, "current", 0, 1)
        frame = _wpl_int(fields[2], where, "frame", 0, 255)
        command = _wpl_int(fields[3], where, "command", 0, 65535)
        params = [_wpl_number(fields[4 + i], where, f"param{i + 1}") for i in range(4)]
        decimals = _decimals(frame)
        xs = []
        for column, label in zip((8, 9), _labels(frame)):
            try:
                xs.append(_parse_xy(fields[column], decimals, frame, label))
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from None
        z = _wpl_number(fields[10], where, "z")
        autocontinue = _wpl_int(fields[11], where, "autocontinue", 0, 1)
        items.append(MissionItem(seq, _FROM_FILE_FRAME.get(frame, frame), command, current, autocontinue,
                                 *params, xs[0], xs[1], z))
    if home_row:
        if not items:
            raise ValueError(f"{path}: home_row=True but the file has no items")
        shifted = []
        for mi in items[1:]:
            p1 = mi.param1
            if mi.command == _M.MAV_CMD_DO_JUMP:
                if not (math.isfinite(p1) and p1 == int(p1) and 1 <= p1 < len(items)):
                    raise ValueError(f"{path}: item {mi.seq}: DO_JUMP target {p1} is not a mission item")
                p1 -= 1
            shifted.append(MissionItem(mi.seq - 1, mi.frame, mi.command, mi.current, mi.autocontinue, p1,
                                       mi.param2, mi.param3, mi.param4, mi.x, mi.y, mi.z))
        items = shifted
    for mi in items:
        if mi.command == _M.MAV_CMD_DO_JUMP:
            _jump_target(mi, len(items), path)
    return [_message(mi, target) for mi in items]


def read_mission_file(path, target=(1, 1)) -> list:
    """A mission from either format, told apart by content: a file whose first
    line starts with "QGC WPL" is a waypoint list, anything else a .plan."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8", errors="replace") as handle:
            first = handle.readline()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror}") from None
    if first.lstrip("\ufeff").startswith("QGC WPL"):
        return read_wpl(path, target)
    return read_plan(path, target)
