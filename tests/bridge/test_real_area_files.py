"""Real area files from public repositories (tests/bridge/corpus/real/, provenance and licences in
its README), each wrapped in a 2 x 3 mission and checked for its exact outcome; and the area-file
formats as operators' tools write them (issue 24, items 1 and 2), on small files made here."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from bridge.errors import ConfigError
from bridge.mission import load_and_resolve
from bridge.mission.areafiles import read_area_file

CORPUS = Path(__file__).resolve().parent / "corpus" / "real"
LAT0, LON0 = 45.5, -73.6
M_PER_DEG_LAT = 111_132.0
M_PER_DEG_LON = 111_320.0 * float(np.cos(np.radians(LAT0)))


def latlon(east_m: float, north_m: float) -> list[float]:
    return [LAT0 + north_m / M_PER_DEG_LAT, LON0 + east_m / M_PER_DEG_LON]


def mission(
    tmp_path: Path, area: dict[str, Any], name: str = "mission.yaml", *, origin: dict[str, float] | None = None
) -> Path:
    """A 2 x 3 mission on `area`: starts in ENU about the origin (the area's centroid unless given)."""
    data: dict[str, Any] = {
        "name": "real-file",
        "area": area,
        "swarms": [
            {
                "name": swarm,
                "radius_m": 0.5,
                "max_speed_m_s": 2.0,
                "vehicles": [{"start_enu_m": [x, y]} for x in (-6.0, 0.0, 6.0)],
            }
            for swarm, y in (("A", 0.0), ("B", 8.0))
        ],
    }
    if origin is not None:
        data["origin"] = origin
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


#: The declared origin of the cases that give one (else the area's centroid): the QGIS UTM 13N
#: rectangle's centre, rounded (the file's crs lands it in South Dakota's Black Hills).
ORIGINS: dict[str, dict[str, float]] = {
    "qgis_polygon_rect_utm13n": {"lat_deg": 43.57, "lon_deg": -103.64, "alt_amsl_m": 1500.0},
}


def corpus_mission(tmp_path: Path, file: str, *, origin: dict[str, float] | None = None, **keys: Any) -> Path:
    if file.endswith(".kmz"):  # the real KML zipped as Google Earth saves it (doc.kml)
        with zipfile.ZipFile(tmp_path / file, "w", zipfile.ZIP_DEFLATED) as archive:
            archive.write(CORPUS / "gdal_geometries.kml", "doc.kml")
            archive.writestr("files/icon.png", b"\x89PNG")
    else:
        shutil.copy(CORPUS / file, tmp_path / file)
    return mission(tmp_path, {"file": file, **keys}, origin=origin)


def refusal(path: Path) -> tuple[str, str]:
    with pytest.raises(ConfigError) as exc:
        load_and_resolve(path)
    errors = getattr(exc.value, "errors", [exc.value])
    assert len(errors) == 1, errors
    return errors[0].field, errors[0].reason


# --- the real files: (file, extra area keys, expected outcome) ------------------------------------
# Accepted: ("ok", area vertices, zones); refused: ("refused", field, reason).
REAL: dict[str, tuple[str, dict[str, Any], tuple[Any, ...]]] = {
    "px4_geofence_avoid": ("px4_multicopter_mission_geofence_avoid.plan", {}, ("ok", 4, 2)),
    "px4_geofence_avoid_survey": (
        "px4_multicopter_mission_geofence_avoid.plan",
        {"polygon": "survey"},
        (
            "refused",
            "area.file",
            "px4_multicopter_mission_geofence_avoid.plan has no survey item with a polygon "
            "(it holds 5 mission item(s) and 3 geofence exclusion region(s))",
        ),
    ),
    "qgc_simple_square": (
        "qgc_simple_square.plan",
        {},
        (
            "refused",
            "area.file",
            "qgc_simple_square.plan has no survey item with a polygon "
            "(it holds 5 mission item(s) and 0 geofence exclusion region(s))",
        ),
    ),
    "gdal_polygon": (
        "gdal_polygon.geojson",
        {},
        ("refused", "area.file", "[0.0, 100.0] lies 79 km from the origin; every point must be within 50 km"),
    ),
    "gdal_multipolygon": (
        "gdal_multipolygon.geojson",
        {},
        ("refused", "area.part", "(geometry): a MultiPolygon of 2 parts; give area.part (0 to 1) to pick one"),
    ),
    "gdal_multipolygon_part1": (
        "gdal_multipolygon.geojson",
        {"part": 1},
        ("refused", "area.file", "[0.0, 100.0] lies 79 km from the origin; every point must be within 50 km"),
    ),
    "gdal_srs_name": (
        "gdal_srs_name.geojson",
        {},
        ("refused", "area.file", "(geometry): geometry type 'GeometryCollection'; the area must be a Polygon"),
    ),
    "gdal_point_bom": (
        "gdal_point_with_utf8bom.json",
        {},
        ("refused", "area.file", "geometry: geometry type 'Point'; the area must be a Polygon"),
    ),
    "gdal_geometries_kml": (
        "gdal_geometries.kml",
        {},
        ("refused", "area.file", "[0.0, 0.0] lies 79 km from the origin; every point must be within 50 km"),
    ),
    "gdal_geometries_kmz": (
        "gdal_geometries.kmz",
        {},
        ("refused", "area.file", "[0.0, 0.0] lies 79 km from the origin; every point must be within 50 km"),
    ),
    "gdal_non_conformant_multi": (
        "gdal_non_conformant_multi.kml",
        {},
        ("refused", "area.file", "no Placemark with a Polygon (3 no geometry read)"),
    ),
    "gdal_kml21_prefix": (
        "gdal_placemark_with_kml_prefix.kml",
        {},
        ("refused", "area.file", "gdal_placemark_with_kml_prefix.kml: no Placemark with a Polygon (1 Point)"),
    ),
    "qgc_good_polygon_kml": ("qgc_good_polygon.kml", {}, ("ok", 4, 0)),
    "mavsdk_survey": ("mavsdk_qgroundcontrol_sample_with_survey.plan", {}, ("ok", 4, 0)),
    "mavsdk_survey_polygon_survey": (
        "mavsdk_qgroundcontrol_sample_with_survey.plan",
        {"polygon": "survey"},
        ("ok", 4, 0),
    ),
    "mavsdk_survey_polygon_geofence": (
        "mavsdk_qgroundcontrol_sample_with_survey.plan",
        {"polygon": "geofence"},
        (
            "refused",
            "area.file",
            "mavsdk_qgroundcontrol_sample_with_survey.plan has no inclusion geofence polygon or circle "
            "(it holds 2 mission item(s) and 0 geofence exclusion region(s))",
        ),
    ),
    "qgis_polygon_rect_utm13n": ("qgis_polygon_rect_utm13n.geojson", {}, ("ok", 4, 0)),
    "qgis_dem_zones": ("qgis_dem_zones.geojson", {}, ("ok", 4, 0)),
}

#: What the accepted real files' missions say they used and ignored (validate's grouped summary).
SUMMARIES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "qgc_good_polygon_kml": (
        ("area.file: qgc_good_polygon.kml: used: area kml/Document[0]/Placemark[0] 'Untitled Polygon' (4 vertices)",),
        (),
    ),
    "mavsdk_survey": (
        ("area.file: mavsdk_qgroundcontrol_sample_with_survey.plan: used: area mission.items[1].polygon (4 vertices)",),
        (
            "area.file: mavsdk_qgroundcontrol_sample_with_survey.plan: ignored: 1 mission items (1 SimpleItem); "
            "swarmcover flies its own plan over the area",
            "area.file: mavsdk_qgroundcontrol_sample_with_survey.plan: plannedHomePosition 47.3980178, 8.5451496, "
            "483.426 m AMSL is not taken as the origin (the area's centroid at 0 m AMSL is); to fly from it, give "
            "origin: {lat_deg: 47.39801775617688, lon_deg: 8.545149580000002, alt_amsl_m: 483.4261075265049}",
        ),
    ),
    "qgis_polygon_rect_utm13n": (
        ("area.file: qgis_polygon_rect_utm13n.geojson: used: area features[0].geometry.coordinates[0] (4 vertices)",),
        (
            "area.file: qgis_polygon_rect_utm13n.geojson: positions transformed from its crs "
            "urn:ogc:def:crs:EPSG::32613 to WGS84 (pyproj)",
        ),
    ),
    "qgis_dem_zones": (
        ("area.file: qgis_dem_zones.geojson: used: area features[0].geometry.coordinates[0] (4 vertices)",),
        (
            "area.file: qgis_dem_zones.geojson: ignored: 2 other polygon features (2 Polygon); "
            "area.index picks features[0]",
        )
        + tuple(
            f"area.file: qgis_dem_zones.geojson: features[{k}].properties.zone is 'zone {k + 1}', not a no-fly "
            "marker (zone: 'no-fly' marks one); the feature is read as an ordinary feature"
            for k in range(3)
        ),
    ),
}


