"""Voronoi cells on a non-convex free space F, with masses and centres over the free part.

Each swarm's cell `V_i` is first built in a convex area containing F (`planner.voronoi`), then
cut by F: `W_i = V_i ∩ F`, which may be non-convex, have holes (a zone inside the cell) or be in
several pieces (a zone or the re-entrant corner of an L splitting the cell). Its moments over
the free part,

    M_i = int_{W_i} phi,   CM_i = x_i + (1 / M_i) int_{W_i} (q - x_i) phi,   H_i = int_{W_i} |q - x_i|^2 phi,

are computed about each cell's generator. The coverage cost on F is `sum_i H_i` (paper eq. 3
with the integral restricted to F).

Two paths, equal to rounding (`tests/planner/test_fast_freecells.py` holds them to 1e-9):

- **compiled** (`tessellate_free_many`'s default, every scene without coincident generators):
  the convex cells from the compiled step's first stage (`planner.fast_cells._cells`), then each
  cut by F in one numba call (`planner.fast_freecells.cut_cells`: F decomposed once into the
  triangles of its constrained Delaunay triangulation, each cell clipped by the triangles it
  meets); the uniform density's moments summed in the kernel, any other density's from the
  pieces in one batched moments call. The free parts `W_i` themselves are shapely geometries
  built when first read (`FreeTessellation.free_cells`, `free_cell`): a step reads only the
  few a free path needs;
- **shapely** (`_tessellate_free_shapely`, the definition; coincident generators, and a step
  the kernel gives back): the convex cells of `planner.voronoi.tessellate_many`, a cell that F
  covers taken whole, the others cut by F with shapely's overlay and integrated over the
  triangles of their constrained Delaunay triangulation (which keeps the rings' edges and the
  holes), every density's convex-polygon moments in one batched call.

The same conventions as `planner.voronoi` hold: coincident generators share one cell, and a cell
with no free part (mass 0) gets its generator as centre, so Lloyd's law keeps it still (on the
compiled path a cut that leaves at most 1e-12 of the cell's area, the rounding residue of a cell
touching F from outside, is no free part).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import cast

import numpy as np
import shapely
from numpy.typing import ArrayLike

from planner.area import ConvexArea
from planner.density import Density, UniformDensity
from planner.errors import PlannerInputError
from planner.fast_cells import _cells
from planner.fast_orca import _OK
from planner.fast_freecells import CUT, EMPTY, cut_cells, in_convex_cells
from planner.freespace import FreeSpace
from planner.voronoi import (
    DEFAULT_COINCIDENT_TOL_M,
    Tessellation,
    _moments_batch,
    _validated_density,
    _validated_swarms,
    tessellate_many,
)

__all__ = ["FreeTessellation", "tessellate_free", "tessellate_free_many", "coverage_cost_free", "free_moments"]


class _FreeCells:
    """`W_c` of each distinct cell c (Polygon, MultiPolygon or empty): given (the shapely path),
    or built from the compiled cut's state when first read (the convex cell for WHOLE, an empty
    Polygon for EMPTY, the convex cell cut by F with shapely's overlay for CUT)."""

    def __init__(
        self,
        built: np.ndarray,
        state: np.ndarray | None = None,
        vertices: np.ndarray | None = None,
        indptr: np.ndarray | None = None,
        free_polygon: shapely.Geometry | None = None,
    ) -> None:
        self._built = built
        self._state = state
        self._vertices = vertices
        self._indptr = indptr
        self._free_polygon = free_polygon

    @classmethod
    def lazy(
        cls, state: np.ndarray, vertices: np.ndarray, indptr: np.ndarray, free_polygon: shapely.Geometry
    ) -> _FreeCells:
        return cls(np.full(len(state), None, dtype=object), state, vertices, indptr, free_polygon)

    def _build(self, cells: np.ndarray) -> None:
        """Build the cells `cells (k,)` not built yet."""
        todo = cells[np.array([g is None for g in self._built[cells]], dtype=bool)]
        if todo.size == 0:
            return
        assert self._state is not None and self._vertices is not None and self._indptr is not None
        rows, sub_ptr = _csr_rows(self._indptr, todo)
        polys = _convex_polygons(self._vertices[rows], sub_ptr)
        state = self._state[todo]
        cut = np.flatnonzero(state == CUT)
        if cut.size:
            polys[cut] = [_areal(g) for g in shapely.intersection(polys[cut], self._free_polygon)]
        polys[state == EMPTY] = shapely.Polygon()
        self._built[todo] = polys

    def get(self, c: int) -> shapely.Geometry:
        built = self._built[c]
        if built is None:
            # One cell, as `_build` builds it (a flight's free paths read a few a step).
            assert self._state is not None and self._vertices is not None and self._indptr is not None
            state = int(self._state[c])
            lo, hi = int(self._indptr[c]), int(self._indptr[c + 1])
            if state == EMPTY or hi - lo < 3:
                built = shapely.Polygon()
            else:
                built = shapely.Polygon(self._vertices[lo:hi])
                if state == CUT:
                    built = _areal(shapely.intersection(built, self._free_polygon))
            self._built[c] = built
        return built

    def all(self) -> np.ndarray:
        self._build(np.arange(len(self._built), dtype=np.int64))
        return self._built


