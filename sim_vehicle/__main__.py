"""``uuv-sim``: the Falcon vehicle simulator on the HIL link (``python -m sim_vehicle``)."""
from __future__ import annotations

import argparse
import math
import signal
import sys

import numpy as np

from uuv_core.config import ConfigError

DESCRIPTION = """\
The Falcon UUV simulator: true 4-DOF physics, thruster saturation and noisy
underwater sensors, served over MAVLink 2 / UDP to an autopilot
(uuv-autopilot, or anything speaking PX4's simulator protocol).

Protocol (docs/hil_protocol.md).  The simulator binds HOST:PORT and answers
whoever talks to it; it does not step before the first packet from an
autopilot.  Each step (dt of simulation time, 20 ms by default) it sends one
datagram: the step's sensors, stamped with its time_usec --
VISION_POSITION_ESTIMATE (acoustic x, y fix, when due), ODOMETRY (DVL body
velocity, when due) and, last of them, HIL_SENSOR (accelerometer, gyro,
compass as magnetometer, depth as abs_pressure) -- then the step before's
ground truth, for logging only: WIND_COV (the true ocean current, when there
is one) and HIL_STATE_QUATERNION.  The autopilot answers with
HIL_ACTUATOR_CONTROLS echoing time_usec (controls[0..4] = T_bar_1..5 in
[-1, 1], armed flag in mode; disarmed = zero thrust); ArduSub-style PWM
(SERVO_OUTPUT_RAW, RC_CHANNELS_OVERRIDE: 1100-1900 us, 1500 neutral) is
accepted too.

Lockstep (default): the simulator steps only when the reply for the current
step arrives, so it runs as fast as the autopilot and deterministically; it
resends a step after resend_timeout and, after autopilot_timeout without a
reply, says so, holds zero thrust and freewheels in real time until the
autopilot answers again, marking each step so reached (HIL_SENSOR
fields_updated bit 31, HIL_SENSOR_UPDATED_RESET).  --realtime steps on the
wall clock instead (--speed X times real time) with the latest command.
--max-speed X keeps lockstep but paces it (PX4's speed factor): a step is
taken no sooner than its simulation time / X of wall time, so the flight is
the same and a ground station watching it sees at most X times the
real-time message rates.
"""

