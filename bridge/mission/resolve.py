"""Turn a validated `Mission` into a `MissionPlan`: planner inputs in the mission ENU frame.

`resolve_mission` reads the area (inline or from a GeoJSON / .plan file), fixes the mission
frame (the given origin, or the area's centroid for a geographic area, or none for a purely
local mission), converts every geodetic coordinate to ENU metres, fills in the PX4 SITL
connection defaults, and runs every semantic check of `bridge.mission.checks`. All problems
found are raised together as one `MissionErrors` (a ConfigError), each naming its field.
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from numpy.typing import NDArray

from bridge.errors import ConfigError, GeographyError
from bridge.mission import checks
from bridge.mission.areafiles import FileZone, read_area_file
from bridge.mission.geo import GeodeticPoint, MissionFrame, geodetic_centroid
from bridge.mission.loading import MissionErrors, load_mission
from bridge.mission.schema import DensityMapSpec, FaultSpec, Mission, SitlSpec

if TYPE_CHECKING:
    from planner.algorithm import AvoidanceParams, SwarmParams
    from planner.area import ConvexArea
    from planner.density import Density
    from planner.freespace import FreeSpace

__all__ = [
    "PX4_SITL_BASE_PORT",
    "VehiclePlan",
    "ZonePlan",
    "SwarmPlan",
    "MissionPlan",
    "resolve_mission",
    "load_and_resolve",
]

#: PX4 multi-vehicle SITL: vehicle i sends to UDP 14540+i, where the offboard client listens.
PX4_SITL_BASE_PORT = 14540
#: Default ICAO addresses: ``SITL_ICAO_BASE + system_id`` (the built-in simulator's convention,
#: `sitl/adsb.py`; 32-bit, so never a real aircraft's 24-bit address).
SITL_ICAO_BASE = 0xC0FFEE00


def _frozen(a: Any) -> NDArray[np.float64]:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class VehiclePlan:
    """One vehicle of a resolved mission."""

    swarm: str
    """Name of the vehicle's swarm."""
    index: int
    """Index of the vehicle inside its swarm."""
    global_index: int
    """Index over the whole mission, swarm by swarm (PX4 SITL's instance number)."""
    start_enu_m: NDArray[np.float64]
    """Where the simulator spawns it, mission ENU metres (2,)."""
    url: str
    """pymavlink connection string."""
    system_id: int
    """MAVLink system id."""
    port: int | None
    """UDP/TCP port of `url` (None for a serial link)."""
    faults: dict[str, Any]
    """Simulator fault knobs set for this vehicle (the mission's defaults, then its own)."""
    icao_address: int = 0
    """ICAO address of its traffic reports (default ``SITL_ICAO_BASE + system_id``)."""


@dataclass(frozen=True)
class ZonePlan:
    """One no-fly zone of a resolved mission, mission ENU metres."""

    source: str
    """Where it came from: ``area.exclusions[k]`` (or the file and its part)."""
    field: str
    """The mission field its errors name (``area.exclusions[k].radius_m``, ``area.file``)."""
    kind: str
    """``polygon`` or ``circle``."""
    vertices_enu_m: NDArray[np.float64] | None
    """A polygon's ring (k, 2), ENU metres; None for a circle."""
    centre_enu_m: NDArray[np.float64] | None = None
    """A circle's centre (2,), ENU metres; None for a polygon."""
    radius_m: float | None = None
    """A circle's radius, metres; None for a polygon."""

    @property
    def ring_enu_m(self) -> NDArray[np.float64]:
        """A polygon's ring (k, 2), ENU metres; ValueError for a circle."""
        if self.vertices_enu_m is None:
            raise ValueError(f"{self.source} is a {self.kind}, it has no ring")
        return self.vertices_enu_m

    @property
    def circle_enu_m(self) -> tuple[NDArray[np.float64], float]:
        """A circle's (centre (2,) ENU metres, radius metres); ValueError for a polygon."""
        if self.centre_enu_m is None or self.radius_m is None:
            raise ValueError(f"{self.source} is a {self.kind}, not a circle")
        return self.centre_enu_m, self.radius_m

    @property
    def polygon(self) -> shapely.Polygon:
        """The zone as the planner sees it (a circle: its circumscribed polygon, which contains it)."""
        if self.kind == "circle":
            from planner.freespace import circle_polygon

            assert self.centre_enu_m is not None and self.radius_m is not None
            return shapely.Polygon(circle_polygon(self.centre_enu_m, self.radius_m))
        return shapely.Polygon(self.vertices_enu_m)

    @property
    def prefix(self) -> str:
        """What an error on `field` says first: the zone's place in a file (nothing for YAML)."""
        return f"{self.source}: " if self.field == "area.file" else ""

    @property
    def area_m2(self) -> float:
        """The zone's area, m^2 (a circle's exact pi r^2)."""
        if self.kind == "circle":
            assert self.radius_m is not None
            return float(np.pi * self.radius_m * self.radius_m)
        return float(self.polygon.area)

    def distance_m(self, point_enu_m: NDArray[np.float64]) -> float:
        """Distance of a point to the zone, metres (0 inside it; a circle's exact distance)."""
        if self.kind == "circle":
            assert self.centre_enu_m is not None and self.radius_m is not None
            return max(0.0, float(np.linalg.norm(np.asarray(point_enu_m) - self.centre_enu_m)) - self.radius_m)
        return float(self.polygon.distance(shapely.Point(point_enu_m)))


