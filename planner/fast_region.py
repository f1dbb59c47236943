"""Whether points and segments lie in a polygonal region, compiled, shapely for the close calls.

The free-space step asks one region, many times a step, whether it covers a segment (a disc's
step `x -> x + v dt` in `F_r`, `planner.freepath.zone_limit`; a vehicle's sight line to its target,
`free_waypoints`) or a point (a target in `M`): one shapely predicate per vehicle and view. A
region (a shapely Polygon or MultiPolygon, fixed for a mission: `FreeSpace.inflated`, a
roadmap's sets) is indexed once (`RegionIndex.of`): its rings' edges, a uniform grid over its
bounding box listing the edges that come within `4 eps` of each grid cell, and per grid cell a
reference point at least `_REF_CLEAR` grid cells (and `8 eps`) from every edge listed there, with
whether the region covers it (shapely, once).

A query is then decided in the kernel where the answer does not hang on rounding, and left to
shapely (`shapely.covers`, the same geometries as before) where it might:

- a point: the reference point's answer, flipped by each edge that crosses the segment from the
  reference point to the point (the segment lies in the grid cell, so only that cell's edges
  can cross it); close when an edge passes within `eps` of the point, or an edge's end or the
  point lies within `eps` of the other's line where they meet;
- a segment `a -> b`: in the region when `a` is and no edge comes within `eps` of the segment
  (it cannot leave the region without crossing its boundary); outside when it crosses an edge
  clear of both ends (each side of the crossing more than `eps` off the other's line: one side
  of a boundary edge is outside); close otherwise.

`eps` is `_EPS_REL` of the region's largest coordinate (at least 1 m): far above the rounding of
the orientation tests at that scale, far below anything a vehicle's geometry resolves. So the
answers are shapely's wherever the kernel gives one, and shapely's own where it does not
(`tests/planner/test_fast_region.py`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely
from numba import njit

if TYPE_CHECKING:
    from planner._types import FloatArray, IntArray

__all__ = ["RegionIndex", "covers_points", "covers_segments"]

_EPS_REL = 1e-11
"""Closeness below which the kernel leaves a query to shapely, as a share of the region's scale."""
_REF_CLEAR = 1e-3
"""A grid cell's reference point is at least this many grid cells from the edges listed there."""

_OUT = 0
_IN = 1
_CLOSE = 2


@dataclass(frozen=True, eq=False)
class RegionIndex:
    """A region's edges, grid and reference points for `covers_points` / `covers_segments`."""

    geometry: shapely.Geometry
    """The region itself (prepared), for the close calls."""
    edges: np.ndarray
    """`(E, 4)` every ring's edges: (east, north) of both ends."""
    grid: np.ndarray
    """`(6,)` origin east, origin north, cell size, columns, rows, eps (floats)."""
    edge_start: np.ndarray
    """`(cells + 1,)` where each grid cell's edges start in `edge_ids`."""
    edge_ids: np.ndarray
    """The edges of each grid cell, cell after cell."""
    refs: np.ndarray
    """`(cells, 2)` each grid cell's reference point."""
    ref_state: np.ndarray
    """`(cells,)` int: 1 the region covers the reference point, 0 it does not, 2 no reference
    point was found clear of the cell's edges (every query in the cell goes to shapely)."""

    @classmethod
    def of(cls, geometry: shapely.Geometry) -> RegionIndex:
        """Index a Polygon, MultiPolygon or empty geometry (prepares it)."""
        shapely.prepare(geometry)
        rings: list[np.ndarray] = []
        for poly in shapely.get_parts(geometry):
            if poly.is_empty:
                continue
            for ring in [poly.exterior, *poly.interiors]:
                v = np.asarray(ring.coords)[:-1]
                if len(v) >= 2:
                    rings.append(np.column_stack([v, np.roll(v, -1, axis=0)]))
        edges = np.ascontiguousarray(np.concatenate(rings) if rings else np.zeros((0, 4)), dtype=float)
        if len(edges):
            lo = np.minimum(edges[:, 0:2].min(axis=0), edges[:, 2:4].min(axis=0))
            hi = np.maximum(edges[:, 0:2].max(axis=0), edges[:, 2:4].max(axis=0))
        else:
            lo = hi = np.zeros(2)
        scale = max(1.0, float(np.abs(np.concatenate([lo, hi])).max()))
        eps = _EPS_REL * scale
        ex, ey = float(hi[0] - lo[0]), float(hi[1] - lo[1])
        span = max(ex, ey, eps)
        h = max(math.sqrt(max(ex * ey, 0.0) / max(len(edges), 1)), span / 2048.0)
        gx, gy = int(ex / h) + 1, int(ey / h) + 1
        edge_start, edge_ids = _edge_lists(edges, float(lo[0]), float(lo[1]), h, gx, gy, 4.0 * eps)
        clear = max(_REF_CLEAR * h, 8.0 * eps)
        refs, found = _reference_points(edges, float(lo[0]), float(lo[1]), h, gx, gy, edge_start, edge_ids, clear)
        covered = shapely.covers(geometry, shapely.points(refs)) if len(refs) else np.zeros(0, dtype=bool)
        ref_state = np.where(found, covered.astype(np.int64), _CLOSE).astype(np.int64)
        grid = np.array([lo[0], lo[1], h, gx, gy, eps], dtype=float)
        out = cls(
            geometry=geometry,
            edges=edges,
            grid=grid,
            edge_start=edge_start,
            edge_ids=edge_ids,
            refs=refs,
            ref_state=ref_state,
        )
        for arr in (edges, grid, edge_start, edge_ids, refs, ref_state):
            arr.setflags(write=False)
        return out


