"""Reachable Lloyd targets and shortest free paths on a non-convex free space.

On a non-convex F the centre of mass of a vehicle's free cell `W_i` (`planner.freecells`) may lie
outside the cell, inside a zone, or behind a zone or the re-entrant corner of the field as seen
from the vehicle, and Lloyd's straight line `u = c (CM - x)` would fly through a zone. Two
changes, both reducing to Algorithm 1's law on a convex F without zones:

**Target** (`reachable_target`). A disc of radius r (its contact radius) may put its centre in
`F_r`, F eroded by r (`FreeSpace.inflated`). Targets are taken in `M`, F eroded by r plus the
path margin m with mitred joins (inside `F_r`, and the polygon whose reflex vertices are the
graph's nodes, below), in the piece of `M` nearest to the vehicle. The target is the centroid
when it lies in the part of the vehicle's own piece of `W_i` (the piece that holds it) that is
in that piece of `M`; otherwise it is the point of that part nearest to the centroid. This is the
projection of the centroid onto the cell used for non-convex environments by Breitenmoser,
Schwager, Metzger, Siegwart and Rus, "Voronoi coverage of non-convex environments with a group
of networked robots" (ICRA 2010), with the cell taken inside the inflated free space so that the
disc fits there.

**Path** (`free_path`). The vehicle goes to its target along the shortest path in a visibility
graph (`Roadmap`): its nodes are the reflex vertices of F eroded by r + m with mitred joins (one
node per convex corner of a zone or re-entrant corner of the field, bevelled past twice the
offset), edges join nodes that see each other in `F_r`. The path from x to the target is x, then
nodes, then the target; two points see each other when the segment joining them lies in `F_r`
(so the disc sweeping it never enters a zone nor leaves F). The preferred velocity of Algorithm 1
becomes `u = c (w - x)`, limited to the max speed, with w the path's next point (the target itself
when it is in sight: exactly Lloyd's law).

The margin m keeps the nodes and targets strictly inside `F_r`, so a vehicle closing on a node
sees the next one before it gets there (within about m), and rounding never hides a segment that
hugs a zone. Mitred erosion lies inside the round one, so nodes and targets are inside
`F_{r+m}`; and since targets and nodes come from one polygon, every target is reachable along
the graph from any point of its piece (a target in a round-eroded pocket no node could see
would leave a vehicle without a path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from numpy.typing import ArrayLike
from scipy.sparse.csgraph import shortest_path

from planner.errors import PlannerInputError
from planner.fast_region import RegionIndex, covers_points, covers_segments
from planner.freecells import FreeTessellation
from planner.freespace import FreeSpace

__all__ = [
    "DEFAULT_PATH_MARGIN_M",
    "Roadmap",
    "roadmap",
    "reachable_target",
    "free_path",
    "free_waypoints",
]

DEFAULT_PATH_MARGIN_M = 0.05
"""Extra clearance of the path's nodes and targets beyond the disc's radius, metres."""

_MITRE_LIMIT = 2.0


@dataclass(frozen=True, eq=False)
class Roadmap:
    """The visibility graph of F for discs of one radius (`roadmap`). Arrays are read-only."""

    clearance_m: float
    """Disc radius the graph is for, metres."""
    margin_m: float
    """The nodes' and targets' extra clearance, metres."""
    sight: shapely.Geometry
    """`F_r`: where the disc's centre may be; segments must lie in it (prepared)."""
    targets: shapely.Geometry
    """`M`: F eroded by r + m with mitred joins, where targets are taken (prepared). Its
    reflex vertices are the nodes, so any two of its points in one piece are joined by a
    path of the graph (the shortest path inside a polygon bends only at reflex vertices)."""
    nodes_enu_m: np.ndarray
    """`(k, 2)` the reflex vertices of F eroded by r + m with mitred joins, ENU metres."""
    dist_m: np.ndarray
    """`(k, k)` shortest path lengths between nodes through the graph, metres (inf: none)."""
    predecessors: np.ndarray
    """`(k, k)` int: the node before j on the shortest path from i to j (-9999: none)."""

    @cached_property
    def sight_index(self) -> RegionIndex:
        """`sight` indexed for the compiled predicates (`planner.fast_region`)."""
        return RegionIndex.of(self.sight)

    @cached_property
    def targets_index(self) -> RegionIndex:
        """`targets` indexed for the compiled predicates (`planner.fast_region`)."""
        return RegionIndex.of(self.targets)