@dataclass(frozen=True)
class SwarmPlan:
    """One swarm of a resolved mission."""

    params: SwarmParams
    """The planner's view of the swarm (name, radius, speed, gain, margin)."""
    starts_enu_m: NDArray[np.float64]
    """Start positions (n, 2), mission ENU metres."""
    vehicles: tuple[VehiclePlan, ...]
    altitude_m: float
    """Flight altitude above the origin, metres."""
    start_region_enu_m: NDArray[np.float64] | None
    """Monte Carlo start polygon (k, 2), mission ENU metres, or None."""
    observe: tuple[str, ...]
    """Read-only MAVLink feeds this swarm may watch for traffic."""

    @property
    def name(self) -> str:
        """The swarm's name."""
        return self.params.name

    @property
    def urls(self) -> tuple[str, ...]:
        """Connection strings of the swarm's vehicles."""
        return tuple(v.url for v in self.vehicles)

    @property
    def system_ids(self) -> tuple[int, ...]:
        """MAVLink system ids of the swarm's vehicles."""
        return tuple(v.system_id for v in self.vehicles)

    @property
    def ports(self) -> tuple[int | None, ...]:
        """Ports of the swarm's vehicles' URLs (None for serial links)."""
        return tuple(v.port for v in self.vehicles)


@dataclass(frozen=True)
class MissionPlan:
    """A mission resolved into planner inputs, in the mission's ENU frame (metres)."""

    name: str
    mission: Mission
    """The validated file it came from."""
    base_dir: Path
    """Directory relative file names were resolved against."""
    area: ConvexArea
    """The coverage area, ENU metres."""
    area_source: str
    """Where the area came from (inline key, or the file and polygon)."""
    origin: GeodeticPoint | None
    """Geodetic origin of the ENU frame; None for a purely local (enu_m) mission."""
    origin_given: bool
    """Whether the origin is the file's own (False: derived from the area's centroid)."""
    frame: MissionFrame | None
    """The ENU frame at `origin` (None for a local mission)."""
    density: Density
    swarms: tuple[SwarmPlan, ...]
    avoidance: AvoidanceParams
    dt_s: float
    """Planner step, seconds."""
    rate_hz: float
    """Setpoint rate when flying, Hz."""
    max_steps: int
    """Step limit of offline runs."""
    sitl: dict[str, Any]
    """Simulator knobs set in the mission (plain data; empty if none)."""
    signing_key_hex: str | None = dc_field(default=None, repr=False)
    """MAVLink 2 signing key (64 hex digits) read from `signing.key_file`, or None."""
    signing_required: bool = False
    """Whether unsigned traffic must be refused (`signing.require`)."""
    warnings: tuple[str, ...] = ()
    """Parts of the mission's files that are not used, each naming its place (shown by
    `validate` and logged by `fly` and `demo`)."""
    free_space: FreeSpace | None = None
    """The free space F (the area minus its no-fly zones, or a non-convex area), ENU metres;
    None for a convex area without zones (then `area` is all there is). With F, `area` is the
    convex hull of F's outer ring, where the planner cuts its Voronoi cells."""
    zones: tuple[ZonePlan, ...] = ()
    """Every no-fly zone F leaves out, in the order of `free_space`'s holes."""

    @property
    def swarm_params(self) -> tuple[SwarmParams, ...]:
        """Every swarm's planner parameters, in mission order."""
        return tuple(s.params for s in self.swarms)

    @property
    def starts_enu_m(self) -> tuple[NDArray[np.float64], ...]:
        """Every swarm's start positions, one (n_s, 2) array each."""
        return tuple(s.starts_enu_m for s in self.swarms)

    @property
    def vehicles(self) -> tuple[VehiclePlan, ...]:
        """Every vehicle, swarm by swarm."""
        return tuple(v for s in self.swarms for v in s.vehicles)

    def refuse_zones_in_flight(self, purpose: str = "fly") -> None:
        """ConfigError when the mission has no-fly zones or a non-convex area, for the flight
        entry points written for convex areas only (the fault campaigns generate their own
        convex missions; this is their catch-all). `fly` and `demo` fly in F."""
        if self.free_space is None:
            return
        file_zone = next((z for z in self.zones if z.field == "area.file"), None)
        if file_zone is not None or (not self.zones and self.mission.area.file is not None):
            field = "area.file"
        elif self.zones:
            field = "area.exclusions"
        else:
            field = "area.enu_m" if self.mission.area.enu_m is not None else "area.latlon_deg"
        what = f"{len(self.zones)} no-fly zone(s)" if self.zones else "a non-convex area"
        raise ConfigError(
            field,
            f"the mission has {what}: {purpose} with no-fly zones or a non-convex area is not "
            "supported (its cases are written for convex areas); `fly`, `demo`, `simulate` and "
            "`montecarlo` handle them",
        )

    def require_frame(self, purpose: str = "fly") -> MissionFrame:
        """The geodetic mission frame; ConfigError naming `origin` for a purely local mission."""
        if self.frame is None:
            raise ConfigError(
                "origin",
                f"a mission in enu_m needs an origin (lat_deg, lon_deg, alt_amsl_m) to {purpose}",
            )
        return self.frame

    def swarm(self, name: str) -> SwarmPlan:
        """The swarm called `name`; ConfigError if there is none."""
        for s in self.swarms:
            if s.name == name:
                return s
        raise ConfigError("--swarm", f"no swarm {name!r} in the mission (swarms: {', '.join(s.name for s in self.swarms)})")


