"""Which sockets the three programs open, from /proc (Linux).

``sockets(pid)`` lists a process's UDP and TCP sockets (IPv4 and IPv6) with
their local and remote addresses: the inodes of its ``/proc/PID/fd`` links
matched against ``/proc/PID/net/{udp,udp6,tcp,tcp6}`` (the tables of that
process's network namespace).

Run as a script (``python tests/support/loopback_probe.py OUTDIR``), it starts
``uuv-sim``, ``uuv-autopilot`` and ``uuv-gcs log`` with their default
arguments -- the ports and addresses of ``configs/`` and of the argument
parsers -- lets them talk for a few seconds, prints one JSON line
``{program: [socket, ...], "talked": {...}}`` and stops them.  Under
``unshare --net`` the programs run in a network namespace of their own, so
the default ports cannot collide with anything else on the machine
(tests/hil/test_loopback.py).
"""
from __future__ import annotations

import fcntl
import ipaddress
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

_TABLES = (("udp", socket.AF_INET), ("udp6", socket.AF_INET6), ("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6))
_TCP_LISTEN = "0A"


def _address(hex_address: str, family: int) -> tuple[str, int]:
    ip, port = hex_address.split(":")
    # each 32-bit word of the address is printed as the host-order integer
    raw = b"".join(struct.pack("=I", int(ip[i:i + 8], 16)) for i in range(0, len(ip), 8))
    return socket.inet_ntop(family, raw), int(port, 16)


def _inodes(pid: int) -> set[int]:
    out = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def sockets(pid: int) -> list[dict]:
    """The process's UDP/TCP sockets: proto, local and remote (host, port), state."""
    inodes = _inodes(pid)
    found = []
    for table, family in _TABLES:
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            cols = line.split()
            if len(cols) < 10 or int(cols[9]) not in inodes:
                continue
            local, remote = _address(cols[1], family), _address(cols[2], family)
            found.append({"proto": table, "local": list(local), "remote": list(remote), "state": cols[3],
                          "listening": table.startswith("udp") or cols[3] == _TCP_LISTEN})
    return found


def is_loopback(host: str) -> bool:
    ip = ipaddress.ip_address(host)
    mapped = getattr(ip, "ipv4_mapped", None)
    return ip.is_loopback or (mapped is not None and mapped.is_loopback)


def _loopback_up() -> None:
    """``ip link set lo up`` (a new network namespace starts with lo down)."""
    SIOCGIFFLAGS, SIOCSIFFLAGS, IFF_UP = 0x8913, 0x8914, 0x1
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        flags = struct.unpack("16sh", fcntl.ioctl(s, SIOCGIFFLAGS, struct.pack("16sh", b"lo", 0)))[1]
        if not flags & IFF_UP:
            fcntl.ioctl(s, SIOCSIFFLAGS, struct.pack("16sh", b"lo", flags | IFF_UP))


def main(out_dir: str, settle: float = 4.0) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from gcs_tools.mcap_log import read_log
    from gcs_tools.processes import program

    out = Path(out_dir)
    if os.environ.get("LOOPBACK_PROBE_NETNS"):
        _loopback_up()
    log = out / "defaults.mcap"
    commands = {
        "uuv-sim": program("uuv-sim", "sim_vehicle"),
        "uuv-autopilot": program("uuv-autopilot", "autopilot"),
        "uuv-gcs": program("uuv-gcs", "gcs_tools") + ["log", str(log)],
    }
    procs = {}
    try:
        for name, cmd in commands.items():
            with open(out / f"{name}.log", "w") as f:
                procs[name] = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT)
        time.sleep(settle)  # the simulator steps, telemetry flows, the ground station's heartbeats arrive
        report = {name: sockets(proc.pid) for name, proc in procs.items()}
        alive = {name: proc.poll() is None for name, proc in procs.items()}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in procs.values():
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
    contents = read_log(log) if log.exists() else None
    sim_log = (out / "uuv-sim.log").read_text()
    report["talked"] = {
        "alive": alive,
        "gcs_logged": contents.message_count if contents is not None else 0,
        "sim_stepped": "steps 0," not in sim_log and "steps" in sim_log,
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
