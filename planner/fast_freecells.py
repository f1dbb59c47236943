"""The cut of the Voronoi cells by a non-convex free space F, compiled (`planner.freecells`' path).

F is fixed for a mission, so it is decomposed once (`free_pieces`, cached on the `FreeSpace`):
the triangles of its constrained Delaunay triangulation (shapely's, the one `planner.freecells`
integrates cut cells by; their union is F, holes excluded), F's boundary edges (the outer ring
and every zone's), and a uniform grid over F's bounding box listing the triangles and the edges
whose bounding boxes meet each grid cell.

`cut_cells` then takes the swarms' convex cells `V_i` as the compiled step's first stage builds
them (`planner.fast_cells._cells`: vertices relative to each generator, counter-clockwise) and,
for each cell:

1. its bounding box (padded by `_PAD_REL` of F's extent) against the boundary edges listed in
   the grid cells it meets: when no edge's box meets it, `V_i` does not meet F's boundary, so it
   lies wholly in F or wholly outside; a triangle holding one of its vertices says it is in F
   (`W_i = V_i`, the moments of `V_i`), a vertex outside F's bounding box says it is outside
   (`W_i` empty);
2. otherwise (and when no triangle is found for that vertex), `V_i` is clipped by each triangle
   whose box meets its own (Sutherland-Hodgman by the triangle's three edges,
   `planner.fast_cells._clip`) and the pieces' moments are summed: the pieces tile `W_i = V_i ∩ F`,
   overlapping along edges only. A cell whose pieces add up to its own area to `_SAME_REL` is
   in F (the moments of `V_i`, as `planner.freecells` takes a cell F covers); one whose pieces add
   up to at most `_SAME_REL` of its area is empty (the rounding residue of a cell that touches F
   from outside: a zone's edge, the L's straight sides); the others are cut.

The moments (mass, first moment and polar moment about the generator) of a uniform density are
summed in the kernel, in coordinates relative to the generator; for any other density the kernel
writes each cell's pieces (the whole cell for one in F) as ENU polygons, which the density's
batched moments integrate (`planner.voronoi._moments_batch`, as `planner.freecells` integrates
its triangles). Results equal `planner.freecells`' shapely path to rounding
(`tests/planner/test_fast_freecells.py` holds them to 1e-9).

numba's disk cache (`cache=True`) is keyed on this file's source only: after an edit to
`planner.fast_cells._clip`, touch this file (or clear its `__pycache__`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely
from numba import njit

from planner.fast_cells import _clip

if TYPE_CHECKING:
    from planner._types import BoolArray, FloatArray, IntArray
    from planner.freespace import FreeSpace

__all__ = ["FreePieces", "free_pieces", "cut_cells", "in_convex_cells", "EMPTY", "WHOLE", "CUT"]

EMPTY = 0
"""`cut_cells` state: the cell has no free part (mass 0)."""
WHOLE = 1
"""`cut_cells` state: the cell lies in F (its free part is the convex cell)."""
CUT = 2
"""`cut_cells` state: F cuts the cell (its free part is `V_i ∩ F`, built by shapely when read)."""

_SAME_REL = 1e-12
"""Pieces adding up to the cell's area within this share make it whole; to at most this share, empty."""
_PAD_REL = 1e-9
"""Cell boxes are padded by this share of F's extent before they are tested against the edges."""


