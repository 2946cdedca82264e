"""Thin helpers over pymavlink for the programs' UDP links (MAVLink 2).

- :func:`udp_server` binds a local port and answers whoever talks to it
  (pymavlink's ``udpin``: replies go to the last sender);
- :func:`udp_client` sends to a fixed peer from an ephemeral port
  (``udpout``) and receives the peer's replies on it;
- :func:`receive` drains what has arrived, never raising on malformed input:
  pymavlink's robust parser turns bad bytes into ``BAD_DATA`` messages, which
  are counted and dropped.
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink picks its wire version

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["mavlink", "mavutil", "udp_server", "udp_client", "receive", "parse_address"]


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'HOST:PORT' or 'PORT' -> (host, port), with a clear error."""
    host, _, port = text.rpartition(":")
    host = host or default_host
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"address {text!r}: port must be a number") from None
    if not 0 < number < 65536:
        raise ValueError(f"address {text!r}: port must be 1-65535")
    return host, number


def _connection(url: str, system: int, component: int):
    conn = mavutil.mavlink_connection(url, source_system=system, source_component=component,
                                      dialect="common", robust_parsing=True, autoreconnect=True)
    conn.mav.robust_parsing = True
    return conn


def udp_server(host: str, port: int, system: int, component: int):
    """A socket bound to host:port that replies to the last peer heard."""
    return _connection(f"udpin:{host}:{port}", system, component)


def udp_client(host: str, port: int, system: int, component: int):
    """A socket that sends to host:port (and gets its replies)."""
    return _connection(f"udpout:{host}:{port}", system, component)


def receive(conn, limit: int = 1000):
    """Every message that has arrived on ``conn`` (non-blocking), valid ones only.

    Returns (messages, bad) where ``bad`` counts datagrams pymavlink could not
    parse (wrong CRC, truncated, unknown id...).
    """
    messages, bad = [], 0
    for _ in range(limit):
        try:
            msg = conn.recv_msg()
        except Exception:  # noqa: BLE001 -- pymavlink raises assorted errors on garbage
            bad += 1
            continue
        if msg is None:
            break
        if msg.get_type() == "BAD_DATA":
            bad += 1
            continue
        messages.append(msg)
    return messages, bad
