"""Voronoi cells on a non-convex free space F, with masses and centres over the free part.

Each swarm's cell `V_i` is first built in a convex area containing F (`planner.voronoi`), then
cut by F: `W_i = V_i ∩ F`, which may be non-convex, have holes (a zone inside the cell) or be in
several pieces (a zone or the re-entrant corner of an L splitting the cell). Its moments over
the free part,

    M_i = int_{W_i} phi,   CM_i = x_i + (1 / M_i) int_{W_i} (q - x_i) phi,   H_i = int_{W_i} |q - x_i|^2 phi,

are computed, for every density of `planner.density`, by cutting `W_i` into triangles
(shapely's constrained Delaunay triangulation, which keeps the rings' edges and the holes) and
summing the density's convex-polygon moments over them, all triangles of all cells in one
batched call, about each cell's generator. The coverage cost on F is `sum_i H_i` (paper eq. 3
with the integral restricted to F).

The same conventions as `planner.voronoi` hold: coincident generators share one cell, and a cell
with no free part (mass 0) gets its generator as centre, so Lloyd's law keeps it still.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import cast

import numpy as np
import shapely
from numpy.typing import ArrayLike

from planner.area import ConvexArea
from planner.density import Density, UniformDensity
from planner.errors import PlannerInputError
from planner.freespace import FreeSpace
from planner.voronoi import Tessellation, _moments_batch, _validated_density, tessellate_many

__all__ = ["FreeTessellation", "tessellate_free", "tessellate_free_many", "coverage_cost_free", "free_moments"]


@dataclass(frozen=True, eq=False)
class FreeTessellation:
    """One swarm's Voronoi cells cut by the free space. Arrays are read-only."""

    base: Tessellation
    """The convex cells `V_i` in the convex area (their masses are the uniform areas)."""
    free_cells: tuple[shapely.Geometry, ...]
    """`W_i = V_i ∩ F` per generator: a shapely Polygon, MultiPolygon or empty geometry."""
    masses: np.ndarray
    """`(n,)` masses of the free parts `int_{W_i} phi`."""
    centroids_enu_m: np.ndarray
    """`(n, 2)` centres of mass of the free parts, ENU metres (the generator for mass 0)."""
    polar_moments: np.ndarray
    """`(n,)` `int_{W_i} |q - x_i|^2 phi` about each generator (0 for a non-first coincident one)."""

    @property
    def generators_enu_m(self) -> np.ndarray:
        return self.base.generators_enu_m

    @property
    def representatives(self) -> np.ndarray:
        return self.base.representatives

    @property
    def n_generators(self) -> int:
        return len(self.masses)

    @cached_property
    def cells(self) -> tuple[np.ndarray, ...]:
        """The convex cells' vertices (as `Tessellation.cells`): the cells before the cut."""
        return self.base.cells

    def own_piece(self, i: int) -> shapely.Geometry:
        """The piece of `W_i` that holds generator i, or the nearest one (empty if `W_i` is)."""
        cell = self.free_cells[i]
        if cell.is_empty or isinstance(cell, shapely.Polygon):
            return cell
        x = shapely.Point(self.generators_enu_m[i])
        parts = shapely.get_parts(cell)
        return parts[int(np.argmin(shapely.distance(parts, x)))]


