"""The autopilot's persistent state: parameters, mission, fence and rally lists.

``uuv-autopilot --state-dir DIR`` keeps two files in DIR (docs/storage.md):

``parameters.json``
    The parameters changed from their defaults (the config file's values,
    ``--set`` applied), as PX4 saves them: ``{"format":
    "uuv-autopilot-parameters", "version": 1, "system_id": N, "parameters":
    {"SMC_K1": 2.5, ...}}``.
``missions.json``
    The lists of the mission server, in MISSION_ITEM_INT encoding:
    ``{"format": "uuv-autopilot-missions", "version": 1, "system_id": N,
    "mission": [[frame, command, current, autocontinue, param1..4, x, y, z],
    ...], "fence": [...], "rally": [...]}`` (fence and rally hold what the
    mission server keeps for MISSION_TYPE_FENCE / RALLY: nothing, while it
    refuses their uploads).

Every change is written before it is acknowledged, atomically
(:func:`uuv_core.atomic.atomic_write`: temporary file, fsync, rename), so a
SIGKILL at any moment leaves the old file or the new one.  A file that is
not JSON, is truncated, is another program's or another system id's, or
holds a value of the wrong kind raises :class:`StorageError` naming the file
and what is wrong; the program then refuses to start (docs/storage.md says
why).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import astuple, dataclass, field
from pathlib import Path

from uuv_core.atomic import atomic_write
from uuv_core.mavlink.mission import FENCE, MISSION, RALLY, MissionItem

PARAMETERS_FILE = "parameters.json"
MISSIONS_FILE = "missions.json"
PARAMETERS_FORMAT = "uuv-autopilot-parameters"
MISSIONS_FORMAT = "uuv-autopilot-missions"
VERSION = 1
#: the list names in missions.json and their MAV_MISSION_TYPE
LISTS = {"mission": MISSION, "fence": FENCE, "rally": RALLY}
#: the value of --state-dir that turns storage off
OFF = "none"


class StorageError(ValueError):
    """A state file that cannot be read as ours; the message names the file."""


def default_state_dir(system_id: int, environ=None) -> Path:
    """The per-user state folder of system ``system_id``:
    ``$XDG_STATE_HOME/uuv-autopilot/sys<N>`` (XDG_STATE_HOME if it is an
    absolute path, else ``~/.local/state``, as the XDG base directory spec says)."""
    environ = os.environ if environ is None else environ
    base = environ.get("XDG_STATE_HOME", "")
    root = Path(base) if base and os.path.isabs(base) else Path.home() / ".local" / "state"
    return root / "uuv-autopilot" / f"sys{int(system_id)}"


@dataclass
class StoredState:
    """What the files held (empty when they do not exist yet)."""

    parameters: dict[str, float | int] = field(default_factory=dict)
    lists: dict[str, list[MissionItem]] = field(default_factory=lambda: {name: [] for name in LISTS})


class StateStore:
    """The two state files of one autopilot (``system_id``) in ``directory``."""

    def __init__(self, directory: str | Path, system_id: int = 1):
        self.directory = Path(directory)
        self.system_id = int(system_id)
        self.writes = 0
        self._lists: dict[str, list[MissionItem]] = {name: [] for name in LISTS}

    @property
    def parameters_path(self) -> Path:
        return self.directory / PARAMETERS_FILE

    @property
    def missions_path(self) -> Path:
        return self.directory / MISSIONS_FILE

    def __repr__(self) -> str:
        return f"StateStore({str(self.directory)!r}, system_id={self.system_id})"

    # -- reading -------------------------------------------------------------------
    def load(self) -> StoredState:
        """Both files (StorageError if either is not ours or is damaged)."""
        state = StoredState(self._load_parameters(), self._load_lists())
        self._lists = {name: list(items) for name, items in state.lists.items()}
        return state

    def _read(self, path: Path, kind: str) -> dict | None:
        try:
            text = path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise StorageError(f"{path}: cannot read it ({exc.strerror or exc})") from None
        if not text.strip():
            raise StorageError(f"{path}: empty (truncated?)")
        try:
            data = json.loads(text.decode("utf-8"))
        except UnicodeDecodeError:
            raise StorageError(f"{path}: not text (a binary or foreign file)") from None
        except json.JSONDecodeError as exc:
            raise StorageError(f"{path}: not valid JSON at line {exc.lineno} column {exc.colno} "
                               f"({exc.msg}; truncated or corrupt)") from None
        if not isinstance(data, dict) or data.get("format") != kind:
            raise StorageError(f"{path}: not an uuv-autopilot state file (expected \"format\": \"{kind}\")")
        if data.get("version") != VERSION:
            raise StorageError(f"{path}: version {data.get('version')!r}, this autopilot reads version {VERSION}")
        if data.get("system_id") != self.system_id:
            raise StorageError(f"{path}: written by system id {data.get('system_id')!r}, this autopilot is "
                               f"system id {self.system_id}")
        return data

    def _load_parameters(self) -> dict[str, float | int]:
        path = self.parameters_path
        data = self._read(path, PARAMETERS_FORMAT)
        if data is None:
            return {}
        values = data.get("parameters")
        if not isinstance(values, dict):
            raise StorageError(f"{path}: \"parameters\" is not an object of name: value")
        out: dict[str, float | int] = {}
        for name, value in values.items():
            if (not isinstance(name, str) or not 0 < len(name) <= 16 or isinstance(value, bool)
                    or not isinstance(value, (int, float)) or not math.isfinite(value)):
                raise StorageError(f"{path}: parameter {name!r}: {value!r} is not a finite number "
                                   "(names of 1 to 16 characters)")
            out[name] = value
        return out

    def _load_lists(self) -> dict[str, list[MissionItem]]:
        path = self.missions_path
        data = self._read(path, MISSIONS_FORMAT)
        lists: dict[str, list[MissionItem]] = {name: [] for name in LISTS}
        if data is None:
            return lists
        for name, mtype in LISTS.items():
            rows = data.get(name, [])
            if not isinstance(rows, list):
                raise StorageError(f"{path}: \"{name}\" is not a list of items")
            for seq, row in enumerate(rows):
                lists[name].append(_item(row, seq, mtype, f"{path}: {name} item {seq}"))
        return lists

    # -- writing -------------------------------------------------------------------
    def save_parameters(self, changed: dict[str, float | int]) -> None:
        """The parameters that differ from their defaults (OSError if not stored)."""
        self._write(self.parameters_path, {"format": PARAMETERS_FORMAT, "version": VERSION,
                                           "system_id": self.system_id,
                                           "parameters": dict(sorted(changed.items()))})

    def save_list(self, name: str, items) -> None:
        """One list (``mission``, ``fence`` or ``rally``), the others as stored
        (OSError if not stored: the file is then unchanged)."""
        if name not in LISTS:
            raise ValueError(f"no list {name!r} (one of {', '.join(LISTS)})")
        lists = dict(self._lists, **{name: list(items)})
        data = {"format": MISSIONS_FORMAT, "version": VERSION, "system_id": self.system_id}
        data.update({key: [list(astuple(it))[1:12] for it in value] for key, value in lists.items()})
        self._write(self.missions_path, data)
        self._lists = lists

    def _write(self, path: Path, data: dict) -> None:
        self.directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        atomic_write(path, (json.dumps(data, indent=1) + "\n").encode("utf-8"))
        self.writes += 1


def _item(row, seq: int, mtype: int, where: str) -> MissionItem:
    """A stored row [frame, command, current, autocontinue, p1, p2, p3, p4, x, y, z]."""
    if not isinstance(row, list) or len(row) != 11:
        raise StorageError(f"{where}: not a list of 11 fields")
    ints = (0, 1, 2, 3, 8, 9)
    for i, value in enumerate(row):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise StorageError(f"{where}: field {i} is {value!r}, not a number")
        if i in ints and not isinstance(value, int):
            raise StorageError(f"{where}: field {i} is {value!r}, not an integer")
    frame, command, current, autocontinue, p1, p2, p3, p4, x, y, z = row
    return MissionItem(seq, frame, command, current, autocontinue, float(p1), float(p2), float(p3), float(p4),
                       x, y, float(z), mtype)


__all__ = ["LISTS", "OFF", "StateStore", "StorageError", "StoredState", "default_state_dir"]
