"""TOML configuration with validation.

Every value the programs use comes from a TOML file under ``configs/``; this
module loads such a file and gives typed, checked access to it.  A missing
key, a value of the wrong type, a non-finite number or a value outside its
allowed range is a :class:`ConfigError` whose message names the file and the
dotted key, e.g. ``falcon.toml: vehicle.mass: must be > 0, got -60.0``.

A dotted key (``"sliding_mode.K1"``, ``"fuzzy.v_m[2]"``) is walked through
the nested tables by :func:`lookup_key` and :func:`replace_key`, the one
walker every program's keys go through (``--set`` overrides, the MAVLink
parameters' config keys, a sweep's swept keys).
"""
from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

#: The shipped configs: installed with the package as ``uuv_core/configs``
#: (package data), or the checkout's top-level ``configs/`` when run from a
#: checkout (an editable install).
_INSTALLED = Path(__file__).resolve().parent / "configs"
CONFIG_DIR = _INSTALLED if _INSTALLED.is_dir() else Path(__file__).resolve().parent.parent / "configs"


class ConfigError(ValueError):
    """A configuration value is missing or invalid; the message names it."""


# -- dotted keys ----------------------------------------------------------
#: one component of a dotted key: a table's key, or ``name[i]``, element i of the list ``name``
_KEY_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")

#: a component as :func:`lookup_key` takes it: a table's key, or (key, list index or None)
KeyPart = str | tuple[str, int | None]


def split_key(key: str) -> list[tuple[str, int | None]]:
    """A dotted key's components: ``"fuzzy.v_m[2]"`` -> ``[("fuzzy", None),
    ("v_m", 2)]``; a component that is not a key (or ``key[i]``) is a ValueError."""
    parts = []
    for part in key.split("."):
        match = _KEY_PART.match(part)
        if not match:
            raise ValueError(f"config key {key!r}: bad component {part!r}")
        parts.append((match.group(1), None if match.group(2) is None else int(match.group(2))))
    return parts


class KeyPathError(KeyError):
    """A dotted key names nothing: its first ``depth`` components were found
    and ``node``, what they name, is not a table or has no next component
    (or no such list element)."""

    def __init__(self, depth: int, node: Any):
        super().__init__(depth)
        self.depth = depth
        self.node = node


def _component(part: KeyPart) -> tuple[str, int | None]:
    return part if isinstance(part, tuple) else (part, None)


def lookup_key(data: Mapping[str, Any], parts: Sequence[KeyPart]) -> Any:
    """The value the key's components (:func:`split_key`'s, or plain table
    keys) name in the nested tables ``data``; :class:`KeyPathError` if none."""
    node: Any = data
    for depth, part in enumerate(parts):
        name, index = _component(part)
        if not isinstance(node, Mapping) or name not in node:
            raise KeyPathError(depth, node)
        node = node[name]
        if index is not None:
            if not isinstance(node, list) or not 0 <= index < len(node):
                raise KeyPathError(depth, node)
            node = node[index]
    return node


def replace_key(data: Mapping[str, Any], parts: Sequence[KeyPart], value: Any) -> Any:
    """A copy of ``data`` with ``value`` where the key's components name one
    (:class:`KeyPathError` if they name none): the tables and lists on the
    path are copied, the rest is shared, ``data`` is left as it was."""
    lookup_key(data, parts)
    return _replaced(data, parts, value)


def _replaced(node: Any, parts: Sequence[KeyPart], value: Any) -> Any:
    if not parts:
        return value
    name, index = _component(parts[0])
    out = dict(node)
    if index is None:
        out[name] = _replaced(node[name], parts[1:], value)
    else:
        out[name] = list(node[name])
        out[name][index] = _replaced(node[name][index], parts[1:], value)
    return out


def resolve_config_path(name: str | Path, relative_to: Path | None = None) -> Path:
    """Find a config file: as given, relative to ``relative_to``, or among the shipped configs."""
    path = Path(name)
    candidates = [path]
    if not path.is_absolute():
        if relative_to is not None:
            candidates.append(relative_to / path)
        candidates.append(CONFIG_DIR / path)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ConfigError(f"{name}: config file not found (looked in {', '.join(str(c) for c in candidates)})")


