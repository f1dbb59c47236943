"""Mission YAML no-fly zones and non-convex areas: `validate` accepts them and lists
every zone; each error names its field (exit 2); the flight mission carries F to the planner
(`fly` and `demo` fly in it: tests/integration/test_demo_zones.py), and the fault campaigns,
written for convex areas, refuse it before any link is opened or process started."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.bridge.test_validate_cli import expect_error, run_validate
from tests.support.config_helpers import paper_mission, write_yaml

ROOT = Path(__file__).resolve().parents[2]
SQUARE = [[0, 0], [10, 0], [10, 10], [0, 10]]


def _square_mission(zones: list[dict[str, Any]], *, radius_m: float = 0.2) -> dict[str, Any]:
    """Two swarms of two in the corners of a 10 m square, with `zones` as area.exclusions."""
    return {
        "name": "square-zones",
        "area": {"enu_m": SQUARE, "exclusions": zones},
        "swarms": [
            {
                "name": "A",
                "radius_m": radius_m,
                "max_speed_m_s": 1.0,
                "vehicles": [{"start_enu_m": [0.5, 0.5]}, {"start_enu_m": [1.5, 0.5]}],
            },
            {
                "name": "B",
                "radius_m": radius_m,
                "max_speed_m_s": 1.0,
                "vehicles": [{"start_enu_m": [9.5, 9.5]}, {"start_enu_m": [8.5, 9.5]}],
            },
        ],
    }


def test_the_pentagon_with_a_disc_validates_and_lists_its_zone(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_validate(ROOT / "configs/paper_pentagon_disc.yaml", capsys)
    assert code == 0, err
    assert "1 no-fly zone(s) respected" in out
    assert "zone area.exclusions[0]: circle, 3.14 m^2, 1.50 m from the nearest start (S1-3)" in out
    assert "offline only" not in out  # fly and demo fly in F


def test_the_l_field_validates_non_convex_with_both_zones(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_validate(ROOT / "configs/l_field_zones.yaml", capsys)
    assert code == 0, err
    assert "outer ring non-convex" in out and "2 no-fly zone(s) respected" in out
    assert "zone area.exclusions[0]: polygon, 48.00 m^2" in out
    assert "zone area.exclusions[1]: circle, 28.27 m^2" in out


def test_a_mission_without_zones_resolves_without_free_space() -> None:
    from bridge.mission import load_and_resolve

    assert load_and_resolve(ROOT / "configs/paper_example2.yaml").free_space is None


def test_a_non_convex_area_without_zones_is_a_free_space(tmp_path: Path) -> None:
    from bridge.mission import load_and_resolve

    data = _square_mission([])
    data["area"] = {"enu_m": [[0, 0], [10, 0], [10, 4], [4, 4], [4, 10], [0, 10]]}
    data["swarms"][1]["vehicles"] = [{"start_enu_m": [9.5, 1.5]}, {"start_enu_m": [9.5, 3.0]}]
    plan = load_and_resolve(write_yaml(tmp_path, data))
    assert plan.free_space is not None and plan.zones == ()
    assert plan.area.area_m2 == pytest.approx(100.0 - 0.5 * 6 * 6)  # the hull: the L with its notch cut


def test_a_start_outside_a_non_convex_area_names_the_start(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _square_mission([])
    data["area"] = {"enu_m": [[0, 0], [10, 0], [10, 4], [4, 4], [4, 10], [0, 10]]}
    data["swarms"][1]["vehicles"] = [{"start_enu_m": [9.5, 1.5]}, {"start_enu_m": [6.0, 6.0]}]
    expect_error(write_yaml(tmp_path, data), capsys, "swarms[1].vehicles[1].start_enu_m", reason="outside the area")


def test_a_zone_over_a_start_disc_names_the_zone(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Centre 0.1 m from the zone, radius 0.2 m: the disc reaches into it (the inflated start).
    zones = [{"center_enu_m": [5, 5], "radius_m": 1.0}, {"enu_m": [[1.6, 0.1], [3, 0.1], [3, 2], [1.6, 2]]}]
    err = expect_error(
        write_yaml(tmp_path, _square_mission(zones)),
        capsys,
        "area.exclusions[1].enu_m",
        reason="overlaps A-1's start disc",
    )
    assert "area.exclusions[0]" not in err


def test_a_circle_zone_over_a_start_names_its_radius(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    zones = [{"center_enu_m": [2.5, 2.0], "radius_m": 1.65}]  # 0.15 m from A[1], radius 0.2 m
    expect_error(
        write_yaml(tmp_path, _square_mission(zones)), capsys, "area.exclusions[0].radius_m", reason="start disc"
    )


def test_a_zone_outside_the_area_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    zones = [{"enu_m": [[20, 20], [22, 20], [22, 22]]}]
    expect_error(
        write_yaml(tmp_path, _square_mission(zones)), capsys, "area.exclusions[0].enu_m", reason="lies outside the area"
    )


def test_a_zone_across_the_boundary_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    zones = [{"center_enu_m": [5.0, 9.5], "radius_m": 1.0}]
    expect_error(
        write_yaml(tmp_path, _square_mission(zones)),
        capsys,
        "area.exclusions[0].radius_m",
        reason="not inside the area",
    )


def test_overlapping_zones_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    zones = [{"center_enu_m": [5.0, 5.0], "radius_m": 1.0}, {"enu_m": [[5, 5], [7, 5], [7, 7], [5, 7]]}]
    expect_error(
        write_yaml(tmp_path, _square_mission(zones)),
        capsys,
        "area.exclusions[1].enu_m",
        reason="overlaps area.exclusions[0]",
    )


def test_every_overlapping_zone_is_reported_with_its_first_partner() -> None:
    """The overlap check goes through an STRtree; each zone overlapping an earlier one is named
    once, with the first zone it overlaps, as the pairwise loop did."""
    import tempfile

    from bridge.errors import ConfigError
    from bridge.mission import load_and_resolve

    zones = [
        {"enu_m": [[3, 3], [5, 3], [5, 5], [3, 5]]},
        {"enu_m": [[4, 4], [6, 4], [6, 6], [4, 6]]},  # overlaps [0]
        {"center_enu_m": [7.0, 7.0], "radius_m": 0.5},  # alone
        {"enu_m": [[4.5, 4.5], [7, 4.5], [7, 6.5], [4.5, 6.5]]},  # overlaps [0], [1] and [2]
    ]
    with tempfile.TemporaryDirectory() as folder:
        with pytest.raises(ConfigError) as exc:
            load_and_resolve(write_yaml(Path(folder), _square_mission(zones)))
    overlaps = [(e.field, e.reason.split(" (")[0]) for e in exc.value.errors if "overlaps" in e.reason]  # type: ignore[attr-defined]
    assert overlaps == [
        ("area.exclusions[1].enu_m", "the zone overlaps area.exclusions[0]"),
        ("area.exclusions[3].enu_m", "the zone overlaps area.exclusions[0]"),
    ]


def test_a_zone_covering_the_whole_area_is_refused_as_such(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    expect_error(
        write_yaml(tmp_path, _square_mission([{"center_enu_m": [5.0, 5.0], "radius_m": 50.0}])),
        capsys,
        "area.exclusions[0].radius_m",
        reason="the zone covers the whole area (the inclusion region): no free space is left",
    )


def test_a_zone_splitting_the_area_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    zones = [{"enu_m": [[0, 5], [5, 4], [10, 5], [5, 6]]}]  # a diamond touching both sides
    expect_error(write_yaml(tmp_path, _square_mission(zones)), capsys, "area.exclusions", reason="several pieces")


def test_no_room_for_the_discs_names_the_largest_radius(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A 4.8 m circle in the 10 m square leaves 0.2 m passages: 0.2 m discs cannot pass.
    zones = [{"center_enu_m": [5.0, 5.0], "radius_m": 4.8}]
    data = _square_mission(zones)
    data["swarms"][1]["radius_m"] = 0.25
    expect_error(write_yaml(tmp_path, data), capsys, "swarms[1].radius_m", reason="cannot reach all of F")


def test_a_geodetic_zone_in_a_local_mission_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    zones = [{"center_latlon_deg": [46.8, -71.2], "radius_m": 1.0}]
    expect_error(
        write_yaml(tmp_path, _square_mission(zones)),
        capsys,
        "area.exclusions[0].center_latlon_deg",
        reason="needs a geodetic mission",
    )


@pytest.mark.parametrize(
    ("zone", "reason"),
    [
        ({"center_enu_m": [5, 5]}, "needs radius_m"),
        ({"enu_m": [[1, 1], [2, 1], [2, 2]], "radius_m": 1.0}, "radius_m belongs to a circle"),
        ({"enu_m": [[1, 1], [2, 1], [2, 2]], "center_enu_m": [5, 5], "radius_m": 1.0}, "exactly one of"),
    ],
)
def test_a_malformed_zone_names_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], zone: dict[str, Any], reason: str
) -> None:
    expect_error(write_yaml(tmp_path, _square_mission([zone])), capsys, "area.exclusions[0]", reason=reason)


# --- flight carries F; the fault campaigns refuse it -------------------------------------
@pytest.fixture
def nothing_commanded(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Records every MAVLink connection opened and every process started (there must be none)."""
    from pymavlink import mavutil

    calls: list[str] = []

    def no_link(*args: Any, **kwargs: Any) -> Any:
        calls.append(f"mavlink_connection{args}")
        raise AssertionError("a link was opened")

    class NoPopen:
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            calls.append(f"Popen{args}")
            raise AssertionError("a process was started")

    monkeypatch.setattr(mavutil, "mavlink_connection", no_link)
    monkeypatch.setattr(subprocess, "Popen", NoPopen)
    return calls


