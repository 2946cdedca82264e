"""uuv-gcs: a ground station for the Falcon autopilot, on the command line.

Talks standard MAVLink to uuv-autopilot (or anything that serves the same
protocols): by default it listens on 127.0.0.1:14550, where the autopilot
sends, as QGroundControl does; --connect takes any pymavlink URL.

  uuv-gcs mission helix [--save FILE]   the paper's helix: upload it, or write FILE.plan and FILE.waypoints
  uuv-gcs mission survey --polygon "N,E N,E N,E ..." --spacing M --depth M --save FILE
                                        a lawnmower over a polygon as FILE.plan (a QGroundControl Survey)
  uuv-gcs mission upload FILE           a QGroundControl .plan (Survey items expanded) or a QGC WPL 110 file
  uuv-gcs mission download [FILE]       print the vehicle's mission, or write it
  uuv-gcs mission clear
  uuv-gcs arm | disarm | start | mode NAME
  uuv-gcs param list | get NAME | set NAME VALUE
  uuv-gcs log OUT.mcap                  record everything received until Ctrl-C
  uuv-gcs view [--port 8765]            serve the telemetry live to Foxglove (WebSocket) until Ctrl-C
  uuv-gcs fly [--mission FILE] [--start vehicle|clock]
                                        upload (or keep the current mission), arm, start, record, summarise
  uuv-gcs report LOG.mcap --out DIR     the paper's tables and figures from a flight log
  uuv-gcs goto LAT LON DEPTH [--local]  fly to a point and hold there (N E DEPTH with --local)
  uuv-gcs demo [--signed]               start uuv-sim and uuv-autopilot, fly the helix, log, report
  uuv-gcs signing keygen FILE           a MAVLink 2 signing key (then --signing-key FILE everywhere)
"""
from __future__ import annotations

import argparse
import getpass
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from uuv_core.mavlink.modes import Mode
from uuv_core.mavlink.ctrl import CTRL_LAYOUT
from uuv_core.config import ConfigError
from uuv_core.geodesy import Origin
from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.mission import MISSION_STARTS
from uuv_core.signing import Signing, generate_key, key_fingerprint, key_from_passphrase, load_key, write_key

from .processes import free_udp_port, program
from .progress import ProgressBar
from .vehicle_link import LinkError, VehicleLink, helix_mission_items

START_LABELS = {"vehicle": "from the vehicle (a leg to the first waypoint, PX4's way)",
                "clock": "on the clock (the reference on the first waypoint at t = 0, the paper's set-up)"}

RESULT_NAMES = {v: k for k, v in vars(mavlink).items() if k.startswith("MAV_RESULT_")}
MISSION_RESULT_NAMES = {v: k for k, v in vars(mavlink).items() if k.startswith("MAV_MISSION_") and
                        isinstance(v, int) and k not in ("MAV_MISSION_TYPE_MISSION",)}


#: the shortest passphrase `signing keygen --passphrase` takes
MIN_PASSPHRASE = 12

#: the flight modes `uuv-gcs mode NAME` takes (uuv_core.mavlink.modes.Mode), and
#: the other names Mode.from_name reads for them (PX4's, ArduSub's, "depth")
MODE_NAMES = ", ".join(m.label for m in Mode)
MODE_ALIASES = "stabilize, altctl, alt_hold, depth, posctl, poshold, loiter, auto, rtl, return, guided"


class Stop(Exception):
    """Ctrl-C or SIGTERM: finish cleanly."""


def _rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    from .live_view import MIN_RATE  # foxglove's import, only for the command that uses it

    if not (math.isfinite(value) and (value == 0.0 or value >= MIN_RATE)):
        raise argparse.ArgumentTypeError(f"must be 0 (every message) or a finite number >= {MIN_RATE:g}, "
                                         f"got {text}")
    return value


def _signals() -> None:
    def handler(signum, frame):
        raise Stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


