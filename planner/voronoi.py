"""Bounded Voronoi tessellation of one swarm's generators in a convex area, with cell masses and centres.

`tessellate(positions, area, density)` returns each generator's cell
`V_i = {q in area : |q - x_i| <= |q - x_j| for all j}` (paper Section II-A), its mass
`M_i = int_{V_i} phi` and its centre of mass `CM_i` (the Lloyd target, paper eqs. for M_V and CM_V).
`coverage_cost` is the paper's `V(x) = sum_i int_{V_i} |x_i - q|^2 phi(q) dq`.

Defined behaviour in the corner cases:

- **One generator**: its cell is the whole area.
- **Collinear generators** (and two generators): handled like any others (cells are strips).
- **Coincident generators**: generators closer than `coincident_tol_m` to each other (transitively)
  form a group that shares one cell, the cell of the group's first member computed without the
  others. Every member receives that whole cell, its mass and its centre (so their Lloyd targets are
  equal); `coverage_cost` counts the shared cell once, about the first member's position.
- **Generators outside the area** still own the points of the area nearest to them. A cell may then
  be empty: its vertices are a `(0, 2)` array, its mass is 0 and its centre is the generator's own
  position, so that Lloyd's law `u = c (CM - x)` keeps it still. The same centre is given to any cell
  of zero mass (a density that vanishes on the whole cell).

How it is computed (`tessellate`, all numpy, no Python loop over cells):

1. Coincident groups (a k-d tree's pairs within the tolerance); one generator per group goes on.
   Generators so far away that they provably own nothing (more than 10 times max(area radius,
   nearest generator's distance) from the area's centroid) get empty cells and stay out of qhull.
2. qhull's Delaunay triangulation (`scipy.spatial.Delaunay`) of the generators plus three far
   "phantom" points, which keep qhull well posed for one, two or collinear generators, make every
   generator's Voronoi cell bounded, and are too far to own any point of the area.
3. Each cell is the polygon of the circumcentres of its generator's triangles (each computed about
   the vertex opposite its longest edge, for needle triangles), walked counter-clockwise around the
   generator through the triangles' adjacency (pointer jumping ranks the walk); the edge after the
   circumcentre of CCW triangle (i, p, q) lies on the bisector of i and q.
4. Cells whose vertices all lie in the area are final. The others are clipped by the area's edges
   (Sutherland-Hodgman, all cut cells at once per area edge), each crossing point computed as the
   intersection of the cell edge's bisector line with the area edge's line, so the far vertices
   near the phantoms cost no precision. Repeated vertices (cocircular generators) are merged.
5. Masses and centres from the density's batched moments, about each generator.

Steps 2-4 build the cells in `planner.voronoi_cells` (qhull itself runs here, `_bounded_cells_many`).

If qhull fails or returns a degenerate triangulation, a robust path clips the area by every other
generator's bisector, all cells at once. `planner.reference.tessellate_reference` is the plain definition (each cell
clipped by every other generator's bisector in a Python loop); the tests hold them together to 1e-9.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TypeAlias, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, QhullError, cKDTree

from planner.area import ConvexArea
from planner.density import Density, UniformDensity
from planner.errors import PlannerInputError
from planner.voronoi_cells import (
    _all_pairs,
    _area_lines,
    _bounded_cells_clip,
    _Cells,
    _cells_from_triangulations,
    _expand_far,
    _far_split,
    _phantoms,
    _reach,
    _Triangulation,
)

__all__ = [
    "Tessellation",
    "tessellate",
    "tessellate_many",
    "coverage_cost",
    "DEFAULT_COINCIDENT_TOL_M",
]

DEFAULT_COINCIDENT_TOL_M = 1e-9
"""Generators closer than this (metres) share one cell."""

NEGLIGIBLE_AREA_REL = 1e-12
"""A cell with less than this share of the tessellated area counts as empty (zero mass)."""

_EMPTY_CELL = np.zeros((0, 2))
_EMPTY_CELL.setflags(write=False)

_MomentsBatch: TypeAlias = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
"""`BatchDensity.moments_batch`, bound to its density."""


@dataclass(frozen=True, eq=False)
class Tessellation:
    """The bounded Voronoi tessellation of one swarm's generators. Arrays are read-only.

    `cells[i]` is generator i's cell. The cells are stored once per coincident group, flat:
    group c's vertices are `cell_vertices_enu_m[cell_indptr[c]:cell_indptr[c + 1]]` and generator
    i's group is `cell_slot[i]`; `cells` builds the per-generator tuple on first use.
    """

    masses: np.ndarray
    """`(n,)` cell masses `int_{V_i} phi` (square metres times the density's unit)."""
    centroids_enu_m: np.ndarray
    """`(n, 2)` centres of mass, ENU metres (the generator itself for a cell of zero or negligible mass)."""
    generators_enu_m: np.ndarray
    """`(n, 2)` the positions the tessellation was built from."""
    representatives: np.ndarray
    """`(n,)` int: index of the first generator of i's coincident group (i itself when alone)."""
    cell_vertices_enu_m: np.ndarray
    """`(V, 2)` the distinct cells' vertices, cell after cell, each counter-clockwise."""
    cell_indptr: np.ndarray
    """`(n_groups + 1,)` int: where each distinct cell starts in `cell_vertices_enu_m`."""
    cell_slot: np.ndarray
    """`(n,)` int: the distinct cell of generator i."""

    @cached_property
    def cells(self) -> tuple[np.ndarray, ...]:
        """Cell i's vertices `(k_i, 2)`, ENU metres, counter-clockwise; `(0, 2)` for an empty cell."""
        v, ptr = self.cell_vertices_enu_m, self.cell_indptr
        pieces = [v[a:b] if b > a else _EMPTY_CELL for a, b in zip(ptr[:-1].tolist(), ptr[1:].tolist())]
        return tuple(pieces[s] for s in self.cell_slot.tolist())

    @property
    def n_generators(self) -> int:
        return len(self.masses)


# ---------------------------------------------------------------------------- validation
def _validated_positions(positions_enu_m: ArrayLike, name: str = "positions_enu_m") -> np.ndarray:
    try:
        x = np.array(positions_enu_m, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PlannerInputError(f"{name} must be an (n, 2) array of numbers: {exc}") from None
    if x.ndim != 2 or x.shape[1] != 2:
        raise PlannerInputError(f"{name} must have shape (n, 2), got {x.shape}")
    if len(x) == 0:
        raise PlannerInputError(f"{name} must hold at least one generator, got none")
    bad = np.flatnonzero(~np.isfinite(x).all(axis=1))
    if bad.size:
        raise PlannerInputError(f"{name}[{bad[0]}] = {tuple(x[bad[0]].tolist())} is not finite (NaN or infinite)")
    return x


def _validated_swarms(positions_per_swarm: Sequence[ArrayLike] | np.ndarray) -> list[np.ndarray]:
    """`tessellate_many`'s positions: one validated `(n_s, 2)` float copy per swarm."""
    if isinstance(positions_per_swarm, np.ndarray) and positions_per_swarm.ndim == 2:
        raise PlannerInputError(
            "positions_per_swarm must be a sequence of (n, 2) arrays, one per swarm; for one swarm call tessellate"
        )
    if len(positions_per_swarm) == 0:
        raise PlannerInputError("positions_per_swarm must hold at least one swarm, got none")
    return [
        _validated_positions(p, "positions_enu_m" if len(positions_per_swarm) == 1 else f"positions_per_swarm[{s}]")
        for s, p in enumerate(positions_per_swarm)
    ]


def _validated_area(area: object) -> ConvexArea:
    if not isinstance(area, ConvexArea):
        raise PlannerInputError(
            f"area must be a planner.area.ConvexArea (build it with ConvexArea.from_vertices), "
            f"got {type(area).__name__}"
        )
    return area


def _validated_density(density: Density | None) -> Density:
    if density is None:
        return UniformDensity()
    if not callable(getattr(density, "moments", None)):
        raise PlannerInputError(f"density must have a moments(polygon) method, got {type(density).__name__}")
    return density


def _validated_tol(tol: float) -> float:
    t = float(tol)
    if not np.isfinite(t) or t < 0:
        raise PlannerInputError(f"coincident_tol_m must be finite and >= 0, got {tol!r}")
    return t


# ---------------------------------------------------------------------------- coincident groups
def _representatives(x: np.ndarray, tol: float) -> np.ndarray:
    """`(n,)` index of the first member of each generator's group of generators within `tol`."""
    n = len(x)
    rep = np.arange(n)
    if n < 2:
        return rep
    first: np.ndarray
    inverse: NDArray[np.intp]
    label: NDArray[np.int32]  # scipy's connected_components labels
    pairs = cKDTree(x).query_pairs(r=tol, output_type="ndarray") if tol > 0 else None
    if tol == 0:
        # Exact duplicates only.
        _, first, inverse = np.unique(x, axis=0, return_index=True, return_inverse=True)
        return first[inverse.reshape(-1)]
    if pairs is None or len(pairs) == 0:
        return rep
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, n)
    np.minimum.at(first, label, np.arange(n))
    return first[label]


# ---------------------------------------------------------------------------- cells
def _bounded_cells(
    g: np.ndarray, polygon: np.ndarray, edges: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Cells of distinct generators `g (m, 2)` in the convex CCW `polygon (k, 2)`, as CSR arrays.

    Coordinates are centred on the area's centroid; `edges` optionally gives the polygon's outward
    unit normals `(k, 2)` and offsets `(k,)` in that frame. Returns (vertices (V, 2), indptr (m + 1,)).

    Far generators own nothing and stay out of qhull, whose precision their scale would spoil: with
    d = max(area radius R, nearest generator's distance d_min) and a far generator at more than 10 d,
    every area point q is within R + d_min <= 2 d of the nearest generator and more than 9 d from
    the far one. The others go through qhull and `_cells_from_triangulations`.
    """
    return _bounded_cells_many([g], polygon, edges)[0]


def _bounded_cells_many(
    gs: list[np.ndarray], polygon: np.ndarray, edges: tuple[np.ndarray, np.ndarray] | None = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """`_bounded_cells` for several independent generator sets: qhull once per set, then the cells
    of all sets built, clipped and tidied together."""
    an, ao = _area_lines(polygon, edges)
    k = len(polygon)
    fars = [_far_split(g, polygon) for g in gs]
    near = [g[~far] for g, far in zip(gs, fars)]
    cells: list[_Cells | None] = [None] * len(gs)
    tris: dict[int, _Triangulation] = {}
    for s, g in enumerate(near):
        if len(g) == 1:
            cells[s] = (polygon.copy(), np.array([0, k], dtype=np.int64))
            continue
        reach = _reach(g, polygon)
        pts = np.vstack([g, _phantoms(reach)])
        try:
            tri = Delaunay(pts)
        except QhullError:  # pragma: no cover - the phantoms make the input full-dimensional
            cells[s] = _bounded_cells_clip(g, polygon, *_all_pairs(len(g)))
            continue
        tris[s] = (pts, tri.simplices, tri.neighbors, reach)
    if tris:
        together = _cells_from_triangulations(list(tris.values()), an, ao)
        if together is None:
            # Some set's triangulation is degenerate: retry set by set, then the robust path.
            for s, tri in tris.items():
                alone = _cells_from_triangulations([tri], an, ao)
                cells[s] = (
                    alone[0] if alone is not None else _bounded_cells_clip(near[s], polygon, *_all_pairs(len(near[s])))
                )
        else:
            for s, c in zip(tris, together):
                cells[s] = c
    filled = cast("list[_Cells]", cells)  # every set got its cells above
    return [_expand_far(far, *c) for far, c in zip(fars, filled)]


# ---------------------------------------------------------------------------- moments and assembly
def _moments_batch(
    density: Density, vertices: np.ndarray, indptr: np.ndarray, about: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass, first and polar moments of the CSR cells, cell c about `about[c]`: the density's
    `moments_batch` when it has one (`planner.density.BatchDensity`), else `moments` per cell."""
    batch = getattr(density, "moments_batch", None)
    if callable(batch):
        batch_fn: _MomentsBatch = batch
        return batch_fn(vertices, indptr, about)
    # A density with only the protocol's moments(polygon): moments about the origin, shifted.
    n = len(indptr) - 1
    mass, first, polar = np.zeros(n), np.zeros((n, 2)), np.zeros(n)
    for c in range(n):
        lo, hi = indptr[c], indptr[c + 1]
        if hi - lo < 3:
            continue
        m0, s1, s2 = density.moments(vertices[lo:hi])
        s1 = np.asarray(s1, dtype=float)
        a = about[c]
        mass[c] = m0
        first[c] = s1 - a * m0
        polar[c] = s2 - 2.0 * float(a @ s1) + float(a @ a) * m0
    return mass, first, polar


def _csr_polygon_areas(vertices: np.ndarray, indptr: np.ndarray) -> np.ndarray:
    """Unsigned shoelace areas `(m,)` of the CSR polygons `vertices (N, 2)`, `indptr (m+1,)`."""
    m = len(indptr) - 1
    if m <= 0 or len(vertices) == 0:
        return np.zeros(max(m, 0))
    counts = np.diff(indptr)
    nxt = np.arange(1, len(vertices) + 1)
    nonempty = counts > 0
    nxt[indptr[1:][nonempty] - 1] = indptr[:-1][nonempty]  # each polygon's last vertex wraps
    v = np.asarray(vertices, dtype=float)
    ref = np.repeat(v[indptr[:-1][nonempty]], counts[nonempty], axis=0)  # local origin per polygon
    a, b = v - ref, v[nxt] - ref
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    owner = np.repeat(np.arange(m), counts)
    return 0.5 * np.abs(np.bincount(owner, cross, minlength=m))


def _assemble(
    x: np.ndarray,
    rep: np.ndarray,
    uniq: np.ndarray,
    vertices: np.ndarray,
    indptr: np.ndarray,
    density: Density,
    moments: tuple[np.ndarray, np.ndarray] | None = None,
) -> Tessellation:
    """Moments of the representatives' cells (unless given), then each generator gets its group's cell."""
    about = x[uniq]
    if moments is None:
        mass, first, _ = _moments_batch(density, vertices, indptr, about)
    else:
        mass, first = moments
    mass = np.asarray(mass, dtype=float)
    first = np.asarray(first, dtype=float)
    centroid = about.copy()
    # A cell whose area is a rounding residue of the whole (a sliver left by clipping, e.g. of a
    # generator just outside the area) is numerically empty: its centre, the ratio of two rounding
    # errors, means nothing, so it is treated like an empty cell (the generator stands still).
    # The test is on the area, not the mass: a far tail cell of a narrow density has a tiny but
    # well-computed mass and keeps it.
    cell_area = _csr_polygon_areas(vertices, indptr)
    pos = (mass > 0.0) & (cell_area > NEGLIGIBLE_AREA_REL * float(cell_area.sum()))
    centroid[pos] += first[pos] / mass[pos, None]
    mass = np.where(pos, mass, 0.0)
    slot = np.empty(len(x), dtype=np.int64)
    slot[uniq] = np.arange(len(uniq))
    slot = slot[rep]
    masses = mass[slot]
    centroids = centroid[slot]
    generators = x.copy()
    vertices = np.ascontiguousarray(vertices, dtype=float)
    indptr = np.asarray(indptr, dtype=np.int64)
    for arr in (masses, centroids, generators, rep, vertices, indptr, slot):
        arr.setflags(write=False)
    return Tessellation(
        masses=masses,
        centroids_enu_m=centroids,
        generators_enu_m=generators,
        representatives=rep,
        cell_vertices_enu_m=vertices,
        cell_indptr=indptr,
        cell_slot=slot,
    )


def tessellate(
    positions_enu_m: ArrayLike,
    area: ConvexArea,
    density: Density | None = None,
    *,
    coincident_tol_m: float = DEFAULT_COINCIDENT_TOL_M,
) -> Tessellation:
    """Bounded Voronoi tessellation of one swarm's generators `(n, 2)` in `area`, with masses and centres.

    `density` defaults to `UniformDensity()`. See the module docstring for coincident generators,
    generators outside the area and empty cells. Raises `PlannerInputError` for a bad argument.
    """
    return tessellate_many([positions_enu_m], area, density, coincident_tol_m=coincident_tol_m)[0]


def tessellate_many(
    positions_per_swarm: Sequence[ArrayLike] | np.ndarray,
    area: ConvexArea,
    density: Density | None = None,
    *,
    coincident_tol_m: float = DEFAULT_COINCIDENT_TOL_M,
) -> tuple[Tessellation, ...]:
    """`tessellate` for several swarms at once (each swarm's own tessellation, independent).

    The same results as one `tessellate` call per swarm; qhull runs once per swarm, but the
    clipping by the area and the moments run once for all, which saves the fixed per-call cost when
    many small swarms are tessellated every step.
    """
    area = _validated_area(area)
    density = _validated_density(density)
    tol = _validated_tol(coincident_tol_m)
    xs = _validated_swarms(positions_per_swarm)
    origin = area.centroid_enu_m
    edges = (area.edge_normals, area.edge_offsets - area.edge_normals @ origin)
    reps = [_representatives(x, tol) for x in xs]
    uniqs = [np.flatnonzero(rep == np.arange(len(x))) for x, rep in zip(xs, reps)]
    cells = _bounded_cells_many([x[uniq] - origin for x, uniq in zip(xs, uniqs)], area.vertices_enu_m - origin, edges)
    # One moments call for every swarm's cells.
    offsets = np.cumsum([0] + [len(v) for v, _ in cells])
    all_vertices = np.concatenate([v for v, _ in cells]) + origin
    all_indptr = np.concatenate([[0]] + [ptr[1:] + off for (_, ptr), off in zip(cells, offsets[:-1])])
    all_about = np.concatenate([x[uniq] for x, uniq in zip(xs, uniqs)])
    mass, first, _ = _moments_batch(density, all_vertices, all_indptr, all_about)
    out = []
    first_cell = 0
    for x, rep, uniq, (v, ptr), off in zip(xs, reps, uniqs, cells, offsets[:-1]):
        n_cells = len(uniq)
        span = slice(first_cell, first_cell + n_cells)
        out.append(
            _assemble(
                x,
                rep,
                uniq,
                all_vertices[off : off + len(v)],
                ptr,
                density,
                moments=(np.asarray(mass, dtype=float)[span], np.asarray(first, dtype=float)[span]),
            )
        )
        first_cell += n_cells
    return tuple(out)


# ---------------------------------------------------------------------------- reference
def _clip_polygon(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of convex `poly (k, 2)` where `normal @ q <= offset`."""
    out: list[np.ndarray] = []
    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        da, db = float(normal @ a - offset), float(normal @ b - offset)
        if da <= 0.0:
            out.append(a)
        if da * db < 0.0:
            out.append(a + (da / (da - db)) * (b - a))
    return np.array(out) if out else np.zeros((0, 2))


# ---------------------------------------------------------------------------- cost
def coverage_cost(positions_enu_m: ArrayLike, tessellation: Tessellation, density: Density | None = None) -> float:
    """`V(x) = sum_i int_{V_i} |x_i - q|^2 phi(q) dq` over the tessellation's cells (paper eq. 3).

    Closed form from the cell moments: `|x|^2 M - 2 x.S1 + S2`, evaluated as the polar moment about
    x_i itself (the same number, without cancellation far from the origin). A cell shared by
    coincident generators counts once, about its first member's position.
    """
    x = _validated_positions(positions_enu_m)
    if not isinstance(tessellation, Tessellation):
        raise PlannerInputError(f"tessellation must be a Tessellation, got {type(tessellation).__name__}")
    if len(x) != tessellation.n_generators:
        raise PlannerInputError(
            f"positions_enu_m has {len(x)} generators but the tessellation has {tessellation.n_generators}"
        )
    density = _validated_density(density)
    # One term per distinct cell, about the position of the first generator that owns it.
    # (Distinct cells are stored in the order of their first members.)
    owner = np.flatnonzero(tessellation.representatives == np.arange(len(x)))
    _, _, polar = _moments_batch(density, tessellation.cell_vertices_enu_m, tessellation.cell_indptr, x[owner])
    return float(np.sum(polar))