EPILOG = """\
Defaults come from configs/sim.toml ([hil], [initial], [sensors], [current],
[true_vehicle]).
Examples:
  uuv-sim                         lockstep on 127.0.0.1:4560, the paper's noise
  uuv-sim --no-noise --duration 100
  uuv-sim --realtime --speed 2 --initial-pose 0 -10 0 0
  uuv-sim --max-speed 1           lockstep, paced to real time (for a person watching)
  uuv-sim --current 0.2 90        a 0.2 m/s current flowing east
  uuv-sim --set true_vehicle.thruster_efficiency=[0.8,1,1,1,1]
"""


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 < value < 65536:
        raise argparse.ArgumentTypeError(f"port must be 1-65535, got {value}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"seed must be >= 0, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uuv-sim", description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="sim.toml",
                        help="simulator config file, as given or in configs/ (default: sim.toml)")
    parser.add_argument("--host", default=None,
                        help="address to bind (default: [hil] host, 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=_port, default=None,
                        help="UDP port to bind (default: [hil] port, 4560)")
    parser.add_argument("--realtime", action="store_true",
                        help="step on the wall clock with the latest command instead of lockstep")
    parser.add_argument("--speed", type=_positive, default=None, metavar="X",
                        help="real-time speed factor (implies --realtime; default 1)")
    parser.add_argument("--max-speed", type=_positive, default=None, metavar="X",
                        help="lockstep paced to at most X times real time (default: as fast as the autopilot; "
                        "below 0.04 a 20 ms step waits longer than the autopilot's 0.5 s sensor timeout)")
    parser.add_argument("--no-noise", action="store_true",
                        help="exact sensors (the paper's noise-free case); default: the noise of sensors.toml")
    parser.add_argument("--seed", type=_seed, default=None,
                        help="seed of the sensor noise (default: [sensors] seed)")
    parser.add_argument("--initial-pose", type=_finite, nargs=4, metavar=("X", "Y", "Z", "PSI"),
                        default=None,
                        help="initial pose: NED m, depth z >= 0, heading rad (default: [initial] pose)")
    parser.add_argument("--duration", type=_positive, default=None, metavar="S",
                        help="stop after S seconds of simulation time (default: run until stopped)")
    parser.add_argument("--signing-key", metavar="FILE", default=None,
                        help="sign and verify MAVLink 2 on the link with the key in FILE (64 hex digits, mode "
                        "0600; the autopilot's key); unsigned or badly signed actuator commands are then refused "
                        "and counted (default: [signing] key_file, empty = off)")
    parser.add_argument("--current", type=_finite, nargs=2, metavar=("SPEED", "DIRECTION_DEG"), default=None,
                        help="ocean current: mean speed (m/s) and the direction it flows to (deg from north, "
                        "clockwise; --current 0.2 90 flows east at 0.2 m/s); the rest of [current] as configured")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a key of the config file (a TOML value: --set current.speed=0.2, "
                        "--set initial.pose=[0,-10,0,0]), validated like the file; repeatable, applied "
                        "after --current")
    parser.add_argument("--quiet", action="store_true",
                        help="no periodic status line (events and the final counters are still printed)")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.initial_pose is not None and args.initial_pose[2] < 0.0:
        parser.error(f"--initial-pose: depth Z must be >= 0 (NED, positive down), got {args.initial_pose[2]}")

    # imported here so that --help is quick
    from .configuration import SimConfig
    from uuv_core.signing import Signing, SigningSettings, describe

    from .hil import HilSimulator
    from .hil_link import UdpLink

    try:
        overrides = [] if args.current is None else [f"current.speed={args.current[0]!r}",
                                                      f"current.direction={args.current[1]!r}"]
        config = SimConfig.load(args.config, overrides + args.set)
        if config.hil is None:
            raise ConfigError(f"{args.config}: no [hil] table: the simulator needs one")
        settings = config.hil
        host = args.host if args.host is not None else settings.host
        port = args.port if args.port is not None else settings.port
        realtime = args.realtime or args.speed is not None
        if realtime and args.max_speed is not None:
            parser.error("--max-speed paces lockstep; it does not combine with --realtime or --speed "
                         "(real time, paced by --speed)")
        speed = args.speed if args.speed is not None else 1.0
        pose = None if args.initial_pose is None else np.array(args.initial_pose, dtype=float)
        signing = None
        if config.section.has("signing") or args.signing_key:
            signing_settings = SigningSettings.from_config(config.section.section("signing"), ("sim",))
            base = config.section.path.parent if config.section.path else None
            signing = Signing.from_settings(signing_settings.with_key(args.signing_key), "sim", base)
        try:
            link = UdpLink(host, port, settings.system_id, settings.component_id, settings.spin_wait,
                           signing=signing)
        except OSError as exc:
            print(f"uuv-sim: cannot bind {host}:{port}: {exc}", file=sys.stderr, flush=True)
            return 2
        sim = HilSimulator(config, link, realtime=realtime, speed=speed, max_speed=args.max_speed,
                           noise=False if args.no_noise else None, seed=args.seed,
                           initial_pose=pose, duration=args.duration, quiet=args.quiet)
    except (ConfigError, ValueError) as exc:
        print(f"uuv-sim: {exc}", file=sys.stderr, flush=True)
        return 2

    def _stop(signum, frame):  # noqa: ARG001
        sim.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    noise = "off" if not sim.sensors.noise else f"on (seed {args.seed if args.seed is not None else config.seed})"
    print(f"uuv-sim: Falcon at {np.array2string(sim.vehicle.p, precision=3)}, "
          f"{'real time x%g' % speed if realtime else 'lockstep'}, dt {settings.dt:g} s, noise {noise}, "
          f"origin {sim.origin.latitude:.6f}, {sim.origin.longitude:.6f}", flush=True)
    if sim.vehicle.current is not None:
        speed_c, direction_c = config.current.speed, config.current.direction
        print(f"uuv-sim: ocean current {speed_c.mean:g} m/s flowing to {math.degrees(direction_c.mean):g} deg "
              f"(noise {speed_c.noise:g} m/s/sqrt(s), {math.degrees(direction_c.noise):g} deg/sqrt(s)), "
              f"in the truth as WIND_COV", flush=True)
    if signing is not None:
        print(f"uuv-sim: MAVLink 2 signing on, key {signing.fingerprint}, timestamps kept in {signing.store.path}",
              flush=True)
    try:
        sim.run()
    finally:
        link.close()
        print(f"uuv-sim: {sim.summary()}", flush=True)
        if signing is not None:
            signing.close()
            print(f"uuv-sim: signing refused: {describe(signing.totals())}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