# -- argument parsing ---------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    # no abbreviations: "--sign" must not be taken for --signing-key
    parser = argparse.ArgumentParser(prog="uuv-gcs", description=__doc__.split("\n\n")[0], allow_abbrev=False,
                                     epilog=__doc__.split("\n\n", 2)[2],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--connect", default="udpin:127.0.0.1:14550",
                        help="pymavlink URL of the vehicle link (default: listen on 127.0.0.1:14550)")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the vehicle (default 10)")
    parser.add_argument("--signing-key", metavar="FILE", type=Path,
                        help="sign what is sent and refuse unsigned or badly signed telemetry, with the key in FILE "
                        "(the vehicle's: see 'signing keygen'); default: unsigned")
    parser.add_argument("--signing-timestamp", metavar="FILE", type=Path,
                        help="where the signing timestamp is kept across runs (default: FILE.gcs.timestamp next to "
                        "the key)")
    sub = parser.add_subparsers(dest="command", required=True)

    signing = sub.add_parser("signing", help="MAVLink 2 signing keys")
    ssub = signing.add_subparsers(dest="signing_command", required=True)
    keygen = ssub.add_parser("keygen", help="write a new random key (or MAVProxy's key for a passphrase) to FILE, "
                             "mode 0600; give the same FILE to uuv-sim, uuv-autopilot and uuv-gcs --signing-key")
    keygen.add_argument("file", type=Path)
    keygen.add_argument("--passphrase", action="store_true",
                        help="derive the key from a passphrase read from the terminal (or stdin), as MAVProxy's "
                        "'signing key PASSPHRASE' does (SHA-256), so MAVProxy can join the signed links; at least "
                        f"{MIN_PASSPHRASE} characters (a passphrase is only as strong as it is long: a captured "
                        "frame lets anyone try guesses offline)")
    ssub.add_parser("fingerprint", help="print the fingerprint of --signing-key (to compare keys without showing them)")

    mission = sub.add_parser("mission", help="missions: helix, survey, upload, download, clear")
    msub = mission.add_subparsers(dest="mission_command", required=True)
    helix = msub.add_parser("helix", help="the paper's helix (x = R sin wt, y = R - R cos wt, z = c t)")
    _helix_options(helix)
    helix.add_argument("--save", metavar="FILE", help="write FILE.plan and FILE.waypoints instead of uploading")
    survey = msub.add_parser(
        "survey", help="write a lawnmower over a polygon as a QGroundControl Survey (.plan)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Write FILE.plan: one QGroundControl Survey complex item (polygon, heading, spacing) with the "
        "waypoints QGroundControl generates for it by its own rules, so QGroundControl opens it as a Survey to "
        "re-edit and uploads the same waypoints; 'mission upload FILE.plan' flies them.",
        epilog="example: uuv-gcs mission survey --polygon \"0,0 0,40 30,40 30,0\" --spacing 5 --depth 3 "
        "--heading 0 --save box\n(a vertex list that starts with a minus sign needs --polygon=\"-10,0 ...\")")
    survey.add_argument("--polygon", required=True, metavar="\"N,E N,E N,E ...\"", type=_polygon,
                        help="the survey area: 3 or more vertices, each north,east in metres from the configured "
                        "origin (configs/site.toml), separated by spaces or semicolons")
    survey.add_argument("--spacing", required=True, type=float, metavar="M", help="distance between transects (m)")
    survey.add_argument("--depth", required=True, type=float, metavar="M",
                        help="depth of the survey (m below the surface; the plan's altitude is minus it)")
    survey.add_argument("--heading", type=float, default=0.0, metavar="DEG",
                        help="direction of the transects, degrees clockwise from north (default 0: north-south)")
    survey.add_argument("--speed", type=float, metavar="M/S",
                        help="a DO_CHANGE_SPEED before the survey (default: the vehicle's cruise speed)")
    survey.add_argument("--save", required=True, metavar="FILE", help="write FILE.plan")
    survey.add_argument("--waypoints", action="store_true", help="also write FILE.waypoints (QGC WPL 110)")
    up = msub.add_parser("upload", help="upload a QGroundControl .plan (Survey items expanded) or QGC WPL 110 file")
    up.add_argument("file", type=Path)
    down = msub.add_parser("download", help="download the vehicle's mission (print it, or write FILE)")
    down.add_argument("file", type=Path, nargs="?")
    msub.add_parser("clear", help="clear the vehicle's mission")

    sub.add_parser("arm", help="arm the thrusters (refused until the estimator has converged)")
    sub.add_parser("disarm", help="disarm (thrust zero)")
    sub.add_parser("start", help="start the mission (MAV_CMD_MISSION_START)")
    goto = sub.add_parser("goto", help="fly to a point and hold there (MAV_CMD_DO_REPOSITION, QGC's Go to location)")
    goto.add_argument("lat", type=float, metavar="LAT|N", help="latitude (deg), or metres north with --local")
    goto.add_argument("lon", type=float, metavar="LON|E", help="longitude (deg), or metres east with --local")
    goto.add_argument("depth", type=float, metavar="DEPTH", help="depth below the surface (m, >= 0)")
    goto.add_argument("--local", action="store_true", help="LAT LON are north and east (m) from the site's origin")
    goto.add_argument("--yaw", type=float, metavar="DEG", help="heading to hold there (default: keep)")
    goto.add_argument("--speed", type=float, metavar="M/S", help="speed on the way (default: the vehicle's MIS_SPEED)")
    mode = sub.add_parser("mode", help="set the flight mode",
                          description="Set the flight mode (MAV_CMD_DO_SET_MODE with PX4's numbers). Offboard is "
                                      "taken only while SET_POSITION_TARGET_* setpoints arrive at more than 2 Hz; "
                                      "a refusal is printed with the vehicle's reason.")
    mode.add_argument("name", help=f"{MODE_NAMES}; also (PX4's, ArduSub's and other names) {MODE_ALIASES}")

    param = sub.add_parser("param", help="parameters: list, get, set")
    psub = param.add_subparsers(dest="param_command", required=True)
    psub.add_parser("list", help="download and print every parameter")
    get = psub.add_parser("get", help="read one parameter")
    get.add_argument("name")
    pset = psub.add_parser("set", help="set one parameter (the vehicle answers with the value it kept)")
    pset.add_argument("name")
    pset.add_argument("value", type=float)

    log = sub.add_parser("log", help="record everything received to MCAP until interrupted")
    log.add_argument("out", type=Path)
    log.add_argument("--duration", type=float, help="stop after this many seconds")

    view = sub.add_parser("view", help="serve the telemetry live to Foxglove over its WebSocket protocol "
                          "(the log's channels and 3-D scene) until interrupted")
    view.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    view.add_argument("--port", type=int, default=8765, help="TCP port (default 8765, Foxglove's usual; 0: any free)")
    view.add_argument("--duration", type=float, help="stop after this many seconds")
    view.add_argument("--max-rate", type=_rate, default=50.0, metavar="HZ",
                      help="at most HZ messages a second of wall time on each channel (default 50: lockstep runs "
                      "many times faster than real time, a person needs 10-50 Hz; the log keeps everything; "
                      "0: every message)")

    fly = sub.add_parser("fly", help="upload, arm, start, record to MCAP until the mission ends, summarise")
    fly.add_argument("--mission", type=Path, help="a .plan or WPL file (default: the vehicle's current mission)")
    fly.add_argument("--helix", action="store_true", help="fly the paper's helix")
    fly.add_argument("--start", choices=MISSION_STARTS,
                     help="where the mission starts (sets MIS_START): 'vehicle', a leg from where the vehicle is to "
                          "the first waypoint (PX4's way), or 'clock', the reference on the first waypoint at t = 0 "
                          "wherever the vehicle is (the paper's set-up; the default with --helix)")
    fly.add_argument("--log", type=Path, default=Path("flight.mcap"), help="MCAP output (default flight.mcap)")
    fly.add_argument("--report", type=Path, help="also write the report to this folder")
    fly.add_argument("--scenario", default="noise", choices=("constrained", "noise"),
                     help="which of the paper's tables the report fills (default noise)")
    fly.add_argument("--mission-timeout", type=float, default=900.0, help="wall seconds to wait for the end")

    report = sub.add_parser("report", help="the paper's tables and figures from a flight log")
    report.add_argument("log", type=Path)
    report.add_argument("--out", type=Path, default=Path("report"))
    report.add_argument("--scenario", default="noise", choices=("constrained", "noise"))
    report.add_argument("--controller", default="fbstt", choices=("fbstt", "bstt", "mpc"))

    demo = sub.add_parser("demo", help="start uuv-sim and uuv-autopilot, fly the paper's helix, log and report")
    demo.add_argument("--out", type=Path, default=Path("demo_out"), help="folder for demo.mcap and the report")
    demo.add_argument("--no-noise", action="store_true", help="exact sensors (the paper's noise-free case)")
    demo.add_argument("--controller", default="fbstt", choices=("fbstt", "bstt", "mpc"))
    demo.add_argument("--sim-port", type=int, default=0, help="simulator port (default: a free one)")
    demo.add_argument("--gcs-port", type=int, default=0, help="ground-station port (default: a free one)")
    demo.add_argument("--signed", action="store_true", help="MAVLink 2 signing on every link, with --signing-key or "
                      "a key made in OUT/signing.key")
    return parser