@njit(cache=True)
def _cell_range(lo: float, hi: float, origin: float, h: float, cells: int) -> tuple[int, int]:
    a = min(max(int(math.floor((lo - origin) / h)), 0), cells - 1)
    b = min(max(int(math.floor((hi - origin) / h)), 0), cells - 1)
    return a, b


@njit(cache=True)
def _edge_lists(
    edges: FloatArray, x0: float, y0: float, h: float, gx: int, gy: int, pad: float
) -> tuple[IntArray, IntArray]:
    """CSR lists `(start, ids)` of the edges whose boxes, padded by `pad`, meet each grid cell
    (so a cell lists every edge within `pad` of it)."""
    counts = np.zeros(gx * gy + 1, dtype=np.int64)
    for e in range(edges.shape[0]):
        ix0, ix1 = _cell_range(min(edges[e, 0], edges[e, 2]) - pad, max(edges[e, 0], edges[e, 2]) + pad, x0, h, gx)
        iy0, iy1 = _cell_range(min(edges[e, 1], edges[e, 3]) - pad, max(edges[e, 1], edges[e, 3]) + pad, y0, h, gy)
        for iy in range(iy0, iy1 + 1):
            for ix in range(ix0, ix1 + 1):
                counts[iy * gx + ix + 1] += 1
    start = np.cumsum(counts)
    ids = np.empty(start[-1], dtype=np.int64)
    fill = start[:-1].copy()
    for e in range(edges.shape[0]):
        ix0, ix1 = _cell_range(min(edges[e, 0], edges[e, 2]) - pad, max(edges[e, 0], edges[e, 2]) + pad, x0, h, gx)
        iy0, iy1 = _cell_range(min(edges[e, 1], edges[e, 3]) - pad, max(edges[e, 1], edges[e, 3]) + pad, y0, h, gy)
        for iy in range(iy0, iy1 + 1):
            for ix in range(ix0, ix1 + 1):
                c = iy * gx + ix
                ids[fill[c]] = e
                fill[c] += 1
    return start, ids


@njit(cache=True)
def _point_segment_distance(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    dx = bx - ax
    dy = by - ay
    len_sq = dx * dx + dy * dy
    t = 0.0
    if len_sq > 0.0:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / len_sq, 0.0), 1.0)
    return math.hypot(px - (ax + t * dx), py - (ay + t * dy))


@njit(cache=True)
def _reference_points(
    edges: FloatArray,
    x0: float,
    y0: float,
    h: float,
    gx: int,
    gy: int,
    edge_start: IntArray,
    edge_ids: IntArray,
    clear: float,
) -> tuple[FloatArray, np.ndarray]:
    """Each grid cell's reference point, in the middle half of the cell and at least `clear`
    from the cell's edges, and whether one was found."""
    cells = gx * gy
    refs = np.empty((cells, 2))
    found = np.zeros(cells, dtype=np.bool_)
    for c in range(cells):
        ix = c % gx
        iy = c // gx
        for k in range(17):
            # The centre first, then points of a fixed low-discrepancy set in the middle half.
            fx = 0.5 if k == 0 else 0.25 + 0.5 * ((k * 0.6180339887498949) % 1.0)
            fy = 0.5 if k == 0 else 0.25 + 0.5 * ((k * 0.7548776662466927) % 1.0)
            rx = x0 + (ix + fx) * h
            ry = y0 + (iy + fy) * h
            ok = True
            for q in range(edge_start[c], edge_start[c + 1]):
                e = edge_ids[q]
                if _point_segment_distance(rx, ry, edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]) < clear:
                    ok = False
                    break
            if ok:
                refs[c, 0] = rx
                refs[c, 1] = ry
                found[c] = True
                break
        if not found[c]:
            refs[c, 0] = x0 + (ix + 0.5) * h
            refs[c, 1] = y0 + (iy + 0.5) * h
    return refs, found