class _Collector:
    """Gathers (field, reason) pairs so one run reports every problem it can."""

    def __init__(self) -> None:
        self.errors: list[ConfigError] = []
        self.warnings: list[str] = []
        """Things the mission file holds that are not used (said, never dropped silently)."""

    def add(self, field: str, reason: str) -> None:
        self.errors.append(ConfigError(field, reason))

    def __bool__(self) -> bool:
        return bool(self.errors)


def _area_latlon_or_enu(
    mission: Mission, base_dir: Path, errs: _Collector, file_zones: list[FileZone]
) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None, str, str]:
    """(latlon (n,2) or None, enu (n,2) or None, source text, field of the vertices); the
    file's no-fly zones are appended to `file_zones`."""
    spec = mission.area
    if spec.enu_m is not None:
        return None, np.array(spec.enu_m, dtype=float), "area.enu_m", "area.enu_m"
    if spec.latlon_deg is not None:
        return np.array(spec.latlon_deg, dtype=float), None, "area.latlon_deg", "area.latlon_deg"
    assert spec.file is not None
    path = Path(spec.file)
    if not path.is_absolute():
        path = base_dir / path
    try:
        poly = read_area_file(path, polygon=spec.polygon, index=spec.index, field="area.file")
    except ConfigError as exc:
        errs.add(exc.field, exc.reason)
        return None, None, str(path), "area.file"
    errs.warnings.extend(f"area.file: {note}" for note in poly.unused)
    file_zones.extend(poly.zones)
    return poly.latlon_deg, None, poly.source, "area.file"


def _check_latlon_points(
    points: NDArray[np.float64], field: str, errs: _Collector, *, file_kind: str | None = None
) -> bool:
    """Range-check [lat, lon] points; True if all are in range.

    Inline points are reported one field each (``area.latlon_deg[2]``); points read from a
    file are reported on ``area.file``, naming the vertex and the file format's order.
    """
    hints = {
        None: "this looks like [lon, lat] order (latlon_deg takes [lat, lon])",
        "geojson": "the file looks like [lat, lon] order (GeoJSON positions are [lon, lat])",
        "plan": "the file looks like [lon, lat] order (.plan points are [lat, lon])",
        "kml": "the file looks like lat,lon order (KML coordinates are lon,lat[,alt])",
    }
    ok = True
    for k, (lat, lon) in enumerate(points):
        problem = checks.latlon_range_problem(float(lat), float(lon), swap_hint=hints[file_kind])
        if problem is not None:
            if file_kind is None:
                errs.add(f"{field}[{k}]", problem)
            else:
                errs.add(field, f"vertex {k}: {problem}")
            ok = False
    return ok


def _file_kind(name: str) -> str:
    """Which coordinate order an area file's format has (for the swap hint): plan, kml or geojson."""
    suffix = Path(name).suffix.lower()
    return {".plan": "plan", ".kml": "kml"}.get(suffix, "geojson")


def _closing_vertex_dropped(v: NDArray[np.float64]) -> NDArray[np.float64]:
    if len(v) >= 2 and np.array_equal(v[0], v[-1]):
        return v[:-1]
    return v


def _build_frame(
    mission: Mission, area_latlon: NDArray[np.float64] | None, errs: _Collector
) -> tuple[MissionFrame | None, bool]:
    if mission.origin is not None:
        o = mission.origin
        return MissionFrame.at(o.lat_deg, o.lon_deg, o.alt_amsl_m), True
    if area_latlon is not None and len(area_latlon) >= 1:
        try:
            return MissionFrame(geodetic_centroid(area_latlon)), False
        except (GeographyError, ValueError) as exc:
            errs.add("area", f"no centroid for the origin: {exc}")
    return None, False


def _site_distance_checks(
    points: NDArray[np.float64], field: str, frame: MissionFrame, origin_given: bool, errs: _Collector,
    *, per_point: bool = True,
) -> bool:
    ok = True
    o = frame.origin
    for k, (lat, lon) in enumerate(points):
        problem = checks.swap_or_distance_problem(
            (float(lat), float(lon)), (o.lat_deg, o.lon_deg), origin_given=origin_given
        )
        if problem is not None:
            errs.add(f"{field}[{k}]" if per_point else field, problem)
            ok = False
            if not per_point:
                break
    return ok


def _area(
    mission: Mission, base_dir: Path, errs: _Collector, file_zones: list[FileZone]
) -> tuple[NDArray[np.float64] | None, str, MissionFrame | None, bool, NDArray[np.float64] | None]:
    """(area ENU vertices or None if unusable, source, frame, origin_given, latlon vertices)."""
    latlon, enu, source, field = _area_latlon_or_enu(mission, base_dir, errs, file_zones)
    from_file = mission.area.file is not None
    if latlon is not None:
        latlon = _closing_vertex_dropped(latlon)
        file_kind = None
        if from_file:
            file_kind = _file_kind(mission.area.file or "")
        if not _check_latlon_points(latlon, field, errs, file_kind=file_kind):
            return None, source, _build_frame(mission, None, errs)[0], mission.origin is not None, None
    frame, origin_given = _build_frame(mission, latlon, errs)
    if latlon is not None:
        if frame is None:
            return None, source, None, False, None
        if not _site_distance_checks(latlon, field, frame, origin_given, errs, per_point=not from_file):
            return None, source, frame, origin_given, latlon
        enu = frame.latlon_to_enu(latlon)
    if enu is None:
        return None, source, frame, origin_given, latlon
    enu = _closing_vertex_dropped(enu)
    what = "area" if not from_file else f"area ({source})"
    # A non-convex area is not an error: it becomes the outer ring of a free space.
    problems = checks.polygon_problems(enu, what=what)
    for p in problems:
        errs.add(field, p)
    return (None if problems else enu), source, frame, origin_given, latlon


