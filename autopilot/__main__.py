"""uuv-autopilot: the Falcon's autopilot as a MAVLink program.

Receives the simulator's sensors (HIL_SENSOR, VISION_POSITION_ESTIMATE,
ODOMETRY; see docs/hil_protocol.md), filters them with the EKF, tracks the
current mission with the selected controller (FBSTT by default; BSTT and MPC
as baselines: parameter CTL_TYPE), allocates thrust and answers each step with
HIL_ACTUATOR_CONTROLS.  Serves ground stations (QGroundControl, MAVProxy,
MAVSDK, uuv-gcs) with standard MAVLink: HEARTBEAT (MAV_TYPE_SUBMARINE,
PX4 autopilot, PX4 custom modes), parameters, missions,
commands with COMMAND_ACK, TIMESYNC and telemetry.

Modes (PX4's, docs/modes.md): manual (MANUAL_CONTROL to the thrusters),
stabilized, altitude and position (the sticks through the controller),
hold (AUTO/LOITER: hold the pose), mission (AUTO/MISSION: fly the uploaded
mission), surface (AUTO/RTL: rise vertically) and offboard
(SET_POSITION_TARGET_* setpoints).  Arming is refused until the sensors
flow and the EKF has converged.
"""
from __future__ import annotations

import os

# The estimator's and controllers' matrices are 8x8 at most: BLAS threads only
# add latency, and they contend with the simulator for the machine's cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402

from uuv_core.config import ConfigError, Section
from uuv_core.geodesy import Origin
from uuv_core.mavlink.link import parse_address
from uuv_core.signing import Signing, SigningSettings

from .app import Autopilot
from .configuration import CONTROLLERS, AutopilotConfig
from .storage import OFF, StateStore, StorageError, default_state_dir


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="uuv-autopilot", description=__doc__.split("\n\n", 1)[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="autopilot.toml", help="autopilot configuration (default: configs/autopilot.toml)")
    parser.add_argument("--sim", help="simulator HOST:PORT (default from the config: 127.0.0.1:4560)")
    parser.add_argument("--gcs", action="append", help="ground station HOST:PORT to send to; repeatable "
                        "(default: 127.0.0.1:14550 and 127.0.0.1:14540)")
    parser.add_argument("--listen", action="append", default=[],
                        help="also bind HOST:PORT and answer whoever talks to it; repeatable")
    parser.add_argument("--controller", choices=CONTROLLERS, help="override the configured controller")
    parser.add_argument("--realtime", action="store_true", help="tell the simulator we are not in lockstep (flag only)")
    parser.add_argument("--duration", type=float, help="exit after this many wall seconds")
    parser.add_argument("--signing-key", metavar="FILE",
                        help="sign and check MAVLink 2 on the links named by [signing] links (ground stations "
                        "and simulator) with the key in FILE (64 hex digits, mode 0600; uuv-gcs signing keygen FILE); "
                        "unsigned or badly signed commands, parameter writes and mission changes are then "
                        "refused and counted.  Default: [signing] key_file, empty = off")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a key of the config file (a TOML value: --set control.dt=0.02), "
                        "validated like the file; repeatable.  Wins over a stored parameter value")
    parser.add_argument("--state-dir", metavar="DIR",
                        help="keep the parameters changed from their defaults and the mission in DIR, written "
                        "before each change is acknowledged, read at start (over the config file, under --set; "
                        "docs/storage.md).  Default: $XDG_STATE_HOME/uuv-autopilot/sys<system id> "
                        "(~/.local/state/...); 'none': nothing is kept")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        section = Section.load(args.config).with_overrides(args.set)
        if args.controller:
            data = section.to_dict()
            data["control"] = dict(data["control"], controller=args.controller)
            section = Section(data, section.source, "", section.path)
        config = AutopilotConfig.from_section(section)
        link = section.section("mavlink")
        base = section.path.parent if section.path else None
        origin = Origin.from_config(Section.load(link.string("origin"), base).section("origin"))
        sim = parse_address(args.sim or link.string("sim"))
        gcs = [parse_address(a) for a in (args.gcs or link.strings("gcs"))]
        listen = [parse_address(a) for a in args.listen]
        system_id = link.integer("system_id", ge=1, le=255)
        store = state_store(args.state_dir, system_id)
        signing = None
        if section.has("signing") or args.signing_key:
            settings = SigningSettings.from_config(section.section("signing"), ("gcs", "sim"))
            signing = Signing.from_settings(settings.with_key(args.signing_key), "autopilot", base)
        autopilot = Autopilot(config, origin, sim, gcs, listen, system_id=system_id,
                              component_id=link.integer("component_id", ge=1, le=255), lockstep=not args.realtime,
                              spin_wait=link.number("spin_wait", ge=0.0, le=0.02), signing=signing,
                              gcs_batch_wait=link.number("gcs_batch_wait", ge=0.0, le=0.1), store=store,
                              pinned=pinned_keys(args))
    except StorageError as exc:
        print(f"uuv-autopilot: {exc}\nuuv-autopilot: refusing to start on a damaged state; move the file "
              "away (the autopilot then starts from the config file) or run with --state-dir none",
              file=sys.stderr)
        return 2
    except (ConfigError, ValueError) as exc:
        print(f"uuv-autopilot: {exc}", file=sys.stderr)
        return 2

    def stop(signum, frame):
        autopilot.running = False

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    print(f"[autopilot] {config.controller} on sim {sim[0]}:{sim[1]}, ground stations "
          + ", ".join(f"{h}:{p}" for h, p in gcs), flush=True)
    print(f"[autopilot] state kept in {store.directory}" if store is not None else
          "[autopilot] state not kept (--state-dir none)", flush=True)
    autopilot.send(autopilot.core.output())  # the start-up notes: stored values over the file's
    if signing is not None:
        print(f"[autopilot] MAVLink 2 signing on {', '.join(signing.signed_links)} links, key {signing.fingerprint}, "
              f"timestamps kept in {signing.store.path}", flush=True)
        if not signing.signs("gcs"):
            print("[autopilot] WARNING: ground-station links NOT signed ([signing] links)", flush=True)
    autopilot.run(args.duration)
    if signing is not None:
        signing.close()
    counters = autopilot.stopped_counters()
    if signing is not None:
        counters["signing_refused"] = signing.totals()
    print(f"[autopilot] stopped: {counters}", flush=True)
    return 0


def state_store(state_dir: str | None, system_id: int) -> StateStore | None:
    """--state-dir: a folder, 'none' (off), or the per-user default."""
    if state_dir is not None and state_dir.strip().lower() == OFF:
        return None
    return StateStore(state_dir if state_dir else default_state_dir(system_id), system_id)


def pinned_keys(args) -> frozenset[str]:
    """The config keys given on the command line (--set, --controller): stored values do not override them."""
    keys = {item.split("=", 1)[0].strip() for item in args.set}
    if args.controller:
        keys.add("control.controller")
    return frozenset(keys)


if __name__ == "__main__":
    sys.exit(main())
