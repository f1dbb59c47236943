"""Read a coverage area polygon from a GeoJSON, KML/KMZ or QGroundControl `.plan` file.

Every reader returns an `AreaPolygon`: the area's vertices, its no-fly zones (`FileZone`) and
a grouped account of what in the file was used and what was left out (`AreaPolygon.used`,
`AreaPolygon.unused`, `AreaPolygon.notes`), which `validate`, `simulate`, `fly` and `demo`
show alike and the run's report records. Nothing in a file is dropped without saying so, and
the account is grouped ("137 features (121 LineString, 16 Point)"), never one line per item.

GeoJSON (RFC 7946; a UTF-8 byte-order mark is accepted): a Polygon or MultiPolygon geometry,
a Feature holding one, or a FeatureCollection (the `index`-th Polygon/MultiPolygon feature not
marked no-fly). Positions are ``[lon, lat(, alt)]``; the exterior ring is the area, each hole a
no-fly zone; a MultiPolygon of several parts needs `part`. A legacy (GeoJSON 2008) ``crs``
member naming a CRS (``EPSG:3857``, ``urn:ogc:def:crs:EPSG::3857``, ``...:OGC:1.3:CRS84``) is
honoured: positions are transformed to WGS84 with pyproj; a CRS pyproj does not know, or a
``link`` CRS, is refused naming it. A Polygon feature is a no-fly zone when its properties
say so (`NO_FLY_VALUES`: ``"zone": "no-fly"`` (or ``nofly``, ``no_fly``, ``no fly``,
``no-fly zone``), or ``"no_fly": true``); a ``zone`` property with another value (a land-use
code such as ``"AG-1"``) is not a marker: the feature stays an ordinary feature and a note
says its ``zone`` was not read as no-fly. ``"no_fly"`` with a value other than true/false is
refused (that property is nothing but a marker).

QGroundControl plan (JSON, ``"fileType": "Plan"``, ``"version": 1``; geoFence version 1 or 2,
rallyPoints version 1 or 2, what QGroundControl writes today; any other version is refused
naming it): the geofence's inclusion regions (``geoFence.polygons[i].polygon`` and inclusion
``geoFence.circles[i]``; ``geoFence.polygon`` in version 1) or a survey complex item's
``polygon`` in ``mission.items``; points are ``[lat, lon]``. A plan with several inclusion
regions needs `index`. An inclusion circle becomes its inscribed polygon
(`INCLUSION_CIRCLE_SIDES` vertices on the circle: the area only shrinks). Exclusion polygons
and circles are no-fly zones, whichever polygon is the area; one that reaches across the
area's edge is clipped to it by the resolver (`bridge.mission.zones.clip_file_zones`), as PX4
and ArduPilot fly such a fence. Mission items (with their altitudes), rally points,
``breachReturn`` and ``plannedHomePosition`` are reported, not used (`AreaPolygon.home`
carries the home position, which `validate` offers as the origin).

KML (Google Earth, QGIS, ogr2ogr, ArcGIS, Mission Planner) and KMZ (a zip holding ``doc.kml``
or else its first ``.kml``; members read with a bounded decompression that never trusts the
zip's declared sizes): the `index`-th Placemark holding a Polygon (directly or inside a
``<MultiGeometry>``, at any depth of Document/Folder nesting), in document order; a
MultiGeometry of several polygons needs `part`. Its outer boundary is the area, each inner
boundary a no-fly zone. The namespaces ``http://www.opengis.net/kml/2.2`` and Google Earth's
``http://earth.google.com/kml/2.0|2.1|2.2`` are read (and a document without one). A vertex
that is not two finite numbers (``nan,nan,0``, ``abc,5``) is refused naming it, never
dropped. Read with fastkml, after defusedxml has refused any DTD or entity declaration.

Every reader counts the no-fly zones before it builds any (a plan's exclusions, a KML
polygon's inner boundaries, a GeoJSON polygon's holes and a FeatureCollection's no-fly
features): more than `MAX_AREA_HOLES` (the planner's bound) is refused at once.

Every problem is a `ConfigError` naming the area key and the place in the file; a value from
the file reaches a message only through `safe_io.short_repr`.
"""

from __future__ import annotations

import io
import math
import re
import zipfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeGuard

import numpy as np
from numpy.typing import NDArray

from bridge.errors import ConfigError
from bridge.mission.safe_io import (
    MAX_AREA_FILE_BYTES,
    MAX_AREA_HOLES,
    MAX_KMZ_UNCOMPRESSED_BYTES,
    decode_text,
    load_json_bounded,
    read_bounded,
    short_repr,
)

__all__ = [
    "AreaPolygon",
    "FileZone",
    "read_area_file",
    "read_geojson_area",
    "read_kml_area",
    "read_plan_area",
]

#: Vertices of the polygon inscribed in a geofence inclusion circle (chord sag r (1 - cos(pi/k)):
#: 0.12 % of the radius).
INCLUSION_CIRCLE_SIDES = 64

#: The values of a GeoJSON feature's ``zone`` property that mark it a no-fly zone (compared
#: case-insensitively, spaces trimmed); ``no_fly: true`` marks one too.
NO_FLY_VALUES = ("no-fly", "nofly", "no_fly", "no fly", "no-fly zone", "no fly zone")

#: The QGroundControl plan versions this reader knows: the file, its geofence, its rally points
#: (QGroundControl writes 1, 2 and 2 today; geofence 1 is the single-polygon form).
PLAN_VERSIONS = {"version": (1,), "geoFence.version": (1, 2), "rallyPoints.version": (1, 2)}

