"""The simulated vehicle's geofence, flown: each fence kind breached in OFFBOARD, each GF_ACTION,
GF_PREDICT, the pre-arm refusal, and the pure pieces (PX4's loader and tests) on their own.

Fences are uploaded over real UDP with the mission protocol (tests/sitl/test_mission_protocol.py);
the vehicle climbs in OFFBOARD and is sent at the fence at 2 m/s.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.geofence import Area, Geofence, braking_distance_m, inside_polygon
from sitl.mission_store import Cmd, StoredItem
from tests.sitl.conftest import FAST_PARAMS, HOME, Client, wait_until
from tests.sitl.test_mission_protocol import CIRCLE_IN, FENCE, POLY_IN, POLY_OUT, e7, item, upload

CIRCLE_OUT = mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
#: An exclusion square whose south edge is EDGE_M north of home.
EDGE_M = 6.0
AHEAD = ((EDGE_M + 6, -5.0), (EDGE_M + 6, 5.0), (EDGE_M, 5.0), (EDGE_M, -5.0))
AROUND = ((EDGE_M, -EDGE_M), (EDGE_M, EDGE_M), (-EDGE_M, EDGE_M), (-EDGE_M, -EDGE_M))


def polygon(command: int, vertices) -> list:
    return [item(i, command, len(vertices), ne) for i, ne in enumerate(vertices)]


def climb_then_fly(c: Client, sim, vel_ned_m_s, *, until, timeout_s: float = 10.0) -> bool:
    """OFFBOARD from the ground: climb 1.5 s at 2 m/s, then stream `vel_ned_m_s` until `until(truth)`."""
    c.velocity(0.0, 0.0, 0.0)
    assert c.set_mode(6).result == mavlink2.MAV_RESULT_ACCEPTED
    assert c.arm().result == mavlink2.MAV_RESULT_ACCEPTED
    c.stream_velocity(0.0, 0.0, -2.0, 1.5)
    end_ok = False
    for _ in range(int(timeout_s * 20)):
        c.stream_velocity(*vel_ned_m_s, 0.05)
        if until(sim.truth(1)):
            end_ok = True
            break
    return end_ok


def left_offboard(t) -> bool:
    return t.mode != "OFFBOARD" or not t.armed


def texts(c: Client) -> list[str]:
    return [m.text for _, m in c.received if m.get_type() == "STATUSTEXT"]


@pytest.mark.parametrize(
    ("fence", "params", "vel", "axis", "limit_m"),
    [
        (lambda: polygon(POLY_OUT, AHEAD), {}, (2.0, 0.0, 0.0), 0, EDGE_M),
        (lambda: polygon(POLY_IN, AROUND), {}, (2.0, 0.0, 0.0), 0, EDGE_M),
        (lambda: [item(0, CIRCLE_IN, EDGE_M, (0.0, 0.0))], {}, (0.0, 2.0, 0.0), 1, EDGE_M),
        (lambda: [item(0, CIRCLE_OUT, 4.0, (EDGE_M + 4.0, 0.0))], {}, (2.0, 0.0, 0.0), 0, EDGE_M),
        (lambda: [], {"GF_MAX_HOR_DIST": EDGE_M}, (2.0, 0.0, 0.0), 0, EDGE_M),
        (lambda: [], {"GF_MAX_VER_DIST": 5.0}, (0.0, 0.0, -2.0), 2, 5.0),
    ],
    ids=[
        "exclusion-polygon",
        "inclusion-polygon",
        "inclusion-circle",
        "exclusion-circle",
        "max-hor-dist",
        "max-ver-dist",
    ],
)
def test_each_fence_kind_breached_in_offboard_holds_just_past_it(
    sim_factory, fence, params, vel, axis, limit_m
) -> None:
    sim, (c,) = sim_factory(1, params={**FAST_PARAMS, **params})
    items = fence()
    if items:
        assert upload(c, items, FENCE) == mavlink2.MAV_MISSION_ACCEPTED
    assert climb_then_fly(c, sim, vel, until=left_offboard)
    t = sim.truth(1)
    assert t.mode == "AUTO.LOITER" and t.armed
    sign = -1.0 if axis == 2 else 1.0
    c.pump(3.0)
    stop = sign * sim.truth(1).pos_ned_m[axis]
    # Past the limit (no prediction: the position itself breaches), by less than 2 s of approach.
    assert limit_m < stop < limit_m + 2.5, stop
    assert sim.truth(1).mode == "AUTO.LOITER"
    assert any(t.startswith("Geofence violation") for t in texts(c))


@pytest.mark.parametrize(
    ("action", "mode", "armed"),
    [(0, "OFFBOARD", True), (1, "OFFBOARD", True), (3, "AUTO.RTL", True), (4, None, False), (5, "AUTO.LAND", True)],
    ids=["none", "warning", "return", "terminate", "land"],
)
def test_each_gf_action_on_a_breach(sim_factory, action: int, mode: str | None, armed: bool) -> None:
    sim, (c,) = sim_factory(1, params={**FAST_PARAMS, "GF_ACTION": action})
    assert upload(c, polygon(POLY_OUT, AHEAD), FENCE) == mavlink2.MAV_MISSION_ACCEPTED
    climb_then_fly(c, sim, (2.0, 0.0, 0.0), until=lambda t: left_offboard(t) or t.pos_ned_m[0] > EDGE_M + 2.0)
    c.stream_velocity(0.0, 0.0, 0.0, 0.5)
    t = sim.truth(1)
    assert t.armed is armed
    if mode is not None:
        assert t.mode == mode
    said = any(x.startswith("Geofence violation") for x in texts(c))
    assert said is (action != 0)


def test_gf_predict_holds_before_the_edge(sim_factory) -> None:
    sim, (c,) = sim_factory(1, params={**FAST_PARAMS, "GF_PREDICT": 1})
    assert upload(c, polygon(POLY_OUT, AHEAD), FENCE) == mavlink2.MAV_MISSION_ACCEPTED
    assert climb_then_fly(c, sim, (2.0, 0.0, 0.0), until=left_offboard)
    assert sim.truth(1).mode == "AUTO.LOITER"
    assert sim.truth(1).pos_ned_m[0] < EDGE_M  # the braking point breached, not the vehicle


def test_offboard_is_let_back_in_after_the_hold_and_the_breach_does_not_fire_again(sim_factory) -> None:
    sim, (c,) = sim_factory(1)
    assert upload(c, polygon(POLY_OUT, AHEAD), FENCE) == mavlink2.MAV_MISSION_ACCEPTED
    assert climb_then_fly(c, sim, (2.0, 0.0, 0.0), until=left_offboard)
    assert sim.truth(1).mode == "AUTO.LOITER"
    c.stream_velocity(0.0, 0.0, 0.0, 0.3)
    assert c.set_mode(6).result == mavlink2.MAV_RESULT_ACCEPTED
    c.stream_velocity(0.0, 0.0, 0.0, 1.5)
    assert sim.truth(1).mode == "OFFBOARD"  # PX4 v1.17 too: the user took over


def test_arming_is_refused_outside_the_fence(sim_factory) -> None:
    # GF_ACTION 1 (warning) lets the vehicle leave the circle; landed outside it may not arm again.
    sim, (c,) = sim_factory(1, params={**FAST_PARAMS, "GF_ACTION": 1})
    assert upload(c, [item(0, CIRCLE_IN, 4.0, (0.0, 0.0))], FENCE) == mavlink2.MAV_MISSION_ACCEPTED
    assert climb_then_fly(c, sim, (2.0, 0.0, 0.0), until=lambda t: t.pos_ned_m[0] > 6.0)
    c.stream_velocity(0.0, 0.0, 3.0, 3.0)
    assert wait_until(lambda: not sim.truth(1).armed, 8.0)
    c.received.clear()
    assert c.arm().result == mavlink2.MAV_RESULT_DENIED
    assert any(t.startswith("Geofence violation") for t in texts(c))
    assert c.set_mode(4, 3).result == mavlink2.MAV_RESULT_ACCEPTED  # any mode change is fine
    assert c.arm().result == mavlink2.MAV_RESULT_DENIED


def test_fence_invalid_against_home_is_discarded_so_arming_is_allowed(sim_factory) -> None:
    sim, (c,) = sim_factory(1)
    assert upload(c, [item(0, CIRCLE_OUT, 15.0, (0.0, 0.0))], FENCE) == mavlink2.MAV_MISSION_ACCEPTED
    c.pump(0.5)
    assert "Geofence invalid, doesn't contain Home position" in texts(c)
    c.velocity(0.0, 0.0, 0.0)
    assert c.arm().result == mavlink2.MAV_RESULT_ACCEPTED  # as PX4 v1.17


# --- the pure pieces ----------------------------------------------------------------------------


def _stored(command: int, p1: float, ne) -> StoredItem:
    lat, lon = e7(*ne)
    return StoredItem(command, mavlink2.MAV_FRAME_GLOBAL_INT, lat, lon, 0.0, p1)


def test_loader_steps_polygons_after_a_circle_one_item_at_a_time_as_px4() -> None:
    near = ((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0))
    square = [_stored(Cmd.POLYGON_INCLUSION, 4, ne) for ne in near]
    circle = [_stored(Cmd.CIRCLE_INCLUSION, 50.0, (0, 0))]
    home = (HOME.lat_deg, HOME.lon_deg)
    said: list[str] = []
    fence = Geofence()
    fence.load(square + circle, home_deg=home, position_deg=None, text=said.append)
    assert [len(a.vertices_deg) for a in fence.areas] == [4, 1] and said == []
    # Circle first: PX4's is_circle_area is never reset, so each vertex starts a polygon of 4
    # items (as far as the list goes); those that do not contain home are discarded, with a text.
    fence.load(circle + square, home_deg=home, position_deg=None, text=said.append)
    assert [len(a.vertices_deg) for a in fence.areas][:2] == [1, 4]
    assert len(fence.areas) > 2 or said
    assert "Geofence invalid, doesn't contain Home position" in said


def test_areas_that_do_not_contain_home_are_discarded_and_inclusions_intersect() -> None:
    said: list[str] = []
    far = [_stored(Cmd.POLYGON_INCLUSION, 4, (n + 100, e)) for n, e in AROUND]
    two_circles = [_stored(Cmd.CIRCLE_INCLUSION, 10.0, (0, 0)), _stored(Cmd.CIRCLE_INCLUSION, 10.0, (5, 0))]
    fence = Geofence()
    fence.load(far + two_circles, home_deg=(HOME.lat_deg, HOME.lon_deg), position_deg=None, text=said.append)
    assert said == ["Geofence invalid, doesn't contain Home position"]
    assert len(fence.areas) == 2
    lat, lon = e7(12.0, 0.0)  # inside the second circle only
    assert not fence.inside_areas(lat / 1e7, lon / 1e7)
    lat, lon = e7(2.0, 0.0)
    assert fence.inside_areas(lat / 1e7, lon / 1e7)


def test_pnpoly_and_braking_distance() -> None:
    square = tuple((lat / 1e7, lon / 1e7) for lat, lon in (e7(*ne) for ne in AROUND))
    assert inside_polygon(square, HOME.lat_deg, HOME.lon_deg)
    lat, lon = e7(7.0, 0.0)
    assert not inside_polygon(square, lat / 1e7, lon / 1e7)
    assert Area(Cmd.CIRCLE_EXCLUSION, ((0.0, 0.0),), 1.0).is_circle
    # Faster means farther; with acceleration still on at the start, farther than v^2 / 2a.
    d = [braking_distance_m(v, accel_delay_m_s2=5.0, accel_m_s2=3.0, jerk_m_s3=4.0) for v in (0.5, 1.0, 2.0, 4.0)]
    assert d == sorted(d) and d[2] > 2.0**2 / (2 * 3.0)
    assert braking_distance_m(2.0, accel_delay_m_s2=0.0, accel_m_s2=1e3, jerk_m_s3=1e6) == pytest.approx(0.0, abs=0.01)
