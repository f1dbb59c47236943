"""Three swarms at a second site, the area from a QGroundControl `.plan` geofence, flown by three
planner processes through the simulator (`swarmcover demo` on the shipped
`configs/plan_abraham_3swarms.yaml` with vehicles on free ports and a low altitude).

Checked on the simulator's ground truth: no contact, no boundary violation, all three swarms
converged, every vehicle landed and disarmed, final positions close to the offline `simulate`.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.integration.test_fly_mission_files import mission_variant, swarmcover, vehicle_count

SOURCE = "plan_abraham_3swarms.yaml"
#: Three swarms interact more than two: the flown run may pick a nearby equilibrium; measured
#: max final-position error is reported by the demo and checked against this generous bound.
AGREEMENT_TOL_M = 2.0


@pytest.mark.slow
def test_three_swarms_from_a_plan_file_fly_to_convergence(tmp_path: Path, free_udp_base_port) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(vehicle_count(SOURCE)), source=SOURCE)
    out = tmp_path / "out"
    result = swarmcover("demo", str(mission), "--out", str(out), "--no-live", "--timeout", "400", timeout_s=500)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission"]["name"] == "abraham-plan-3-swarms"
    assert set(summary["swarm_reports"]) == {"red", "blue", "green"}
    assert summary["converged"] is True
    assert summary["collisions"] == 0 and summary["min_clearance_m"] >= 0.0
    assert summary["boundary_violations"] == 0
    assert summary["whole_recording"]["all_disarmed_at_end"] is True
    assert summary["agreement_with_simulate"]["final_position_error_m"]["max"] < AGREEMENT_TOL_M