@njit(cache=True)
def _side(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> float:
    """Signed distance of p from the line a -> b (positive on its left); 0 for a == b."""
    dx = bx - ax
    dy = by - ay
    length = math.hypot(dx, dy)
    if not length > 0.0:
        return 0.0
    return (dx * (py - ay) - dy * (px - ax)) / length


@njit(cache=True)
def _meet(ax: float, ay: float, bx: float, by: float, cx: float, cy: float, dx: float, dy: float, eps: float) -> int:
    """How segment a-b meets segment c-d: 0 apart (more than `eps`, certain), 1 a proper crossing
    clear of every end (certain), 2 close (within `eps` somewhere: undecided)."""
    if _segments_apart(ax, ay, bx, by, cx, cy, dx, dy, eps):
        return 0
    s_c = _side(ax, ay, bx, by, cx, cy)
    s_d = _side(ax, ay, bx, by, dx, dy)
    s_a = _side(cx, cy, dx, dy, ax, ay)
    s_b = _side(cx, cy, dx, dy, bx, by)
    if (
        abs(s_c) > eps
        and abs(s_d) > eps
        and abs(s_a) > eps
        and abs(s_b) > eps
        and (s_c > 0.0) != (s_d > 0.0)
        and (s_a > 0.0) != (s_b > 0.0)
    ):
        return 1
    return 2


@njit(cache=True)
def _segments_apart(
    ax: float, ay: float, bx: float, by: float, cx: float, cy: float, dx: float, dy: float, eps: float
) -> bool:
    """Whether segments a-b and c-d are more than `eps` apart (certain to rounding)."""
    if (
        min(ax, bx) - eps > max(cx, dx)
        or max(ax, bx) + eps < min(cx, dx)
        or min(ay, by) - eps > max(cy, dy)
        or max(ay, by) + eps < min(cy, dy)
    ):
        return True
    # Both ends of one segment on one side of the other's line by more than eps: no crossing,
    # and then the distance is an end's distance to the other segment.
    s_c = _side(ax, ay, bx, by, cx, cy)
    s_d = _side(ax, ay, bx, by, dx, dy)
    s_a = _side(cx, cy, dx, dy, ax, ay)
    s_b = _side(cx, cy, dx, dy, bx, by)
    separated = (s_c > eps and s_d > eps) or (s_c < -eps and s_d < -eps)
    separated = separated or (s_a > eps and s_b > eps) or (s_a < -eps and s_b < -eps)
    if not separated:
        return False
    d = min(
        min(_point_segment_distance(ax, ay, cx, cy, dx, dy), _point_segment_distance(bx, by, cx, cy, dx, dy)),
        min(_point_segment_distance(cx, cy, ax, ay, bx, by), _point_segment_distance(dx, dy, ax, ay, bx, by)),
    )
    return d > 2.0 * eps


@njit(cache=True)
def _point_state(
    px: float,
    py: float,
    edges: FloatArray,
    grid: FloatArray,
    edge_start: IntArray,
    edge_ids: IntArray,
    refs: FloatArray,
    ref_state: IntArray,
) -> int:
    """_IN, _OUT or _CLOSE for the point (module docstring)."""
    x0 = grid[0]
    y0 = grid[1]
    h = grid[2]
    gx = int(grid[3])
    gy = int(grid[4])
    eps = grid[5]
    if edges.shape[0] == 0:
        return _OUT
    if px < x0 - eps or py < y0 - eps or px > x0 + gx * h + eps or py > y0 + gy * h + eps:
        return _OUT  # beyond the edges' box (the grid holds it)
    ix, _ = _cell_range(px, px, x0, h, gx)
    iy, _ = _cell_range(py, py, y0, h, gy)
    c = iy * gx + ix
    state = ref_state[c]
    if state == _CLOSE:
        return _CLOSE
    rx = refs[c, 0]
    ry = refs[c, 1]
    inside = state == _IN
    for q in range(edge_start[c], edge_start[c + 1]):
        e = edge_ids[q]
        meet = _meet(rx, ry, px, py, edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3], eps)
        if meet == 2:
            return _CLOSE
        if meet == 1:
            inside = not inside
    return _IN if inside else _OUT


