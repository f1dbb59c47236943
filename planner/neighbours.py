"""Neighbour limiting as RVO2 does it: a k-d tree, a neighbour distance and a max count.

RVO2 (`KdTree::computeAgentNeighbors`) gives each agent the `maxNeighbors` closest others
whose centres lie strictly within `neighborDist`, in increasing distance; the LP sees their
ORCA lines in that order. `neighbour_table` builds the same table for all vehicles at once,
padded with -1 (the layout `planner.orca.orca_halfplanes_batch` and `planner.fast_orca` take):
from a compiled cell grid by default, or from `scipy.spatial.cKDTree` (`query` with
`distance_upper_bound`, strict as RVO2's test), the two equal up to the order of exact ties.

When does the limited step equal the all-pairs step? An ORCA line changes the LP only if it cuts
the vehicle's max-speed disc (a line that permits the whole disc is never violated by
linearProgram2, bounds no chord in linearProgram1, and in linearProgram3 its bisector with a
violated line never binds, since the minimised worst violation is positive there). For vehicle i
and j at centre distance d, reference velocities |v_i| <= W_i, |v_j| <= W_j, max speed V_i and
responsibility s_ij > 0, the line is *vacuous* on i's disc when

    d >= r_i + r_j + tau * ((V_i + W_i) / s_ij + W_i + W_j).

Reason: every velocity of the truncated cone VO^tau has norm above (d - r_i - r_j) / tau, so
|u| >= (d - r_i - r_j) / tau - |v_i - v_j|; the line is `(v - v_i) . u_hat <= s_ij |u|`, which
every |v| <= V_i meets once s_ij |u| >= V_i + W_i.

This is *farther* than the contact distance `r_i + r_j + (V_i + V_j) tau` (the farthest pair
that can touch within tau): ORCA also constrains pairs that cannot collide within tau. With
s = 1/2 and all speeds V the contact distance is `2r + 2 V tau` and the vacuous distance
`2r + 6 V tau`. Example (s = 1/2): i moving away from j at speed V, j following at the same
velocity at centre distance `2r + 3 V tau` (beyond contact): the relative velocity is 0, |u| =
3 V, and j's line forbids i any velocity component toward j above V / 2; dropping j changes
i's velocity whenever i prefers to turn back toward j faster than that.

So, with `neighbour_limits` (the vacuous distance) and no row saturated (at most
`max_neighbours` others within the distance), the limited step gives every vehicle the same set
of non-vacuous lines as the all-pairs step. The results then differ only by line *order*: the
feasible optimum does not depend on it (beyond rounding), linearProgram3's infeasible fallback
can, where its minimax point is not unique (ties; measured: none above 1e-13 on a dense
600-vehicle scene with 121 fallbacks, index order against distance order). They can differ
when more than `max_neighbours` vehicles lie within the distance (`saturated`), or when the
RVO2-style contact distance is used instead of the vacuous one
(`tests/planner/test_neighbours.py` shows both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import numpy as np
from numba import njit
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from planner.errors import PlannerInputError
from planner.linear_program import _as_array, _as_scalar

if TYPE_CHECKING:
    from planner._types import FloatArray, IntArray

__all__ = ["NeighbourLimits", "NeighbourTable", "neighbour_limits", "neighbour_table"]

# Hexagonal packing density: no arrangement of equal disjoint discs covers more of the plane.
_HEX_PACKING_DENSITY = math.pi / (2.0 * math.sqrt(3.0))
# Added to the vacuous distance so that rounding never turns a vacuous line into a tangent one.
DEFAULT_DIST_MARGIN_M = 1e-3


@dataclass(frozen=True)
class NeighbourLimits:
    """Neighbour distance and count for a scene (`neighbour_limits`)."""

    neighbour_dist_m: float
    """Centre distance beyond which no ORCA line can cut a vehicle's max-speed disc, plus a
    margin: the distance to pass to `neighbour_table` for a result equal to all pairs."""
    contact_dist_m: float
    """`2 r_max + 2 v_max tau`: the farthest centres that can touch within tau (RVO2's usual
    choice of neighborDist; not enough for equality with all pairs, see the module docstring)."""
    max_neighbours: int
    """Upper bound on the others within `neighbour_dist_m` of a vehicle when no two discs
    overlap (hexagonal packing of the smallest discs); rows that exceed the count actually used
    are reported by `NeighbourTable.saturated`."""


@dataclass(frozen=True, eq=False)
class NeighbourTable:
    """Each vehicle's neighbours in increasing distance (`neighbour_table`)."""

    indices: np.ndarray
    """(n, k) int64: row i lists the vehicles within the distance, nearest first, never i
    itself; padded at the end with -1."""
    counts: np.ndarray
    """(n,) int: valid entries of each row."""
    saturated: np.ndarray
    """(n,) bool: more than k others lie within the distance (the farthest were dropped, and
    the limited result may differ from all pairs)."""


