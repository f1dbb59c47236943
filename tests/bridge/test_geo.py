"""Geodetic <-> mission ENU, ENU <-> NED and vehicle local frames, against ECEF math written out here."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.errors import GeographyError
from bridge.mission.geo import (
    GeodeticPoint,
    MissionFrame,
    VehicleFrame,
    enu_to_ned,
    geodetic_centroid,
    ned_to_enu,
)

# --- An independent WGS84 computation (textbook formulas, no pyproj) -------------------
A_M = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)


def ecef_from_geodetic(lat_deg: float, lon_deg: float, h_m: float) -> np.ndarray:
    phi, lam = math.radians(lat_deg), math.radians(lon_deg)
    n = A_M / math.sqrt(1.0 - E2 * math.sin(phi) ** 2)
    return np.array(
        [
            (n + h_m) * math.cos(phi) * math.cos(lam),
            (n + h_m) * math.cos(phi) * math.sin(lam),
            (n * (1.0 - E2) + h_m) * math.sin(phi),
        ]
    )


def enu_rows(lat_deg: float, lon_deg: float) -> np.ndarray:
    """Rows are the east, north, up unit vectors in ECEF."""
    phi, lam = math.radians(lat_deg), math.radians(lon_deg)
    east = [-math.sin(lam), math.cos(lam), 0.0]
    north = [-math.sin(phi) * math.cos(lam), -math.sin(phi) * math.sin(lam), math.cos(phi)]
    up = [math.cos(phi) * math.cos(lam), math.cos(phi) * math.sin(lam), math.sin(phi)]
    return np.array([east, north, up])


def enu_independent(origin: tuple[float, float, float], point: tuple[float, float, float]) -> np.ndarray:
    return enu_rows(origin[0], origin[1]) @ (ecef_from_geodetic(*point) - ecef_from_geodetic(*origin))


# Sites: mid-latitude, Svalbard (78 N), southern hemisphere, equator, both sides of the antimeridian.
SITES = [
    (45.5, -73.6, 30.0),
    (78.22, 15.65, 10.0),
    (-33.92, 18.42, 5.0),
    (0.0, 0.0, 0.0),
    (-16.8, 179.99, 2.0),
    (-16.8, -179.99, 2.0),
    (64.0, -21.9, 100.0),
]


@pytest.mark.parametrize("origin", SITES)
def test_geodetic_to_enu_matches_written_out_ecef_math(origin: tuple[float, float, float]) -> None:
    frame = MissionFrame.at(*origin)
    lat0, lon0, h0 = origin
    # Points a few km away in every direction, including across the antimeridian when near it.
    offsets = [(0.01, 0.0, 0.0), (0.0, 0.02, 5.0), (-0.05, -0.03, 50.0), (0.1, 0.1, -3.0), (0.0, -0.02, 0.0)]
    for dlat, dlon, dh in offsets:
        lat, lon = lat0 + dlat, lon0 + dlon
        lon = (lon + 180.0) % 360.0 - 180.0
        got = frame.geodetic_to_enu(lat, lon, h0 + dh)
        want = enu_independent(origin, (lat, lon, h0 + dh))
        assert np.allclose(got, want, atol=1e-6), (origin, lat, lon, got, want)


def test_antimeridian_neighbours_are_close_and_east_is_east() -> None:
    frame = MissionFrame.at(-16.8, 179.999, 0.0)
    west = frame.geodetic_to_enu(-16.8, 179.99, 0.0)
    east = frame.geodetic_to_enu(-16.8, -179.99, 0.0)
    # 0.02 deg of longitude at 16.8 S is ~2.13 km: the two points straddle the origin.
    assert west[0] < 0.0 < east[0]
    assert east[0] - west[0] == pytest.approx(
        float(np.linalg.norm(ecef_from_geodetic(-16.8, -179.99, 0) - ecef_from_geodetic(-16.8, 179.99, 0))),
        rel=1e-6,
    )


@settings(deadline=None, max_examples=60)
@given(
    site=st.sampled_from(SITES),
    r_m=st.floats(0.0, 20_000.0),
    bearing_rad=st.floats(0.0, 2 * math.pi),
    up_m=st.floats(-200.0, 3000.0),
)
def test_enu_geodetic_round_trip_below_1_mm_within_20_km(
    site: tuple[float, float, float], r_m: float, bearing_rad: float, up_m: float
) -> None:
    frame = MissionFrame.at(*site)
    pos = np.array([r_m * math.sin(bearing_rad), r_m * math.cos(bearing_rad), up_m])
    lat, lon, alt = frame.enu_to_geodetic(pos)
    assert -180.0 <= lon < 180.0
    back = frame.geodetic_to_enu(lat, lon, alt)
    assert np.linalg.norm(back - pos) < 1e-3
    # And against the independent math: the geodetic point really is at `pos`.
    assert np.linalg.norm(enu_independent(site, (float(lat), float(lon), float(alt))) - pos) < 1e-3


def test_arrays_convert_elementwise() -> None:
    frame = MissionFrame.at(45.5, -73.6, 30.0)
    latlon = np.array([[45.5, -73.6], [45.51, -73.6], [45.5, -73.59]])
    enu = frame.latlon_to_enu(latlon)
    assert enu.shape == (3, 2)
    assert np.allclose(enu[0], 0.0, atol=1e-9)
    assert enu[1, 1] == pytest.approx(1111.9, rel=2e-3)  # 0.01 deg of latitude
    assert enu[2, 0] == pytest.approx(779.9, rel=3e-3)  # 0.01 deg of longitude at 45.5 N
    geo = frame.enu_to_geodetic(enu)
    assert np.allclose(geo[:, :2], latlon, atol=1e-10)


def test_out_of_range_coordinates_are_geography_errors() -> None:
    frame = MissionFrame.at(45.5, -73.6)
    with pytest.raises(GeographyError):
        frame.geodetic_to_enu(91.0, 0.0)
    with pytest.raises(GeographyError):
        frame.geodetic_to_enu(0.0, 181.0)
    with pytest.raises(GeographyError):
        GeodeticPoint(-73.6, 245.5)
    with pytest.raises(GeographyError):
        frame.geodetic_to_enu(float("nan"), 0.0)


def test_enu_ned_swap_axes_and_invert() -> None:
    v = np.array([[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]])
    assert np.array_equal(enu_to_ned(v), [[2.0, 1.0, -3.0], [5.0, -4.0, 6.0]])
    assert np.array_equal(ned_to_enu(enu_to_ned(v)), v)
    assert np.array_equal(enu_to_ned([1.0, 2.0]), [2.0, 1.0])


@pytest.mark.parametrize("origin", SITES)
def test_vehicle_local_ned_lands_where_the_ecef_math_puts_it(origin: tuple[float, float, float]) -> None:
    frame = MissionFrame.at(*origin)
    lat0, lon0, h0 = origin
    home = (lat0 + 0.004, ((lon0 - 0.006 + 180.0) % 360.0) - 180.0, h0 + 12.0)
    vf = VehicleFrame.from_home(*home, frame)
    local_ned = np.array([[120.0, -80.0, -25.0], [0.0, 0.0, 0.0], [-900.0, 1500.0, -300.0]])
    # Independent: local tangent ENU at home -> ECEF -> mission ENU.
    home_ecef = ecef_from_geodetic(*home)
    want = []
    for p in local_ned:
        local_enu = np.array([p[1], p[0], -p[2]])
        ecef = home_ecef + enu_rows(home[0], home[1]).T @ local_enu
        want.append(enu_rows(lat0, lon0) @ (ecef - ecef_from_geodetic(*origin)))
    got = vf.local_ned_to_mission_enu(local_ned)
    assert np.allclose(got, np.array(want), atol=1e-4)
    assert np.allclose(vf.mission_enu_to_local_ned(got), local_ned, atol=1e-9)


def test_vehicle_frame_rotates_velocities_between_tangent_planes() -> None:
    frame = MissionFrame.at(78.22, 15.65, 0.0)
    # A home 10 km east at 78 N: its north axis is turned by ~0.44 deg from the mission's.
    vf = VehicleFrame.from_home(78.22, 16.09, 0.0, frame)
    vel_ned = np.array([3.0, 0.0, 0.0])  # due north in the vehicle's own frame
    vel_enu = vf.local_ned_vel_to_mission_enu(vel_ned)
    assert np.linalg.norm(vel_enu) == pytest.approx(3.0, rel=1e-12)
    heading_deg = math.degrees(math.atan2(vel_enu[0], vel_enu[1]))
    # Meridian convergence: sin(lat) * dlon ~ 0.978 * 0.44 deg, turning the local north westward.
    assert heading_deg == pytest.approx(-math.sin(math.radians(78.22)) * 0.44, abs=0.01)
    assert np.allclose(vf.mission_enu_vel_to_local_ned(vel_enu), vel_ned, atol=1e-12)


def test_home_at_origin_is_identity() -> None:
    frame = MissionFrame.at(45.5, -73.6, 30.0)
    vf = VehicleFrame.from_home(45.5, -73.6, 30.0, frame)
    p = np.array([10.0, -5.0, -20.0])
    assert np.allclose(vf.local_ned_to_mission_enu(p), [-5.0, 10.0, 20.0], atol=1e-9)


def test_geodetic_centroid_of_a_square_and_across_the_antimeridian() -> None:
    sq = [[45.0, -73.01], [45.0, -72.99], [45.02, -72.99], [45.02, -73.01]]
    c = geodetic_centroid(sq)
    assert c.lat_deg == pytest.approx(45.01, abs=1e-6)
    assert c.lon_deg == pytest.approx(-73.0, abs=1e-9)
    across = [[-16.81, 179.99], [-16.81, -179.99], [-16.79, -179.99], [-16.79, 179.99]]
    c2 = geodetic_centroid(across)
    assert abs(abs(c2.lon_deg) - 180.0) < 1e-6
    assert c2.lat_deg == pytest.approx(-16.8, abs=1e-6)