def _geo_pentagon_disc(tmp_path: Path) -> Path:
    data = paper_mission()
    data["origin"] = {"lat_deg": 46.8, "lon_deg": -71.2, "alt_amsl_m": 50.0}
    data["area"]["exclusions"] = [{"center_enu_m": [4.0, 3.5], "radius_m": 1.0}]
    return write_yaml(tmp_path, data)


def test_the_flight_mission_carries_the_free_space(tmp_path: Path) -> None:
    """What each `fly --swarm` process plans in: F itself, zones and all, never the hull alone."""
    from bridge.flight.controller import swarm_mission_from_plan
    from bridge.mission import load_and_resolve

    plan = load_and_resolve(_geo_pentagon_disc(tmp_path))
    for swarm in ("S1", "S2"):
        mission = swarm_mission_from_plan(plan, swarm)
        assert mission.free_space is plan.free_space
        assert len(mission.free_space.holes_enu_m) == 1
        assert not mission.free_space.contains([4.0, 3.5])


def test_a_non_convex_area_reaches_the_flight_mission_as_free_space(tmp_path: Path) -> None:
    from bridge.flight.controller import swarm_mission_from_plan
    from bridge.mission import load_and_resolve

    data = _square_mission([])
    data["origin"] = {"lat_deg": 46.8, "lon_deg": -71.2}
    data["area"] = {"enu_m": [[0, 0], [10, 0], [10, 4], [4, 4], [4, 10], [0, 10]]}
    data["swarms"][1]["vehicles"] = [{"start_enu_m": [9.5, 1.5]}, {"start_enu_m": [9.5, 3.0]}]
    mission = swarm_mission_from_plan(load_and_resolve(write_yaml(tmp_path, data)), "A")
    assert mission.free_space is not None and not mission.free_space.is_convex
    assert mission.area.contains([7.0, 7.0]) and not mission.free_space.contains([7.0, 7.0])  # the notch


