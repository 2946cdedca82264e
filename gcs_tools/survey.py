"""QGroundControl's Survey pattern: the lawnmower over a polygon, by QGC's rules.

What a Survey complex item of a ``.plan`` flies, computed from the item's own
fields the way QGroundControl computes it before it uploads
(``SurveyComplexItem::_rebuildTransectsPhase1WorkerSinglePolygon`` and
``TransectStyleComplexItem::_buildAndAppendMissionItems`` in
mavlink/qgroundcontrol, src/MissionManager/):

1. The polygon's vertices go to a local tangent plane at vertex 0 (x east,
   y north; QGC's ``QGCGeo::convertGeoToNed`` is GeographicLib's WGS84
   LocalCartesian, the same plane as :meth:`uuv_core.geodesy.Origin.to_local`).
2. ``angle`` is folded into -90..90 (``_clampGridAngle90``).  Parallel lines
   ``AdjustedFootprintSide`` apart, as long as the bounding box's larger side
   plus 2000 m, start at the box's centre minus half that length and are
   rotated about the centre so that they run along compass heading ``angle``
   (0: north, 90: east).
3. Each line is cut by every polygon edge; the two cut points farthest apart
   make its transect (so a concave polygon is spanned across its notches:
   QGC's code that would split concave polygons is compiled out, and
   ``splitConcavePolygons`` changes nothing).  Fewer than two transects: one
   line through the box's centre.  Transects are turned to the first one's
   direction (Qt's ``QLineF::angle`` within 1 degree).
4. ``entryLocation`` 1 or 3 reverses the order of the transects, 2 or 3 the
   points in each; ``flyAlternateTransects`` flies the even ones, then the
   odd ones back; every second transect is reversed (the lawnmower).
   ``Refly90Degrees`` adds a second pass at ``angle`` + 90, started at the
   end nearest to where the first pass ends.
5. ``TurnAroundDistance`` > 0 extends each transect by that much at both ends
   (extra waypoints); ``HoverAndCapture`` with a trigger distance adds a
   hover point every ``AdjustedFootprintFrontal`` along each transect.
6. Items: a MAV_CMD_NAV_WAYPOINT per point (param1 hold 0, or 4 s at hover
   points; acceptance 0, pass-through 0, yaw NaN) at ``DistanceToSurface``
   in the frame of ``CameraCalc.DistanceMode`` (1 relative:
   GLOBAL_RELATIVE_ALT, 2 absolute: GLOBAL, 4 terrain frame:
   GLOBAL_TERRAIN_ALT).  With a camera (``AdjustedFootprintFrontal`` != 0):
   MAV_CMD_DO_SET_CAM_TRIGG_DIST (distance, 0, 1) after each transect's entry
   point and a stop (0) after its exit point (or, with
   ``CameraTriggerInTurnAround``, one start at the first point of the survey
   and one stop at its last), MAV_CMD_IMAGE_START_CAPTURE after each hover
   point.  QGC writes MAV_CMD_CONDITION_GATE in place of the entry/exit
   waypoints for firmware whose plugin lists that command; here they are
   waypoints.

Differences from QGC: a line that only grazes a vertex (cut twice at one
point by floating-point rounding, which happens when a polygon edge lies on
the grid, as in a rectangle drawn in metres) gives QGC a transect of no
length, two waypoints at one place; here transects under 1 cm are dropped.
Below a millimetre on survey-sized areas: the turnaround and hover points are placed along the transect on the tangent
plane (QGC: Qt's spherical ``atDistanceAndAzimuth``).  Mode 3 (calculated
above terrain) needs terrain heights and is not computed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from uuv_core.geodesy import Origin

__all__ = ["SurveySpec", "Transect", "survey_transects", "survey_points", "survey_item_entries",
           "clamp_grid_angle", "polygon_problem", "FRAME_OF_DISTANCE_MODE", "CAMERA_MANUAL"]

#: CameraCalc.CameraName of QGC's manual camera (no camera specs)
CAMERA_MANUAL = "Manual (no camera specs)"
#: CameraCalc.DistanceMode (QGroundControlQmlGlobal::AltMode) -> the frame QGC writes its items in
FRAME_OF_DISTANCE_MODE = {1: 3, 2: 0, 4: 10}
DISTANCE_MODE_NAMES = {0: "mixed", 1: "relative", 2: "absolute", 3: "calculated above terrain",
                       4: "terrain frame", 5: "none"}
#: TransectStyleComplexItem::_hoverAndCaptureDelaySeconds
HOVER_SECONDS = 4.0
#: transects shorter than this (m) are dropped (a line grazing a vertex)
MIN_TRANSECT = 0.01
#: the most transects one pass may have here (QGC has no limit; this guards against a spacing typo)
MAX_TRANSECTS = 10000

_NAV_WAYPOINT = 16
_DO_SET_CAM_TRIGG_DIST = 206
_IMAGE_START_CAPTURE = 2000
_FRAME_MISSION = 2

# CoordInfo_t types of TransectStyleComplexItem
ENTRY, EXIT, TURNAROUND, HOVER = "entry", "exit", "turnaround", "hover"


@dataclass(frozen=True)
class SurveySpec:
    """A Survey complex item's fields (names as in the .plan)."""

    polygon: tuple[tuple[float, float], ...]   #: (latitude, longitude) vertices, deg
    angle: float = 0.0                         #: transect heading, deg
    spacing: float = 25.0                      #: CameraCalc.AdjustedFootprintSide, m
    altitude: float = 50.0                     #: CameraCalc.DistanceToSurface, m
    distance_mode: int = 1                     #: CameraCalc.DistanceMode
    trigger_distance: float = 0.0              #: CameraCalc.AdjustedFootprintFrontal, m (0: no camera)
    entry_location: int = 0
    fly_alternate: bool = False
    refly_90: bool = False
    turnaround: float = 0.0                    #: TurnAroundDistance, m
    trigger_in_turnaround: bool = True         #: CameraTriggerInTurnAround
    hover_and_capture: bool = False


