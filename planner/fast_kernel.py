"""The fast step's compiled kernel: `_step_kernel`, one whole planner step into
`planner.fast_step.StepPlanner`'s buffers (`planner.fast_step`'s module docstring says what each
stage computes and which reference it follows), with stage 2 (Lloyd's law, `_lloyd`) and stage 3
(each vehicle's LP lines from the cell grid, `_vehicle_lines`) of its own.

`StepPlanner` is its Python side: it fills the scalar and integer parameter arrays indexed below
and reads the status codes and the flag columns. The kernel calls the compiled helpers of
`planner.fast_cells` (stage 1), `planner.fast_safety` (the cell grids, stage 5),
`planner.fast_orca` and `planner.neighbours`, imported here by name (numba resolves a kernel's
callees among its module's globals). numba's disk cache (`cache=True`) is keyed on this file's own
source only, so after an edit to those helpers touch this file (or clear its `__pycache__`), or
the kernel keeps the old helpers' machine code.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from planner.fast_cells import _cells
from planner.fast_noncoop import _merge_noncooperative_lines, _noncooperative_setup
from planner.fast_orca import _EMPTY_SHRUNK_AREA, _OK, _boundary_lines, _orca_line, _solve_velocity_tol
from planner.fast_safety import _grid, _safety
from planner.linear_program import _REL_TOL
from planner.neighbours import _row_block
from planner.params import OWN_SWARM_RESPONSIBILITY

if TYPE_CHECKING:
    from planner._types import BoolArray, FloatArray, IntArray

# Kernel status codes beyond planner.fast_orca's (and planner.fast_cells').
_NOT_FINITE = 3

# Indices into the kernel's scalar parameter array.
(
    _F_TAU,
    _F_DT,
    _F_FOREIGN,
    _F_FLOOR,
    _F_DENSITY,
    _F_TOL,
    _F_MIN_SHARE,
    _F_MARGIN,
    _F_RETURN,
    _F_MIN_SPEED,
    _F_MAX_PROGRESS,
    _F_COS_HEAD,
    _F_TURN_COS,
    _F_TURN_SIN,
    _F_HOLD,
    _F_PUSHED,
    _F_EDGE_H,
    _N_F,
) = range(18)
# Indices into the kernel's integer parameter array.
(_I_ENABLED, _I_PREFERRED, _I_RUNS_PASS, _I_DEADLOCK, _I_MAX_ROUNDS, _I_GROUPS, _N_I) = range(7)
# Columns of the flag output.
_INFEASIBLE, _LIMITED, _STOPPED, _SIDESTEP, _HELD, _N_FLAGS = range(6)


# --------------------------------------------------------------------------- 1. cells: planner.fast_cells


# --------------------------------------------------------------------------- 2. Lloyd's law


@njit(cache=True)
def _lloyd(
    pos: FloatArray,
    centroids: FloatArray,
    gain: FloatArray,
    max_speed: FloatArray,
    deadband: FloatArray,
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
    a: int,
    pos: FloatArray,
    vel_ref: FloatArray,
    radius: FloatArray,
    max_speed: FloatArray,
    swarm_of: IntArray,
    nx: int,
    order: IntArray,
    cell_start: IntArray,
    sorted_ids: IntArray,
    sorted_pos: FloatArray,
    rank: IntArray,
    sorted_vel: FloatArray,
    sorted_radius: FloatArray,
    sorted_swarm: IntArray,
    dist_sq: float,
    limits: FloatArray,
    foreign: float,
    inv_tau: float,
    inv_dt: float,
    dt: float,
    normals: FloatArray,
    offsets: FloatArray,
    fraction: float,
    lines: FloatArray,
    cand_key: FloatArray,
    cand_j: IntArray,
    area_lines: FloatArray,
) -> tuple[int, int, float]:
    """Vehicle a's LP lines into `lines[:m]`: the area edges, then the ORCA lines of the others
    strictly within the neighbour distance (`sqrt(dist_sq)`), nearest first, ties by index (the
    order of `planner.neighbours.neighbour_table`'s rows), leaving out each line that permits
    the whole max-speed disc with room to spare. `limits`: (max |v_ref| over the vehicles,
    largest radius, neighbour distance, smallest share, largest share). `cand_key`, `cand_j`:
    (n,) scratch. Returns (status, m, tol): tol is `planner.fast_orca._tolerance`
    over every line, those left out included, so the LP runs with the tolerance it had.

    A non-cooperative vehicle (`planner.fast_noncoop`) has a negative `sorted_swarm` and no
    line here: the kernel merges its lines into the rows afterwards
    (`_merge_noncooperative_lines`), by the keys of the kept rows, which `cand_key[:m -
    n_edges]` and `cand_j` hold on return. (Its ids and horizon are not arguments here: three
    more arguments to this function cost the cooperative step 8-20 %, measured on the bench's
    2 x 4 to 10 x 100 scenes.)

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
            swarm_b = sorted_swarm[s]
            if swarm_b < 0:
                continue  # non-cooperative: merged by the kernel
            # The sorted copies hold the same numbers: rp = p_b - p_a as before, bit for bit.
            share = OWN_SWARM_RESPONSIBILITY if own_swarm == swarm_b else foreign
            px, py, dx, dy = _orca_line(
                sorted_pos[s, 0] - ax,
                sorted_pos[s, 1] - ay,
                vx - sorted_vel[s, 0],
                vy - sorted_vel[s, 1],
                own_radius + sorted_radius[s],
                share,
                vx,
                vy,
                inv_tau,
                inv_dt,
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
            cand_key[kept - n_edges] = cand_key[q - n_edges]
            cand_j[kept - n_edges] = cand_j[q - n_edges]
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
    pos: FloatArray,
    vel: FloatArray,
    nc_flags: BoolArray,
    nc_margin: FloatArray,
    nc_horizon: float,
    nc_ids: IntArray,
    swarm_start: IntArray,
    swarm_of: IntArray,
    area_vertices: FloatArray,
    normals: FloatArray,
    offsets: FloatArray,
    radius: FloatArray,
    contact: FloatArray,
    max_speed: FloatArray,
    deadband: FloatArray,
    own_gain: FloatArray,
    view_gain: FloatArray,
    view_target: BoolArray,
    view_write: BoolArray,
    group: IntArray,
    fp: FloatArray,
    ip: IntArray,
    out_vel: FloatArray,
    out_lp: FloatArray,
    out_pref: FloatArray,
    out_centroid: FloatArray,
    out_mass: FloatArray,
    out_violation: FloatArray,
    out_flags: BoolArray,
    out_cost: FloatArray,
    out_max_speed: FloatArray,
    cell_buf: FloatArray,
    cell_count: IntArray,
    scratch_poly: FloatArray,
    scratch_n: FloatArray,
    scratch_done: BoolArray,
    scratch_area: FloatArray,
) -> tuple[int, bool]:
    """One planner step (module docstring) into the output buffers. Returns (status, fallback).

    `nc_flags (n,)`, `nc_margin (n,)` (m), `nc_horizon` (s): the step's non-cooperative
    vehicles (`planner.params.NonCooperative`, flat; `planner.fast_noncoop`), none flagged for a
    step of cooperating vehicles only; `nc_ids (n,)`: scratch for their indices."""
    n = pos.shape[0]
    for a in range(n):
        if not (
            math.isfinite(pos[a, 0])
            and math.isfinite(pos[a, 1])
            and math.isfinite(vel[a, 0])
            and math.isfinite(vel[a, 1])
        ):
            return _NOT_FINITE, False
    out_cost[:] = 0.0
    status = _cells(
        pos,
        swarm_start,
        area_vertices,
        fp[_F_DENSITY],
        fp[_F_TOL],
        out_mass,
        out_centroid,
        out_cost,
        cell_buf,
        cell_count,
        scratch_poly[0],
        scratch_poly[1],
        scratch_n,
        scratch_done,
        scratch_area,
    )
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
    # The non-cooperative vehicles' discs grown (the constant radii when nobody is flagged).
    n_nc = 0
    for a in range(n):
        if nc_flags[a]:
            nc_ids[n_nc] = a
            n_nc += 1
    if n_nc > 0:
        radius, contact, group = _noncooperative_setup(nc_ids, n_nc, nc_margin, radius, contact, group)
    # planner.neighbours.neighbour_limits: the distance beyond which no line cuts the disc.
    r_max = 0.0
    v_max = 0.0
    for a in range(n):
        r_max = max(r_max, radius[a])
        v_max = max(v_max, max_speed[a])
    for q in range(n_nc):
        # As fast as it is seen to fly (its reference velocity; plan_step's max_speed_of).
        v_max = max(v_max, math.hypot(vel[nc_ids[q], 0], vel[nc_ids[q], 1]))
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
        if n_nc > 0 and nc_flags[order[q]]:
            sorted_swarm[q] = -1 - sorted_swarm[q]  # `_vehicle_lines` leaves it to the merge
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
    inv_tau_nc = 1.0 / max(tau, nc_horizon)
    edge_h = fp[_F_EDGE_H]  # the area edges' horizon (AvoidanceParams.edge_horizon_s)
    foreign = fp[_F_FOREIGN]
    fraction = fp[_F_RETURN]
    any_fallback = False
    for view in range(view_gain.shape[0]):
        _lloyd(pos, out_centroid, view_gain[view], max_speed, deadband, pref)
        for q in range(n_nc):
            # A non-cooperative vehicle's "preference" is what it is seen to fly.
            pref[nc_ids[q], 0] = vel[nc_ids[q], 0]
            pref[nc_ids[q], 1] = vel[nc_ids[q], 1]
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
            if view_target[view, a] and not nc_flags[a]:
                st, m, tol = _vehicle_lines(
                    a,
                    pos,
                    vel_ref,
                    radius,
                    max_speed,
                    swarm_of,
                    nx,
                    order,
                    cell_start,
                    sorted_ids,
                    sorted_pos,
                    rank,
                    sorted_vel,
                    sorted_radius,
                    sorted_swarm,
                    dist_sq,
                    limits,
                    foreign,
                    inv_tau,
                    inv_dt,
                    edge_h,
                    normals,
                    offsets,
                    fraction,
                    lines,
                    cand_key,
                    cand_j,
                    area_lines,
                )
                if st != _OK:
                    return st, False
                if n_nc > 0:
                    m, tol = _merge_noncooperative_lines(
                        a,
                        nc_ids,
                        n_nc,
                        pos,
                        vel_ref,
                        radius,
                        max_speed[a],
                        inv_tau_nc,
                        inv_dt,
                        tol,
                        n_edges,
                        m,
                        lines,
                        cand_key,
                        cand_j,
                    )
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
                blocked[a] = (
                    view_target[view, a]
                    and not nc_flags[a]
                    and speed_sq >= min_speed_sq
                    and progress < fp[_F_MAX_PROGRESS] * speed_sq
                )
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
                        start, stop = _row_block(sorted_ids, cell_start, nx, here, row_offset, _LP_CELLS_PER_DIST)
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
                            a,
                            pos,
                            vel_ref,
                            radius,
                            max_speed,
                            swarm_of,
                            nx,
                            order,
                            cell_start,
                            sorted_ids,
                            sorted_pos,
                            rank,
                            sorted_vel,
                            sorted_radius,
                            sorted_swarm,
                            dist_sq,
                            limits,
                            foreign,
                            inv_tau,
                            inv_dt,
                            edge_h,
                            normals,
                            offsets,
                            fraction,
                            lines,
                            cand_key,
                            cand_j,
                            area_lines,
                        )
                        if st != _OK:
                            return st, False
                        if n_nc > 0:
                            m, tol = _merge_noncooperative_lines(
                                a,
                                nc_ids,
                                n_nc,
                                pos,
                                vel_ref,
                                radius,
                                max_speed[a],
                                inv_tau_nc,
                                inv_dt,
                                tol,
                                n_edges,
                                m,
                                lines,
                                cand_key,
                                cand_j,
                            )
                        rx, ry, ok, worst = _solve_velocity_tol(
                            lines,
                            m,
                            n_edges,
                            objective[a, 0],
                            objective[a, 1],
                            max_speed[a],
                            projected,
                            tol,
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
        for q in range(n_nc):
            # Nothing here decides what it flies: its result is its given velocity.
            lp_v[nc_ids[q], 0] = vel[nc_ids[q], 0]
            lp_v[nc_ids[q], 1] = vel[nc_ids[q], 1]
        if ip[_I_RUNS_PASS] == 1:
            fallback = _safety(
                pos,
                lp_v,
                contact,
                dt,
                fp[_F_FLOOR],
                ip[_I_MAX_ROUNDS],
                group,
                ip[_I_GROUPS] == 1 or n_nc > 0,  # the non-cooperative vehicles' labels
                final_v,
                limited,
                stopped,
            )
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