@njit(cache=True)
def _segment_state(
    ax: float,
    ay: float,
    bx: float,
    by: float,
    edges: FloatArray,
    grid: FloatArray,
    edge_start: IntArray,
    edge_ids: IntArray,
    refs: FloatArray,
    ref_state: IntArray,
    seen: IntArray,
    stamp: int,
) -> int:
    """_IN (the region covers the segment), _OUT or _CLOSE (module docstring)."""
    x0 = grid[0]
    y0 = grid[1]
    h = grid[2]
    gx = int(grid[3])
    gy = int(grid[4])
    eps = grid[5]
    scale = eps / _EPS_REL
    if max(max(abs(ax), abs(ay)), max(abs(bx), abs(by))) > 4.0 * scale:
        return _CLOSE  # far beyond the region's scale: its rounding is not eps's
    start = _point_state(ax, ay, edges, grid, edge_start, edge_ids, refs, ref_state)
    if start == _CLOSE:
        return _CLOSE
    if edges.shape[0] == 0:
        return _OUT
    lo_x = min(ax, bx) - eps
    hi_x = max(ax, bx) + eps
    lo_y = min(ay, by) - eps
    hi_y = max(ay, by) + eps
    if hi_x < x0 or hi_y < y0 or lo_x > x0 + gx * h or lo_y > y0 + gy * h:
        return start  # the segment's box misses every edge's
    ix0, ix1 = _cell_range(lo_x, hi_x, x0, h, gx)
    iy0, iy1 = _cell_range(lo_y, hi_y, y0, h, gy)
    close = False
    for iy in range(iy0, iy1 + 1):
        for ix in range(ix0, ix1 + 1):
            c = iy * gx + ix
            for q in range(edge_start[c], edge_start[c + 1]):
                e = edge_ids[q]
                if seen[e] == stamp:
                    continue
                seen[e] = stamp
                meet = _meet(ax, ay, bx, by, edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3], eps)
                if meet == 1:
                    return _OUT  # it crosses the boundary clear of every end: a part is outside
                if meet == 2:
                    close = True
    return _CLOSE if close else start


@njit(cache=True)
def _points_kernel(
    pts: FloatArray,
    edges: FloatArray,
    grid: FloatArray,
    edge_start: IntArray,
    edge_ids: IntArray,
    refs: FloatArray,
    ref_state: IntArray,
    out: IntArray,
) -> None:
    for i in range(pts.shape[0]):
        out[i] = _point_state(pts[i, 0], pts[i, 1], edges, grid, edge_start, edge_ids, refs, ref_state)


@njit(cache=True)
def _segments_kernel(
    a: FloatArray,
    b: FloatArray,
    edges: FloatArray,
    grid: FloatArray,
    edge_start: IntArray,
    edge_ids: IntArray,
    refs: FloatArray,
    ref_state: IntArray,
    out: IntArray,
) -> None:
    seen = np.full(edges.shape[0], -1, dtype=np.int64)
    for i in range(a.shape[0]):
        if a[i, 0] == b[i, 0] and a[i, 1] == b[i, 1]:
            out[i] = _point_state(a[i, 0], a[i, 1], edges, grid, edge_start, edge_ids, refs, ref_state)
        else:
            out[i] = _segment_state(
                a[i, 0], a[i, 1], b[i, 0], b[i, 1], edges, grid, edge_start, edge_ids, refs, ref_state, seen, i
            )


def covers_points(index: RegionIndex, points_enu_m: FloatArray) -> np.ndarray:
    """`(k,)` bool: `shapely.covers(index.geometry, shapely.points(points_enu_m (k, 2)))`."""
    pts = np.ascontiguousarray(points_enu_m, dtype=float).reshape(-1, 2)
    state = np.empty(len(pts), dtype=np.int64)
    _points_kernel(pts, index.edges, index.grid, index.edge_start, index.edge_ids, index.refs, index.ref_state, state)
    out: np.ndarray = state == _IN
    close = np.flatnonzero(state == _CLOSE)
    if close.size:
        out[close] = shapely.covers(index.geometry, shapely.points(pts[close]))
    return out


def covers_segments(index: RegionIndex, a_enu_m: FloatArray, b_enu_m: FloatArray) -> np.ndarray:
    """`(k,)` bool: whether the region covers each segment `a[i] -> b[i]` (a point where they are
    equal), as `shapely.covers` of the LineString (or Point) says."""
    a = np.ascontiguousarray(a_enu_m, dtype=float).reshape(-1, 2)
    b = np.ascontiguousarray(b_enu_m, dtype=float).reshape(-1, 2)
    state = np.empty(len(a), dtype=np.int64)
    _segments_kernel(
        a, b, index.edges, index.grid, index.edge_start, index.edge_ids, index.refs, index.ref_state, state
    )
    out: np.ndarray = state == _IN
    close = np.flatnonzero(state == _CLOSE)
    if close.size:
        same = (a[close] == b[close]).all(axis=1)
        geoms = np.empty(close.size, dtype=object)
        if same.any():
            geoms[same] = shapely.points(a[close][same])
        if not same.all():
            geoms[~same] = shapely.linestrings(np.stack([a[close][~same], b[close][~same]], axis=1))
        out[close] = shapely.covers(index.geometry, geoms)
    return out
