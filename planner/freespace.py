"""The free space F: one inclusion polygon minus no-fly zones, in local ENU metres.

`FreeSpace.from_vertices(outer, holes=..., circles=...)` is the one way in. It validates, and
raises `planner.errors.FreeSpaceError` naming the part (`outer ring`, `hole k`, `circle k`) and
the reason:

1. every ring: shape `(n, 2)`, finite, at least 3 distinct vertices, non-zero area, simple (no
   self-intersection); a repeated closing vertex is dropped;
2. every hole lies inside the outer ring (it may touch it at isolated points only if F stays in
   one piece, below);
3. no two holes overlap (touching at a point is overlap too: it would leave a pinch of F of
   zero width between them);
4. F is one piece of non-zero area.

Bounds, checked before any geometry (issue 24): at most `MAX_AREA_HOLES` zones (holes and
circles together), at most `MAX_AREA_VERTICES` vertices per ring and in all rings together,
coordinates within `MAX_COORDINATE_M`, a circle's radius within the outer ring's extent; the
pairwise overlap test goes through an STRtree (O(h log h) for h zones).

Circles `(centre_enu_m, radius_m)` become polygons that **contain** the circle: a regular
polygon circumscribed about it, with as many sides as keep its vertices within `chord_error_m`
of the circle (`circle_polygon`). A disc outside the polygon is never inside the circle, so the
zone is only ever enlarged, by at most `chord_error_m`.

Storage: the outer ring counter-clockwise, every hole clockwise (the GeoJSON / shapely
convention), no repeated closing vertex. For ORCA's static obstacles (RVO2's convention: an
obstacle's vertices counter-clockwise, a boundary clockwise) see `obstacle_rings`.

`inflated(clearance_m)` is the set of centres a disc of that radius may occupy: F eroded by the
disc, i.e. the outer ring shrunk and the zones grown (shapely's buffer). Shapely approximates the
grown zones' round corners by chords whose vertices lie on the arc, so a buffer by r alone would
be larger than the exact eroded set by the chord sag; the buffer is therefore taken with radius
`r / cos(pi / (4 q))` (q = `QUAD_SEGS` segments per quarter circle), whose chords stay at least r
from the zones: the polygon lies inside the exact eroded set, short of it by at most 0.12 % of r (the straight edges too).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TypeVar, cast

import numpy as np
import shapely
from numpy.typing import ArrayLike

from planner.area import MAX_AREA_VERTICES, MAX_COORDINATE_M, ConvexArea
from planner.errors import FreeSpaceError, PlannerInputError

__all__ = [
    "FreeSpace",
    "circle_polygon",
    "overlapping_pairs",
    "QUAD_SEGS",
    "DEFAULT_CHORD_ERROR_M",
    "MAX_AREA_HOLES",
]

#: Most no-fly zones (holes and circles) in one free space.
MAX_AREA_HOLES = 500

QUAD_SEGS = 16
"""Segments per quarter circle of shapely's round buffers (chord sag below 0.05 % of the radius)."""

DEFAULT_CHORD_ERROR_M = 0.05
"""Default largest distance of a circle polygon's vertices from its circle, metres."""

_T = TypeVar("_T")