@pytest.mark.parametrize("case", sorted(REAL))
def test_real_file_outcome(tmp_path: Path, case: str) -> None:
    file, keys, expected = REAL[case]
    path = corpus_mission(tmp_path, file, origin=ORIGINS.get(case), **keys)
    if expected[0] == "ok":
        plan = load_and_resolve(path)
        # With zones or a non-convex ring the area is F's outer ring, else the convex area itself.
        ring = plan.free_space.outer_enu_m if plan.free_space is not None else plan.area.vertices_enu_m
        assert len(ring) == expected[1]
        assert len(plan.zones) == expected[2]
        if case in SUMMARIES:
            assert (plan.area_used, plan.warnings) == SUMMARIES[case]
        return
    field, reason = refusal(path)
    assert field == expected[1]
    assert expected[2] in reason


def test_real_plan_summary_is_grouped_and_offers_the_home_as_origin(tmp_path: Path) -> None:
    plan = load_and_resolve(corpus_mission(tmp_path, "px4_multicopter_mission_geofence_avoid.plan"))
    name = "px4_multicopter_mission_geofence_avoid.plan"
    assert plan.area_used == (
        f"area.file: {name}: used: area geoFence.polygons[1].polygon (4 vertices)",
        f"area.file: {name}: used: zones 2 geofence exclusion(s) (1 circle, 1 polygon)",
    )
    assert plan.warnings[0] == (
        f"area.file: {name}: ignored: 5 mission items (5 SimpleItem); swarmcover flies its own plan over the area"
    )
    assert "origin: {lat_deg: 47.3977444, lon_deg: 8.5455918, alt_amsl_m: 489.338}" in plan.warnings[-1]
    assert plan.summary_record()["used"] == list(plan.area_used)


