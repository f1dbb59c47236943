"""Good mission files load and resolve into the planner inputs they describe."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pydantic
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from bridge.errors import ConfigError
from bridge.mission import (
    MissionErrors,
    MissionPlan,
    checks,
    load_and_resolve,
    load_mission,
    parse_mission,
    resolve_mission,
)
from bridge.mission.geo import MissionFrame
from planner.density import GaussianMixtureDensity, RasterDensity, UniformDensity
from tests.support.config_helpers import PENTAGON, paper_mission, write_yaml

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "configs").glob("*.yaml"))


def test_configs_are_shipped() -> None:
    names = {p.name for p in SHIPPED}
    for required in (
        "paper_example1.yaml",
        "paper_example2.yaml",
        "paper_montecarlo.yaml",
        "paper_3x10.yaml",
        "paper_example2_geo.yaml",
    ):
        assert required in names


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_shipped_config_validates(path: Path) -> None:
    plan = load_and_resolve(path)
    assert isinstance(plan, MissionPlan)
    for swarm in plan.swarms:
        inside = plan.area.contains(swarm.starts_enu_m)
        assert np.all(inside), swarm.name


def test_paper_mission_resolves_to_the_paper_geometry(tmp_path: Path) -> None:
    plan = load_and_resolve(write_yaml(tmp_path, paper_mission()))
    assert plan.origin is None and plan.frame is None
    assert plan.area.area_m2 == pytest.approx(42.5)
    assert [s.name for s in plan.swarms] == ["S1", "S2"]
    assert np.array_equal(plan.swarms[1].starts_enu_m, [[5, 6], [5, 6.5], [5.5, 6], [5.5, 6.5]])
    s1 = plan.swarm_params[0]
    assert (s1.radius_m, s1.max_speed_m_s, s1.gain, s1.safety_margin_m) == (0.2, 1.0, 1.0, 0.0)
    assert plan.avoidance.enabled and plan.avoidance.tau_s == 0.1 and plan.avoidance.dt_s == 0.1
    assert plan.avoidance.mode == "safe" and plan.avoidance.reference == "preferred"
    assert isinstance(plan.density, UniformDensity)
    assert plan.swarms[0].start_region_enu_m.shape == (4, 2)
    with pytest.raises(ConfigError):
        plan.swarm("S3")
    assert plan.swarm("S2") is plan.swarms[1]


def test_px4_sitl_connection_defaults_by_global_index(tmp_path: Path) -> None:
    m = paper_mission()
    m["swarms"][1]["vehicles"][1]["url"] = "udpin:127.0.0.1:15000"
    m["swarms"][1]["vehicles"][1]["system_id"] = 42
    plan = load_and_resolve(write_yaml(tmp_path, m))
    vehicles = plan.vehicles
    assert [v.global_index for v in vehicles] == list(range(8))
    assert vehicles[0].url == "udpin:127.0.0.1:14540" and vehicles[0].system_id == 1 and vehicles[0].port == 14540
    assert vehicles[4].url == "udpin:127.0.0.1:14544" and vehicles[4].system_id == 5
    assert vehicles[5].url == "udpin:127.0.0.1:15000" and vehicles[5].system_id == 42 and vehicles[5].port == 15000
    assert (vehicles[7].swarm, vehicles[7].index) == ("S2", 3)
    assert plan.swarms[0].ports == (14540, 14541, 14542, 14543)


def test_mission_and_plan_are_frozen(tmp_path: Path) -> None:
    path = write_yaml(tmp_path, paper_mission())
    mission = load_mission(path)
    with pytest.raises(pydantic.ValidationError):
        mission.name = "other"  # type: ignore[misc]
    plan = resolve_mission(mission, base_dir=tmp_path)
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.name = "other"  # type: ignore[misc]
    with pytest.raises(ValueError):
        plan.swarms[0].starts_enu_m[0, 0] = 99.0


def test_integers_are_accepted_for_floats_but_strings_are_not() -> None:
    m = paper_mission()
    m["swarms"][0]["radius_m"] = 1  # YAML writes 1 for 1.0
    mission = parse_mission(m)
    assert mission.swarms[0].radius_m == 1.0 and isinstance(mission.swarms[0].radius_m, float)
    m["swarms"][0]["radius_m"] = "1"
    with pytest.raises(MissionErrors) as exc:
        parse_mission(m)
    assert exc.value.field == "swarms[0].radius_m"


def test_geographic_area_lands_in_the_enu_frame_of_its_origin(tmp_path: Path) -> None:
    frame = MissionFrame.at(45.5, -73.6, 30.0)
    enu = np.array(PENTAGON, dtype=float) * 10.0
    latlon = frame.enu_to_geodetic(np.column_stack([enu, np.zeros(5)]))[:, :2]
    m = paper_mission()
    m["origin"] = {"lat_deg": 45.5, "lon_deg": -73.6, "alt_amsl_m": 30.0}
    m["area"] = {"latlon_deg": latlon.tolist()}
    for swarm in m["swarms"]:
        swarm["radius_m"] = 2.0
        swarm.pop("start_region_enu_m")
        for v in swarm["vehicles"]:
            v["start_enu_m"] = [10 * c for c in v["start_enu_m"]]
    # One start given in latitude and longitude instead: it must land where ENU says.
    start_ll = frame.enu_to_geodetic([50.0, 65.0, 0.0])[:2]
    m["swarms"][1]["vehicles"][1] = {"start_latlon_deg": start_ll.tolist()}
    plan = load_and_resolve(write_yaml(tmp_path, m))
    assert plan.origin_given and plan.origin.lat_deg == 45.5
    assert plan.area.area_m2 == pytest.approx(4250.0, rel=1e-6)
    # ConvexArea keeps the vertices (CCW, same start) in ENU metres.
    assert np.allclose(np.sort(plan.area.vertices_enu_m, axis=0), np.sort(enu, axis=0), atol=1e-6)
    assert np.allclose(plan.swarms[1].starts_enu_m[1], [50.0, 65.0], atol=1e-6)


def test_origin_defaults_to_the_area_centroid(tmp_path: Path) -> None:
    m = paper_mission()
    m["area"] = {"latlon_deg": [[45.4997, -73.6005], [45.4997, -73.5995], [45.5003, -73.5995], [45.5003, -73.6005]]}
    for s, swarm in enumerate(m["swarms"]):
        swarm.pop("start_region_enu_m")
        swarm["vehicles"] = [{"start_enu_m": [-20.0 + 10 * k, -20.0 + 30 * s]} for k in range(3)]
    plan = load_and_resolve(write_yaml(tmp_path, m))
    assert not plan.origin_given
    assert plan.origin.lat_deg == pytest.approx(45.5, abs=1e-9)
    assert plan.origin.lon_deg == pytest.approx(-73.6, abs=1e-9)
    assert np.allclose(plan.area.centroid_enu_m, 0.0, atol=1e-6)


def test_area_file_is_read_relative_to_the_mission(tmp_path: Path) -> None:
    ring = [[-73.6005, 45.4997], [-73.5995, 45.4997], [-73.5995, 45.5003], [-73.6005, 45.5003], [-73.6005, 45.4997]]
    (tmp_path / "areas").mkdir()
    (tmp_path / "areas" / "field.geojson").write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    m = paper_mission()
    m["area"] = {"file": "areas/field.geojson"}
    for s, swarm in enumerate(m["swarms"]):
        swarm.pop("start_region_enu_m")
        swarm["vehicles"] = [{"start_enu_m": [-20.0 + 10 * k, -20.0 + 30 * s]} for k in range(3)]
    sub = tmp_path / "missions"
    sub.mkdir()
    m["area"]["file"] = "../areas/field.geojson"
    plan = load_and_resolve(write_yaml(sub, m))
    assert plan.area.area_m2 == pytest.approx(78.0 * 66.7, rel=0.01)
    assert "field.geojson" in plan.area_source


def test_non_uniform_densities_are_built(tmp_path: Path) -> None:
    m = paper_mission()
    m["density"] = {
        "gaussian_mixture": {"components": [{"weight": 2.0, "mean_enu_m": [4, 4], "cov_enu_m2": [[1, 0.2], [0.2, 2]]}]}
    }
    plan = load_and_resolve(write_yaml(tmp_path, m))
    assert isinstance(plan.density, GaussianMixtureDensity)
    m["density"] = {"raster": {"origin_enu_m": [0, 0], "cell_size_m": 1.0, "values": [[1.0] * 8] * 8}}
    plan = load_and_resolve(write_yaml(tmp_path, m))
    assert isinstance(plan.density, RasterDensity)
    mass, _, _ = plan.density.moments(plan.area.vertices_enu_m)
    assert mass == pytest.approx(42.5, rel=1e-9)


def test_density_without_mass_in_the_area_is_refused(tmp_path: Path) -> None:
    m = paper_mission()
    m["density"] = {"raster": {"origin_enu_m": [100, 100], "cell_size_m": 1.0, "values": [[1.0]]}}
    with pytest.raises(MissionErrors) as exc:
        load_and_resolve(write_yaml(tmp_path, m))
    assert exc.value.field == "density.raster"


def test_sitl_knobs_and_faults_pass_through_as_plain_data(tmp_path: Path) -> None:
    m = paper_mission()
    m["sitl"] = {
        "gcs_port": 14550,
        "adsb_range_m": 300.0,
        "telemetry_rate_hz": 10,
        "physics_rate_hz": 50,
        "faults": {"loss_in": 0.1, "latency_s": 0.05},
    }
    m["swarms"][1]["vehicles"][0]["faults"] = {"refuse_arm": True, "loss_in": 0.0}
    m["signing"] = {"key_file": "key.hex"}
    (tmp_path / "key.hex").write_text("00112233445566778899aabbccddeeff" * 2 + "\n")
    (tmp_path / "key.hex").chmod(0o600)  # a key others can read is refused
    m["failsafe"] = {"on_vehicle_lost": "continue"}
    plan = load_and_resolve(write_yaml(tmp_path, m))
    assert plan.sitl["gcs_port"] == 14550 and plan.sitl["adsb_range_m"] == 300.0
    assert plan.vehicles[0].faults == {"loss_in": 0.1, "latency_s": 0.05}
    assert plan.vehicles[4].faults == {"loss_in": 0.0, "latency_s": 0.05, "refuse_arm": True}
    assert plan.mission.signing.require is True
    assert plan.signing_required and plan.signing_key_hex == "00112233445566778899aabbccddeeff" * 2
    assert plan.mission.failsafe.on_vehicle_lost == "continue"
    assert plan.mission.failsafe.on_command_refused == "hold_all"


def test_telemetry_rate_above_physics_rate_is_refused(tmp_path: Path) -> None:
    m = paper_mission()
    m["sitl"] = {"telemetry_rate_hz": 100, "physics_rate_hz": 50}
    with pytest.raises(MissionErrors) as exc:
        load_and_resolve(write_yaml(tmp_path, m))
    assert exc.value.field == "sitl.telemetry_rate_hz"


def test_errors_carry_every_field(tmp_path: Path) -> None:
    m = paper_mission()
    m["swarms"][1]["name"] = "S1"
    m["swarms"][0]["vehicles"][0]["start_enu_m"] = [20, 20]
    with pytest.raises(MissionErrors) as exc:
        load_and_resolve(write_yaml(tmp_path, m))
    fields = {e.field for e in exc.value.errors}
    assert {"swarms[1].name", "swarms[0].vehicles[0].start_enu_m"} <= fields
    assert str(tmp_path) in str(exc.value)


def test_a_local_mission_has_no_frame_to_fly_with(tmp_path: Path) -> None:
    plan = load_and_resolve(write_yaml(tmp_path, paper_mission()))
    with pytest.raises(ConfigError) as exc:
        plan.require_frame()
    assert exc.value.field == "origin"
    m = paper_mission()
    m["origin"] = {"lat_deg": 45.5, "lon_deg": -73.6, "alt_amsl_m": 30.0}
    plan = load_and_resolve(write_yaml(tmp_path, m))
    assert plan.require_frame().origin.alt_amsl_m == 30.0
    assert plan.area.area_m2 == pytest.approx(42.5)  # enu_m stays in metres about the origin


# --- the geometric checks as properties ----------------------------------------------------
@settings(deadline=None, max_examples=40)
@given(st.integers(0, 2**32 - 1), st.integers(4, 12), st.floats(1.0, 1000.0))
def test_convex_hulls_pass_and_a_dented_hull_fails(seed: int, n: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-scale, scale, size=(n, 2))
    hull = pts[ConvexHull(pts).vertices]  # CCW, convex
    if len(hull) < 4:
        return
    assert checks.polygon_problems(hull) == []
    assert checks.convexity_problems(hull) == []
    assert checks.convexity_problems(hull[::-1]) == []  # orientation does not matter
    # Push the midpoint of the longest edge well inside: that vertex becomes reflex.
    edges = np.roll(hull, -1, axis=0) - hull
    k = int(np.argmax(np.linalg.norm(edges, axis=1)))
    centroid = hull.mean(axis=0)
    mid = hull[k] + 0.5 * edges[k]
    dent = mid + 0.3 * (centroid - mid)
    dented = np.insert(hull, k + 1, dent, axis=0)
    problems = checks.convexity_problems(dented)
    assert problems and f"reflex vertex {k + 1}" in problems[0]
    assert 0.0 < checks.inradius_m(hull) <= 0.5 * float(np.ptp(hull, axis=0).min()) + 1e-9