@dataclass(frozen=True, eq=False)
class FreePieces:
    """F decomposed for `cut_cells` (`free_pieces`). Arrays are read-only."""

    triangles: np.ndarray
    """`(T, 3, 2)` the triangles of F's constrained Delaunay triangulation, counter-clockwise, ENU m."""
    tri_boxes: np.ndarray
    """`(T, 4)` each triangle's box: min east, min north, max east, max north."""
    edges: np.ndarray
    """`(E, 4)` F's boundary edges: (east, north) of both ends."""
    grid: np.ndarray
    """`(5,)` the grid: origin east, origin north, cell size, columns, rows (as floats)."""
    tri_start: np.ndarray
    """`(cells + 1,)` where each grid cell's triangles start in `tri_ids`."""
    tri_ids: np.ndarray
    """The triangles of each grid cell, cell after cell."""
    edge_start: np.ndarray
    """`(cells + 1,)` where each grid cell's edges start in `edge_ids`."""
    edge_ids: np.ndarray
    """The edges of each grid cell, cell after cell."""
    pad_m: float
    """The cell boxes' padding, metres (`_PAD_REL` of F's extent)."""


def _ccw_triangles(polygon: shapely.Geometry) -> np.ndarray:
    """`(T, 3, 2)` the constrained Delaunay triangles of `polygon`, counter-clockwise, none flat."""
    parts = shapely.get_parts(shapely.constrained_delaunay_triangles(polygon))
    if len(parts) == 0:
        return np.zeros((0, 3, 2))
    coords = shapely.get_coordinates(parts).reshape(len(parts), 4, 2)[:, :3, :].copy()
    a, b, c = coords[:, 0], coords[:, 1], coords[:, 2]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    cw = cross < 0.0
    coords[cw] = coords[cw][:, ::-1]
    out: np.ndarray = np.ascontiguousarray(coords[cross != 0.0])
    return out


def _ring_edges(free_space: FreeSpace) -> np.ndarray:
    rings = [free_space.outer_enu_m, *free_space.holes_enu_m]
    out = [np.column_stack([r, np.roll(r, -1, axis=0)]) for r in rings]
    return np.ascontiguousarray(np.concatenate(out), dtype=float)


@njit(cache=True)
def _grid_lists(boxes: FloatArray, x0: float, y0: float, h: float, gx: int, gy: int) -> tuple[IntArray, IntArray]:
    """CSR lists `(start (gx * gy + 1,), ids)` of the boxes `(k, 4)` meeting each grid cell."""
    counts = np.zeros(gx * gy + 1, dtype=np.int64)
    for k in range(boxes.shape[0]):
        ix0, iy0, ix1, iy1 = _box_cells(boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3], x0, y0, h, gx, gy)
        for iy in range(iy0, iy1 + 1):
            for ix in range(ix0, ix1 + 1):
                counts[iy * gx + ix + 1] += 1
    start = np.cumsum(counts)
    ids = np.empty(start[-1], dtype=np.int64)
    fill = start[:-1].copy()
    for k in range(boxes.shape[0]):
        ix0, iy0, ix1, iy1 = _box_cells(boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3], x0, y0, h, gx, gy)
        for iy in range(iy0, iy1 + 1):
            for ix in range(ix0, ix1 + 1):
                c = iy * gx + ix
                ids[fill[c]] = k
                fill[c] += 1
    return start, ids


@njit(cache=True)
def _box_cells(
    lo_x: float, lo_y: float, hi_x: float, hi_y: float, x0: float, y0: float, h: float, gx: int, gy: int
) -> tuple[int, int, int, int]:
    """The grid cells `(ix0, iy0, ix1, iy1)` (inclusive, clamped to the grid) a box meets."""
    ix0 = min(max(int(math.floor((lo_x - x0) / h)), 0), gx - 1)
    iy0 = min(max(int(math.floor((lo_y - y0) / h)), 0), gy - 1)
    ix1 = min(max(int(math.floor((hi_x - x0) / h)), 0), gx - 1)
    iy1 = min(max(int(math.floor((hi_y - y0) / h)), 0), gy - 1)
    return ix0, iy0, ix1, iy1