def test_swarmcover_validate_on_every_real_file(tmp_path: Path) -> None:
    """The command line once per file: exit 0 or 2, one `error:` line, never a traceback."""
    for case in sorted(REAL):
        file, keys, expected = REAL[case]
        folder = tmp_path / case
        folder.mkdir()
        path = corpus_mission(folder, file, origin=ORIGINS.get(case), **keys)
        run = subprocess.run(
            [sys.executable, "-m", "bridge.apps.cli", "validate", str(path)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert "Traceback" not in run.stderr, run.stderr
        assert run.returncode == (0 if expected[0] == "ok" else 2), (case, run.stdout, run.stderr)
        if expected[0] != "ok":
            assert f"error: {expected[1]}: " in run.stderr + run.stdout


# --- .plan ---------------------------------------------------------------------------------------
SQUARE = [latlon(e, n) for e, n in ((-60, -60), (60, -60), (60, 60), (-60, 60))]


def plan_doc(**fence: Any) -> dict[str, Any]:
    return {
        "fileType": "Plan",
        "version": 1,
        "geoFence": {"version": 2, "polygons": [{"inclusion": True, "polygon": SQUARE, "version": 1}], "circles": []}
        | fence,
        "mission": {"version": 2, "items": [], "plannedHomePosition": [LAT0, LON0, 30.0]},
        "rallyPoints": {"version": 2, "points": [[LAT0, LON0, 20.0], [LAT0, LON0, 20.0]]},
    }


def write(tmp_path: Path, name: str, doc: Any) -> Path:
    (tmp_path / name).write_text(json.dumps(doc), encoding="utf-8")
    return tmp_path / name


def test_plan_exclusion_circle_across_the_fence_edge_is_clipped_and_said(tmp_path: Path) -> None:
    circle = {"inclusion": False, "version": 1, "circle": {"center": latlon(60, 0), "radius": 10.0}}
    outside = {"inclusion": False, "version": 1, "circle": {"center": latlon(200, 0), "radius": 10.0}}
    write(tmp_path, "f.plan", plan_doc(circles=[circle, outside]))
    plan = load_and_resolve(mission(tmp_path, {"file": "f.plan"}))
    assert plan.zones == ()  # the crossing zone is cut out of the area, the outside one ignored
    assert plan.free_space is not None  # the notch: half the circle (its circumscribed polygon)
    assert plan.area.area_m2 - plan.free_space.area_m2 == pytest.approx(np.pi * 10.0**2 / 2, rel=0.05)
    text = "\n".join(plan.warnings)
    assert "f.plan: geoFence.circles[0]: clipped: the circle zone reaches across the area's edge" in text
    assert "f.plan: geoFence.circles[1]: ignored: the zone lies outside the area (circle)" in text
    assert "ignored: 2 rally points" in text


def test_plan_survey_ignores_fence_exclusions_outside_it(tmp_path: Path) -> None:
    survey = [latlon(e, n) for e, n in ((-30, -30), (30, -30), (30, 30), (-30, 30))]
    doc = plan_doc(
        polygons=[
            {"inclusion": True, "polygon": SQUARE, "version": 1},
            {"inclusion": False, "polygon": [latlon(e, n) for e, n in ((40, 40), (50, 40), (50, 50))], "version": 1},
        ]
    )
    doc["mission"]["items"] = [{"type": "ComplexItem", "complexItemType": "survey", "polygon": survey}]
    write(tmp_path, "s.plan", doc)
    plan = load_and_resolve(mission(tmp_path, {"file": "s.plan", "polygon": "survey"}))
    assert plan.area.area_m2 == pytest.approx(3600, rel=1e-2)
    assert any("geoFence.polygons[1]: ignored: the zone lies outside the area" in w for w in plan.warnings)


@pytest.mark.parametrize(("key", "value"), [("version", 999), ("geoFence.version", 7), ("rallyPoints.version", 3)])
def test_plan_versions_are_checked(tmp_path: Path, key: str, value: int) -> None:
    doc = plan_doc()
    holder = doc if key == "version" else doc[key.split(".")[0]]
    holder["version"] = value
    with pytest.raises(ConfigError) as exc:
        read_area_file(write(tmp_path, "v.plan", doc))
    assert exc.value.field == "area.file"
    assert f"{key} is {value}; this reader knows QGroundControl plan" in exc.value.reason


def test_plan_with_a_byte_order_mark_is_read(tmp_path: Path) -> None:
    (tmp_path / "b.plan").write_bytes(b"\xef\xbb\xbf" + json.dumps(plan_doc()).encode())
    assert read_area_file(tmp_path / "b.plan").latlon_deg.shape == (4, 2)


# --- GeoJSON -------------------------------------------------------------------------------------
def lonlat(points: list[list[float]]) -> list[list[float]]:
    ring = [[lon, lat] for lat, lon in points]
    return ring + ring[:1]


def test_geojson_crs_3857_is_transformed_to_wgs84(tmp_path: Path) -> None:
    from pyproj import Transformer

    to_3857 = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
    ring = [list(to_3857.transform(lon, lat)) for lon, lat in lonlat(SQUARE)]
    for name in ("EPSG:3857", "urn:ogc:def:crs:EPSG::3857"):
        doc = {"type": "Polygon", "crs": {"type": "name", "properties": {"name": name}}, "coordinates": [ring]}
        poly = read_area_file(write(tmp_path, "m.geojson", doc))
        assert np.allclose(poly.latlon_deg, SQUARE, atol=1e-9)
        assert poly.notes == (f"m.geojson: positions transformed from its crs {name} to WGS84 (pyproj)",)


@pytest.mark.parametrize(
    ("crs", "reason"),
    [
        ({"type": "name", "properties": {"name": "EPSG:999999"}}, "crs 'EPSG:999999' is not a CRS pyproj knows"),
        ({"type": "link", "properties": {"href": "x"}}, "crs of type 'link' is not read"),
        ({"type": "name", "properties": {"name": "+proj=merc"}}, "is not an EPSG code or an OGC URN"),
    ],
)
def test_geojson_crs_unknown_is_refused_by_name(tmp_path: Path, crs: dict[str, Any], reason: str) -> None:
    doc = {"type": "Polygon", "crs": crs, "coordinates": [lonlat(SQUARE)]}
    with pytest.raises(ConfigError) as exc:
        read_area_file(write(tmp_path, "c.geojson", doc))
    assert reason in exc.value.reason


def test_geojson_zone_property_that_is_not_a_marker_is_noted_not_refused(tmp_path: Path) -> None:
    field = {
        "type": "Feature",
        "properties": {"zone": "AG-1"},
        "geometry": {"type": "Polygon", "coordinates": [lonlat(SQUARE)]},
    }
    road = {
        "type": "Feature",
        "properties": {},
        "geometry": {"type": "LineString", "coordinates": [[LON0, LAT0], [LON0, LAT0 + 1e-4]]},
    }
    pins = [{"type": "Feature", "properties": {}, "geometry": {"type": "Point", "coordinates": [LON0, LAT0]}}] * 16
    doc = {"type": "FeatureCollection", "features": [field, road, road, *pins]}
    poly = read_area_file(write(tmp_path, "z.geojson", doc))
    assert poly.zones == ()
    assert poly.unused == (
        "z.geojson: ignored: 18 features (16 Point, 2 LineString); only polygons are areas or zones",
    )
    assert poly.notes == (
        "z.geojson: features[0].properties.zone is 'AG-1', not a no-fly marker (zone: 'no-fly' marks one); "
        "the feature is read as an ordinary feature",
    )


def test_geojson_multipolygon_part_is_selectable(tmp_path: Path) -> None:
    small = [latlon(e, n) for e, n in ((-10, -10), (10, -10), (10, 10), (-10, 10))]
    doc = {"type": "MultiPolygon", "coordinates": [[lonlat(small)], [lonlat(SQUARE)]]}
    path = write(tmp_path, "mp.geojson", doc)
    assert np.allclose(read_area_file(path, part=1).latlon_deg, SQUARE)
    with pytest.raises(ConfigError) as exc:
        read_area_file(path, part=2)
    assert exc.value.field == "area.part"


# --- KML / KMZ -----------------------------------------------------------------------------------
def kml_text(namespace: str, body: str) -> str:
    xmlns = f' xmlns="{namespace}"' if namespace else ""
    return f'<?xml version="1.0" encoding="UTF-8"?><kml{xmlns}><Document><Folder><Folder>{body}</Folder></Folder></Document></kml>'


def kml_polygon(points: list[list[float]]) -> str:
    coords = " ".join(f"{lon!r},{lat!r},0" for lon, lat in lonlat(points))
    return f"<Polygon><outerBoundaryIs><LinearRing><coordinates>{coords}</coordinates></LinearRing></outerBoundaryIs></Polygon>"


@pytest.mark.parametrize(
    "namespace",
    ["http://www.opengis.net/kml/2.2", "http://earth.google.com/kml/2.1", "http://earth.google.com/kml/2.2", ""],
)
def test_kml_polygon_in_multigeometry_in_nested_folders_any_namespace(tmp_path: Path, namespace: str) -> None:
    body = f"<Placemark><name>field</name><MultiGeometry><Point><coordinates>{LON0},{LAT0}</coordinates></Point>{kml_polygon(SQUARE)}</MultiGeometry></Placemark>"
    (tmp_path / "m.kml").write_text(kml_text(namespace, body), encoding="utf-8")
    poly = read_area_file(tmp_path / "m.kml")
    assert np.allclose(poly.latlon_deg, SQUARE)
    assert poly.source == "m.kml: kml/Document[0]/Folder[0]/Folder[0]/Placemark[0]/MultiGeometry/Polygon[0] 'field'"


@pytest.mark.parametrize("vertex", ["nan,nan,0", "inf,45.5"])
def test_kml_nan_vertex_is_refused_naming_it(tmp_path: Path, vertex: str) -> None:
    text = kml_text("http://www.opengis.net/kml/2.2", f"<Placemark>{kml_polygon(SQUARE)}</Placemark>").replace(
        ",0 ", f",0 {vertex} ", 1
    )
    (tmp_path / "n.kml").write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        read_area_file(tmp_path / "n.kml")
    assert "outerBoundaryIs: vertex 1 is not a position of two finite numbers" in exc.value.reason


def test_kml_garbage_vertex_is_refused(tmp_path: Path) -> None:
    text = kml_text("http://www.opengis.net/kml/2.2", f"<Placemark>{kml_polygon(SQUARE)}</Placemark>").replace(
        ",0 ", ",0 abc,5 ", 1
    )
    (tmp_path / "g.kml").write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        read_area_file(tmp_path / "g.kml")
    assert exc.value.reason == "g.kml: a <coordinates> vertex 1 is not a position of two finite numbers: 'abc,5'"


def test_kmz_doc_kml_is_read_and_other_members_listed(tmp_path: Path) -> None:
    body = f"<Placemark>{kml_polygon(SQUARE)}</Placemark>"
    with zipfile.ZipFile(tmp_path / "a.kmz", "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("other.kml", kml_text("", ""))
        archive.writestr("doc.kml", kml_text("http://www.opengis.net/kml/2.2", body))
        archive.writestr("files/a.png", b"x")
    poly = read_area_file(tmp_path / "a.kmz")
    assert np.allclose(poly.latlon_deg, SQUARE)
    assert poly.unused == ("a.kmz: ignored: 2 KMZ members (1 .kml, 1 .png); the area is read from doc.kml",)


def test_kmz_inflation_is_bounded_whatever_the_zip_declares(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import bridge.mission.areafiles as areafiles

    monkeypatch.setattr(areafiles, "MAX_KMZ_UNCOMPRESSED_BYTES", 1 << 20)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("doc.kml", b"<kml>" + b" " * (8 << 20) + b"</kml>")
    data = bytearray(buffer.getvalue())
    # Lie in the central directory: declare the member 100 bytes long.
    at = data.rfind(b"PK\x01\x02")
    data[at + 24 : at + 28] = (100).to_bytes(4, "little")
    (tmp_path / "bomb.kmz").write_bytes(bytes(data))
    with pytest.raises(ConfigError) as exc:
        read_area_file(tmp_path / "bomb.kmz")
    assert "inflates to more than 1 MiB" in exc.value.reason or "cannot be decompressed" in exc.value.reason


# --- zones that leave nothing, and too many zones (issue 24, leftovers 1 and 2) --------------------
def test_plan_exclusion_covering_the_whole_area_is_refused_naming_it(tmp_path: Path) -> None:
    huge = {"inclusion": False, "version": 1, "circle": {"center": latlon(10, 0), "radius": 1e12}}
    write(tmp_path, "f.plan", plan_doc(circles=[huge]))
    field, reason = refusal(mission(tmp_path, {"file": "f.plan"}))
    assert field == "area.file"
    assert reason.startswith("f.plan: geoFence.circles[0]: the exclusion covers the whole area (1.44e+04 m^2)")


def test_plan_exclusion_covering_what_the_clipped_ones_leave_is_refused(tmp_path: Path) -> None:
    # The first circle cuts the area's east side off; the second covers what is left.
    notch = {"inclusion": False, "version": 1, "circle": {"center": latlon(60, 0), "radius": 20.0}}
    rest = {"inclusion": False, "version": 1, "circle": {"center": latlon(-200, 0), "radius": 300.0}}
    write(tmp_path, "f.plan", plan_doc(circles=[notch, rest]))
    field, reason = refusal(mission(tmp_path, {"file": "f.plan"}))
    assert field == "area.file"
    assert "f.plan: geoFence.circles[1]: the exclusion covers all the earlier exclusions leave of the area" in reason


def _tiny_square(e: float, n: float, *, half_m: float = 0.2) -> list[list[float]]:
    return [
        latlon(e + de, n + dn)
        for de, dn in ((-half_m, -half_m), (half_m, -half_m), (half_m, half_m), (-half_m, half_m))
    ]


def test_geojson_holes_beyond_the_cap_are_refused_at_reading(tmp_path: Path) -> None:
    holes = [lonlat(_tiny_square(-50 + (k % 50) * 2.0, -50 + (k // 50) * 2.0))[::-1] for k in range(501)]
    doc = {"type": "Polygon", "coordinates": [lonlat(SQUARE), *holes]}
    write(tmp_path, "a.geojson", doc)
    with pytest.raises(ConfigError) as exc:
        read_area_file(tmp_path / "a.geojson")
    assert (exc.value.field, exc.value.reason) == (
        "area.file",
        "a.geojson: (geometry).coordinates: 501 holes (no-fly zones; at most 500 in an area)",
    )


def test_geojson_holes_and_no_fly_features_count_together(tmp_path: Path) -> None:
    holes = [lonlat(_tiny_square(-50 + k * 2.0, 0.0))[::-1] for k in range(10)]
    area = {
        "type": "Feature",
        "properties": {},
        "geometry": {"type": "Polygon", "coordinates": [lonlat(SQUARE), *holes]},
    }
    no_fly = [
        {
            "type": "Feature",
            "properties": {"zone": "no-fly"},
            "geometry": {
                "type": "Polygon",
                "coordinates": [lonlat(_tiny_square(-50 + (k % 50) * 2.0, 10.0 + k // 50))],
            },
        }
        for k in range(491)
    ]
    write(tmp_path, "a.geojson", {"type": "FeatureCollection", "features": [area, *no_fly]})
    with pytest.raises(ConfigError) as exc:
        read_area_file(tmp_path / "a.geojson")
    assert exc.value.field == "area.file"
    assert exc.value.reason == (
        "a.geojson: features[0] and the no-fly features: 501 zones (10 holes, 491 no-fly features) "
        "(no-fly zones; at most 500 in an area)"
    )


def test_plan_exclusions_beyond_the_cap_are_refused_at_reading(tmp_path: Path) -> None:
    circles = [
        {"inclusion": False, "version": 1, "circle": {"center": latlon(-50 + k % 50, k // 50), "radius": 0.1}}
        for k in range(501)
    ]
    write(tmp_path, "f.plan", plan_doc(circles=circles))
    with pytest.raises(ConfigError) as exc:
        read_area_file(tmp_path / "f.plan")
    assert (exc.value.field, exc.value.reason) == (
        "area.file",
        "f.plan: geoFence: 501 exclusion polygons and circles (no-fly zones; at most 500 in an area)",
    )


def test_kml_inner_boundaries_beyond_the_cap_are_refused_at_reading(tmp_path: Path) -> None:
    def ring(points: list[list[float]]) -> str:
        return " ".join(f"{lon!r},{lat!r},0" for lon, lat in lonlat(points))

    inner = "".join(
        f"<innerBoundaryIs><LinearRing><coordinates>{ring(_tiny_square(-50 + (k % 50) * 2.0, -50 + (k // 50) * 2.0))}"
        "</coordinates></LinearRing></innerBoundaryIs>"
        for k in range(501)
    )
    polygon = kml_polygon(SQUARE).replace("</outerBoundaryIs>", "</outerBoundaryIs>" + inner)
    (tmp_path / "m.kml").write_text(kml_text("http://www.opengis.net/kml/2.2", f"<Placemark>{polygon}</Placemark>"))
    with pytest.raises(ConfigError) as exc:
        read_area_file(tmp_path / "m.kml")
    assert exc.value.field == "area.file"
    assert exc.value.reason == (
        "m.kml: kml/Document[0]/Folder[0]/Folder[0]/Placemark[0]: 501 inner boundaries "
        "(no-fly zones; at most 500 in an area)"
    )