#: KML namespaces read: OGC KML 2.2 and Google Earth's own (2.0 to 2.2); "" for none.
KML_NAMESPACES = (
    "http://www.opengis.net/kml/2.2",
    "http://earth.google.com/kml/2.2",
    "http://earth.google.com/kml/2.1",
    "http://earth.google.com/kml/2.0",
    "",
)

# A GeoJSON 2008 named CRS this reader hands to pyproj: an authority code or an OGC URN (never a
# PROJ string, WKT or path: a file's member is data, not an instruction to the projection library).
_CRS_NAME = re.compile(r"^(?:[A-Za-z]+:\d+|urn:ogc:def:crs:[A-Za-z]+:[0-9.]*:[A-Za-z0-9]+)$")
_WGS84_NAMES = (
    "urn:ogc:def:crs:OGC:1.3:CRS84",
    "urn:ogc:def:crs:OGC::CRS84",
    "EPSG:4326",
    "urn:ogc:def:crs:EPSG::4326",
)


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
    """A polygon read from a file: its vertices, its zones, and what of the file was used."""

    latlon_deg: NDArray[np.float64]
    """Vertices ``(n, 2)`` as (lat, lon) degrees, the closing repeat of the first removed."""
    source: str
    """Where the polygon came from, e.g. ``site.plan: geoFence.polygons[0]``."""
    unused: tuple[str, ...] = ()
    """What the file holds that is not used, grouped by kind (``ignored: 137 features (121
    LineString, 16 Point)``), each line naming the file."""
    zones: tuple[FileZone, ...] = ()
    """The file's no-fly zones (geofence exclusions, GeoJSON holes and no-fly features, KML
    inner boundaries), all of them."""
    used: tuple[str, ...] = ()
    """What was taken from the file: the area's part and vertex count, the zones by kind."""
    notes: tuple[str, ...] = ()
    """What was read but changed or not taken as it stands (a CRS transformed, a ``zone``
    property that is not a no-fly marker, a plan's breachReturn), each naming its place."""
    home: tuple[float, float, float] | None = None
    """A plan's ``plannedHomePosition`` (lat deg, lon deg, alt m AMSL), or None."""


def _read_bytes(path: Path, field: str) -> bytes:
    """An area file's bytes (regular files only, a bounded read): `safe_io.read_bounded`."""
    return read_bounded(path, field=field, max_bytes=MAX_AREA_FILE_BYTES)


def _read_json(path: Path, field: str) -> Any:
    text = decode_text(_read_bytes(path, field), field=field)  # a byte-order mark is dropped
    try:
        return load_json_bounded(text, field=field)
    except ConfigError as exc:
        raise ConfigError(field, f"{path.name}: {exc.reason}") from None


def _number(value: object) -> TypeGuard[int | float]:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _ring(points: Any, *, order: Literal["lonlat", "latlon"], where: str, field: str) -> NDArray[np.float64]:
    """A list of positions -> (n, 2) lat/lon array, closing vertex removed."""
    if not isinstance(points, list) or not points:
        raise ConfigError(field, f"{where}: expected a non-empty list of positions")
    out = []
    for k, p in enumerate(points):
        if not (isinstance(p, (list, tuple)) and len(p) >= 2 and all(_number(c) for c in p[:2])):
            raise ConfigError(
                field, f"{where}: vertex {k} is not a position of two finite numbers: {short_repr(p, limit=60)}"
            )
        a, b = float(p[0]), float(p[1])
        out.append((b, a) if order == "lonlat" else (a, b))
    arr = np.array(out, dtype=float)
    if len(arr) >= 2 and np.array_equal(arr[0], arr[-1]):
        arr = arr[:-1]
    return arr