def circle_polygon(
    centre_enu_m: ArrayLike, radius_m: float, *, chord_error_m: float = DEFAULT_CHORD_ERROR_M
) -> np.ndarray:
    """`(k, 2)` CCW regular polygon circumscribed about the circle: it contains the disc, and its
    vertices lie at most `chord_error_m` outside the circle (at `radius / cos(pi / k)`).

    k is the smallest number of sides (at least 8) with `radius (1 / cos(pi / k) - 1) <= chord_error_m`,
    at most `MAX_AREA_VERTICES` (then the vertices may lie farther out than `chord_error_m`).
    """
    c = np.asarray(centre_enu_m, dtype=float)
    if c.shape != (2,) or not np.isfinite(c).all():
        raise FreeSpaceError(f"circle centre must be a finite (2,) point, got {centre_enu_m!r}")
    r = float(radius_m)
    if not (math.isfinite(r) and r > 0.0):
        raise FreeSpaceError(f"circle radius_m must be finite and > 0, got {radius_m!r}")
    err = float(chord_error_m)
    if not (math.isfinite(err) and err > 0.0):
        raise FreeSpaceError(f"chord_error_m must be finite and > 0, got {chord_error_m!r}")
    # acos(r / (r + err)) in a form that stays exact for r >> err (where r / (r + err) rounds
    # to 1 and acos gives 0, the ZeroDivisionError of issue 24): acos(1 - x) = 2 asin(sqrt(x / 2)).
    half_angle = 2.0 * math.asin(math.sqrt(err / (2.0 * (r + err))))
    sides = math.pi / half_angle if half_angle > 0.0 else math.inf
    # A circle so large that it needs more sides than any ring may have (a radius far beyond
    # any area) keeps MAX_AREA_VERTICES of them: still circumscribed, so still containing the
    # disc, only with vertices farther than chord_error_m outside it.
    k = max(8, math.ceil(sides)) if sides <= MAX_AREA_VERTICES else MAX_AREA_VERTICES
    rv = r / math.cos(math.pi / k)
    angle = 2.0 * math.pi * np.arange(k) / k
    polygon: np.ndarray = c + rv * np.column_stack([np.cos(angle), np.sin(angle)])
    return polygon


