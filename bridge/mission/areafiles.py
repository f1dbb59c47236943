"""Read a coverage area polygon from a GeoJSON file or a QGroundControl `.plan` file.

GeoJSON (RFC 7946): a Polygon geometry, a Feature holding one, or a FeatureCollection (the
`index`-th Polygon feature not marked no-fly). Positions are ``[lon, lat(, alt)]``; the exterior
ring is the area, each hole a no-fly zone; a MultiPolygon of several parts is refused. In a
FeatureCollection, every Polygon feature whose properties mark it no-fly (`NO_FLY_PROPERTIES`:
``"zone": "no-fly"`` or ``"no_fly": true``) is a no-fly zone; a marker with any other value is an
error, never a guess.

QGroundControl plan (JSON, ``"fileType": "Plan"``): the geofence's inclusion regions
(``geoFence.polygons[i].polygon`` and inclusion ``geoFence.circles[i]``, geofence version 2;
``geoFence.polygon`` in version 1) or a survey complex item's ``polygon`` in ``mission.items``;
points are ``[lat, lon]``. A plan with several inclusion regions needs `index`. An inclusion
circle becomes its inscribed polygon (`INCLUSION_CIRCLE_SIDES` vertices on the circle: the area
only shrinks). Exclusion polygons and circles are no-fly zones (`AreaPolygon.zones`), whichever
polygon is the area.

KML (what Google Earth, Mission Planner and QGroundControl exchange): the `index`-th Placemark
holding a Polygon, in document order; its outer boundary is the area, each inner boundary a
no-fly zone; other Placemarks are named as unused. Read with fastkml, after defusedxml has
refused any DTD or entity declaration (a billion-laughs file never reaches the parser).

Every problem is a `ConfigError` naming the area key and the place in the file.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeGuard

import numpy as np
from numpy.typing import NDArray

from bridge.errors import ConfigError

__all__ = ["AreaPolygon", "FileZone", "read_area_file", "read_geojson_area", "read_kml_area", "read_plan_area"]

#: Vertices of the polygon inscribed in a geofence inclusion circle (chord sag r (1 - cos(pi/k)):
#: 0.12 % of the radius).
INCLUSION_CIRCLE_SIDES = 64

#: Feature properties that mark a GeoJSON feature as a no-fly zone: the property and the values
#: that mean yes (anything else under that property is refused, naming it).
NO_FLY_PROPERTIES = {"zone": ("no-fly", "nofly", "no_fly"), "no_fly": (True,)}

#: Largest area file read, bytes (a plan with a long mission is still well below this).
MAX_FILE_BYTES = 20_000_000


@dataclass(frozen=True)
class FileZone:
    """A no-fly zone read from an area file: a polygon or a circle, geodetic."""

    where: str
    """Its place in the file, e.g. ``geoFence.circles[0]`` or ``features[0].geometry.coordinates[1]``."""
    kind: Literal["polygon", "circle"]
    latlon_deg: NDArray[np.float64]
    """A polygon's ring ``(n, 2)`` (lat, lon) degrees; a circle's centre ``(1, 2)``."""
    radius_m: float | None = None
    """A circle's radius, metres."""


@dataclass(frozen=True)
class AreaPolygon:
    """A polygon read from a file: its vertices and where in the file they came from."""

    latlon_deg: NDArray[np.float64]
    """Vertices ``(n, 2)`` as (lat, lon) degrees, the closing repeat of the first removed."""
    source: str
    """Where the polygon came from, e.g. ``site.plan: geoFence.polygons[0]``."""
    unused: tuple[str, ...] = ()
    """The file's other parts this reader does not use (other polygons, rally points, mission
    items), each named, so that they can be reported rather than dropped silently."""
    zones: tuple[FileZone, ...] = ()
    """The file's no-fly zones (geofence exclusions, GeoJSON holes), all of them."""