def _helix_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--radius", type=float, default=10.0, help="m (paper: 10)")
    p.add_argument("--omega", type=float, default=0.1, help="rad/s (paper: 0.1)")
    p.add_argument("--climb-rate", type=float, default=0.5, help="m/s of depth (paper: 0.5)")
    p.add_argument("--duration", type=float, default=100.0, help="s (paper: 100)")
    p.add_argument("--spacing", type=float, default=1.0, help="s of helix between waypoints (default 1)")
    p.add_argument("--start", type=float, nargs=4, default=(0.0, 0.0, 0.0, 0.0), metavar=("X", "Y", "Z", "PSI"),
                   help="start point in local NED and heading (default the origin, 0)")


def _polygon(text: str) -> list[tuple[float, float]]:
    """--polygon "N,E N,E ...": (north, east) metres."""
    vertices = []
    for part in text.replace(";", " ").split():
        try:
            north, east = (float(v) for v in part.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"vertex {part!r} is not north,east in metres") from None
        if not (math.isfinite(north) and math.isfinite(east)):
            raise argparse.ArgumentTypeError(f"vertex {part!r} is not finite")
        vertices.append((north, east))
    if len(vertices) < 3:
        raise argparse.ArgumentTypeError(f"a polygon needs 3 or more vertices, got {len(vertices)}")
    return vertices