def _ring(vertices: ArrayLike, part: str) -> np.ndarray:
    """A validated ring `(n, 2)`, no repeated closing vertex, no consecutive duplicates."""
    try:
        v = np.array(vertices, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FreeSpaceError(f"{part}: vertices must be an (n, 2) array of numbers: {exc}") from None
    if v.ndim != 2 or v.shape[1] != 2:
        raise FreeSpaceError(f"{part}: vertices must have shape (n, 2), got {v.shape}")
    if len(v) > MAX_AREA_VERTICES:
        raise FreeSpaceError(f"{part}: {len(v)} vertices (at most {MAX_AREA_VERTICES})")
    if not np.isfinite(v).all():
        raise FreeSpaceError(f"{part}: a vertex is not finite (NaN or infinite)")
    if (np.abs(v) > MAX_COORDINATE_M).any():
        raise FreeSpaceError(f"{part}: a vertex lies beyond {MAX_COORDINATE_M:.0e} m from the origin")
    if len(v) > 1:
        keep = np.any(v != np.roll(v, -1, axis=0), axis=1)
        v = v[keep] if keep.any() else v[:1]
    if len(np.unique(v, axis=0)) < 3:
        raise FreeSpaceError(f"{part}: needs at least 3 distinct vertices, got {len(np.unique(v, axis=0))}")
    if not shapely.LinearRing(v).is_simple:
        # A collinear ring folds back on itself: say "zero area", the cause, for it.
        if shapely.Polygon(v).area > 0.0 or not _collinear(v):
            raise FreeSpaceError(f"{part}: self-intersecting ring ({shapely.is_valid_reason(shapely.Polygon(v))})")
    poly = shapely.Polygon(v)
    if poly.area <= 0.0 or not math.isfinite(poly.area):
        raise FreeSpaceError(f"{part}: zero area (all vertices on one line)")
    return v


def overlapping_pairs(polys: Sequence[shapely.Polygon]) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (a[i], b[i]), a < b, of polygons that intersect (touching counts), sorted by
    (a, b): an STRtree gives the candidate pairs, O(h log h + pairs) instead of a pairwise loop."""
    if len(polys) < 2:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    tree = shapely.STRtree(polys)
    a, b = tree.query(np.asarray(polys, dtype=object), predicate="intersects")
    keep = a < b
    a, b = a[keep], b[keep]
    order = np.lexsort((b, a))
    return a[order], b[order]


def _first_overlap(polys: Sequence[shapely.Polygon]) -> tuple[int, int] | None:
    """The first pair (a, b), a < b, of polygons that intersect (touching counts), in the order
    of a pairwise loop, or None (`overlapping_pairs`)."""
    a, b = overlapping_pairs(polys)
    return (int(a[0]), int(b[0])) if a.size else None


def _collinear(v: np.ndarray) -> bool:
    d = v - v[0]
    far = d[np.argmax(np.hypot(d[:, 0], d[:, 1]))]
    scale = float(np.hypot(*far))
    return bool(np.abs(far[0] * d[:, 1] - far[1] * d[:, 0]).max() <= 1e-12 * scale * scale)


def _oriented(v: np.ndarray, ccw: bool) -> np.ndarray:
    is_ccw = shapely.LinearRing(v).is_ccw
    out = v if is_ccw == ccw else v[::-1].copy()
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class FreeSpace:
    """F = the outer polygon minus the holes, ENU metres. Build it with `FreeSpace.from_vertices`."""

    outer_enu_m: np.ndarray
    """`(n, 2)` the inclusion ring, counter-clockwise, ENU metres (read-only)."""
    holes_enu_m: tuple[np.ndarray, ...]
    """Each `(k, 2)`: a no-fly zone's ring, clockwise, ENU metres (read-only)."""
    hole_names: tuple[str, ...]
    """Each hole's part name for messages (`hole 0`, `circle 1`)."""
    _cache: dict[tuple[Hashable, ...], object] = field(default_factory=dict, repr=False, compare=False)

    #: Entries of one kind (inflated regions, roadmaps) F's cache keeps, the least recently
    #: used dropped first: a long flight whose radii wander must not grow it without bound.
    CACHE_PER_KIND = 16

    def cached(self, key: tuple[Hashable, ...], build: Callable[[], _T]) -> _T:
        """`self._cache[key]`, built by `build()` when absent (see CACHE_PER_KIND).

        `key[0]` names the kind; every caller builds one type of value per kind."""
        cache = self._cache
        if key in cache:
            cache[key] = cache.pop(key)  # most recently used last
            return cast(_T, cache[key])  # stored by a build() of this same key
        value = build()
        same = [k for k in cache if k[0] == key[0]]
        for old in same[: max(0, len(same) - self.CACHE_PER_KIND + 1)]:
            del cache[old]
        cache[key] = value
        return value

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_vertices(
        cls,
        outer_enu_m: ArrayLike,
        *,
        holes: Sequence[ArrayLike] = (),
        circles: Sequence[tuple[ArrayLike, float]] = (),
        chord_error_m: float = DEFAULT_CHORD_ERROR_M,
    ) -> FreeSpace:
        """Validate and build F. `holes`: polygons `(k, 2)`; `circles`: `(centre (2,), radius_m)`
        pairs, each turned into a containing polygon (`circle_polygon`). Raises `FreeSpaceError`."""
        n_zones = len(holes) + len(circles)
        if n_zones > MAX_AREA_HOLES:
            raise FreeSpaceError(
                f"free space: {n_zones} zones ({len(holes)} holes, {len(circles)} circles; at most {MAX_AREA_HOLES})"
            )
        outer = _oriented(_ring(outer_enu_m, "outer ring"), ccw=True)
        extent_m = float(np.hypot(*np.ptp(outer, axis=0)))
        rings: list[np.ndarray] = []
        names: list[str] = []
        total = len(outer)
        for k, hole in enumerate(holes):
            rings.append(_ring(hole, f"hole {k}"))
            names.append(f"hole {k}")
            total += len(rings[-1])
            if total > MAX_AREA_VERTICES:
                raise FreeSpaceError(
                    f"free space: more than {MAX_AREA_VERTICES} vertices in the outer ring and holes 0-{k}"
                )
        for k, circle in enumerate(circles):
            try:
                centre, radius = circle
            except (TypeError, ValueError):
                raise FreeSpaceError(
                    f"circle {k}: expected (centre_enu_m, radius_m), got a {type(circle).__name__}"
                ) from None
            try:
                radius_m = float(radius)
            except (TypeError, ValueError):
                radius_m = math.nan  # circle_polygon says why
            if math.isfinite(radius_m) and radius_m > extent_m:
                raise FreeSpaceError(
                    f"circle {k}: radius_m {radius_m:.6g} m is beyond the area's extent "
                    f"(the outer ring is {extent_m:.6g} m across)"
                )
            try:
                rings.append(circle_polygon(centre, radius, chord_error_m=chord_error_m))
            except FreeSpaceError as exc:
                raise FreeSpaceError(f"circle {k}: {exc}") from None
            names.append(f"circle {k}")
        outer_poly = shapely.Polygon(outer)
        polys = [shapely.Polygon(r) for r in rings]
        for name, poly in zip(names, polys):
            if not outer_poly.covers(poly):
                if not outer_poly.intersects(poly):
                    raise FreeSpaceError(f"{name}: lies outside the outer ring")
                raise FreeSpaceError(
                    f"{name}: hole outside the outer ring in part: it crosses the outer ring "
                    f"({poly.difference(outer_poly).area:.6g} m^2 outside)"
                )
        overlap = _first_overlap(polys)
        if overlap is not None:
            a, b = overlap
            raise FreeSpaceError(
                f"{names[a]} and {names[b]}: holes overlapping "
                f"({polys[a].intersection(polys[b]).area:.6g} m^2 in common)"
            )
        free = outer_poly.difference(shapely.union_all(polys)) if polys else outer_poly
        if free.is_empty or free.area <= 0.0:
            raise FreeSpaceError("free space: zero area (the zones cover the outer ring)")
        if not isinstance(free, shapely.Polygon):
            pieces = sorted((g.area for g in shapely.get_parts(free)), reverse=True)
            raise FreeSpaceError(
                f"free space: F in several pieces: the zones split it into {len(pieces)} "
                f"(areas {', '.join(f'{a:.6g}' for a in pieces)} m^2)"
            )
        holes_cw = tuple(_oriented(r, ccw=False) for r in rings)
        return cls(outer_enu_m=outer, holes_enu_m=holes_cw, hole_names=tuple(names))

    @classmethod
    def from_area(cls, area: ConvexArea) -> FreeSpace:
        """F of a convex area with no zones."""
        return cls.from_vertices(area.vertices_enu_m)

    # ------------------------------------------------------------------ geometry
    @cached_property
    def polygon(self) -> shapely.Polygon:
        """F as a shapely polygon (CCW exterior, CW interiors)."""
        return shapely.Polygon(self.outer_enu_m, [h for h in self.holes_enu_m])

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)

    @property
    def has_holes(self) -> bool:
        return bool(self.holes_enu_m)

    @cached_property
    def is_convex(self) -> bool:
        """No holes and a convex outer ring (then F is a `ConvexArea`)."""
        hull = self.polygon.convex_hull
        return not self.holes_enu_m and hull.area - self.polygon.area <= 1e-12 * hull.area

    @cached_property
    def hull_area(self) -> ConvexArea:
        """The convex hull of the outer ring as a `ConvexArea` (where the Voronoi cells are cut)."""
        hull = np.asarray(self.polygon.convex_hull.exterior.coords)[:-1]
        return ConvexArea.from_vertices(hull)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        min_e, min_n, max_e, max_n = (float(b) for b in self.polygon.bounds)
        return min_e, min_n, max_e, max_n

    def obstacle_rings(self) -> tuple[np.ndarray, ...]:
        """Rings for ORCA's static obstacles in RVO2's convention: each zone counter-clockwise
        (free space on its right), then the outer ring clockwise (a boundary: F on its right)."""
        return tuple(h[::-1].copy() for h in self.holes_enu_m) + (self.outer_enu_m[::-1].copy(),)

    # ------------------------------------------------------------------ queries
    @staticmethod
    def _points(points_enu_m: ArrayLike) -> tuple[np.ndarray, bool]:
        p = np.asarray(points_enu_m, dtype=float)
        single = p.shape == (2,)
        if single:
            p = p[None, :]
        if p.ndim != 2 or p.shape[1] != 2 or not np.isfinite(p).all():
            raise PlannerInputError(f"points_enu_m must be finite with shape (k, 2) or (2,), got {p.shape}")
        return p, single

    def boundary_distance_m(self, points_enu_m: ArrayLike) -> np.ndarray | float:
        """Signed distance to F's boundary (outer ring or any zone), metres: positive inside F,
        negative outside. `(k,)`, or a float for one point `(2,)`."""
        p, single = self._points(points_enu_m)
        pts = shapely.points(p)
        d = shapely.distance(self.polygon.boundary, pts)
        inside = shapely.covers(self.polygon, pts)
        d = np.where(inside, d, -d)
        return float(d[0]) if single else d

    def contains(self, points_enu_m: ArrayLike, *, tol_m: float = 1e-9) -> np.ndarray | bool:
        """Whether each point is in F or within `tol_m` of it. `(k,)` bool, or a bool for `(2,)`."""
        p, single = self._points(points_enu_m)
        inside = cast(np.ndarray, self.boundary_distance_m(p)) >= -tol_m  # p is (k, 2): an array
        return bool(inside[0]) if single else inside

    def inflated(self, clearance_m: float) -> shapely.Geometry:
        """Where a disc of radius `clearance_m` may have its centre: F with the outer ring shrunk
        and every zone grown by the radius (`F.buffer(-r)`, inside the exact set: the module
        docstring). Every point of it is at least r from F's boundary.
        May be empty or in several pieces. Cached per radius."""
        r = float(clearance_m)
        if not (math.isfinite(r) and r >= 0.0):
            raise PlannerInputError(f"clearance_m must be finite and >= 0, got {clearance_m!r}")

        def build() -> shapely.Geometry:
            # Chords of the grown corners at least r from the zones (the module docstring).
            grow = r / math.cos(math.pi / (4 * QUAD_SEGS))
            geom = self.polygon if r == 0.0 else self.polygon.buffer(-grow, quad_segs=QUAD_SEGS)
            shapely.prepare(geom)
            return geom

        return self.cached(("inflated", r), build)

    def check_starts(self, positions_enu_m: ArrayLike, radii_m: ArrayLike) -> None:
        """Raise `FreeSpaceError` naming the first vehicle whose disc (radius `radii_m`, scalar or
        `(k,)`) is not inside F: its centre must lie in `inflated(radius)`."""
        p, _ = self._points(positions_enu_m)
        r = np.broadcast_to(np.asarray(radii_m, dtype=float), (len(p),))
        clearance = cast(np.ndarray, self.boundary_distance_m(p))  # p is (k, 2): an array
        for k in range(len(p)):
            if clearance[k] < r[k]:
                where = "outside F" if clearance[k] < 0 else f"{clearance[k]:.6g} m from F's boundary"
                raise FreeSpaceError(
                    f"start {k} at ({p[k, 0]:.6g}, {p[k, 1]:.6g}): its disc of radius {r[k]:.6g} m "
                    f"is not in the free space: the centre is {where} ({self.nearest_part(p[k])})"
                )

    def check_room_for(self, radius_m: float) -> None:
        """Raise `FreeSpaceError` when discs of `radius_m` have no room in F or cannot reach all
        of it: F eroded by the radius is empty, or in several pieces (a passage narrower than
        the diameter splits it; the message gives each piece's area and a point of it)."""
        r = float(radius_m)
        eroded = self.inflated(r)
        parts = [p for p in shapely.get_parts(eroded) if p.area > 0.0] if not eroded.is_empty else []
        if not parts:
            raise FreeSpaceError(f"free space: no room for a disc of radius {r:g} m (F eroded by it is empty)")
        if len(parts) > 1:
            parts.sort(key=lambda p: -p.area)
            where = "; ".join(
                f"{p.area:.6g} m^2 around ({q.x:.6g}, {q.y:.6g})"
                for p, q in ((p, p.representative_point()) for p in parts)
            )
            raise FreeSpaceError(
                f"free space: discs of radius {r:g} m cannot reach all of F: a passage narrower "
                f"than {2 * r:g} m splits it into {len(parts)} pieces ({where})"
            )

    def nearest_part(self, point_enu_m: ArrayLike) -> str:
        """The name of the boundary part nearest to a point (`outer ring`, `hole k`, `circle k`)."""
        pt = shapely.Point(np.asarray(point_enu_m, dtype=float))
        best, name = shapely.LinearRing(self.outer_enu_m).distance(pt), "outer ring"
        for ring, part in zip(self.holes_enu_m, self.hole_names):
            d = shapely.LinearRing(ring).distance(pt)
            if d < best:
                best, name = d, part
        return name

    def __repr__(self) -> str:
        return (
            f"FreeSpace(outer {len(self.outer_enu_m)} vertices, {len(self.holes_enu_m)} zones, {self.area_m2:.6g} m^2)"
        )
