"""No-fly zones of a mission: `area.exclusions` and an area file's zones in ENU metres, their
checks (inside the area, not overlapping, clear of the start discs) and the free space F they
leave (`planner.freespace.FreeSpace`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import shapely
from numpy.typing import NDArray

from bridge.mission import checks
from bridge.mission.areafiles import FileZone
from bridge.mission.collect import (
    Collector,
    area_file_format,
    check_latlon_points,
    closing_vertex_dropped,
    site_distance_checks,
)
from bridge.mission.geo import MissionFrame
from bridge.mission.plan import ZonePlan, frozen_array
from bridge.mission.schema import Mission

if TYPE_CHECKING:
    from planner.freespace import FreeSpace

__all__ = [
    "build_free_space",
    "check_free_space",
    "check_zones_in_area",
    "clip_file_zones",
    "zones_from_file",
    "zones_from_yaml",
]


def zones_from_yaml(
    mission: Mission, frame: MissionFrame | None, origin_given: bool, errs: Collector
) -> list[ZonePlan]:
    """The `area.exclusions` zones in ENU metres; a zone with a bad coordinate is reported and left out."""
    zones: list[ZonePlan] = []
    for k, spec in enumerate(mission.area.exclusions):
        base = f"area.exclusions[{k}]"
        key = next(
            n for n in ("enu_m", "latlon_deg", "center_enu_m", "center_latlon_deg") if getattr(spec, n) is not None
        )
        raw = np.array(getattr(spec, key), dtype=float).reshape(-1, 2)
        if key.endswith("latlon_deg"):
            if frame is None:
                errs.add(
                    f"{base}.{key}",
                    "a geodetic zone needs a geodetic mission: give origin (or the area in latlon_deg or a file)",
                )
                continue
            if not check_latlon_points(raw, f"{base}.{key}", errs):
                continue
            if not site_distance_checks(raw, f"{base}.{key}", frame, origin_given, errs):
                continue
            raw = frame.latlon_to_enu(raw)
        if spec.kind == "circle":
            zones.append(
                ZonePlan(
                    source=base,
                    field=f"{base}.radius_m",
                    kind="circle",
                    vertices_enu_m=None,
                    centre_enu_m=frozen_array(raw[0]),
                    radius_m=float(spec.radius_m or 0.0),
                )
            )
            continue
        ring = closing_vertex_dropped(raw)
        problems = checks.polygon_problems(ring, what="zone")
        for problem in problems:
            errs.add(f"{base}.{key}", problem)
        if not problems:
            zones.append(
                ZonePlan(source=base, field=f"{base}.{key}", kind="polygon", vertices_enu_m=frozen_array(ring))
            )
    return zones


def zones_from_file(
    file_zones: list[FileZone], frame: MissionFrame | None, origin_given: bool, source: str, errs: Collector
) -> list[ZonePlan]:
    """An area file's zones (geofence exclusions, GeoJSON holes) in ENU metres; errors on `area.file`."""
    name = source.split(":")[0]
    zones: list[ZonePlan] = []
    for fz in file_zones:
        where = f"{name}: {fz.where}"
        if frame is None:
            continue  # the area itself is unusable, and says so
        if not check_latlon_points(fz.latlon_deg, "area.file", errs, file_kind=area_file_format(name)):
            continue
        if not site_distance_checks(fz.latlon_deg, "area.file", frame, origin_given, errs, per_point=False):
            continue
        enu = frame.latlon_to_enu(fz.latlon_deg)
        if fz.kind == "circle":
            zones.append(
                ZonePlan(
                    source=where,
                    field="area.file",
                    kind="circle",
                    vertices_enu_m=None,
                    centre_enu_m=frozen_array(enu[0]),
                    radius_m=float(fz.radius_m or 0.0),
                )
            )
            continue
        ring = closing_vertex_dropped(enu)
        problems = checks.polygon_problems(ring, what=f"{where}: zone")
        for problem in problems:
            errs.add("area.file", problem)
        if not problems:
            zones.append(ZonePlan(source=where, field="area.file", kind="polygon", vertices_enu_m=frozen_array(ring)))
    return zones


def check_zones_in_area(area_enu: NDArray[np.float64], zones: list[ZonePlan], errs: Collector) -> bool:
    """Each zone inside the area's outer ring, no two overlapping; True if all is well. The
    overlap test goes through an STRtree (`planner.freespace.overlapping_pairs`): O(h log h +
    pairs) for h zones; each zone overlapping an earlier one is reported with the first of them."""
    from planner.freespace import overlapping_pairs

    outer = shapely.Polygon(area_enu)
    ok = True
    polys = [z.polygon for z in zones]
    inside = shapely.covers(outer, polys) if polys else np.zeros(0, dtype=bool)
    for z, poly, covered in zip(zones, polys, inside):
        if covered:
            continue
        ok = False
        if not outer.intersects(poly):
            errs.add(z.field, f"{z.prefix}the zone lies outside the area (the inclusion region)")
        elif poly.covers(outer):
            errs.add(z.field, f"{z.prefix}the zone covers the whole area (the inclusion region): no free space is left")
        else:
            errs.add(
                z.field,
                f"{z.prefix}the zone is not inside the area (the inclusion region): "
                f"{poly.difference(outer).area:.3g} m^2 of it lies outside",
            )
    first_partner: dict[int, int] = {}
    for a, b in zip(*(idx.tolist() for idx in overlapping_pairs(polys))):
        first_partner[b] = min(a, first_partner.get(b, a))
    for b, a in sorted(first_partner.items()):
        ok = False
        errs.add(
            zones[b].field,
            f"{zones[b].prefix}the zone overlaps {zones[a].source} "
            f"({polys[a].intersection(polys[b]).area:.3g} m^2 in common); merge them into one",
        )
    return ok