def test_the_fault_campaign_refuses_zones_before_anything_is_commanded(
    tmp_path: Path, nothing_commanded: list[str]
) -> None:
    """Its cases and bounds are written for convex areas: a mission with zones is refused."""
    from bridge.errors import ConfigError
    from bridge.mission import load_and_resolve

    plan = load_and_resolve(_geo_pentagon_disc(tmp_path))
    with pytest.raises(ConfigError, match="not supported") as info:
        plan.refuse_zones_in_flight("the fault campaign")
    assert info.value.field == "area.exclusions"
    assert nothing_commanded == []


# --- the shipped missions with zones, simulated offline --------------------------------------
@pytest.mark.parametrize("name", ["paper_pentagon_disc", "l_field_zones", "plan_l_field_zones", "geojson_park_holes"])
def test_shipped_zone_missions_simulate_to_convergence_clear_of_the_zones(tmp_path: Path, name: str) -> None:
    from bridge.apps.commands.offline import run_simulate

    summary = run_simulate(ROOT / f"configs/{name}.yaml", tmp_path)
    assert summary["converged"], summary["steps"]
    assert summary["collisions"] == 0
    assert summary["zone_violations"] == 0 and summary["boundary_violations"] == 0
    assert summary["min_zone_clearance_m"] >= 0.0
    assert (tmp_path / "trajectories.png").stat().st_size > 0


def test_a_mission_without_zones_has_no_zone_keys_in_its_summary(tmp_path: Path) -> None:
    from bridge.apps.commands.offline import run_simulate

    summary = run_simulate(ROOT / "configs/paper_example2.yaml", tmp_path, max_steps=5)
    assert "zone_violations" not in summary and "min_zone_clearance_m" not in summary


