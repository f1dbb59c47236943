"""Differential conformance: the same client scripts on real PX4 v1.17 SITL and on `sitl/`,
quantity by quantity, each within the tolerance stated here (and in docs/SITL.md).

The tolerances come from PX4's own spread over repeated runs on this 2-core machine (see
docs/SITL.md): an exact match where PX4 is deterministic (acks, modes, parameter types), a
margin where it is not (timings, step responses measured on its own velocity estimate).
"""

from __future__ import annotations

import math

import pytest

#: Several minutes of real PX4 beside the simulator (one module-wide recording): CI runs it after
#: the default suite (`python -m pytest -q -m long`).
pytestmark = pytest.mark.long

GROUND = "ground_rules_takeoff_steps_loss"
TELEMETRY = "telemetry_params_adsb_rtl"


def _pair(results: dict, script: str, key: str):
    px4, sitl = results["px4"][script], results["sitl"][script]
    for name, r in (("px4", px4), ("sitl", sitl)):
        assert "error" not in r, f"{name}: {script} failed: {r['error']}"
        assert key in r, f"{name}: {script} did not measure {key}"
    return px4[key], sitl[key]


def _close(results: dict, script: str, key: str, tol: float) -> None:
    px4, sitl = _pair(results, script, key)
    assert px4 is not None and sitl is not None, (key, px4, sitl)
    assert abs(sitl - px4) <= tol, f"{key}: sitl {sitl:.3f} vs PX4 {px4:.3f} (tolerance {tol})"


def _same(results: dict, script: str, key: str) -> None:
    px4, sitl = _pair(results, script, key)
    assert sitl == px4, f"{key}: sitl {sitl!r} vs PX4 {px4!r}"


# --- modes, arming, acks ----------------------------------------------------------------------
ACK_AND_MODE_KEYS = (
    "boot_mode",
    "ack_offboard_ground_no_setpoint",
    "modes_after_offboard_ground_no_setpoint",
    "ack_arm_offboard_no_setpoint",
    "armed_after_arm_offboard_no_setpoint",
    "ack_hold_ground",
    "ack_unknown_mode",
    "ack_takeoff_disarmed",
    "ack_land_disarmed",
    "ack_offboard_one_setpoint",
    "modes_after_offboard_one_setpoint",
    "ack_arm_offboard_stale_setpoint",
    "armed_after_arm_stale",
    "ack_arm_hold",
    "ack_takeoff",
    "mode_after_takeoff",
    "ack_offboard_air_no_setpoint",
    "modes_after_offboard_air_no_setpoint",
    "ack_offboard_air_stream",
    "ack_fast_heartbeat",
)


@pytest.mark.parametrize("key", ACK_AND_MODE_KEYS)
def test_mode_and_arming_answers_match_px4(conformance_results, key) -> None:
    _same(conformance_results, GROUND, key)


def test_offboard_accepted_after_one_setpoint_and_arming_refused_without_one(conformance_results) -> None:
    # The rule itself, on both: one setpoint within COM_OF_LOSS_T is enough; none is not enough to arm.
    for name in ("px4", "sitl"):
        r = conformance_results[name][GROUND]
        assert r["ack_offboard_one_setpoint"] == 0 and r["modes_after_offboard_one_setpoint"] == ["OFFBOARD"], name
        assert r["ack_arm_offboard_no_setpoint"] != 0 and r["armed_after_arm_offboard_no_setpoint"] is False, name


# --- takeoff ----------------------------------------------------------------------------------
#: (key, tolerance): delay before the climb (s), climb rate 25-75 % (m/s), final height (m),
#: time until Hold (s). PX4's spread over four idle runs: 4.8-5.4 s, 0.50-0.74 m/s, 2.25-2.45 m,
#: 6.7-8.0 s. Its height spreads further when its SIH shares the machine with the suite: 2.72 m and
#: 2.78 m in two CI runs, so the height's tolerance covers 2.25-2.78 m around `sitl/`'s 2.32 m
#: with 0.09 m to spare.
TAKEOFF_TOLERANCES = (
    ("takeoff_delay_s", 0.8),
    ("takeoff_climb_rate_m_s", 0.3),
    ("takeoff_final_height_m", 0.55),
    ("takeoff_duration_s", 2.5),
)


