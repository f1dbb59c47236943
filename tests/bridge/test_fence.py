"""The autopilot fence from the mission: the `fence:` keys (bad values exit 2 naming the field),
the items built from the area and its zones (back to ENU within a centimetre, nothing dropped),
the rally point, and each firmware's fence parameters."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bridge.apps.cli import main
from bridge.autopilots.ardupilot import ArduPilotAutopilot
from bridge.autopilots.px4 import Px4Autopilot
from bridge.errors import ConfigError
from bridge.flight.fence import fence_items, fence_plan_from_mission, rally_items
from bridge.flight.mission import swarm_mission_from_plan
from bridge.mavlink.mission_items import E7_PER_DEG, MissionCmd, MissionFrame
from bridge.mission import load_and_resolve
from bridge.mission.plan import ZonePlan
from tests.support.config_helpers import write_yaml

ROOT = Path(__file__).resolve().parents[2]


def _mission(**fence: Any) -> dict[str, Any]:
    mission: dict[str, Any] = {
        "name": "fence",
        "origin": {"lat_deg": 52.4735, "lon_deg": 13.4010, "alt_amsl_m": 45.0},
        "area": {
            # An L: non-convex, so the fence must be the L itself, not the planner's hull.
            "enu_m": [[0, 0], [60, 0], [60, 20], [20, 20], [20, 50], [0, 50]],
            "exclusions": [
                {"enu_m": [[35, 5], [45, 5], [45, 12], [35, 12]]},
                {"center_enu_m": [10, 38], "radius_m": 4.0},
            ],
        },
        "swarms": [
            {
                "name": "S1",
                "radius_m": 1.0,
                "max_speed_m_s": 2.0,
                "altitude_m": 12.0,
                "vehicles": [{"start_enu_m": [5, 5]}],
            },
            {
                "name": "S2",
                "radius_m": 1.0,
                "max_speed_m_s": 2.0,
                "altitude_m": 15.0,
                "vehicles": [{"start_enu_m": [50, 10]}],
            },
        ],
    }
    if fence:
        mission["fence"] = fence
    return mission


def _validate(tmp_path: Path, capsys: pytest.CaptureFixture[str], mission: dict[str, Any]) -> tuple[int, str]:
    path = write_yaml(tmp_path, name="m.yaml", data=mission)
    code = main(["validate", str(path)])
    return code, capsys.readouterr().err


@pytest.mark.parametrize(
    ("fence", "field", "reason"),
    [
        ({"action": "return"}, "fence.action", "hold"),
        ({"ceiling_m": 14.0}, "fence.ceiling_m", "swarms[1].altitude_m (15 m)"),
        ({"ceiling_m": 12.5}, "fence.ceiling_m", "swarms[0].altitude_m (12 m)"),
        ({"ceiling_m": -3.0}, "fence.ceiling_m", "must be > 0.0"),
        ({"ceiling_m": "20"}, "fence.ceiling_m", ""),
        ({"enabled": "yes"}, "fence.enabled", ""),
        ({"radius_m": 10.0}, "fence.radius_m", ""),
    ],
)
def test_bad_fence_keys_exit_2_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fence: dict[str, Any], field: str, reason: str
) -> None:
    code, err = _validate(tmp_path, capsys, _mission(**fence))
    assert code == 2, err
    assert field in err and reason in err, err


def test_default_ceiling_is_the_highest_swarm_altitude_plus_10_m(tmp_path: Path) -> None:
    plan = load_and_resolve(write_yaml(tmp_path, name="m.yaml", data=_mission()))
    fence = fence_plan_from_mission(plan)
    assert fence.enabled and fence.action == "hold" and fence.ceiling_m == 25.0
    assert (
        fence_plan_from_mission(
            load_and_resolve(write_yaml(tmp_path, name="c.yaml", data=_mission(ceiling_m=40.0)))
        ).ceiling_m
        == 40.0
    )


def test_items_are_the_l_its_polygon_and_its_circle_back_within_a_centimetre(tmp_path: Path) -> None:
    plan = load_and_resolve(write_yaml(tmp_path, name="m.yaml", data=_mission()))
    assert plan.frame is not None and plan.free_space is not None
    items = fence_items(fence_plan_from_mission(plan), plan.frame)
    commands = [i.command for i in items]
    assert commands == [MissionCmd.FENCE_POLYGON_VERTEX_INCLUSION] * 6 + [
        MissionCmd.FENCE_POLYGON_VERTEX_EXCLUSION
    ] * 4 + [MissionCmd.FENCE_CIRCLE_EXCLUSION]
    assert all(i.frame == MissionFrame.GLOBAL for i in items)
    assert [i.param1 for i in items] == [6.0] * 6 + [4.0] * 4 + [4.0]  # vertex counts, then the radius
    latlon = np.array([[i.lat_e7 / E7_PER_DEG, i.lon_e7 / E7_PER_DEG] for i in items])
    enu = plan.frame.latlon_to_enu(latlon)
    inclusion = {tuple(np.round(p, 6)) for p in np.asarray(plan.free_space.outer_enu_m)}
    for p in enu[:6]:
        assert min(np.hypot(*(np.array(q) - p)) for q in inclusion) < 0.01
    hole = plan.zones[0].ring_enu_m
    for p in enu[6:10]:
        assert float(np.min(np.linalg.norm(hole - p, axis=1))) < 0.01
    assert float(np.linalg.norm(enu[10] - np.array([10.0, 38.0]))) < 0.01


def test_a_zone_the_fence_cannot_carry_is_refused_naming_its_field(tmp_path: Path) -> None:
    plan = load_and_resolve(write_yaml(tmp_path, name="m.yaml", data=_mission()))
    assert plan.frame is not None
    fence = fence_plan_from_mission(plan)
    odd = ZonePlan(source="area.exclusions[2]", field="area.exclusions[2]", kind="ellipse", vertices_enu_m=None)
    with pytest.raises(ConfigError, match=r"area.exclusions\[2\].*kind 'ellipse'.*refused"):
        fence_items(type(fence)(**{**fence.__dict__, "zones": (*fence.zones, odd)}), plan.frame)


def test_fence_disabled_builds_no_items_and_the_swarm_mission_carries_the_fence(tmp_path: Path) -> None:
    on = swarm_mission_from_plan(load_and_resolve(write_yaml(tmp_path, name="on.yaml", data=_mission())), "S1")
    off = swarm_mission_from_plan(
        load_and_resolve(write_yaml(tmp_path, name="off.yaml", data=_mission(enabled=False))), "S1"
    )
    assert len(on.fence_items) == 11 and on.fence is not None and on.fence.enabled
    assert off.fence_items == () and off.fence is not None and not off.fence.enabled


def test_rally_point_is_the_home_at_whole_metres() -> None:
    (item,) = rally_items(home_lat_deg=52.47351234, home_lon_deg=13.40105678, alt_above_home_m=19.6)
    assert item.command == MissionCmd.RALLY_POINT and item.frame == MissionFrame.GLOBAL_RELATIVE_ALT
    assert (item.lat_e7, item.lon_e7, item.alt_m) == (524735123, 134010568, 20.0)


def test_px4_fence_params_hold_and_land() -> None:
    hold = {r.name: r.value for r in Px4Autopilot().fence_params(action="hold", ceiling_above_home_m=22.5)}
    land = {r.name: r.value for r in Px4Autopilot().fence_params(action="land", ceiling_above_home_m=22.5)}
    assert hold == {"GF_ACTION": 2.0, "GF_MAX_VER_DIST": 22.5, "GF_PREDICT": 0.0, "GF_SOURCE": 0.0}
    assert land["GF_ACTION"] == 5.0


def test_ardupilot_fence_params_brake_or_land_and_land_enable_last() -> None:
    hold = ArduPilotAutopilot().fence_params(action="hold", ceiling_above_home_m=22.5, radius_m=2.0)
    assert [r.name for r in hold][-1] == "FENCE_ENABLE"
    values = {r.name: r.value for r in hold}
    assert values == {
        "FENCE_TYPE": 5.0,
        "FENCE_ACTION": 4.0,
        "FENCE_ALT_MAX": 22.5,
        "FENCE_MARGIN": 2.5,  # the radius and the allowance for AC_Avoid's overshoot
        "FENCE_ENABLE": 1.0,
    }
    land = {r.name: r.value for r in ArduPilotAutopilot().fence_params(action="land", ceiling_above_home_m=22.5)}
    assert land["FENCE_ACTION"] == 2.0


def test_every_shipped_mission_builds_its_fence() -> None:
    # A shipped mission whose zones the fence could not carry would refuse to fly on a real autopilot.
    for path in sorted((ROOT / "configs").glob("*.yaml")):
        plan = load_and_resolve(path)
        if plan.frame is None:
            continue
        items = fence_items(fence_plan_from_mission(plan), plan.frame)
        assert len(items) >= 3 + len(plan.zones), path