def test_montecarlo_draws_starts_clear_of_the_zones_and_counts_zone_violations(tmp_path: Path) -> None:
    from bridge.apps.commands.offline import run_montecarlo

    summary = run_montecarlo(ROOT / "configs/paper_pentagon_disc.yaml", tmp_path, runs=2, seed=1)
    assert summary["runs_with_collision"] == 0
    assert summary["runs_with_zone_violation"] == 0 and summary["zone_violations"] == 0


# --- zones from area files ----------------------------------------------------------------------
def _abraham(tmp_path: Path, fence_extra: dict[str, Any]) -> Path:
    """The shipped Plains of Abraham mission, its plan's geofence extended with `fence_extra`."""
    import json

    doc = json.loads((ROOT / "configs/areas/plains_of_abraham.plan").read_text(encoding="utf-8"))
    for key, items in fence_extra.items():
        doc["geoFence"].setdefault(key, []).extend(items)
    (tmp_path / "areas").mkdir()
    (tmp_path / "areas" / "plains_of_abraham.plan").write_text(json.dumps(doc), encoding="utf-8")
    mission = tmp_path / "mission.yaml"
    mission.write_text((ROOT / "configs/plan_abraham_3swarms.yaml").read_text(encoding="utf-8"), encoding="utf-8")
    return mission


def _latlon(enu: tuple[float, float]) -> list[float]:
    from bridge.mission.geo import MissionFrame

    lat, lon = MissionFrame.at(46.8033, -71.2180, 95.0).enu_to_geodetic([list(enu)])[0][:2]
    return [float(lat), float(lon)]


def test_a_plan_exclusion_over_a_start_names_area_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    circle = {"inclusion": False, "circle": {"center": _latlon((-30.0, -45.0)), "radius": 3.0}, "version": 1}
    expect_error(
        _abraham(tmp_path, {"circles": [circle]}),
        capsys,
        "area.file",
        reason="geoFence.circles[0]: the zone overlaps red-0's start disc",
    )


def test_a_plan_exclusion_polygon_and_circle_are_both_listed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    square = [_latlon(p) for p in ((-5, -5), (5, -5), (5, 5), (-5, 5))]
    circle = {"inclusion": False, "circle": {"center": _latlon((0.0, -20.0)), "radius": 4.0}, "version": 1}
    code, out, err = run_validate(
        _abraham(tmp_path, {"polygons": [{"inclusion": False, "polygon": square}], "circles": [circle]}), capsys
    )
    assert code == 0, err
    assert "2 no-fly zone(s) respected" in out
    assert "zone plains_of_abraham.plan: geoFence.polygons[1]: polygon" in out
    assert "zone plains_of_abraham.plan: geoFence.circles[0]: circle, 50.27 m^2" in out


