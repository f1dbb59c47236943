"""The cells of `planner.voronoi.tessellate`, from qhull's triangulations or by the robust path.

Steps 2-4 of `planner.voronoi`'s module docstring, all numpy: the phantom points that keep qhull
well posed (`_phantoms`), each generator's cell walked counter-clockwise through its Delaunay
triangles' circumcentres (`_rings`, `_cells_from_triangulations`), the cells that leave the area
clipped by its edges along their bisector lines (`_clip_labelled`), repeated vertices merged
(`_tidy`); the far generators' empty cells (`_far_split`, `_expand_far`); and the robust path,
the area clipped by every other generator's bisector, all cells at once (`_bounded_cells_clip`).
qhull itself runs in `planner.voronoi._bounded_cells_many`, which calls these.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeAlias

import numpy as np

from planner.area import csr_next_index
from planner.density import clip_polygons_batch

_Cells: TypeAlias = tuple[np.ndarray, np.ndarray]
"""CSR cells: vertices `(V, 2)` and indptr `(m + 1,)`."""
_Triangulation: TypeAlias = tuple[np.ndarray, np.ndarray, np.ndarray, float]
"""One generator set's qhull output: (points, simplices, neighbours, reach)."""


# ---------------------------------------------------------------------------- clipping
def _phantoms(reach: float) -> np.ndarray:
    """Three points at 10x `reach` around the origin: they keep qhull well posed (one, two or collinear
    generators) and own no point within `reach` of the origin (any such point is within 2 reach of
    every generator in reach and at least 9 reach from every phantom)."""
    angles = np.array([0.5, 0.5 + 2.0 / 3.0, 0.5 + 4.0 / 3.0]) * np.pi
    phantoms: np.ndarray = 10.0 * reach * np.column_stack([np.cos(angles), np.sin(angles)])
    return phantoms


def _reach(g: np.ndarray, polygon: np.ndarray) -> float:
    r = max(float(np.sqrt((g * g).sum(axis=1).max())), float(np.sqrt((polygon * polygon).sum(axis=1).max())))
    return r if r > 0 else 1.0


