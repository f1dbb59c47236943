"""PX4 v1.17's geofence (src/modules/navigator/geofence.cpp and GeofenceBreachAvoidance): the
stored fence items turned into areas, and the test of a position against them and against
GF_MAX_HOR_DIST / GF_MAX_VER_DIST. Pure: positions in, verdicts out.

What PX4 does and this does too:
- areas are read in item order: a polygon is `vertex_count` consecutive items starting at its
  first vertex (the first vertex's count is the one used; the others' are not checked), a circle
  is one item. An area that does not contain home (an exclusion that does) is discarded ("Geofence
  invalid, doesn't contain Home position"), and so is one that would not contain the vehicle when
  it is flying and GF_ACTION is not 0. Once a circle has been read, PX4's loader steps through
  every later polygon one item at a time, as for a circle (its `is_circle_area` flag is never
  reset), so each later vertex starts a polygon of its own: so does this one (upload circles last);
- a position passes when it is inside every inclusion area and outside every exclusion area
  (all inclusions at once, not any one of them); the polygon test is PNPOLY on latitude and
  longitude in degrees, the circle test a local projection about the first position checked;
- GF_PREDICT = 1 tests the point the vehicle would brake to (VelocitySmoothing from the current
  speed with MPC_ACC_HOR_MAX of acceleration still on, MPC_ACC_HOR and MPC_JERK_AUTO to stop,
  plus one check interval at the current speed), `computeBrakingDistanceMultirotor`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from sitl.mission_store import CIRCLE_CMDS, POLYGON_CMDS, Cmd, StoredItem

#: PX4's navigator checks the fence when more than this has passed since the last check (s).
CHECK_INTERVAL_S = 0.2
EARTH_RADIUS_M = 6_371_000.0
#: Time step of the braking-distance integration (s).
_BRAKE_DT_S = 0.002


@dataclass(frozen=True)
class Area:
    """One fence area: a polygon (vertices as (lat, lon) in degrees) or a circle."""

    command: int
    vertices_deg: tuple[tuple[float, float], ...]
    """Polygon vertices (lat, lon), degrees; a circle's centre alone."""
    radius_m: float = 0.0

    @property
    def is_circle(self) -> bool:
        return self.command in CIRCLE_CMDS

    @property
    def is_inclusion(self) -> bool:
        return self.command in (Cmd.POLYGON_INCLUSION, Cmd.CIRCLE_INCLUSION)


@dataclass(frozen=True)
class Breach:
    """What one check found (PX4's geofence_result flags)."""

    max_dist: bool = False
    """Farther than GF_MAX_HOR_DIST from home."""
    max_alt: bool = False
    """Higher than GF_MAX_VER_DIST above home."""
    custom_fence: bool = False
    """Outside an inclusion area or inside an exclusion area."""

    @property
    def any(self) -> bool:
        return self.max_dist or self.max_alt or self.custom_fence

    def texts(self) -> list[str]:
        """PX4's messages for it (commander's geofenceCheck)."""
        out = []
        if self.max_dist:
            out.append("Geofence violation: exceeding maximum distance to Home")
        if self.max_alt:
            out.append("Geofence violation: exceeding maximum altitude above Home")
        if self.custom_fence:
            out.append("Geofence violation: approaching or outside geofence")
        return out