def _build_area(vertices: NDArray[np.float64], errs: _Collector) -> ConvexArea | None:
    from planner.area import ConvexArea
    from planner.errors import AreaError

    try:
        return ConvexArea.from_vertices(vertices, convexity_tol_m=checks.CONVEXITY_TOL_M)
    except AreaError as exc:
        errs.add("area", str(exc))
        return None


def _starts(
    mission: Mission, frame: MissionFrame | None, origin_given: bool, errs: _Collector
) -> list[list[NDArray[np.float64] | None]]:
    out: list[list[NDArray[np.float64] | None]] = []
    for s, swarm in enumerate(mission.swarms):
        row: list[NDArray[np.float64] | None] = []
        for v, vehicle in enumerate(swarm.vehicles):
            base = f"swarms[{s}].vehicles[{v}]"
            if vehicle.start_enu_m is not None:
                row.append(np.array(vehicle.start_enu_m, dtype=float))
                continue
            assert vehicle.start_latlon_deg is not None
            lat, lon = vehicle.start_latlon_deg
            field = f"{base}.start_latlon_deg"
            problem = checks.latlon_range_problem(
                lat, lon, swap_hint="this looks like [lon, lat] order (start_latlon_deg takes [lat, lon])"
            )
            if problem is not None:
                errs.add(field, problem)
                row.append(None)
                continue
            if frame is None:
                if mission.area.enu_m is not None:  # else the area's own error says it all
                    errs.add(field, "a geodetic start needs a geodetic mission: give origin (or the area in latlon_deg or a file)")
                row.append(None)
                continue
            problem = checks.swap_or_distance_problem(
                (lat, lon), (frame.origin.lat_deg, frame.origin.lon_deg), origin_given=True
            )
            if problem is not None:
                errs.add(field, problem)
                row.append(None)
                continue
            row.append(frame.latlon_to_enu([[lat, lon]])[0])
        out.append(row)
    return out


def _check_starts_in_area(
    mission: Mission, starts: list[list[NDArray[np.float64] | None]], area: ConvexArea, errs: _Collector
) -> None:
    labelled = []
    for s, swarm in enumerate(mission.swarms):
        for v, p in enumerate(starts[s]):
            if p is None:
                continue
            key = "start_enu_m" if swarm.vehicles[v].start_enu_m is not None else "start_latlon_deg"
            field = f"swarms[{s}].vehicles[{v}].{key}"
            dist = float(area.boundary_distance_m(p))
            if dist < -1e-9:
                errs.add(field, f"start ({p[0]:.3f}, {p[1]:.3f}) m is outside the area by {-dist:.3f} m")
            labelled.append((field, f"{swarm.name}[{v}]", p, swarm.radius_m))
    # One report per vehicle (its first overlap with an earlier one), not one per pair.
    for b in range(1, len(labelled)):
        fb, lb, pb, rb = labelled[b]
        for a in range(b):
            fa, la, pa, ra = labelled[a]
            d = float(np.linalg.norm(pa - pb))
            if d < ra + rb - 1e-9:
                errs.add(
                    fb,
                    f"{lb}'s disc overlaps {la}'s at the start: centres {d:.3f} m apart, "
                    f"radii sum {ra + rb:.3f} m",
                )
                break


def _check_fit(mission: Mission, area_enu: NDArray[np.float64], area_m2: float, errs: _Collector) -> None:
    inradius = checks.inradius_m(area_enu)
    total_disc_m2 = 0.0
    for s, swarm in enumerate(mission.swarms):
        if swarm.radius_m > inradius:
            errs.add(
                f"swarms[{s}].radius_m",
                f"a disc of radius {swarm.radius_m} m cannot fit in the area (largest inscribed disc: {inradius:.3f} m)",
            )
        # A product, not **: a huge radius gives inf (and the error below), not OverflowError.
        total_disc_m2 += len(swarm.vehicles) * np.pi * swarm.radius_m * swarm.radius_m
    if total_disc_m2 > checks.HEX_PACKING_DENSITY * area_m2:
        errs.add(
            "swarms",
            f"the vehicles' discs ({total_disc_m2:.3g} m^2 in all) cannot fit in the area "
            f"({area_m2:.3g} m^2; even the densest packing covers at most {checks.HEX_PACKING_DENSITY:.1%})",
        )


