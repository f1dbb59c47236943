"""The fast step's first stage, compiled: each swarm's bounded Voronoi cells, moments and centroids.

Part of `planner.fast_step`'s kernel (its module docstring, stage 1, says what is computed and
which reference it follows); a module of its own for size. numba's disk cache of the kernel is
keyed on `planner/fast_kernel.py`'s source: after an edit here, touch that file.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from planner.fast_orca import _OK
from planner.neighbours import _counting_sort
from planner.voronoi import NEGLIGIBLE_AREA_REL, Tessellation

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from planner._types import BoolArray, FloatArray, IntArray

# Kernel status codes beyond planner.fast_orca's (planner.fast_step returns them too).
_COINCIDENT = 2
_DEGENERATE = 4


@njit(cache=True)
def _clip(src: FloatArray, n_src: int, nx: float, ny: float, off: float, dst: FloatArray) -> int:
    """`planner.voronoi._clip_polygon`: the part of the convex polygon `src[:n_src]` where
    `(nx, ny) . q <= off`, into `dst`; returns its vertex count, or -1 when `dst` is too small
    (rounding made the polygon non-convex: the step goes through `plan_step`)."""
    n_out = 0
    room = dst.shape[0]
    for i in range(n_src):
        if n_out + 2 > room:
            return -1
        ax = src[i, 0]
        ay = src[i, 1]
        j = i + 1 if i + 1 < n_src else 0
        bx = src[j, 0]
        by = src[j, 1]
        da = nx * ax + ny * ay - off
        db = nx * bx + ny * by - off
        if da <= 0.0:
            dst[n_out, 0] = ax
            dst[n_out, 1] = ay
            n_out += 1
        if da * db < 0.0:
            t = da / (da - db)
            dst[n_out, 0] = ax + t * (bx - ax)
            dst[n_out, 1] = ay + t * (by - ay)
            n_out += 1
    return n_out


@njit(cache=True)
def _far_sq(poly: FloatArray, m: int) -> float:
    """Largest squared distance of the polygon's vertices from the origin (the generator)."""
    r = 0.0
    for i in range(m):
        r = max(r, poly[i, 0] * poly[i, 0] + poly[i, 1] * poly[i, 1])
    return r


@njit(cache=True)
def _cut(
    poly_a: FloatArray,
    poly_b: FloatArray,
    m: int,
    far: float,
    bx: float,
    by: float,
    d_sq: float,
) -> tuple[int, float]:
    """Clip the cell `poly_a[:m]` (relative to its generator) by the bisector with the generator
    at `(bx, by)` (relative, `d_sq` its squared distance), unless that bisector lies beyond the
    cell's farthest vertex (`far`, squared), where it cannot cut it. Returns (m, far); m -1:
    the buffer is too small."""
    if m == 0 or 0.25 * d_sq > far * (1.0 + 1e-6):
        return m, far
    # A bisector that keeps every vertex leaves the cell as it is (`_clip` would copy it
    # unchanged): most of the generators near the far bound are such.
    off = 0.5 * d_sq
    cuts = False
    for v in range(m):
        if bx * poly_a[v, 0] + by * poly_a[v, 1] - off > 0.0:
            cuts = True
            break
    if not cuts:
        return m, far
    m = _clip(poly_a, m, bx, by, off, poly_b)
    if m < 0:
        return m, far
    for v in range(m):
        poly_a[v, 0] = poly_b[v, 0]
        poly_a[v, 1] = poly_b[v, 1]
    return m, _far_sq(poly_a, m)


_GRID_FROM = 32
"""Swarms larger than this find each cell's generators ring by ring on a grid (O(n)); smaller
ones pick them nearest first from the whole swarm (O(n^2), cheaper at that size)."""