class _Tally:
    """What a reader leaves out, counted by group and kind, for the grouped summary."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.groups: dict[str, Counter[str]] = {}
        self.reasons: dict[str, str] = {}

    def add(self, group: str, kind: str, *, reason: str = "") -> None:
        self.groups.setdefault(group, Counter())[kind] += 1
        if reason:
            self.reasons[group] = reason

    def lines(self) -> tuple[str, ...]:
        out = []
        for group, kinds in self.groups.items():
            total = sum(kinds.values())
            detail = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items(), key=lambda kv: (-kv[1], kv[0])))
            reason = f"; {self.reasons[group]}" if group in self.reasons else ""
            out.append(f"{self.name}: ignored: {total} {group} ({detail}){reason}")
        return tuple(out)


def _check_zone_count(n: int, *, what: str, where: str, field: str) -> None:
    """At most `MAX_AREA_HOLES` no-fly zones in one area (the planner's bound), counted before
    any of them is read: 10,000 holes are refused at once, not after 10,000 rings' checks."""
    if n > MAX_AREA_HOLES:
        raise ConfigError(field, f"{where}: {n} {what} (no-fly zones; at most {MAX_AREA_HOLES} in an area)")


def _text(value: object, limit: int = 40) -> str:
    """A file's label or kind as text for a summary line: a string as it stands (cut), anything
    else as `short_repr` (never ``str()`` of a value that may be a huge list)."""
    return value[:limit] if isinstance(value, str) else short_repr(value, limit=limit)


def _vertices(n: int) -> str:
    return f"{n} vertices"


def _zone_counts(zones: tuple[FileZone, ...] | list[FileZone]) -> str:
    kinds = Counter(z.kind for z in zones)
    return ", ".join(f"{n} {k}{'s' if n > 1 else ''}" for k, n in sorted(kinds.items()))


# --- GeoJSON ------------------------------------------------------------------------------------
def _geojson_crs(doc: dict[str, Any], *, path: Path, field: str) -> Any:
    """The pyproj Transformer to WGS84 of a legacy ``crs`` member, or None for WGS84 / none."""
    crs = doc.get("crs")
    if crs is None:
        return None
    if not isinstance(crs, dict) or crs.get("type") != "name":
        kind = crs.get("type") if isinstance(crs, dict) else None
        raise ConfigError(
            field,
            f"{path.name}: crs of type {short_repr(kind)} is not read; give the file in WGS84 "
            "(RFC 7946) or name its CRS ({'type': 'name', 'properties': {'name': 'EPSG:3857'}})",
        )
    props = crs.get("properties")
    name = props.get("name") if isinstance(props, dict) else None
    if not isinstance(name, str) or not _CRS_NAME.match(name.strip()):
        raise ConfigError(field, f"{path.name}: crs name {short_repr(name)} is not an EPSG code or an OGC URN")
    name = name.strip()
    if name in _WGS84_NAMES:
        return None
    from pyproj import CRS, Transformer
    from pyproj.exceptions import CRSError

    try:
        source = CRS.from_user_input(name)
    except CRSError:
        raise ConfigError(field, f"{path.name}: crs {short_repr(name)} is not a CRS pyproj knows") from None
    if source.to_epsg() == 4326 or source.equals(CRS.from_user_input("OGC:CRS84")):
        return None
    return name, Transformer.from_crs(source, "EPSG:4326", always_xy=True)


def _transform_ring(ring_latlon: NDArray[np.float64], crs: Any, *, where: str, field: str) -> NDArray[np.float64]:
    """A ring read as (y, x) of the file's CRS -> (lat, lon) WGS84; ConfigError for a vertex
    outside the CRS's domain."""
    if crs is None:
        return ring_latlon
    name, transformer = crs
    lon, lat = transformer.transform(ring_latlon[:, 1], ring_latlon[:, 0])
    out = np.column_stack([np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)])
    bad = np.flatnonzero(~np.isfinite(out).all(axis=1))
    if bad.size:
        raise ConfigError(field, f"{where}: vertex {int(bad[0])} has no WGS84 position in {name}")
    return out


def _geojson_polygon(
    geometry: Any, *, where: str, part: int | None, field: str, crs: Any
) -> tuple[NDArray[np.float64], tuple[FileZone, ...], str]:
    """(outer ring, holes as zones, where the ring is) of a Polygon or one part of a MultiPolygon."""
    if not isinstance(geometry, dict):
        raise ConfigError(field, f"{where}: expected a GeoJSON geometry object")
    kind = geometry.get("type")
    rings = geometry.get("coordinates")
    if kind == "MultiPolygon":
        if not isinstance(rings, list) or not rings:
            raise ConfigError(field, f"{where}: MultiPolygon without coordinates")
        if part is None and len(rings) > 1:
            raise ConfigError(
                "area.part",
                f"{where}: a MultiPolygon of {len(rings)} parts; give area.part (0 to {len(rings) - 1}) to pick one",
            )
        part = 0 if part is None else part
        if part >= len(rings):
            raise ConfigError(
                "area.part", f"{where}: a MultiPolygon of {len(rings)} part(s), part {part} is out of range"
            )
        where, rings = f"{where}.coordinates[{part}]", rings[part]
    elif kind == "Polygon":
        if part not in (None, 0):
            raise ConfigError("area.part", f"{where}: a Polygon has one part, part {part} is out of range")
        where = f"{where}.coordinates"
    else:
        raise ConfigError(field, f"{where}: geometry type {short_repr(kind)}; the area must be a Polygon")
    if not isinstance(rings, list) or not rings:
        raise ConfigError(field, f"{where}: Polygon without coordinates")

    _check_zone_count(len(rings) - 1, what="holes", where=where, field=field)

    def ring(k: int) -> NDArray[np.float64]:
        at = f"{where}[{k}]"
        return _transform_ring(_ring(rings[k], order="lonlat", where=at, field=field), crs, where=at, field=field)

    holes = tuple(
        FileZone(where=f"{where}[{k}]", kind="polygon", latlon_deg=ring(k)) for k in range(1, len(rings))
    )  # each hole a no-fly zone
    return ring(0), holes, f"{where}[0]"


def _geometry_kind(feature: Any) -> str:
    geometry = feature.get("geometry") if isinstance(feature, dict) else None
    if geometry is None:
        return "without geometry"
    kind = geometry.get("type") if isinstance(geometry, dict) else None
    return str(kind)[:40] if isinstance(kind, str) else "unreadable"


def read_geojson_area(
    path: str | Path, *, index: int | None = 0, part: int | None = None, field: str = "area.file"
) -> AreaPolygon:
    """The area polygon of a GeoJSON file (Polygon, MultiPolygon, Feature or FeatureCollection)."""
    path = Path(path)
    doc = _read_json(path, field)
    if not isinstance(doc, dict) or "type" not in doc:
        raise ConfigError(field, f"{path.name} is not a GeoJSON object (no 'type')")
    try:
        return _read_geojson_doc(doc, path=path, index=index, part=part, field=field)
    except ConfigError as exc:
        if exc.reason.startswith(path.name):
            raise
        raise ConfigError(exc.field, f"{path.name}: {exc.reason}") from None


