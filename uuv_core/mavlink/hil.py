"""The simulator link's encodings (docs/hil_protocol.md), shared by both ends.

HIL_SENSOR.fields_updated carries, besides MAVLink's HIL_SENSOR_UPDATED_FLAGS
for the fields a batch fills, :data:`FREEWHEEL`: bit 31
(HIL_SENSOR_UPDATED_RESET), set by the simulator on a step it took at zero
thrust without the autopilot.  A stalled autopilot reads queued freewheel
batches one ``dt`` apart exactly like lockstep ones; the bit tells them apart.
"""
from __future__ import annotations

from .link import mavlink

#: HIL_SENSOR.fields_updated bits (MAVLink HIL_SENSOR_UPDATED_FLAGS)
ACCEL_BITS = 0b111
GYRO_BITS = 0b111 << 3
GYRO_Z = 1 << 5
MAG_BITS = 0b111 << 6
MAG_XY = (1 << 6) | (1 << 7)
ABS_PRESSURE = 1 << 9
#: bit 31 (HIL_SENSOR_UPDATED_RESET) on a freewheel step
FREEWHEEL = mavlink.HIL_SENSOR_UPDATED_RESET
#: a jump back in sensor time larger than this (us) is a restarted simulator
RESTART_JUMP_US = 1_000_000
#: thrusters driven through HIL_ACTUATOR_CONTROLS.controls[0:5], as T_bar in [-1, 1]
NUM_THRUSTERS = 5
#: PWM (ArduSub style, RC_CHANNELS_OVERRIDE / SERVO_OUTPUT_RAW): T_bar = (pwm - 1500) / 400
PWM_NEUTRAL = 1500.0
PWM_HALF_RANGE = 400.0
#: PWM values that mean "no value" (RC_CHANNELS_OVERRIDE: 0 and UINT16_MAX)
PWM_UNUSED = (0, 65535)
#: HIL_ACTUATOR_CONTROLS.flags bit 0: lockstep (the simulator waits for this reply)
LOCKSTEP_FLAG = 1
#: the simulator's UDP port (PX4's SITL simulators listen on 4560)
SIM_PORT = 4560
