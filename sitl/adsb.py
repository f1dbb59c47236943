"""The traffic receiver: ADSB_VEHICLE reports of the other simulated vehicles.

Non-cooperating swarms learn where the others are from sensors, not from each other's planners.
Each simulated vehicle forwards, on its own link, a report of every other simulated vehicle
within `range_m` (as PX4 forwards what an ADS-B or Remote ID receiver hears). The broadcast is
the transmitter's: every receiver in range hears the same report at the same instant (its noise
drawn once, by the transmitter), and loses it or not on its own draw. The ICAO address is stable
per vehicle: `ICAO_BASE + system_id`.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sitl.geodesy import (
    DEG_TO_CDEG,
    UINT16_MAX,
    GeodeticPoint,
    LocalFrame,
    deg_to_e7,
    m_s_to_cm_s,
    m_to_mm,
)
from sitl.kinematics import Vec3

ICAO_BASE = 0xC0FFEE00
#: Flags of every report: position, altitude, heading, velocity, callsign valid; simulated.
REPORT_FLAGS = (
    mavlink2.ADSB_FLAGS_VALID_COORDS
    | mavlink2.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink2.ADSB_FLAGS_VALID_HEADING
    | mavlink2.ADSB_FLAGS_VALID_VELOCITY
    | mavlink2.ADSB_FLAGS_VALID_CALLSIGN
    | mavlink2.ADSB_FLAGS_VERTICAL_VELOCITY_VALID
    | mavlink2.ADSB_FLAGS_SIMULATED
)
CALLSIGN_LEN = 8


def icao_address(system_id: int) -> int:
    """The stable ICAO address of the vehicle with `system_id`."""
    return ICAO_BASE + system_id


def callsign(name: str, system_id: int) -> bytes:
    """Up to 8 ASCII characters: the vehicle's name, upper case, or SCnnn."""
    text = "".join(c for c in name.upper() if c.isascii() and c.isalnum())[:CALLSIGN_LEN]
    return (text or f"SC{system_id:03d}").encode("ascii")


def adsb_report(
    *,
    system_id: int,
    name: str,
    point: GeodeticPoint,
    vel_ned_m_s: Vec3,
    frame: LocalFrame,
    noise_ned_m: Vec3 = (0.0, 0.0, 0.0),
) -> mavlink2.MAVLink_adsb_vehicle_message:
    """An ADSB_VEHICLE message for a vehicle at `point` moving at `vel_ned_m_s`.

    `noise_ned_m` is added to the position in `frame` (the reporting receiver's local frame).
    """
    if noise_ned_m != (0.0, 0.0, 0.0):
        n, e, d = frame.to_ned(point)
        point = frame.to_geodetic((n + noise_ned_m[0], e + noise_ned_m[1], d + noise_ned_m[2]))
    vn, ve, vd = vel_ned_m_s
    heading_cdeg = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * DEG_TO_CDEG)) % 36000
    return mavlink2.MAVLink_adsb_vehicle_message(
        icao_address(system_id),
        deg_to_e7(point.lat_deg),
        deg_to_e7(point.lon_deg),
        mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC,
        m_to_mm(point.alt_amsl_m),
        heading_cdeg,
        m_s_to_cm_s(math.hypot(vn, ve), low=0, high=UINT16_MAX),
        m_s_to_cm_s(-vd),
        callsign(name, system_id),
        mavlink2.ADSB_EMITTER_TYPE_UAV,
        0,
        REPORT_FLAGS,
        0,
    )


def neighbours_within(world_ned_m: np.ndarray, range_m: float) -> np.ndarray:
    """Boolean matrix `(n, n)`: True where vehicles i and j (i != j) are within `range_m`.

    `world_ned_m` is `(n, 3)`: every vehicle's position in one shared local frame.
    """
    diff = world_ned_m[:, None, :] - world_ned_m[None, :, :]
    dist_sq = np.einsum("ijk,ijk->ij", diff, diff)
    near = dist_sq <= range_m * range_m
    np.fill_diagonal(near, False)
    return near