def _read_geojson_doc(
    doc: dict[str, Any], *, path: Path, index: int | None, part: int | None, field: str
) -> AreaPolygon:
    crs = _geojson_crs(doc, path=path, field=field)
    kind = doc["type"]
    index = 0 if index is None else index
    tally = _Tally(path.name)
    notes: list[str] = []
    if crs is not None:
        notes.append(f"{path.name}: positions transformed from its crs {crs[0]} to WGS84 (pyproj)")
    if kind == "FeatureCollection":
        features = doc.get("features")
        if not isinstance(features, list):
            raise ConfigError(field, f"{path.name}: FeatureCollection without a features list")
        no_fly = []
        for k, f in enumerate(features):
            marked, note = _marked_no_fly(f, where=f"features[{k}]", path=path, field=field)
            if note:
                notes.append(note)
            if marked:
                no_fly.append((k, f))
        marked_ids = {k for k, _ in no_fly}
        polygons = [
            (k, f)
            for k, f in enumerate(features)
            if k not in marked_ids and _geometry_kind(f) in ("Polygon", "MultiPolygon")
        ]
        if not polygons:
            found = Counter(_geometry_kind(f) for f in features)
            raise ConfigError(
                field,
                f"{path.name}: no Polygon feature in the FeatureCollection"
                + (" other than its no-fly zones" if no_fly else "")
                + (f" ({', '.join(f'{n} {k}' for k, n in found.most_common())})" if found else " (no features)"),
            )
        if index >= len(polygons):
            raise ConfigError(
                "area.index", f"{path.name} has {len(polygons)} polygon feature(s), index {index} is out of range"
            )
        k, feature = polygons[index]
        _check_zone_count(len(no_fly), what="no-fly features", where="features", field=field)
        ring, holes, where = _geojson_polygon(
            feature["geometry"], where=f"features[{k}].geometry", part=part, field=field, crs=crs
        )
        _check_zone_count(
            len(holes) + len(no_fly),
            what=f"zones ({len(holes)} holes, {len(no_fly)} no-fly features)",
            where=f"features[{k}] and the no-fly features",
            field=field,
        )
        holes = holes + tuple(
            _no_fly_feature(f, where=f"features[{j}].geometry", field=field, crs=crs) for j, f in no_fly
        )
        for j, f in enumerate(features):
            if j == k or j in marked_ids:
                continue
            if _geometry_kind(f) in ("Polygon", "MultiPolygon"):
                tally.add("other polygon features", _geometry_kind(f), reason=f"area.index picks features[{k}]")
            else:
                tally.add("features", _geometry_kind(f), reason="only polygons are areas or zones")
        source = f"{path.name}: features[{k}]{_feature_name(feature)}"
        n_zone_features = len(no_fly)
    else:
        geometry = doc.get("geometry") if kind == "Feature" else doc
        base = "geometry" if kind == "Feature" else "(geometry)"
        ring, holes, where = _geojson_polygon(geometry, where=base, part=part, field=field, crs=crs)
        source = f"{path.name}: {where.removesuffix('.coordinates[0]').removesuffix('[0]')}"
        n_zone_features = 0
    used = [f"{path.name}: used: area {where} ({_vertices(len(ring))})"]
    if holes:
        n_holes = len(holes) - n_zone_features
        used.append(
            f"{path.name}: used: zones {len(holes)} ("
            + ", ".join(
                p
                for p in (
                    f"{n_holes} hole(s)" if n_holes else "",
                    f"{n_zone_features} no-fly feature(s)" if n_zone_features else "",
                )
                if p
            )
            + ")"
        )
    return AreaPolygon(
        latlon_deg=ring,
        source=source,
        unused=tally.lines(),
        zones=holes,
        used=tuple(used),
        notes=_grouped_notes(notes),
    )


def _grouped_notes(notes: list[str], *, keep: int = 3) -> tuple[str, ...]:
    """The notes, at most `keep` of one kind (the same text up to its place) and a count of the rest."""
    out: list[str] = []
    seen: Counter[str] = Counter()
    for note in notes:
        key = re.sub(r"\[\d+\]", "[]", note)
        seen[key] += 1
        if seen[key] <= keep:
            out.append(note)
    for key, n in seen.items():
        if n > keep:
            out.append(f"... and {n - keep} more like: {key}")
    return tuple(out)


def _marked_no_fly(feature: Any, *, where: str, path: Path, field: str) -> tuple[bool, str]:
    """(marked no-fly, note): a feature whose ``zone`` is one of `NO_FLY_VALUES`, or whose
    ``no_fly`` is true; a ``zone`` with another value is noted, not guessed at; ``no_fly`` with a
    value that is not a boolean is refused."""
    props = feature.get("properties") if isinstance(feature, dict) else None
    if not isinstance(props, dict):
        return False, ""
    if "no_fly" in props:
        value = props["no_fly"]
        if value is True:
            return True, ""
        if value is not False:
            raise ConfigError(
                field,
                f"{path.name}: {where}.properties.no_fly is {short_repr(value, limit=40)}; a no-fly zone is "
                "marked with no_fly: true (or false), and no other value is guessed at",
            )
    if "zone" in props:
        value = props["zone"]
        if isinstance(value, str) and value.strip().lower() in NO_FLY_VALUES:
            return True, ""
        return False, (
            f"{path.name}: {where}.properties.zone is {short_repr(value, limit=40)}, not a no-fly marker "
            f"(zone: {NO_FLY_VALUES[0]!r} marks one); the feature is read as an ordinary feature"
        )
    return False, ""