def cmd_survey(args, origin: Origin) -> int:
    """mission survey: FILE.plan (and FILE.waypoints) of a lawnmower."""
    from .mission_files import write_survey_plan, write_wpl
    from .survey import SurveySpec

    for name in ("spacing", "depth", "heading"):
        if not math.isfinite(getattr(args, name)):
            raise SystemExit(f"uuv-gcs: --{name} must be finite")
    if args.spacing <= 0:
        raise SystemExit(f"uuv-gcs: --spacing must be > 0 m, got {args.spacing:g}")
    if args.depth < 0:
        raise SystemExit(f"uuv-gcs: --depth is metres below the surface, >= 0, got {args.depth:g}")
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise SystemExit(f"uuv-gcs: --speed must be > 0 m/s, got {args.speed:g}")
    polygon = []
    for north, east in args.polygon:
        lat, lon, _ = origin.to_global(north, east, 0.0)
        polygon.append((lat, lon))
    spec = SurveySpec(polygon=tuple(polygon), angle=args.heading % 360.0, spacing=args.spacing,
                      altitude=-args.depth if args.depth else 0.0, distance_mode=1)
    base = Path(args.save)
    base = base.with_suffix("") if base.suffix in (".plan", ".waypoints", ".txt") else base
    items = write_survey_plan(base.with_suffix(".plan"), spec, origin, speed=args.speed)
    written = [str(base.with_suffix(".plan"))]
    if args.waypoints:
        write_wpl(base.with_suffix(".waypoints"), items)
        written.append(str(base.with_suffix(".waypoints")))
    legs = sum(1 for it in items if it.command == mavlink.MAV_CMD_NAV_WAYPOINT) // 2
    print(f"wrote {' and '.join(written)} ({len(items)} items, {legs} transects)")
    return 0