class Section:
    """A checked view of one TOML table.

    ``source`` is the file name used in messages and ``prefix`` the dotted path
    of this table inside it.
    """

    def __init__(self, data: dict[str, Any], source: str, prefix: str = "", path: Path | None = None):
        self._data = data
        self.source = source
        self.prefix = prefix
        self.path = path

    # -- construction -----------------------------------------------------
    @classmethod
    def load(cls, name: str | Path, relative_to: Path | None = None) -> "Section":
        path = resolve_config_path(name, relative_to)
        try:
            with open(path, "rb") as handle:
                data = tomllib.load(handle)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path.name}: not valid TOML: {exc}") from exc
        return cls(data, path.name, "", path)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> "Section":
        return cls(data, source, "")

    def with_overrides(self, overrides: Iterable[str]) -> "Section":
        """A copy with ``SECTION.KEY=VALUE`` overrides applied (a program's
        ``--set``), to be validated by the same getters as the file.

        The dotted key must name a key the file has (an unknown one is an
        error naming it and listing the table's keys), and a table cannot be
        replaced by a value.  VALUE is read as a TOML value (``0.2``, ``true``,
        ``[0, -10, 0, 0]``, ``"text"``); what is not a TOML value is taken as a
        string (``mpc``), which the getters then accept or refuse.
        """
        data = self._data
        for text in overrides:
            data = _override(data, self.source, self.prefix, text)
        return Section(data, self.source, self.prefix, self.path)

    # -- helpers ----------------------------------------------------------
    def _key(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self._key(key)}: {message}")

    def _raw(self, key: str) -> Any:
        if key not in self._data:
            raise self.error(key, "missing")
        return self._data[key]

    def has(self, key: str) -> bool:
        return key in self._data

    def keys(self) -> Iterable[str]:
        return self._data.keys()

    def to_dict(self) -> dict[str, Any]:
        return dict(self._data)

    # -- typed getters ----------------------------------------------------
    def section(self, key: str) -> "Section":
        value = self._raw(key)
        if not isinstance(value, dict):
            raise self.error(key, f"must be a table, got {type(value).__name__}")
        return Section(value, self.source, self._key(key), self.path)

    def number(self, key: str, *, gt: float | None = None, ge: float | None = None,
               lt: float | None = None, le: float | None = None,
               default: float | None = None) -> float:
        if default is not None and key not in self._data:
            return float(default)
        value = self._raw(key)
        return self._check_number(key, value, gt, ge, lt, le)

    def _check_number(self, key: str, value: Any, gt, ge, lt, le) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value}")
        if gt is not None and not value > gt:
            raise self.error(key, f"must be > {gt}, got {value}")
        if ge is not None and not value >= ge:
            raise self.error(key, f"must be >= {ge}, got {value}")
        if lt is not None and not value < lt:
            raise self.error(key, f"must be < {lt}, got {value}")
        if le is not None and not value <= le:
            raise self.error(key, f"must be <= {le}, got {value}")
        return value

    def vector(self, key: str, length: int, *, gt: float | None = None, ge: float | None = None,
               lt: float | None = None, le: float | None = None) -> np.ndarray:
        value = self._raw(key)
        if not isinstance(value, list) or len(value) != length:
            raise self.error(key, f"must be a list of {length} numbers, got {value!r}")
        return np.array([self._check_number(f"{key}[{i}]", item, gt, ge, lt, le)
                         for i, item in enumerate(value)])

    def integer(self, key: str, *, ge: int | None = None, le: int | None = None,
                default: int | None = None) -> int:
        if default is not None and key not in self._data:
            return int(default)
        value = self._raw(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {value!r}")
        if ge is not None and value < ge:
            raise self.error(key, f"must be >= {ge}, got {value}")
        if le is not None and value > le:
            raise self.error(key, f"must be <= {le}, got {value}")
        return value

    def string(self, key: str, *, choices: Iterable[str] | None = None,
               default: str | None = None) -> str:
        if default is not None and key not in self._data:
            value: Any = default
        else:
            value = self._raw(key)
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {value!r}")
        if choices is not None:
            choices = tuple(choices)
            if value not in choices:
                raise self.error(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def boolean(self, key: str, *, default: bool | None = None) -> bool:
        if default is not None and key not in self._data:
            return default
        value = self._raw(key)
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {value!r}")
        return value

    def strings(self, key: str, *, choices: Iterable[str] | None = None) -> list[str]:
        value = self._raw(key)
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise self.error(key, f"must be a non-empty list of strings, got {value!r}")
        if choices is not None:
            choices = tuple(choices)
            for item in value:
                if item not in choices:
                    raise self.error(key, f"items must be among {', '.join(choices)}, got {item!r}")
        return list(value)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``SECTION.KEY=VALUE`` -> (["SECTION", "KEY"], value read as TOML)."""
    key, sep, raw = text.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(part.strip() for part in parts):
        raise ConfigError(f"--set {text!r}: expected SECTION.KEY=VALUE")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError:
        value = raw
    return [part.strip() for part in parts], value


def _override(data: dict[str, Any], source: str, prefix: str, text: str) -> dict[str, Any]:
    """``data`` with one override applied; the tables on the key's path are copied."""
    parts, value = parse_override(text)

    def dotted(depth: int) -> str:
        return ".".join(([prefix] if prefix else []) + parts[:depth])

    try:
        old = lookup_key(data, parts)
    except KeyPathError as exc:
        if not isinstance(exc.node, Mapping):
            raise ConfigError(f"{source}: {dotted(exc.depth)}: is not a table, got {exc.node!r}") from None
        known = ", ".join(sorted(exc.node)) or "nothing"
        raise ConfigError(f"{source}: {dotted(exc.depth + 1)}: unknown key (--set {text}); "
                          f"{dotted(exc.depth) or 'the file'} has {known}") from None
    if isinstance(old, dict):
        raise ConfigError(f"{source}: {dotted(len(parts))}: is a table; set one of its keys "
                          f"({', '.join(sorted(old))})")
    return replace_key(data, parts, value)
