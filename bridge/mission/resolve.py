"""Turn a validated `Mission` into a `MissionPlan`: planner inputs in the mission ENU frame.

`resolve_mission` reads the area (inline or from a GeoJSON / .plan file), fixes the mission
frame (the given origin, or the area's centroid for a geographic area, or none for a purely
local mission), converts every geodetic coordinate to ENU metres, fills in the PX4 SITL
connection defaults, and runs every semantic check of `bridge.mission.checks`. All problems
found are raised together as one `MissionErrors` (a ConfigError), each naming its field.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import shapely
from numpy.typing import NDArray

from bridge.errors import ConfigError, GeographyError
from bridge.mission import checks
from bridge.mission.areafiles import FileZone, read_area_file
from bridge.mission.collect import (
    Collector,
    area_file_format,
    check_latlon_points,
    closing_vertex_dropped,
    site_distance_checks,
)
from bridge.mission.connections import SITL_ICAO_BASE, read_signing_key, resolve_connections, vehicle_faults
from bridge.mission.geo import MissionFrame, geodetic_centroid
from bridge.mission.loading import MissionErrors, load_mission
from bridge.mission.plan import MissionPlan, SwarmPlan, VehiclePlan, ZonePlan, frozen_array
from bridge.mission.safe_io import short_repr
from bridge.mission.schema import DensityMapSpec, Mission
from bridge.mission.zones import (
    build_free_space,
    check_free_space,
    clip_file_zones,
    check_zones_in_area,
    zones_from_file,
    zones_from_yaml,
)

if TYPE_CHECKING:
    from planner.area import ConvexArea
    from planner.density import Density
    from planner.freespace import FreeSpace

__all__ = ["load_and_resolve", "resolve_mission"]


def _area_latlon_or_enu(
    mission: Mission, base_dir: Path, errs: Collector, file_zones: list[FileZone]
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
        poly = read_area_file(path, polygon=spec.polygon, index=spec.index, part=spec.part, field="area.file")
    except ConfigError as exc:
        errs.add(exc.field, exc.reason)
        return None, None, str(path), "area.file"
    errs.used.extend(f"area.file: {line}" for line in poly.used)
    errs.warnings.extend(f"area.file: {note}" for note in (*poly.unused, *poly.notes))
    if poly.home is not None and mission.origin is None:
        lat, lon, alt = poly.home
        errs.warnings.append(
            f"area.file: {path.name}: plannedHomePosition {lat:.7f}, {lon:.7f}, {alt:g} m AMSL is not "
            "taken as the origin (the area's centroid at 0 m AMSL is); to fly from it, give "
            f"origin: {{lat_deg: {short_repr(lat)}, lon_deg: {short_repr(lon)}, alt_amsl_m: {short_repr(alt)}}}"
        )
    file_zones.extend(poly.zones)
    return poly.latlon_deg, None, poly.source, "area.file"


def _build_frame(
    mission: Mission, area_latlon: NDArray[np.float64] | None, errs: Collector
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


def _area(
    mission: Mission, base_dir: Path, errs: Collector, file_zones: list[FileZone]
) -> tuple[NDArray[np.float64] | None, str, MissionFrame | None, bool, NDArray[np.float64] | None]:
    """(area ENU vertices or None if unusable, source, frame, origin_given, latlon vertices)."""
    latlon, enu, source, field = _area_latlon_or_enu(mission, base_dir, errs, file_zones)
    from_file = mission.area.file is not None
    if latlon is not None:
        latlon = closing_vertex_dropped(latlon)
        file_kind = None
        if from_file:
            file_kind = area_file_format(mission.area.file or "")
        if not check_latlon_points(latlon, field, errs, file_kind=file_kind):
            return None, source, _build_frame(mission, None, errs)[0], mission.origin is not None, None
    frame, origin_given = _build_frame(mission, latlon, errs)
    if latlon is not None:
        if frame is None:
            return None, source, None, False, None
        if not site_distance_checks(latlon, field, frame, origin_given, errs, per_point=not from_file):
            return None, source, frame, origin_given, latlon
        enu = frame.latlon_to_enu(latlon)
    if enu is None:
        return None, source, frame, origin_given, latlon
    enu = closing_vertex_dropped(enu)
    what = "area" if not from_file else f"area ({source})"
    # A non-convex area is not an error: it becomes the outer ring of a free space.
    problems = checks.polygon_problems(enu, what=what)
    for p in problems:
        errs.add(field, p)
    return (None if problems else enu), source, frame, origin_given, latlon


def _build_area(vertices: NDArray[np.float64], errs: Collector) -> ConvexArea | None:
    from planner.area import ConvexArea
    from planner.errors import AreaError

    try:
        return ConvexArea.from_vertices(vertices, convexity_tol_m=checks.CONVEXITY_TOL_M)
    except AreaError as exc:
        errs.add("area", str(exc))
        return None


def _starts(
    mission: Mission, frame: MissionFrame | None, origin_given: bool, errs: Collector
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
                    errs.add(
                        field,
                        "a geodetic start needs a geodetic mission: give origin (or the area in latlon_deg or a file)",
                    )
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
    mission: Mission, starts: list[list[NDArray[np.float64] | None]], area: ConvexArea, errs: Collector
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
            labelled.append((field, f"{swarm.name}-{v}", p, swarm.radius_m))
    # One report per vehicle (its first overlap with an earlier one), not one per pair.
    for b in range(1, len(labelled)):
        fb, lb, pb, rb = labelled[b]
        for a in range(b):
            fa, la, pa, ra = labelled[a]
            d = float(np.linalg.norm(pa - pb))
            if d < ra + rb - 1e-9:
                errs.add(
                    fb,
                    f"{lb}'s disc overlaps {la}'s at the start: centres {d:.3f} m apart, radii sum {ra + rb:.3f} m",
                )
                break


def _check_fit(mission: Mission, area_enu: NDArray[np.float64], area_m2: float, errs: Collector) -> None:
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


def _check_start_regions(mission: Mission, area_enu: NDArray[np.float64] | None, errs: Collector) -> None:
    area_poly = shapely.Polygon(area_enu) if area_enu is not None else None
    for s, swarm in enumerate(mission.swarms):
        if swarm.start_region_enu_m is None:
            continue
        field = f"swarms[{s}].start_region_enu_m"
        region = closing_vertex_dropped(np.array(swarm.start_region_enu_m, dtype=float))
        problems = checks.polygon_problems(region, what="start region")
        if not problems:
            # Monte Carlo draws starts uniformly in a convex region.
            problems = [
                p.replace("area is", "start region is").replace("; swarmcover covers convex areas", "")
                for p in checks.convexity_problems(region)
            ]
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


def _check_names(mission: Mission, errs: Collector) -> None:
    seen: dict[str, int] = {}
    for s, swarm in enumerate(mission.swarms):
        if swarm.name in seen:
            errs.add(
                f"swarms[{s}].name", f"duplicate swarm name {short_repr(swarm.name)} (also swarms[{seen[swarm.name]}])"
            )
        else:
            seen[swarm.name] = s


def _check_sitl(mission: Mission, errs: Collector) -> None:
    sitl = mission.sitl
    if sitl is None:
        return
    if sitl.physics_rate_hz is not None and sitl.telemetry_rate_hz is not None:
        if sitl.telemetry_rate_hz > sitl.physics_rate_hz:
            errs.add("sitl.telemetry_rate_hz", "must not exceed physics_rate_hz")


def _build_density(mission: Mission, area: ConvexArea | None, errs: Collector) -> Density | None:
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


#: The default fence ceiling's height above the highest swarm altitude, m (`fence.ceiling_m`).
FENCE_CEILING_MARGIN_M = 10.0
#: The least room between a swarm's altitude and the ceiling, m: the altitude hold's overshoot and
#: GNSS noise in height (tenths of a metre) must not touch it.
FENCE_CEILING_MIN_ROOM_M = 2.0


def fence_ceiling_m(mission: Mission) -> float:
    """The fence's altitude ceiling above the origin, m: `fence.ceiling_m`, or the highest swarm
    altitude plus FENCE_CEILING_MARGIN_M."""
    if mission.fence.ceiling_m is not None:
        return float(mission.fence.ceiling_m)
    return max(spec.altitude_m for spec in mission.swarms) + FENCE_CEILING_MARGIN_M


def _check_fence(mission: Mission, errs: Collector) -> None:
    """A ceiling at least FENCE_CEILING_MIN_ROOM_M above every swarm's altitude."""
    ceiling = mission.fence.ceiling_m
    if ceiling is None:
        return
    for s, spec in enumerate(mission.swarms):
        if ceiling < spec.altitude_m + FENCE_CEILING_MIN_ROOM_M:
            errs.add(
                "fence.ceiling_m",
                f"{ceiling:g} m is not at least {FENCE_CEILING_MIN_ROOM_M:g} m above swarms[{s}].altitude_m "
                f"({spec.altitude_m:g} m): the autopilot's fence would stop the swarm at its own altitude",
            )


