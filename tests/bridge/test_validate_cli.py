"""`swarmcover validate` on bad mission files: exit status 2 and the offending field named.

Every pre-flight check (and the schema's type and range checks) has a case here, run
through the real CLI in-process on a real YAML file in tmp_path.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from bridge.apps.cli import main
from tests.support.config_helpers import paper_mission, write_text, write_yaml

ROOT = Path(__file__).resolve().parents[2]
Mutation = Callable[[dict[str, Any]], None]


def run_validate(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["validate", str(path)])
    out, err = capsys.readouterr()
    return code, out, err


def expect_error(path: Path, capsys: pytest.CaptureFixture[str], *fields: str, reason: str | None = None) -> str:
    code, out, err = run_validate(path, capsys)
    assert code == 2, (code, out, err)
    assert "OK" not in out
    for field in fields:
        assert field in err, f"{field!r} not named in:\n{err}"
    if reason is not None:
        assert reason in err, f"{reason!r} not in:\n{err}"
    return err


def test_the_paper_mission_validates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_validate(write_yaml(tmp_path, paper_mission()), capsys)
    assert code == 0, err
    assert "OK" in out and "swarms: 2, vehicles: 8" in out and "42.50 m^2" in out


# --- the file itself -----------------------------------------------------------------------
def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    expect_error(tmp_path / "nope.yaml", capsys, "nope.yaml", reason="not found")


def test_empty_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    expect_error(write_text(tmp_path, "# only a comment\n"), capsys, "mission.yaml", reason="empty")


def test_yaml_syntax_error_names_the_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = "name: x\narea: {enu_m: [[1, 0], [6, 0]\nswarms: []\n"
    expect_error(write_text(tmp_path, text), capsys, "mission.yaml", reason="YAML syntax error at line")


def test_top_level_must_be_a_mapping(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    expect_error(write_text(tmp_path, "- 1\n- 2\n"), capsys, "(top level)", reason="expected a mapping")


# --- schema: keys, types, numbers -----------------------------------------------------------
def _set(path: str, value: Any) -> Mutation:
    """Mutation setting a dotted path like 'swarms.1.radius_m' (ints index lists)."""

    def mutate(m: dict[str, Any]) -> None:
        parts = path.split(".")
        node: Any = m
        for p in parts[:-1]:
            node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
        last = parts[-1]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value

    return mutate


SCHEMA_CASES = [
    # (id, mutation, field named, reason fragment)
    ("unknown key with hint", _set("swarms.0.radus_m", 0.2), "swarms[0].radus_m", "did you mean 'radius_m'"),
    ("missing key", lambda m: m["swarms"][0].pop("radius_m"), "swarms[0].radius_m", "missing"),
    ("string for a number", _set("swarms.1.max_speed_m_s", "1.0"), "swarms[1].max_speed_m_s", "expected a number"),
    ("bool for a number", _set("control.dt_s", True), "control.dt_s", "expected a number"),
    ("float for an int", _set("control.max_steps", 10.5), "control.max_steps", "integer"),
    ("zero radius", _set("swarms.0.radius_m", 0.0), "swarms[0].radius_m", "must be > 0"),
    ("negative radius", _set("swarms.1.radius_m", -0.2), "swarms[1].radius_m", "must be > 0"),
    ("zero speed", _set("swarms.0.max_speed_m_s", 0), "swarms[0].max_speed_m_s", "must be > 0"),
    ("negative gain", _set("swarms.0.gain", -1.0), "swarms[0].gain", "must be > 0"),
    ("zero rate", _set("control.rate_hz", 0), "control.rate_hz", "must be > 0"),
    ("zero tau", _set("control.tau_s", 0.0), "control.tau_s", "must be > 0"),
    ("negative dt", _set("control.dt_s", -0.1), "control.dt_s", "must be > 0"),
    ("negative margin", _set("swarms.0.safety_margin_m", -0.1), "swarms[0].safety_margin_m", "must be >= 0"),
    ("responsibility above 1", _set("control.foreign_responsibility", 1.5), "control.foreign_responsibility", "<= 1"),
    ("unknown planner", _set("control.planner", "fast"), "control.planner", "must be one of"),
    (
        "start with one number",
        _set("swarms.0.vehicles.1.start_enu_m", [2.0]),
        "swarms[0].vehicles[1].start_enu_m",
        "pair",
    ),
    (
        "start with three numbers",
        _set("swarms.0.vehicles.1.start_enu_m", [2.0, 1.0, 3.0]),
        "swarms[0].vehicles[1].start_enu_m",
        "too many",
    ),
    ("no vehicles", _set("swarms.1.vehicles", []), "swarms[1].vehicles", "at least 1"),
    ("no swarms", _set("swarms", []), "swarms", "at least 1"),
    ("two area sources", _set("area.latlon_deg", [[45.0, -73.0]] * 3), "area", "exactly one of"),
    (
        "no start",
        _set("swarms.0.vehicles.0", {"url": "udpin:127.0.0.1:14600"}),
        "swarms[0].vehicles[0]",
        "exactly one of start_enu_m",
    ),
    ("system id out of range", _set("swarms.0.vehicles.0.system_id", 256), "swarms[0].vehicles[0].system_id", "<= 255"),
    ("bad swarm name", _set("swarms.0.name", "S 1!"), "swarms[0].name", "not a valid name"),
    ("failsafe enum", _set("failsafe", {"on_vehicle_lost": "land"}), "failsafe.on_vehicle_lost", "must be one of"),
    ("sitl fault probability", _set("sitl", {"faults": {"loss_in": 1.5}}), "sitl.faults.loss_in", "<= 1"),
    (
        "vehicle fault type",
        _set("swarms.0.vehicles.0.faults", {"refuse_arm": "yes"}),
        "swarms[0].vehicles[0].faults.refuse_arm",
        "true or false",
    ),
    ("sitl unknown knob", _set("sitl", {"gcs_prt": 14550}), "sitl.gcs_prt", "did you mean 'gcs_port'"),
    ("density typo", _set("density", "uniformm"), "density", "uniform"),
    (
        "raster not rectangular",
        _set("density", {"raster": {"origin_enu_m": [0, 0], "cell_size_m": 1, "values": [[1, 2], [1]]}}),
        "density.raster.values",
        "same number",
    ),
    (
        "gaussian covariance not SPD",
        _set(
            "density",
            {"gaussian_mixture": {"components": [{"weight": 1, "mean_enu_m": [4, 4], "cov_enu_m2": [[1, 2], [2, 1]]}]}},
        ),
        "density.gaussian_mixture.components[0].cov_enu_m2",
        "positive definite",
    ),
]


@pytest.mark.parametrize(
    ("mutation", "field", "reason"), [c[1:] for c in SCHEMA_CASES], ids=[c[0] for c in SCHEMA_CASES]
)
def test_schema_errors_exit_2_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], mutation: Mutation, field: str, reason: str
) -> None:
    m = paper_mission()
    mutation(m)
    expect_error(write_yaml(tmp_path, m), capsys, field, reason=reason)


@pytest.mark.parametrize("spelling", [".nan", ".inf", "-.inf"])
def test_nan_and_infinity_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str], spelling: str) -> None:
    text = json.dumps(paper_mission())  # JSON is YAML
    text = text.replace('"radius_m": 0.2', f'"radius_m": {spelling}', 1)
    expect_error(write_text(tmp_path, text), capsys, "swarms[0].radius_m", reason="finite")


def test_several_errors_are_reported_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][0]["radius_m"] = -1
    m["swarms"][1]["gain"] = "fast"
    m["control"]["tau_s"] = 0
    err = expect_error(write_yaml(tmp_path, m), capsys, "swarms[0].radius_m", "swarms[1].gain", "control.tau_s")
    assert "3 problems" in err


# --- area geometry ---------------------------------------------------------------------------
# A non-convex area is no longer an error (it becomes a free space, with its own
# checks in test_zones_cli.py).
AREA_CASES = [
    ("self-intersecting", [[0, 0], [6, 6], [6, 0], [0, 6]], "self-intersecting"),
    ("two vertices", [[0, 0], [6, 0]], "at least 3 vertices"),
    ("collinear", [[0, 0], [3, 0], [6, 0]], "no area"),
    ("repeated vertex", [[1, 0], [6, 0], [6, 0], [8, 5], [5, 8], [0, 4]], "coincide"),
]


@pytest.mark.parametrize(("vertices", "reason"), [c[1:] for c in AREA_CASES], ids=[c[0] for c in AREA_CASES])
def test_bad_area_polygons(tmp_path: Path, capsys: pytest.CaptureFixture[str], vertices: list, reason: str) -> None:
    m = paper_mission()
    m["area"] = {"enu_m": vertices}
    expect_error(write_yaml(tmp_path, m), capsys, "area.enu_m", reason=reason)


def test_repeated_closing_vertex_is_accepted(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["area"]["enu_m"] = m["area"]["enu_m"] + [m["area"]["enu_m"][0]]
    code, out, err = run_validate(write_yaml(tmp_path, m), capsys)
    assert code == 0, err


# --- geography: ranges and swaps ----------------------------------------------------------------
def geo_mission() -> dict[str, Any]:
    """A small geographic mission near Montreal (an 80 m square), starts in ENU."""
    m = paper_mission()
    m["origin"] = {"lat_deg": 45.5, "lon_deg": -73.6, "alt_amsl_m": 30.0}
    m["area"] = {"latlon_deg": [[45.4997, -73.6005], [45.4997, -73.5995], [45.5003, -73.5995], [45.5003, -73.6005]]}
    for s, swarm in enumerate(m["swarms"]):
        swarm.pop("start_region_enu_m")
        swarm["vehicles"] = [{"start_enu_m": [-20.0 + 10 * k, -20.0 + 30 * s]} for k in range(3)]
    return m


def test_geo_mission_validates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_validate(write_yaml(tmp_path, geo_mission()), capsys)
    assert code == 0, err
    assert "45.5000000, -73.6000000" in out


def test_latitude_out_of_range_looks_swapped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Tokyo written [lon, lat]: the "latitude" 139.7 is out of range, the swapped pair is fine.
    m = geo_mission()
    m.pop("origin")
    m["area"]["latlon_deg"] = [
        [139.7 + dlon, 35.7 + dlat] for dlat, dlon in ([-3e-4, -5e-4], [-3e-4, 5e-4], [3e-4, 5e-4], [3e-4, -5e-4])
    ]
    expect_error(write_yaml(tmp_path, m), capsys, "area.latlon_deg[0]", reason="looks like [lon, lat] order")


def test_swap_detected_against_the_origin(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Montreal written [lon, lat]: (-73.6, 45.5) is a valid position in the Southern Ocean,
    # 15,700 km from the origin, but next to it read the other way round.
    m = geo_mission()
    m["area"]["latlon_deg"] = [[lon, lat] for lat, lon in m["area"]["latlon_deg"]]
    expect_error(write_yaml(tmp_path, m), capsys, "area.latlon_deg[0]", reason="look swapped")


def test_longitude_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = geo_mission()
    m["area"]["latlon_deg"][2] = [45.5003, 186.4]
    expect_error(write_yaml(tmp_path, m), capsys, "area.latlon_deg[2]", reason="longitude 186.4 is outside")


def test_latitude_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = geo_mission()
    m["area"]["latlon_deg"][1] = [95.0, 120.0]
    expect_error(write_yaml(tmp_path, m), capsys, "area.latlon_deg[1]", reason="latitude 95.0 is outside")


def test_origin_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = geo_mission()
    m["origin"]["lat_deg"] = -91.0
    expect_error(write_yaml(tmp_path, m), capsys, "origin.lat_deg", reason=">= -90")


def test_swap_detected_against_the_origin_at_low_latitude(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A site at (10.1, 45.2): swapped, the pairs still read as valid (45.2 N, 10.1 E), thousands
    # of km from the origin, while read swapped they lie next to it.
    m = geo_mission()
    m["origin"] = {"lat_deg": 10.1, "lon_deg": 45.2}
    m["area"]["latlon_deg"] = [[45.1997, 10.0995], [45.1997, 10.1005], [45.2003, 10.1005], [45.2003, 10.0995]]
    expect_error(write_yaml(tmp_path, m), capsys, "area.latlon_deg[0]", reason="look swapped")


def test_far_away_vertex_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = geo_mission()
    m["area"]["latlon_deg"][3] = [46.5003, -73.6005]  # a typo: 46 instead of 45
    expect_error(write_yaml(tmp_path, m), capsys, "area.latlon_deg[3]", reason="km from the origin")


def test_start_latlon_swapped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = geo_mission()
    m["swarms"][1]["vehicles"][0] = {"start_latlon_deg": [-73.6, 45.5]}
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].vehicles[0].start_latlon_deg", reason="look swapped")


def test_geodetic_start_in_a_local_mission(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][0]["vehicles"][0] = {"start_latlon_deg": [45.5, -73.6]}
    expect_error(
        write_yaml(tmp_path, m), capsys, "swarms[0].vehicles[0].start_latlon_deg", reason="needs a geodetic mission"
    )


# --- vehicles in the area ------------------------------------------------------------------------
def test_disc_larger_than_the_area(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][1]["radius_m"] = 3.9  # the pentagon's inscribed disc is ~3.2 m
    m["swarms"][1]["vehicles"] = [{"start_enu_m": [4, 4]}]
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].radius_m", reason="cannot fit in the area")


def test_too_many_discs_for_the_area(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    # 200 discs of radius 0.3 m cover ~56.5 m^2 > 0.907 x 42.5 m^2. Starts are spread so that
    # the overlap check is not what fires first; overlaps are reported too, which is fine.
    m["swarms"][0]["radius_m"] = 0.3
    m["swarms"][0]["vehicles"] = [{"start_enu_m": [1 + 0.03 * k, 1 + 0.01 * k]} for k in range(200)]
    expect_error(write_yaml(tmp_path, m), capsys, "swarms", reason="cannot fit in the area")


def test_start_outside_the_area(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][1]["vehicles"][2]["start_enu_m"] = [9.0, 1.0]
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].vehicles[2].start_enu_m", reason="outside the area")


def test_overlapping_starts_across_swarms(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][1]["vehicles"][3]["start_enu_m"] = [2.3, 1.0]  # 0.3 m from S1-0 and S1-2: radii sum 0.4
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].vehicles[3].start_enu_m", reason="overlaps")


def test_start_region_outside_the_area(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][1]["start_region_enu_m"] = [[6, 6], [9, 6], [9, 8], [6, 8]]
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].start_region_enu_m", reason="not inside the area")


def test_start_region_not_convex(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][0]["start_region_enu_m"] = [[1.5, 0.5], [3.5, 0.5], [2.5, 1.0], [3.5, 2.5], [1.5, 2.5]]
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[0].start_region_enu_m", reason="not convex")


# --- names and connections -------------------------------------------------------------------------
def test_duplicate_swarm_names(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][1]["name"] = "S1"
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].name", reason="duplicate swarm name")


def test_a_url_shared_by_two_swarms_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][0]["vehicles"][0]["url"] = "udpin:127.0.0.1:14600"
    m["swarms"][1]["vehicles"][1]["url"] = "udpin:127.0.0.1:14600"
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].vehicles[1].url", reason="of another swarm")


def test_a_udpout_url_shared_by_two_vehicles_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][0]["vehicles"][0]["url"] = "udpout:127.0.0.1:14600"
    m["swarms"][0]["vehicles"][1]["url"] = "udpout:127.0.0.1:14600"
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[0].vehicles[1].url", reason="only a udpin: endpoint")


def test_one_swarm_may_share_a_udpin_endpoint(tmp_path: Path) -> None:
    from bridge.mission import load_and_resolve

    m = paper_mission()
    for vehicle in m["swarms"][0]["vehicles"]:
        vehicle["url"] = "udpin:127.0.0.1:14600"
    plan = load_and_resolve(write_yaml(tmp_path, m))
    s1 = [v for v in plan.vehicles if v.swarm == "S1"]
    assert {v.url for v in s1} == {"udpin:127.0.0.1:14600"}
    assert len({v.system_id for v in s1}) == len(s1) == 4


def test_duplicate_listening_ports_on_different_hosts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][0]["vehicles"][0]["url"] = "udpin:0.0.0.0:14600"
    m["swarms"][0]["vehicles"][1]["url"] = "udpin:127.0.0.1:14600"
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[0].vehicles[1].url", reason="duplicate port 14600")


def test_default_port_clashing_with_an_explicit_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][1]["vehicles"][0]["url"] = "udpin:127.0.0.1:14540"  # vehicle 0's default
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].vehicles[0].url", reason="duplicate")


def test_outgoing_links_may_share_a_port_on_different_hosts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    for k, v in enumerate(m["swarms"][0]["vehicles"]):
        v["url"] = f"udpout:10.0.0.{k + 1}:14550"
    code, out, err = run_validate(write_yaml(tmp_path, m), capsys)
    assert code == 0, err


def test_duplicate_system_ids(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][1]["vehicles"][2]["system_id"] = 1  # vehicle 0's default
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].vehicles[2].system_id", reason="duplicate system id 1")


def test_invalid_url(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][0]["vehicles"][3]["url"] = "http://127.0.0.1:14540"
    expect_error(
        write_yaml(tmp_path, m), capsys, "swarms[0].vehicles[3].url", reason="not a pymavlink connection string"
    )


def test_port_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][0]["vehicles"][3]["url"] = "udpin:127.0.0.1:70000"
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[0].vehicles[3].url", reason="outside 1..65535")


def test_observe_feed_binding_a_vehicle_port(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][1]["observe"] = ["udpin:0.0.0.0:14541"]  # S1-1's default link
    expect_error(write_yaml(tmp_path, m), capsys, "swarms[1].observe[0]", reason="already bound")


def test_gcs_port_clashing_with_a_vehicle(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["sitl"] = {"gcs_port": 14542}
    expect_error(write_yaml(tmp_path, m), capsys, "sitl.gcs_port", reason="also a vehicle link")


# --- area files ----------------------------------------------------------------------------------------
def test_missing_area_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = geo_mission()
    m["area"] = {"file": "nowhere.geojson"}
    expect_error(write_yaml(tmp_path, m), capsys, "area.file", reason="not found")


def test_geojson_with_a_hole_is_a_zone(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A GeoJSON hole is not refused: it is a no-fly zone, and `validate` lists it.
    outer = [[-73.6005, 45.4997], [-73.5995, 45.4997], [-73.5995, 45.5003], [-73.6005, 45.5003], [-73.6005, 45.4997]]
    inner = [[-73.6001, 45.4999], [-73.5999, 45.4999], [-73.5999, 45.5001], [-73.6001, 45.4999]]
    (tmp_path / "holed.geojson").write_text(json.dumps({"type": "Polygon", "coordinates": [outer, inner]}))
    m = geo_mission()
    m["area"] = {"file": "holed.geojson"}
    code, out, err = run_validate(write_yaml(tmp_path, m), capsys)
    assert code == 0, err
    assert "zone holed.geojson: (geometry).coordinates[1]: polygon" in out


def test_geojson_written_lat_lon(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A site at 10 N 100 E written [lat, lon] in a GeoJSON file reads as latitude 100.
    ring = [[10.0, 100.0], [10.001, 100.0], [10.001, 100.001], [10.0, 100.001], [10.0, 100.0]]
    (tmp_path / "swapped.geojson").write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    m = geo_mission()
    m.pop("origin")
    m["area"] = {"file": "swapped.geojson"}
    expect_error(write_yaml(tmp_path, m), capsys, "area.file", reason="GeoJSON positions are [lon, lat]")


def test_montecarlo_needs_start_regions(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][1].pop("start_region_enu_m")
    code = main(["montecarlo", str(write_yaml(tmp_path, m)), "--runs", "1", "--out", str(tmp_path / "mc")])
    _, err = capsys.readouterr()
    assert code == 2
    assert "swarms[1].start_region_enu_m" in err
    assert not (tmp_path / "mc" / "runs.csv").exists()


def test_simulate_refuses_a_bad_mission_before_running(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = paper_mission()
    m["swarms"][0]["vehicles"][0]["start_enu_m"] = [-5, -5]
    out = tmp_path / "sim"
    code = main(["simulate", str(write_yaml(tmp_path, m)), "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 2 and "swarms[0].vehicles[0].start_enu_m" in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("content", "reason"),
    [(None, "not found"), ("abc123", "64 hex digits"), ("zz" * 32, "64 hex digits")],
    ids=["missing", "short", "not hex"],
)
def test_signing_key_file(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str | None, reason: str) -> None:
    if content is not None:
        (tmp_path / "key.hex").write_text(content)
    m = paper_mission()
    m["signing"] = {"key_file": "key.hex"}
    err = expect_error(write_yaml(tmp_path, m), capsys, "signing.key_file", reason=reason)
    if content is not None:
        assert content not in err  # a key is a secret: never echoed


def test_plan_with_a_no_fly_zone_is_listed_by_validate_and_refused_by_fly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A geofence exclusion is never dropped (which would fly through it): `validate` lists
    it as a zone, and the flight mission every `fly --swarm` process plans in carries it."""
    plan = json.loads((ROOT / "configs/areas/plains_of_abraham.plan").read_text(encoding="utf-8"))
    inclusion = plan["geoFence"]["polygons"][0]["polygon"]
    lat = sum(p[0] for p in inclusion) / len(inclusion)
    lon = sum(p[1] for p in inclusion) / len(inclusion)
    plan["geoFence"]["circles"] = [{"inclusion": False, "circle": {"center": [lat, lon], "radius": 15.0}, "version": 1}]
    (tmp_path / "areas").mkdir()
    (tmp_path / "areas" / "plains_of_abraham.plan").write_text(json.dumps(plan), encoding="utf-8")
    mission = tmp_path / "mission.yaml"
    mission.write_text((ROOT / "configs/plan_abraham_3swarms.yaml").read_text(encoding="utf-8"), encoding="utf-8")
    code, out, err = run_validate(mission, capsys)
    assert code == 0, err
    assert "zone plains_of_abraham.plan: geoFence.circles[0]: circle, 706.86 m^2" in out
    from bridge.flight.controller import swarm_mission_from_plan
    from bridge.mission import load_and_resolve

    free_space = swarm_mission_from_plan(load_and_resolve(mission), "red").free_space
    assert free_space is not None and len(free_space.holes_enu_m) == 1
    assert load_and_resolve(mission).area.area_m2 - free_space.area_m2 > 700.0  # the 706.86 m^2 circle, as a polygon