def _reflex_vertices(geom: shapely.Geometry) -> np.ndarray:
    """Vertices where F turns right (interior angle above 180 degrees), rings oriented with F on the left."""
    out = []
    for poly in shapely.get_parts(shapely.orient_polygons(geom)):
        for ring in [poly.exterior, *poly.interiors]:
            v = np.asarray(ring.coords)[:-1]
            if len(v) < 3:
                continue
            prev, nxt = v - np.roll(v, 1, axis=0), np.roll(v, -1, axis=0) - v
            cross = prev[:, 0] * nxt[:, 1] - prev[:, 1] * nxt[:, 0]
            out.append(v[cross < 0.0])
    return np.concatenate(out) if out else np.zeros((0, 2))


def _segments(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """LineStrings from rows of a `(k, 2)` to rows of b `(k, 2)`."""
    coords = np.stack([a, b], axis=1)
    lines: np.ndarray = shapely.linestrings(coords)
    return lines


def roadmap(free_space: FreeSpace, clearance_m: float, *, margin_m: float = DEFAULT_PATH_MARGIN_M) -> Roadmap:
    """The visibility graph of `free_space` for discs of radius `clearance_m` (cached on F)."""
    r, m = float(clearance_m), float(margin_m)
    if not (math.isfinite(r) and r >= 0.0 and math.isfinite(m) and m > 0.0):
        raise PlannerInputError(f"clearance_m must be >= 0 and margin_m > 0, got {clearance_m!r}, {margin_m!r}")
    return free_space.cached(("roadmap", r, m), lambda: _build_roadmap(free_space, r, m))


def _build_roadmap(free_space: FreeSpace, r: float, m: float) -> Roadmap:
    sight = free_space.inflated(r)
    mitred = free_space.polygon.buffer(-(r + m), join_style="mitre", mitre_limit=_MITRE_LIMIT)
    shapely.prepare(mitred)
    targets = mitred
    nodes = _reflex_vertices(mitred) if not mitred.is_empty else np.zeros((0, 2))
    k = len(nodes)
    weights = np.zeros((k, k))
    if k > 1:
        i, j = np.triu_indices(k, 1)
        seen = shapely.covers(sight, _segments(nodes[i], nodes[j]))
        length = np.hypot(*(nodes[i] - nodes[j]).T)
        weights[i[seen], j[seen]] = length[seen]
        weights[j[seen], i[seen]] = length[seen]
    dist, pred = shortest_path(weights, method="D", directed=False, return_predecessors=True)
    for arr in (nodes, dist, pred):
        arr.setflags(write=False)
    out = Roadmap(
        clearance_m=r,
        margin_m=m,
        sight=sight,
        targets=targets,
        nodes_enu_m=nodes,
        dist_m=dist,
        predecessors=pred,
    )
    return out


def _sees(geom: shapely.Geometry, a: np.ndarray, b: np.ndarray) -> bool:
    if np.array_equal(a, b):
        return bool(shapely.covers(geom, shapely.Point(a)))
    return bool(shapely.covers(geom, shapely.LineString([a, b])))


def _sees_many(geom: shapely.Geometry, a: np.ndarray, b: np.ndarray, index: RegionIndex | None = None) -> np.ndarray:
    """`(k,)` bool: `_sees(geom, a[i], b[i])` for rows of a, b `(k, 2)` in one predicate call
    (a point where the rows are equal, else the segment: the same geometries `_sees` tests).
    With `index` (`geom` indexed, `planner.fast_region`): compiled, shapely for the close calls."""
    if index is not None:
        return covers_segments(index, a, b)
    same = (a == b).all(axis=1)
    out = np.zeros(len(a), dtype=bool)
    if same.any():
        out[same] = shapely.covers(geom, shapely.points(a[same]))
    if not same.all():
        out[~same] = shapely.covers(geom, _segments(a[~same], b[~same]))
    return out


def free_path(graph: Roadmap, start_enu_m: ArrayLike, goal_enu_m: ArrayLike) -> np.ndarray | None:
    """The shortest path `(k, 2)` from start to goal whose segments lie in `F_r` (start and goal
    included), or None when there is none (either end outside `F_r`, or no connection)."""
    s = np.asarray(start_enu_m, dtype=float)
    g = np.asarray(goal_enu_m, dtype=float)
    if _sees(graph.sight, s, g):
        return np.array([s, g])
    nodes = graph.nodes_enu_m
    k = len(nodes)
    if k == 0:
        return None
    from_s = _sees_many(graph.sight, np.broadcast_to(s, (k, 2)), nodes, graph.sight_index)
    to_g = _sees_many(graph.sight, nodes, np.broadcast_to(g, (k, 2)), graph.sight_index)
    if not from_s.any() or not to_g.any():
        return None
    a_idx, b_idx = np.flatnonzero(from_s), np.flatnonzero(to_g)
    total = (
        np.hypot(*(nodes[a_idx] - s).T)[:, None]
        + graph.dist_m[np.ix_(a_idx, b_idx)]
        + np.hypot(*(nodes[b_idx] - g).T)[None, :]
    )
    best = np.unravel_index(np.argmin(total), total.shape)
    if not np.isfinite(total[best]):
        return None
    a, b = int(a_idx[best[0]]), int(b_idx[best[1]])
    chain = [b]
    while chain[-1] != a:
        chain.append(int(graph.predecessors[a, chain[-1]]))
    return np.vstack([s, nodes[chain[::-1]], g])


def _nearest(geom: shapely.Geometry, point: shapely.Point) -> np.ndarray:
    """`(2,)` the point of `geom` nearest to `point`."""
    nearest: np.ndarray = np.asarray(shapely.shortest_line(geom, point).coords[0], dtype=float)
    return nearest


def _part_near(geom: shapely.Geometry, point: shapely.Point) -> shapely.Geometry:
    if geom.is_empty or isinstance(geom, shapely.Polygon):
        return geom
    parts = shapely.get_parts(geom)
    return parts[int(np.argmin(shapely.distance(parts, point)))]


def reachable_target(
    graph: Roadmap, piece: shapely.Geometry, pos_enu_m: ArrayLike, centroid_enu_m: ArrayLike
) -> np.ndarray:
    """`(2,)` the target of a vehicle at `pos_enu_m` whose own cell piece is `piece` (the module
    docstring): the centroid if it is in `piece ∩ M`, else that set's point nearest to it.

    `M` is taken in its piece nearest to the vehicle (a zone or a narrow passage can split it),
    so the target is reachable. With no such set (the cell is thinner than the disc there), the
    vehicle's own position if it is in `M`, else the nearest point of `M` to it.
    """
    x = np.asarray(pos_enu_m, dtype=float)
    cm = np.asarray(centroid_enu_m, dtype=float)
    stay: np.ndarray  # the vehicle's own position, as a new array
    here = shapely.Point(x)
    free = _part_near(graph.targets, here)
    cm_point = shapely.Point(cm)
    if not piece.is_empty and piece.covers(cm_point) and free.covers(cm_point):
        return cm
    region = piece.intersection(free) if not piece.is_empty else shapely.Polygon()
    if region.is_empty or region.area <= 0.0:
        if free.is_empty:
            stay = x.copy()
            return stay
        if free.covers(here):
            stay = x.copy()
            return stay
        return _nearest(free, here)
    return _nearest(region, cm_point)


_AT_NODE_M = 1e-6
"""A vehicle this close to a path point is at it: its waypoint is the point after."""


def _next_point(path: np.ndarray) -> np.ndarray:
    """The first point of `path[1:]` not at the start (a vehicle sitting on a node goes on)."""
    gaps = np.hypot(*(path[1:] - path[0]).T)
    far = np.flatnonzero(gaps > _AT_NODE_M)
    point: np.ndarray = path[1 + int(far[0])] if far.size else path[-1]
    return point


def free_waypoints(
    positions_enu_m: ArrayLike,
    tessellation: FreeTessellation,
    graph: Roadmap,
) -> tuple[np.ndarray, np.ndarray]:
    """Targets and next waypoints `(n, 2)`, `(n, 2)` of one swarm's vehicles (the module docstring).

    A vehicle whose target is in sight goes straight to it (Lloyd's law); one outside `F_r` (its
    disc overlaps a zone or leaves F) heads for the nearest point of `M`; one with no free
    path holds its position.
    """
    x = np.asarray(positions_enu_m, dtype=float).reshape(-1, 2)
    cms = np.asarray(tessellation.centroids_enu_m, dtype=float)
    targets = np.empty_like(x)
    waypoints = np.empty_like(x)
    # Common case first, for every vehicle at once: the centroid is in the cell, clear of zones
    # and in sight (Lloyd's law). `M` lies in F's interior, so for a centroid in `M`, "in the
    # free cell W_i" is "in the convex cell V_i" (W_i = V_i ∩ F): no free cell is built for it.
    straight = (
        _sees_many(graph.sight, x, cms, graph.sight_index)
        & covers_points(graph.targets_index, cms)
        & tessellation.in_cells(cms)
    )
    targets[straight] = waypoints[straight] = cms[straight]
    for i in np.flatnonzero(~straight).tolist():
        cm = cms[i]
        target = reachable_target(graph, tessellation.own_piece(i), x[i], cm)
        targets[i] = target
        if not graph.sight.covers(shapely.Point(x[i])):
            back = _part_near(graph.targets, shapely.Point(x[i]))
            waypoints[i] = x[i] if back.is_empty else _nearest(back, shapely.Point(x[i]))
            continue
        path = free_path(graph, x[i], target)
        waypoints[i] = x[i] if path is None else _next_point(path)
    return targets, waypoints


def zone_limit(
    positions_enu_m: ArrayLike,
    velocities_enu_m_s: ArrayLike,
    radii_m: ArrayLike,
    free_space: FreeSpace,
    *,
    dt_s: float,
    iterations: int = 30,
) -> tuple[np.ndarray, np.ndarray]:
    """Scale velocities down so no disc enters a zone or leaves F during the step: the segment
    `x -> x + v dt` must lie in `F_r` (`FreeSpace.inflated(r)`, every point at least r from F's
    boundary). Returns the velocities `(n, 2)` and which were limited `(n,)`.

    The largest safe fraction of v is found by bisection (`iterations` halvings, then the safe
    end kept). A vehicle already outside `F_r` keeps its velocity: the LP's obstacle lines then
    only let it move away (RVO2's collision cases), and stopping it would not help.
    """
    x = np.asarray(positions_enu_m, dtype=float).reshape(-1, 2)
    v = np.array(velocities_enu_m_s, dtype=float).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(radii_m, dtype=float), (len(x),))
    limited = np.zeros(len(x), dtype=bool)
    ends = x + v * dt_s
    # The common case for all vehicles of one radius at once (one predicate call, the same
    # geometry and coordinates as `_sees`): a vehicle standing still or whose step is clear.
    clear = (ends == x).all(axis=1)
    for radius in np.unique(r).tolist():
        group = np.flatnonzero(r == radius)
        clear[group] |= _sees_many(
            free_space.inflated(radius), x[group], ends[group], _inflated_index(free_space, radius)
        )
    for i in np.flatnonzero(~clear).tolist():
        region = free_space.inflated(float(r[i]))
        if not region.covers(shapely.Point(x[i])):
            continue
        lo, hi = 0.0, 1.0
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if _sees(region, x[i], x[i] + mid * v[i] * dt_s):
                lo = mid
            else:
                hi = mid
        v[i] *= lo
        limited[i] = True
    return v, limited


def _inflated_index(free_space: FreeSpace, clearance_m: float) -> RegionIndex:
    """`free_space.inflated(clearance_m)` indexed for the compiled predicates (cached on F)."""
    r = float(clearance_m)
    return free_space.cached(("inflated_index", r), lambda: RegionIndex.of(free_space.inflated(r)))