@pytest.mark.parametrize(("key", "tol"), TAKEOFF_TOLERANCES)
def test_takeoff_profile_within_tolerance_of_px4(conformance_results, key, tol) -> None:
    _close(conformance_results, GROUND, key, tol)


# --- velocity steps ---------------------------------------------------------------------------
STEP_NAMES = ("n0.5", "n1", "rev1", "turn1", "n3")
#: Tolerances on the figures of each step, measured on the velocity the autopilot reports
#: (PX4 tracks its estimate; the estimate's error to the truth is not modelled, see docs/SITL.md).
STEP_TOLERANCES = (
    ("delay_s", 0.35),
    ("rise_10_63_s", 0.6),
    ("frac_at_1s", 0.2),
    ("frac_at_3s", 0.2),
    ("overshoot", 0.15),
)
#: Steady-state error (m/s) after 5 s, as a fraction of the step plus a floor.
SSE_TOL_FRACTION, SSE_TOL_FLOOR_M_S = 0.1, 0.1


@pytest.mark.parametrize("step", STEP_NAMES)
@pytest.mark.parametrize(("metric", "tol"), STEP_TOLERANCES)
def test_velocity_step_within_tolerance_of_px4(conformance_results, step, metric, tol) -> None:
    _close(conformance_results, GROUND, f"step_{step}_{metric}", tol)


@pytest.mark.parametrize("step", STEP_NAMES)
def test_velocity_step_steady_state_error_within_tolerance_of_px4(conformance_results, step) -> None:
    size_m_s = {"n0.5": 0.5, "n1": 1.0, "rev1": 2.0, "turn1": 1.0, "n3": 3.0}[step]
    _close(conformance_results, GROUND, f"step_{step}_sse_m_s", SSE_TOL_FLOOR_M_S + SSE_TOL_FRACTION * size_m_s)


def test_turn_old_axis_decays_like_px4(conformance_results) -> None:
    _close(conformance_results, GROUND, "step_turn1_north_decay_s", 0.7)


# --- offboard loss, RTL, land, auto-disarm ----------------------------------------------------
#: Time from the last setpoint to the first heartbeat out of OFFBOARD (s), on each autopilot's
#: own clock (scripts.autopilot_clock_s); PX4: 1.10-1.21 s (COM_OF_LOSS_T 1.0 plus its ~0.1 s of
#: latency), heartbeats polled at 10 Hz, and once 1.56 s (a CI run, default action, against
#: `sitl/`'s 1.07): PX4's own spread, so the tolerance covers it. A wrong timer (2 s, or none)
#: still fails.
LOSS_TIME_TOL_S = 0.5


@pytest.mark.parametrize(("script", "key"), ((GROUND, "loss_hold"), (GROUND, "loss_land"), (TELEMETRY, "loss_default")))
def test_offboard_loss_mode_and_time_match_px4(conformance_results, script, key) -> None:
    if script == TELEMETRY:
        for name in ("px4", "sitl"):
            assert conformance_results[name][TELEMETRY]["param_of_loss_t_after_restore"] == pytest.approx(1.0), name
    _same(conformance_results, script, f"{key}_mode")
    _close(conformance_results, script, f"{key}_time_s", LOSS_TIME_TOL_S)


#: The scripts' RTL_RETURN_ALT, and PX4 v1.17's defaults for the quadrotor: RTL_CONE_ANG 45,
#: NAV_ACC_RAD 2 (rc.mc_defaults), RTL_MIN_DIST 10.
RTL_RETURN_ALT_M, RTL_CONE_DEG, NAV_ACC_RAD_M, RTL_MIN_DIST_M = 10.0, 45.0, 2.0, 10.0
#: PX4 v1.17 climbed from 1.55 m below its rule's height (a loaded CI run: 6.50 m from 8.05 m
#: out; its distance is its estimate's, taken when RTL starts) to 0.8 m above it (its altitude
#: loop's overshoot); `sitl/` 0.3-0.5 m above.
RTL_HEIGHT_TOL_M = 2.5