@njit(cache=True)
def _swarm_grid(pos: FloatArray, lo: int, hi: int) -> tuple[float, float, float, int, int, IntArray, IntArray]:
    """A grid of swarm [lo, hi)'s generators: (x0, y0, h, gx, gy, order, cell_start), cells of
    about one generator each, `order` the swarm's generators (local indices) cell by cell."""
    m = hi - lo
    x0 = pos[lo, 0]
    y0 = pos[lo, 1]
    x1 = x0
    y1 = y0
    for a in range(lo, hi):
        x0 = min(x0, pos[a, 0])
        y0 = min(y0, pos[a, 1])
        x1 = max(x1, pos[a, 0])
        y1 = max(y1, pos[a, 1])
    ex = x1 - x0
    ey = y1 - y0
    h = max(math.sqrt(ex * ey / m), max(ex, ey) / m)
    if not h > 0.0:
        h = 1.0
    gx = min(int(ex / h) + 1, 4 * m)
    gy = min(int(ey / h) + 1, 4 * m)
    ids = np.empty(m, dtype=np.int64)
    for a in range(lo, hi):
        ix = min(int((pos[a, 0] - x0) / h), gx - 1)
        iy = min(int((pos[a, 1] - y0) / h), gy - 1)
        ids[a - lo] = iy * gx + ix
    order, cell_start = _counting_sort(ids, gx * gy)
    return x0, y0, h, gx, gy, order, cell_start


@njit(cache=True)
def _cells(
    pos: FloatArray,
    swarm_start: IntArray,
    area_vertices: FloatArray,
    density_value: float,
    tol: float,
    masses: FloatArray,
    centroids: FloatArray,
    costs: FloatArray,
    cell_buf: FloatArray,
    cell_count: IntArray,
    poly_a: FloatArray,
    poly_b: FloatArray,
    d_sq: FloatArray,
    done: BoolArray,
    cell_area: FloatArray,
) -> int:
    """Each swarm's cells (relative to their generators, in `cell_buf[a, :cell_count[a]]`),
    masses `(n,)`, centroids `(n, 2)` and costs `(n_swarms,)`. Returns _OK, or _COINCIDENT /
    _DEGENERATE for a step the kernel leaves to `plan_step`.

    The cell is the area clipped by the other generators' bisectors; a bisector at more than the
    cell's farthest vertex from the generator cannot cut it (every vertex is nearer this one),
    so the generators are taken nearest first, or ring of grid cells by ring, until the rest
    are all that far. The clipping order changes rounding only."""
    n_swarms = swarm_start.shape[0] - 1
    k = area_vertices.shape[0]
    tol_sq = tol * tol
    for s in range(n_swarms):
        lo = swarm_start[s]
        hi = swarm_start[s + 1]
        area_sum = 0.0
        gridded = hi - lo > _GRID_FROM
        x0, y0, h, gx, gy = 0.0, 0.0, 1.0, 1, 1
        order = np.zeros(0, dtype=np.int64)
        cell_start = np.zeros(2, dtype=np.int64)
        if gridded:
            x0, y0, h, gx, gy, order, cell_start = _swarm_grid(pos, lo, hi)
        for a in range(lo, hi):
            ax = pos[a, 0]
            ay = pos[a, 1]
            for v in range(k):
                poly_a[v, 0] = area_vertices[v, 0] - ax
                poly_a[v, 1] = area_vertices[v, 1] - ay
            m = k
            far = _far_sq(poly_a, m)
            if gridded:
                cx = min(int((ax - x0) / h), gx - 1)
                cy = min(int((ay - y0) / h), gy - 1)
                reach = max(max(cx, gx - 1 - cx), max(cy, gy - 1 - cy))
                for r in range(reach + 1):
                    # Generators of ring r and beyond are at least (r - 1) h away; rings 0
                    # and 1 always run (they hold any coincident generator).
                    if r >= 2 and 0.25 * ((r - 1) * h) ** 2 > far * (1.0 + 1e-6):
                        break
                    for iy in range(max(cy - r, 0), min(cy + r, gy - 1) + 1):
                        edge_row = iy == cy - r or iy == cy + r
                        step = 1 if edge_row else 2 * r
                        ix = cx - r
                        while ix <= cx + r:
                            if 0 <= ix < gx:
                                c = iy * gx + ix
                                for q in range(cell_start[c], cell_start[c + 1]):
                                    b = lo + order[q]
                                    if b == a:
                                        continue
                                    bx = pos[b, 0] - ax
                                    by = pos[b, 1] - ay
                                    dist_sq = bx * bx + by * by
                                    if dist_sq <= tol_sq:
                                        return _COINCIDENT
                                    m, far = _cut(poly_a, poly_b, m, far, bx, by, dist_sq)
                                    if m < 0:
                                        return _DEGENERATE
                            ix += step if r > 0 else 1
            else:
                for b in range(lo, hi):
                    dx = pos[b, 0] - ax
                    dy = pos[b, 1] - ay
                    d_sq[b] = dx * dx + dy * dy
                    done[b] = b == a
                    if b != a and d_sq[b] <= tol_sq:
                        return _COINCIDENT
                while m > 0:
                    best = -1
                    best_d = math.inf
                    for b in range(lo, hi):
                        if not done[b] and d_sq[b] < best_d:
                            best = b
                            best_d = d_sq[b]
                    if best < 0 or 0.25 * best_d > far * (1.0 + 1e-6):
                        break
                    done[best] = True
                    m, far = _cut(poly_a, poly_b, m, far, pos[best, 0] - ax, pos[best, 1] - ay, best_d)
                    if m < 0:
                        return _DEGENERATE
            if m < 3:
                m = 0
            # Uniform moments about the generator (polygon_moments_batch's sums).
            area2 = 0.0
            fx = 0.0
            fy = 0.0
            polar = 0.0
            for v in range(m):
                w = v + 1 if v + 1 < m else 0
                px = poly_a[v, 0]
                py = poly_a[v, 1]
                qx = poly_a[w, 0]
                qy = poly_a[w, 1]
                cross = px * qy - qx * py
                area2 += cross
                fx += (px + qx) * cross
                fy += (py + qy) * cross
                polar += (px * px + px * qx + qx * qx + py * py + py * qy + qy * qy) * cross
                cell_buf[a, v, 0] = px
                cell_buf[a, v, 1] = py
            cell_count[a] = m
            masses[a] = area2 * 0.5 * density_value
            centroids[a, 0] = fx / 6.0 * density_value
            centroids[a, 1] = fy / 6.0 * density_value
            costs[s] += polar / 12.0 * density_value
            cell_area[a] = abs(0.5 * area2)
            area_sum += cell_area[a]
        # planner.voronoi._assemble: a cell of no mass, or of a rounding residue of the area,
        # keeps its generator still; the others' centre is the generator plus first / mass.
        for a in range(lo, hi):
            if masses[a] > 0.0 and cell_area[a] > NEGLIGIBLE_AREA_REL * area_sum:
                centroids[a, 0] = pos[a, 0] + centroids[a, 0] / masses[a]
                centroids[a, 1] = pos[a, 1] + centroids[a, 1] / masses[a]
            else:
                masses[a] = 0.0
                centroids[a, 0] = pos[a, 0]
                centroids[a, 1] = pos[a, 1]
    return _OK