def test_a_plan_with_two_inclusion_regions_needs_area_index(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    circle = {"inclusion": True, "circle": {"center": _latlon((0.0, 0.0)), "radius": 70.0}, "version": 1}
    expect_error(_abraham(tmp_path, {"circles": [circle]}), capsys, "area.index", reason="give area.index")


def test_a_geojson_hole_is_a_zone(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    outer = [_latlon(p)[::-1] for p in ((-60, -60), (60, -60), (60, 60), (-60, 60), (-60, -60))]
    hole = [_latlon(p)[::-1] for p in ((-5, -5), (-5, 5), (5, 5), (5, -5), (-5, -5))]
    (tmp_path / "park.geojson").write_text(json.dumps({"type": "Polygon", "coordinates": [outer, hole]}))
    data = yaml_load(ROOT / "configs/plan_abraham_3swarms.yaml")
    data["area"] = {"file": "park.geojson"}
    code, out, err = run_validate(write_yaml(tmp_path, data), capsys)
    assert code == 0, err
    assert "zone park.geojson: (geometry).coordinates[1]: polygon, 100.00 m^2" in out


def _park_collection(tmp_path: Path, marker: dict[str, Any], *, geometry: dict[str, Any] | None = None) -> Path:
    """A FeatureCollection: the park (a named Polygon feature) and a second feature with `marker`
    as its properties (a 10 m square by default), as a mission's area file."""
    import json

    outer = [_latlon(p)[::-1] for p in ((-60, -60), (60, -60), (60, 60), (-60, 60), (-60, -60))]
    square = [_latlon(p)[::-1] for p in ((-5, -5), (5, -5), (5, 5), (-5, 5), (-5, -5))]
    features = [
        {"type": "Feature", "properties": {"name": "park"}, "geometry": {"type": "Polygon", "coordinates": [outer]}},
        {"type": "Feature", "properties": marker, "geometry": geometry or {"type": "Polygon", "coordinates": [square]}},
    ]
    (tmp_path / "park.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    data = yaml_load(ROOT / "configs/plan_abraham_3swarms.yaml")
    data["area"] = {"file": "park.geojson"}
    return write_yaml(tmp_path, data)


@pytest.mark.parametrize("marker", [{"zone": "no-fly", "name": "kiosk"}, {"no_fly": True}])
def test_a_feature_marked_no_fly_is_a_zone_not_a_candidate_area(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], marker: dict[str, Any]
) -> None:
    code, out, err = run_validate(_park_collection(tmp_path, marker), capsys)
    assert code == 0, err
    assert "1 no-fly zone(s) respected" in out
    assert "zone park.geojson: features[1].geometry.coordinates[0]: polygon, 100.00 m^2" in out
    assert "is not used" not in out + err  # the zone is not mistaken for another candidate area


@pytest.mark.parametrize(
    ("marker", "geometry", "reason"),
    [
        ({"no_fly": "yes"}, None, "no other value is guessed at"),
        ({"zone": "no-fly"}, {"type": "Point", "coordinates": [-71.2, 46.8]}, "must be a Polygon"),
    ],
)
def test_an_unclear_no_fly_feature_is_refused_naming_it(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    marker: dict[str, Any],
    geometry: dict[str, Any] | None,
    reason: str,
) -> None:
    expect_error(_park_collection(tmp_path, marker, geometry=geometry), capsys, "area.file", reason=reason)


def _kml_mission(tmp_path: Path, body: str, *, prolog: str = "") -> Path:
    (tmp_path / "park.kml").write_text(
        f'<?xml version="1.0" encoding="UTF-8"?>\n{prolog}<kml xmlns="http://www.opengis.net/kml/2.2">'
        f"<Document><name>park</name>{body}</Document></kml>\n",
        encoding="utf-8",
    )
    data = yaml_load(ROOT / "configs/plan_abraham_3swarms.yaml")
    data["area"] = {"file": "park.kml"}
    return write_yaml(tmp_path, data)


def _kml_ring(points: list[tuple[float, float]]) -> str:
    closed = [*points, points[0]]
    return " ".join(f"{lon:.8f},{lat:.8f},0" for lat, lon in (_latlon(p) for p in closed))


def test_a_kml_polygon_is_the_area_and_its_inner_boundaries_are_zones(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    outer = _kml_ring([(-60, -60), (60, -60), (60, 60), (-60, 60)])
    inner = _kml_ring([(-5, -5), (-5, 5), (5, 5), (5, -5)])
    body = (
        f"<Folder><Placemark><name>field</name><Polygon><outerBoundaryIs><LinearRing><coordinates>{outer}"
        f"</coordinates></LinearRing></outerBoundaryIs><innerBoundaryIs><LinearRing><coordinates>{inner}"
        "</coordinates></LinearRing></innerBoundaryIs></Polygon></Placemark>"
        "<Placemark><name>car park</name><Point><coordinates>-71.2,46.8</coordinates></Point></Placemark>"
        "</Folder>"
    )
    code, out, err = run_validate(_kml_mission(tmp_path, body), capsys)
    assert code == 0, err
    assert "1 no-fly zone(s) respected" in out
    assert "zone park.kml: kml/Document[0]/Folder[0]/Placemark[0]/innerBoundaryIs[0]: polygon, 100.0" in out
    assert "park.kml: ignored: 1 Placemarks (1 Point); only polygons are areas" in out + err  # said, not dropped


def test_a_kml_with_an_entity_expansion_is_refused_before_parsing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    laughs = (
        '<!DOCTYPE kml [<!ENTITY a "haha"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">'
        '<!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;"><!ENTITY d "&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;">]>\n'
    )
    body = "<Placemark><name>&d;</name></Placemark>"
    expect_error(_kml_mission(tmp_path, body, prolog=laughs), capsys, "area.file", reason="DTD or entities")


def test_a_kml_without_a_polygon_is_refused_naming_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    body = "<Placemark><name>pin</name><Point><coordinates>-71.2,46.8</coordinates></Point></Placemark>"
    expect_error(_kml_mission(tmp_path, body), capsys, "area.file", reason="no Placemark with a Polygon")


def yaml_load(path: Path) -> dict[str, Any]:
    import yaml

    return yaml.safe_load(path.read_text(encoding="utf-8"))
