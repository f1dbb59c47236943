"""The fast step's cell grids and its last stage, compiled: pairs from a grid, the safety pass.

Part of `planner.fast_step`'s kernel (its module docstring, stage 5); a module of its own for
size. `_grid` bins the vehicles as `planner.neighbours._grid_table` does, `_row_block` reads a
row of cells around a vehicle, `_pairs_within` lists the pairs closer than a bound, and
`_safety` is `planner.safety.safety_pass` over candidate pairs. numba's disk cache of the kernel
is keyed on `planner/fast_kernel.py`'s source: after an edit here, touch that file.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from planner.neighbours import _block, _counting_sort
from planner.safety import _CANDIDATE_SLACK_REL, CONTACT_BUFFER_M

if TYPE_CHECKING:
    from planner._types import BoolArray, FloatArray, IntArray


@njit(cache=True)
def _bounds(pos: FloatArray) -> tuple[float, float, float, float]:
    """The centres' bounding box (lo_x, lo_y, hi_x, hi_y); needs one centre at least."""
    lo_x = pos[0, 0]
    lo_y = pos[0, 1]
    hi_x = lo_x
    hi_y = lo_y
    for a in range(pos.shape[0]):
        lo_x = min(lo_x, pos[a, 0])
        lo_y = min(lo_y, pos[a, 1])
        hi_x = max(hi_x, pos[a, 0])
        hi_y = max(hi_y, pos[a, 1])
    return lo_x, lo_y, hi_x, hi_y