def _triangles(geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangles `(T, 3, 2)`, counter-clockwise, of the geometries `(c,)`, and each one's owner `(T,)`."""
    tri = shapely.constrained_delaunay_triangles(geoms)
    parts, owner = shapely.get_parts(tri, return_index=True)
    if len(parts) == 0:
        return np.zeros((0, 3, 2)), np.zeros(0, dtype=np.int64)
    coords = shapely.get_coordinates(parts).reshape(len(parts), 4, 2)[:, :3, :]
    a, b, c = coords[:, 0], coords[:, 1], coords[:, 2]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    cw = cross < 0.0
    coords[cw] = coords[cw][:, ::-1]
    keep = cross != 0.0
    return coords[keep], np.asarray(owner, dtype=np.int64)[keep]


def free_moments(
    geoms: Sequence[shapely.Geometry] | np.ndarray, about_enu_m: ArrayLike, density: Density
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moments `(mass (c,), first (c, 2), polar (c,))` of each geometry (Polygon, MultiPolygon,
    empty) about its point `about_enu_m (c, 2)`, by triangles (the module docstring)."""
    geom_array = np.asarray(geoms, dtype=object)
    about = np.asarray(about_enu_m, dtype=float).reshape(-1, 2)
    n = len(geom_array)
    mass: np.ndarray
    first: np.ndarray
    polar: np.ndarray
    mass, first, polar = np.zeros(n), np.zeros((n, 2)), np.zeros(n)
    if n == 0:
        return mass, first, polar
    tris, owner = _triangles(geom_array)
    if len(tris) == 0:
        return mass, first, polar
    indptr = np.arange(0, 3 * len(tris) + 1, 3, dtype=np.int64)
    m, s1, s2 = _moments_batch(density, tris.reshape(-1, 2), indptr, about[owner])
    mass = np.bincount(owner, np.asarray(m, dtype=float), minlength=n)
    s1 = np.asarray(s1, dtype=float)
    first = np.column_stack([np.bincount(owner, s1[:, 0], minlength=n), np.bincount(owner, s1[:, 1], minlength=n)])
    polar = np.bincount(owner, np.asarray(s2, dtype=float), minlength=n)
    return mass, first, polar


def _validated_free_space(free_space: object, area: ConvexArea) -> FreeSpace:
    if not isinstance(free_space, FreeSpace):
        raise PlannerInputError(f"free_space must be a FreeSpace, got {type(free_space).__name__}")
    if not isinstance(area, ConvexArea):
        raise PlannerInputError(f"area must be a ConvexArea, got {type(area).__name__}")
    # The outer ring is `(n, 2)`, so `contains` gives an array.
    inside = cast(np.ndarray, area.contains(free_space.outer_enu_m, tol_m=1e-6 * max(1.0, area.diameter_m)))
    if not inside.all():
        raise PlannerInputError(
            "area must contain the free space (the Voronoi cells are built in the area, then cut "
            "by F); use free_space.hull_area"
        )
    return free_space


def tessellate_free_many(
    positions_per_swarm: Sequence[ArrayLike] | np.ndarray,
    area: ConvexArea,
    free_space: FreeSpace,
    density: Density | None = None,
) -> tuple[FreeTessellation, ...]:
    """Each swarm's cells in `area` (a convex area containing F) cut by `free_space`, with the
    free parts' moments for `density` (default uniform). One batched moments call for all swarms."""
    free_space = _validated_free_space(free_space, area)
    density = _validated_density(density)
    bases = tessellate_many(positions_per_swarm, area, UniformDensity())
    vertex_parts, count_parts, about_parts, owner_cells = [], [], [], []
    for t in bases:
        first_members = np.flatnonzero(t.representatives == np.arange(t.n_generators))
        n_cells = len(first_members)
        ptr = t.cell_indptr
        vertex_parts.append(t.cell_vertices_enu_m[ptr[0] : ptr[n_cells]])
        count_parts.append(np.diff(ptr[: n_cells + 1]))
        about_parts.append(t.generators_enu_m[first_members])
        owner_cells.append(n_cells)
    vertices = np.concatenate(vertex_parts) if vertex_parts else np.zeros((0, 2))
    counts = np.concatenate(count_parts) if count_parts else np.zeros(0, dtype=np.int64)
    about = np.concatenate(about_parts) if about_parts else np.zeros((0, 2))
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    polys = _convex_polygons(vertices, indptr)
    # A cell inside F is its own free part, a convex polygon: no overlay and no triangles.
    inside = (counts >= 3) & shapely.covers(_free_or_outside(free_space, area), polys)
    cut = polys.copy()
    crossing = np.flatnonzero(~inside)
    if crossing.size:
        # Keep only the areal parts (a cut can leave lines or points where a cell touches a zone).
        cut[crossing] = [_areal(g) for g in shapely.intersection(polys[crossing], free_space.polygon)]
    mass, first, polar = np.zeros(len(polys)), np.zeros((len(polys), 2)), np.zeros(len(polys))
    whole = np.flatnonzero(inside)
    if whole.size:
        rows, sub_ptr = _csr_rows(indptr, whole)
        m, s1, s2 = _moments_batch(density, vertices[rows], sub_ptr, about[whole])
        mass[whole], first[whole], polar[whole] = m, s1, s2
    if crossing.size:
        m, s1, s2 = free_moments(cut[crossing], about[crossing], density)
        mass[crossing], first[crossing], polar[crossing] = m, s1, s2
    out = []
    start = 0
    for t, n_cells in zip(bases, owner_cells):
        span = slice(start, start + n_cells)
        out.append(_assemble_free(t, cut[span], mass[span], first[span], polar[span]))
        start += n_cells
    return tuple(out)


def _free_or_outside(free_space: FreeSpace, area: ConvexArea) -> shapely.Geometry:
    """F joined with everything outside `area` (prepared; cached on F per area).

    The cells are `area` cut into convex pieces, so a cell this covers is inside F up to what
    clipping to `area` left outside it by rounding: its free part is the cell. Where F's outer
    ring runs along `area`'s edges (F's hull as the area: the cells along F's straight sides),
    covering by F alone would fail on those rounding slivers and send every such cell through
    the overlay; with the outside joined they count as inside, as their overlay would have
    found to rounding."""
    key = ("free_or_outside", area.vertices_enu_m.tobytes())

    def build() -> shapely.Geometry:
        lo = np.minimum(area.vertices_enu_m.min(axis=0), free_space.outer_enu_m.min(axis=0))
        hi = np.maximum(area.vertices_enu_m.max(axis=0), free_space.outer_enu_m.max(axis=0))
        pad = float(np.max(hi - lo)) + 1.0
        frame = shapely.box(lo[0] - pad, lo[1] - pad, hi[0] + pad, hi[1] + pad)
        outside = frame.difference(shapely.Polygon(area.vertices_enu_m))
        geom = shapely.union(free_space.polygon, outside)
        shapely.prepare(geom)
        return geom

    return free_space.cached(key, build)


def _csr_rows(indptr: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vertex rows `(V',)` of the CSR cells `cells (k,)`, in order, and their own indptr `(k + 1,)`."""
    starts, lengths = indptr[cells], indptr[cells + 1] - indptr[cells]
    sub_ptr = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    rows = np.arange(sub_ptr[-1]) + np.repeat(starts - sub_ptr[:-1], lengths)
    return rows, sub_ptr


def _convex_polygons(vertices: np.ndarray, indptr: np.ndarray) -> np.ndarray:
    """`(c,)` object array of the CSR cells as shapely Polygons (`shapely.Polygon(cell)`, built in
    one call), an empty Polygon for a cell of fewer than 3 vertices."""
    counts = np.diff(indptr)
    out = np.empty(len(counts), dtype=object)
    out[:] = [shapely.Polygon()] * len(counts)
    valid = np.flatnonzero(counts >= 3)
    if valid.size:
        rows, _ = _csr_rows(indptr, valid)
        ring_of = np.repeat(np.arange(valid.size), counts[valid])
        out[valid] = shapely.polygons(shapely.linearrings(vertices[rows], indices=ring_of))
    return out


def _areal(geom: shapely.Geometry) -> shapely.Geometry:
    if geom.is_empty or isinstance(geom, (shapely.Polygon, shapely.MultiPolygon)):
        return geom
    polys = [g for g in shapely.get_parts(geom) if isinstance(g, shapely.Polygon) and g.area > 0.0]
    if not polys:
        return shapely.Polygon()
    return polys[0] if len(polys) == 1 else shapely.MultiPolygon(polys)


def _assemble_free(
    t: Tessellation, cut: np.ndarray, mass: np.ndarray, first: np.ndarray, polar: np.ndarray
) -> FreeTessellation:
    slot = t.cell_slot
    x = t.generators_enu_m
    pos = mass > 0.0
    centre = np.array(x[np.flatnonzero(t.representatives == np.arange(t.n_generators))], dtype=float)
    centre[pos] += first[pos] / mass[pos, None]
    masses = np.where(pos, mass, 0.0)[slot]
    centroids = centre[slot]
    first_member = t.representatives == np.arange(t.n_generators)
    polar_i = np.where(first_member, polar[slot], 0.0)
    for arr in (masses, centroids, polar_i):
        arr.setflags(write=False)
    return FreeTessellation(
        base=t,
        free_cells=tuple(cut[slot]),
        masses=masses,
        centroids_enu_m=centroids,
        polar_moments=polar_i,
    )


def tessellate_free(
    positions_enu_m: ArrayLike, area: ConvexArea, free_space: FreeSpace, density: Density | None = None
) -> FreeTessellation:
    """`tessellate_free_many` for one swarm."""
    return tessellate_free_many([positions_enu_m], area, free_space, density)[0]


def coverage_cost_free(tessellation: FreeTessellation) -> float:
    """`sum_i int_{W_i} |x_i - q|^2 phi(q) dq`: the coverage cost over F (shared cells once)."""
    if not isinstance(tessellation, FreeTessellation):
        raise PlannerInputError(f"tessellation must be a FreeTessellation, got {type(tessellation).__name__}")
    return float(np.sum(tessellation.polar_moments))
