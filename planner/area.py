"""The coverage area: a validated convex polygon in local ENU metres.

`ConvexArea.from_vertices` is the one way in. It checks, in this order, and raises
`planner.errors.AreaError` naming what is wrong:

1. shape `(n, 2)` and finite coordinates;
2. at least 3 distinct vertices (a repeated closing vertex and consecutive duplicates are dropped);
3. non-zero area (not all vertices on one line);
4. simple: no two edges cross or touch other than neighbours at their shared vertex, and no edge
   folds back onto the previous one;
5. convex within `convexity_tol_m`: a vertex that lies less than the tolerance inside the chord
   joining its neighbours is taken as collinear and dropped (so slightly reflex input within the
   tolerance is accepted); one further inside makes the polygon non-convex.

Every check is O(n log n) (a convex hull and rotating calipers for the farthest pair, an
STRtree for crossing edges, heaps for the collinear vertices), and at most `MAX_AREA_VERTICES`
vertices of at most `MAX_COORDINATE_M` are accepted, so no input can ask for a quadratic
amount of memory or time (issue 24).

Clockwise input is reversed to counter-clockwise. The result stores the vertices and, per edge k
(vertex k to vertex k+1), the outward unit normal and offset: a point p is inside iff
`edge_normals @ p <= edge_offsets`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import heapq

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from planner.errors import AreaError

__all__ = ["ConvexArea", "MAX_AREA_VERTICES", "MAX_COORDINATE_M", "farthest_pair", "polygon_area_centroid"]

#: Most vertices of an area (or of any ring the planner validates): far above any real field
#: boundary, small enough that every check stays well under a second.
MAX_AREA_VERTICES = 20_000
#: Largest coordinate of a vertex, metres: squares of coordinates stay finite and exact enough.
MAX_COORDINATE_M = 1e9
#: Edges whose bounding-box neighbours are examined at once when looking for a crossing.
_CROSSING_CHUNK = 256


def polygon_area_centroid(vertices_enu_m: ArrayLike) -> tuple[float, np.ndarray]:
    """Signed area (positive for CCW) and centroid of a simple polygon `(k, 2)`.

    Uses the shoelace formulas about the first vertex, so large ENU offsets cost no precision.
    The centroid of a zero-area polygon is the mean of its vertices.
    """
    v = np.asarray(vertices_enu_m, dtype=float)
    ref = v[0]
    p = v - ref
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    area = 0.5 * float(cross.sum())
    if area == 0.0:
        return 0.0, v.mean(axis=0)
    first = ((p + q) * cross[:, None]).sum(axis=0) / 6.0
    return area, ref + first / area


def _fmt(point: np.ndarray) -> str:
    return f"({point[0]:.6g}, {point[1]:.6g})"


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _segments_intersect(
    p1: NDArray[np.float64], p2: NDArray[np.float64], q1: NDArray[np.float64], q2: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Vectorised closed-segment intersection test (touching counts), exact orientation signs."""
    d1 = np.sign(_cross(p2 - p1, q1 - p1))
    d2 = np.sign(_cross(p2 - p1, q2 - p1))
    d3 = np.sign(_cross(q2 - q1, p1 - q1))
    d4 = np.sign(_cross(q2 - q1, p2 - q1))
    proper: NDArray[np.bool_] = (d1 * d2 <= 0) & (d3 * d4 <= 0)
    # Collinear segments (all four signs zero) pass the test above even when disjoint:
    # then require their bounding boxes to overlap.
    collinear: NDArray[np.bool_] = (d1 == 0) & (d2 == 0)
    lo_p, hi_p = np.minimum(p1, p2), np.maximum(p1, p2)
    lo_q, hi_q = np.minimum(q1, q2), np.maximum(q1, q2)
    boxes: NDArray[np.bool_] = np.all((lo_p <= hi_q) & (lo_q <= hi_p), axis=-1)
    return proper & (~collinear | boxes)