@dataclass(frozen=True, eq=False)
class FreeTessellation:
    """One swarm's Voronoi cells cut by the free space. Arrays are read-only."""

    base: Tessellation
    """The convex cells `V_i` in the convex area (their masses are the uniform areas)."""
    masses: np.ndarray
    """`(n,)` masses of the free parts `int_{W_i} phi`."""
    centroids_enu_m: np.ndarray
    """`(n, 2)` centres of mass of the free parts, ENU metres (the generator for mass 0)."""
    polar_moments: np.ndarray
    """`(n,)` `int_{W_i} |q - x_i|^2 phi` about each generator (0 for a non-first coincident one)."""
    _cells: _FreeCells = field(repr=False)
    """The free parts per distinct cell (`free_cells`, `free_cell`)."""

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

    @cached_property
    def free_cells(self) -> tuple[shapely.Geometry, ...]:
        """`W_i = V_i ∩ F` per generator: a shapely Polygon, MultiPolygon or empty geometry
        (built when first read on the compiled path)."""
        return tuple(self._cells.all()[self.base.cell_slot])

    def free_cell(self, i: int) -> shapely.Geometry:
        """`W_i` alone (`free_cells[i]`, building only this one on the compiled path)."""
        return self._cells.get(int(self.base.cell_slot[i]))

    def in_cells(self, points_enu_m: ArrayLike) -> np.ndarray:
        """`(n,)` whether point i `(n, 2)` lies in generator i's convex cell `V_i` (closed, to
        rounding). For a point of F's interior this is whether `W_i` covers it."""
        b = self.base
        return in_convex_cells(b.cell_vertices_enu_m, b.cell_indptr, b.cell_slot, np.asarray(points_enu_m, dtype=float))

    def own_piece(self, i: int) -> shapely.Geometry:
        """The piece of `W_i` that holds generator i, or the nearest one (empty if `W_i` is)."""
        cell = self.free_cell(i)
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
    *,
    compiled: bool = True,
) -> tuple[FreeTessellation, ...]:
    """Each swarm's cells in `area` (a convex area containing F) cut by `free_space`, with the
    free parts' moments for `density` (default uniform): the compiled path, or the shapely one
    (the definition) for coincident generators and with `compiled=False` (the module docstring)."""
    free_space = _validated_free_space(free_space, area)
    density = _validated_density(density)
    xs = _validated_swarms(positions_per_swarm)
    if compiled:
        fast = _tessellate_free_compiled(xs, area, free_space, density)
        if fast is not None:
            return fast
    return _tessellate_free_shapely(xs, area, free_space, density)