def _no_fly_feature(feature: dict[str, Any], *, where: str, field: str, crs: Any) -> FileZone:
    """A no-fly feature's polygon as a zone (a Polygon without holes: an island of free space
    inside a no-fly zone is not a shape the planner takes)."""
    geometry = feature.get("geometry")
    if not isinstance(geometry, dict) or geometry.get("type") != "Polygon":
        kind = geometry.get("type") if isinstance(geometry, dict) else None
        raise ConfigError(
            field,
            f"{where}: a no-fly feature must be a Polygon, got {short_repr(kind)} "
            "(split a MultiPolygon into one feature per part)",
        )
    rings = geometry.get("coordinates")
    if not isinstance(rings, list) or not rings:
        raise ConfigError(field, f"{where}: Polygon without coordinates")
    if len(rings) > 1:
        raise ConfigError(
            field, f"{where}: a no-fly zone with holes (free space inside a no-fly zone) is not supported"
        )
    at = f"{where}.coordinates[0]"
    ring = _transform_ring(_ring(rings[0], order="lonlat", where=at, field=field), crs, where=at, field=field)
    return FileZone(where=at, kind="polygon", latlon_deg=ring)


def _feature_name(feature: dict[str, Any]) -> str:
    props = feature.get("properties")
    name = props.get("name") if isinstance(props, dict) else None
    return f" {short_repr(name, limit=40)}" if name else ""


# --- QGroundControl plan ------------------------------------------------------------------------
def _check_plan_versions(doc: dict[str, Any], *, path: Path, field: str) -> None:
    """The plan's, its geofence's and its rally points' versions are ones QGroundControl writes."""
    parts = {"version": doc, "geoFence.version": doc.get("geoFence"), "rallyPoints.version": doc.get("rallyPoints")}
    for key, holder in parts.items():
        if not isinstance(holder, dict) or (key != "version" and "version" not in holder):
            continue
        value = holder.get("version")
        if not (_number(value) and value in PLAN_VERSIONS[key]):
            known = " or ".join(str(v) for v in PLAN_VERSIONS[key])
            raise ConfigError(
                field,
                f"{path.name}: {key} is {short_repr(value, limit=30)}; this reader knows QGroundControl "
                f"plan {key} {known} (what QGroundControl writes), not this one",
            )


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
    _check_plan_versions(doc, path=path, field=field)
    fences = _plan_fences(doc, path=path, field=field)
    surveys = _plan_surveys(doc, path=path, field=field)
    choice = polygon or ("geofence" if fences else "survey")
    found = fences if choice == "geofence" else surveys
    if not found:
        what = "inclusion geofence polygon or circle" if choice == "geofence" else "survey item with a polygon"
        raise ConfigError(field, f"{path.name} has no {what}" + _plan_contents(doc))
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
    used = [f"{path.name}: used: area {where} ({_vertices(len(ring))})"]
    if zones:
        used.append(f"{path.name}: used: zones {len(zones)} geofence exclusion(s) ({_zone_counts(zones)})")
    unused, notes, home = _plan_unused(doc, path=path, used=where, fences=fences, surveys=surveys)
    return AreaPolygon(
        latlon_deg=ring,
        source=f"{path.name}: {where}",
        unused=unused,
        zones=zones,
        used=tuple(used),
        notes=notes,
        home=home,
    )


def _plan_contents(doc: dict[str, Any]) -> str:
    """What a plan without an area holds, for the error: its mission items, fence and rally points."""
    mission = doc.get("mission")
    items = mission.get("items") if isinstance(mission, dict) else None
    n_items = len(items) if isinstance(items, list) else 0
    fence = doc.get("geoFence")
    n_fence = sum(
        len(fence.get(k) or []) if isinstance(fence, dict) and isinstance(fence.get(k), list) else 0
        for k in ("polygons", "circles")
    )
    return f" (it holds {n_items} mission item(s) and {n_fence} geofence exclusion region(s))"


def _plan_unused(
    doc: dict[str, Any], *, path: Path, used: str, fences: list[tuple[str, Any]], surveys: list[tuple[str, Any]]
) -> tuple[tuple[str, ...], tuple[str, ...], tuple[float, float, float] | None]:
    """(ignored lines, notes, home): what a plan holds beside the polygon used, grouped."""
    tally = _Tally(path.name)
    notes: list[str] = []
    for w, _ in (*fences, *surveys):
        if w != used:
            tally.add("other candidate areas", w.split("[")[0], reason=f"the area is {used}")
    rally = doc.get("rallyPoints")
    points = rally.get("points") if isinstance(rally, dict) else None
    for _ in points if isinstance(points, list) else []:
        tally.add("rally points", "rallyPoints.points", reason="a swarm holds or lands where it is")
    mission = doc.get("mission")
    items = mission.get("items") if isinstance(mission, dict) else None
    altitudes: list[float] = []
    for k, item in enumerate(items if isinstance(items, list) else []):
        if f"mission.items[{k}]" in used:
            continue
        kind = item.get("type") if isinstance(item, dict) else None
        if kind == "ComplexItem":
            kind = f"ComplexItem {_text(item.get('complexItemType', '?'), 20)}"
        tally.add("mission items", _text(kind), reason="swarmcover flies its own plan over the area")
        alt = item.get("Altitude") if isinstance(item, dict) else None
        if _number(alt):
            altitudes.append(float(alt))
    if altitudes:
        notes.append(
            f"{path.name}: mission item altitudes ({min(altitudes):g} to {max(altitudes):g} m) are not used: "
            "each swarm flies at its altitude_m above the origin"
        )
    fence = doc.get("geoFence")
    breach = fence.get("breachReturn") if isinstance(fence, dict) else None
    if isinstance(breach, list) and breach and any(_number(c) and c != 0 for c in breach):
        notes.append(
            f"{path.name}: geoFence.breachReturn {short_repr(breach, limit=60)} is not used: a vehicle "
            "that leaves the area is flown back in by the planner, and on a lost link it does what "
            "failsafe.offboard_loss_action says"
        )
    home = mission.get("plannedHomePosition") if isinstance(mission, dict) else None
    home_point: tuple[float, float, float] | None = None
    if isinstance(home, list) and len(home) >= 2 and all(_number(c) for c in home[:2]):
        alt = float(home[2]) if len(home) >= 3 and _number(home[2]) else 0.0
        if not (home[0] == 0 and home[1] == 0):  # QGroundControl writes 0, 0 when it has no home
            home_point = (float(home[0]), float(home[1]), alt)
    return tally.lines(), tuple(notes), home_point