def build_free_space(
    area_enu: NDArray[np.float64], zones: list[ZonePlan], area_field: str, errs: Collector
) -> tuple[FreeSpace | None, tuple[ZonePlan, ...]]:
    """F = the area minus the zones; its holes ordered polygons first, then circles, as the zones returned."""
    from planner.errors import FreeSpaceError
    from planner.freespace import FreeSpace

    polygons = [z for z in zones if z.kind == "polygon"]
    circles = [z for z in zones if z.kind == "circle"]
    ordered = tuple(polygons + circles)
    try:
        fs = FreeSpace.from_vertices(
            area_enu,
            holes=[z.ring_enu_m for z in polygons],
            circles=[z.circle_enu_m for z in circles],
        )
    except FreeSpaceError as exc:
        text = str(exc)
        if text.startswith("free space:"):
            # The zones together: area.file when they all come from the file, else area.exclusions.
            from_file = bool(zones) and all(z.field == "area.file" for z in zones)
            field = "area.file" if from_file else "area.exclusions" if zones else area_field
            errs.add(field, text.removeprefix("free space: "))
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


def check_free_space(
    mission: Mission,
    starts: list[list[NDArray[np.float64] | None]],
    fs: FreeSpace,
    zones: tuple[ZonePlan, ...],
    errs: Collector,
) -> None:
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
                errs.add(
                    f"swarms[{s}].vehicles[{v}].{key}",
                    f"start ({p[0]:.3f}, {p[1]:.3f}) m is outside the area by {outer.distance(shapely.Point(p)):.3f} m",
                )
            for z in zones:
                d = z.distance_m(p)
                if d < swarm.radius_m - 1e-9:
                    where = "inside the zone" if d <= 0.0 else f"{d:.3f} m from the zone"
                    errs.add(
                        z.field,
                        f"{z.prefix}the zone overlaps {swarm.name}-{v}'s start disc: its centre "
                        f"({p[0]:.3f}, {p[1]:.3f}) m is {where}, radius {swarm.radius_m:g} m",
                    )
    s_big = max(range(len(mission.swarms)), key=lambda s: mission.swarms[s].radius_m)
    try:
        fs.check_room_for(mission.swarms[s_big].radius_m)
    except FreeSpaceError as exc:
        errs.add(f"swarms[{s_big}].radius_m", str(exc).removeprefix("free space: "))


def clip_file_zones(
    area_enu: NDArray[np.float64], zones: list[ZonePlan], errs: Collector
) -> tuple[NDArray[np.float64] | None, list[ZonePlan]]:
    """An area file's zones against the area, as PX4 and ArduPilot fly a fence (inside the
    inclusion and outside every exclusion): a zone inside the area stays a zone; one reaching
    across the area's edge is cut out of the area (its edge follows the zone there) and said
    so, with how much lay outside; one wholly outside is ignored, with a warning. A zone that
    covers the whole area (what is left of it), or whose cut would split the area, is an error
    on `area.file`. `area.exclusions` (typed in the mission) are left to `check_zones_in_area`,
    which refuses them outside the area.

    "Outside" and "whole" are judged against the area's size (`1e-9` of its area), never the
    zone's: a circle of radius 1e12 m covers an 80 m field, it does not lie outside it.

    Returns (the area's ring, CCW, or None when it cannot be cut; the zones that remain)."""
    from shapely.geometry.polygon import orient

    outer = shapely.Polygon(area_enu)
    if not outer.is_valid:
        return area_enu, zones  # the area's own checks say why
    kept: list[ZonePlan] = []
    changed = False
    for z in zones:
        poly = z.polygon
        if z.field != "area.file" or outer.covers(poly):
            kept.append(z)
            continue
        area_m2 = float(outer.area)
        tol_m2 = 1e-9 * max(1.0, area_m2)
        inside_m2 = float(poly.intersection(outer).area)
        if inside_m2 <= tol_m2:
            errs.warnings.append(f"area.file: {z.source}: ignored: the zone lies outside the area ({z.kind})")
            continue
        cut = outer.difference(poly)
        if cut.is_empty or float(cut.area) <= tol_m2:
            what = "the whole area" if not changed else "all the earlier exclusions leave of the area"
            errs.add(
                z.field,
                f"{z.prefix}the exclusion covers {what} ({area_m2:.3g} m^2): no free space is left to cover",
            )
            return None, kept
        outside_m2 = float(poly.difference(outer).area)
        if outside_m2 <= 1e-9 * max(1.0, min(float(poly.area), area_m2)):
            kept.append(z)  # a rounding sliver on the edge: check_zones_in_area decides
            continue
        if not isinstance(cut, shapely.Polygon) or len(cut.interiors) > 0:
            pieces = len(getattr(cut, "geoms", [cut]))
            errs.add(
                z.field,
                f"{z.prefix}the zone reaches across the area and cuts it into {pieces} pieces "
                f"({inside_m2:.3g} m^2 of it inside); the vehicles could not cover both sides",
            )
            return None, kept
        outer = orient(cut, sign=1.0)
        changed = True
        errs.warnings.append(
            f"area.file: {z.source}: clipped: the {z.kind} zone reaches across the area's edge "
            f"({outside_m2:.3g} m^2 of it outside, ignored); its {inside_m2:.3g} m^2 inside are cut "
            "out of the area, whose edge follows the zone there"
        )
    if not changed:
        return area_enu, kept
    ring = np.asarray(outer.exterior.coords, dtype=float)[:-1]
    return ring, kept
