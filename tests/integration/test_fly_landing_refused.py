"""A vehicle that does not land at the end fails its swarm's mission, by name, in the built-in
simulator over real UDP.

Example 2 at Tempelhofer Feld on free ports; S1 is flown here by a `SwarmFlight` with
`land_at_end`, S2's vehicles stay on the ground (observed traffic). Once S1 flies, S1-1's
autopilot starts refusing every mode command (the simulator's `refuse_modes_after_s` knob), so
its end-of-mission HOLD is DENIED. The other three land and disarm; the flight raises
LandingError naming S1-1 and why, the report's outcome says "landing failed", and nothing
claims the swarm landed. (Before, the refusal was logged and the swarm exited 0.)
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from bridge.backends.builtin import build_manifest
from bridge.errors import LandingError
from bridge.flight.controller import SwarmFlight, swarm_mission_from_plan
from bridge.mission import load_and_resolve
from sitl.manifest import manifest_from_dict
from sitl.simulator import SimulatorHandle
from tests.integration.test_fly_mission_files import mission_variant, vehicle_count
from tests.sitl.test_refuse_modes import _refuse_modes_from


def _refuse_modes_once_flying(sim: SimulatorHandle, system_id: int, stop: threading.Event) -> None:
    """Once the vehicle is in OFFBOARD and airborne, every mode command it gets is DENIED."""
    while not stop.wait(0.05):
        truth = sim.truth(system_id)
        if truth.mode == "OFFBOARD" and not truth.landed:
            _refuse_modes_from(sim, truth.time_s, system_id=system_id)
            return


def test_a_vehicle_that_refuses_its_hold_fails_the_landing_by_name(tmp_path: Path, free_udp_base_port) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(vehicle_count()))
    plan = load_and_resolve(mission)
    s1 = [v for v in plan.vehicles if v.swarm == "S1"]
    refusing = s1[1]
    sim = SimulatorHandle(manifest_from_dict(build_manifest(plan))).start()
    stop = threading.Event()
    watcher = threading.Thread(target=_refuse_modes_once_flying, args=(sim, int(refusing.system_id), stop), daemon=True)
    watcher.start()
    flight = SwarmFlight(swarm_mission_from_plan(plan, "S1"), duration_s=4.0, land_at_end=True)
    try:
        with pytest.raises(LandingError) as err:
            flight.run()
        # The others' landings are waited for before the error is raised: they are on the
        # ground and disarmed now (a heartbeat's time for the simulator's truth).
        time.sleep(0.2)
        truths = {v.swarm + "-" + str(v.index): sim.truth(int(v.system_id)) for v in s1}
    finally:
        stop.set()
        watcher.join(timeout=2.0)
        sim.stop()
    name = f"S1-{refusing.index}"
    assert set(err.value.vehicles) == {name}, err.value.vehicles
    assert "HOLD not confirmed" in err.value.vehicles[name]
    assert name in str(err.value)
    report = flight.report
    assert report.outcome.startswith("landing failed"), report.outcome
    texts = [e["text"] for e in report.events]
    assert any(t.startswith(f"{name}: HOLD failed") and "DENIED" in t for t in texts), texts
    assert f"{name}: did not land: HOLD not confirmed, left in active" in texts, texts
    assert "swarm landed" not in texts
    for other, truth in truths.items():
        if other == name:
            assert not truth.landed, "the refusing vehicle cannot have landed"
        else:
            assert truth.landed and not truth.armed, (other, truth)
