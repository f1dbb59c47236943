"""The fault campaign, each case flown through the simulator over UDP.

Each case is `bridge.apps.faults.run_case`: the built-in simulator in this process (its true state
sampled at 50 Hz), one real `swarmcover fly --swarm NAME --land-at-end` process per swarm on
127.0.0.1. `CaseResult.problems` lists every stated bound a run broke: a true contact, a
vehicle in OFFBOARD without setpoints for longer than COM_OF_LOSS_T (+ a tick), left in
OFFBOARD at the end, a planner error or traceback, the faulty
vehicle not stale within `STALE_BOUND_S`, a vehicle no longer commanded not in HOLD, a killed
swarm not in HOLD within COM_OF_LOSS_T + `HOLD_MARGIN_S` or re-armed by its restarted planner,
a dropped-out vehicle not taken back, an unexpected exit status, a refused mode command not
reported or not answered as the failsafe policy says. The link cut and the silent vehicle run
in the long suite (`-m long`, about a minute and a half each); the other cases are slow
(`-m slow`, about a minute each).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bridge.apps.fault_cases import fault_cases
from bridge.apps.faults import COM_OF_LOSS_T_S, HOLD_MARGIN_S, STALE_BOUND_S, run_case, summary_table

CASES = {c.name: c for c in fault_cases()}
VEHICLES = 8


def _fly(name: str, tmp_path: Path, free_udp_base_port):
    result = run_case(CASES[name], tmp_path / name, base_port=free_udp_base_port(VEHICLES), timeout_s=300)
    print(summary_table([result]))
    return result


@pytest.mark.long
def test_link_cut_vehicle_is_stale_held_and_avoided(tmp_path: Path, free_udp_base_port) -> None:
    result = _fly("link_cut", tmp_path, free_udp_base_port)
    assert result.ok, result.problems
    assert result.min_clearance_m is not None and result.min_clearance_m >= 0.0 and result.contacts == 0
    assert result.stale_detect_s is not None and 0.0 <= result.stale_detect_s <= STALE_BOUND_S
    # The cut vehicle hears nothing: only PX4's offboard-loss rule can put it in HOLD.
    assert result.hold_after_s is not None and result.hold_after_s <= COM_OF_LOSS_T_S + HOLD_MARGIN_S
    assert result.offboard_failsafes == 1
    assert result.max_offboard_without_setpoint_s <= COM_OF_LOSS_T_S + 0.04
    assert result.lost == ("S1-0",)  # hovering in HOLD where its link died; every other landed
    assert result.planner_errors == 0 and set(result.converged) == {"S1", "S2"}
    table = summary_table([result])
    assert "| link_cut:" in table and "| S1-0 |" in table


@pytest.mark.long
def test_a_silent_vehicle_is_avoided_without_a_squeeze(tmp_path: Path, free_udp_base_port) -> None:
    """S2-1 stops sending mid-mission. Before: its obstacle grew at max speed for as long as it
    was silent (72 m after 36 s), S2 fled it out of the area, and a vehicle outside the area was
    flown straight back past the LP and the safety pass: S2-2 / S2-3 touched, -0.32 and -0.41 m on
    cf2f041 and 70607ff."""
    result = _fly("silent", tmp_path, free_udp_base_port)
    assert result.ok, result.problems
    assert result.contacts == 0 and result.min_clearance_m is not None and result.min_clearance_m >= 0.0
    assert result.stale_detect_s is not None and result.stale_detect_s <= STALE_BOUND_S
    assert result.lost == ("S2-1",) and result.planner_errors == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in CASES if n not in ("link_cut", "silent")])
def test_fault_case_within_every_bound(name: str, tmp_path: Path, free_udp_base_port) -> None:
    result = _fly(name, tmp_path, free_udp_base_port)
    assert result.ok, result.problems
    assert result.contacts == 0 and result.planner_errors == 0
    assert result.max_offboard_without_setpoint_s <= COM_OF_LOSS_T_S + 0.04
    if name == "planner_kill":
        assert result.hold_after_s is not None and result.hold_after_s <= COM_OF_LOSS_T_S + HOLD_MARGIN_S
        assert result.rearmed_after_takeover is False
        assert result.offboard_failsafes == 4
    elif name == "dropout_rejoin":
        assert result.rejoined == ("S1-2",) and result.lost == ()
    elif name == "reboot":
        assert result.stale_detect_s is not None and result.stale_detect_s <= STALE_BOUND_S
    elif name == "refuse_continue":
        assert result.lost == ("S1-1",) and result.exit_statuses == {"S1": 0, "S2": 0}
    elif name == "refuse_hold_all":
        assert result.exit_statuses["S1"] == 1
    elif name == "refuse_mode_continue":
        # The link dropout made S1-2 stale and PX4 held it; its rejoin's OFFBOARD was DENIED, so it
        # is left out hovering in HOLD (avoided) while the rest of S1 goes on and lands.
        assert result.stale_detect_s is not None and result.stale_detect_s <= STALE_BOUND_S
        assert result.hold_after_s is not None and result.hold_after_s <= COM_OF_LOSS_T_S + HOLD_MARGIN_S
        assert result.lost == ("S1-2",) and result.rejoined == ()
        assert result.exit_statuses == {"S1": 0, "S2": 0} and result.offboard_failsafes == 1
    elif name == "refuse_mode_hold_all":
        # The refusal stops S1's mission: every S1 vehicle held in the air; S2 goes on and lands.
        assert result.exit_statuses == {"S1": 1, "S2": 0} and result.rejoined == ()
        assert result.lost == ("S1-0", "S1-1", "S1-2", "S1-3") and result.offboard_failsafes == 1
    else:  # loss, latency, noise: nothing may be lost or fail over
        assert result.lost == () and result.offboard_failsafes == 0