def _build_pieces(free_space: FreeSpace) -> FreePieces:
    triangles = _ccw_triangles(free_space.polygon)
    tri_boxes = np.ascontiguousarray(np.concatenate([triangles.min(axis=1), triangles.max(axis=1)], axis=1))
    edges = _ring_edges(free_space)
    edge_boxes = np.ascontiguousarray(
        np.column_stack(
            [
                np.minimum(edges[:, 0], edges[:, 2]),
                np.minimum(edges[:, 1], edges[:, 3]),
                np.maximum(edges[:, 0], edges[:, 2]),
                np.maximum(edges[:, 1], edges[:, 3]),
            ]
        )
    )
    lo = free_space.outer_enu_m.min(axis=0)
    hi = free_space.outer_enu_m.max(axis=0)
    span = float(np.max(hi - lo))
    # About one grid cell per triangle and edge: each lists a few of either.
    items = len(triangles) + len(edges)
    ex, ey = float(hi[0] - lo[0]), float(hi[1] - lo[1])
    h = max(math.sqrt(ex * ey / items), span / 2048.0)
    gx, gy = int(ex / h) + 1, int(ey / h) + 1
    tri_start, tri_ids = _grid_lists(tri_boxes, float(lo[0]), float(lo[1]), h, gx, gy)
    edge_start, edge_ids = _grid_lists(edge_boxes, float(lo[0]), float(lo[1]), h, gx, gy)
    grid = np.array([lo[0], lo[1], h, gx, gy], dtype=float)
    pieces = FreePieces(
        triangles=triangles,
        tri_boxes=tri_boxes,
        edges=edges,
        grid=grid,
        tri_start=tri_start,
        tri_ids=tri_ids,
        edge_start=edge_start,
        edge_ids=edge_ids,
        pad_m=_PAD_REL * max(span, 1.0),
    )
    for arr in (triangles, tri_boxes, edges, grid, tri_start, tri_ids, edge_start, edge_ids):
        arr.setflags(write=False)
    return pieces


def free_pieces(free_space: FreeSpace) -> FreePieces:
    """F's triangles, edges and grid for `cut_cells` (built once, cached on F)."""
    return free_space.cached(("free_pieces",), lambda: _build_pieces(free_space))


@njit(cache=True)
def _polygon_sums(poly: FloatArray, m: int) -> tuple[float, float, float, float]:
    """Shoelace sums `(2 area, 6 first x, 6 first y, 12 polar)` of `poly[:m]` about the origin
    (`planner.density.polygon_moments_batch`'s, unscaled)."""
    area2 = 0.0
    fx = 0.0
    fy = 0.0
    polar = 0.0
    for v in range(m):
        w = v + 1 if v + 1 < m else 0
        px = poly[v, 0]
        py = poly[v, 1]
        qx = poly[w, 0]
        qy = poly[w, 1]
        cross = px * qy - qx * py
        area2 += cross
        fx += (px + qx) * cross
        fy += (py + qy) * cross
        polar += (px * px + px * qx + qx * qx + py * py + py * qy + qy * qy) * cross
    return area2, fx, fy, polar


@njit(cache=True)
def _in_triangle(tri: FloatArray, t: int, gx_: float, gy_: float, px: float, py: float) -> bool:
    """Whether the point `(px, py)` (relative to `(gx_, gy_)`) is in triangle t (closed)."""
    for e in range(3):
        f = e + 1 if e < 2 else 0
        ax = tri[t, e, 0] - gx_
        ay = tri[t, e, 1] - gy_
        bx = tri[t, f, 0] - gx_
        by = tri[t, f, 1] - gy_
        if (bx - ax) * (py - ay) - (by - ay) * (px - ax) < 0.0:
            return False
    return True