def _helix_items(args, origin: Origin):
    for name in ("radius", "omega", "duration", "spacing"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise SystemExit(f"uuv-gcs: --{name.replace('_', '-')} must be a positive number, got {value}")
    if not all(math.isfinite(v) for v in (*args.start, args.climb_rate)):
        raise SystemExit("uuv-gcs: --start and --climb-rate must be finite")
    return helix_mission_items(origin, args.radius, args.omega, args.climb_rate, args.duration, args.spacing,
                               tuple(args.start))


# -- commands -----------------------------------------------------------------
def open_link(args, on_message=None, url: str | None = None) -> VehicleLink:
    """The vehicle link of the command line (signed with --signing-key)."""
    return VehicleLink(url or args.connect, on_message=on_message, signing=_signing(args))


def _signing(args) -> Signing | None:
    if args.signing_key is None:
        return None
    # a link id of its own per process: two uuv-gcs at once are two streams
    return Signing.from_key_file(args.signing_key, "gcs", args.signing_timestamp, links=("vehicle",),
                                 first_link_id=os.getpid() % 256)


def connect(args, on_message=None) -> VehicleLink:
    link = open_link(args, on_message)
    link.wait_heartbeat(args.timeout)
    return link


def cmd_signing(args) -> int:
    if args.signing_command == "keygen":
        if args.passphrase:
            # never on the command line, where other users see it (/proc) and the shell keeps it
            text = getpass.getpass("passphrase: ") if sys.stdin.isatty() else sys.stdin.readline().rstrip("\n")
            if len(text) < MIN_PASSPHRASE:
                print(f"uuv-gcs: the passphrase needs at least {MIN_PASSPHRASE} characters", file=sys.stderr)
                return 2
            key = key_from_passphrase(text)
        else:
            key = generate_key()
        try:
            write_key(args.file, key)
        except FileExistsError:
            print(f"uuv-gcs: {args.file} exists; a key is never overwritten", file=sys.stderr)
            return 1
        print(f"wrote {args.file} (mode 0600), key fingerprint {key_fingerprint(key)}")
        return 0
    if args.signing_key is None:
        print("uuv-gcs: signing fingerprint needs --signing-key FILE", file=sys.stderr)
        return 2
    print(key_fingerprint(load_key(args.signing_key)))
    return 0


def _result(code: int, names=RESULT_NAMES) -> str:
    return names.get(code, str(code))


def cmd_mission(args, origin: Origin) -> int:
    from .mission_files import read_mission_file, write_plan, write_wpl

    if args.mission_command == "survey":
        return cmd_survey(args, origin)
    if args.mission_command == "helix" and args.save:
        items = _helix_items(args, origin)
        base = Path(args.save)
        base = base.with_suffix("") if base.suffix in (".plan", ".waypoints", ".txt") else base
        write_plan(base.with_suffix(".plan"), items, origin)
        write_wpl(base.with_suffix(".waypoints"), items)
        print(f"wrote {base.with_suffix('.plan')} and {base.with_suffix('.waypoints')} ({len(items)} items)")
        return 0
    with connect(args) as link:
        if args.mission_command == "helix":
            items = _helix_items(args, origin)
        elif args.mission_command == "upload":
            items = read_mission_file(args.file)
        elif args.mission_command == "download":
            items = link.download_mission()
            if args.file:
                if args.file.suffix == ".plan":
                    write_plan(args.file, items, origin)
                else:
                    write_wpl(args.file, items)
                print(f"wrote {args.file} ({len(items)} items)")
            else:
                for it in items:
                    print(f"{it.seq:4d} cmd {it.command:4d} frame {it.frame:2d} "
                          f"lat {it.x * 1e-7:.7f} lon {it.y * 1e-7:.7f} alt {it.z:.3f} "
                          f"p1 {it.param1:g} p2 {it.param2:g}")
            return 0
        else:  # clear
            result = link.clear_mission()
            print(f"mission clear: {_result(result, MISSION_RESULT_NAMES)}")
            return 0 if result == 0 else 1
        result = link.upload_mission(items)
        print(f"mission upload ({len(items)} items): {_result(result, MISSION_RESULT_NAMES)}")
        return 0 if result == 0 else 1


def cmd_simple(args) -> int:
    with connect(args) as link:
        if args.command == "arm":
            result = link.arm(True)
        elif args.command == "disarm":
            result = link.arm(False)
        elif args.command == "start":
            result = link.start_mission()
        else:
            mode = Mode.from_name(args.name)
            if mode is None:
                print(f"uuv-gcs: unknown mode {args.name!r}; choose {MODE_NAMES} (or {MODE_ALIASES})",
                      file=sys.stderr)
                return 2
            link.drain_type("STATUSTEXT")  # the reason printed for a refusal is one said after the request
            result = link.set_mode(mode)
        return _answered(link, args.command, result)


def _answered(link: VehicleLink, what: str, result: int) -> int:
    """Print a command's MAV_RESULT and, on a refusal, the vehicle's reason; the exit status."""
    print(f"{what}: {_result(result)}")
    if result != 0:
        text = link.wait_type("STATUSTEXT", 0.5)
        if text is not None:
            print(f"  vehicle says: {decode_text(text.text)}")
    return 0 if result == 0 else 1


def cmd_goto(args, origin: Origin) -> int:
    if not (math.isfinite(args.depth) and args.depth >= 0.0):
        print(f"uuv-gcs: goto: depth must be 0 m or more, got {args.depth}", file=sys.stderr)
        return 2
    if args.local:
        lat_e7, lon_e7, _ = origin.to_global_int(args.lat, args.lon, 0.0)
    else:
        if not (-90.0 <= args.lat <= 90.0 and -180.0 <= args.lon <= 180.0):
            print(f"uuv-gcs: goto: latitude/longitude out of range: {args.lat}, {args.lon}", file=sys.stderr)
            return 2
        lat_e7, lon_e7 = round(args.lat * 1e7), round(args.lon * 1e7)
    yaw = math.nan if args.yaw is None else math.radians(args.yaw)
    with connect(args) as link:
        result = link.goto(lat_e7, lon_e7, args.depth, yaw, -1.0 if args.speed is None else args.speed)
        return _answered(link, "goto", result)


def cmd_param(args) -> int:
    with connect(args) as link:
        if args.param_command == "list":
            params = link.param_list()
            for name in sorted(params):
                print(f"{name:<16} {params[name].value:g}")
            print(f"{len(params)} parameters")
            return 0
        if args.param_command == "get":
            p = link.param_get(args.name)
            print(f"{p.name} = {p.value:g}")
            return 0
        p = link.param_set(args.name, args.value)
        ok = math.isclose(p.value, args.value, rel_tol=1e-6, abs_tol=1e-9)
        print(f"{p.name} = {p.value:g}" + ("" if ok else f"  (refused: {args.value:g} not accepted)"))
        return 0 if ok else 1


class Recorder:
    """Every received message to MCAP, from the link's receive thread."""

    def __init__(self, path: Path, origin: Origin):
        from .foxglove_scene import SceneBuilder
        from .mcap_log import McapLogger

        path.parent.mkdir(parents=True, exist_ok=True)
        self.logger = McapLogger(path, origin=origin, scene=SceneBuilder(origin))
        self.count = 0
        self.mission_time = float("nan")
        self.texts: list[str] = []
        #: MISSION_CURRENT: (seq, total, mission_state), and every mission_state seen in order
        self.mission_current: tuple[int, int, int] | None = None
        self.mission_states: list[int] = []

    def __call__(self, msg) -> None:
        self.logger.write(msg, time.time_ns())
        self.count += 1
        kind = msg.get_type()
        if kind == "DEBUG_FLOAT_ARRAY" and decode_text(msg.name) == "CTRL":
            self.mission_time = msg.data[CTRL_LAYOUT["mission_time"].start]
        elif kind == "STATUSTEXT":
            self.texts.append(decode_text(msg.text))
        elif kind == "MISSION_CURRENT":
            self.mission_current = (msg.seq, msg.total, msg.mission_state)
            if not self.mission_states or self.mission_states[-1] != msg.mission_state:
                self.mission_states.append(msg.mission_state)

    def close(self) -> None:
        self.logger.close()


def cmd_log(args, origin: Origin) -> int:
    recorder = Recorder(args.out, origin)
    link = open_link(args, recorder)
    start = time.monotonic()
    try:
        print(f"logging to {args.out} (Ctrl-C to stop)", file=sys.stderr)
        while args.duration is None or time.monotonic() - start < args.duration:
            time.sleep(0.2)
    except Stop:
        pass
    finally:
        link.close()
        recorder.close()
    print(f"wrote {args.out}: {recorder.count} messages")
    return 0


def cmd_view(args, origin: Origin) -> int:
    from .live_view import run_view

    return run_view(lambda view: open_link(args, view), origin, args.host, args.port, args.duration, Stop,
                    max_rate=args.max_rate)


def fly(link: VehicleLink, recorder: Recorder, items, timeout: float, quiet: bool = False) -> dict:
    """Upload (if items), arm, start, wait for the end with a progress bar."""
    if items is not None:
        result = link.upload_mission(items)
        if result != 0:
            raise LinkError(f"mission refused: {_result(result, MISSION_RESULT_NAMES)}")
    deadline = time.monotonic() + 30.0
    while (result := link.arm(True)) != 0:
        if time.monotonic() > deadline:
            raise LinkError(f"arming refused: {_result(result)} ({'; '.join(recorder.texts[-2:])})")
        time.sleep(0.3)
    since = len(recorder.mission_states)
    result = link.set_mode(Mode.MISSION)
    if result != 0:
        raise LinkError(f"mission mode refused: {_result(result)}")
    total = len(items) if items is not None else len(link.download_mission())
    bar = ProgressBar(total, "mission", enabled=not quiet, unit="items")
    end = time.monotonic() + timeout
    active, complete = mavlink.MISSION_STATE_ACTIVE, mavlink.MISSION_STATE_COMPLETE
    while time.monotonic() < end:
        states = recorder.mission_states[since:]
        # MISSION_CURRENT.mission_state: ACTIVE once flown, COMPLETE at its end
        if active in states and complete in states[states.index(active):]:
            break
        if recorder.mission_current is not None:
            bar.update(recorder.mission_current[0])
        time.sleep(0.05)
    else:
        raise LinkError("the mission did not complete in time")
    bar.close()
    link.arm(False)
    return {"messages": recorder.count}


def _print_summary(summary: dict) -> None:
    fe = summary["final_error"]
    print(f"mission {summary['duration_s']:.1f} s, {summary['steps']} control steps")
    print(f"  final error (truth): x {fe['x']:+.4f} m  y {fe['y']:+.4f} m  z {fe['z']:+.4f} m  psi {fe['psi']:+.4f} rad")
    print(f"  RMS 3-D error over the last 50 s, against the mission at mission time: "
          f"{summary['rms_error_last_50s']:.4f} m")
    if "path_lag_final_s" in summary:
        print(f"  against the path the controller tracked: {summary['rms_on_path_last_50s']:.4f} m, "
              f"that path {summary['path_lag_final_s']:.2f} s late at the end")
    print(f"  peak demanded |T_bar|: {summary['peak_abs_thrust_demand']:.4f}  "
          f"saturated steps: {100 * summary['saturated_fraction']:.1f} %")


def cmd_fly(args, origin: Origin) -> int:
    from .flight_report import report_from_log
    from .mission_files import read_mission_file

    items = read_mission_file(args.mission) if args.mission else (helix_mission_items(origin) if args.helix else None)
    start = args.start or ("clock" if args.helix and not args.mission else None)
    recorder = Recorder(args.log, origin)
    link = open_link(args, recorder)
    try:
        link.wait_heartbeat(args.timeout)
        if start is not None:
            link.param_set("MIS_START", MISSION_STARTS.index(start))
        else:
            start = MISSION_STARTS[int(link.param_get("MIS_START").value)]
        print(f"mission start: {START_LABELS[start]} (MIS_START {MISSION_STARTS.index(start)})", file=sys.stderr)
        fly(link, recorder, items, args.mission_timeout)
    except Stop:
        print("interrupted: disarming", file=sys.stderr)
        link.arm(False)
        return 130
    finally:
        link.close()
        recorder.close()
    out = args.report or args.log.with_name(f"{args.log.stem}_report")
    summary = report_from_log(args.log, out, origin, scenario=args.scenario)
    _print_summary(summary)
    print(f"wrote {args.log} ({recorder.count} messages)")
    return 0


def cmd_report(args, origin: Origin) -> int:
    from .flight_report import report_from_log

    summary = report_from_log(args.log, args.out, origin, controller=args.controller, scenario=args.scenario)
    _print_summary(summary)
    print(f"wrote {args.out}/summary.json, tables.md and fig_tracking.png")
    return 0


def cmd_demo(args, origin: Origin) -> int:
    from .flight_report import report_from_log

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    sim_port = args.sim_port or free_udp_port()
    gcs_port = args.gcs_port or free_udp_port()
    log_path = out / "demo.mcap"
    procs = []
    sim_args = program("uuv-sim", "sim_vehicle") + ["--port", str(sim_port), "--quiet"]
    if args.no_noise:
        sim_args.append("--no-noise")
    # the paper's set-up: the helix on the clock from t = 0, the vehicle 10 m off its start
    ap_args = program("uuv-autopilot", "autopilot") + ["--sim", f"127.0.0.1:{sim_port}",
                                                        "--gcs", f"127.0.0.1:{gcs_port}",
                                                        "--controller", args.controller, "--set", "mission.start=clock"]
    # the demo's autopilot starts from the config file each time: its stored
    # state in a temporary folder, removed at the end (docs/storage.md)
    state_dir = tempfile.mkdtemp(prefix="uuv-demo-state-")
    ap_args += ["--state-dir", state_dir]
    if args.signed:
        # all three links signed with one key, made here once and kept
        if args.signing_key is None:
            args.signing_key = out / "signing.key"
            if not args.signing_key.exists():
                write_key(args.signing_key, generate_key())
        sim_args += ["--signing-key", str(args.signing_key)]
        ap_args += ["--signing-key", str(args.signing_key)]
    recorder = Recorder(log_path, origin)
    link = None
    try:
        with open(out / "sim.log", "w") as sim_log, open(out / "autopilot.log", "w") as ap_log:
            procs.append(subprocess.Popen(sim_args, stdout=sim_log, stderr=subprocess.STDOUT))
            procs.append(subprocess.Popen(ap_args, stdout=ap_log, stderr=subprocess.STDOUT))
            print(f"uuv-sim on 127.0.0.1:{sim_port}, uuv-autopilot ({args.controller}) -> ground station "
                  f"127.0.0.1:{gcs_port}; mission start: {START_LABELS['clock']}", file=sys.stderr)
            link = open_link(args, recorder, url=f"udpin:127.0.0.1:{gcs_port}")
            link.wait_heartbeat(30.0)
            fly(link, recorder, helix_mission_items(origin), timeout=900.0)
    except Stop:
        print("interrupted: stopping the simulator and the autopilot", file=sys.stderr)
        return 130
    finally:
        if link is not None:
            link.close()
        recorder.close()
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in procs:
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
        shutil.rmtree(state_dir, ignore_errors=True)
    summary = report_from_log(log_path, out, origin, controller=args.controller,
                              scenario="constrained" if args.no_noise else "noise")
    _print_summary(summary)
    print(f"wrote {log_path} ({recorder.count} messages) and the report in {out}/")
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _signals()
    try:
        if args.command == "signing":
            return cmd_signing(args)
        origin = Origin.load()
        if args.command == "mission":
            return cmd_mission(args, origin)
        if args.command in ("arm", "disarm", "start", "mode"):
            return cmd_simple(args)
        if args.command == "param":
            return cmd_param(args)
        if args.command == "goto":
            return cmd_goto(args, origin)
        if args.command == "log":
            return cmd_log(args, origin)
        if args.command == "view":
            return cmd_view(args, origin)
        if args.command == "fly":
            return cmd_fly(args, origin)
        if args.command == "report":
            return cmd_report(args, origin)
        return cmd_demo(args, origin)
    except (LinkError, ConfigError, ValueError, OSError) as exc:
        print(f"uuv-gcs: {exc}", file=sys.stderr)
        return 1
    except Stop:
        return 130


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.exit(main())