def _check_start_regions(mission: Mission, area_enu: NDArray[np.float64] | None, errs: _Collector) -> None:
    area_poly = shapely.Polygon(area_enu) if area_enu is not None else None
    for s, swarm in enumerate(mission.swarms):
        if swarm.start_region_enu_m is None:
            continue
        field = f"swarms[{s}].start_region_enu_m"
        region = _closing_vertex_dropped(np.array(swarm.start_region_enu_m, dtype=float))
        problems = checks.polygon_problems(region, what="start region")
        if not problems:
            # Monte Carlo draws starts uniformly in a convex region.
            problems = [p.replace("area is", "start region is").replace("; swarmcover covers convex areas", "")
                        for p in checks.convexity_problems(region)]
        for p in problems:
            errs.add(field, p)
        if problems or area_poly is None:
            continue
        poly = shapely.Polygon(region)
        outside = poly.difference(area_poly.buffer(1e-9)).area
        if outside > 1e-12 * max(1.0, poly.area):
            errs.add(field, f"start region is not inside the area ({outside:.3g} m^2 of it lies outside)")
            continue
        # The paper draws starts at least r from the boundary: the region must have such points.
        shrunk = poly.intersection(area_poly).buffer(0.0)
        inner = shapely.Polygon(area_enu).buffer(-swarm.radius_m)
        if inner.is_empty or shrunk.intersection(inner).area <= 0.0:
            errs.add(field, f"no point of the start region is at least radius_m ({swarm.radius_m} m) inside the area")


def _yaml_zones(mission: Mission, frame: MissionFrame | None, origin_given: bool, errs: _Collector) -> list[ZonePlan]:
    """The `area.exclusions` zones in ENU metres; a zone with a bad coordinate is reported and left out."""
    zones: list[ZonePlan] = []
    for k, spec in enumerate(mission.area.exclusions):
        base = f"area.exclusions[{k}]"
        key = next(n for n in ("enu_m", "latlon_deg", "center_enu_m", "center_latlon_deg") if getattr(spec, n) is not None)
        raw = np.array(getattr(spec, key), dtype=float).reshape(-1, 2)
        if key.endswith("latlon_deg"):
            if frame is None:
                errs.add(f"{base}.{key}", "a geodetic zone needs a geodetic mission: give origin (or the area in latlon_deg or a file)")
                continue
            if not _check_latlon_points(raw, f"{base}.{key}", errs):
                continue
            if not _site_distance_checks(raw, f"{base}.{key}", frame, origin_given, errs):
                continue
            raw = frame.latlon_to_enu(raw)
        if spec.kind == "circle":
            zones.append(ZonePlan(source=base, field=f"{base}.radius_m", kind="circle", vertices_enu_m=None,
                                  centre_enu_m=_frozen(raw[0]), radius_m=float(spec.radius_m or 0.0)))
            continue
        ring = _closing_vertex_dropped(raw)
        problems = checks.polygon_problems(ring, what="zone")
        for problem in problems:
            errs.add(f"{base}.{key}", problem)
        if not problems:
            zones.append(ZonePlan(source=base, field=f"{base}.{key}", kind="polygon", vertices_enu_m=_frozen(ring)))
    return zones


def _file_zones(file_zones: list[FileZone], frame: MissionFrame | None, origin_given: bool, source: str,
                errs: _Collector) -> list[ZonePlan]:
    """An area file's zones (geofence exclusions, GeoJSON holes) in ENU metres; errors on `area.file`."""
    name = source.split(":")[0]
    zones: list[ZonePlan] = []
    for fz in file_zones:
        where = f"{name}: {fz.where}"
        if frame is None:
            continue  # the area itself is unusable, and says so
        if not _check_latlon_points(fz.latlon_deg, "area.file", errs, file_kind=_file_kind(name)):
            continue
        if not _site_distance_checks(fz.latlon_deg, "area.file", frame, origin_given, errs, per_point=False):
            continue
        enu = frame.latlon_to_enu(fz.latlon_deg)
        if fz.kind == "circle":
            zones.append(ZonePlan(source=where, field="area.file", kind="circle", vertices_enu_m=None,
                                  centre_enu_m=_frozen(enu[0]), radius_m=float(fz.radius_m or 0.0)))
            continue
        ring = _closing_vertex_dropped(enu)
        problems = checks.polygon_problems(ring, what=f"{where}: zone")
        for problem in problems:
            errs.add("area.file", problem)
        if not problems:
            zones.append(ZonePlan(source=where, field="area.file", kind="polygon", vertices_enu_m=_frozen(ring)))
    return zones


def _check_zones_in_area(area_enu: NDArray[np.float64], zones: list[ZonePlan], errs: _Collector) -> bool:
    """Each zone inside the area's outer ring, no two overlapping; True if all is well."""
    outer = shapely.Polygon(area_enu)
    ok = True
    polys = [z.polygon for z in zones]
    for z, poly in zip(zones, polys):
        if not outer.covers(poly):
            ok = False
            if not outer.intersects(poly):
                errs.add(z.field, f"{z.prefix}the zone lies outside the area (the inclusion region)")
            else:
                errs.add(z.field, f"{z.prefix}the zone is not inside the area (the inclusion region): "
                                  f"{poly.difference(outer).area:.3g} m^2 of it lies outside")
    for b in range(1, len(zones)):
        for a in range(b):
            if polys[a].intersects(polys[b]):
                ok = False
                errs.add(zones[b].field, f"{zones[b].prefix}the zone overlaps {zones[a].source} "
                                         f"({polys[a].intersection(polys[b]).area:.3g} m^2 in common); merge them into one")
                break
    return ok