def _plan_circle(item: Any, *, where: str, path: Path, field: str) -> tuple[NDArray[np.float64], float]:
    """A geofence circle item -> (centre (1, 2) lat/lon degrees, radius metres)."""
    circle = item.get("circle") if isinstance(item, dict) else None
    center = circle.get("center") if isinstance(circle, dict) else None
    radius = circle.get("radius") if isinstance(circle, dict) else None
    if not (isinstance(center, list) and len(center) >= 2 and all(_number(c) for c in center[:2])):
        raise ConfigError(
            field, f"{path.name}: {where}.circle.center: expected [lat, lon], got {short_repr(center, limit=60)}"
        )
    if not (_number(radius) and radius > 0.0):
        raise ConfigError(
            field,
            f"{path.name}: {where}.circle.radius: expected a positive number of metres, got {short_repr(radius)}",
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
    circles = fence.get("circles")
    n_exclusions = sum(
        isinstance(item, dict) and item.get("inclusion", True) is False
        for items in (polygons, circles)
        for item in (items if isinstance(items, list) else [])
    )
    _check_zone_count(n_exclusions, what="exclusion polygons and circles", where=f"{path.name}: geoFence", field=field)
    for k, item in enumerate(polygons if isinstance(polygons, list) else []):
        if isinstance(item, dict) and item.get("inclusion", True) is False:
            where = f"geoFence.polygons[{k}]"
            ring = _ring(item.get("polygon"), order="latlon", where=f"{path.name}: {where}.polygon", field=field)
            zones.append(FileZone(where=where, kind="polygon", latlon_deg=ring))
    for k, item in enumerate(circles if isinstance(circles, list) else []):
        if isinstance(item, dict) and item.get("inclusion", True) is False:
            where = f"geoFence.circles[{k}]"
            centre, radius = _plan_circle(item, where=where, path=path, field=field)
            zones.append(FileZone(where=where, kind="circle", latlon_deg=centre, radius_m=radius))
    return tuple(zones)


def _survey_inside_fence(
    ring: NDArray[np.float64], fences: list[tuple[str, Any]], *, where: str, path: Path, field: str
) -> None:
    """A survey polygon flown inside a plan whose inclusion fence it leaves would cross the fence
    (the fence's exclusions are another matter: they are clipped to the survey, or ignored)."""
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
        complex_type = item.get("complexItemType", "")
        if not (isinstance(complex_type, str) and complex_type.lower() == "survey"):
            continue
        if "polygon" in item:
            found.append((f"mission.items[{k}].polygon", item["polygon"]))
        elif isinstance(item.get("TransectStyleComplexItem"), dict) and "polygon" in item["TransectStyleComplexItem"]:
            found.append(
                (f"mission.items[{k}].TransectStyleComplexItem.polygon", item["TransectStyleComplexItem"]["polygon"])
            )
    return found


# --- dispatch -----------------------------------------------------------------------------------
def read_area_file(
    path: str | Path,
    *,
    polygon: Literal["geofence", "survey"] | None = None,
    index: int | None = None,
    part: int | None = None,
    field: str = "area.file",
) -> AreaPolygon:
    """Read an area file, choosing the reader by extension (.plan, .geojson / .json, .kml, .kmz)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".plan":
        if part is not None:
            raise ConfigError("area.part", "applies to GeoJSON MultiPolygons and KML MultiGeometries, not .plan files")
        return read_plan_area(path, polygon=polygon, index=index, field=field)
    if suffix in (".geojson", ".json", ".kml", ".kmz"):
        if polygon is not None:
            raise ConfigError("area.polygon", "applies to .plan files only")
        if suffix in (".kml", ".kmz"):
            return read_kml_area(path, index=index, part=part, field=field)
        return read_geojson_area(path, index=index, part=part, field=field)
    raise ConfigError(
        field, f"unknown area file type {short_repr(suffix or '(none)')}; use .geojson, .json, .kml, .kmz or .plan"
    )


# --- KML and KMZ --------------------------------------------------------------------------------
def _kmz_member(data: bytes, *, path: Path, field: str, tally: _Tally) -> tuple[bytes, str]:
    """(bytes, name) of a KMZ's ``doc.kml`` (or else its first ``.kml``), decompressed with a bound
    on what is actually inflated: the archive's declared sizes are never trusted."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = archive.infolist()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, EOFError) as exc:
        raise ConfigError(field, f"{path.name} is not a KMZ (zip) archive ({type(exc).__name__})") from None
    kml_infos = [i for i in infos if i.filename.lower().endswith(".kml") and not i.is_dir()]
    if not kml_infos:
        raise ConfigError(field, f"{path.name}: the KMZ holds no .kml file ({len(infos)} member(s))")
    chosen = next((i for i in kml_infos if i.filename.lower() == "doc.kml"), kml_infos[0])
    if chosen.flag_bits & 0x1:
        raise ConfigError(field, f"{path.name}: {chosen.filename} is encrypted")
    for info in infos:
        if info is not chosen and not info.is_dir():
            suffix = Path(info.filename).suffix.lower() or "(no suffix)"
            tally.add("KMZ members", suffix, reason=f"the area is read from {chosen.filename}")
    chunks: list[bytes] = []
    total = 0
    try:
        with archive.open(chosen) as member:
            while True:
                chunk = member.read(1 << 20)
                if not chunk:
                    break
                total += len(chunk)
                if total > MAX_KMZ_UNCOMPRESSED_BYTES:
                    raise ConfigError(
                        field,
                        f"{path.name}: {chosen.filename} inflates to more than "
                        f"{MAX_KMZ_UNCOMPRESSED_BYTES // (1 << 20)} MiB; refused (a zip bomb, or not an area)",
                    )
                chunks.append(chunk)
    except (zipfile.BadZipFile, NotImplementedError, RuntimeError, EOFError, OSError, ValueError) as exc:
        raise ConfigError(
            field, f"{path.name}: {chosen.filename} cannot be decompressed ({type(exc).__name__})"
        ) from None
    return b"".join(chunks), chosen.filename


def _kml_document(data: bytes, *, name: str, field: str) -> Any:
    """The fastkml document of KML bytes, after defusedxml refused any DTD or entity."""
    import defusedxml.ElementTree as safe_xml
    from defusedxml import DefusedXmlException
    from fastkml import kml

    try:
        root = safe_xml.fromstring(data, forbid_dtd=True)
    except DefusedXmlException as exc:
        raise ConfigError(
            field,
            f"{name}: refused, the XML declares a DTD or entities ({type(exc).__name__}); a KML area needs neither",
        ) from None
    except safe_xml.ParseError as exc:
        raise ConfigError(field, f"{name} is not well-formed XML ({str(exc)[:120]})") from None
    tag = str(root.tag)
    ns, _, local = tag[1:].partition("}") if tag.startswith("{") else ("", "", tag)
    if local != "kml":
        raise ConfigError(field, f"{name}: the root element is <{local[:40]}>, not <kml>")
    if ns not in KML_NAMESPACES:
        raise ConfigError(
            field,
            f"{name}: KML namespace {short_repr(ns)} is not one this reader knows "
            f"({', '.join(repr(n) for n in KML_NAMESPACES if n)})",
        )
    braced = f"{{{ns}}}" if ns else ""
    try:
        return kml.KML.from_string(data, ns=braced, name_spaces={"kml": braced})  # type: ignore[arg-type]  # bytes keep the file's own encoding declaration
    except Exception as exc:  # fastkml raises several kinds for a malformed document
        text = " ".join(str(exc)[:100_000].split())  # fastkml may quote a whole element
        bad = _bad_kml_vertex(text)
        if bad is not None:
            raise ConfigError(field, f"{name}: {bad}") from None
        raise ConfigError(
            field, f"{name} is not a KML document fastkml reads ({type(exc).__name__}: {text[:160]})"
        ) from None


_KML_COORDINATES = re.compile(r"Invalid coordinates in '<coordinates[^>]*>(.*?)</coordinates>'")


def _bad_kml_vertex(message: str) -> str | None:
    """fastkml's "Invalid coordinates" error as the vertex it is about, or None for another error."""
    match = _KML_COORDINATES.search(message[:100_000])
    if match is None:
        return None
    for k, token in enumerate(match.group(1).split()):
        try:
            values = [float(v) for v in token.split(",")]
        except ValueError:
            values = []
        if len(values) < 2 or not all(math.isfinite(v) for v in values[:2]):
            return f"a <coordinates> vertex {k} is not a position of two finite numbers: {short_repr(token, limit=60)}"
    return f"a <coordinates> element fastkml cannot read ({short_repr(match.group(1), limit=80)})"


def _kml_polygons(geometry: Any) -> list[Any]:
    """The Polygons of a Placemark's geometry with an outer boundary: itself, or those inside a
    (nested) MultiGeometry (an empty ``<Polygon/>`` is no candidate, and is counted as ignored)."""
    kind = type(geometry).__name__
    if kind == "Polygon":
        ring = getattr(getattr(geometry, "outer_boundary", None), "kml_geometry", None)
        return [geometry] if getattr(getattr(ring, "kml_coordinates", None), "coords", None) else []
    if kind == "MultiGeometry":
        found: list[Any] = []
        seen: set[tuple[Any, ...]] = set()
        for p in (p for g in getattr(geometry, "kml_geometries", None) or [] for p in _kml_polygons(g)):
            # fastkml 1.4 lists a MultiGeometry's children twice in a document without a namespace.
            key = tuple(p.outer_boundary.kml_geometry.kml_coordinates.coords)
            if key not in seen:
                seen.add(key)
                found.append(p)
        return found
    return []


def _kml_kind(geometry: Any) -> str:
    if geometry is None:
        return "no geometry read"
    kind = type(geometry).__name__
    if kind == "Polygon" and not _kml_polygons(geometry):
        return "empty Polygon"
    if kind == "MultiGeometry":
        inner = Counter(type(g).__name__ for g in getattr(geometry, "kml_geometries", None) or [])
        return "MultiGeometry of " + (", ".join(f"{n} {k}" for k, n in sorted(inner.items())) or "nothing")
    return kind


def _kml_ring(boundary: Any, *, at: str, field: str) -> NDArray[np.float64]:
    ring = getattr(boundary, "kml_geometry", None)
    coords = getattr(getattr(ring, "kml_coordinates", None), "coords", None)
    if not coords:
        raise ConfigError(field, f"{at}: a boundary without coordinates")
    return _ring([list(c) for c in coords], order="lonlat", where=at, field=field)


def read_kml_area(
    path: str | Path, *, index: int | None = 0, part: int | None = None, field: str = "area.file"
) -> AreaPolygon:
    """The area polygon of a KML or KMZ file (see the module docstring)."""
    path = Path(path)
    tally = _Tally(path.name)
    data = _read_bytes(path, field)
    name = path.name
    if path.suffix.lower() == ".kmz":
        data, member = _kmz_member(data, path=path, field=field, tally=tally)
        name = f"{path.name}!{member}"
    try:
        return _read_kml_doc(
            _kml_document(data, name=name, field=field), name=name, index=index, part=part, field=field, tally=tally
        )
    except ConfigError as exc:
        if exc.reason.startswith(path.name):
            raise
        raise ConfigError(exc.field, f"{name}: {exc.reason}") from None


def _read_kml_doc(
    doc: Any, *, name: str, index: int | None, part: int | None, field: str, tally: _Tally
) -> AreaPolygon:
    placemarks: list[tuple[str, Any]] = []

    def walk(node: Any, where: str, depth: int) -> None:
        if depth > 64:  # fastkml has built the tree already; this only bounds our own recursion
            raise ConfigError(field, f"{name}: Documents and Folders nested deeper than 64")
        for k, child in enumerate(getattr(node, "features", None) or []):
            here = f"{where}/{type(child).__name__}[{k}]"
            if type(child).__name__ == "Placemark":
                placemarks.append((here, child))
            walk(child, here, depth + 1)

    walk(doc, "kml", 0)
    polygons = [(w, p, _kml_polygons(getattr(p, "kml_geometry", None))) for w, p in placemarks]
    polygons = [(w, p, polys) for w, p, polys in polygons if polys]
    if not polygons:
        found = Counter(_kml_kind(getattr(p, "kml_geometry", None)) for _, p in placemarks)
        raise ConfigError(
            field,
            f"{name}: no Placemark with a Polygon"
            + (f" ({', '.join(f'{n} {k}' for k, n in found.most_common())})" if found else " (no Placemarks)"),
        )
    index = 0 if index is None else index
    if index >= len(polygons):
        raise ConfigError(
            "area.index", f"{name} has {len(polygons)} Polygon placemark(s), index {index} is out of range"
        )
    where, chosen, parts = polygons[index]
    if part is None and len(parts) > 1:
        raise ConfigError(
            "area.part",
            f"{name}: {where} is a MultiGeometry of {len(parts)} polygons; give area.part (0 to {len(parts) - 1})",
        )
    part = 0 if part is None else part
    if part >= len(parts):
        raise ConfigError("area.part", f"{name}: {where} has {len(parts)} polygon(s), part {part} is out of range")
    geometry = parts[part]
    if len(parts) > 1 or type(getattr(chosen, "kml_geometry", None)).__name__ == "MultiGeometry":
        where = f"{where}/MultiGeometry/Polygon[{part}]"
    outer = _kml_ring(getattr(geometry, "outer_boundary", None), at=f"{where}/outerBoundaryIs", field=field)
    inner_boundaries = getattr(geometry, "inner_boundaries", None) or []
    _check_zone_count(len(inner_boundaries), what="inner boundaries", where=where, field=field)
    zones = tuple(
        FileZone(
            where=f"{where}/innerBoundaryIs[{k}]",
            kind="polygon",
            latlon_deg=_kml_ring(inner, at=f"{where}/innerBoundaryIs[{k}]", field=field),
        )
        for k, inner in enumerate(inner_boundaries)
    )
    for _, p in placemarks:
        if p is not chosen:
            kind = _kml_kind(getattr(p, "kml_geometry", None))
            group = "other Polygon placemarks" if _kml_polygons(getattr(p, "kml_geometry", None)) else "Placemarks"
            reason = (
                f"area.index picks {where.split('/MultiGeometry')[0]}"
                if group != "Placemarks"
                else "only polygons are areas"
            )
            tally.add(group, kind, reason=reason)
    for k in range(len(parts)):
        if k != part:
            tally.add("other MultiGeometry parts", "Polygon", reason=f"area.part picks part {part}")
    label = f" {short_repr(chosen.name, limit=40)}" if getattr(chosen, "name", None) else ""
    used = [f"{name}: used: area {where}{label} ({_vertices(len(outer))})"]
    if zones:
        used.append(f"{name}: used: zones {len(zones)} inner boundar{'y' if len(zones) == 1 else 'ies'}")
    return AreaPolygon(
        latlon_deg=outer, source=f"{name}: {where}{label}", unused=tally.lines(), zones=zones, used=tuple(used)
    )