@njit(cache=True)
def _cut_kernel(
    pos: FloatArray,
    cell_buf: FloatArray,
    cell_count: IntArray,
    triangles: FloatArray,
    tri_boxes: FloatArray,
    edges: FloatArray,
    grid: FloatArray,
    tri_start: IntArray,
    tri_ids: IntArray,
    edge_start: IntArray,
    edge_ids: IntArray,
    pad: float,
    write_pieces: bool,
    state: IntArray,
    sums: FloatArray,
    piece_v: FloatArray,
    piece_ptr: IntArray,
    piece_owner: IntArray,
    counts: IntArray,
) -> int:
    """Each cell's state and uniform shoelace sums `(n, 4)` (module docstring); with
    `write_pieces`, the pieces as ENU polygons `piece_v[piece_ptr[p]:piece_ptr[p + 1]]` of cell
    `piece_owner[p]`, `counts` = (pieces, vertices) written. Returns 0, or -1 when the piece
    buffers are full (the caller grows them and calls again)."""
    n = pos.shape[0]
    x0 = grid[0]
    y0 = grid[1]
    h = grid[2]
    gx = int(grid[3])
    gy = int(grid[4])
    x_end = x0 + gx * h
    y_end = y0 + gy * h
    room = cell_buf.shape[1] + 8
    poly_a = np.empty((room, 2))
    poly_b = np.empty((room, 2))
    tri_seen = np.full(triangles.shape[0], -1, dtype=np.int64)
    n_pieces = 0
    n_vertices = 0
    piece_ptr[0] = 0
    for a in range(n):
        m = cell_count[a]
        state[a] = EMPTY
        for k in range(4):
            sums[a, k] = 0.0
        if m < 3:
            continue
        gxa = pos[a, 0]
        gya = pos[a, 1]
        c_area2, c_fx, c_fy, c_polar = _polygon_sums(cell_buf[a], m)
        if not c_area2 > 0.0:
            continue
        lo_x = math.inf
        lo_y = math.inf
        hi_x = -math.inf
        hi_y = -math.inf
        for v in range(m):
            lo_x = min(lo_x, cell_buf[a, v, 0])
            lo_y = min(lo_y, cell_buf[a, v, 1])
            hi_x = max(hi_x, cell_buf[a, v, 0])
            hi_y = max(hi_y, cell_buf[a, v, 1])
        lo_x += gxa - pad
        lo_y += gya - pad
        hi_x += gxa + pad
        hi_y += gya + pad
        if hi_x < x0 or hi_y < y0 or lo_x > x_end or lo_y > y_end:
            continue  # beyond F's box: no free part
        ix0, iy0, ix1, iy1 = _box_cells(lo_x, lo_y, hi_x, hi_y, x0, y0, h, gx, gy)
        # 1. Does any boundary edge's box meet the cell's?
        near_edge = False
        for iy in range(iy0, iy1 + 1):
            for ix in range(ix0, ix1 + 1):
                c = iy * gx + ix
                for q in range(edge_start[c], edge_start[c + 1]):
                    e = edge_ids[q]
                    if (
                        min(edges[e, 0], edges[e, 2]) <= hi_x
                        and max(edges[e, 0], edges[e, 2]) >= lo_x
                        and min(edges[e, 1], edges[e, 3]) <= hi_y
                        and max(edges[e, 1], edges[e, 3]) >= lo_y
                    ):
                        near_edge = True
                        break
                if near_edge:
                    break
            if near_edge:
                break
        whole = False
        if not near_edge:
            # In F or outside it: a triangle holding vertex 0 says which.
            vx = cell_buf[a, 0, 0] + gxa
            vy = cell_buf[a, 0, 1] + gya
            if vx < x0 or vy < y0 or vx > x_end or vy > y_end:
                continue  # outside F's box, and off F's boundary: outside F
            vix, viy, _, _ = _box_cells(vx, vy, vx, vy, x0, y0, h, gx, gy)
            c = viy * gx + vix
            for q in range(tri_start[c], tri_start[c + 1]):
                if _in_triangle(triangles, tri_ids[q], gxa, gya, cell_buf[a, 0, 0], cell_buf[a, 0, 1]):
                    whole = True
                    break
        first_piece = n_pieces
        first_vertex = n_vertices
        if not whole:
            # 2. Clip the cell by every triangle whose box meets its own.
            f_area2 = 0.0
            f_fx = 0.0
            f_fy = 0.0
            f_polar = 0.0
            for iy in range(iy0, iy1 + 1):
                for ix in range(ix0, ix1 + 1):
                    c = iy * gx + ix
                    for q in range(tri_start[c], tri_start[c + 1]):
                        t = tri_ids[q]
                        if tri_seen[t] == a:
                            continue
                        tri_seen[t] = a
                        if (
                            tri_boxes[t, 0] > hi_x
                            or tri_boxes[t, 2] < lo_x
                            or tri_boxes[t, 1] > hi_y
                            or tri_boxes[t, 3] < lo_y
                        ):
                            continue
                        for v in range(m):
                            poly_a[v, 0] = cell_buf[a, v, 0]
                            poly_a[v, 1] = cell_buf[a, v, 1]
                        k = m
                        for e in range(3):
                            f = e + 1 if e < 2 else 0
                            ax = triangles[t, e, 0] - gxa
                            ay = triangles[t, e, 1] - gya
                            dx = triangles[t, f, 0] - gxa - ax
                            dy = triangles[t, f, 1] - gya - ay
                            # Inside: left of a -> b, dy x - dx y <= dy ax - dx ay.
                            k = _clip(poly_a, k, dy, -dx, dy * ax - dx * ay, poly_b)
                            if k < 0:
                                return -2  # cannot happen: a convex polygon gains one vertex per cut
                            for v in range(k):
                                poly_a[v, 0] = poly_b[v, 0]
                                poly_a[v, 1] = poly_b[v, 1]
                            if k < 3:
                                break
                        if k < 3:
                            continue
                        p_area2, p_fx, p_fy, p_polar = _polygon_sums(poly_a, k)
                        if not p_area2 > 0.0:
                            continue
                        f_area2 += p_area2
                        f_fx += p_fx
                        f_fy += p_fy
                        f_polar += p_polar
                        if write_pieces:
                            if n_pieces + 1 > piece_owner.shape[0] or n_vertices + k > piece_v.shape[0]:
                                return -1
                            for v in range(k):
                                piece_v[n_vertices + v, 0] = poly_a[v, 0] + gxa
                                piece_v[n_vertices + v, 1] = poly_a[v, 1] + gya
                            n_vertices += k
                            piece_owner[n_pieces] = a
                            n_pieces += 1
                            piece_ptr[n_pieces] = n_vertices
            if abs(f_area2 - c_area2) <= _SAME_REL * c_area2:
                whole = True
            elif f_area2 <= _SAME_REL * c_area2:
                n_pieces = first_piece
                n_vertices = first_vertex
                continue  # empty
            else:
                state[a] = CUT
                sums[a, 0] = f_area2
                sums[a, 1] = f_fx
                sums[a, 2] = f_fy
                sums[a, 3] = f_polar
        if whole:
            n_pieces = first_piece
            n_vertices = first_vertex
            state[a] = WHOLE
            sums[a, 0] = c_area2
            sums[a, 1] = c_fx
            sums[a, 2] = c_fy
            sums[a, 3] = c_polar
            if write_pieces:
                if n_pieces + 1 > piece_owner.shape[0] or n_vertices + m > piece_v.shape[0]:
                    return -1
                for v in range(m):
                    piece_v[n_vertices + v, 0] = cell_buf[a, v, 0] + gxa
                    piece_v[n_vertices + v, 1] = cell_buf[a, v, 1] + gya
                n_vertices += m
                piece_owner[n_pieces] = a
                n_pieces += 1
                piece_ptr[n_pieces] = n_vertices
    counts[0] = n_pieces
    counts[1] = n_vertices
    return 0