def _build_free_space(area_enu: NDArray[np.float64], zones: list[ZonePlan], area_field: str,
                      errs: _Collector) -> tuple[FreeSpace | None, tuple[ZonePlan, ...]]:
    """F = the area minus the zones; its holes ordered polygons first, then circles, as the zones returned."""
    from planner.errors import FreeSpaceError
    from planner.freespace import FreeSpace

    polygons = [z for z in zones if z.kind == "polygon"]
    circles = [z for z in zones if z.kind == "circle"]
    ordered = tuple(polygons + circles)
    try:
        fs = FreeSpace.from_vertices(
            area_enu, holes=[z.ring_enu_m for z in polygons],
            circles=[z.circle_enu_m for z in circles],
        )
    except FreeSpaceError as exc:
        text = str(exc)
        if text.startswith("free space:"):
            errs.add("area.exclusions" if zones else area_field, text.removeprefix("free space: "))
        elif text.startswith("outer ring:"):
            errs.add(area_field, text.removeprefix("outer ring: "))
        else:
            # "hole k ..." / "circle k ...": the k-th polygon / circle zone (a pair names the first).
            kind, _, rest = text.partition(" ")
            k = rest.split(" ")[0].rstrip(":")
            group = polygons if kind == "hole" else circles
            zone = group[int(k)] if k.isdigit() and int(k) < len(group) else (ordered[0] if ordered else None)
            errs.add(zone.field if zone else area_field, f"{zone.prefix if zone else ''}{text}")
        return None, ordered
    return fs, ordered


def _check_free_space(mission: Mission, starts: list[list[NDArray[np.float64] | None]], fs: FreeSpace,
                      zones: tuple[ZonePlan, ...], errs: _Collector) -> None:
    """Starts inside F's outer ring with their discs clear of every zone; room for the largest disc."""
    from planner.errors import FreeSpaceError

    outer = shapely.Polygon(fs.outer_enu_m)
    convex_outer = not checks.convexity_problems(fs.outer_enu_m)
    for s, swarm in enumerate(mission.swarms):
        for v, p in enumerate(starts[s]):
            if p is None:
                continue
            key = "start_enu_m" if swarm.vehicles[v].start_enu_m is not None else "start_latlon_deg"
            inside_hull = float(fs.hull_area.boundary_distance_m(p)) >= -1e-9  # else reported already
            if not convex_outer and inside_hull and not outer.covers(shapely.Point(p)):
                errs.add(f"swarms[{s}].vehicles[{v}].{key}",
                         f"start ({p[0]:.3f}, {p[1]:.3f}) m is outside the area by {outer.distance(shapely.Point(p)):.3f} m")
            for z in zones:
                d = z.distance_m(p)
                if d < swarm.radius_m - 1e-9:
                    where = "inside the zone" if d <= 0.0 else f"{d:.3f} m from the zone"
                    errs.add(z.field, f"{z.prefix}the zone overlaps {swarm.name}[{v}]'s start disc: its centre "
                                      f"({p[0]:.3f}, {p[1]:.3f}) m is {where}, radius {swarm.radius_m:g} m")
    s_big = max(range(len(mission.swarms)), key=lambda s: mission.swarms[s].radius_m)
    try:
        fs.check_room_for(mission.swarms[s_big].radius_m)
    except FreeSpaceError as exc:
        errs.add(f"swarms[{s_big}].radius_m", str(exc).removeprefix("free space: "))


def _faults(sitl: SitlSpec | None, own: FaultSpec | None) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    for spec in (sitl.faults if sitl else None, own):
        if spec is not None:
            merged.update(spec.model_dump(exclude_none=True))
    return merged