@njit(cache=True)
def _grid(pos: FloatArray, cell_m: float) -> tuple[int, IntArray, IntArray, IntArray, FloatArray, IntArray]:
    """The vehicles binned in square cells at least `cell_m` wide, as `planner.neighbours.
    _grid_table` bins them: (nx, order, cell_start, sorted_ids, sorted_pos, rank). `order[s]` is
    the vehicle at sorted place s (cell by cell), `rank` its inverse; `cell_start` is empty when
    the grid has too many cells for a table (`planner.neighbours._block` then bisects)."""
    n = pos.shape[0]
    lo_x, lo_y, hi_x, hi_y = _bounds(pos)
    ex = hi_x - lo_x
    ey = hi_y - lo_y
    cell = max(cell_m, max(ex, ey) / 1.0e6)
    nx = int(ex // cell) + 1
    ny = int(ey // cell) + 1
    ids = np.empty(n, dtype=np.int64)
    for a in range(n):
        ids[a] = np.int64((pos[a, 1] - lo_y) // cell) * nx + np.int64((pos[a, 0] - lo_x) // cell)
    if nx * ny <= 4 * n + 1024:
        order, cell_start = _counting_sort(ids, nx * ny)
    else:
        order = np.argsort(ids, kind="mergesort").astype(np.int64)
        cell_start = np.zeros(0, dtype=np.int64)
    sorted_ids = np.empty(n, dtype=np.int64)
    sorted_pos = np.empty((n, 2))
    rank = np.empty(n, dtype=np.int64)
    for s in range(n):
        sorted_ids[s] = ids[order[s]]
        sorted_pos[s, 0] = pos[order[s], 0]
        sorted_pos[s, 1] = pos[order[s], 1]
        rank[order[s]] = s
    return nx, order, cell_start, sorted_ids, sorted_pos, rank


@njit(cache=True)
def _pairs_within(pos: FloatArray, bound: float) -> IntArray:
    """Every pair (i, j), i < j, of centres strictly closer than `bound`: (p, 2), in no
    particular order (the callers take minima over pairs, which no order changes)."""
    n = pos.shape[0]
    lo_x, lo_y, hi_x, hi_y = _bounds(pos)
    # Cells of the bound at least (the 3 x 3 block then holds every pair), and of about one
    # vehicle each at least, so that a small bound in a wide scene keeps the cell table small.
    nx, order, cell_start, sorted_ids, sorted_pos, _ = _grid(
        pos, max(bound, math.sqrt((hi_x - lo_x) * (hi_y - lo_y) / n))
    )
    bound_sq = bound * bound
    count = 0
    for rep in range(2):  # count, then fill
        pairs = np.empty((count, 2), dtype=np.int64)
        count = 0
        for a in range(n):
            px = sorted_pos[a, 0]
            py = sorted_pos[a, 1]
            for row_offset in range(-1, 2):
                start, stop = _block(sorted_ids, cell_start, nx, a, row_offset)
                # Cell adjacency is symmetric: each pair is met from its lower sorted place.
                for s in range(max(start, a + 1), stop):
                    rx = sorted_pos[s, 0] - px
                    ry = sorted_pos[s, 1] - py
                    if rx * rx + ry * ry < bound_sq:
                        if rep == 1:
                            i = order[a]
                            j = order[s]
                            pairs[count, 0] = min(i, j)
                            pairs[count, 1] = max(i, j)
                        count += 1
    return pairs


@njit(cache=True)
def _pair_factor(rpx: float, rpy: float, dpx: float, dpy: float, contact: float) -> float:
    """`planner.safety._pair_factors` for one pair: rel. position x_j - x_i, rel. displacement
    (v_j - v_i) dt, contact distance r_i + r_j + f."""
    dist_sq = rpx * rpx + rpy * rpy
    disp_sq = dpx * dpx + dpy * dpy
    b = rpx * dpx + rpy * dpy
    contact_sq = contact * contact
    if dist_sq < contact_sq:
        return 0.0 if b < 0.0 else 1.0
    if not (b < 0.0 and disp_sq > 0.0):
        return 1.0
    s_star = min(max(-b / disp_sq, 0.0), 1.0)
    closest_sq = dist_sq + 2.0 * s_star * b + s_star * s_star * disp_sq
    if not closest_sq < contact_sq:
        return 1.0
    gap = math.sqrt(dist_sq) - contact
    target = contact + min(CONTACT_BUFFER_M, 0.5 * gap)
    c = dist_sq - target * target
    disc = max(b * b - disp_sq * c, 0.0)
    first_touch = c / (-b + math.sqrt(disc))
    return min(max(first_touch, 0.0), 1.0)


@njit(cache=True)
def _candidate_pairs(pos: FloatArray, vel: FloatArray, radii: FloatArray, dt: float, floor_m: float) -> IntArray:
    """`planner.safety._candidates`: pairs (i < j) that can touch within the step, (p, 2)."""
    n = pos.shape[0]
    reach = np.empty(n)
    reach_max = 0.0
    for a in range(n):
        reach[a] = radii[a] + math.hypot(vel[a, 0], vel[a, 1]) * dt
        reach_max = max(reach_max, reach[a])
    bound = 2.0 * reach_max + floor_m
    bound += _CANDIDATE_SLACK_REL * (1.0 + bound)
    # Every pair passing the exact test below lies strictly within `bound` (each pair's bound
    # is at most it: float sums and products are monotone), so among `_pairs_within`'s.
    near = _pairs_within(pos, bound)
    pairs = np.empty_like(near)
    count = 0
    for q in range(near.shape[0]):
        a = near[q, 0]
        b = near[q, 1]
        pair_bound = reach[a] + reach[b] + floor_m
        pair_bound += _CANDIDATE_SLACK_REL * (1.0 + pair_bound)
        dx = pos[b, 0] - pos[a, 0]
        dy = pos[b, 1] - pos[a, 1]
        if dx * dx + dy * dy < pair_bound * pair_bound:
            pairs[count, 0] = a
            pairs[count, 1] = b
            count += 1
    return pairs[:count]


@njit(cache=True)
def _factors(
    pairs: IntArray,
    pos: FloatArray,
    vel: FloatArray,
    scale: FloatArray,
    radii: FloatArray,
    dt: float,
    floor_m: float,
    factor: FloatArray,
) -> int:
    """Every candidate pair's factor for the scaled velocities into `factor`; returns how many
    pairs are in conflict (factor < 1)."""
    conflicts = 0
    for q in range(pairs.shape[0]):
        i = pairs[q, 0]
        j = pairs[q, 1]
        factor[q] = _pair_factor(
            pos[j, 0] - pos[i, 0],
            pos[j, 1] - pos[i, 1],
            (scale[j] * vel[j, 0] - scale[i] * vel[i, 0]) * dt,
            (scale[j] * vel[j, 1] - scale[i] * vel[i, 1]) * dt,
            radii[i] + radii[j] + floor_m,
        )
        if factor[q] < 1.0:
            conflicts += 1
    return conflicts


@njit(cache=True)
def _group_caps(
    pos: FloatArray,
    vel: FloatArray,
    radii: FloatArray,
    dt: float,
    floor_m: float,
    group: IntArray,
    scale: FloatArray,
) -> None:
    """`planner.safety._group_caps`: each vehicle's half-gap cap toward the vehicles of other
    groups (other planners' views) into `scale`."""
    n = pos.shape[0]
    for a in range(n):
        scale[a] = 1.0
    if n < 2:
        return
    r_max = 0.0
    v_max = 0.0
    for a in range(n):
        r_max = max(r_max, radii[a])
        v_max = max(v_max, math.hypot(vel[a, 0], vel[a, 1]))
    bound = 2.0 * r_max + floor_m + 4.0 * v_max * dt
    bound += _CANDIDATE_SLACK_REL * (1.0 + bound)
    near = _pairs_within(pos, bound)  # i < j; each vehicle takes a minimum over its pairs
    for q in range(near.shape[0]):
        i = near[q, 0]
        j = near[q, 1]
        if group[i] == group[j]:
            continue
        px = pos[j, 0] - pos[i, 0]
        py = pos[j, 1] - pos[i, 1]
        dist = math.hypot(px, py)
        if not dist > 0.0:
            continue
        ux = px / dist
        uy = py / dist
        gap = dist - (radii[i] + radii[j] + floor_m)
        budget = 0.5 * (gap - min(CONTACT_BUFFER_M, 0.5 * gap)) if gap > 0.0 else 0.0
        closing = 1.0 * (vel[i, 0] * ux + vel[i, 1] * uy) * dt
        if closing > budget:
            scale[i] = min(scale[i], budget / closing)
        closing = -1.0 * (vel[j, 0] * ux + vel[j, 1] * uy) * dt
        if closing > budget:
            scale[j] = min(scale[j], budget / closing)


@njit(cache=True)
def _safety(
    pos: FloatArray,
    vel: FloatArray,
    radii: FloatArray,
    dt: float,
    floor_m: float,
    max_rounds: int,
    group: IntArray,
    use_groups: bool,
    out_vel: FloatArray,
    limited: BoolArray,
    stopped: BoolArray,
) -> bool:
    """`planner.safety.safety_pass(..., pairs="candidates", groups=group if use_groups)`: the
    safe velocities into `out_vel`, the limited and stopped masks; returns whether the fallback
    was needed.

    A negative label marks an uncontrolled vehicle (`safety_pass(..., uncontrolled=)`, each
    with a label of its own, `planner.fast_noncoop._noncooperative_setup`): its velocity is
    never scaled, its pairs take no part in the rounds, and every other vehicle keeps the
    half-gap rule toward it (its label differs from everyone's). (A label rather than a mask
    argument: the cooperative step's callees keep their signatures, `_vehicle_lines`' note.)"""
    n = pos.shape[0]
    pairs = _candidate_pairs(pos, vel, radii, dt, floor_m)
    scale = np.ones(n)
    if use_groups:
        _group_caps(pos, vel, radii, dt, floor_m, group, scale)
        any_free = False
        for a in range(n):
            if group[a] < 0:
                scale[a] = 1.0
                any_free = True
        if any_free:
            kept = 0
            for q in range(pairs.shape[0]):
                if group[pairs[q, 0]] >= 0 and group[pairs[q, 1]] >= 0:
                    pairs[kept, 0] = pairs[q, 0]
                    pairs[kept, 1] = pairs[q, 1]
                    kept += 1
            pairs = pairs[:kept]
    p = pairs.shape[0]
    factor = np.empty(p)
    per_vehicle = np.empty(n)
    fallback = False
    rounds = 0
    conflicts = _factors(pairs, pos, vel, scale, radii, dt, floor_m, factor)
    while conflicts > 0:
        rounds += 1
        if rounds <= max_rounds:
            per_vehicle[:] = 1.0
            for q in range(p):
                if factor[q] < 1.0:
                    i = pairs[q, 0]
                    j = pairs[q, 1]
                    per_vehicle[i] = min(per_vehicle[i], factor[q])
                    per_vehicle[j] = min(per_vehicle[j], factor[q])
            for a in range(n):
                scale[a] = scale[a] * per_vehicle[a]
        else:
            fallback = True
            for q in range(p):
                if factor[q] < 1.0:
                    scale[pairs[q, 0]] = 0.0
                    scale[pairs[q, 1]] = 0.0
        conflicts = _factors(pairs, pos, vel, scale, radii, dt, floor_m, factor)
        if rounds > max_rounds + n + 1:
            break
    for a in range(n):
        out_vel[a, 0] = scale[a] * vel[a, 0]
        out_vel[a, 1] = scale[a] * vel[a, 1]
        moving = math.sqrt(vel[a, 0] * vel[a, 0] + vel[a, 1] * vel[a, 1]) > 0.0
        limited[a] = scale[a] < 1.0 and moving
        stopped[a] = scale[a] == 0.0 and moving
    return fallback
