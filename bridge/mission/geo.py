"""Geography and frames: WGS84 geodetic <-> mission ENU, ENU <-> NED, and vehicle local frames.

The mission frame is the topocentric (local tangent plane) East-North-Up frame at the
mission's origin, computed with pyproj as geodetic -> geocentric (``+proj=cart``) ->
topocentric (``+proj=topocentric``) on the WGS84 ellipsoid: no flat-earth shortcut, so it
holds at high latitude and across the antimeridian.

Each PX4 vehicle reports its local position in NED metres about its *own* home, a different
origin (and a slightly different tangent plane) for every vehicle. `VehicleFrame` places
that frame in the mission frame: the home's mission-ENU position plus the rotation between
the two tangent planes (not only an offset; over 1 km the planes differ by ~9 arc-seconds,
which is ~4 cm of horizontal error per km of altitude difference or offset if ignored).

Heights: `alt_amsl_m` values are used as heights above the WGS84 ellipsoid. The geoid
undulation is nearly constant over one site, so it shifts the origin and every vehicle
alike and cancels in the mission frame; the planner only uses east and north.

Note on PX4: PX4 maps latitude/longitude to its local x/y with an azimuthal equidistant
projection about home and uses altitude for z, where this module uses the tangent plane.
The horizontal difference is below 1 mm within 1 km of home; z differs by the Earth's
curvature drop (d^2 / 2R, ~8 cm at 1 km). Where it matters, use the global position
(`MissionFrame.geodetic_to_enu`) rather than the local one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import Transformer

from bridge.errors import GeographyError

__all__ = [
    "WGS84_A_M",
    "WGS84_F",
    "GeodeticPoint",
    "MissionFrame",
    "VehicleFrame",
    "enu_to_ned",
    "ned_to_enu",
    "rotation_enu_from_ecef",
    "check_latlon",
    "geodetic_centroid",
]

#: WGS84 semi-major axis, metres, and flattening (for the closed-form rotations).
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563


def check_latlon(lat_deg: float, lon_deg: float, *, what: str = "position") -> None:
    """Raise GeographyError unless -90 <= lat <= 90 and -180 <= lon <= 180 (finite)."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        raise GeographyError(f"{what}: latitude and longitude must be finite")
    if not -90.0 <= lat_deg <= 90.0:
        raise GeographyError(f"{what}: latitude {lat_deg} is outside [-90, 90]")
    if not -180.0 <= lon_deg <= 180.0:
        raise GeographyError(f"{what}: longitude {lon_deg} is outside [-180, 180]")


@dataclass(frozen=True)
class GeodeticPoint:
    """A WGS84 position."""

    lat_deg: float
    """Geodetic latitude, degrees, north positive."""
    lon_deg: float
    """Longitude, degrees, east positive, in [-180, 180]."""
    alt_amsl_m: float = 0.0
    """Altitude above mean sea level, metres (used as ellipsoidal height, see module notes)."""

    def __post_init__(self) -> None:
        check_latlon(self.lat_deg, self.lon_deg, what="geodetic point")
        if not math.isfinite(self.alt_amsl_m):
            raise GeographyError("geodetic point: altitude must be finite")


def rotation_enu_from_ecef(lat_deg: float, lon_deg: float) -> NDArray[np.float64]:
    """The 3x3 rotation taking ECEF vectors to the ENU axes of the tangent plane at (lat, lon)."""
    phi = math.radians(lat_deg)
    lam = math.radians(lon_deg)
    sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
    return np.array(
        [
            [-sl, cl, 0.0],
            [-sp * cl, -sp * sl, cp],
            [cp * cl, cp * sl, sp],
        ]
    )


def ned_to_enu(vec_ned: ArrayLike) -> NDArray[np.float64]:
    """NED -> ENU for positions or velocities, shape (..., 3) or (..., 2) (horizontal only)."""
    v = np.asarray(vec_ned, dtype=float)
    if v.shape[-1] == 3:
        return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)
    if v.shape[-1] == 2:
        return np.stack([v[..., 1], v[..., 0]], axis=-1)
    raise ValueError(f"expected a last axis of 2 or 3, got shape {v.shape}")


def enu_to_ned(vec_enu: ArrayLike) -> NDArray[np.float64]:
    """ENU -> NED for positions or velocities, shape (..., 3) or (..., 2) (horizontal only)."""
    # The map is its own inverse: swap the horizontal axes, negate the vertical one.
    return ned_to_enu(vec_enu)


def _pipeline(origin: GeodeticPoint) -> str:
    return (
        "+proj=pipeline"
        " +step +proj=unitconvert +xy_in=deg +xy_out=rad"
        " +step +proj=cart +ellps=WGS84"
        f" +step +proj=topocentric +ellps=WGS84 +lat_0={origin.lat_deg!r}"
        f" +lon_0={origin.lon_deg!r} +h_0={origin.alt_amsl_m!r}"
    )


