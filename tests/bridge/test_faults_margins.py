"""The automatic avoidance margin: from the mission file to the planner's input.

`swarms[i].auto_margin` in a real YAML file -> `SwarmMission.margins` -> the `SwarmParams`
handed to `plan_step` for a foreign swarm seen through traffic reports (its reports' age) and
for a stale track (inflation plus noise). No sockets: the flight's planner input is built from
a track table fed directly, on an injected clock.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from bridge.apps.cli import main
from bridge.flight.controller import SwarmFlight, swarm_mission_from_plan
from bridge.mission.connections import SITL_ICAO_BASE
from bridge.flight.tracking import MarginModel, TrackReport
from bridge.mission import load_and_resolve

ROOT = Path(__file__).resolve().parents[2]
AUTO = {"k_sigma": 3.0, "pos_noise_m": 0.5, "latency_s": 0.1, "max_m": 2.5}


def _mission(tmp_path: Path, auto: dict | None = AUTO) -> Path:
    data = yaml.safe_load((ROOT / "configs" / "paper_example2_geo.yaml").read_text(encoding="utf-8"))
    if auto is not None:
        for swarm in data["swarms"]:
            swarm["auto_margin"] = dict(auto)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def test_margin_model_adds_k_sigma_and_speed_times_latency_plus_age() -> None:
    model = MarginModel(base_m=0.5, k_sigma=3.0, pos_noise_m=0.2, latency_s=0.1, speed_m_s=3.0)
    assert model.margin_m(0.0) == pytest.approx(0.5 + 0.6 + 0.3)
    assert model.margin_m(0.4) == pytest.approx(0.5 + 0.6 + 1.5)
    assert model.margin_m(-1.0) == model.margin_m(0.0)  # a report stamped ahead of us counts as new
    assert model.noise_m() == pytest.approx(1.1)
    capped = MarginModel(base_m=0.5, k_sigma=3.0, pos_noise_m=0.2, speed_m_s=3.0, max_auto_m=1.0)
    assert capped.margin_m(100.0) == pytest.approx(1.5)
    with pytest.raises(ValueError):
        MarginModel(k_sigma=-1.0)


def test_measured_margin_model_takes_the_filter_sigma_and_the_measured_latency() -> None:
    model = MarginModel(base_m=0.5, k_sigma=3.0, speed_m_s=3.0, measured=True)
    # The age is inside the filter's sigma (predicted to now): it adds nothing by itself.
    assert model.margin_m(5.0, sigma_m=0.2, latency_s=0.05) == pytest.approx(0.5 + 0.6 + 0.15)
    assert model.margin_m(0.0, sigma_m=0.0, latency_s=0.0) == pytest.approx(0.5)
    assert model.noise_m(0.2) == pytest.approx(1.1)


def test_auto_margin_in_the_mission_reaches_every_swarm_model(tmp_path: Path) -> None:
    plan = load_and_resolve(_mission(tmp_path))
    mission = swarm_mission_from_plan(plan, "S1")
    for name in ("S1", "S2"):
        model = mission.margin_model(name)
        assert (model.base_m, model.k_sigma, model.pos_noise_m, model.latency_s, model.speed_m_s, model.max_auto_m) == (
            0.5,
            3.0,
            0.5,
            0.1,
            3.0,
            2.5,
        )
    # No auto_margin: measured in flight by default, or off when asked.
    bare = swarm_mission_from_plan(load_and_resolve(_mission(tmp_path, None)), "S1").margin_model("S2")
    assert bare == MarginModel(base_m=0.5, k_sigma=3.0, speed_m_s=3.0, measured=True)
    data = yaml.safe_load(_mission(tmp_path, None).read_text(encoding="utf-8"))
    data.setdefault("control", {})["measured_margin"] = False
    off = tmp_path / "off.yaml"
    off.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    assert swarm_mission_from_plan(load_and_resolve(off), "S1").margin_model("S2") == MarginModel(base_m=0.5)


@pytest.mark.parametrize(
    ("auto", "field"),
    [
        ({"k_sigma": -1.0}, "swarms[0].auto_margin.k_sigma"),
        ({"pos_noise_m": math.nan}, "swarms[0].auto_margin.pos_noise_m"),
        ({"sigma": 1.0}, "swarms[0].auto_margin.sigma"),
    ],
)
def test_bad_auto_margin_is_refused_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], auto: dict, field: str
) -> None:
    data = yaml.safe_load(_mission(tmp_path, None).read_text(encoding="utf-8"))
    data["swarms"][0]["auto_margin"] = auto
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    assert main(["validate", str(path)]) == 2
    assert field in capsys.readouterr().err


def test_foreign_swarm_and_stale_track_get_the_margin_of_their_age(tmp_path: Path) -> None:
    now = [100.0]
    mission = swarm_mission_from_plan(load_and_resolve(_mission(tmp_path)), "S1")
    flight = SwarmFlight(mission, clock=lambda: now[0])
    s2 = [v for v in mission.vehicles if v.swarm == "S2"]
    # S2-0 heard 0.4 s ago (fresh), S2-1 heard 5 s ago (stale: past track_stale_after_s); each
    # heard twice, half a second apart (a confirmed track: a one-off report never coasts).
    for vehicle, age_s in ((s2[0], 0.4), (s2[1], 5.0)):
        key = SITL_ICAO_BASE + vehicle.system_id
        flight._track_swarm[key] = "S2"
        for earlier_s in (0.5, 0.0):
            flight.tracks.update(
                TrackReport(
                    key=key,
                    pos_enu_m=(50.0, 60.0 + age_s),
                    vel_enu_m_s=(0.0, 0.0),
                    alt_m=5.0,
                    t_s=now[0] - age_s - earlier_s,
                )
            )
    obstacles = flight._obstacles(now[0], active=[])
    fresh = [p for p, pos, _ in obstacles if p.name == "S2"]
    assert len(fresh) == 1
    # 0.5 fixed + min(2.5, 3 x 0.5 + 3 m/s x (0.1 + 0.4)) = 0.5 + 2.5 (capped)
    assert fresh[0].safety_margin_m == pytest.approx(0.5 + 2.5)
    stale = [p for p, _, _ in obstacles if p.name.startswith("track-")]
    assert len(stale) == 1
    # Stale: max speed x age (3 m/s x 5 s) for where it may have gone, plus fixed + k sigma.
    assert stale[0].safety_margin_m == pytest.approx(3.0 * 5.0 + 0.5 + 1.5)
    assert stale[0].radius_m == 2.0