def cut_cells(
    positions_enu_m: FloatArray,
    cell_buf: FloatArray,
    cell_count: IntArray,
    free_space: FreeSpace,
    *,
    pieces: bool,
) -> tuple[IntArray, FloatArray, tuple[FloatArray, IntArray, IntArray] | None]:
    """The convex cells `cell_buf[a, :cell_count[a]]` (relative to `positions_enu_m[a]`) cut by
    F (module docstring): each cell's state `(n,)` (EMPTY, WHOLE, CUT), the uniform moments
    `(n, 4)` of its free part about its generator (area, first east, first north, polar; phi = 1),
    and with `pieces` the free parts as ENU polygons `(vertices (V, 2), indptr (P + 1,), owner (P,))`."""
    fp = free_pieces(free_space)
    n = len(positions_enu_m)
    state = np.zeros(n, dtype=np.int64)
    sums = np.zeros((n, 4))
    counts = np.zeros(2, dtype=np.int64)
    cap_p = 4 * n + 16 if pieces else 1
    cap_v = 8 * int(cell_count.sum()) + 64 if pieces else 1
    while True:
        piece_v = np.empty((cap_v, 2))
        piece_ptr = np.zeros(cap_p + 1, dtype=np.int64)
        piece_owner = np.empty(cap_p, dtype=np.int64)
        status = _cut_kernel(
            positions_enu_m,
            cell_buf,
            cell_count,
            fp.triangles,
            fp.tri_boxes,
            fp.edges,
            fp.grid,
            fp.tri_start,
            fp.tri_ids,
            fp.edge_start,
            fp.edge_ids,
            fp.pad_m,
            pieces,
            state,
            sums,
            piece_v,
            piece_ptr,
            piece_owner,
            counts,
        )
        if status == 0:
            break
        if status != -1:  # pragma: no cover - _clip's room is the cell's plus 8
            raise RuntimeError(f"cut_cells: kernel status {status}")
        cap_p, cap_v = 2 * cap_p, 2 * cap_v
    area2 = sums[:, 0]
    moments = np.column_stack([area2 * 0.5, sums[:, 1] / 6.0, sums[:, 2] / 6.0, sums[:, 3] / 12.0])
    if not pieces:
        return state, moments, None
    p, v = int(counts[0]), int(counts[1])
    return state, moments, (piece_v[:v], piece_ptr[: p + 1], piece_owner[:p])