def px4_return_height_m(dist_m: float, height_m: float) -> float:
    """PX4's return height above home for a multicopter (navigator/rtl.cpp,
    RTL::computeReturnAltitude), written out here from the firmware, not from `sitl/`."""
    if dist_m <= NAV_ACC_RAD_M:
        alt_m = 2.0 * dist_m
    elif dist_m <= RTL_MIN_DIST_M:
        alt_m = max(min(dist_m / math.tan(math.radians(RTL_CONE_DEG)), RTL_RETURN_ALT_M), 2.0 * NAV_ACC_RAD_M)
    else:
        alt_m = RTL_RETURN_ALT_M
    return max(min(alt_m, RTL_RETURN_ALT_M), height_m)


def test_offboard_loss_with_px4_defaults_returns_and_lands_at_home(conformance_results) -> None:
    _same(conformance_results, TELEMETRY, "loss_default_mode")
    _same(conformance_results, TELEMETRY, "rtl_disarmed")
    # The climb's height depends on where RTL started (PX4's cone, below): each backend is held
    # to PX4's rule at its own start, so a run whose leg flew a metre shorter still compares.
    for name in ("px4", "sitl"):
        r = conformance_results[name][TELEMETRY]
        want_m = px4_return_height_m(r["rtl_start_dist_m"], r["rtl_start_height_m"])
        assert abs(r["rtl_max_height_m"] - want_m) <= RTL_HEIGHT_TOL_M, (
            f"{name}: RTL climbed to {r['rtl_max_height_m']:.2f} m from {r['rtl_start_dist_m']:.2f} m out at "
            f"{r['rtl_start_height_m']:.2f} m; PX4's rule gives {want_m:.2f} m"
        )
        returning_m = r["rtl_height_when_returning_m"]
        assert returning_m is not None and abs(returning_m - want_m) <= RTL_HEIGHT_TOL_M, (
            f"{name}: started home at {returning_m} m; PX4's rule gives {want_m:.2f} m"
        )
    for name in ("px4", "sitl"):
        assert conformance_results[name][TELEMETRY]["rtl_end_dist_m"] < 1.0, name
    _close(conformance_results, TELEMETRY, "rtl_loss_to_disarm_s", 7.0)


def test_land_and_auto_disarm_within_tolerance_of_px4(conformance_results) -> None:
    _same(conformance_results, GROUND, "land_disarmed")
    _close(conformance_results, GROUND, "land_descent_rate_m_s", 0.3)
    _close(conformance_results, GROUND, "land_ground_to_disarm_s", 0.9)


# --- telemetry, message intervals, parameters -------------------------------------------------
#: Default rates the bridge relies on (Hz) and their tolerance. PX4's onboard link streams
#: LOCAL_POSITION_NED at 30 Hz, GLOBAL_POSITION_INT at 50, ATTITUDE at 100: `sitl/` does not
#: (10 Hz, cheap for 50 vehicles); the bridge sets the rates it needs with SET_MESSAGE_INTERVAL.
RATE_TOLERANCES_HZ = (("HEARTBEAT", 0.25), ("SYS_STATUS", 0.6), ("EXTENDED_SYS_STATE", 0.6), ("HOME_POSITION", 0.3))


@pytest.mark.parametrize(("kind", "tol"), RATE_TOLERANCES_HZ)
def test_default_message_rate_within_tolerance_of_px4(conformance_results, kind, tol) -> None:
    _close(conformance_results, TELEMETRY, f"rate_default_{kind}_hz", tol)


@pytest.mark.parametrize(
    ("key", "requested_hz"), (("rate_set_LOCAL_POSITION_NED_hz", 5.0), ("rate_set_GLOBAL_POSITION_INT_hz", 20.0))
)
def test_set_message_interval_gives_the_requested_rate_on_both(conformance_results, key, requested_hz) -> None:
    for name in ("px4", "sitl"):
        got = conformance_results[name][TELEMETRY][key]
        assert abs(got - requested_hz) <= 0.1 * requested_hz, f"{name}: {got:.2f} Hz for {requested_hz} Hz"


