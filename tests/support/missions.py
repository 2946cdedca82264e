"""Mission references as the autopilot builds them, for tests that check the planning."""
from __future__ import annotations

import numpy as np

from autopilot.mission_items import mission_steps
from autopilot.mission_trajectory import MissionTrajectory, build_mission


def plan_on_clock(items, origin, speed: float, vertical_speed: float, radius: float = 1.0,
                  dequantise: bool = True) -> tuple[MissionTrajectory, object]:
    """(the mission's reference on the clock from its first waypoint, its
    first piece: the WaypointTrajectory through the leading waypoints)."""
    steps = mission_steps(items, origin, (speed, vertical_speed, vertical_speed), radius, dequantise=dequantise)
    first = next(s.p for s in steps.steps if s.p is not None)
    mission = build_mission(steps, [*first, 0.0], from_vehicle=False)
    return mission, mission.pieces[0][1]


def off_legs(p, legs) -> float:
    """Horizontal distance (m) from ``p`` to the nearest of the straight ``legs`` [(a, b), ...]."""
    def distance(a, b):
        ab = b[:2] - a[:2]
        s = np.clip((p[:2] - a[:2]) @ ab / (ab @ ab), 0.0, 1.0)
        return float(np.linalg.norm(a[:2] + s * ab - p[:2]))
    return min(distance(a, b) for a, b in legs)
