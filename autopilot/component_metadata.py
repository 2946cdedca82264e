"""Component metadata (https://mavlink.io/en/services/component_information.html), no I/O.

The autopilot serves two JSON files over MAVLink FTP (:mod:`autopilot.ftp`)
in :data:`DIRECTORY`:

* ``general.json``, the general metadata: its ``metadataTypes`` list the
  parameter metadata's ``mftp://`` uri and its ``fileCrc``;
* ``parameters.json``, the parameter metadata in the schema PX4 generates
  and QGroundControl and MAVSDK read (``version``, ``parameters``: name,
  type, shortDesc, longDesc, units, default, min, max, group,
  decimalPlaces, values), built from the parameter table
  (:func:`autopilot.parameters.autopilot_parameters`, itself from the
  modules' :class:`uuv_core.params.Param` specs).

COMPONENT_METADATA (and COMPONENT_INFORMATION, which QGroundControl before
4.3 requests) point to ``general.json`` with its CRC (:func:`autopilot.ftp.crc32`).
"""
from __future__ import annotations

import json
import math
from typing import Sequence

from uuv_core.mavlink.link import mavlink

from .ftp import StaticDirectory, crc32
from .parameters import INT32, ParameterDefinition

#: where the files are in the FTP tree
DIRECTORY = "/metadata"
GENERAL = "general.json"
PARAMETERS = "parameters.json"
#: COMP_METADATA_TYPE (common.xml)
TYPE_GENERAL, TYPE_PARAMETER = 0, 1
#: the group of the read-only identity parameters (no config table)
IDENTITY_GROUP = "system"


def uri(name: str) -> str:
    """The file's MAVLink FTP URL (mftp:///path: the component that sent it)."""
    return f"mftp://{DIRECTORY}/{name}"


def decimals(d: ParameterDefinition) -> int:
    """The decimal places a ground station shows: those the default and the
    range need, at least 1 and at most 6 (0 for an integer)."""
    if d.type == INT32:
        return 0
    places = 1
    for value in (d.default, d.min, d.max):
        text = repr(float(value))
        if "e" in text or not math.isfinite(value):
            continue
        places = max(places, len(text.split(".")[1].rstrip("0")))
    return min(places, 6)


def short_description(text: str) -> str:
    """The first sentence (up to a ". " outside parentheses: "eq. 22" stays), as PX4's short description."""
    depth = 0
    for i, char in enumerate(text):
        depth += {"(": 1, ")": -1}.get(char, 0)
        if depth == 0 and text.startswith(". ", i):
            return text[:i]
    return text


def parameter_entry(d: ParameterDefinition) -> dict:
    group = d.key.split(".", 1)[0] if d.key else IDENTITY_GROUP
    long = d.description
    if d.key is not None:
        long += f" (configuration: [{group}] {d.key.split('.', 1)[1]})"
    if d.read_only:
        long += " (read-only: a fact of this vehicle)"
    entry = {"name": d.name, "type": "Int32" if d.type == INT32 else "Float",
             "shortDesc": short_description(d.description), "longDesc": long, "units": d.units,
             "default": d.coerce(d.default), "min": d.coerce(d.min), "max": d.coerce(d.max), "group": group,
             "decimalPlaces": decimals(d)}
    if d.choices is not None:
        entry["values"] = [{"value": i, "description": choice} for i, choice in enumerate(d.choices)]
    if d.read_only:
        entry["readOnly"] = True
    return entry


def parameter_metadata(definitions: Sequence[ParameterDefinition]) -> bytes:
    return _json({"version": 1, "parameters": [parameter_entry(d) for d in definitions]})


def general_metadata(parameters: bytes) -> bytes:
    return _json({"version": 1, "vendorName": "Falcon UUV HIL", "modelName": "Falcon",
                  "metadataTypes": [{"type": TYPE_PARAMETER, "uri": uri(PARAMETERS), "fileCrc": crc32(parameters)}]})


def _json(document: dict) -> bytes:
    return json.dumps(document, indent=1, ensure_ascii=True).encode("ascii")


class ComponentMetadata:
    """The metadata files of one component and the messages pointing to them."""

    def __init__(self, definitions: Sequence[ParameterDefinition]):
        self.parameters = parameter_metadata(definitions)
        self.general = general_metadata(self.parameters)
        self.files = {GENERAL: self.general, PARAMETERS: self.parameters}

    def directory(self) -> StaticDirectory:
        return StaticDirectory(self.files)

    def component_metadata(self, time_boot_ms: int) -> object:
        return mavlink.MAVLink_component_metadata_message(time_boot_ms, crc32(self.general), uri(GENERAL))

    def component_information(self, time_boot_ms: int) -> object:
        return mavlink.MAVLink_component_information_message(time_boot_ms, crc32(self.general), uri(GENERAL), 0, "")