@dataclass
class Transect:
    points: list  #: [(north, east, kind)] on the plane of polygon vertex 0


def clamp_grid_angle(angle: float) -> float:
    """QGC's ``_clampGridAngle90``: -90..90 (one fold, as QGC does)."""
    if angle > 90.0:
        angle -= 180.0
    elif angle < -90.0:
        angle += 180.0
    return angle


def _plane(spec: SurveySpec) -> Origin:
    lat, lon = spec.polygon[0]
    return Origin(lat, lon, 0.0)


def _polygon_xy(spec: SurveySpec) -> list[tuple[float, float]]:
    """(x east, y north) of the vertices on the plane of vertex 0."""
    plane = _plane(spec)
    out = [(0.0, 0.0)]
    for lat, lon in spec.polygon[1:]:
        n, e, _ = plane.to_local(lat, lon, 0.0)
        out.append((e, n))
    return out


def _segments_cross(p1, p2, p3, p4) -> bool:
    """Proper or touching intersection of segments p1p2 and p3p4."""
    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    def on(a, b, c):
        return min(a[0], b[0]) - 1e-9 <= c[0] <= max(a[0], b[0]) + 1e-9 and \
            min(a[1], b[1]) - 1e-9 <= c[1] <= max(a[1], b[1]) + 1e-9

    d1, d2, d3, d4 = orient(p3, p4, p1), orient(p3, p4, p2), orient(p1, p2, p3), orient(p1, p2, p4)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True
    return any(d == 0 and on(a, b, c) for d, a, b, c in
               ((d1, p3, p4, p1), (d2, p3, p4, p2), (d3, p1, p2, p3), (d4, p1, p2, p4)))


