"""The autopilot fence on real PX4 v1.17: the preflight uploads the area as an inclusion polygon,
a polygon and a circle no-fly zone as exclusions and the vehicle's home as its rally point, sets
GF_ACTION / GF_MAX_VER_DIST / GF_PREDICT / GF_SOURCE, and reads all of it back equal."""

from __future__ import annotations

from pathlib import Path

import pytest
from shapely import Point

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


@pytest.mark.parametrize(("action", "gf_action"), [("hold", 2.0), ("land", 5.0)])
def test_px4_fence_uploaded_and_read_back_equal(tmp_path: Path, action: str, gf_action: float) -> None:
    plan = load(write_fence_mission(tmp_path, tag="px4", action=action))
    backend = Backend(plan, "px4", tmp_path).start()
    try:
        flight, mission = preflight_only(plan)
        try:
            fence = flight.report.fence
            record = fence["vehicles"]["S1-0"]
            # 4 inclusion vertices, 4 exclusion vertices, 1 circle.
            assert fence["enabled"] and fence["items"] == 9 and record["items"] == 9, fence
            assert record["params"]["GF_ACTION"] == gf_action
            assert record["params"]["GF_PREDICT"] == 0.0 and record["params"]["GF_SOURCE"] == 0.0
            # The ceiling, 25 m above the origin, counted from this vehicle's home.
            assert record["params"]["GF_MAX_VER_DIST"] == pytest.approx(record["ceiling_above_home_m"], abs=1e-3)
            assert 20.0 < record["ceiling_above_home_m"] < 30.0
            assert check_fence_on_vehicle(flight, mission) == []
        finally:
            flight._close()
    finally:
        backend.stop()


@pytest.mark.long
def test_px4_fence_holds_a_vehicle_flown_straight_at_a_no_fly_zone(tmp_path: Path) -> None:
    """The planner bypassed: one vehicle is flown at 3 m/s at the middle of the polygon zone. PX4's
    geofence (GF_ACTION Hold, GF_PREDICT 0) puts it in AUTO.LOITER once its position crosses the
    zone's edge and it stops past it (measured 3.03 m at 3 m/s): PX4 fences the centre, and late
    (docs/FENCE.md). Checked from ground truth: Hold, the centre at most 4 m inside the 11 m wide
    zone (it does not fly through)."""
    plan = load(write_fence_mission(tmp_path, tag="px4-breach"))
    backend = Backend(plan, "px4", tmp_path).start()
    try:
        flight, mission = preflight_only(plan)
        try:
            result = fly_straight_at_zone(flight, mission, target_enu_m=(40.5, 34.0))
        finally:
            flight._close()
    finally:
        backend.stop()
    truth = read_ground_truth(backend.truth_csv, plan)
    zone = plan.zones[0].polygon
    pos = truth["pos_enu_m"][:, 0, :]
    up = pos[:, 2] > 5.0
    depth_m = max(zone.exterior.distance(Point(p[:2])) if zone.contains(Point(p[:2])) else 0.0 for p in pos[up])
    gaps = zone_distances_m(truth, plan.zones[0], after_alt_m=5.0)
    print(f"PX4 fence: {result}; centre at most {depth_m:.2f} m inside the zone (closest outside {gaps.min():.2f} m)")
    assert result["mode"] == "AUTO.LOITER", result
    assert depth_m < 4.0, depth_m