def _tessellate_free_compiled(
    xs: list[np.ndarray], area: ConvexArea, free_space: FreeSpace, density: Density
) -> tuple[FreeTessellation, ...] | None:
    """The compiled path (module docstring), or None when the convex cells' kernel gives the
    step back (coincident generators, or a cell its buffers cannot hold)."""
    counts = [len(x) for x in xs]
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    pos = np.ascontiguousarray(np.concatenate(xs), dtype=float)
    n = len(pos)
    max_vertices = len(area.vertices_enu_m) + min(2 * max(counts), 64) + 2  # as planner.fast_step
    base_mass, base_centroid = np.zeros(n), np.zeros((n, 2))
    cell_buf, cell_count = np.zeros((n, max_vertices, 2)), np.zeros(n, dtype=np.int64)
    status = _cells(
        pos,
        bounds,
        np.ascontiguousarray(area.vertices_enu_m, dtype=float),
        1.0,  # the base cells' masses are their areas
        DEFAULT_COINCIDENT_TOL_M,
        base_mass,
        base_centroid,
        np.zeros(len(xs)),
        cell_buf,
        cell_count,
        np.zeros((max_vertices, 2)),
        np.zeros((max_vertices, 2)),
        np.zeros(n),
        np.zeros(n, dtype=bool),
        np.zeros(n),
    )
    if status != _OK:
        return None
    uniform = type(density) is UniformDensity
    state, uniform_moments, pieces = cut_cells(pos, cell_buf, cell_count, free_space, pieces=not uniform)
    if uniform:
        value = float(cast(UniformDensity, density).value_per_m2)
        mass = uniform_moments[:, 0] * value
        first = uniform_moments[:, 1:3] * value
        polar = uniform_moments[:, 3] * value
    else:
        assert pieces is not None
        piece_v, piece_ptr, owner = pieces
        mass, first, polar = np.zeros(n), np.zeros((n, 2)), np.zeros(n)
        if len(owner):
            m, s1, s2 = _moments_batch(density, piece_v, piece_ptr, pos[owner])
            s1 = np.asarray(s1, dtype=float)
            mass[:] = np.bincount(owner, np.asarray(m, dtype=float), minlength=n)
            first[:, 0] = np.bincount(owner, s1[:, 0], minlength=n)
            first[:, 1] = np.bincount(owner, s1[:, 1], minlength=n)
            polar[:] = np.bincount(owner, np.asarray(s2, dtype=float), minlength=n)
    # Every swarm's arrays at once (`tessellation_from_cells` and `_assemble_free` for all the
    # cells: no coincident generators here, each generator its own cell), then a view per swarm.
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(cell_count, out=indptr[1:])
    rows = np.repeat(np.arange(n), cell_count)
    vertices = cell_buf[rows, np.arange(int(indptr[-1])) - np.repeat(indptr[:-1], cell_count)] + pos[rows]
    has = mass > 0.0
    centre = pos.copy()
    centre[has] += first[has] / mass[has, None]
    free_mass = np.where(has, mass, 0.0)
    for arr in (vertices, pos, base_mass, base_centroid, free_mass, centre, polar, state):
        arr.setflags(write=False)
    out = []
    for s in range(len(xs)):
        lo, hi = int(bounds[s]), int(bounds[s + 1])
        ptr = indptr[lo : hi + 1] - indptr[lo]
        ident = np.arange(hi - lo)
        for arr in (ptr, ident):
            arr.setflags(write=False)
        v = vertices[indptr[lo] : indptr[hi]]
        base = Tessellation(base_mass[lo:hi], base_centroid[lo:hi], pos[lo:hi], ident, v, ptr, ident)
        cells = _FreeCells.lazy(state[lo:hi], v, ptr, free_space.polygon)
        out.append(FreeTessellation(base, free_mass[lo:hi], centre[lo:hi], polar[lo:hi], _cells=cells))
    return tuple(out)


def _tessellate_free_shapely(
    xs: Sequence[np.ndarray], area: ConvexArea, free_space: FreeSpace, density: Density
) -> tuple[FreeTessellation, ...]:
    """The shapely path (module docstring): the definition the compiled path is held to."""
    bases = tessellate_many(xs, area, UniformDensity())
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
        out.append(_assemble_free(t, _FreeCells(cut[span]), mass[span], first[span], polar[span]))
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
    t: Tessellation, cells: _FreeCells, mass: np.ndarray, first: np.ndarray, polar: np.ndarray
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
    return FreeTessellation(base=t, masses=masses, centroids_enu_m=centroids, polar_moments=polar_i, _cells=cells)


def tessellate_free(
    positions_enu_m: ArrayLike,
    area: ConvexArea,
    free_space: FreeSpace,
    density: Density | None = None,
    *,
    compiled: bool = True,
) -> FreeTessellation:
    """`tessellate_free_many` for one swarm."""
    return tessellate_free_many([positions_enu_m], area, free_space, density, compiled=compiled)[0]


def coverage_cost_free(tessellation: FreeTessellation) -> float:
    """`sum_i int_{W_i} |x_i - q|^2 phi(q) dq`: the coverage cost over F (shared cells once)."""
    if not isinstance(tessellation, FreeTessellation):
        raise PlannerInputError(f"tessellation must be a FreeTessellation, got {type(tessellation).__name__}")
    return float(np.sum(tessellation.polar_moments))
