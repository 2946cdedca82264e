"""The ground-station side of MAVLink: one vehicle link with the client ends of
the command, parameter and mission protocols (pymavlink on the wire).

:class:`VehicleLink` is a :class:`gcs_tools.message_link.MessageLink` (the
connection: a background thread receives everything, hands every message to
an optional ``on_message`` callback, e.g. the MCAP logger, and sends the
ground station's HEARTBEAT at 1 Hz) with the commands (COMMAND_LONG,
COMMAND_INT) and, as its methods, the parameter client
(:mod:`gcs_tools.param_client`) and the mission client
(:mod:`gcs_tools.mission_client`).  Each exchange waits on what the link
received, with the MAVLink spec's timeouts and retries.

The retry counts are sized for a lossy radio link (tests/hil/test_lossy_links.py:
30 % of the datagrams lost each way, so an exchange succeeds 49 % of the
time): ``retries`` consecutive failed tries of one exchange end it, 0.51 **
(retries + 1) = 6e-4 for 10 retries.  Each exchange first drops from the inbox
the answers that earlier exchanges left there (late or duplicated datagrams),
so that a stale answer is never taken for the new one.

The mission item builders (:func:`waypoint_item`, :func:`change_speed_item`,
:func:`helix_mission_items`) make MISSION_ITEM_INT messages as a ground
station uploads them.
"""
from __future__ import annotations

import math
from functools import cached_property

from uuv_core.helix import helix_waypoints
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.modes import Mode
from uuv_core.mavlink.protocol import GCS_COMPONENT_ID, GCS_SYSTEM_ID

from .message_link import PEER_TIMEOUT, RECEIVE_BUFFER, LinkError, MessageLink
from .mission_client import RESTART_AFTER, UPLOAD_RESTARTS, MissionClient
from .param_client import ParameterClient, ParamValue

__all__ = ["VehicleLink", "LinkError", "ParamValue", "waypoint_item", "change_speed_item", "helix_mission_items",
           "GCS_SYSTEM_ID", "GCS_COMPONENT_ID", "PEER_TIMEOUT", "RECEIVE_BUFFER", "RESTART_AFTER", "UPLOAD_RESTARTS"]


