"""The autopilot fence on real ArduCopter 4.6: the preflight uploads the area as an inclusion
polygon, a polygon and a circle no-fly zone as exclusions and the vehicle's home as its rally
point, sets FENCE_TYPE / FENCE_ACTION / FENCE_ALT_MAX / FENCE_MARGIN / FENCE_ENABLE, and reads all
of it back equal."""

from __future__ import annotations

from pathlib import Path

import pytest

from bridge.apps.demo import Backend
from bridge.apps.flown import read_ground_truth
from tests.integration.fence_support import (
    check_fence_on_vehicle,
    fly_straight_at_zone,
    load,
    preflight_only,
    write_fence_mission,
    zone_distances_m,
)


@pytest.mark.long  # an ArduCopter boot for each (about 45 s)
@pytest.mark.parametrize(("action", "fence_action"), [("hold", 4.0), ("land", 2.0)])
def test_ardupilot_fence_uploaded_and_read_back_equal(tmp_path: Path, action: str, fence_action: float) -> None:
    plan = load(write_fence_mission(tmp_path, tag="ardupilot", action=action))
    backend = Backend(plan, "ardupilot", tmp_path).start()
    try:
        flight, mission = preflight_only(plan)
        try:
            fence = flight.report.fence
            record = fence["vehicles"]["S1-0"]
            # 4 inclusion vertices, 4 exclusion vertices, 1 circle.
            assert fence["enabled"] and fence["items"] == 9 and record["items"] == 9, fence
            params = record["params"]
            assert params["FENCE_ACTION"] == fence_action and params["FENCE_ENABLE"] == 1.0
            assert params["FENCE_TYPE"] == 5.0 and params["FENCE_MARGIN"] == 2.5  # ceiling + polygons; radius + 0.5
            # The ceiling, 25 m above the origin, counted from this vehicle's home.
            assert params["FENCE_ALT_MAX"] == pytest.approx(record["ceiling_above_home_m"], abs=1e-3)
            assert 20.0 < record["ceiling_above_home_m"] < 30.0
            assert check_fence_on_vehicle(flight, mission) == []
        finally:
            flight._close()
    finally:
        backend.stop()


@pytest.mark.long
def test_ardupilot_fence_brakes_a_vehicle_flown_straight_at_a_no_fly_zone(tmp_path: Path) -> None:
    """The planner bypassed: one vehicle is flown in GUIDED at 3 m/s at the middle of the polygon
    zone. ArduCopter's fence avoidance (FENCE_MARGIN = the disc radius) must stop it before its disc
    (radius 2 m) reaches the zone, from ground truth; it stays in GUIDED, never breaching (FENCE_ACTION
    4, Brake or Land, is for a breach)."""
    plan = load(write_fence_mission(tmp_path, tag="ardupilot-breach"))
    backend = Backend(plan, "ardupilot", tmp_path).start()
    try:
        flight, mission = preflight_only(plan)
        try:
            result = fly_straight_at_zone(flight, mission, target_enu_m=(40.5, 34.0))
        finally:
            flight._close()
    finally:
        backend.stop()
    truth = read_ground_truth(backend.truth_csv, plan)
    gaps = zone_distances_m(truth, plan.zones[0], after_alt_m=5.0)
    print(f"ArduPilot fence: {result}; closest approach of the centre to the zone {gaps.min():.2f} m")
    assert result["mode"] in ("GUIDED", "BRAKE"), result
    assert gaps.min() > plan.swarms[0].params.radius_m, gaps.min()