def _connections(mission: Mission, errs: _Collector) -> list[list[tuple[str, int, int | None]]]:
    """Each vehicle's (url, system_id, port), defaults filled in; checks syntax and duplicates."""
    out: list[list[tuple[str, int, int | None]]] = []
    seen_url: dict[str, str] = {}
    seen_listen: dict[int, str] = {}
    seen_connect: dict[tuple[str, int], str] = {}
    seen_sysid: dict[int, str] = {}
    seen_icao: dict[int, str] = {}
    i = 0
    for s, swarm in enumerate(mission.swarms):
        row = []
        for v, vehicle in enumerate(swarm.vehicles):
            base = f"swarms[{s}].vehicles[{v}]"
            url = vehicle.url if vehicle.url is not None else f"udpin:127.0.0.1:{PX4_SITL_BASE_PORT + i}"
            sysid = vehicle.system_id if vehicle.system_id is not None else i + 1
            i += 1
            if sysid > 255:
                errs.add(f"{base}.system_id", f"the default system id {sysid} exceeds 255; give system_id")
            url_field = f"{base}.url"
            endpoint = checks.parse_url(url)
            port = None
            if isinstance(endpoint, str):
                errs.add(url_field, endpoint)
            else:
                port = endpoint.port
                norm = url.strip()
                if norm in seen_url:
                    errs.add(url_field, f"duplicate URL {norm!r} (also {seen_url[norm]})")
                else:
                    seen_url[norm] = url_field
                    if endpoint.kind == "listen" and port is not None:
                        if port in seen_listen:
                            errs.add(url_field, f"duplicate port {port} (also {seen_listen[port]})")
                        seen_listen.setdefault(port, url_field)
                    elif endpoint.kind == "connect" and port is not None and endpoint.host is not None:
                        key = (endpoint.host, port)
                        if key in seen_connect:
                            errs.add(url_field, f"duplicate host and port {endpoint.host}:{port} (also {seen_connect[key]})")
                        seen_connect.setdefault(key, url_field)
            icao = vehicle.icao_address if vehicle.icao_address is not None else SITL_ICAO_BASE + sysid
            if icao in seen_icao:
                errs.add(f"{base}.icao_address", f"duplicate ICAO address 0x{icao:X} (also {seen_icao[icao]}): "
                                                 f"the other swarms could not tell the two apart")
            else:
                seen_icao[icao] = f"{base}.icao_address"
            sid_field = f"{base}.system_id"
            if sysid in seen_sysid:
                errs.add(sid_field, f"duplicate system id {sysid} (also {seen_sysid[sysid]})")
            else:
                seen_sysid[sysid] = sid_field
            row.append((url, sysid, port))
        out.append(row)
    # Observe feeds: valid URLs, not binding a port a vehicle link (or another feed) binds.
    for s, swarm in enumerate(mission.swarms):
        for k, url in enumerate(swarm.observe):
            field = f"swarms[{s}].observe[{k}]"
            endpoint = checks.parse_url(url)
            if isinstance(endpoint, str):
                errs.add(field, endpoint)
                continue
            if url.strip() in seen_url and seen_url[url.strip()].endswith(".url"):
                errs.add(field, f"is a vehicle's own link ({seen_url[url.strip()]}); observe feeds are extra read-only links")
                continue
            if endpoint.kind == "listen" and endpoint.port is not None:
                if endpoint.port in seen_listen:
                    errs.add(field, f"port {endpoint.port} is already bound by {seen_listen[endpoint.port]}")
                    continue
                seen_listen[endpoint.port] = field
            seen_url.setdefault(url.strip(), field)
    if mission.sitl is not None and mission.sitl.gcs_port is not None:
        gcs = mission.sitl.gcs_port
        owner = next((f for p, f in seen_listen.items() if p == gcs and f.endswith(".url")), None)
        if owner is not None:
            errs.add("sitl.gcs_port", f"port {gcs} is also a vehicle link ({owner})")
    return out


def _check_names(mission: Mission, errs: _Collector) -> None:
    seen: dict[str, int] = {}
    for s, swarm in enumerate(mission.swarms):
        if swarm.name in seen:
            errs.add(f"swarms[{s}].name", f"duplicate swarm name {swarm.name!r} (also swarms[{seen[swarm.name]}])")
        else:
            seen[swarm.name] = s


def _check_sitl(mission: Mission, errs: _Collector) -> None:
    sitl = mission.sitl
    if sitl is None:
        return
    if sitl.physics_rate_hz is not None and sitl.telemetry_rate_hz is not None:
        if sitl.telemetry_rate_hz > sitl.physics_rate_hz:
            errs.add("sitl.telemetry_rate_hz", "must not exceed physics_rate_hz")


#: A MAVLink 2 signing key is 32 bytes: 64 hex digits in the key file.
SIGNING_KEY_HEX_DIGITS = 64


def _signing_key(mission: Mission, base_dir: Path, errs: _Collector) -> str | None:
    from bridge.mavlink.signing import read_key_file

    if mission.signing is None:
        return None
    path = Path(mission.signing.key_file)
    if not path.is_absolute():
        path = base_dir / path
    try:
        # 64 hex digits or Mission Planner's base64; refused when group/others may read it.
        # Errors never echo the file's content: it is a secret.
        return read_key_file(path).hex()
    except ConfigError as exc:
        errs.add(exc.field, exc.reason)
        return None


def _build_density(mission: Mission, area: ConvexArea | None, errs: _Collector) -> Density | None:
    from planner import density as dens

    spec = mission.density
    if spec == "uniform":
        return dens.UniformDensity()
    assert isinstance(spec, DensityMapSpec)
    try:
        if spec.gaussian_mixture is not None:
            comps = spec.gaussian_mixture.components
            built: Density = dens.GaussianMixtureDensity(
                weights=np.array([c.weight for c in comps]),
                means_enu_m=np.array([c.mean_enu_m for c in comps]),
                covariances_enu_m2=np.array([c.cov_enu_m2 for c in comps]),
            )
            field = "density.gaussian_mixture"
        else:
            assert spec.raster is not None
            built = dens.RasterDensity(
                origin_enu_m=np.array(spec.raster.origin_enu_m),
                cell_size_m=spec.raster.cell_size_m,
                values=np.array(spec.raster.values),
            )
            field = "density.raster"
    except ValueError as exc:
        errs.add("density", str(exc))
        return None
    if area is not None:
        mass = float(built.moments(area.vertices_enu_m)[0])
        if not mass > 0.0:
            errs.add(field, "the density has no mass inside the area")
            return None
    return built


def _clearance_floor_m(mission: Mission) -> float:
    """`control.min_clearance_m`, or 5 % of the smallest radius in the mission (fixed for the
    whole mission: a planner's floor must not change with the swarms it happens to observe)."""
    from planner.algorithm import DEFAULT_CLEARANCE_FLOOR_FRACTION

    if mission.control.min_clearance_m is not None:
        return float(mission.control.min_clearance_m)
    return DEFAULT_CLEARANCE_FLOOR_FRACTION * min(spec.radius_m for spec in mission.swarms)


