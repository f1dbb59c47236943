"""GeoJSON and QGroundControl .plan area readers, on real files in tmp_path and the shipped ones."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bridge.errors import ConfigError
from bridge.mission.areafiles import read_area_file, read_geojson_area, read_plan_area

ROOT = Path(__file__).resolve().parents[2]
RING_LATLON = [[45.4997, -73.6005], [45.4997, -73.5995], [45.5003, -73.5995], [45.5003, -73.6005]]


def lonlat_ring(closed: bool = True) -> list[list[float]]:
    ring = [[lon, lat] for lat, lon in RING_LATLON]
    return ring + ring[:1] if closed else ring


def write_json(tmp_path: Path, name: str, doc: Any) -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


# --- GeoJSON -------------------------------------------------------------------------------------
def test_geojson_polygon_is_read_in_lat_lon_order_without_the_closing_vertex(tmp_path: Path) -> None:
    path = write_json(tmp_path, "a.geojson", {"type": "Polygon", "coordinates": [lonlat_ring()]})
    poly = read_geojson_area(path)
    assert np.array_equal(poly.latlon_deg, RING_LATLON)
    assert "a.geojson" in poly.source


def test_geojson_feature_and_collection(tmp_path: Path) -> None:
    feature = {
        "type": "Feature",
        "properties": {"name": "field"},
        "geometry": {"type": "Polygon", "coordinates": [lonlat_ring()]},
    }
    assert np.array_equal(read_area_file(write_json(tmp_path, "f.geojson", feature)).latlon_deg, RING_LATLON)
    shifted = {
        "type": "Feature",
        "properties": {},
        "geometry": {"type": "Polygon", "coordinates": [[[x + 1.0, y] for x, y in lonlat_ring()]]},
    }
    point = {"type": "Feature", "properties": {}, "geometry": {"type": "Point", "coordinates": [0, 0]}}
    fc = {"type": "FeatureCollection", "features": [point, feature, shifted]}
    path = write_json(tmp_path, "fc.json", fc)
    assert np.array_equal(read_area_file(path).latlon_deg, RING_LATLON)
    second = read_area_file(path, index=1)
    assert np.allclose(second.latlon_deg[:, 1], np.array(RING_LATLON)[:, 1] + 1.0)
    assert "features[2]" in second.source
    with pytest.raises(ConfigError) as exc:
        read_area_file(path, index=2)
    assert exc.value.field == "area.index"


def test_geojson_three_dimensional_positions_are_accepted(tmp_path: Path) -> None:
    ring = [[x, y, 30.0] for x, y in lonlat_ring()]
    poly = read_geojson_area(write_json(tmp_path, "z.geojson", {"type": "Polygon", "coordinates": [ring]}))
    assert poly.latlon_deg.shape == (4, 2)


@pytest.mark.parametrize(
    ("doc", "reason"),
    [
        ({"type": "LineString", "coordinates": lonlat_ring()}, "must be a Polygon"),
        ({"type": "FeatureCollection", "features": []}, "no Polygon feature"),
        ({"type": "Polygon", "coordinates": [[[0, "a"], [1, 1], [1, 0]]]}, "two finite numbers"),
        ({"coordinates": []}, "not a GeoJSON object"),
    ],
    ids=["linestring", "empty collection", "bad position", "no type"],
)
def test_geojson_errors_are_config_errors(tmp_path: Path, doc: Any, reason: str) -> None:
    with pytest.raises(ConfigError) as exc:
        read_geojson_area(write_json(tmp_path, "bad.geojson", doc))
    assert exc.value.field == "area.file"
    assert reason in exc.value.reason


def test_geojson_polygon_holes_are_no_fly_zones(tmp_path: Path) -> None:
    # A hole is a no-fly zone, not a reason to refuse the file.
    hole = [[lon, lat] for lat, lon in SMALL]
    poly = read_geojson_area(
        write_json(tmp_path, "park.geojson", {"type": "Polygon", "coordinates": [lonlat_ring(), hole]})
    )
    assert [(z.where, z.kind) for z in poly.zones] == [("(geometry).coordinates[1]", "polygon")]
    assert np.array_equal(poly.zones[0].latlon_deg, SMALL)


def test_single_part_multipolygon_is_accepted(tmp_path: Path) -> None:
    path = write_json(tmp_path, "m.geojson", {"type": "MultiPolygon", "coordinates": [[lonlat_ring()]]})
    assert np.array_equal(read_geojson_area(path).latlon_deg, RING_LATLON)


def test_invalid_json_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.geojson"
    path.write_text('{"type": "Polygon",\n "coordinates": [[[0, 0], }\n')
    with pytest.raises(ConfigError) as exc:
        read_area_file(path)
    assert "JSON syntax error at line 2" in exc.value.reason


def test_unknown_extension(tmp_path: Path) -> None:
    path = tmp_path / "area.shp"
    path.write_text("not read")
    with pytest.raises(ConfigError, match="unknown area file type"):
        read_area_file(path)


def test_kml_with_no_placemark_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "area.kml"
    path.write_text('<kml xmlns="http://www.opengis.net/kml/2.2"/>')
    with pytest.raises(ConfigError, match="area.kml: no Placemark with a Polygon"):
        read_area_file(path)


def test_kml_that_is_not_xml_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "area.kml"
    path.write_text("<kml><Document>")
    with pytest.raises(ConfigError, match="area.kml is not well-formed XML"):
        read_area_file(path)


# --- QGroundControl plan ---------------------------------------------------------------------------
def plan(
    *,
    polygons: list[dict[str, Any]] | None = None,
    survey: list[list[float]] | None = None,
    fence_v1: list[list[float]] | None = None,
) -> dict[str, Any]:
    fence: dict[str, Any] = {"circles": [], "version": 2, "polygons": polygons or []}
    if fence_v1 is not None:
        fence = {"polygon": fence_v1, "version": 1}
    items: list[dict[str, Any]] = [{"type": "SimpleItem", "command": 22, "params": [0, 0, 0, None, 45.5, -73.6, 20]}]
    if survey is not None:
        items.append(
            {
                "type": "ComplexItem",
                "complexItemType": "survey",
                "polygon": survey,
                "TransectStyleComplexItem": {"version": 1},
                "version": 4,
            }
        )
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "geoFence": fence,
        "mission": {"items": items, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }


SMALL = [[45.4998, -73.6002], [45.4998, -73.5998], [45.5002, -73.5998], [45.5002, -73.6002]]


def test_plan_geofence_picks_the_inclusion_polygon(tmp_path: Path) -> None:
    doc = plan(
        polygons=[
            {"inclusion": True, "polygon": SMALL, "version": 1},
            {"inclusion": True, "polygon": RING_LATLON, "version": 1},
        ]
    )
    poly = read_plan_area(write_json(tmp_path, "p.plan", doc), index=1)
    assert np.array_equal(poly.latlon_deg, RING_LATLON)
    assert "geoFence.polygons[1]" in poly.source


def test_plan_exclusion_polygons_and_circles_are_zones_not_dropped(tmp_path: Path) -> None:
    # Exclusions become zones: never skipped silently (which would fly through them), never refused.
    doc = plan()
    doc["geoFence"] = {
        "version": 2,
        "polygons": [
            {"inclusion": False, "polygon": SMALL, "version": 1},
            {"inclusion": True, "polygon": RING_LATLON, "version": 1},
        ],
        "circles": [{"inclusion": False, "circle": {"center": [45.5, -73.6], "radius": 20}, "version": 1}],
    }
    poly = read_plan_area(write_json(tmp_path, "zones.plan", doc))
    assert np.array_equal(poly.latlon_deg, RING_LATLON)
    assert [(z.where, z.kind, z.radius_m) for z in poly.zones] == [
        ("geoFence.polygons[0]", "polygon", None),
        ("geoFence.circles[0]", "circle", 20.0),
    ]
    assert np.array_equal(poly.zones[1].latlon_deg, [[45.5, -73.6]])


def test_plan_inclusion_circle_is_an_inclusion_region_needing_an_index(tmp_path: Path) -> None:
    doc = plan(polygons=[{"inclusion": True, "polygon": RING_LATLON, "version": 1}])
    doc["geoFence"]["circles"] = [{"inclusion": True, "circle": {"center": [45.5, -73.6], "radius": 200}, "version": 1}]
    path = write_json(tmp_path, "two.plan", doc)
    with pytest.raises(ConfigError, match=re.escape("2 geofence regions")) as info:
        read_plan_area(path)
    assert info.value.field == "area.index"
    circle = read_plan_area(path, index=1)
    assert "geoFence.circles[0] (inscribed polygon)" in circle.source and circle.latlon_deg.shape == (64, 2)
    from pyproj import Geod

    _, _, dist = Geod(ellps="WGS84").inv(
        np.full(64, -73.6), np.full(64, 45.5), circle.latlon_deg[:, 1], circle.latlon_deg[:, 0]
    )
    assert np.allclose(dist, 200.0, atol=1e-6)  # every vertex on the circle: the area only shrinks


def test_plan_circle_without_a_radius_is_refused(tmp_path: Path) -> None:
    doc = plan(polygons=[{"inclusion": True, "polygon": RING_LATLON, "version": 1}])
    doc["geoFence"]["circles"] = [{"inclusion": False, "circle": {"center": [45.5, -73.6]}, "version": 1}]
    with pytest.raises(ConfigError, match=re.escape("geoFence.circles[0].circle.radius")) as info:
        read_plan_area(write_json(tmp_path, "bad.plan", doc))
    assert info.value.field == "area.file"


def test_plan_survey_outside_its_inclusion_fence_is_refused(tmp_path: Path) -> None:
    far = [[p[0] + 0.01, p[1]] for p in SMALL]
    doc = plan(polygons=[{"inclusion": True, "polygon": SMALL, "version": 1}], survey=far)
    with pytest.raises(ConfigError, match="not inside the plan's inclusion geofence"):
        read_plan_area(write_json(tmp_path, "out.plan", doc), polygon="survey")


def test_plan_survey_polygon_and_default_choice(tmp_path: Path) -> None:
    both = write_json(tmp_path, "both.plan", plan(polygons=[{"inclusion": True, "polygon": RING_LATLON}], survey=SMALL))
    assert np.array_equal(read_area_file(both).latlon_deg, RING_LATLON)  # geofence first
    assert np.array_equal(read_area_file(both, polygon="survey").latlon_deg, SMALL)
    only_survey = write_json(tmp_path, "s.plan", plan(survey=SMALL))
    poly = read_area_file(only_survey)
    assert np.array_equal(poly.latlon_deg, SMALL)
    assert "mission.items[1].polygon" in poly.source


def test_plan_geofence_version_1(tmp_path: Path) -> None:
    poly = read_plan_area(write_json(tmp_path, "v1.plan", plan(fence_v1=RING_LATLON)))
    assert np.array_equal(poly.latlon_deg, RING_LATLON)


@pytest.mark.parametrize(
    ("doc", "kwargs", "reason"),
    [
        ({"fileType": "Mission"}, {}, "not a QGroundControl plan"),
        (plan(), {}, "no survey item"),
        (plan(survey=SMALL), {"polygon": "geofence"}, "no inclusion geofence polygon"),
        (plan(polygons=[{"inclusion": True, "polygon": [[45.5]]}]), {}, "two finite numbers"),
    ],
    ids=["file type", "nothing", "no geofence", "bad point"],
)
def test_plan_errors_are_config_errors(tmp_path: Path, doc: Any, kwargs: dict[str, Any], reason: str) -> None:
    with pytest.raises(ConfigError) as exc:
        read_plan_area(write_json(tmp_path, "bad.plan", doc), **kwargs)
    assert reason in exc.value.reason


def test_polygon_selector_is_for_plans_only(tmp_path: Path) -> None:
    path = write_json(tmp_path, "a.geojson", {"type": "Polygon", "coordinates": [lonlat_ring()]})
    with pytest.raises(ConfigError) as exc:
        read_area_file(path, polygon="survey")
    assert exc.value.field == "area.polygon"


def test_shipped_area_files_read() -> None:
    hexagon = read_area_file(ROOT / "configs/areas/tempelhof_hexagon.geojson")
    assert hexagon.latlon_deg.shape == (6, 2)
    assert np.all(np.abs(hexagon.latlon_deg[:, 0] - 52.4738) < 0.01)  # Berlin, in lat-lon order
    fence = read_area_file(ROOT / "configs/areas/plains_of_abraham.plan")
    survey = read_area_file(ROOT / "configs/areas/plains_of_abraham.plan", polygon="survey")
    assert fence.latlon_deg.shape == (5, 2) and survey.latlon_deg.shape == (4, 2)
    assert np.all(np.abs(fence.latlon_deg - [46.8033, -71.2180]) < 0.01)


def test_unused_parts_of_a_plan_and_a_feature_collection_are_named(tmp_path: Path) -> None:
    # Nothing in an area file is left out without saying so.
    doc = plan(
        polygons=[
            {"inclusion": True, "polygon": RING_LATLON, "version": 1},
            {"inclusion": True, "polygon": SMALL, "version": 1},
        ],
        survey=SMALL,
    )
    doc["rallyPoints"]["points"] = [[45.5, -73.6, 20.0]]
    poly = read_plan_area(write_json(tmp_path, "p.plan", doc), index=0)
    text = "\n".join(poly.unused)
    # Grouped by kind, one line a kind (issue 24: never one line per item).
    assert text.splitlines() == [
        "p.plan: ignored: 2 other candidate areas (1 geoFence.polygons, 1 mission.items); "
        "the area is geoFence.polygons[0].polygon",
        "p.plan: ignored: 1 rally points (1 rallyPoints.points); a swarm holds or lands where it is",
        "p.plan: ignored: 2 mission items (1 ComplexItem survey, 1 SimpleItem); "
        "swarmcover flies its own plan over the area",
    ]
    ring = [[lon, lat] for lat, lon in RING_LATLON]
    fc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": "field"},
                "geometry": {"type": "Polygon", "coordinates": [ring]},
            },
            {"type": "Feature", "properties": {"name": "pond"}, "geometry": {"type": "Polygon", "coordinates": [ring]}},
        ],
    }
    poly = read_geojson_area(write_json(tmp_path, "a.geojson", fc))
    assert poly.unused == ("a.geojson: ignored: 1 other polygon features (1 Polygon); area.index picks features[0]",)