class VehicleLink(MessageLink):
    """The link to one vehicle (``MessageLink``'s arguments) with the
    commands, the parameter client :attr:`params` and the mission client
    :attr:`missions`, whose calls are also the link's methods."""

    @cached_property
    def params(self) -> ParameterClient:
        return ParameterClient(self)

    @cached_property
    def missions(self) -> MissionClient:
        return MissionClient(self)

    # -- commands ----------------------------------------------------------
    def command(self, command: int, *params: float, timeout: float = 1.0, retries: int = 10) -> int:
        """COMMAND_LONG, resent with an increasing confirmation until its COMMAND_ACK; the MAV_RESULT."""
        p = list(params) + [0.0] * (7 - len(params))
        self.drain_where(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
        for confirmation in range(retries + 1):
            self.send(mavlink.MAVLink_command_long_message(self.target_system, self.target_component, command,
                                                           min(confirmation, 255), *p))
            ack = self.wait_type("COMMAND_ACK", timeout, where=lambda m: m.command == command)
            if ack is not None:
                return ack.result
        raise LinkError(f"no COMMAND_ACK for command {command} after {retries + 1} tries")

    def command_int(self, command: int, frame: int, params=(0.0, 0.0, 0.0, 0.0), x: int = 0, y: int = 0,
                    z: float = 0.0, timeout: float = 1.0, retries: int = 10) -> int:
        """COMMAND_INT (positions in degE7), resent until its COMMAND_ACK; the MAV_RESULT."""
        self.drain_where(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
        for _ in range(retries + 1):
            self.send(mavlink.MAVLink_command_int_message(self.target_system, self.target_component, frame, command,
                                                          0, 0, *params, int(x), int(y), float(z)))
            ack = self.wait_type("COMMAND_ACK", timeout, where=lambda m: m.command == command)
            if ack is not None:
                return ack.result
        raise LinkError(f"no COMMAND_ACK for command {command} after {retries + 1} tries")

    def goto(self, lat_e7: int, lon_e7: int, depth: float, yaw: float = math.nan, speed: float = -1.0) -> int:
        """MAV_CMD_DO_REPOSITION as COMMAND_INT (QGroundControl's *Go to
        location*): fly to the point at ``depth`` (m), ``yaw`` (rad; NaN:
        keep), ``speed`` (m/s; -1: the vehicle's MIS_SPEED), and hold there."""
        return self.command_int(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                (float(speed), float(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, float(yaw)),
                                lat_e7, lon_e7, -float(depth))

    def arm(self, arm: bool = True) -> int:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def set_mode(self, mode: Mode) -> int:
        main, sub = mode.value
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def start_mission(self) -> int:
        return self.command(mavlink.MAV_CMD_MISSION_START, 0, 0)

    # -- parameters (gcs_tools.param_client) -------------------------------------
    def param_list(self, *args, **kwargs) -> dict[str, ParamValue]:
        """Every parameter, by name (:meth:`ParameterClient.list_all`)."""
        return self.params.list_all(*args, **kwargs)

    def param_get(self, *args, **kwargs) -> ParamValue:
        """One parameter (:meth:`ParameterClient.get`)."""
        return self.params.get(*args, **kwargs)

    def param_set(self, *args, **kwargs) -> ParamValue:
        """PARAM_SET; the vehicle's answer (:meth:`ParameterClient.set`)."""
        return self.params.set(*args, **kwargs)

    # -- missions (gcs_tools.mission_client) --------------------------------------
    def upload_mission(self, *args, **kwargs) -> int:
        """The mission uploaded; the final MISSION_ACK's result (:meth:`MissionClient.upload`)."""
        return self.missions.upload(*args, **kwargs)

    def download_mission(self, *args, **kwargs) -> list:
        """The vehicle's mission items (:meth:`MissionClient.download`)."""
        return self.missions.download(*args, **kwargs)

    def clear_mission(self, *args, **kwargs) -> int:
        """MISSION_CLEAR_ALL; the MISSION_ACK's result (:meth:`MissionClient.clear`)."""
        return self.missions.clear(*args, **kwargs)

    @property
    def upload_stats(self) -> dict[str, int] | None:
        return self.missions.upload_stats

    @property
    def download_stats(self) -> dict[str, int] | None:
        return self.missions.download_stats


def waypoint_item(seq: int, lat_e7: int, lon_e7: int, relative_alt: float, target=(1, 1)):
    """A MAV_CMD_NAV_WAYPOINT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (depth = -alt)."""
    return mavlink.MAVLink_mission_item_int_message(target[0], target[1], seq,
                                                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                    mavlink.MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
                                                    0.0, 0.0, 0.0, math.nan, lat_e7, lon_e7, float(relative_alt),
                                                    mavlink.MAV_MISSION_TYPE_MISSION)


def change_speed_item(seq: int, speed: float, speed_type: int = 1, target=(1, 1)):
    """MAV_CMD_DO_CHANGE_SPEED (speed type 1 = ground speed)."""
    return mavlink.MAVLink_mission_item_int_message(target[0], target[1], seq, mavlink.MAV_FRAME_MISSION,
                                                    mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1, float(speed_type),
                                                    float(speed), -1.0, 0.0, 0, 0, 0.0,
                                                    mavlink.MAV_MISSION_TYPE_MISSION)


def helix_mission_items(origin, radius=10.0, omega=0.1, climb_rate=0.5, duration=100.0, spacing_s=1.0,
                        start=(0.0, 0.0, 0.0, 0.0), target=(1, 1)):
    """The paper's helix as a ground station uploads it: waypoints every
    ``spacing_s`` seconds of the helix (global frame, relative altitude =
    -depth), with MAV_CMD_DO_CHANGE_SPEED to R * omega after the first."""
    waypoints, speed = helix_waypoints(radius, omega, climb_rate, duration, spacing_s=spacing_s, start=start)
    items = []
    for i, (n, e, d) in enumerate(waypoints):
        lat, lon, _ = origin.to_global_int(float(n), float(e), 0.0)
        items.append(waypoint_item(len(items), lat, lon, -float(d), target))
        if i == 0:
            items.append(change_speed_item(len(items), speed, 1, target))
    return items

