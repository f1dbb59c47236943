"""`swarmcover faults --autopilot ardupilot`: the fault cases flown on real ArduCopter 4.6 SITL
(2 + 2 instances, one real planner process per swarm), judged from ArduPilot's SIM_STATE.

ArduCopter has no offboard-loss mode change like PX4's: under the hold action GUIDED itself
stops the vehicle once no setpoint came for GUID_TIMEOUT (0.4 s as `fly` sets it) and holds it,
still in GUIDED. A real pre-arm failure (BATT_ARM_VOLT above the battery's voltage) is refused
with ArduCopter's own words, asked for with MAV_CMD_RUN_PREARM_CHECKS.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bridge.apps.autopilot_faults import AP_STOP_BOUND_S, run_case


@pytest.mark.long
def test_cut_link_arducopter_stops_in_guided_and_the_others_avoid_it(tmp_path: Path) -> None:
    result = run_case("link_cut", tmp_path / "link_cut", autopilot="ardupilot")
    assert result.ok, (result.problems, result.figures, result.modes)
    assert result.figures["S1-0 modes after the fault"] == ["GUIDED"]
    # GUID_TIMEOUT (0.4 s) + braking from up to 3 m/s: 1.78 s measured.
    assert 0.0 <= result.figures["S1-0 stopped after_s"] <= AP_STOP_BOUND_S
    assert result.figures["S1-0 drift in hold 10 s_m"] < 1.0
    assert result.contacts == 0 and result.min_clearance_m is not None and result.min_clearance_m > 0.0


@pytest.mark.long
def test_a_real_arducopter_prearm_failure_stops_its_swarm_with_ardupilots_reason(tmp_path: Path) -> None:
    result = run_case("refused_arm", tmp_path / "refused_arm", autopilot="ardupilot")
    assert result.ok, (result.problems, result.figures, result.modes)
    assert result.exit_codes["S1"] == 1
    assert "PreArm: Battery 1 below minimum arming voltage" in result.figures["S1 message"]


@pytest.mark.slow
def test_a_killed_planner_is_replaced_in_the_air_on_arducopter(tmp_path: Path) -> None:
    result = run_case("planner_kill", tmp_path / "planner_kill", autopilot="ardupilot")
    assert result.ok, (result.problems, result.figures, result.modes)
    for name in ("S1-0", "S1-1"):
        assert result.figures[f"{name} stopped after_s"] <= AP_STOP_BOUND_S