def _as_points(pos: ArrayLike, width: int, what: str) -> NDArray[np.float64]:
    arr = np.asarray(pos, dtype=float)
    if arr.shape[-1:] != (width,):
        raise ValueError(f"{what}: expected a last axis of {width}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeographyError(f"{what}: coordinates must be finite")
    return arr


@dataclass(frozen=True)
class MissionFrame:
    """The mission's topocentric ENU frame at `origin` (WGS84)."""

    origin: GeodeticPoint
    _transformer: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # pyproj's Transformer is built once per frame; the dataclass stays a value
        # (compared and printed by its origin only).
        object.__setattr__(self, "_transformer", Transformer.from_pipeline(_pipeline(self.origin)))

    @classmethod
    def at(cls, lat_deg: float, lon_deg: float, alt_amsl_m: float = 0.0) -> MissionFrame:
        """The frame with its origin at (lat, lon, alt)."""
        return cls(GeodeticPoint(lat_deg, lon_deg, alt_amsl_m))

    @property
    def rotation_enu_from_ecef(self) -> NDArray[np.float64]:
        """Rotation from ECEF axes to this frame's ENU axes, (3, 3)."""
        return rotation_enu_from_ecef(self.origin.lat_deg, self.origin.lon_deg)

    def geodetic_to_enu(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_amsl_m: ArrayLike = 0.0
    ) -> NDArray[np.float64]:
        """Geodetic position(s) -> mission ENU metres, shape (..., 3) (east, north, up)."""
        lat = np.asarray(lat_deg, dtype=float)
        lon = np.asarray(lon_deg, dtype=float)
        alt = np.broadcast_to(np.asarray(alt_amsl_m, dtype=float), np.broadcast_shapes(lat.shape, lon.shape))
        if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon)) and np.all(np.isfinite(alt))):
            raise GeographyError("geodetic coordinates must be finite")
        if np.any(np.abs(lat) > 90.0) or np.any(np.abs(lon) > 180.0):
            raise GeographyError("latitude must be in [-90, 90] and longitude in [-180, 180]")
        e, n, u = self._transformer.transform(lon, lat, alt)
        return np.stack(np.broadcast_arrays(np.asarray(e), np.asarray(n), np.asarray(u)), axis=-1)

    def point_to_enu_m(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
        """One geodetic point -> mission ENU metres (east, north, up), the same transform as
        `geodetic_to_enu` for one point at a thirtieth of its cost (about 1 us against 28):
        pyproj takes Python floats without arrays, for the traffic intake's one report at a time.
        The caller has checked the point (finite, on the globe); a non-finite one comes back non-finite."""
        e, n, u = self._transformer.transform(lon_deg, lat_deg, alt_amsl_m)
        return (float(e), float(n), float(u))

    def latlon_to_enu(self, latlon_deg: ArrayLike, *, alt_amsl_m: float | None = None) -> NDArray[np.float64]:
        """``[[lat, lon], ...]`` -> horizontal mission ENU metres ``(n, 2)``.

        Points are taken at `alt_amsl_m` (default: the origin's altitude), so a polygon
        given in degrees lands on the tangent plane at the origin's height.
        """
        pts = _as_points(latlon_deg, 2, "latlon_deg")
        alt = self.origin.alt_amsl_m if alt_amsl_m is None else alt_amsl_m
        return self.geodetic_to_enu(pts[..., 0], pts[..., 1], alt)[..., :2]

    def enu_to_geodetic(self, pos_enu_m: ArrayLike) -> NDArray[np.float64]:
        """Mission ENU metres (..., 3) -> ``(..., 3)`` of (lat_deg, lon_deg, alt_amsl_m).

        A (..., 2) input is taken at up = 0 (the origin's tangent plane).
        """
        pos = np.asarray(pos_enu_m, dtype=float)
        if pos.shape[-1:] == (2,):
            pos = np.concatenate([pos, np.zeros(pos.shape[:-1] + (1,))], axis=-1)
        pos = _as_points(pos, 3, "pos_enu_m")
        lon, lat, alt = self._transformer.transform(pos[..., 0], pos[..., 1], pos[..., 2], direction="INVERSE")
        lon = (np.asarray(lon) + 180.0) % 360.0 - 180.0  # keep longitudes in [-180, 180)
        return np.stack(np.broadcast_arrays(np.asarray(lat), lon, np.asarray(alt)), axis=-1)


@dataclass(frozen=True)
class VehicleFrame:
    """A vehicle's local NED frame (PX4's, about its home) placed in the mission frame.

    ``mission_enu = home_enu_m + rot_mission_from_local @ ned_to_enu(local_ned)``.
    """

    home: GeodeticPoint
    """The vehicle's home (local frame origin)."""
    mission_frame: MissionFrame
    home_enu_m: NDArray[np.float64]
    """The home's position in the mission frame, metres (3,) (east, north, up)."""
    rot_mission_from_local: NDArray[np.float64]
    """Rotation from the home's tangent-plane ENU axes to the mission ENU axes, (3, 3)."""

    @classmethod
    def from_home(cls, lat_deg: float, lon_deg: float, alt_amsl_m: float, mission_frame: MissionFrame) -> VehicleFrame:
        """The local frame of a vehicle whose home is at (lat, lon, alt_amsl)."""
        home = GeodeticPoint(lat_deg, lon_deg, alt_amsl_m)
        home_enu = mission_frame.geodetic_to_enu(lat_deg, lon_deg, alt_amsl_m)
        rot = mission_frame.rotation_enu_from_ecef @ rotation_enu_from_ecef(lat_deg, lon_deg).T
        home_enu.setflags(write=False)
        rot.setflags(write=False)
        return cls(home=home, mission_frame=mission_frame, home_enu_m=home_enu, rot_mission_from_local=rot)

    def local_ned_to_mission_enu(self, pos_ned_m: ArrayLike) -> NDArray[np.float64]:
        """Local NED position(s) (..., 3) -> mission ENU metres (..., 3)."""
        local_enu = ned_to_enu(_as_points(pos_ned_m, 3, "pos_ned_m"))
        pos_enu_m: NDArray[np.float64] = self.home_enu_m + local_enu @ self.rot_mission_from_local.T
        return pos_enu_m

    def mission_enu_to_local_ned(self, pos_enu_m: ArrayLike) -> NDArray[np.float64]:
        """Mission ENU position(s) (..., 3) -> local NED metres (..., 3)."""
        rel = _as_points(pos_enu_m, 3, "pos_enu_m") - self.home_enu_m
        return enu_to_ned(rel @ self.rot_mission_from_local)

    def local_ned_vel_to_mission_enu(self, vel_ned_m_s: ArrayLike) -> NDArray[np.float64]:
        """Local NED velocity (..., 3) -> mission ENU velocity (..., 3), m/s (rotation only)."""
        vel_enu_m_s: NDArray[np.float64] = (
            ned_to_enu(_as_points(vel_ned_m_s, 3, "vel_ned_m_s")) @ self.rot_mission_from_local.T
        )
        return vel_enu_m_s

    def mission_enu_vel_to_local_ned(self, vel_enu_m_s: ArrayLike) -> NDArray[np.float64]:
        """Mission ENU velocity (..., 3) -> local NED velocity (..., 3), m/s (rotation only)."""
        return enu_to_ned(_as_points(vel_enu_m_s, 3, "vel_enu_m_s") @ self.rot_mission_from_local)


def _ecef_unit(lat_deg: NDArray[np.float64], lon_deg: NDArray[np.float64]) -> NDArray[np.float64]:
    phi = np.radians(lat_deg)
    lam = np.radians(lon_deg)
    return np.stack([np.cos(phi) * np.cos(lam), np.cos(phi) * np.sin(lam), np.sin(phi)], axis=-1)


def geodetic_centroid(latlon_deg: ArrayLike, *, alt_amsl_m: float = 0.0) -> GeodeticPoint:
    """The area centroid of a small geodetic polygon ``[[lat, lon], ...]`` (n, 2).

    A provisional origin is taken from the mean of the vertices' unit vectors (so it works
    across the antimeridian), the polygon is projected to that tangent plane, and its
    planar area centroid is mapped back to latitude and longitude.
    """
    pts = _as_points(latlon_deg, 2, "latlon_deg")
    if pts.ndim != 2 or len(pts) < 1:
        raise ValueError("latlon_deg must be (n, 2) with n >= 1")
    for lat, lon in pts:
        check_latlon(float(lat), float(lon), what="area vertex")
    mean = _ecef_unit(pts[:, 0], pts[:, 1]).mean(axis=0)
    norm = float(np.linalg.norm(mean))
    if norm < 1e-9:
        raise GeographyError("area vertices are spread around the globe; no centroid")
    mean /= norm
    lat0 = math.degrees(math.asin(max(-1.0, min(1.0, mean[2]))))
    lon0 = math.degrees(math.atan2(mean[1], mean[0]))
    provisional = MissionFrame.at(lat0, lon0, alt_amsl_m)
    xy = provisional.latlon_to_enu(pts)
    centroid_xy = _polygon_centroid(xy)
    lat, lon, _ = provisional.enu_to_geodetic(np.array([centroid_xy[0], centroid_xy[1], 0.0]))
    return GeodeticPoint(float(lat), float(lon), alt_amsl_m)


def _polygon_centroid(xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Area centroid of a simple polygon (k, 2); the vertex mean if it is degenerate."""
    x, y = xy[:, 0], xy[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area2 = cross.sum()
    if abs(area2) < 1e-12:
        mean: NDArray[np.float64] = xy.mean(axis=0)
        return mean
    centroid: NDArray[np.float64] = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (3.0 * area2)
    return centroid
