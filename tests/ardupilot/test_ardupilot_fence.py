"""The autopilot fence on real ArduCopter 4.6: the preflight uploads the area as an inclusion
polygon, a polygon and a circle no-fly zone as exclusions and the vehicle's home as its rally
point, sets FENCE_TYPE / FENCE_ACTION / FENCE_ALT_MAX / FENCE_MARGIN / FENCE_ENABLE, and reads all
of it back equal."""

from __future__ import annotations

from pathlib import Path

import pytest

from bridge.apps.demo import Backend
from tests.integration.fence_support import check_fence_on_vehicle, load, preflight_only, write_fence_mission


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
            assert params["FENCE_TYPE"] == 5.0 and params["FENCE_MARGIN"] == 1.0  # ceiling + polygons
            # The ceiling, 25 m above the origin, counted from this vehicle's home.
            assert params["FENCE_ALT_MAX"] == pytest.approx(record["ceiling_above_home_m"], abs=1e-3)
            assert 20.0 < record["ceiling_above_home_m"] < 30.0
            assert check_fence_on_vehicle(flight, mission) == []
        finally:
            flight._close()
    finally:
        backend.stop()