def _per_vehicle(value: object, name: str, n: int | None) -> np.ndarray:
    if np.ndim(cast("ArrayLike", value)) == 0:  # np.ndim takes any object (a non-array is 0-d)
        return np.array([_as_scalar(value, name, minimum=0.0, strict=False)])
    array = _as_array(value, name, (n,))
    if array.size and array.min() < 0.0:
        raise PlannerInputError(f"{name}: must be >= 0, got min {array.min()!r}")
    return array


def neighbour_limits(
    radius_m: object,
    max_speed_m_s: object,
    *,
    tau_s: float,
    min_responsibility: float = 0.5,
    ref_speed_m_s: object | None = None,
    margin_m: float = DEFAULT_DIST_MARGIN_M,
) -> NeighbourLimits:
    """Safe neighbour distance and count from the scene's radii, speeds and horizon.

    radius_m, max_speed_m_s: scalar or (n,), the radii ORCA uses (with any safety buffer) and
    the max speeds. tau_s: ORCA horizon (> 0). min_responsibility: the smallest share any
    vehicle takes toward a neighbour (in (0, 1]; a share of 0 gives a line through the
    vehicle's own reference velocity at any distance, so no finite distance is safe).
    ref_speed_m_s: bound on the reference velocities' speeds (default the max speeds: true
    for preferred velocities limited to max speed; give more for measured velocities that can
    overshoot). margin_m: >= 0, added to the distance.

    Returns `2 r_max + tau ((V_max + W_max) / s_min + 2 W_max) + margin` (the module
    docstring's vacuous distance, maximised over pairs).
    """
    radii = _per_vehicle(radius_m, "radius_m", None)
    speeds = _per_vehicle(max_speed_m_s, "max_speed_m_s", None)
    if radii.size == 0 or radii.min() <= 0.0:
        raise PlannerInputError("radius_m: need at least one radius, all > 0")
    if speeds.size == 0:
        raise PlannerInputError("max_speed_m_s: need at least one speed")
    ref = speeds if ref_speed_m_s is None else _per_vehicle(ref_speed_m_s, "ref_speed_m_s", None)
    if ref.size == 0:
        raise PlannerInputError("ref_speed_m_s: need at least one speed")
    tau = _as_scalar(tau_s, "tau_s", minimum=0.0, strict=True)
    share = _as_scalar(min_responsibility, "min_responsibility", minimum=0.0, strict=True)
    if share > 1.0:
        raise PlannerInputError(f"min_responsibility: must be <= 1, got {share!r}")
    margin = _as_scalar(margin_m, "margin_m", minimum=0.0, strict=False)
    r_max, r_min = float(radii.max()), float(radii.min())
    v_max, w_max = float(speeds.max()), float(ref.max())
    dist = 2.0 * r_max + tau * ((v_max + w_max) / share + 2.0 * w_max) + margin
    contact = 2.0 * r_max + 2.0 * v_max * tau
    # Disjoint discs of radius >= r_min with centres within dist lie in a disc of radius
    # dist + r_min; packing bounds their number (the vehicle itself excluded).
    packing = _HEX_PACKING_DENSITY * ((dist + r_min) / r_min) ** 2
    return NeighbourLimits(neighbour_dist_m=dist, contact_dist_m=contact, max_neighbours=max(int(packing) - 1, 0))