@njit(cache=True)
def _in_convex_cells_kernel(
    vertices: FloatArray, indptr: IntArray, slot: IntArray, points: FloatArray, out: BoolArray
) -> None:
    for i in range(points.shape[0]):
        c = slot[i]
        lo = indptr[c]
        hi = indptr[c + 1]
        px = points[i, 0]
        py = points[i, 1]
        inside = hi - lo >= 3
        for v in range(lo, hi):
            w = v + 1 if v + 1 < hi else lo
            ax = vertices[v, 0]
            ay = vertices[v, 1]
            ex = vertices[w, 0] - ax
            ey = vertices[w, 1] - ay
            dx = px - ax
            dy = py - ay
            # Left of (or on, to rounding) the edge a -> b of the counter-clockwise cell.
            scale = (abs(ex) + abs(ey)) * (abs(dx) + abs(dy) + abs(ex) + abs(ey))
            if ex * dy - ey * dx < -1e-12 * scale:
                inside = False
                break
        out[i] = inside


def in_convex_cells(
    vertices_enu_m: FloatArray, indptr: IntArray, slot: IntArray, points_enu_m: FloatArray
) -> BoolArray:
    """`(n,)` whether point i lies in convex cell `slot[i]` (CSR `vertices_enu_m`, `indptr`,
    counter-clockwise; closed, with 1e-12 relative slack on its edges; never in an empty cell)."""
    pts = np.ascontiguousarray(points_enu_m, dtype=float)
    out = np.zeros(len(pts), dtype=bool)
    _in_convex_cells_kernel(
        np.ascontiguousarray(vertices_enu_m, dtype=float),
        np.ascontiguousarray(indptr, dtype=np.int64),
        np.ascontiguousarray(slot, dtype=np.int64),
        pts,
        out,
    )
    return out
