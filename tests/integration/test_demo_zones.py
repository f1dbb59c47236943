"""End to end in a free space with a no-fly zone: `configs/paper_example2_geo_disc.yaml` (the
geographic Example 2 with a no-fly disc of 8 m radius in the middle) flown by `swarmcover demo`
on the built-in simulator, one `fly --swarm` process per swarm planning in F from its own
telemetry, vehicles on free ports and 5 m up so takeoff and landing are short.

Checked on the simulator's ground truth, continuously (each straight segment between samples,
discs counted, takeoff and landing included): no disc ever enters the zone or leaves the area,
no contact, both swarms converge, the coverage cost over F within `COST_TOL_RELATIVE` of the
offline `simulate` in F; and what the operator gets carries the zone (the GeoJSON's area has it
as a hole and as a feature of its own, the report says the zone violations).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.integration.test_fly_mission_files import mission_variant, swarmcover, vehicle_count

pytestmark = pytest.mark.long

SOURCE = "paper_example2_geo_disc.yaml"
#: As tests/integration/test_demo_example2.py: flown and offline settle in nearby equilibria.
COST_TOL_RELATIVE = 0.02


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, object]:
    from bridge.apps.netports import free_udp_port_block

    tmp = tmp_path_factory.mktemp("demo-zones")
    mission = mission_variant(tmp, free_udp_port_block(vehicle_count(SOURCE)), source=SOURCE)
    out = tmp / "out"
    result = swarmcover("demo", str(mission), "--out", str(out), "--no-live", "--timeout", "240", timeout_s=330)
    return mission, out, result


def test_demo_in_free_space_converges_clear_of_the_zone(demo_run) -> None:
    _mission, out, result = demo_run
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True
    assert summary["collisions"] == 0
    assert summary["zone_violations"] == 0 and summary["boundary_violations"] == 0
    whole = summary["whole_recording"]
    assert whole["zone_violations"] == 0 and whole["boundary_violations"] == 0
    assert whole["min_zone_clearance_m"] >= 0.0
    assert whole["min_clearance_m"] >= 0.0 and whole["all_disarmed_at_end"] is True
    assert "zone violations 0" in result.stdout


def test_demo_in_free_space_covers_as_offline_simulate_does(demo_run) -> None:
    _mission, out, _result = demo_run
    agreement = json.loads((out / "summary.json").read_text())["agreement_with_simulate"]
    assert agreement["offline_converged"]
    assert agreement["total_final_cost"]["relative_difference"] < COST_TOL_RELATIVE, agreement


def test_demo_outputs_carry_the_zone(demo_run) -> None:
    from shapely.geometry import Point, shape

    _mission, out, _result = demo_run
    features = json.loads((out / "flight.geojson").read_text())["features"]
    area = next(f for f in features if f["properties"]["kind"] == "area")
    zones = [f for f in features if f["properties"]["kind"] == "no_fly_zone"]
    assert len(area["geometry"]["coordinates"]) == 2  # the outer ring and the zone as its hole
    assert len(zones) == 1 and zones[0]["properties"]["shape"] == "circle"
    assert zones[0]["properties"]["radius_m"] == pytest.approx(8.0)
    # No trajectory point inside the zone (lon/lat degrees; the zone is 8 m across a 1e-4 degree scale).
    zone = shape(zones[0]["geometry"])
    for f in features:
        if f["properties"]["kind"] == "trajectory":
            assert not any(zone.contains(Point(c[0], c[1])) for c in f["geometry"]["coordinates"])
    assert (out / "flight.png").stat().st_size > 10_000
