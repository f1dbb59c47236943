"""An aircraft that reacts to nobody, flown head-on through a covering swarm (issue 23).

One run of `benchmarks/intruder_campaign.py` through its own functions: the built-in simulator,
`swarmcover fly` over UDP covering with S1 alone, and the intruder (an extra simulator vehicle
whose ICAO address is no swarm's) flown by a plain pymavlink script at S1's top speed straight at
the covering vehicle nearest the area's middle once the swarm has settled. Judged from the
simulator's ground truth: first that the encounter was real (the intruder's line passed within
both radii of where its target was when the line started, so had the target stayed the discs
would have met), then that the planner kept the discs apart.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point

ROOT = Path(__file__).resolve().parents[2]


def load_campaign():
    spec = importlib.util.spec_from_file_location(
        "benchmarks_intruder_campaign", ROOT / "benchmarks" / "intruder_campaign.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


campaign = load_campaign()


@pytest.mark.long  # 80-90 s: with the long flights CI runs after the default suite
def test_head_on_intruder_at_full_speed_is_met_and_kept_clear(tmp_path: Path) -> None:
    # Low, at once, and a short line past the target: a run of the default suite's length.
    options = campaign.Options(altitude_m=5.0, start_delay_s=0.0, past_aim_m=10.0)
    row = campaign.fly_run(campaign.RunSpec(index=0, case="head_on", speed_fraction=1.0, seed=1), tmp_path, options)
    assert row["intruder_error"] is None, row
    assert row["trigger"] == "calm", row  # the line started on a settled swarm
    assert row["exit_code"] == 0, (tmp_path / "run000" / "fly.log").read_text()[-3000:]
    radius_sum_m = 4.0  # two discs of 2 m
    assert row["encounter_miss_m"] is not None and row["encounter_miss_m"] < radius_sum_m, row
    assert row["min_clearance_m"] is not None, row  # both airborne and level together at some point
    assert row["min_clearance_m"] >= 0.0, row
    assert row["contact_samples"] == 0, row


@pytest.mark.parametrize("autopilot, intruder_id", [("px4", 5), ("ardupilot", 42)])
def test_real_autopilot_vehicle_mission_adds_an_intruder_the_planner_does_not_know(
    tmp_path: Path, autopilot: str, intruder_id: int
) -> None:
    # What `--autopilot px4|ardupilot` starts its backend from, built without starting anything.
    base = campaign.port_block(6)
    mission = campaign.write_mission(tmp_path, base, altitude_m=None)
    plan = campaign.load_and_resolve(mission)
    area = campaign.area_polygon(np.asarray(plan.area.vertices_enu_m, dtype=float))
    home = campaign.staging_point(area, 1.0)
    assert campaign.intruder_system_id(autopilot, plan) == intruder_id
    path = campaign.write_vehicle_mission(tmp_path, mission, port=base + 4, system_id=intruder_id)
    vehicles = campaign.vehicle_plan(path, plan, home)
    *covering, intruder = vehicles.vehicles
    assert [(v.system_id, v.port, v.icao_address) for v in covering] == [
        (v.system_id, v.port, v.icao_address) for v in plan.vehicles
    ]
    assert (intruder.system_id, intruder.port, intruder.icao_address) == (intruder_id, base + 4, campaign.INTRUDER_ICAO)
    assert campaign.INTRUDER_ICAO not in {v.icao_address for v in plan.vehicles}
    assert intruder.start_enu_m.tolist() == home.tolist()
    assert not area.contains(Point(*home))  # it waits outside the area
    # PX4 SITL's rule (instance i has system id i+1) holds for every vehicle of the PX4 mission.
    if autopilot == "px4":
        assert all(v.system_id == v.global_index + 1 for v in vehicles.vehicles)


def test_resampled_truth_keeps_the_samples_and_interpolates_between_them() -> None:
    import intruder_geometry as geometry  # benchmarks/ is on the path once the campaign is loaded

    t = np.array([0.0, 0.1, 0.2])
    pos = np.array([[0.0, 0.0, 20.0], [0.3, 0.0, 20.0], [0.6, 0.3, 20.0]])
    tracks = geometry.TruthTracks(t, {1: pos}, {1: pos[:, 2]}, {1: np.array([False, True, True])})
    fine = geometry.resample_tracks(tracks, 50.0)
    assert fine.time_s.size == 11
    assert np.allclose(fine.pos_enu_m[1][::5], pos)
    assert np.allclose(fine.pos_enu_m[1][1], [0.06, 0.0, 20.0])
    assert fine.armed[1].tolist() == [False] * 5 + [True] * 6