def tessellation_from_cells(
    cell_buf: NDArray[np.float64],
    cell_count: NDArray[np.int64],
    masses: NDArray[np.float64],
    centroids_enu_m: NDArray[np.float64],
    positions_enu_m: NDArray[np.float64],
    lo: int,
    hi: int,
) -> Tessellation:
    """The `planner.voronoi.Tessellation` of vehicles `lo:hi` (one swarm) from the kernel's cell
    buffers: `cell_buf (n, max_vertices, 2)` relative to each generator, `cell_count (n,)`, and
    the step's masses, centroids and positions (read-only copies in the result)."""
    counts = cell_count[lo:hi]
    indptr = np.zeros(hi - lo + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    rows = np.repeat(np.arange(hi - lo), counts)
    cols = np.arange(int(indptr[-1])) - np.repeat(indptr[:-1], counts)
    vertices = cell_buf[lo:hi][rows, cols] + positions_enu_m[lo:hi][rows]
    arrays = (
        masses[lo:hi].copy(),
        centroids_enu_m[lo:hi].copy(),
        np.array(positions_enu_m[lo:hi], dtype=float),
        np.arange(hi - lo),
        np.ascontiguousarray(vertices),
        indptr,
        np.arange(hi - lo),
    )
    for array in arrays:
        array.setflags(write=False)
    return Tessellation(*arrays)
