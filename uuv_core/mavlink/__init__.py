"""The wire contract: what the three programs agree on over MAVLink.

- :mod:`.link`: pymavlink (MAVLink 2, common dialect) and the UDP link helpers;
- :mod:`.modes`: the flight modes and their PX4 / ArduSub custom-mode numbers;
- :mod:`.ctrl`: the layout of the controller's DEBUG_FLOAT_ARRAY ``CTRL``;
- :mod:`.mission`: the mission item (MISSION_ITEM_INT) and the mission
  protocol's timeouts;
- :mod:`.hil`: the simulator link's flags and encodings (the freewheel mark);
- :mod:`.protocol`: identities, ports, message ids and rates both ends use;
- :mod:`.fields`: reading a received message's fields (char[] text, finite numbers).

Nothing here knows the vehicle's dynamics or control; the autopilot, the
simulator and the ground station import it, never each other.
"""
from .link import mavlink, mavutil  # noqa: F401

__all__ = ["mavlink", "mavutil"]
