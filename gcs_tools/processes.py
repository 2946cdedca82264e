"""Starting the project's programs from another program (the demo, the tests)."""
from __future__ import annotations

import shutil
import socket
import sys


def free_udp_port() -> int:
    """A UDP port on loopback that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def program(name: str, module: str) -> list[str]:
    """The installed console script, or ``python -m module`` when it is not on PATH."""
    exe = shutil.which(name)
    return [exe] if exe else [sys.executable, "-m", module]