def farthest_pair(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """The two points of `points` `(k, 2)` farthest apart and their squared distance, O(k log k).

    The pair lies on the convex hull (GEOS), found by rotating calipers over it (Shamos 1978).
    """
    hull = shapely.MultiPoint(points).convex_hull
    if isinstance(hull, shapely.Polygon):
        h = np.asarray(hull.exterior.coords)[:-1]
    else:  # all points on one line (a LineString) or one point
        h = np.asarray(hull.coords)
    m = len(h)
    if m < 3:
        a, b = h[0], h[-1]
        d = b - a
        return a, b, float(d @ d)
    if not shapely.LinearRing(h).is_ccw:
        h = h[::-1]
    xs, ys = h[:, 0].tolist(), h[:, 1].tolist()
    best, best_a, best_b = -1.0, 0, 0
    j = 1
    for i in range(m):
        i1 = (i + 1) % m
        ex, ey = xs[i1] - xs[i], ys[i1] - ys[i]
        # Advance j while the next hull vertex lies farther from edge i (a larger triangle).
        for _ in range(m):
            j1 = (j + 1) % m
            if ex * (ys[j1] - ys[j]) - ey * (xs[j1] - xs[j]) > 0.0:
                j = j1
            else:
                break
        for a in (i, i1):
            dx, dy = xs[j] - xs[a], ys[j] - ys[a]
            d_sq = dx * dx + dy * dy
            if d_sq > best:
                best, best_a, best_b = d_sq, a, j
    return h[best_a], h[best_b], best


@dataclass(frozen=True, eq=False)
class ConvexArea:
    """A convex coverage area in local ENU metres. Build it with `ConvexArea.from_vertices`.

    Arrays are read-only.
    """

    vertices_enu_m: np.ndarray
    """`(n, 2)` vertices, ENU metres, counter-clockwise, no repeated closing vertex, no collinear vertex."""
    edge_normals: np.ndarray
    """`(n, 2)` outward unit normal of edge k (vertex k to vertex k+1)."""
    edge_offsets: np.ndarray
    """`(n,)` offsets, metres: p is inside iff `edge_normals @ p <= edge_offsets`."""

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_vertices(cls, vertices_enu_m: ArrayLike, *, convexity_tol_m: float = 1e-9) -> ConvexArea:
        """Validate a polygon and build the area. Raises `AreaError` naming what is wrong."""
        tol = float(convexity_tol_m)
        if not np.isfinite(tol) or tol < 0.0:
            raise AreaError(f"convexity_tol_m must be finite and >= 0, got {convexity_tol_m!r}")
        try:
            v = np.array(vertices_enu_m, dtype=float)
        except (TypeError, ValueError) as exc:
            raise AreaError(f"area vertices must be an (n, 2) array of numbers: {exc}") from None
        if v.ndim != 2 or v.shape[1] != 2:
            raise AreaError(f"area vertices must have shape (n, 2), got {v.shape}")
        if len(v) > MAX_AREA_VERTICES:
            raise AreaError(f"the area has {len(v)} vertices (at most {MAX_AREA_VERTICES})")
        bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
        if bad.size:
            raise AreaError(f"area vertex {bad[0]} {tuple(v[bad[0]].tolist())} is not finite (NaN or infinite)")
        far = np.flatnonzero((np.abs(v) > MAX_COORDINATE_M).any(axis=1))
        if far.size:
            raise AreaError(
                f"area vertex {far[0]} {_fmt(v[far[0]])} lies beyond {MAX_COORDINATE_M:.0e} m from the origin"
            )
        index = np.arange(len(v))  # input index of each kept vertex, for messages

        # Drop consecutive duplicates, including a repeated closing vertex.
        if len(v):
            keep = np.any(v != np.roll(v, -1, axis=0), axis=1) if len(v) > 1 else np.ones(1, bool)
            if not keep.any():
                keep[0] = True
            v, index = v[keep], index[keep]
        distinct = len(np.unique(v, axis=0)) if len(v) else 0
        if distinct < 3:
            raise AreaError(f"the area needs at least 3 distinct vertices, got {distinct}")

        # Zero area: every vertex within the tolerance of the line through the two farthest apart.
        far_a, far_b, far_sq = farthest_pair(v)
        axis = (far_b - far_a) / np.sqrt(far_sq)
        offsets = np.abs(_cross(axis, v - far_a))
        if offsets.max() <= max(tol, 1e-12 * np.sqrt(far_sq)):
            raise AreaError(
                f"the area has zero area: all {len(v)} vertices lie on one line (farthest off it {offsets.max():.3g} m)"
            )

        cls._check_simple(v, index)

        area, _ = polygon_area_centroid(v)
        if area < 0.0:
            v, index = v[::-1].copy(), index[::-1].copy()

        v, index = cls._drop_collinear_check_convex(v, index, tol)

        edges = np.roll(v, -1, axis=0) - v
        lengths = np.hypot(edges[:, 0], edges[:, 1])
        normals = np.column_stack([edges[:, 1], -edges[:, 0]]) / lengths[:, None]
        offsets = np.einsum("ij,ij->i", normals, v)
        for arr in (v, normals, offsets):
            arr.setflags(write=False)
        return cls(vertices_enu_m=v, edge_normals=normals, edge_offsets=offsets)

    @staticmethod
    def _check_simple(v: np.ndarray, index: np.ndarray) -> None:
        n = len(v)
        start, end = v, np.roll(v, -1, axis=0)
        # Fold-back: an edge reverses onto the previous one (anti-parallel and collinear).
        prev = start - np.roll(start, 1, axis=0)
        nxt = end - start
        fold = (_cross(prev, nxt) == 0.0) & (np.einsum("ij,ij->i", prev, nxt) < 0.0)
        if fold.any():
            k = int(np.flatnonzero(fold)[0])
            raise AreaError(
                f"the area is not simple: at vertex {index[k]} {_fmt(v[k])} the boundary folds back "
                "along the previous edge"
            )
        if n < 4:
            return
        if shapely.is_simple(shapely.LinearRing(v)):
            return
        hit_pair = _first_crossing(start, end)
        if hit_pair is not None:
            a, b = hit_pair
            ia, ib = index[a], index[(a + 1) % n]
            ja, jb = index[b], index[(b + 1) % n]
            raise AreaError(
                f"the area is not simple (self-intersecting): edge {ia}-{ib} {_fmt(v[a])}->"
                f"{_fmt(v[(a + 1) % n])} meets edge {ja}-{jb} {_fmt(v[b])}->{_fmt(v[(b + 1) % n])}"
            )

    @staticmethod
    def _drop_collinear_check_convex(v: np.ndarray, index: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
        """On CCW vertices: drop vertices within `tol` of their neighbours' chord, reject reflex ones.

        One vertex at a time, the flattest first, each drop changing its two neighbours' turns
        (a doubly linked ring and two heaps, stale entries skipped: O(n log n)); the order and
        the messages are those of recomputing every turn after each drop.
        """
        n = len(v)
        prev_of = np.roll(np.arange(n), 1)
        next_of = np.roll(np.arange(n), -1)
        alive = np.ones(n, dtype=bool)
        version = np.zeros(n, dtype=np.int64)

        def turns(k: np.ndarray) -> np.ndarray:
            # Distance of vertex k from the chord prev->next, positive for a left (convex) turn.
            prev, cur, nxt = v[prev_of[k]], v[k], v[next_of[k]]
            chord = nxt - prev
            chord_len = np.hypot(chord[:, 0], chord[:, 1])
            return np.asarray(_cross(cur - prev, nxt - cur) / np.where(chord_len > 0, chord_len, 1.0))

        turn = turns(np.arange(n))
        by_turn = [(float(t), k, 0) for k, t in enumerate(turn)]
        by_flatness = [(abs(float(t)), k, 0) for k, t in enumerate(turn)]
        heapq.heapify(by_turn)
        heapq.heapify(by_flatness)
        remaining = n

        def top(heap: list[tuple[float, int, int]]) -> tuple[float, int]:
            while not (alive[heap[0][1]] and version[heap[0][1]] == heap[0][2]):
                heapq.heappop(heap)
            return heap[0][0], heap[0][1]

        while True:
            worst_turn, worst = top(by_turn)
            if worst_turn < -tol:
                prev, nxt = v[prev_of[worst]], v[next_of[worst]]
                raise AreaError(
                    f"vertex {index[worst]} {_fmt(v[worst])} makes the polygon non-convex: it lies "
                    f"{-worst_turn:.6g} m inside the chord joining its neighbours "
                    f"{_fmt(prev)} and {_fmt(nxt)} (convexity tolerance {tol:g} m)"
                )
            flatness, drop = top(by_flatness)
            if flatness > tol:
                order = [int(np.argmax(alive))]
                for _ in range(remaining - 1):
                    order.append(int(next_of[order[-1]]))
                keep = np.array(order)
                return v[keep], index[keep]
            alive[drop] = False
            remaining -= 1
            before, after = prev_of[drop], next_of[drop]
            next_of[before], prev_of[after] = after, before
            if remaining < 3:  # pragma: no cover - excluded by the zero-area test above
                raise AreaError("the area has zero area once collinear vertices are removed")
            changed = np.array([before, after])
            for k, t in zip(changed.tolist(), turns(changed).tolist()):
                version[k] += 1
                heapq.heappush(by_turn, (t, k, int(version[k])))
                heapq.heappush(by_flatness, (abs(t), k, int(version[k])))

    # ------------------------------------------------------------------ properties
    @property
    def n_vertices(self) -> int:
        return len(self.vertices_enu_m)

    @cached_property
    def area_m2(self) -> float:
        """Area, square metres."""
        return polygon_area_centroid(self.vertices_enu_m)[0]

    @cached_property
    def centroid_enu_m(self) -> np.ndarray:
        """`(2,)` centroid of the uniform area, ENU metres (read-only)."""
        c = polygon_area_centroid(self.vertices_enu_m)[1]
        c.setflags(write=False)
        return c

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """`(min_e, min_n, max_e, max_n)`, metres (shapely's order)."""
        lo = self.vertices_enu_m.min(axis=0)
        hi = self.vertices_enu_m.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @property
    def diameter_m(self) -> float:
        """Largest distance between two vertices, metres."""
        return float(np.sqrt(farthest_pair(self.vertices_enu_m)[2]))

    # ------------------------------------------------------------------ queries
    @staticmethod
    def _points(points_enu_m: ArrayLike) -> tuple[np.ndarray, bool]:
        from planner.errors import PlannerInputError

        p = np.asarray(points_enu_m, dtype=float)
        single = p.shape == (2,)
        if single:
            p = p[None, :]
        if p.ndim != 2 or p.shape[1] != 2:
            raise PlannerInputError(f"points_enu_m must have shape (k, 2) or (2,), got {p.shape}")
        return p, single

    def boundary_distance_m(self, points_enu_m: ArrayLike) -> np.ndarray | float:
        """Signed clearance to the boundary, metres: `min_k offset_k - normal_k @ p`.

        Positive inside (then it is the true distance to the boundary), zero on it, negative outside
        (then it is minus the largest half-plane violation, at most the true distance in size).
        Shape `(k,)`, or a float for a single point `(2,)`.
        """
        p, single = self._points(points_enu_m)
        d = (self.edge_offsets[None, :] - p @ self.edge_normals.T).min(axis=1)
        return float(d[0]) if single else d

    def contains(self, points_enu_m: ArrayLike, *, tol_m: float = 1e-9) -> np.ndarray | bool:
        """Whether each point is inside or within `tol_m` of the area. `(k,)` bool, or a bool for `(2,)`."""
        p, single = self._points(points_enu_m)
        inside = (p @ self.edge_normals.T <= self.edge_offsets[None, :] + tol_m).all(axis=1)
        return bool(inside[0]) if single else inside

    def to_shapely(self) -> shapely.Polygon:
        """The area as a shapely polygon (CCW exterior)."""
        return shapely.Polygon(self.vertices_enu_m)

    def __repr__(self) -> str:
        pts = ", ".join(_fmt(p) for p in self.vertices_enu_m)
        return f"ConvexArea([{pts}])"


def _first_crossing(start: NDArray[np.float64], end: NDArray[np.float64]) -> tuple[int, int] | None:
    """The first pair (i, j), i < j - 1, of a ring's edges `start[k] -> end[k]` that meet
    (closed segments, exact orientation signs), not counting the first and last edge's shared
    vertex; None if none do.

    Candidates are the pairs whose bounding boxes overlap (an STRtree), examined a chunk of
    edges at a time so that memory stays bounded even when many boxes overlap.
    """
    n = len(start)
    segments = shapely.linestrings(np.stack([start, end], axis=1))
    tree = shapely.STRtree(segments)
    for lo in range(0, n, _CROSSING_CHUNK):
        mine = np.arange(lo, min(n, lo + _CROSSING_CHUNK))
        q, j = tree.query(segments[mine])
        i = mine[q]
        keep = (j >= i + 2) & ~((i == 0) & (j == n - 1))
        i, j = i[keep], j[keep]
        hit = _segments_intersect(start[i], end[i], start[j], end[j])
        if hit.any():
            i, j = i[hit], j[hit]
            first = np.lexsort((j, i))[0]
            return int(i[first]), int(j[first])
    return None


def csr_next_index(indptr: np.ndarray) -> np.ndarray:
    """For polygons stored vertex after vertex, polygon after polygon (CSR `indptr`), the index of
    each vertex's successor around its own polygon (the last one's is its polygon's first)."""
    total = int(indptr[-1])
    nxt = np.arange(1, total + 1)
    counts = np.diff(indptr)
    nonempty = counts > 0
    nxt[indptr[1:][nonempty] - 1] = indptr[:-1][nonempty]
    return nxt
