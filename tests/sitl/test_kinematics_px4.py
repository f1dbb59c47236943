"""PX4's velocity loop model (`velocity_model="px4"`, the default) and the offboard-loss table."""

from __future__ import annotations

import math

import pytest

from sitl import px4
from sitl.kinematics import GRAVITY_M_S2, Behaviour, Command, KinematicParams, VehicleState, step
from sitl.manifest import manifest_from_dict
from sitl.vehicle import offboard_loss_mode, rtl_return_alt_m

DT = 0.02
AIRBORNE = VehicleState(pos_ned_m=(0.0, 0.0, -10.0), landed=False)


def _fly(state: VehicleState, cmd: Command, seconds: float, p: KinematicParams) -> list[VehicleState]:
    out = []
    for _ in range(round(seconds / DT)):
        state = step(state, cmd, DT, p)
        out.append(state)
    return out


def test_velocity_loop_reaches_the_setpoint_once_the_integrator_has_worked_off_the_drag() -> None:
    p = KinematicParams()
    states = _fly(AIRBORNE, Command(Behaviour.VELOCITY, vel_ned_m_s=(1.0, -0.5, 0.0)), 40.0, p)
    assert states[-1].vel_ned_m_s == pytest.approx((1.0, -0.5, 0.0), abs=0.02)
    # PX4's shape (tests/conformance): most of the step in a second, the rest over several.
    at_1s = states[round(1.0 / DT) - 1].vel_ned_m_s[0]
    at_3s = states[round(3.0 / DT) - 1].vel_ned_m_s[0]
    assert 0.55 < at_1s < 0.8 and at_1s < at_3s < 0.95


def test_without_drag_the_loop_is_faster_and_overshoots_less_than_fifteen_percent() -> None:
    p = KinematicParams(drag_1_s=0.0)
    states = _fly(AIRBORNE, Command(Behaviour.VELOCITY, vel_ned_m_s=(2.0, 0.0, 0.0)), 15.0, p)
    v = [s.vel_ned_m_s[0] for s in states]
    assert v[round(2.0 / DT)] > 0.9 * 2.0
    assert max(v) < 1.15 * 2.0  # a PI loop on a pure integrator overshoots a little


def test_horizontal_acceleration_never_exceeds_the_tilt_limit() -> None:
    p = KinematicParams(tilt_max_rad=math.radians(20.0))
    cap = GRAVITY_M_S2 * math.tan(math.radians(20.0))
    states = _fly(AIRBORNE, Command(Behaviour.VELOCITY, vel_ned_m_s=(12.0, 0.0, 0.0)), 5.0, p)
    # The achieved acceleration is the commanded one (capped) minus the drag.
    assert all(math.hypot(*s.acc_cmd_ned_m_s2[:2]) <= cap + 1e-9 for s in states)
    assert max(math.hypot(*s.accel_ned_m_s2[:2]) for s in states) <= cap + 1e-9


def test_loop_state_is_reset_on_the_ground() -> None:
    p = KinematicParams()
    s = VehicleState(
        pos_ned_m=(0.0, 0.0, -0.05), vel_ned_m_s=(0.0, 0.0, 0.5), landed=False, vel_int_ned_m_s2=(0.3, 0.0, 0.2)
    )
    s = _fly(s, Command(Behaviour.LAND, pos_ned_m=(0.0, 0.0, 0.0)), 2.0, p)[-1]
    assert s.landed and s.vel_int_ned_m_s2 == (0.0, 0.0, 0.0) and s.acc_cmd_ned_m_s2 == (0.0, 0.0, 0.0)


def test_a_manifest_with_a_lag_or_an_accel_limit_and_no_model_gets_first_order() -> None:
    home = {"lat_deg": 47.4, "lon_deg": 8.5, "alt_amsl_m": 488.0}
    base = {"system_id": 1, "port": 14540, "home": home}
    models = [
        manifest_from_dict({"vehicles": [dict(base, **extra)]}).vehicles[0].velocity_model
        for extra in ({}, {"lag_tau_s": 0.3}, {"accel_limit_m_s2": 2.0}, {"lag_tau_s": 0.3, "velocity_model": "px4"})
    ]
    assert models == ["px4", "first_order", "first_order", "px4"]


@pytest.mark.parametrize(
    ("ob_loss", "rc_loss", "expected"),
    (
        (0, 2, px4.RTL),  # PX4's defaults without RC: Return (measured on PX4 v1.17)
        (0, 1, px4.HOLD),
        (1, 3, px4.LAND),
        (2, 0, px4.HOLD),
        (0, 6, None),
        (3, 1, px4.RTL),
        (4, 2, px4.LAND),
        (5, 2, px4.HOLD),
        (6, 2, None),
        (7, 2, None),
    ),
)
def test_offboard_loss_mode_follows_com_obl_rc_act_then_nav_rcl_act(ob_loss, rc_loss, expected) -> None:
    assert offboard_loss_mode(ob_loss, rc_loss) == expected


PX4_RTL = {"RTL_RETURN_ALT": 10.0, "RTL_CONE_ANG": 45, "NAV_ACC_RAD": 2.0, "RTL_MIN_DIST": 10.0}


@pytest.mark.parametrize(
    ("dist_m", "height_m", "params", "want_m"),
    (
        (1.0, 0.5, PX4_RTL, 2.0),  # inside NAV_ACC_RAD: twice the distance
        (3.0, 1.0, PX4_RTL, 4.0),  # the cone's 3 m, raised to 2 NAV_ACC_RAD
        (6.6, 3.0, PX4_RTL, 6.6),  # on the 45-degree cone: d / tan(45)
        (6.6, 8.0, PX4_RTL, 8.0),  # never below the current height
        (12.0, 3.0, PX4_RTL, 10.0),  # beyond RTL_MIN_DIST: RTL_RETURN_ALT
        (12.0, 15.0, PX4_RTL, 15.0),  # above it already: kept
        (5.0, 1.0, {**PX4_RTL, "RTL_CONE_ANG": 30}, 5.0 / math.tan(math.radians(30.0))),  # narrower: steeper
        (5.0, 1.0, {**PX4_RTL, "RTL_CONE_ANG": 0}, 10.0),  # cone off: always RTL_RETURN_ALT
    ),
)
def test_rtl_return_altitude_is_px4s(dist_m, height_m, params, want_m) -> None:
    assert rtl_return_alt_m(dist_m, height_m, params) == pytest.approx(want_m)