def neighbour_table(
    pos_enu_m: object,
    *,
    neighbour_dist_m: float,
    max_neighbours: int | None,
    method: str = "grid",
    tree: cKDTree | None = None,
) -> NeighbourTable:
    """Each vehicle's closest others strictly within `neighbour_dist_m`, nearest first (RVO2).

    pos_enu_m: (n, 2). neighbour_dist_m: > 0. max_neighbours: >= 0, the table's width k, or
    None for every vehicle within the distance (k = the largest such count, so no row is ever
    saturated).
    method: "kdtree", `scipy.spatial.cKDTree.query` (k = max_neighbours + 2: self, the row,
    one more to detect saturation; `distance_upper_bound`), the reference; or "grid" (default),
    the same table from a compiled cell list (cells of the neighbour distance, the 3 x 3 cells
    around each vehicle scanned, the k nearest kept by insertion as RVO2's
    `insertAgentNeighbor` does), 3-10 times faster than the tree's query (which dominates an
    ORCA step, `benchmarks/bench_fast_orca.py`). tree: for "kdtree", a `cKDTree` of these
    positions, if the caller has one.
    The two methods give the same table except in the order of others at exactly equal
    distances (the grid keeps increasing index; RVO2's tree its own traversal order).
    """
    pos = _as_array(pos_enu_m, "pos_enu_m", (None, 2))
    n = len(pos)
    dist = _as_scalar(neighbour_dist_m, "neighbour_dist_m", minimum=0.0, strict=True)
    if max_neighbours is not None and (
        isinstance(max_neighbours, bool) or not isinstance(max_neighbours, (int, np.integer)) or max_neighbours < 0
    ):
        raise PlannerInputError(f"max_neighbours: expected an int >= 0 or None, got {max_neighbours!r}")
    if method not in ("grid", "kdtree"):
        raise PlannerInputError(f"method: expected 'grid' or 'kdtree', got {method!r}")
    if n == 0:
        empty = np.zeros((0, 0 if max_neighbours is None else int(max_neighbours)), dtype=np.int64)
        return NeighbourTable(empty, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
    if method == "grid":
        if tree is not None:
            raise PlannerInputError("tree: only used by method='kdtree'")
        return _grid_table(pos, dist, max_neighbours)
    if tree is None:
        tree = cKDTree(pos)
    elif tree.n != n:
        raise PlannerInputError(f"tree: holds {tree.n} points, positions {n}")
    if max_neighbours is None:
        in_range = tree.query_ball_point(pos, np.nextafter(dist, 0.0), return_length=True)
        width = max(int(np.max(in_range)) - 1, 0)
    else:
        width = int(max_neighbours)
    # Self plus `width` others, plus one more to tell a full row from a saturated one.
    query_k = min(width + 2, n)
    _, idx = tree.query(pos, k=query_k, distance_upper_bound=dist)
    idx = np.asarray(idx, dtype=np.int64).reshape(n, query_k)
    valid = (idx < n) & (idx != np.arange(n)[:, None])
    found = valid.sum(axis=1)
    # The tree returns each row by increasing distance, misses (index n) last; self comes
    # first except among coincident vehicles, whose rows are compacted one by one.
    table = np.where(valid[:, 1:], idx[:, 1:], -1)
    odd = np.flatnonzero(idx[:, 0] != np.arange(n))
    if odd.size:
        order = np.argsort(~valid[odd], axis=1, kind="stable")
        rows = np.take_along_axis(np.where(valid[odd], idx[odd], -1), order, axis=1)
        table[odd] = rows[:, : query_k - 1]
    table = table[:, :width]
    if table.shape[1] < width:  # fewer points than the width
        table = np.hstack([table, np.full((n, width - table.shape[1]), -1, dtype=np.int64)])
    table = np.ascontiguousarray(table)
    counts = np.minimum(found, width)
    saturated = found > width
    for array in (table, counts, saturated):
        array.setflags(write=False)
    return NeighbourTable(indices=table, counts=counts, saturated=saturated)


def _grid_table(pos: np.ndarray, dist: float, max_neighbours: int | None) -> NeighbourTable:
    n = len(pos)
    lo = pos.min(axis=0)
    extent = pos.max(axis=0) - lo
    # Cells at least the neighbour distance wide (so the 3 x 3 block holds every neighbour),
    # wider when the scene spans more than ~1e6 cells per axis (ids stay small).
    cell = max(dist, float(extent.max()) / 1.0e6)
    nx = int(extent[0] // cell) + 1
    ny = int(extent[1] // cell) + 1
    ids = ((pos[:, 1] - lo[1]) // cell).astype(np.int64) * nx + ((pos[:, 0] - lo[0]) // cell).astype(np.int64)
    if nx * ny <= 4 * n + 1024:
        # Few cells: a counting sort and a table of where each cell starts (O(1) lookups).
        order, cell_start = _counting_sort(ids, nx * ny)
    else:
        # Many empty cells (a spread-out scene): sort, and look cells up by bisection.
        order = np.argsort(ids, kind="stable").astype(np.int64)
        cell_start = np.zeros(0, dtype=np.int64)
    # Vehicles sorted by cell: each block of candidate cells is contiguous in memory.
    sorted_ids = np.ascontiguousarray(ids[order])
    sorted_pos = np.ascontiguousarray(pos[order])
    dist_sq = dist * dist
    if max_neighbours is None:
        width = int(_grid_count(sorted_pos, sorted_ids, cell_start, nx, dist_sq).max())
    else:
        width = int(max_neighbours)
    table = np.full((n, width), -1, dtype=np.int64)
    found = np.zeros(n, dtype=np.int64)
    _grid_fill(sorted_pos, sorted_ids, cell_start, order, nx, dist_sq, table, found)
    counts = np.minimum(found, width)
    saturated = found > width
    for array in (table, counts, saturated):
        array.setflags(write=False)
    return NeighbourTable(indices=table, counts=counts, saturated=saturated)


@njit(cache=True)
def _counting_sort(ids: IntArray, n_cells: int) -> tuple[IntArray, IntArray]:
    """(order, cell_start): a stable sort of the vehicles by cell id, and (n_cells + 1,) the
    sorted position where each cell's vehicles start."""
    cell_start = np.zeros(n_cells + 1, dtype=np.int64)
    for c in ids:
        cell_start[c + 1] += 1
    for c in range(n_cells):
        cell_start[c + 1] += cell_start[c]
    fill = cell_start[:-1].copy()
    order = np.empty(ids.shape[0], dtype=np.int64)
    for i in range(ids.shape[0]):
        order[fill[ids[i]]] = i
        fill[ids[i]] += 1
    return order, cell_start


@njit(cache=True)
def _row_block(
    sorted_ids: IntArray,
    cell_start: IntArray,
    nx: int,
    a: int,
    row_offset: int,
    reach: int,
) -> tuple[int, int]:
    """`_block` over `2 reach + 1` cells: [start, stop) in the sorted arrays
    of the cells of row `row_offset` (-reach .. reach) within `reach` columns of sorted vehicle
    a's cell (clamped at the grid's edges; rows outside the grid are empty)."""
    cid = sorted_ids[a]
    cx = cid % nx
    x_lo = max(cx - reach, 0)
    x_hi = min(cx + reach, nx - 1)
    base = cid - cx + row_offset * nx
    if cell_start.shape[0] > 0:
        if base < 0 or base >= cell_start.shape[0] - 1:
            return 0, 0
        return cell_start[base + x_lo], cell_start[base + x_hi + 1]
    return (
        np.searchsorted(sorted_ids, base + x_lo, side="left"),
        np.searchsorted(sorted_ids, base + x_hi, side="right"),
    )


@njit(cache=True)
def _block(sorted_ids: IntArray, cell_start: IntArray, nx: int, a: int, row_offset: int) -> tuple[int, int]:
    """[start, stop) in the sorted arrays of the up-to-3 cells of row `row_offset` (-1, 0,
    1) around sorted vehicle a's cell (clamped at the grid's left and right edges; rows
    outside the grid are empty)."""
    return _row_block(sorted_ids, cell_start, nx, a, row_offset, 1)


@njit(cache=True)
def _grid_count(
    sorted_pos: FloatArray,
    sorted_ids: IntArray,
    cell_start: IntArray,
    nx: int,
    dist_sq: float,
) -> IntArray:
    """(n,) in sorted order: others strictly within the distance of each vehicle."""
    n = sorted_pos.shape[0]
    out = np.zeros(n, dtype=np.int64)
    for a in range(n):
        px = sorted_pos[a, 0]
        py = sorted_pos[a, 1]
        c = 0
        for row_offset in range(-1, 2):
            start, stop = _block(sorted_ids, cell_start, nx, a, row_offset)
            for s in range(start, stop):
                rx = sorted_pos[s, 0] - px
                ry = sorted_pos[s, 1] - py
                if s != a and rx * rx + ry * ry < dist_sq:
                    c += 1
        out[a] = c
    return out


@njit(cache=True)
def _grid_fill(
    sorted_pos: FloatArray,
    sorted_ids: IntArray,
    cell_start: IntArray,
    order: IntArray,
    nx: int,
    dist_sq: float,
    table: IntArray,
    found: IntArray,
) -> None:
    """Row i of `table` (original order): the k nearest others strictly within the distance,
    nearest first, ties by increasing index (RVO2's insertAgentNeighbor: insertion into a
    sorted row); `found[i]`: how many others are within the distance in all."""
    n = sorted_pos.shape[0]
    k = table.shape[1]
    best_d = np.empty(k + 1)
    best_j = np.empty(k + 1, dtype=np.int64)
    for a in range(n):
        px = sorted_pos[a, 0]
        py = sorted_pos[a, 1]
        filled = 0
        total = 0
        for row_offset in range(-1, 2):
            start, stop = _block(sorted_ids, cell_start, nx, a, row_offset)
            for s in range(start, stop):
                rx = sorted_pos[s, 0] - px
                ry = sorted_pos[s, 1] - py
                d_sq = rx * rx + ry * ry
                if d_sq >= dist_sq or s == a:
                    continue
                total += 1
                j = order[s]
                # Insert into the sorted row (one spare slot at the end, dropped when full);
                # farther entries, or equal ones with a larger index, move one place right.
                slot = filled
                while slot > 0 and (best_d[slot - 1] > d_sq or (best_d[slot - 1] == d_sq and best_j[slot - 1] > j)):
                    best_d[slot] = best_d[slot - 1]
                    best_j[slot] = best_j[slot - 1]
                    slot -= 1
                best_d[slot] = d_sq
                best_j[slot] = j
                if filled < k:
                    filled += 1
        i = order[a]
        for c in range(filled):
            table[i, c] = best_j[c]
        found[i] = total