class Projection:
    """PX4's MapProjection (azimuthal equidistant) about a reference point (degrees)."""

    def __init__(self, lat_deg: float, lon_deg: float) -> None:
        self.lat0_rad = math.radians(lat_deg)
        self.lon0_rad = math.radians(lon_deg)

    def project(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(x north, y east) in m."""
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_d_lon = math.cos(lon - self.lon0_rad)
        arg = math.sin(self.lat0_rad) * sin_lat + math.cos(self.lat0_rad) * cos_lat * cos_d_lon
        arg = max(-1.0, min(1.0, arg))
        c = math.acos(arg)
        k = c / math.sin(c) if abs(c) > 0 else 1.0
        x = k * (math.cos(self.lat0_rad) * sin_lat - math.sin(self.lat0_rad) * cos_lat * cos_d_lon) * EARTH_RADIUS_M
        y = k * cos_lat * math.sin(lon - self.lon0_rad) * EARTH_RADIUS_M
        return x, y


def inside_polygon(vertices_deg: Sequence[tuple[float, float]], lat_deg: float, lon_deg: float) -> bool:
    """PNPOLY (W. R. Franklin) on (lat, lon) degrees, as PX4's `insidePolygon`."""
    inside = False
    n = len(vertices_deg)
    j = n - 1
    for i in range(n):
        lat_i, lon_i = vertices_deg[i]
        lat_j, lon_j = vertices_deg[j]
        if (lon_i >= lon_deg) != (lon_j >= lon_deg) and (
            lat_deg <= (lat_j - lat_i) * (lon_deg - lon_i) / (lon_j - lon_i) + lat_i
        ):
            inside = not inside
        j = i
    return inside


def distance_m(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> float:
    """Great-circle distance (PX4's get_distance_to_next_waypoint), m."""
    lat1, lat2 = math.radians(lat1_deg), math.radians(lat2_deg)
    d_lat, d_lon = lat2 - lat1, math.radians(lon2_deg - lon1_deg)
    a = math.sin(d_lat / 2) ** 2 + math.sin(d_lon / 2) ** 2 * math.cos(lat1) * math.cos(lat2)
    return 2.0 * math.atan2(math.sqrt(a), math.sqrt(1.0 - a)) * EARTH_RADIUS_M


def waypoint_from_bearing(lat_deg: float, lon_deg: float, bearing_rad: float, dist_m: float) -> tuple[float, float]:
    """PX4's waypoint_from_heading_and_distance (a negative distance goes the other way)."""
    if dist_m < 0:
        dist_m, bearing_rad = -dist_m, bearing_rad + math.pi
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    d = dist_m / EARTH_RADIUS_M
    lat2 = math.asin(math.sin(lat) * math.cos(d) + math.cos(lat) * math.sin(d) * math.cos(bearing_rad))
    lon2 = lon + math.atan2(
        math.sin(bearing_rad) * math.sin(d) * math.cos(lat), math.cos(d) - math.sin(lat) * math.sin(lat2)
    )
    return math.degrees(lat2), math.degrees(lon2)


def braking_distance_m(speed_m_s: float, *, accel_delay_m_s2: float, accel_m_s2: float, jerk_m_s3: float) -> float:
    """How far a jerk-limited stop from `speed_m_s` goes, starting with `accel_delay_m_s2` of
    acceleration still on (PX4's VelocitySmoothing as `computeBrakingDistanceMultirotor` sets it
    up; integrated here at 2 ms: the time-optimal profile, jerk down to -accel, hold, jerk up)."""
    v, a, x = speed_m_s, accel_delay_m_s2, 0.0
    dt = _BRAKE_DT_S
    for _ in range(200_000):
        # Ramping the deceleration back to zero from `a` < 0 sheds a^2 / (2 j) of speed.
        if a < 0 and v <= a * a / (2.0 * jerk_m_s3):
            a = min(0.0, a + jerk_m_s3 * dt)
        else:
            a = max(-accel_m_s2, a - jerk_m_s3 * dt)
        v += a * dt
        if v <= 0.0:
            break
        x += v * dt
    return x


class Geofence:
    """The fence PX4's navigator holds: areas loaded from the stored fence items, and the check."""

    def __init__(self) -> None:
        self.areas: tuple[Area, ...] = ()
        self._projection: Projection | None = None

    def load(
        self,
        items: Sequence[StoredItem],
        *,
        home_deg: tuple[float, float],
        position_deg: tuple[float, float] | None,
        text: Callable[[str], None],
    ) -> None:
        """PX4's `_updateFence`: `position_deg` is the vehicle's when it is flying and
        GF_ACTION is not 0 (an area must contain it too), else None."""
        areas: list[Area] = []
        is_circle_area = False  # never reset, as in PX4's loader (see the module docstring)
        seq = 0
        while seq < len(items):
            item = items[seq]
            if item.command in CIRCLE_CMDS:
                is_circle_area = True
            if item.command not in CIRCLE_CMDS | POLYGON_CMDS:
                seq += 1  # a return point, or an item PX4 does not handle
                continue
            if not is_circle_area and item.vertex_count == 0:
                seq += 1
                continue
            if item.command in CIRCLE_CMDS:
                area = Area(item.command, ((item.lat_e7 / 1e7, item.lon_e7 / 1e7),), item.radius_m)
                seq += 1
            elif is_circle_area:
                # PX4 steps one item, as for a circle, but the union keeps the vertex count: each
                # vertex starts a polygon of that many items (as far as the list goes).
                vertices = items[seq : seq + item.vertex_count]
                area = Area(item.command, tuple((v.lat_e7 / 1e7, v.lon_e7 / 1e7) for v in vertices))
                seq += 1
            else:
                vertices = items[seq : seq + item.vertex_count]
                area = Area(item.command, tuple((v.lat_e7 / 1e7, v.lon_e7 / 1e7) for v in vertices))
                seq += item.vertex_count
            home_ok = self._passes(area, *home_deg)
            if not home_ok:
                text("Geofence invalid, doesn't contain Home position")
            position_ok = position_deg is None or self._passes(area, *position_deg)
            if not position_ok:
                text("Geofence invalid, doesn't contain current vehicle position")
            if home_ok and position_ok:
                areas.append(area)
        self.areas = tuple(areas)

    def _inside(self, area: Area, lat_deg: float, lon_deg: float) -> bool:
        if area.is_circle:
            if self._projection is None:
                self._projection = Projection(lat_deg, lon_deg)
            x1, y1 = self._projection.project(lat_deg, lon_deg)
            x2, y2 = self._projection.project(*area.vertices_deg[0])
            return (x1 - x2) ** 2 + (y1 - y2) ** 2 < area.radius_m**2
        return inside_polygon(area.vertices_deg, lat_deg, lon_deg)

    def _passes(self, area: Area, lat_deg: float, lon_deg: float) -> bool:
        inside = self._inside(area, lat_deg, lon_deg)
        return inside if area.is_inclusion else not inside

    def inside_areas(self, lat_deg: float, lon_deg: float) -> bool:
        """PX4's `isInsidePolygonOrCircle` (an empty fence passes everything)."""
        return all(self._passes(a, lat_deg, lon_deg) for a in self.areas)

    def check(
        self,
        lat_deg: float,
        lon_deg: float,
        alt_amsl_m: float,
        *,
        home: tuple[float, float, float],
        max_hor_dist_m: float,
        max_ver_dist_m: float,
    ) -> Breach:
        """The three tests of `Navigator::geofence_breach_check` at one point."""
        max_dist = max_hor_dist_m > 1e-6 and not distance_m(lat_deg, lon_deg, home[0], home[1]) < max_hor_dist_m
        max_alt = max_ver_dist_m > 1e-6 and not alt_amsl_m - home[2] < max_ver_dist_m
        return Breach(max_dist=max_dist, max_alt=max_alt, custom_fence=not self.inside_areas(lat_deg, lon_deg))