def _read_bytes(path: Path, field: str) -> bytes:
    """An area file's bytes; ConfigError (on `field`) when missing, a folder, too large or unreadable."""
    if not path.exists():
        raise ConfigError(field, f"area file not found: {path}")
    if path.is_dir():
        raise ConfigError(field, f"is a directory, not an area file: {path}")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise ConfigError(field, f"area file is too large: {path}")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ConfigError(field, f"cannot read {path}: {exc.strerror or exc}") from None


def _read_json(path: Path, field: str) -> Any:
    data = _read_bytes(path, field)
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(field, f"not a text file (UTF-8 JSON expected): {path}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(
            field, f"{path.name} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None


def _number(value: object) -> TypeGuard[int | float]:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _ring(points: Any, *, order: Literal["lonlat", "latlon"], where: str, field: str) -> NDArray[np.float64]:
    """A list of positions -> (n, 2) lat/lon array, closing vertex removed."""
    if not isinstance(points, list) or not points:
        raise ConfigError(field, f"{where}: expected a non-empty list of positions")
    out = []
    for k, p in enumerate(points):
        if not (isinstance(p, list) and len(p) >= 2 and all(_number(c) for c in p[:2])):
            raise ConfigError(field, f"{where}[{k}]: expected a position of two finite numbers, got {p!r:.60}")
        a, b = float(p[0]), float(p[1])
        out.append((b, a) if order == "lonlat" else (a, b))
    arr = np.array(out, dtype=float)
    if len(arr) >= 2 and np.array_equal(arr[0], arr[-1]):
        arr = arr[:-1]
    return arr


def _geojson_polygon(geometry: Any, *, where: str, field: str) -> tuple[NDArray[np.float64], tuple[FileZone, ...]]:
    if not isinstance(geometry, dict):
        raise ConfigError(field, f"{where}: expected a GeoJSON geometry object")
    kind = geometry.get("type")
    if kind == "MultiPolygon":
        coords = geometry.get("coordinates")
        if isinstance(coords, list) and len(coords) == 1:
            geometry = {"type": "Polygon", "coordinates": coords[0]}
        else:
            raise ConfigError(
                field,
                f"{where}: a MultiPolygon of {len(coords) if isinstance(coords, list) else '?'} "
                "parts; the area must be a single polygon",
            )
        kind = "Polygon"
    if kind != "Polygon":
        raise ConfigError(field, f"{where}: geometry type {kind!r}; the area must be a Polygon")
    rings = geometry.get("coordinates")
    if not isinstance(rings, list) or not rings:
        raise ConfigError(field, f"{where}: Polygon without coordinates")
    holes = tuple(
        FileZone(
            where=f"{where}.coordinates[{k}]",
            kind="polygon",
            latlon_deg=_ring(ring, order="lonlat", where=f"{where}.coordinates[{k}]", field=field),
        )
        for k, ring in enumerate(rings[1:], start=1)
    )  # each hole a no-fly zone
    return _ring(rings[0], order="lonlat", where=f"{where}.coordinates[0]", field=field), holes


def read_geojson_area(path: str | Path, *, index: int | None = 0, field: str = "area.file") -> AreaPolygon:
    """The area polygon of a GeoJSON file (Polygon, Feature or FeatureCollection)."""
    path = Path(path)
    doc = _read_json(path, field)
    if not isinstance(doc, dict) or "type" not in doc:
        raise ConfigError(field, f"{path.name} is not a GeoJSON object (no 'type')")
    kind = doc["type"]
    index = 0 if index is None else index
    if kind == "FeatureCollection":
        features = doc.get("features")
        if not isinstance(features, list):
            raise ConfigError(field, f"{path.name}: FeatureCollection without a features list")
        no_fly = [
            (k, f) for k, f in enumerate(features) if _marked_no_fly(f, where=f"features[{k}]", path=path, field=field)
        ]
        marked = {k for k, _ in no_fly}
        polygons = [
            (k, f)
            for k, f in enumerate(features)
            if k not in marked
            and isinstance(f, dict)
            and isinstance(f.get("geometry"), dict)
            and f["geometry"].get("type") in ("Polygon", "MultiPolygon")
        ]
        if not polygons:
            raise ConfigError(
                field,
                f"{path.name}: no Polygon feature in the FeatureCollection"
                + (" other than its no-fly zones" if no_fly else ""),
            )
        if index >= len(polygons):
            raise ConfigError(
                "area.index", f"{path.name} has {len(polygons)} polygon feature(s), index {index} is out of range"
            )
        k, feature = polygons[index]
        where = f"features[{k}].geometry"
        ring, holes = _geojson_polygon(feature["geometry"], where=where, field=field)
        holes = holes + tuple(_no_fly_feature(f, where=f"features[{j}].geometry", field=field) for j, f in no_fly)
        unused = tuple(
            f"{path.name}: features[{j}] ({f['geometry'].get('type')}"
            f"{_feature_name(f)}) is not used (area.index picks features[{k}])"
            for j, f in polygons
            if j != k
        )
    elif kind == "Feature":
        where, unused = "geometry", ()
        ring, holes = _geojson_polygon(doc.get("geometry"), where=where, field=field)
    else:
        where, unused = "(geometry)", ()
        ring, holes = _geojson_polygon(doc, where=where, field=field)
    return AreaPolygon(latlon_deg=ring, source=f"{path.name}: {where}", unused=unused, zones=holes)


def _marked_no_fly(feature: Any, *, where: str, path: Path, field: str) -> bool:
    """True when a feature's properties mark it no-fly (NO_FLY_PROPERTIES); ConfigError for a
    marker property with a value that is neither yes nor absent."""
    props = feature.get("properties") if isinstance(feature, dict) else None
    if not isinstance(props, dict):
        return False
    for key, yes in NO_FLY_PROPERTIES.items():
        if key not in props:
            continue
        value = props[key]
        if isinstance(value, str) and value.strip().lower() in yes or value is True and True in yes:
            return True
        if key == "no_fly" and value is False:
            continue
        raise ConfigError(
            field,
            f"{path.name}: {where}.properties.{key} is {value!r:.40}; a no-fly zone is "
            f"marked with {key}: {yes[0]!r}, and no other value is guessed at",
        )
    return False


def _no_fly_feature(feature: dict[str, Any], *, where: str, field: str) -> FileZone:
    """A no-fly feature's polygon as a zone (a Polygon without holes: an island of free space
    inside a no-fly zone is not a shape the planner takes)."""
    geometry = feature.get("geometry")
    if not isinstance(geometry, dict) or geometry.get("type") != "Polygon":
        kind = geometry.get("type") if isinstance(geometry, dict) else None
        raise ConfigError(
            field,
            f"{where}: a no-fly feature must be a Polygon, got {kind!r} "
            "(split a MultiPolygon into one feature per part)",
        )
    rings = geometry.get("coordinates")
    if not isinstance(rings, list) or not rings:
        raise ConfigError(field, f"{where}: Polygon without coordinates")
    if len(rings) > 1:
        raise ConfigError(
            field, f"{where}: a no-fly zone with holes (free space inside a no-fly zone) is not supported"
        )
    return FileZone(
        where=f"{where}.coordinates[0]",
        kind="polygon",
        latlon_deg=_ring(rings[0], order="lonlat", where=f"{where}.coordinates[0]", field=field),
    )


def _feature_name(feature: dict[str, Any]) -> str:
    props = feature.get("properties")
    name = props.get("name") if isinstance(props, dict) else None
    return f" {str(name)[:40]!r}" if name else ""


def read_plan_area(
    path: str | Path,
    *,
    polygon: Literal["geofence", "survey"] | None = None,
    index: int | None = None,
    field: str = "area.file",
) -> AreaPolygon:
    """The area polygon of a QGroundControl `.plan` file: a geofence or a survey polygon, with
    every geofence exclusion as a zone.

    With `polygon` None, the geofence is used if the plan has an inclusion region, the survey
    otherwise. `index` None: the only one (several need an index: ConfigError naming `area.index`).
    """
    path = Path(path)
    doc = _read_json(path, field)
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise ConfigError(field, f"{path.name} is not a QGroundControl plan (fileType must be 'Plan')")
    fences = _plan_fences(doc, path=path, field=field)
    surveys = _plan_surveys(doc, path=path, field=field)
    choice = polygon or ("geofence" if fences else "survey")
    found = fences if choice == "geofence" else surveys
    if not found:
        what = "inclusion geofence polygon" if choice == "geofence" else "survey item with a polygon"
        raise ConfigError(field, f"{path.name} has no {what}")
    if index is None:
        if len(found) > 1:
            raise ConfigError(
                "area.index",
                f"{path.name} has {len(found)} {choice} regions "
                f"({', '.join(w for w, _ in found)}); give area.index to pick one",
            )
        index = 0
    if index >= len(found):
        raise ConfigError(
            "area.index", f"{path.name} has {len(found)} {choice} polygon(s), index {index} is out of range"
        )
    zones = _plan_zones(doc, path=path, field=field)
    where, points = found[index]
    ring = _ring(points, order="latlon", where=where, field=field)
    if choice == "survey" and fences:
        _survey_inside_fence(ring, fences, where=where, path=path, field=field)
    return AreaPolygon(
        latlon_deg=ring,
        source=f"{path.name}: {where}",
        unused=_plan_unused(doc, path=path, used=where, fences=fences, surveys=surveys),
        zones=zones,
    )


def _plan_unused(
    doc: dict[str, Any], *, path: Path, used: str, fences: list[tuple[str, Any]], surveys: list[tuple[str, Any]]
) -> tuple[str, ...]:
    """What a plan holds beside the polygon used: other polygons, rally points, mission items."""
    notes = [f"{path.name}: {w} is not used (the area is {used})" for w, _ in (*fences, *surveys) if w != used]
    rally = doc.get("rallyPoints")
    points = rally.get("points") if isinstance(rally, dict) else None
    if isinstance(points, list) and points:
        notes.append(f"{path.name}: rallyPoints ({len(points)} point(s)) are not used")
    mission = doc.get("mission")
    items = mission.get("items") if isinstance(mission, dict) else None
    if isinstance(items, list):
        others = [k for k, item in enumerate(items) if not (isinstance(item, dict) and f"mission.items[{k}]" in used)]
        if others:
            notes.append(
                f"{path.name}: mission.items {others[:8]}{' ...' if len(others) > 8 else ''} "
                f"({len(others)} item(s)) are not flown; swarmcover flies its own plan over the area"
            )
    return tuple(notes)


def _plan_circle(item: Any, *, where: str, path: Path, field: str) -> tuple[NDArray[np.float64], float]:
    """A geofence circle item -> (centre (1, 2) lat/lon degrees, radius metres)."""
    circle = item.get("circle") if isinstance(item, dict) else None
    center = circle.get("center") if isinstance(circle, dict) else None
    radius = circle.get("radius") if isinstance(circle, dict) else None
    if not (isinstance(center, list) and len(center) >= 2 and all(_number(c) for c in center[:2])):
        raise ConfigError(field, f"{path.name}: {where}.circle.center: expected [lat, lon], got {center!r:.60}")
    if not (_number(radius) and radius > 0.0):
        raise ConfigError(
            field, f"{path.name}: {where}.circle.radius: expected a positive number of metres, got {radius!r:.40}"
        )
    return np.array([[float(center[0]), float(center[1])]]), float(radius)


def _inscribed_ring(centre_latlon_deg: NDArray[np.float64], radius_m: float) -> list[list[float]]:
    """`INCLUSION_CIRCLE_SIDES` [lat, lon] points on the circle (geodesic distance on WGS84)."""
    from pyproj import Geod  # imported here: only plans with an inclusion circle need it

    k = INCLUSION_CIRCLE_SIDES
    az = np.arange(k) * 360.0 / k
    lat0, lon0 = float(centre_latlon_deg[0, 0]), float(centre_latlon_deg[0, 1])
    lon, lat, _ = Geod(ellps="WGS84").fwd(np.full(k, lon0), np.full(k, lat0), az, np.full(k, radius_m))
    return [[float(a), float(b)] for a, b in zip(lat, lon)][::-1]  # counter-clockwise


def _plan_zones(doc: dict[str, Any], *, path: Path, field: str) -> tuple[FileZone, ...]:
    """Every geofence exclusion polygon and circle: each a no-fly zone, never dropped."""
    fence = doc.get("geoFence")
    if not isinstance(fence, dict):
        return ()
    zones: list[FileZone] = []
    polygons = fence.get("polygons")
    for k, item in enumerate(polygons if isinstance(polygons, list) else []):
        if isinstance(item, dict) and item.get("inclusion", True) is False:
            where = f"geoFence.polygons[{k}]"
            ring = _ring(item.get("polygon"), order="latlon", where=f"{path.name}: {where}.polygon", field=field)
            zones.append(FileZone(where=where, kind="polygon", latlon_deg=ring))
    circles = fence.get("circles")
    for k, item in enumerate(circles if isinstance(circles, list) else []):
        if isinstance(item, dict) and item.get("inclusion", True) is False:
            where = f"geoFence.circles[{k}]"
            centre, radius = _plan_circle(item, where=where, path=path, field=field)
            zones.append(FileZone(where=where, kind="circle", latlon_deg=centre, radius_m=radius))
    return tuple(zones)


def _survey_inside_fence(
    ring: NDArray[np.float64], fences: list[tuple[str, Any]], *, where: str, path: Path, field: str
) -> None:
    """A survey polygon flown inside a plan whose inclusion fence it leaves would cross the fence."""
    from shapely.geometry import Polygon  # imported here: only plans with a fence and a survey need it

    survey = Polygon(ring)
    for fence_where, points in fences:
        fence_ring = _ring(points, order="latlon", where=fence_where, field=field)
        fence = Polygon(fence_ring)
        if fence.is_valid and survey.is_valid and fence.buffer(1e-9).contains(survey):
            return
    raise ConfigError(
        field,
        f"{path.name}: {where} is not inside the plan's inclusion geofence "
        f"({', '.join(w for w, _ in fences)}); the vehicles would leave the fence",
    )


def _plan_fences(doc: dict[str, Any], *, path: Path, field: str) -> list[tuple[str, Any]]:
    fence = doc.get("geoFence")
    if fence is None:
        return []
    if not isinstance(fence, dict):
        raise ConfigError(field, f"{path.name}: geoFence must be an object")
    found: list[tuple[str, Any]] = []
    polygons = fence.get("polygons")
    if isinstance(polygons, list):
        for k, item in enumerate(polygons):
            # Exclusion polygons are no-fly zones inside the fence, not a coverage area.
            if isinstance(item, dict) and item.get("inclusion", True) is not False and "polygon" in item:
                found.append((f"geoFence.polygons[{k}].polygon", item["polygon"]))
    elif isinstance(fence.get("polygon"), list) and fence["polygon"]:
        found.append(("geoFence.polygon", fence["polygon"]))  # geofence version 1
    circles = fence.get("circles")
    for k, item in enumerate(circles if isinstance(circles, list) else []):
        if isinstance(item, dict) and item.get("inclusion", True) is not False:
            where = f"geoFence.circles[{k}]"
            centre, radius = _plan_circle(item, where=where, path=path, field=field)
            found.append((f"{where} (inscribed polygon)", _inscribed_ring(centre, radius)))
    return found


def _plan_surveys(doc: dict[str, Any], *, path: Path, field: str) -> list[tuple[str, Any]]:
    mission = doc.get("mission")
    items = mission.get("items") if isinstance(mission, dict) else None
    if not isinstance(items, list):
        return []
    found = []
    for k, item in enumerate(items):
        if not isinstance(item, dict) or item.get("type") != "ComplexItem":
            continue
        if str(item.get("complexItemType", "")).lower() != "survey":
            continue
        if "polygon" in item:
            found.append((f"mission.items[{k}].polygon", item["polygon"]))
        elif isinstance(item.get("TransectStyleComplexItem"), dict) and "polygon" in item["TransectStyleComplexItem"]:
            found.append(
                (f"mission.items[{k}].TransectStyleComplexItem.polygon", item["TransectStyleComplexItem"]["polygon"])
            )
    return found


def read_area_file(
    path: str | Path,
    *,
    polygon: Literal["geofence", "survey"] | None = None,
    index: int | None = None,
    field: str = "area.file",
) -> AreaPolygon:
    """Read an area file, choosing the reader by extension (.plan, or .geojson / .json)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".plan":
        return read_plan_area(path, polygon=polygon, index=index, field=field)
    if suffix in (".geojson", ".json", ".kml"):
        if polygon is not None:
            raise ConfigError("area.polygon", "applies to .plan files only")
        if suffix == ".kml":
            return read_kml_area(path, index=index, field=field)
        return read_geojson_area(path, index=index, field=field)
    raise ConfigError(field, f"unknown area file type {suffix or '(none)'!r}; use .geojson, .json, .kml or .plan")


def read_kml_area(path: str | Path, *, index: int | None = 0, field: str = "area.file") -> AreaPolygon:
    """The area polygon of a KML file (see the module docstring)."""
    import defusedxml.ElementTree as safe_xml
    from defusedxml import DefusedXmlException
    from fastkml import kml

    path = Path(path)
    data = _read_bytes(path, field)
    try:
        safe_xml.fromstring(data, forbid_dtd=True)
    except DefusedXmlException as exc:
        raise ConfigError(
            field,
            f"{path.name}: refused, the XML declares a DTD or entities "
            f"({type(exc).__name__}); a KML area needs neither",
        ) from None
    except safe_xml.ParseError as exc:
        raise ConfigError(field, f"{path.name} is not well-formed XML ({exc})") from None
    try:
        doc = kml.KML.from_string(data)  # type: ignore[arg-type]  # annotated str; bytes keep the file's own encoding declaration
    except Exception as exc:  # fastkml raises several kinds for a malformed document
        raise ConfigError(
            field, f"{path.name} is not a KML document fastkml reads ({type(exc).__name__}: {str(exc)[:80]})"
        ) from None
    placemarks: list[tuple[str, Any]] = []

    def walk(node: Any, where: str) -> None:
        for k, child in enumerate(getattr(node, "features", None) or []):
            here = f"{where}/{type(child).__name__}[{k}]"
            if type(child).__name__ == "Placemark":
                placemarks.append((here, child))
            walk(child, here)

    walk(doc, "kml")
    polygons = [(w, p) for w, p in placemarks if type(getattr(p, "geometry", None)).__name__ == "Polygon"]
    if not polygons:
        raise ConfigError(field, f"{path.name}: no Placemark with a Polygon")
    index = 0 if index is None else index
    if index >= len(polygons):
        raise ConfigError(
            "area.index", f"{path.name} has {len(polygons)} Polygon placemark(s), index {index} is out of range"
        )
    where, chosen = polygons[index]
    geometry = chosen.geometry

    def ring(coords: Any, at: str) -> NDArray[np.float64]:
        return _ring([list(c) for c in coords], order="lonlat", where=at, field=field)

    outer = ring(geometry.exterior.coords, f"{where}/outerBoundaryIs")
    zones = tuple(
        FileZone(
            where=f"{where}/innerBoundaryIs[{k}]",
            kind="polygon",
            latlon_deg=ring(inner.coords, f"{where}/innerBoundaryIs[{k}]"),
        )
        for k, inner in enumerate(geometry.interiors)
    )
    unused = tuple(
        f"{path.name}: {w} ({type(getattr(p, 'geometry', None)).__name__}"
        f"{' ' + repr(str(p.name)[:40]) if getattr(p, 'name', None) else ''}) is not used"
        for w, p in placemarks
        if p is not chosen
    )
    name = f" {str(chosen.name)[:40]!r}" if getattr(chosen, "name", None) else ""
    return AreaPolygon(latlon_deg=outer, source=f"{path.name}: {where}{name}", unused=unused, zones=zones)
