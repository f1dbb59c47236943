"""The per-step fast path: a whole `plan_step` of a scene in one compiled call, validated once per run.

`plan_step` validates its inputs, builds per-swarm arrays, tessellates, builds the neighbour
table, solves the LPs, resolves deadlocks and runs the safety pass, each stage a separate numpy
or numba call; at the sizes people fly (2 x 4, 3 x 10) that fixed per-call overhead is nearly
all of a step (1.2-1.5 ms for the paper's 2 x 4 scene). `StepPlanner` takes the swarms, the
area, the density and the parameters once, checks them once, precomputes every per-vehicle
constant (radii, speeds, gains of each view, shares) and keeps its output buffers; `step(pos,
vel)` then runs one compiled kernel (`_step_kernel`) for the stages below and writes into those
buffers. No validation beyond what the inputs need (shape, and finiteness checked inside the
kernel), no per-step Python allocation.

What the kernel computes, stage by stage, each following the reference it names (the results
equal `plan_step`'s, fast or reference path, to 1e-9; `tests/planner/test_fast_step.py`):

1. each swarm's bounded Voronoi cells (`planner.reference.tessellate_reference`'s definition:
   the area clipped by the bisectors of the other generators, Sutherland-Hodgman, nearest
   generators first, stopping when the next bisector lies beyond the cell's farthest vertex,
   which cannot cut it), their uniform-density moments about the generator
   (`planner.density.polygon_moments_batch`), centroids with `planner.voronoi._assemble`'s
   empty- and negligible-cell rules, and each swarm's coverage cost (`coverage_cost`);
2. Lloyd's law for the swarms' own gains and for each view of the gains (`lloyd_velocity`,
   `planner.params._view_gains`);
3. every vehicle's ORCA lines and LP (`planner.fast_orca._orca_batch`'s loop, the same
   compiled helpers) over its neighbours within the `planner.neighbours.neighbour_limits`
   distance, nearest first as `neighbour_table` orders them, found on a cell grid built once
   per step; the lines that permit the whole max-speed disc (most of them: in the bench's
   dense scene ~13 of ~75) are left out of the LP, which they cannot change
   (`_vehicle_lines`), and the LP keeps the tolerance of the full set;
4. the deadlock resolution (`planner.deadlock`: blocked, head-on pairs among the pairs close
   enough to be head-on, sidestep LPs, holds);
5. the safety pass over candidate pairs (`planner.safety.safety_pass`, `_pair_factors`),
   with the half-gap caps between vehicles of different views (`planner_groups`) first; the
   pairs come from a cell grid in no particular order (every rule is a minimum over pairs).

Supported: a `UniformDensity` and no free space, any number of swarms, views and modes. A step
the kernel does not take (coincident generators, whose shared cells `planner.voronoi` defines
its own way) runs through `plan_step` instead, into the same buffers, and says so
(`FastStep.compiled`). Other densities and free spaces: use `plan_step` (`StepPlanner.supports`).

Single-threaded on purpose, as `planner.fast_orca`. The kernel calls the compiled helpers of
`planner.fast_cells` (stage 1), `planner.fast_safety` (the cell grids, stage 5),
`planner.fast_orca` and `planner.neighbours`; numba's disk cache (`cache=True`) is keyed on
this file's own source only, so after an edit to those helpers touch this file (or clear its
`__pycache__`), or the kernel keeps the old helpers' machine code.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from planner.algorithm import plan_step
from planner.area import ConvexArea
from planner.density import Density, UniformDensity
from planner.errors import PlannerInputError
from planner.fast_cells import _cells
from planner.fast_orca import _EMPTY_SHRUNK_AREA, _OK, _boundary_lines, _orca_line, _solve_velocity_tol
from planner.fast_safety import _grid, _safety
from planner.linear_program import _REL_TOL
from planner.neighbours import DEFAULT_DIST_MARGIN_M, _row_block
from planner.orca import DEFAULT_RETURN_SPEED_FRACTION
from planner.params import (
    OWN_SWARM_RESPONSIBILITY, AvoidanceParams, StepResult, SwarmParams, clearance_floor_m, lloyd_deadband_m,
    planner_groups,
)
from planner.params import _contact_radii, _orca_radii, _resolves_deadlocks, _runs_pass, _view_gains
from planner.safety import DEFAULT_MAX_ROUNDS
from planner.scene import _plan_indices
from planner.voronoi import DEFAULT_COINCIDENT_TOL_M, Tessellation, coverage_cost

if TYPE_CHECKING:
    from planner._types import BoolArray, FloatArray, IntArray

__all__ = ["FastStep", "StepPlanner"]

# Kernel status codes beyond planner.fast_orca's (and planner.fast_cells').
_NOT_FINITE = 3

# Indices into the kernel's scalar parameter array.
(_F_TAU, _F_DT, _F_FOREIGN, _F_FLOOR, _F_DENSITY, _F_TOL, _F_MIN_SHARE, _F_MARGIN,
 _F_RETURN, _F_MIN_SPEED, _F_MAX_PROGRESS, _F_COS_HEAD, _F_TURN_COS, _F_TURN_SIN,
 _F_HOLD, _F_PUSHED, _F_EDGE_H, _N_F) = range(18)
# Indices into the kernel's integer parameter array.
(_I_ENABLED, _I_PREFERRED, _I_RUNS_PASS, _I_DEADLOCK, _I_MAX_ROUNDS, _I_GROUPS, _N_I) = range(7)
# Columns of the flag output.
_INFEASIBLE, _LIMITED, _STOPPED, _SIDESTEP, _HELD, _N_FLAGS = range(6)


# --------------------------------------------------------------------------- 1. cells: planner.fast_cells


# --------------------------------------------------------------------------- 2. Lloyd's law


@njit(cache=True)
def _lloyd(
    pos: FloatArray, centroids: FloatArray, gain: FloatArray, max_speed: FloatArray, deadband: FloatArray,
    out: FloatArray,
) -> None:
    """`planner.algorithm.lloyd_velocity` per vehicle: `c (CM - x)`, limited to the max speed,
    0 within `deadband` of the centroid."""
    for a in range(pos.shape[0]):
        dx = centroids[a, 0] - pos[a, 0]
        dy = centroids[a, 1] - pos[a, 1]
        ux = gain[a] * dx
        uy = gain[a] * dy
        speed = math.sqrt(ux * ux + uy * uy)
        if speed > max_speed[a]:
            f = max_speed[a] / speed
            ux = ux * f
            uy = uy * f
        if dx * dx + dy * dy < deadband[a] * deadband[a]:
            ux = 0.0
            uy = 0.0
        out[a, 0] = ux
        out[a, 1] = uy


# --------------------------------------------------------------------------- 3. neighbours, LPs


_LP_CELLS_PER_DIST = 3
"""The LP grid's cells are a third of the neighbour distance wide: the 7 x 7 cells around a
vehicle cover 5.4 dist^2 of candidates where 3 x 3 cells of the distance cover 9 (the disc
itself is 3.14); measured 8 % off a 10 x 1,000 dense step (a quarter: no better)."""


@njit(cache=True)
def _vehicle_lines(
    a: int, pos: FloatArray, vel_ref: FloatArray, radius: FloatArray, max_speed: FloatArray, swarm_of: IntArray,
    nx: int, order: IntArray, cell_start: IntArray, sorted_ids: IntArray, sorted_pos: FloatArray, rank: IntArray,
    sorted_vel: FloatArray, sorted_radius: FloatArray, sorted_swarm: IntArray, dist_sq: float, limits: FloatArray,
    foreign: float, inv_tau: float, inv_dt: float, dt: float, normals: FloatArray, offsets: FloatArray,
    fraction: float, lines: FloatArray, cand_key: FloatArray, cand_j: IntArray, area_lines: FloatArray,
) -> tuple[int, int, float]:
    """Vehicle a's LP lines into `lines[:m]`: the area edges, then the ORCA lines of the others
    strictly within the neighbour distance (`sqrt(dist_sq)`), nearest first, ties by index (the
    order of `planner.neighbours.neighbour_table`'s rows), leaving out each line that permits
    the whole max-speed disc with room to spare. `limits`: (max |v_ref| over the vehicles,
    largest radius, neighbour distance, smallest share, largest share). `cand_key`, `cand_j`:
    (n,) scratch. Returns (status, m, tol): tol is `planner.fast_orca._tolerance`
    over every line, those left out included, so the LP runs with the tolerance it had.

    A line left out changes nothing (`planner.neighbours`' module docstring): linearProgram2
    never finds it violated (every result lies within the disc, up to `tol` where a chord is
    tangent), so linearProgram1 is never run on it, and the bound it puts on another line lies
    beyond that line's chord, so min/max leave the chord as it was: linearProgram2 runs the
    same operations on the same numbers. In linearProgram3 its bisector with a violated line
    does not bind at the minimax point (whose worst violation is positive, its own negative),
    so the fallback velocity equals the full set's up to rounding. It never is the largest
    violation either. Most lines at the neighbour distance are such lines: in the bench's
    dense scene 13 of the ~75 within it are kept."""
    n_edges = normals.shape[0]
    ax = pos[a, 0]
    ay = pos[a, 1]
    vx = vel_ref[a, 0]
    vy = vel_ref[a, 1]
    speed = max_speed[a]
    if n_edges > 0:
        if not _boundary_lines(ax, ay, normals, offsets, 0.0, dt, speed, fraction, lines, area_lines):
            return _EMPTY_SHRUNK_AREA, 0, 0.0
    scale = max(1.0, speed)  # planner.fast_orca._tolerance's scale, over every line
    for i in range(n_edges):
        scale = max(scale, abs(lines[i, 0]), abs(lines[i, 1]))
    here = rank[a]
    hx = sorted_pos[here, 0]
    hy = sorted_pos[here, 1]
    own_swarm = swarm_of[a]
    own_radius = radius[a]
    # Beyond `far` no line can cut the disc (planner.neighbours' docstring bound, with this
    # vehicle's own reference speed w_a: s |u| >= s ((d - R) / tau - |v_a - v_b|) >= `need`,
    # with `need` the margin the second pass below asks for), so such lines need not be
    # computed, provided none of them could have raised the tolerance's scale: true when the
    # area edges alone set it (edges far away: b / dt is large), as no ORCA line's point then
    # reaches it: |p| <= |v_a| + s |u|, |u| <= |v_a - v_b| + max((R + d) / tau, 2 R / dt)
    # (legs: |u| <= |v_a - v_b|; the cut-off disc: |u| <= |w| + R / t; overlap: d <= R, t = dt).
    # Otherwise every line within the distance is computed. Either way the result is the same.
    w_a = math.hypot(vx, vy)
    w_max = limits[0]
    r_pair = own_radius + limits[1]
    point_max = w_a + limits[4] * (w_a + w_max + max((r_pair + limits[2]) * inv_tau, 2.0 * r_pair * inv_dt))
    need = speed + w_a + 2.0 * _REL_TOL * scale + 1e-9 * (1.0 + speed + point_max)
    far = r_pair + (need / limits[3] + w_a + w_max) / inv_tau
    far_sq = min(far * far, dist_sq) if scale > point_max * (1.0 + 1e-9) else dist_sq
    # One pass: every line raises the scale; a line that may bind under the scale so far goes
    # into the sorted rows (cand_key / cand_j hold their keys). The scale only grows, so the
    # rows hold every line that binds under the final tolerance, and maybe a few more, which
    # the second pass drops.
    m = n_edges
    for row_offset in range(-_LP_CELLS_PER_DIST, _LP_CELLS_PER_DIST + 1):
        start, stop = _row_block(sorted_ids, cell_start, nx, here, row_offset, _LP_CELLS_PER_DIST)
        for s in range(start, stop):
            rx = sorted_pos[s, 0] - hx
            ry = sorted_pos[s, 1] - hy
            d_sq = rx * rx + ry * ry
            if d_sq >= far_sq or s == here:
                continue
            # The sorted copies hold the same numbers: rp = p_b - p_a as before, bit for bit.
            share = OWN_SWARM_RESPONSIBILITY if own_swarm == sorted_swarm[s] else foreign
            px, py, dx, dy = _orca_line(
                sorted_pos[s, 0] - ax, sorted_pos[s, 1] - ay, vx - sorted_vel[s, 0], vy - sorted_vel[s, 1],
                own_radius + sorted_radius[s], share, vx, vy, inv_tau, inv_dt,
            )
            scale = max(scale, abs(px), abs(py))
            # Permitted: det(d, v - p) >= 0, so the whole disc |v| <= V (+ tol, where a chord
            # is tangent) is when det(d, p) <= -(V + tol); one more tol keeps rounding clear.
            if dx * py - dy * px < -(speed + 2.0 * _REL_TOL * scale):
                continue
            b = order[s]
            slot = m
            while slot > n_edges and (
                cand_key[slot - n_edges - 1] > d_sq
                or (cand_key[slot - n_edges - 1] == d_sq and cand_j[slot - n_edges - 1] > b)
            ):
                for col in range(4):
                    lines[slot, col] = lines[slot - 1, col]
                cand_key[slot - n_edges] = cand_key[slot - n_edges - 1]
                cand_j[slot - n_edges] = cand_j[slot - n_edges - 1]
                slot -= 1
            lines[slot, 0] = px
            lines[slot, 1] = py
            lines[slot, 2] = dx
            lines[slot, 3] = dy
            cand_key[slot - n_edges] = d_sq
            cand_j[slot - n_edges] = b
            m += 1
    tol = _REL_TOL * scale
    vacuous = -(speed + 2.0 * tol)
    kept = n_edges
    for q in range(n_edges, m):
        if lines[q, 2] * lines[q, 1] - lines[q, 3] * lines[q, 0] < vacuous:
            continue
        if kept != q:
            for col in range(4):
                lines[kept, col] = lines[q, col]
        kept += 1
    return _OK, kept, tol


# --------------------------------------------------------------------------- 5. safety pass: planner.fast_safety


# --------------------------------------------------------------------------- the step


@njit(cache=True)
def _max_speed(vel: FloatArray) -> float:
    """Largest `|v|` of `vel (n, 2)`, as `np.linalg.norm(vel, axis=1).max()` computes it."""
    top = 0.0
    for a in range(vel.shape[0]):
        top = max(top, math.sqrt(vel[a, 0] * vel[a, 0] + vel[a, 1] * vel[a, 1]))
    return top


@njit(cache=True)
def _step_kernel(
    pos: FloatArray, vel: FloatArray, swarm_start: IntArray, swarm_of: IntArray, area_vertices: FloatArray,
    normals: FloatArray, offsets: FloatArray, radius: FloatArray, contact: FloatArray, max_speed: FloatArray,
    deadband: FloatArray, own_gain: FloatArray, view_gain: FloatArray, view_target: BoolArray, view_write: BoolArray,
    group: IntArray, fp: FloatArray, ip: IntArray, out_vel: FloatArray, out_lp: FloatArray, out_pref: FloatArray,
    out_centroid: FloatArray, out_mass: FloatArray, out_violation: FloatArray, out_flags: BoolArray,
    out_cost: FloatArray, out_max_speed: FloatArray, cell_buf: FloatArray, cell_count: IntArray,
    scratch_poly: FloatArray, scratch_n: FloatArray, scratch_done: BoolArray, scratch_area: FloatArray,
) -> tuple[int, bool]:
    """One planner step (module docstring) into the output buffers. Returns (status, fallback)."""
    n = pos.shape[0]
    for a in range(n):
        if not (math.isfinite(pos[a, 0]) and math.isfinite(pos[a, 1])
                and math.isfinite(vel[a, 0]) and math.isfinite(vel[a, 1])):
            return _NOT_FINITE, False
    out_cost[:] = 0.0
    status = _cells(pos, swarm_start, area_vertices, fp[_F_DENSITY], fp[_F_TOL], out_mass,
                    out_centroid, out_cost, cell_buf, cell_count, scratch_poly[0],
                    scratch_poly[1], scratch_n, scratch_done, scratch_area)
    if status != _OK:
        return status, False
    _lloyd(pos, out_centroid, own_gain, max_speed, deadband, out_pref)
    out_flags[:, :] = False
    if ip[_I_ENABLED] == 0:
        for a in range(n):
            out_vel[a, 0] = out_pref[a, 0]
            out_vel[a, 1] = out_pref[a, 1]
            out_lp[a, 0] = out_pref[a, 0]
            out_lp[a, 1] = out_pref[a, 1]
            out_violation[a] = 0.0
        out_max_speed[0] = _max_speed(out_vel)
        return _OK, False

    tau = fp[_F_TAU]
    dt = fp[_F_DT]
    preferred = ip[_I_PREFERRED] == 1
    # planner.neighbours.neighbour_limits: the distance beyond which no line cuts the disc.
    r_max = 0.0
    v_max = 0.0
    for a in range(n):
        r_max = max(r_max, radius[a])
        v_max = max(v_max, max_speed[a])
    w_max = v_max
    if not preferred:
        w_max = 0.0
        for a in range(n):
            w_max = max(w_max, math.hypot(vel[a, 0], vel[a, 1]))
    dist = 2.0 * r_max + tau * ((v_max + w_max) / fp[_F_MIN_SHARE] + 2.0 * w_max) + fp[_F_MARGIN]
    # The vehicles on a grid of a third of the neighbour distance, for every view's LPs and
    # the deadlock resolution's head-on pairs.
    nx, order, cell_start, sorted_ids, sorted_pos, rank = _grid(pos, dist / _LP_CELLS_PER_DIST)
    dist_sq = dist * dist
    # Per-vehicle values in the grid's order, so that a vehicle's neighbours are read from
    # contiguous memory; the vehicles' LPs run in that order too (neighbouring vehicles share
    # their candidates, which stay in cache). Each LP is independent of the others.
    sorted_vel = np.empty((n, 2))
    sorted_radius = np.empty(n)
    sorted_swarm = np.empty(n, dtype=np.int64)
    limits = np.array([0.0, r_max, dist, fp[_F_MIN_SHARE], max(OWN_SWARM_RESPONSIBILITY, fp[_F_FOREIGN])])
    for q in range(n):
        sorted_radius[q] = radius[order[q]]
        sorted_swarm[q] = swarm_of[order[q]]
    n_edges = normals.shape[0]
    size = n + n_edges
    lines = np.empty((size, 4))
    projected = np.empty((size, 4))
    area_lines = np.empty((max(n_edges, 1), 4))
    cand_key = np.empty(n)
    cand_j = np.empty(n, dtype=np.int64)
    pref = np.empty((n, 2))
    lp_v = np.empty((n, 2))
    objective = np.empty((n, 2))
    infeasible = np.zeros(n, dtype=np.bool_)
    violation = np.zeros(n)
    blocked = np.zeros(n, dtype=np.bool_)
    side = np.zeros(n, dtype=np.bool_)
    hold = np.zeros(n, dtype=np.bool_)
    final_v = np.empty((n, 2))
    limited = np.zeros(n, dtype=np.bool_)
    stopped = np.zeros(n, dtype=np.bool_)
    inv_tau = 1.0 / tau
    inv_dt = 1.0 / dt
    edge_h = fp[_F_EDGE_H]  # the area edges' horizon (AvoidanceParams.edge_horizon_s)
    foreign = fp[_F_FOREIGN]
    fraction = fp[_F_RETURN]
    any_fallback = False
    for view in range(view_gain.shape[0]):
        _lloyd(pos, out_centroid, view_gain[view], max_speed, deadband, pref)
        vel_ref = pref if preferred else vel
        ref_max = 0.0
        for q in range(n):
            sorted_vel[q, 0] = vel_ref[order[q], 0]
            sorted_vel[q, 1] = vel_ref[order[q], 1]
            ref_max = max(ref_max, math.hypot(sorted_vel[q, 0], sorted_vel[q, 1]))
        limits[0] = ref_max
        for q in range(n):
            a = order[q]
            lp_v[a, 0] = 0.0
            lp_v[a, 1] = 0.0
            infeasible[a] = False
            violation[a] = 0.0
            side[a] = False
            hold[a] = False
            if view_target[view, a]:
                st, m, tol = _vehicle_lines(
                    a, pos, vel_ref, radius, max_speed, swarm_of, nx, order, cell_start, sorted_ids,
                    sorted_pos, rank, sorted_vel, sorted_radius, sorted_swarm, dist_sq, limits, foreign,
                    inv_tau, inv_dt, edge_h, normals, offsets, fraction, lines, cand_key, cand_j,
                    area_lines,
                )
                if st != _OK:
                    return st, False
                rx, ry, ok, worst = _solve_velocity_tol(
                    lines, m, n_edges, pref[a, 0], pref[a, 1], max_speed[a], projected, tol
                )
                lp_v[a, 0] = rx
                lp_v[a, 1] = ry
                infeasible[a] = not ok
                violation[a] = worst
        if ip[_I_DEADLOCK] == 1:
            # planner.deadlock.blocked_vehicles, then head_on_pairs among the neighbour rows
            # (a head-on pair is closer than 2 r_max + 2 v_max tau, inside the distance).
            any_blocked = False
            min_speed_sq = fp[_F_MIN_SPEED] * fp[_F_MIN_SPEED]
            for a in range(n):
                speed_sq = pref[a, 0] * pref[a, 0] + pref[a, 1] * pref[a, 1]
                progress = lp_v[a, 0] * pref[a, 0] + lp_v[a, 1] * pref[a, 1]
                blocked[a] = (view_target[view, a] and speed_sq >= min_speed_sq
                              and progress < fp[_F_MAX_PROGRESS] * speed_sq)
                any_blocked = any_blocked or blocked[a]
            if any_blocked:
                # A head-on pair is close: d <= r_i + r_j + (|u_i| + |u_j|) tau, at most
                # 2 r_max + 2 v_max tau (|u| <= the max speed; the relative margin keeps
                # rounding inside), within the LP grid's block (the neighbour distance is
                # larger). Only a pair with a blocked vehicle can sidestep one (`side` is
                # masked by `blocked` below), so only the blocked vehicles' blocks are read;
                # each pair is evaluated lower index first, as planner.deadlock does.
                head_on = (2.0 * r_max + 2.0 * v_max * tau) * (1.0 + 1e-9) + 1e-9
                head_on_sq = head_on * head_on
                cos_min = fp[_F_COS_HEAD]
                for first in range(n):
                    if not blocked[first]:
                        continue
                    here = rank[first]
                    hx = sorted_pos[here, 0]
                    hy = sorted_pos[here, 1]
                    for row_offset in range(-_LP_CELLS_PER_DIST, _LP_CELLS_PER_DIST + 1):
                        start, stop = _row_block(sorted_ids, cell_start, nx, here, row_offset,
                                                 _LP_CELLS_PER_DIST)
                        for t in range(start, stop):
                            ox = sorted_pos[t, 0] - hx
                            oy = sorted_pos[t, 1] - hy
                            if t == here or ox * ox + oy * oy >= head_on_sq:
                                continue
                            i = min(first, order[t])
                            j = max(first, order[t])
                            si = math.hypot(pref[i, 0], pref[i, 1])
                            sj = math.hypot(pref[j, 0], pref[j, 1])
                            dx = pos[j, 0] - pos[i, 0]
                            dy = pos[j, 1] - pos[i, 1]
                            d = math.hypot(dx, dy)
                            close = d <= radius[i] + radius[j] + (si + sj) * tau
                            faces_i = pref[i, 0] * dx + pref[i, 1] * dy > cos_min * si * d
                            faces_j = -(pref[j, 0] * dx + pref[j, 1] * dy) > cos_min * sj * d
                            gix = out_centroid[i, 0] - pos[i, 0]
                            giy = out_centroid[i, 1] - pos[i, 1]
                            gjx = out_centroid[j, 0] - pos[j, 0]
                            gjy = out_centroid[j, 1] - pos[j, 1]
                            beyond_i = gix * dx + giy * dy > d * d
                            beyond_j = -(gjx * dx + gjy * dy) > d * d
                            if close and faces_i and faces_j and beyond_i and beyond_j and d > 0.0:
                                side[i] = True
                                side[j] = True
                turn_c = fp[_F_TURN_COS]
                turn_s = fp[_F_TURN_SIN]
                for a in range(n):
                    side[a] = side[a] and blocked[a]
                    if side[a]:
                        ux = pref[a, 0]
                        uy = pref[a, 1]
                        objective[a, 0] = turn_c * ux + turn_s * uy
                        objective[a, 1] = -turn_s * ux + turn_c * uy
                        st, m, tol = _vehicle_lines(
                            a, pos, vel_ref, radius, max_speed, swarm_of, nx, order, cell_start,
                            sorted_ids, sorted_pos, rank, sorted_vel, sorted_radius, sorted_swarm,
                            dist_sq, limits, foreign, inv_tau, inv_dt, edge_h, normals, offsets, fraction,
                            lines, cand_key, cand_j, area_lines,
                        )
                        if st != _OK:
                            return st, False
                        rx, ry, ok, worst = _solve_velocity_tol(
                            lines, m, n_edges, objective[a, 0], objective[a, 1], max_speed[a],
                            projected, tol,
                        )
                        lp_v[a, 0] = rx
                        lp_v[a, 1] = ry
                        infeasible[a] = not ok
                        violation[a] = worst
                # planner.deadlock.holding_vehicles.
                tau_sq = tau * tau
                hold_sq = fp[_F_HOLD] * fp[_F_HOLD]
                pushed_sq = fp[_F_PUSHED] * fp[_F_PUSHED]
                for a in range(n):
                    d_sq = (lp_v[a, 0] * lp_v[a, 0] + lp_v[a, 1] * lp_v[a, 1]) * tau_sq
                    backward = lp_v[a, 0] * pref[a, 0] + lp_v[a, 1] * pref[a, 1] < 0.0
                    hold[a] = blocked[a] and (d_sq < hold_sq or (backward and d_sq < pushed_sq))
                    if hold[a]:
                        lp_v[a, 0] = 0.0
                        lp_v[a, 1] = 0.0
        if ip[_I_RUNS_PASS] == 1:
            fallback = _safety(pos, lp_v, contact, dt, fp[_F_FLOOR], ip[_I_MAX_ROUNDS],
                               group, ip[_I_GROUPS] == 1, final_v, limited, stopped)
            any_fallback = any_fallback or fallback
        else:
            for a in range(n):
                final_v[a, 0] = lp_v[a, 0]
                final_v[a, 1] = lp_v[a, 1]
        for a in range(n):
            if view_write[view, a]:
                out_vel[a, 0] = final_v[a, 0]
                out_vel[a, 1] = final_v[a, 1]
                out_lp[a, 0] = lp_v[a, 0]
                out_lp[a, 1] = lp_v[a, 1]
                out_violation[a] = violation[a]
                out_flags[a, _INFEASIBLE] = infeasible[a]
                out_flags[a, _LIMITED] = limited[a]
                out_flags[a, _STOPPED] = stopped[a]
                out_flags[a, _SIDESTEP] = side[a]
                out_flags[a, _HELD] = hold[a]
    out_max_speed[0] = _max_speed(out_vel)
    return _OK, any_fallback


# --------------------------------------------------------------------------- the Python side


@dataclass(frozen=True, eq=False)
class FastStep:
    """One step's results, flat over the vehicles (swarm by swarm, `StepPlanner.swarm_of`).

    The arrays are the planner's buffers: the next `StepPlanner.step` overwrites them (copy what
    must outlive it). Rows of swarms the step did not compute (`StepPlanner.computed`) are 0.
    """

    velocities_enu_m_s: NDArray[np.float64]
    """`(n, 2)` new velocities, ENU m/s (`StepResult.velocities_enu_m_s`, concatenated)."""
    lp_velocities_enu_m_s: NDArray[np.float64]
    """`(n, 2)` the LP's, after the deadlock resolution, before the safety pass."""
    preferred_enu_m_s: NDArray[np.float64]
    """`(n, 2)` Lloyd velocities with each swarm's own gain."""
    centroids_enu_m: NDArray[np.float64]
    """`(n, 2)` centroids of the own swarm's cells."""
    masses: NDArray[np.float64]
    """`(n,)` cell masses."""
    max_violation_m_s: NDArray[np.float64]
    """`(n,)` the LP's largest half-plane violation, m/s."""
    flags: NDArray[np.bool_]
    """`(n, 5)`: infeasible, safety limited, safety stopped, sidestepped, held (the properties)."""
    costs: NDArray[np.float64]
    """`(n_swarms,)` each swarm's coverage cost of the step's positions (`coverage_cost`)."""
    max_speed: NDArray[np.float64]
    """`(1,)`: the largest new speed `|v|`, m/s (rows not computed are 0)."""
    status: NDArray[np.int64]
    """`(2,)`: [1 if the compiled kernel computed the step (0: `plan_step` did), safety fallback]."""

    @property
    def infeasible(self) -> NDArray[np.bool_]:
        return self.flags[:, _INFEASIBLE]

    @property
    def safety_limited(self) -> NDArray[np.bool_]:
        return self.flags[:, _LIMITED]

    @property
    def safety_stopped(self) -> NDArray[np.bool_]:
        return self.flags[:, _STOPPED]

    @property
    def sidestepped(self) -> NDArray[np.bool_]:
        return self.flags[:, _SIDESTEP]

    @property
    def held(self) -> NDArray[np.bool_]:
        return self.flags[:, _HELD]

    @property
    def compiled(self) -> bool:
        """The compiled kernel computed this step (False: it went through `plan_step`)."""
        return bool(self.status[0])

    @property
    def safety_fallback(self) -> bool:
        return bool(self.status[1])


class StepPlanner:
    """`plan_step` for one scene's swarms, validated once, one compiled call per step.

    `swarms`, `area`, `density`, `params`, `plan_for`: as `plan_step`'s. `vehicle_counts`: each
    swarm's number of vehicles, fixed for the planner's life. `StepPlanner.supports(density,
    free_space)` says whether the compiled kernel takes the scene (a uniform density, no free
    space); the constructor refuses what it does not.
    """

    def __init__(
        self,
        swarms: Sequence[SwarmParams],
        area: ConvexArea,
        *,
        density: Density,
        params: AvoidanceParams,
        vehicle_counts: Sequence[int],
        plan_for: Sequence[int | str] | None = None,
    ) -> None:
        if not self.supports(density):
            raise PlannerInputError(
                f"StepPlanner: the compiled step takes a UniformDensity, got {type(density).__name__}"
            )
        if not isinstance(area, ConvexArea):
            raise PlannerInputError(f"area must be a planner.area.ConvexArea, got {type(area).__name__}")
        if len(swarms) == 0 or len(vehicle_counts) != len(swarms):
            raise PlannerInputError(
                f"need one vehicle count per swarm: {len(vehicle_counts)} counts, {len(swarms)} swarms"
            )
        counts = [int(c) for c in vehicle_counts]
        if min(counts) < 1:
            raise PlannerInputError(f"vehicle_counts: every swarm needs a vehicle, got {counts}")
        self.swarms = tuple(swarms)
        self.area = area
        self.density = density
        self.params = params
        self.plan_for = None if plan_for is None else tuple(plan_for)
        self.vehicle_counts = tuple(counts)
        n_swarms = len(swarms)
        n = sum(counts)
        self.n_vehicles = n
        self.swarm_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.swarm_of = np.repeat(np.arange(n_swarms), counts).astype(np.int64)
        planners = _plan_indices(plan_for, swarms)
        self.planned = tuple(s in planners for s in range(n_swarms))

        # Views of the gains, in plan_step's order; which rows each view computes and writes.
        views: dict[tuple[float, ...], list[int]] = {}
        for s in planners:
            views.setdefault(_view_gains(s, swarms, params), []).append(s)
        view_gain = np.array([[g[s] for s in self.swarm_of] for g in views], dtype=float).reshape(-1, n)
        member = np.array(
            [[s in m for s in self.swarm_of] for m in views.values()], dtype=bool
        ).reshape(-1, n)
        runs_pass = params.enabled and _runs_pass(params)
        target = np.ones_like(member) if runs_pass else member.copy()
        write = np.zeros_like(member)
        source: list[int | None] = [None] * n_swarms
        for v, members in enumerate(views.values()):
            shown = range(n_swarms) if runs_pass else members
            for s in shown:
                if source[s] is not None and s not in members:
                    continue
                source[s] = v
        for s, view in enumerate(source):
            if view is not None:
                write[view, self.swarm_of == s] = True
        if not params.enabled:
            source = [s if s in planners else None for s in range(n_swarms)]
        self.computed = tuple(v is not None for v in source)

        radii = _orca_radii(swarms, params)
        rule = params.deadlock_rule
        fp = np.zeros(_N_F)
        fp[_F_TAU] = params.tau_s
        fp[_F_DT] = params.dt_s
        fp[_F_EDGE_H] = params.edge_horizon_s
        fp[_F_FOREIGN] = params.foreign_responsibility
        fp[_F_FLOOR] = clearance_floor_m(swarms, params)
        fp[_F_DENSITY] = float(cast(UniformDensity, density).value_per_m2)  # supports() checked the type
        fp[_F_TOL] = DEFAULT_COINCIDENT_TOL_M
        fp[_F_MIN_SHARE] = min(OWN_SWARM_RESPONSIBILITY, params.foreign_responsibility)
        fp[_F_MARGIN] = DEFAULT_DIST_MARGIN_M
        fp[_F_RETURN] = DEFAULT_RETURN_SPEED_FRACTION
        fp[_F_MIN_SPEED] = rule.min_speed_m_s
        fp[_F_MAX_PROGRESS] = rule.max_progress
        fp[_F_COS_HEAD] = np.cos(rule.head_on_angle_rad)
        fp[_F_TURN_COS] = np.cos(rule.angle_rad)
        fp[_F_TURN_SIN] = np.sin(rule.angle_rad)
        fp[_F_HOLD] = rule.hold_distance_m
        fp[_F_PUSHED] = rule.pushed_back_distance_m
        ip = np.zeros(_N_I, dtype=np.int64)
        ip[_I_ENABLED] = int(params.enabled)
        ip[_I_PREFERRED] = int(params.reference == "preferred")
        ip[_I_RUNS_PASS] = int(runs_pass)
        ip[_I_DEADLOCK] = int(params.enabled and _resolves_deadlocks(params))
        ip[_I_MAX_ROUNDS] = DEFAULT_MAX_ROUNDS
        view_of = planner_groups(swarms, params)
        ip[_I_GROUPS] = int(view_of is not None)
        group = (np.zeros(n, dtype=np.int64) if view_of is None
                 else np.ascontiguousarray(view_of[self.swarm_of], dtype=np.int64))
        if params.boundary:
            norms = np.hypot(area.edge_normals[:, 0], area.edge_normals[:, 1])
            normals = np.ascontiguousarray(area.edge_normals / norms[:, None])  # as fast_orca
            offsets = np.array(area.edge_offsets, dtype=float)
        else:
            normals, offsets = np.zeros((0, 2)), np.zeros(0)
        k = len(area.vertices_enu_m)
        # A convex k-gon clipped by half-planes keeps at most k + (cuts) vertices; a Voronoi
        # cell has a handful of edges, so k + 64 is room to spare (`_clip` refuses to overflow:
        # such a step goes through plan_step).
        max_vertices = k + min(2 * max(counts), 64) + 2
        self._consts = (
            self.swarm_start, self.swarm_of, np.array(area.vertices_enu_m, dtype=float), normals,
            offsets, np.ascontiguousarray(radii[self.swarm_of]),
            np.ascontiguousarray(_contact_radii(swarms)[self.swarm_of]),
            np.array([swarms[int(s)].max_speed_m_s for s in self.swarm_of], dtype=float),
            np.array([lloyd_deadband_m(params, swarms[int(s)]) for s in self.swarm_of], dtype=float),
            np.array([swarms[int(s)].gain for s in self.swarm_of], dtype=float),
            np.ascontiguousarray(view_gain), np.ascontiguousarray(target),
            np.ascontiguousarray(write), group, fp, ip,
        )
        self._cell_buf = np.zeros((n, max_vertices, 2))
        self._cell_count = np.zeros(n, dtype=np.int64)
        self._scratch_poly = np.zeros((2, max_vertices, 2))
        self._scratch_n = np.zeros(n)
        self._scratch_done = np.zeros(n, dtype=bool)
        self._scratch_area = np.zeros(n)
        self.result = FastStep(
            velocities_enu_m_s=np.zeros((n, 2)), lp_velocities_enu_m_s=np.zeros((n, 2)),
            preferred_enu_m_s=np.zeros((n, 2)), centroids_enu_m=np.zeros((n, 2)),
            masses=np.zeros(n), max_violation_m_s=np.zeros(n),
            flags=np.zeros((n, _N_FLAGS), dtype=bool), costs=np.zeros(n_swarms),
            max_speed=np.zeros(1), status=np.zeros(2, dtype=np.int64),
        )
        r = self.result
        self._outs = (
            r.velocities_enu_m_s, r.lp_velocities_enu_m_s, r.preferred_enu_m_s, r.centroids_enu_m,
            r.masses, r.max_violation_m_s, r.flags, r.costs, r.max_speed, self._cell_buf,
            self._cell_count,
            self._scratch_poly, self._scratch_n, self._scratch_done, self._scratch_area,
        )

    @staticmethod
    def supports(density: Density | None, free_space: object | None = None) -> bool:
        """Whether the compiled step takes a scene with this density and free space."""
        return type(density) is UniformDensity and free_space is None

    def step(self, positions_enu_m: NDArray[np.float64], velocities_enu_m_s: NDArray[np.float64]) -> FastStep:
        """One step from `positions_enu_m (n, 2)` and the current `velocities_enu_m_s (n, 2)`,
        vehicles swarm by swarm; returns `self.result`, overwritten by the next step."""
        pos = positions_enu_m
        vel = velocities_enu_m_s
        if not (type(pos) is np.ndarray and pos.dtype == np.float64 and pos.flags.c_contiguous):
            pos = np.ascontiguousarray(pos, dtype=float)
        if not (type(vel) is np.ndarray and vel.dtype == np.float64 and vel.flags.c_contiguous):
            vel = np.ascontiguousarray(vel, dtype=float)
        n = self.n_vehicles
        if pos.shape != (n, 2) or vel.shape != (n, 2):
            raise PlannerInputError(
                f"positions and velocities must have shape ({n}, 2), got {pos.shape} and {vel.shape}"
            )
        status, fallback = _step_kernel(pos, vel, *self._consts, *self._outs)
        if status == _OK:
            self.result.status[0] = 1
            self.result.status[1] = int(fallback)
            return self.result
        if status == _NOT_FINITE:
            raise PlannerInputError("positions and velocities must be finite (NaN or infinite found)")
        if status == _EMPTY_SHRUNK_AREA:
            raise PlannerInputError("the area shrunk by the margin is empty (edges too close)")
        return self._step_by_plan_step(pos, vel)

    def _step_by_plan_step(self, pos: NDArray[np.float64], vel: NDArray[np.float64]) -> FastStep:
        """A step the kernel does not take (coincident generators): `plan_step`, into the buffers."""
        bounds = self.swarm_start
        split = [slice(bounds[s], bounds[s + 1]) for s in range(len(self.swarms))]
        step = plan_step(
            [pos[sl] for sl in split], [vel[sl] for sl in split], self.swarms, self.area,
            density=self.density, params=self.params, plan_for=self.plan_for,
        )
        self._fill_from(step, pos, split)
        return self.result

    def _fill_from(self, step: StepResult, pos: NDArray[np.float64], split: list[slice]) -> None:
        r = self.result
        r.flags[:] = False
        for s, sl in enumerate(split):
            tess = step.tessellations[s]
            r.centroids_enu_m[sl] = step.centroids_enu_m[s]
            r.masses[sl] = tess.masses
            r.preferred_enu_m_s[sl] = step.preferred_enu_m_s[s]
            r.costs[s] = coverage_cost(pos[sl], cast(Tessellation, tess), self.density)  # no free space here
            for name, target in (
                ("velocities_enu_m_s", r.velocities_enu_m_s),
                ("lp_velocities_enu_m_s", r.lp_velocities_enu_m_s),
                ("max_violation_m_s", r.max_violation_m_s),
            ):
                value = getattr(step, name)[s]
                target[sl] = 0.0 if value is None else value
            for column, name in enumerate(
                ("infeasible", "safety_limited", "safety_stopped", "sidestepped", "held")
            ):
                value = getattr(step, name)[s]
                r.flags[sl, column] = False if value is None else value
        r.max_speed[0] = float(np.linalg.norm(r.velocities_enu_m_s, axis=1).max())
        r.status[0] = 0
        r.status[1] = int(step.safety_fallback)

    def tessellations(self, positions_enu_m: NDArray[np.float64]) -> tuple[Tessellation, ...]:
        """Each swarm's tessellation of the last step's positions (`positions_enu_m (n, 2)`, the
        ones given to it), from the kernel's cells: `planner.voronoi.Tessellation`s with the
        step's masses and centroids (their cells equal `tessellate`'s up to rounding, possibly
        with a repeated vertex where generators are cocircular). Only after a compiled step."""
        if not self.result.compiled:
            raise PlannerInputError("tessellations: the last step went through plan_step")
        out = []
        r = self.result
        for s in range(len(self.swarms)):
            lo, hi = int(self.swarm_start[s]), int(self.swarm_start[s + 1])
            counts = self._cell_count[lo:hi]
            indptr = np.zeros(hi - lo + 1, dtype=np.int64)
            np.cumsum(counts, out=indptr[1:])
            rows = np.repeat(np.arange(hi - lo), counts)
            cols = np.arange(int(indptr[-1])) - np.repeat(indptr[:-1], counts)
            vertices = self._cell_buf[lo:hi][rows, cols] + positions_enu_m[lo:hi][rows]
            arrays = (
                r.masses[lo:hi].copy(), r.centroids_enu_m[lo:hi].copy(),
                np.array(positions_enu_m[lo:hi], dtype=float), np.arange(hi - lo),
                np.ascontiguousarray(vertices), indptr, np.arange(hi - lo),
            )
            for array in arrays:
                array.setflags(write=False)
            out.append(Tessellation(*arrays))
        return tuple(out)

    def step_per_swarm(
        self, positions_enu_m: Sequence[ArrayLike], velocities_enu_m_s: Sequence[ArrayLike]
    ) -> FastStep:
        """`step` from one `(n_s, 2)` array per swarm, as `plan_step` takes them."""
        return self.step(np.concatenate(positions_enu_m), np.concatenate(velocities_enu_m_s))

    def split(self, values: NDArray[Any]) -> tuple[NDArray[Any] | None, ...]:
        """A flat `(n, ...)` array as one copy per swarm, `None` for swarms not computed."""
        b = self.swarm_start
        return tuple(
            values[b[s] : b[s + 1]].copy() if self.computed[s] else None
            for s in range(len(self.swarms))
        )
