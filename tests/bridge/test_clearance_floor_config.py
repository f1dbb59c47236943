"""`control.min_clearance_m`: default, explicit values, refusals, and where it goes."""

from __future__ import annotations

from pathlib import Path

import pytest

from bridge.flight.controller import swarm_mission_from_plan
from bridge.mission import MissionErrors, load_and_resolve
from planner.algorithm import clearance_floor_m
from tests.support.config_helpers import paper_mission, write_yaml

ROOT = Path(__file__).resolve().parents[2]


def test_default_floor_is_five_percent_of_the_smallest_radius_in_the_mission(tmp_path: Path) -> None:
    m = paper_mission()
    m["swarms"][1]["radius_m"] = 0.15  # S1 keeps 0.2 m
    plan = load_and_resolve(write_yaml(tmp_path, m))
    assert plan.avoidance.min_clearance_m == pytest.approx(0.0075)
    # Fixed for the mission: a planner seeing only the larger swarm keeps the same floor.
    assert clearance_floor_m(plan.swarm_params[:1], plan.avoidance) == pytest.approx(0.0075)


@pytest.mark.parametrize("value", [0, 0.0, 0.25])
def test_an_explicit_floor_is_taken_as_given(tmp_path: Path, value: float) -> None:
    m = paper_mission()
    m["control"]["min_clearance_m"] = value
    assert load_and_resolve(write_yaml(tmp_path, m)).avoidance.min_clearance_m == value


@pytest.mark.parametrize("value", [-0.01, "0.1", True, 1e6])
def test_a_bad_floor_is_refused_naming_the_field(tmp_path: Path, value: object) -> None:
    m = paper_mission()
    m["control"]["min_clearance_m"] = value
    with pytest.raises(MissionErrors) as exc:
        load_and_resolve(write_yaml(tmp_path, m))
    assert exc.value.field == "control.min_clearance_m"


def test_the_floor_reaches_the_flight_planner() -> None:
    plan = load_and_resolve(ROOT / "configs" / "paper_example2_geo.yaml")
    assert swarm_mission_from_plan(plan, "S1").avoidance.min_clearance_m == pytest.approx(0.1)  # 5 % of 2 m


def test_the_key_is_documented() -> None:
    assert "min_clearance_m" in (ROOT / "configs" / "README.md").read_text(encoding="utf-8")
