"""Identities, ports, message ids and rates that the vehicle and its ground
stations agree on."""
from __future__ import annotations

from .link import mavlink

#: the vehicle: system 1; the autopilot is its component 1 (MAV_COMP_ID_AUTOPILOT1)
VEHICLE_SYSTEM_ID = 1
AUTOPILOT_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
#: uuv-gcs: system 255 (the usual ground-station id), component MISSIONPLANNER
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER
#: where ground stations listen: QGroundControl and MAVProxy on 14550, offboard APIs (MAVSDK) on 14540
GCS_PORT = 14550
OFFBOARD_PORT = 14540
#: The vehicle's identity.  The autopilot reports as PX4 (a PX4 submarine):
#: QGroundControl then picks its PX4 firmware plugin, which starts missions
#: (SET_MODE Mission, then arm), returns (SET_MODE Return) and shows the
#: modes by name, and MAVSDK treats it as PX4 (PX4 mode numbers, byte-wise
#: parameters).  docs/ground_stations.md gives the evidence.
AUTOPILOT_TYPE = mavlink.MAV_AUTOPILOT_PX4
VEHICLE_TYPE = mavlink.MAV_TYPE_SUBMARINE
#: AUTOPILOT_VERSION.flight_sw_version in PX4's numbering (major.minor.patch,
#: type 255 = official): QGroundControl's PX4 plugin warns below 1.4.1 and
#: when older than PX4's latest stable release
FLIGHT_SW_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255
#: MAVLink protocol version 2.0 (PROTOCOL_VERSION)
PROTOCOL_VERSION = 200

#: wall seconds between HEARTBEATs, both ways
HEARTBEAT_INTERVAL = 1.0
#: the largest MAVLink message id (SET_MESSAGE_INTERVAL and REQUEST_MESSAGE param1)
MAX_MESSAGE_ID = 16777215

#: the vehicle's telemetry streams: name -> message id.  Their rates are the
#: autopilot's [telemetry] settings; SET_MESSAGE_INTERVAL and REQUEST_MESSAGE
#: name them by id.
STREAM_IDS = {
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "VFR_HUD": mavlink.MAVLINK_MSG_ID_VFR_HUD,
    "SERVO_OUTPUT_RAW": mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    "POSITION_TARGET_LOCAL_NED": mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "ODOMETRY": mavlink.MAVLINK_MSG_ID_ODOMETRY,
    "HIL_STATE_QUATERNION": mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
    "DEBUG_FLOAT_ARRAY": mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY,
    "MISSION_CURRENT": mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    "EXTENDED_SYS_STATE": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "HOME_POSITION": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "FENCE_STATUS": mavlink.MAVLINK_MSG_ID_FENCE_STATUS,
    "SYSTEM_TIME": mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    "BATTERY_STATUS": mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    "POWER_STATUS": mavlink.MAVLINK_MSG_ID_POWER_STATUS,
}
ID_STREAMS = {v: k for k, v in STREAM_IDS.items()}
