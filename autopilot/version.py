"""What AUTOPILOT_VERSION says of the software: the package's version and the
git commit it runs from.

The commit is read at run time (``git rev-parse HEAD`` in the source tree),
or from ``FALCON_GIT_HASH`` for an installed copy without its repository;
without either, none (AUTOPILOT_VERSION.flight_custom_version zeros).
"""
from __future__ import annotations

import os
import re
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path

__all__ = ["custom_version", "git_hash", "software_version"]

_SOURCE = Path(__file__).resolve().parent.parent
_HEX = re.compile(r"[0-9a-f]{16,40}")


@lru_cache(maxsize=1)
def git_hash() -> str | None:
    """The commit's hash (lower-case hex, 40 digits or fewer), or None."""
    value = os.environ.get("FALCON_GIT_HASH", "").strip().lower()
    if not value:
        try:
            value = subprocess.run(["git", "-C", str(_SOURCE), "rev-parse", "HEAD"], capture_output=True,
                                   text=True, timeout=5.0, check=True).stdout.strip().lower()
        except (OSError, subprocess.SubprocessError):
            return None
    return value if _HEX.fullmatch(value) else None


def custom_version(hash_hex: str | None) -> list[int]:
    """The 8 bytes of flight_custom_version: the hash's first 16 hex digits as
    PX4 sends them (its px4_firmware_version_binary, a little-endian uint64),
    so that MAVSDK's Info, which prints the bytes from the last to the first,
    shows those 16 digits; zeros without a hash."""
    if not hash_hex:
        return [0] * 8
    return list(bytes.fromhex(hash_hex[:16])[::-1])


def software_version() -> int:
    """The package's version as MAVLink's (major << 24 | minor << 16 | patch << 8 | type), type 255 (release)."""
    try:
        text = metadata.version("falcon-uuv-hil")
    except metadata.PackageNotFoundError:
        return 0
    numbers = [int(x) for x in re.findall(r"\d+", text)[:3]] + [0, 0, 0]
    return (numbers[0] & 0xFF) << 24 | (numbers[1] & 0xFF) << 16 | (numbers[2] & 0xFF) << 8 | 255