def _clip_labelled(state: np.ndarray, indptr: np.ndarray, clip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip every polygon by the one half-plane `clip[0:2] @ q <= clip[2]`, tracking each edge's line.

    `state (V, 5)` rows are `(x, y, nx, ny, o)`: a vertex and the line `n @ q = o` of its outgoing
    edge. A crossing point is computed as the intersection of that line with the clip line, not
    by interpolation along the edge, so far-away vertices (Voronoi vertices near the phantoms) cost
    no precision. Where the boundary leaves the half-plane, the outgoing line becomes the clip line.
    Returns the new (state, indptr).
    """
    cn0, cn1, co = float(clip[0]), float(clip[1]), float(clip[2])
    d = state[:, 0] * cn0 + state[:, 1] * cn1 - co
    nxt = csr_next_index(indptr)
    dn = d[nxt]
    keep = d <= 0.0
    cross = d * dn < 0.0
    emit = keep.astype(np.int64)
    emit += cross
    ends = np.cumsum(emit)
    pos = ends - emit
    out = np.empty((int(ends[-1]) if len(ends) else 0, 5))
    out[pos[keep]] = state[keep]
    leaves_here = keep & (d == 0.0) & (dn > 0.0)
    if leaves_here.any():
        out[pos[leaves_here], 2:] = clip
    if cross.any():
        line = state[cross, 2:]
        n0, n1, o = line[:, 0], line[:, 1], line[:, 2]
        det = n0 * cn1 - n1 * cn0
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (o * cn1 - co * n1) / det
            y = (n0 * co - cn0 * o) / det
        # A line nearly parallel to the clip line: interpolate along the edge instead.
        weak = ~(np.abs(det) > 1e-9 * np.hypot(n0, n1))
        if weak.any():
            dc, dnc = d[cross][weak], dn[cross][weak]
            va = state[cross][weak, :2]
            vb = state[nxt[cross]][weak, :2]
            xy = va + (dc / (dc - dnc))[:, None] * (vb - va)
            x[weak], y[weak] = xy[:, 0], xy[:, 1]
        slot = pos[cross] + keep[cross]
        exiting = d[cross] < 0.0
        rows = np.empty((len(x), 5))
        rows[:, 0], rows[:, 1] = x, y
        rows[:, 2:] = line
        rows[exiting, 2:] = clip
        out[slot] = rows
    new_indptr = np.concatenate([[0], ends])[indptr]
    return out, new_indptr


_FAR_FACTOR = 10.0
"""Generators farther than this many times `max(area radius, nearest generator's distance)` from the
area's centroid are 'far' (see `planner.voronoi._bounded_cells`)."""


def _area_lines(polygon: np.ndarray, edges: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    if edges is not None:
        return edges
    e = np.roll(polygon, -1, axis=0) - polygon
    an = np.column_stack([e[:, 1], -e[:, 0]]) / np.hypot(e[:, 0], e[:, 1])[:, None]
    return an, np.einsum("ij,ij->i", an, polygon)


def _far_split(g: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Boolean `(m,)`: generators that provably own nothing of the area (see `planner.voronoi._bounded_cells`)."""
    dist: np.ndarray = np.sqrt((g * g).sum(axis=1))
    r_area = float(np.sqrt((polygon * polygon).sum(axis=1).max()))
    return dist > _FAR_FACTOR * max(r_area, float(dist.min()))


def _expand_far(far: np.ndarray, vertices: np.ndarray, indptr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Insert empty cells for the far generators into the near generators' CSR cells."""
    if not far.any():
        return vertices, indptr
    counts = np.zeros(len(far), dtype=np.int64)
    counts[~far] = np.diff(indptr)
    new_indptr = np.zeros(len(far) + 1, dtype=np.int64)
    np.cumsum(counts, out=new_indptr[1:])
    return vertices, new_indptr


def _cells_from_triangulations(tris: Sequence[_Triangulation], an: np.ndarray, ao: np.ndarray) -> list[_Cells] | None:
    """Cells of one or more generator sets from their triangulations `(pts, simplices, neighbours,
    reach)` (pts: the set's m generators then its 3 phantoms), clipped to the area `an @ q <= ao`.

    The Voronoi cell of each generator among generators + phantoms is the polygon of the
    circumcentres of its Delaunay triangles, walked counter-clockwise around it (`_rings`); its
    edge from the circumcentre of CCW triangle (i, p, q) to the next lies on the bisector of i and
    q. Cells whose vertices all lie in the area are final; the others are clipped by the area's
    edges (`_clip_labelled`). All sets are processed as one: their generators first, set after set,
    then their phantoms. Returns one `(vertices, indptr)` per set, or None if a triangulation does
    not close around every generator (qhull dropped a near-duplicate or made a flat triangle).
    """
    ms = np.array([len(p) - 3 for p, _, _, _ in tris])
    m = int(ms.sum())
    real_start = np.concatenate([[0], np.cumsum(ms)[:-1]])
    tri_start = np.concatenate([[0], np.cumsum([len(t) for _, t, _, _ in tris])[:-1]])
    pts = np.concatenate([p[:-3] for p, _, _, _ in tris] + [p[-3:] for p, _, _, _ in tris])
    simplex_parts: list[np.ndarray] = []
    neighbour_parts: list[np.ndarray] = []
    for s, (_, simp, nbr, _) in enumerate(tris):
        # Local point index -> global: generators to their block, phantoms after all generators.
        local = np.concatenate([real_start[s] + np.arange(ms[s]), m + 3 * s + np.arange(3)])
        simplex_parts.append(local[simp])
        neighbour_parts.append(np.where(nbr >= 0, nbr + tri_start[s], -1))
    simplices = np.concatenate(simplex_parts)
    neighbours = np.concatenate(neighbour_parts)
    p0, p1, p2 = pts[simplices[:, 0]], pts[simplices[:, 1]], pts[simplices[:, 2]]
    d01, d12, d20 = p1 - p0, p2 - p1, p0 - p2
    l01, l12, l20 = (d01 * d01).sum(axis=1), (d12 * d12).sum(axis=1), (d20 * d20).sum(axis=1)
    # Circumcentres about the vertex opposite the longest edge (the two short edges meet there), which
    # keeps them accurate for needle triangles (two generators very close together).
    base_is_0 = (l12 >= l20) & (l12 >= l01)
    base_is_1 = ~base_is_0 & (l20 >= l01)
    a = np.where(base_is_0[:, None], p0, np.where(base_is_1[:, None], p1, p2))
    ab = np.where(base_is_0[:, None], d01, np.where(base_is_1[:, None], d12, d20))
    ac = -np.where(base_is_0[:, None], d20, np.where(base_is_1[:, None], d01, d12))
    det = ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0]  # twice the signed area, from any base
    flip = det < 0.0
    if flip.any():
        simplices[flip, 1], simplices[flip, 2] = simplices[flip, 2], simplices[flip, 1]
        neighbours[flip, 1], neighbours[flip, 2] = neighbours[flip, 2], neighbours[flip, 1]
        ab[flip], ac[flip] = ac[flip], ab[flip]
        det = np.abs(det)
    ab2 = (ab * ab).sum(axis=1)
    ac2 = (ac * ac).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        centre = (
            a
            + np.column_stack([ac[:, 1] * ab2 - ab[:, 1] * ac2, ab[:, 0] * ac2 - ac[:, 0] * ab2]) / (2.0 * det)[:, None]
        )
    order, inc_s, inc_v, inc_q, counts = _rings(simplices, neighbours, m)
    if order is None or not np.isfinite(centre[inc_s]).all():
        return None
    inc_s, owner, other = inc_s[order], inc_v[order], inc_q[order]
    vertices = centre[inc_s]  # the edge after each vertex lies on the bisector of owner and other
    outside_tri = np.zeros(len(centre), dtype=bool)
    for edge in range(len(an)):
        outside_tri |= centre @ an[edge] > ao[edge]
    cut = np.bincount(owner, outside_tri[inc_s], minlength=m) > 0
    if cut.any():
        sel = cut[owner]
        # State of each cut cell's vertex: position and the line of its outgoing edge, the
        # bisector of owner and other.
        xi, xj = pts[owner[sel]], pts[other[sel]]
        state = np.empty((int(sel.sum()), 5))
        state[:, :2] = vertices[sel]
        state[:, 2:4] = xj - xi
        state[:, 4] = np.einsum("ij,ij->i", state[:, 2:4], 0.5 * (xi + xj))
        cptr = np.zeros(int(cut.sum()) + 1, dtype=np.int64)
        np.cumsum(counts[cut], out=cptr[1:])
        clips = np.column_stack([an, ao])
        for edge in range(len(clips)):
            state, cptr = _clip_labelled(state, cptr, clips[edge])
        # Merge: uncut cells keep their circumcentre polygons, cut cells take the clipped ones.
        new_counts = counts.copy()
        new_counts[cut] = np.diff(cptr)
        merged = np.empty((int(new_counts.sum()), 2))
        src_rows = np.repeat(~cut, counts)
        dst_rows = np.repeat(~cut, new_counts)
        merged[dst_rows] = vertices[src_rows]
        merged[~dst_rows] = state[:, :2]
        vertices, counts = merged, new_counts
    indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    vertices, indptr = _tidy(vertices, indptr, 1e-12 * max(r for _, _, _, r in tris))
    # Split per set.
    out = []
    for start, size in zip(real_start.tolist(), ms.tolist()):
        lo, hi = indptr[start], indptr[start + size]
        out.append((vertices[lo:hi], indptr[start : start + size + 1] - lo))
    return out


def _rings(
    simplices: np.ndarray, neighbours: np.ndarray, m: int
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each real vertex's triangles in counter-clockwise order around it, as incidences.

    Incidence (triangle s, slot j) of vertex v = simplices[s, j] with p, q the next two slots: in a
    CCW triangle (v, p, q) the sector of v runs from p to q, and the next triangle around v is the
    one across the edge (v, q), i.e. `neighbours[s, slot of p]`. Following that walk (not an angle
    sort, so that repeated circumcentres of cocircular generators keep the right edge lines) and
    ranking it by pointer jumping gives the order. Returns (order, inc_s, inc_v, inc_q, counts),
    order None if the triangles do not close around every real vertex.
    """
    ns = len(simplices)
    inc_v_all = simplices.ravel()
    real = np.flatnonzero(inc_v_all < m)
    inc_s = real // 3
    slot = real % 3
    inc_v = inc_v_all[real]
    inc_q = simplices[inc_s, (slot + 2) % 3]
    counts = np.bincount(inc_v, minlength=m)
    if (counts < 3).any():
        return None, inc_s, inc_v, inc_q, counts
    nxt_s = neighbours[inc_s, (slot + 1) % 3]
    if (nxt_s < 0).any():
        return None, inc_s, inc_v, inc_q, counts
    tri_next = simplices[nxt_s]
    nxt_slot = (tri_next[:, 1] == inc_v) + 2 * (tri_next[:, 2] == inc_v)
    full_to_real = np.full(3 * ns, -1, dtype=np.int64)
    full_to_real[real] = np.arange(len(real))
    nxt = full_to_real[3 * nxt_s + nxt_slot]
    e = len(real)
    if (nxt < 0).any() or (inc_v[nxt] != inc_v).any():
        return None, inc_s, inc_v, inc_q, counts
    # Break each vertex's cycle at its first incidence and rank by pointer jumping.
    first = np.full(m, e, dtype=np.int64)
    np.minimum.at(first, inc_v, np.arange(e))
    pred = np.empty(e, dtype=np.int64)
    pred[nxt] = np.arange(e)
    tail = pred[first]
    jump = nxt.copy()
    jump[tail] = tail
    dist = np.ones(e, dtype=np.int64)
    dist[tail] = 0
    for _ in range(int(np.ceil(np.log2(max(int(counts.max()), 2)))) + 1):
        dist = dist + dist[jump]
        jump = jump[jump]
    rank = counts[inc_v] - 1 - dist
    if not (jump == tail[inc_v]).all() or (rank < 0).any():
        return None, inc_s, inc_v, inc_q, counts
    indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    order = np.empty(e, dtype=np.int64)
    order[indptr[inc_v] + rank] = np.arange(e)
    return order, inc_s, inc_v, inc_q, counts


def _tidy(vertices: np.ndarray, indptr: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Drop vertices within `tol` of their successor (cocircular generators repeat Voronoi vertices)
    and empty the cells left with fewer than 3 vertices (clipped to a point or a segment)."""
    m = len(indptr) - 1
    if len(vertices) == 0:
        return vertices, indptr
    nxt = csr_next_index(indptr)
    step = vertices[nxt] - vertices
    dup = (np.abs(step[:, 0]) <= tol) & (np.abs(step[:, 1]) <= tol)
    counts = np.diff(indptr)
    cell = np.repeat(np.arange(m), counts)
    if dup.any():
        # Never drop every vertex of a cell: keep the last one of a cell that is all duplicates.
        keep = ~dup
        vertices, cell = vertices[keep], cell[keep]
        counts = np.bincount(cell, minlength=m)
    small = counts < 3
    if small.any():
        keep = ~small[cell]
        vertices = vertices[keep]
        counts = np.where(small, 0, counts)
    new_indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(counts, out=new_indptr[1:])
    return vertices, new_indptr


def _all_pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    src, dst = np.nonzero(~np.eye(m, dtype=bool))
    return src, dst


def _bounded_cells_clip(
    g: np.ndarray, polygon: np.ndarray, src: np.ndarray, dst: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Robust path: every cell starts as the area and is clipped by the bisector of each (src, dst)
    pair, all cells at once, one round per neighbour rank. Any superset of the Voronoi neighbours
    gives the exact cells. Returns (vertices (V, 2), indptr (m + 1,))."""
    m, k = len(g), len(polygon)
    # Bisector half-plane of (i, j) for cell i: (x_j - x_i) . q <= (x_j - x_i) . (x_i + x_j) / 2.
    order_e = np.argsort(src, kind="stable")
    src, dst = src[order_e], dst[order_e]
    nrm = g[dst] - g[src]
    off = np.einsum("ij,ij->i", nrm, 0.5 * (g[src] + g[dst]))
    degree = np.bincount(src, minlength=m)
    first_edge = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(degree, out=first_edge[1:])
    # Process cells by decreasing degree, so the cells still being clipped at round r are a prefix.
    order = np.argsort(-degree, kind="stable")
    deg_sorted = degree[order]
    vertices = np.tile(polygon, (m, 1))
    indptr = np.arange(0, (m + 1) * k, k, dtype=np.int64)
    for r in range(int(deg_sorted[0])):
        active = int(np.searchsorted(-deg_sorted, -r, side="left"))  # cells with degree > r
        edge = first_edge[order[:active]] + r
        split = int(indptr[active])
        head, head_ptr = clip_polygons_batch(vertices[:split], indptr[: active + 1], nrm[edge], off[edge])
        vertices = np.concatenate([head, vertices[split:]])
        indptr = np.concatenate([head_ptr, indptr[active + 1 :] - split + head_ptr[-1]])
    # Undo the ordering: cell order[c] is stored at slot c.
    counts = np.empty(m, dtype=np.int64)
    counts[order] = np.diff(indptr)
    starts = np.empty(m, dtype=np.int64)
    starts[order] = indptr[:-1]
    new_indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(counts, out=new_indptr[1:])
    take = np.repeat(starts - new_indptr[:-1], counts) + np.arange(new_indptr[-1])
    return _tidy(vertices[take], new_indptr, 0.0)