def resolve_mission(mission: Mission, *, base_dir: str | Path = ".") -> MissionPlan:
    """Check a mission and resolve it into a `MissionPlan` (ENU metres, planner parameters).

    Relative file names (`area.file`) are read from `base_dir` (the mission file's directory).
    Raises `MissionErrors` (a ConfigError) listing every problem found.
    """
    from planner.algorithm import AvoidanceParams, SwarmParams

    base = Path(base_dir)
    errs = _Collector()
    _check_names(mission, errs)
    _check_sitl(mission, errs)
    file_zones: list[FileZone] = []
    area_enu, area_source, frame, origin_given, _ = _area(mission, base, errs, file_zones)
    starts = _starts(mission, frame, origin_given, errs)
    connections = _connections(mission, errs)
    zones = _file_zones(file_zones, frame, origin_given, area_source, errs) + _yaml_zones(mission, frame, origin_given, errs)
    free_space: FreeSpace | None = None
    ordered_zones: tuple[ZonePlan, ...] = ()
    area: ConvexArea | None = None
    if area_enu is not None and (mission.area.exclusions or file_zones or checks.convexity_problems(area_enu)):
        # Zones or a non-convex outer ring: the planner gets F, and the hull of its outer ring.
        area_field = next(k for k in ("area.enu_m", "area.latlon_deg", "area.file")
                          if getattr(mission.area, k.split(".")[1]) is not None)
        if _check_zones_in_area(area_enu, zones, errs) and len(zones) == len(mission.area.exclusions) + len(file_zones):
            free_space, ordered_zones = _build_free_space(area_enu, zones, area_field, errs)
        if free_space is not None:
            area = free_space.hull_area
    elif area_enu is not None:
        area = _build_area(area_enu, errs)
    if area is not None:
        _check_fit(mission, area.vertices_enu_m,
                   free_space.area_m2 if free_space is not None else area.area_m2, errs)
        _check_starts_in_area(mission, starts, area, errs)
    if free_space is not None:
        _check_free_space(mission, starts, free_space, ordered_zones, errs)
    _check_start_regions(mission, area.vertices_enu_m if area is not None else None, errs)
    density = _build_density(mission, area, errs)
    signing_key = _signing_key(mission, base, errs)
    if errs or area is None or density is None:
        raise MissionErrors(errs.errors or [ConfigError("area", "unusable")])

    ctrl = mission.control
    avoidance = AvoidanceParams(
        enabled=ctrl.avoidance,
        tau_s=ctrl.tau_s,
        dt_s=ctrl.dt_s,
        reference=ctrl.reference,
        foreign_responsibility=ctrl.foreign_responsibility,
        estimated_gain=ctrl.estimated_gain,
        boundary=ctrl.boundary,
        mode=ctrl.planner,
        min_clearance_m=_clearance_floor_m(mission),
    )
    swarms = []
    g = 0
    for s, spec in enumerate(mission.swarms):
        vehicles = []
        for v, vehicle in enumerate(spec.vehicles):
            url, sysid, port = connections[s][v]
            start = starts[s][v]
            assert start is not None
            vehicles.append(
                VehiclePlan(
                    swarm=spec.name, index=v, global_index=g, start_enu_m=_frozen(start),
                    url=url, system_id=sysid, port=port, faults=_faults(mission.sitl, vehicle.faults),
                    icao_address=vehicle.icao_address if vehicle.icao_address is not None else SITL_ICAO_BASE + sysid,
                )
            )
            g += 1
        region = spec.start_region_enu_m
        swarms.append(
            SwarmPlan(
                params=SwarmParams(
                    name=spec.name, radius_m=spec.radius_m, max_speed_m_s=spec.max_speed_m_s,
                    gain=spec.gain, safety_margin_m=spec.safety_margin_m,
                ),
                starts_enu_m=_frozen([v.start_enu_m for v in vehicles]),
                vehicles=tuple(vehicles),
                altitude_m=spec.altitude_m,
                start_region_enu_m=_frozen(_closing_vertex_dropped(np.array(region, dtype=float))) if region else None,
                observe=tuple(spec.observe),
            )
        )
    sitl = mission.sitl.model_dump(exclude_none=True) if mission.sitl is not None else {}
    return MissionPlan(
        name=mission.name,
        mission=mission,
        base_dir=base,
        area=area,
        area_source=area_source,
        origin=frame.origin if frame is not None else None,
        origin_given=origin_given,
        frame=frame,
        density=density,
        swarms=tuple(swarms),
        avoidance=avoidance,
        dt_s=ctrl.dt_s,
        rate_hz=ctrl.rate_hz,
        max_steps=ctrl.max_steps,
        sitl=sitl,
        signing_key_hex=signing_key,
        signing_required=bool(mission.signing is not None and mission.signing.require),
        warnings=tuple(errs.warnings),
        free_space=free_space,
        zones=ordered_zones,
    )


def load_and_resolve(path: str | Path) -> MissionPlan:
    """`load_mission` then `resolve_mission`, with files relative to the mission's directory."""
    path = Path(path)
    mission = load_mission(path)
    try:
        return resolve_mission(mission, base_dir=path.parent)
    except MissionErrors as exc:
        raise MissionErrors(exc.errors, source=str(path)) from None