@pytest.mark.parametrize(
    "key", ("ack_interval_lpn", "ack_interval_gpi", "ack_interval_unknown", "ack_fast_heartbeat", "ack_request_home")
)
def test_message_interval_acks_match_px4(conformance_results, key) -> None:
    _same(conformance_results, TELEMETRY, key)


PARAMS = (
    "COM_OF_LOSS_T",
    "COM_OBL_RC_ACT",
    "NAV_RCL_ACT",
    "MIS_TAKEOFF_ALT",
    "MPC_TKO_SPEED",
    "COM_DISARM_LAND",
    "RTL_RETURN_ALT",
    "MPC_XY_VEL_P_ACC",
    "MPC_XY_VEL_I_ACC",
    "MPC_XY_VEL_D_ACC",
    "MPC_TILTMAX_AIR",
    "MPC_LAND_SPEED",
    "RTL_CONE_ANG",
    "COM_DISARM_PRFLT",
)


@pytest.mark.parametrize("name", PARAMS)
def test_parameter_type_and_default_match_px4(conformance_results, name) -> None:
    _same(conformance_results, TELEMETRY, f"param_{name}_type")
    px4, sitl = _pair(conformance_results, TELEMETRY, f"param_{name}_value")
    assert sitl == pytest.approx(px4, rel=1e-6), (name, sitl, px4)


@pytest.mark.parametrize(
    "key",
    (
        "param_unknown_answered",
        "param_set_real_echo",
        "param_set_int_echo",
        "param_after_restore",
        "param_of_loss_t_after_restore",
    ),
)
def test_parameter_protocol_matches_px4(conformance_results, key) -> None:
    _same(conformance_results, TELEMETRY, key)


# --- ADS-B relay ------------------------------------------------------------------------------
def test_adsb_report_relayed_under_the_vehicles_id_with_its_fields_kept(conformance_results) -> None:
    for key in ("adsb_relay_sysid_is_vehicle", "adsb_relay_compid", "adsb_relay_callsign"):
        _same(conformance_results, TELEMETRY, key)
    for name in ("px4", "sitl"):
        r = conformance_results[name][TELEMETRY]
        assert r["adsb_relayed_count"] >= 4, (name, r["adsb_relayed_count"])  # 5 sent
        assert r["adsb_relay_latency_s"] < 0.5, name
    px4, sitl = _pair(conformance_results, TELEMETRY, "adsb_relay_lat_lon_alt")
    # PX4 re-encodes lat/lon through a double: one unit of 1e-7 degree of rounding.
    assert all(math.isclose(a, b, abs_tol=1) for a, b in zip(px4, sitl)), (px4, sitl)


# --- MAVSDK: one setpoint, then Offboard.start() -----------------------------------------------
MAVSDK = "mavsdk_offboard_start"


def test_mavsdk_offboard_start_after_one_setpoint_then_arm_fly_stop_land(conformance_results) -> None:
    for key in ("offboard_start_ok", "armed", "mode_after_stop", "landed", "disarmed"):
        _same(conformance_results, MAVSDK, key)
    px4, _ = _pair(conformance_results, MAVSDK, "offboard_start_ok")
    assert px4 is True  # the behaviour itself, not only the agreement
    for key in ("offboard_mode_s", "left_offboard_s"):
        for name in ("px4", "sitl"):
            assert conformance_results[name][MAVSDK][key] is not None, (name, key)


def test_mavsdk_velocity_leg_distance_within_tolerance_of_px4(conformance_results) -> None:
    # 1 m/s north for 3 s, then 2 s of zero, measured on ground truth: PX4's true velocity also
    # carries its estimate's wander (up to 0.5 m/s for seconds, not modelled), hence 1.2 m.
    _close(conformance_results, MAVSDK, "leg_north_m", 1.2)
