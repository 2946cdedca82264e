"""Everything binds to loopback by default (issue #5, "Reliability and
security"): the three programs started with their default arguments open
UDP sockets on 127.0.0.1 only, and no TCP socket; the defaults in configs/ and
in the argument parsers are loopback addresses."""
import json
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from uuv_core.config import CONFIG_DIR
from uuv_core.mavlink.link import mavlink, parse_address, udp_client

from tests.support.hil_harness import _env
from tests.support.loopback_probe import is_loopback, sockets

pytestmark = pytest.mark.hil
PROBE = Path(__file__).resolve().parents[1] / "support" / "loopback_probe.py"
DEFAULT_PORTS = (4560, 14550, 14540)
ADDRESS = re.compile(r"^(?:udp(?:in|out)?:)?([0-9A-Za-z_.\-]+|\[[0-9a-fA-F:]+\]):(\d+)$")


def _netns_prefix() -> list[str] | None:
    """``unshare --net`` (or, unprivileged, with a user namespace) if it works here."""
    if shutil.which("unshare") is None:
        return None
    for prefix in (["unshare", "--net"], ["unshare", "--map-root-user", "--net"]):
        if subprocess.run(prefix + ["true"], capture_output=True).returncode == 0:
            return prefix
    return None


def _ports_free(ports) -> bool:
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


@pytest.fixture(scope="module")
def default_sockets(tmp_path_factory):
    out = tmp_path_factory.mktemp("loopback")
    env = _env()
    prefix = _netns_prefix()
    if prefix is not None:
        env["LOOPBACK_PROBE_NETNS"] = "1"  # a fresh namespace: the default ports are ours
    elif not _ports_free(DEFAULT_PORTS):
        pytest.skip("no network namespace (unshare) and the default ports are taken")
    done = subprocess.run((prefix or []) + [sys.executable, str(PROBE), str(out)], capture_output=True, text=True,
                          timeout=60, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1]), prefix is not None


def test_programs_with_default_arguments_bind_loopback_only(default_sockets):
    report, isolated = default_sockets
    talked = report.pop("talked")
    # they did talk: the simulator stepped, the ground station logged telemetry
    assert all(talked["alive"].values()), talked
    assert talked["sim_stepped"] and talked["gcs_logged"] > 0, talked
    lines = []
    for program, found in report.items():
        assert found, f"{program} opened no socket"
        for s in found:
            lines.append(f"  {program:14s} {s['proto']:5s} {s['local'][0]}:{s['local'][1]:<6d} -> "
                         f"{s['remote'][0]}:{s['remote'][1]}")
    print(f"\n{sum(len(f) for f in report.values())} sockets "
          f"({'own network namespace' if isolated else 'host namespace'}):\n" + "\n".join(lines))
    for program, found in report.items():
        assert [s for s in found if s["proto"].startswith("tcp")] == [], f"{program} opened a TCP socket"
        for s in found:
            assert is_loopback(s["local"][0]), f"{program}: {s['proto']} socket bound to {s['local']}"
    local = {program: {tuple(s["local"]) for s in found} for program, found in report.items()}
    assert ("127.0.0.1", 4560) in local["uuv-sim"]
    assert ("127.0.0.1", 14550) in local["uuv-gcs"]
    # the simulator link and the two ground-station links, each on its own port
    assert len(report["uuv-autopilot"]) == 3


def test_a_client_socket_is_bound_to_loopback_before_it_sends():
    """The autopilot's links send first (udpout): before the fix the kernel's
    implicit bind at the first send put them on 0.0.0.0."""
    conn = udp_client("127.0.0.1", 9, 1, 1)
    try:
        assert conn.port.getsockname()[0] == "127.0.0.1"
        conn.mav.send(mavlink.MAVLink_heartbeat_message(1, 1, 0, 0, 0, 3))
        assert conn.port.getsockname()[0] == "127.0.0.1"
        (found,) = [s for s in sockets(os.getpid()) if tuple(s["local"]) == conn.port.getsockname()]
        assert is_loopback(found["local"][0])
    finally:
        conn.close()


def test_a_ground_station_sending_first_is_bound_to_loopback_too():
    """``uuv-gcs --connect udpout:127.0.0.1:PORT`` (VehicleLink) sends its
    HEARTBEAT first, like the autopilot's links."""
    from gcs_tools.vehicle_link import VehicleLink

    link = VehicleLink("udpout:127.0.0.1:9")
    try:
        link.wait_type("HEARTBEAT", 0.3)  # its own heartbeat has gone out by now
        assert link.conn.port.getsockname()[0] == "127.0.0.1"
    finally:
        link.close()


def _addresses(value):
    if isinstance(value, str):
        match = ADDRESS.match(value.strip())
        if match and not value.replace(".", "").isdigit():
            yield value, match.group(1).strip("[]")
    elif isinstance(value, dict):
        for v in value.values():
            yield from _addresses(v)
    elif isinstance(value, list):
        for v in value:
            yield from _addresses(v)


def test_configured_and_argument_defaults_are_loopback():
    import tomllib

    from autopilot.__main__ import parse_args
    from gcs_tools.__main__ import build_parser as gcs_parser
    from sim_vehicle.__main__ import build_parser as sim_parser

    found = []
    for path in sorted(CONFIG_DIR.glob("*.toml")):
        data = tomllib.loads(path.read_text())
        for text, host in _addresses(data):
            found.append((path.name, text))
            assert is_loopback(socket.gethostbyname(host)), f"{path.name}: {text}"
        hil = data.get("hil", {})
        if "host" in hil:
            found.append((path.name, hil["host"]))
            assert is_loopback(hil["host"])
    assert {text for _, text in found} >= {"127.0.0.1:4560", "127.0.0.1:14550", "127.0.0.1:14540", "127.0.0.1"}
    args = parse_args([])
    assert args.sim is None and args.gcs is None and args.listen == []  # the config's, checked above
    assert sim_parser().parse_args([]).host is None  # [hil] host, checked above
    connect = gcs_parser().parse_args(["arm"]).connect
    assert connect == "udpin:127.0.0.1:14550"
    assert parse_address("4560") == ("127.0.0.1", 4560)  # a bare port is loopback
    print(f"\nloopback defaults: {found} and uuv-gcs --connect {connect}")