def resolve_mission(mission: Mission, *, base_dir: str | Path = ".") -> MissionPlan:
    """Check a mission and resolve it into a `MissionPlan` (ENU metres, planner parameters).

    Relative file names (`area.file`) are read from `base_dir` (the mission file's directory).
    Raises `MissionErrors` (a ConfigError) listing every problem found.
    """
    from planner.algorithm import AvoidanceParams, SwarmParams

    base = Path(base_dir)
    errs = Collector()
    _check_names(mission, errs)
    _check_sitl(mission, errs)
    file_zones: list[FileZone] = []
    area_enu, area_source, frame, origin_given, _ = _area(mission, base, errs, file_zones)
    starts = _starts(mission, frame, origin_given, errs)
    connections = resolve_connections(mission, errs)
    zones = zones_from_file(file_zones, frame, origin_given, area_source, errs) + zones_from_yaml(
        mission, frame, origin_given, errs
    )
    free_space: FreeSpace | None = None
    ordered_zones: tuple[ZonePlan, ...] = ()
    area: ConvexArea | None = None
    n_zones_expected = len(mission.area.exclusions) + len(file_zones)
    if area_enu is not None and file_zones:
        # A file's zone across the area's edge is clipped to it (the edge follows the zone), one
        # outside it is ignored: a fence is flown inside its inclusion and outside every exclusion.
        n_before = len(zones)
        area_enu, zones = clip_file_zones(area_enu, zones, errs)
        n_zones_expected -= n_before - len(zones)
    if area_enu is not None and (mission.area.exclusions or file_zones or checks.convexity_problems(area_enu)):
        # Zones or a non-convex outer ring: the planner gets F, and the hull of its outer ring.
        area_field = next(
            k
            for k in ("area.enu_m", "area.latlon_deg", "area.file")
            if getattr(mission.area, k.split(".")[1]) is not None
        )
        if check_zones_in_area(area_enu, zones, errs) and len(zones) == n_zones_expected:
            free_space, ordered_zones = build_free_space(area_enu, zones, area_field, errs)
        if free_space is not None:
            area = free_space.hull_area
    elif area_enu is not None:
        area = _build_area(area_enu, errs)
    if area is not None:
        _check_fit(mission, area.vertices_enu_m, free_space.area_m2 if free_space is not None else area.area_m2, errs)
        _check_starts_in_area(mission, starts, area, errs)
    if free_space is not None:
        check_free_space(mission, starts, free_space, ordered_zones, errs)
    _check_start_regions(mission, area.vertices_enu_m if area is not None else None, errs)
    density = _build_density(mission, area, errs)
    signing_key = read_signing_key(mission, base, errs)
    _check_fence(mission, errs)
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
                    swarm=spec.name,
                    index=v,
                    global_index=g,
                    start_enu_m=frozen_array(start),
                    url=url,
                    system_id=sysid,
                    port=port,
                    faults=vehicle_faults(mission.sitl, vehicle.faults),
                    icao_address=vehicle.icao_address if vehicle.icao_address is not None else SITL_ICAO_BASE + sysid,
                )
            )
            g += 1
        region = spec.start_region_enu_m
        swarms.append(
            SwarmPlan(
                params=SwarmParams(
                    name=spec.name,
                    radius_m=spec.radius_m,
                    max_speed_m_s=spec.max_speed_m_s,
                    gain=spec.gain,
                    safety_margin_m=spec.safety_margin_m,
                ),
                starts_enu_m=frozen_array([v.start_enu_m for v in vehicles]),
                vehicles=tuple(vehicles),
                altitude_m=spec.altitude_m,
                start_region_enu_m=frozen_array(closing_vertex_dropped(np.array(region, dtype=float)))
                if region
                else None,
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
        area_used=tuple(errs.used),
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