def polygon_problem(polygon) -> str | None:
    """Why ``polygon`` (a .plan's ``polygon``: [[lat, lon], ...]) cannot be
    surveyed, or None.  Needs 3 or more finite vertices in range, no repeated
    neighbours, an area and no crossing edges."""
    if not isinstance(polygon, (list, tuple)):
        return f"polygon is not a list of [latitude, longitude] vertices ({type(polygon).__name__})"
    if len(polygon) < 3:
        return f"polygon has {len(polygon)} vertices, a survey needs at least 3"
    vertices = []
    for i, v in enumerate(polygon):
        if not isinstance(v, (list, tuple)) or len(v) not in (2, 3) or \
                any(isinstance(c, bool) or not isinstance(c, (int, float)) and not hasattr(c, "is_finite")
                    for c in v[:2]):
            return f"polygon vertex {i} is not [latitude, longitude] ({v!r})"
        lat, lon = float(v[0]), float(v[1])
        if not (math.isfinite(lat) and math.isfinite(lon) and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return f"polygon vertex {i} ({lat}, {lon}) is not a latitude, longitude"
        vertices.append((lat, lon))
    spec = SurveySpec(polygon=tuple(vertices))
    xy = _polygon_xy(spec)
    n = len(xy)
    for i in range(n):
        a, b = xy[i], xy[(i + 1) % n]
        if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-3:
            return f"polygon vertices {i} and {(i + 1) % n} are the same point"
    area = 0.5 * sum(xy[i][0] * xy[(i + 1) % n][1] - xy[(i + 1) % n][0] * xy[i][1] for i in range(n))
    if abs(area) < 1e-2:
        return "polygon has no area (its vertices are on one line)"
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbouring edges share a vertex
            if _segments_cross(xy[i], xy[(i + 1) % n], xy[j], xy[(j + 1) % n]):
                return f"polygon edges {i}-{(i + 1) % n} and {j}-{(j + 1) % n} cross"
    return None


# -- Qt's QLineF, as QGC uses it ---------------------------------------------------
def _intersect(l1, l2):
    """QLineF::intersects: (point, bounded) or None when parallel."""
    (p1x, p1y), (p2x, p2y) = l1
    (q1x, q1y), (q2x, q2y) = l2
    ax, ay = p2x - p1x, p2y - p1y
    bx, by = q1x - q2x, q1y - q2y
    cx, cy = p1x - q1x, p1y - q1y
    denominator = ay * bx - ax * by
    if denominator == 0 or not math.isfinite(denominator):
        return None
    reciprocal = 1.0 / denominator
    na = (by * cx - bx * cy) * reciprocal
    point = (p1x + ax * na, p1y + ay * na)
    if na < 0 or na > 1:
        return point, False
    nb = (ax * cy - ay * cx) * reciprocal
    return point, 0 <= nb <= 1


def _qt_angle(line) -> float:
    """QLineF::angle (degrees, 0..360)."""
    (x1, y1), (x2, y2) = line
    theta = math.degrees(math.atan2(-(y2 - y1), x2 - x1))
    theta = theta + 360.0 if theta < 0 else theta
    return 0.0 if math.isclose(theta, 360.0, rel_tol=1e-12) else theta


def _rotate(point, origin, angle):
    """SurveyComplexItem::_rotatePoint."""
    r = math.radians(-angle)
    dx, dy = point[0] - origin[0], point[1] - origin[1]
    return (dx * math.cos(r) - dy * math.sin(r) + origin[0], dx * math.sin(r) + dy * math.cos(r) + origin[1])


def _intersect_with_polygon(lines, polygon):
    result = []
    for line in lines:
        points = []
        for j in range(len(polygon) - 1):
            hit = _intersect(line, (polygon[j], polygon[j + 1]))
            if hit is not None and hit[1] and hit[0] not in points:
                points.append(hit[0])
        if len(points) > 1:
            best, first, second = 0.0, None, None
            for a in points:
                for b in points:
                    d = math.hypot(b[0] - a[0], b[1] - a[1])
                    if d > best:
                        best, first, second = d, a, b
            result.append((first, second))
    return result


def _pass(spec: SurveySpec, xy, refly: bool, previous_end) -> list[list[tuple[float, float, str]]]:
    """One pass of transects: [[(x, y, kind), ...], ...]."""
    angle = clamp_grid_angle(float(spec.angle)) + (90.0 if refly else 0.0)
    spacing = float(spec.spacing)
    polygon = list(xy) + [xy[0]]
    xs, ys = [p[0] for p in polygon], [p[1] for p in polygon]
    centre = ((min(xs) + max(xs)) / 2.0, (min(ys) + max(ys)) / 2.0)
    width = max(max(xs) - min(xs), max(ys) - min(ys)) + 2000.0
    half = width / 2.0
    if width / spacing > MAX_TRANSECTS:
        raise ValueError(f"AdjustedFootprintSide {spacing:g} m gives more than {MAX_TRANSECTS} transects")
    lines = []
    x = centre[0] - half
    x_max = x + width
    while x < x_max:
        lines.append((_rotate((x, centre[1] - half), centre, angle), _rotate((x, centre[1] + half), centre, angle)))
        x += spacing
    cut = _intersect_with_polygon(lines, polygon)
    if len(cut) < 2:
        (a, b) = lines[0]
        mid = ((a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0)
        off = (centre[0] - mid[0], centre[1] - mid[1])
        line = ((a[0] + off[0], a[1] + off[1]), (b[0] + off[0], b[1] + off[1]))
        cut = _intersect_with_polygon([line], polygon)
    # a line grazing a vertex is cut twice at (nearly) one point: a transect of no length,
    # which QGC keeps (two waypoints at one place) and the vehicle refuses; dropped here
    cut = [l for l in cut if math.hypot(l[1][0] - l[0][0], l[1][1] - l[0][1]) >= MIN_TRANSECT]
    if not cut:
        raise ValueError("the polygon gives no transect")
    first_angle = _qt_angle(cut[0])
    transects = [[l[1], l[0]] if abs(_qt_angle(l) - first_angle) > 1.0 else [l[0], l[1]] for l in cut]
    if spec.entry_location in (2, 3):
        transects = [t[::-1] for t in transects]
    if spec.entry_location in (1, 3):
        transects = transects[::-1]
    if refly and previous_end is not None:
        # _optimizeTransectsForShortestDistance (it compares the first three candidates, as QGC does)
        candidates = [transects[0][0], transects[0][-1], transects[-1][0], transects[-1][-1]]
        d = [math.hypot(c[0] - previous_end[0], c[1] - previous_end[1]) for c in candidates]
        best = min(range(3), key=lambda i: (d[i], i))
        if best > 1:
            transects = transects[::-1]
        if best & 1:
            transects = [t[::-1] for t in transects]
    if spec.fly_alternate:
        transects = [t for i, t in enumerate(transects) if not i & 1] + \
                    [transects[i] for i in range(len(transects) - 1, 0, -1) if i & 1]
    transects = [t[::-1] if i & 1 else t for i, t in enumerate(transects)]
    out = []
    for a, b in transects:
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        ux, uy = ((b[0] - a[0]) / length, (b[1] - a[1]) / length) if length > 0 else (0.0, 0.0)
        points = [(a[0], a[1], ENTRY), (b[0], b[1], EXIT)]
        trigger = float(spec.trigger_distance)
        if trigger != 0 and spec.hover_and_capture and trigger < length:
            for i in range(int(math.floor(length / trigger))):
                s = trigger * (i + 1)
                points.insert(1 + i, (a[0] + ux * s, a[1] + uy * s, HOVER))
        if spec.turnaround > 0:
            t = float(spec.turnaround)
            points.insert(0, (a[0] - ux * t, a[1] - uy * t, TURNAROUND))
            points.append((b[0] + ux * t, b[1] + uy * t, TURNAROUND))
        out.append(points)
    return out


def survey_transects(spec: SurveySpec) -> list[Transect]:
    """The transects QGC flies, in order (both passes with Refly90Degrees),
    each a list of (north, east, kind) on the plane of polygon vertex 0."""
    problem = polygon_problem([list(v) for v in spec.polygon])
    if problem:
        raise ValueError(problem)
    if not (math.isfinite(spec.spacing) and spec.spacing > 0):
        raise ValueError(f"transect spacing (AdjustedFootprintSide) {spec.spacing} must be > 0 m")
    if not math.isfinite(spec.angle):
        raise ValueError(f"angle {spec.angle} is not finite")
    if not (math.isfinite(spec.turnaround) and spec.turnaround >= 0):
        raise ValueError(f"TurnAroundDistance {spec.turnaround} must be >= 0 m")
    if not math.isfinite(spec.trigger_distance):
        raise ValueError(f"AdjustedFootprintFrontal {spec.trigger_distance} is not finite")
    xy = _polygon_xy(spec)
    passes = _pass(spec, xy, False, None)
    if spec.refly_90:
        end = passes[-1][-1]
        passes += _pass(spec, xy, True, (end[0], end[1]))
    return [Transect([(y, x, kind) for x, y, kind in t]) for t in passes]


def survey_points(spec: SurveySpec) -> list[tuple[float, float, str]]:
    """(latitude, longitude, kind) of every point of the flight path, in order."""
    plane = _plane(spec)
    out = []
    for transect in survey_transects(spec):
        for n, e, kind in transect.points:
            lat, lon, _ = plane.to_global(n, e, 0.0)
            out.append((lat, lon, kind))
    return out


def survey_item_entries(spec: SurveySpec) -> list[dict]:
    """The mission items QGC builds for the survey, as .plan SimpleItem
    dicts (``command``, ``frame``, ``params`` (7, None for NaN),
    ``autoContinue``), lat/lon as floats in degrees."""
    if spec.distance_mode not in FRAME_OF_DISTANCE_MODE:
        name = DISTANCE_MODE_NAMES.get(spec.distance_mode, "unknown")
        raise ValueError(f"CameraCalc.DistanceMode {spec.distance_mode} ({name}) cannot be computed here "
                         f"(only 1 relative, 2 absolute, 4 terrain frame; mode 3 needs terrain heights)")
    if not math.isfinite(spec.altitude):
        raise ValueError(f"DistanceToSurface {spec.altitude} is not finite")
    frame = FRAME_OF_DISTANCE_MODE[spec.distance_mode]
    points = survey_points(spec)
    trigger = float(spec.trigger_distance)
    camera = trigger != 0
    hover = camera and spec.hover_and_capture
    in_turnaround = bool(spec.trigger_in_turnaround)
    add_first_last = not hover and in_turnaround and camera
    has_turnarounds = spec.turnaround != 0
    out: list[dict] = []

    def waypoint(lat, lon, hold=0.0):
        out.append({"command": _NAV_WAYPOINT, "frame": frame, "autoContinue": True,
                    "params": [hold, 0.0, 0.0, None, lat, lon, float(spec.altitude)]})

    def trigger_distance(distance):
        out.append({"command": _DO_SET_CAM_TRIGG_DIST, "frame": _FRAME_MISSION, "autoContinue": True,
                    "params": [float(distance), 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]})

    def capture():
        out.append({"command": _IMAGE_START_CAPTURE, "frame": _FRAME_MISSION, "autoContinue": True,
                    "params": [0.0, 0.0, 1.0, None, None, None, None]})

    last = len(points) - 1
    for i, (lat, lon, kind) in enumerate(points):
        if kind == TURNAROUND:
            if add_first_last and i in (0, last):
                waypoint(lat, lon)
                trigger_distance(trigger if i == 0 else 0.0)
            else:
                waypoint(lat, lon)
        elif kind == HOVER:
            waypoint(lat, lon, HOVER_SECONDS)
            capture()
        elif kind == ENTRY:
            if hover:
                waypoint(lat, lon, HOVER_SECONDS)
                capture()
            elif camera:
                waypoint(lat, lon)
                trigger_distance(trigger)
            else:
                waypoint(lat, lon)
        else:  # EXIT
            if hover:
                waypoint(lat, lon, HOVER_SECONDS)
                capture()
            elif camera and add_first_last and not has_turnarounds and i == last:
                waypoint(lat, lon)
                trigger_distance(0.0)
            elif camera and in_turnaround:
                waypoint(lat, lon)
            elif camera:
                waypoint(lat, lon)
                trigger_distance(0.0)
            else:
                waypoint(lat, lon)
    return out


def distance_outside(polygon_latlon, lat: float, lon: float) -> float:
    """How far (m) the point lies outside the polygon (0 inside), on the plane of vertex 0."""
    spec = SurveySpec(polygon=tuple(polygon_latlon))
    xy = _polygon_xy(spec)
    n0, e0, _ = _plane(spec).to_local(lat, lon, 0.0)
    px, py = e0, n0
    inside = False
    best = math.inf
    for i in range(len(xy)):
        (ax, ay), (bx, by) = xy[i], xy[(i + 1) % len(xy)]
        if (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
            inside = not inside
        dx, dy = bx - ax, by - ay
        t = max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy)))
        best = min(best, math.hypot(ax + t * dx - px, ay + t * dy - py))
    return 0.0 if inside else best


def distance_to_polyline(polyline_latlon, lat: float, lon: float) -> float:
    """Distance (m) from the point to the polyline, on the plane of its vertex 0."""
    plane = Origin(polyline_latlon[0][0], polyline_latlon[0][1], 0.0)
    xy = [(plane.to_local(a, b, 0.0)[1], plane.to_local(a, b, 0.0)[0]) for a, b in polyline_latlon]
    n0, e0, _ = plane.to_local(lat, lon, 0.0)
    best = math.inf
    for (ax, ay), (bx, by) in zip(xy, xy[1:]):
        dx, dy = bx - ax, by - ay
        den = dx * dx + dy * dy
        t = 0.0 if den == 0 else max(0.0, min(1.0, ((e0 - ax) * dx + (n0 - ay) * dy) / den))
        best = min(best, math.hypot(ax + t * dx - e0, ay + t * dy - n0))
    return best
