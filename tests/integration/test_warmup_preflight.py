"""Planner warm-up before arming, against the built-in simulator.

A control period the planner cannot meet on this machine (`control.rate_hz: 1000`, a 1 ms
period, with Example 2's 8 vehicles over a 120 x 120 raster density, whose step takes about 20
ms: the compiled step of a uniform density takes under 0.1 ms and would fit) is refused after
the warm-up, before anything is armed, with a message naming the measured step time and the
period. The flight at the normal rate records its warm-up in the report (the stall test flies
one).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from bridge.backends.builtin import build_manifest
from bridge.errors import PreflightError
from bridge.flight.controller import SwarmFlight, swarm_mission_from_plan
from bridge.mission import load_and_resolve
from sitl.manifest import manifest_from_dict
from sitl.simulator import SimulatorHandle
from tests.integration.test_fly_mission_files import mission_variant, vehicle_count


def test_a_planner_slower_than_the_control_period_is_refused_before_arming(tmp_path: Path, free_udp_base_port) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(vehicle_count()))
    data = yaml.safe_load(mission.read_text(encoding="utf-8"))
    data["control"]["rate_hz"] = 1000.0
    # Example 2's area is 80 m square from its origin: a 120 x 120 raster over it (about 19 ms a
    # step here, where the compiled uniform-density step takes 0.08 ms).
    rows = [[1.0 + 0.5 * ((r * 7 + c * 3) % 5) for c in range(120)] for r in range(120)]
    data["density"] = {"raster": {"origin_enu_m": [0.0, 0.0], "cell_size_m": 80.0 / 119, "values": rows}}
    mission.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    plan = load_and_resolve(mission)
    with SimulatorHandle(manifest_from_dict(build_manifest(plan))) as sim:
        flight = SwarmFlight(swarm_mission_from_plan(plan, "S1"))
        with pytest.raises(PreflightError) as info:
            flight.run()
        armed = [sid for sid in (int(v.system_id) for v in plan.vehicles) if sim.truth(sid).armed]
    message = str(info.value)
    assert "nothing armed" in message and "8 vehicles" in message
    step_ms = float(re.search(r"takes ([0-9.]+) ms", message).group(1))
    assert "control period of 1.0 ms" in message and step_ms > 1.0
    assert armed == []
    assert flight.report.links and not any("arm accepted" in stats["events"] for stats in flight.report.links.values())
    assert flight.report.warmup_s is not None and len(flight.report.warmup_step_ms) == 5
    assert flight.report.outcome.startswith("preflight failed")
