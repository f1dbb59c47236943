"""A planner that falls behind in flight is caught in flight, not only before arming.

Example 2 at Tempelhofer Feld on free ports in the built-in simulator (run in this process);
S1 flown by a `SwarmFlight` here whose test hook (`FlightSettings.slow_steps_from_s`) makes
every planner step from 3 s into the flight take 250 ms longer, over the 200 ms a setpoint lives
(a machine loaded after takeoff: a real PX4 flight of 8 vehicles on 2 loaded cores planned at
130-460 ms a step and touched). The flight must stop with the reason (the median step time and
the period), within the check's window of steps, and leave every S1 vehicle in HOLD, airborne
and armed; S2 stays on the ground, unflown.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from bridge.backends.builtin import build_manifest
from bridge.errors import SwarmcoverError
from bridge.flight.controller import FlightSettings, SwarmFlight, swarm_mission_from_plan
from bridge.mission import load_and_resolve
from sitl.manifest import manifest_from_dict
from sitl.simulator import SimulatorHandle
from tests.integration.test_fly_mission_files import mission_variant, vehicle_count

SLOW_FROM_S = 3.0
SLOW_STEP_S = 0.25


def test_a_planner_falling_behind_in_flight_holds_the_swarm_and_says_why(tmp_path: Path, free_udp_base_port) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(vehicle_count()))
    plan = load_and_resolve(mission)
    s1_ids = [int(v.system_id) for v in plan.vehicles if v.swarm == "S1"]
    sim = SimulatorHandle(manifest_from_dict(build_manifest(plan))).start()
    try:
        settings = FlightSettings(slow_steps_from_s=SLOW_FROM_S, slow_step_s=SLOW_STEP_S)
        flight = SwarmFlight(swarm_mission_from_plan(plan, "S1"), duration_s=30.0, settings=settings)
        with pytest.raises(SwarmcoverError, match="fell behind in flight") as info:
            flight.run()
        time.sleep(0.5)  # the HOLD commands are acknowledged before run() returns; let a tick pass
        truths = [sim.truth(sid) for sid in s1_ids]
    finally:
        sim.stop()
    message = str(info.value)
    assert "median" in message and "longer than a setpoint lives (200 ms" in message and "held" in message, message
    report = flight.report
    window = settings.overrun_window_steps
    # Caught once the window's median is over the period: after half a window to a window of slow steps.
    assert SLOW_FROM_S + (window // 2) * SLOW_STEP_S <= report.flight_s, report.flight_s
    assert report.flight_s <= SLOW_FROM_S + window * (SLOW_STEP_S + 0.1) + 2.0, report.flight_s
    assert report.plan_time_max_ms is not None and report.plan_time_max_ms >= SLOW_STEP_S * 1e3
    for t in truths:
        assert t.mode == "AUTO.LOITER" and t.armed and not t.landed, (t.mode, t.armed, t.landed)
