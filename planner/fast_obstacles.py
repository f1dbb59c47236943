"""RVO2's static-obstacle lines and the free-space step's LPs compiled with numba.

`planner.obstacles.obstacle_halfplanes` (the obstacle part of RVO2's `Agent::computeNewVelocity`)
and `Obstacles.neighbours` (its obstacle neighbour query) one to one, case by case, with the same
float64 expressions in the same order, so that the lines are the reference's to rounding
(`tests/planner/test_fast_obstacles.py` holds them to 1e-9); `_free_lps_batch` then runs every
target vehicle's LP over [its obstacle lines (hard), its neighbours' ORCA lines] in one call, with
`planner.fast_orca`'s compiled ORCA line and LP (`_orca_line`, `_solve_velocity`), as
`planner.fast_orca._orca_batch` does for a convex area: the velocities of
`planner.step_lps._free_fast_lps` are those of the reference path (`_reference_lps` with
obstacles) to 1e-9.

Why compiled: on the L field of `configs/plan_l_field_zones.yaml` (11 vehicles) the Python lines
and LPs, one vehicle at a time, were half of the step's ORCA time (660 `obstacle_halfplanes` and
660 `solve_velocity` calls per 20 steps), and grow with the vehicles.

Lines are rows `(point_x, point_y, direction_x, direction_y)` in RVO2's `Line` convention, as in
`planner.fast_orca`. numba's disk cache (`cache=True`) is keyed on this file's source only: after
an edit to `planner.fast_orca`'s helpers, touch this file (or clear its `__pycache__`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from planner.errors import PlannerInputError
from planner.fast_orca import _orca_line, _solve_velocity
from planner.linear_program import HalfPlanes
from planner.obstacles import RVO_EPSILON, Obstacles

if TYPE_CHECKING:
    from planner._types import BoolArray, FloatArray, IntArray

__all__ = ["obstacle_halfplanes_fast", "free_lps_fast"]


@njit(cache=True)
def _obstacle_neighbours(
    points: FloatArray,
    next_index: IntArray,
    px: float,
    py: float,
    range_m: float,
    out_order: IntArray,
    out_key: FloatArray,
) -> int:
    """`Obstacles.neighbours` into `out_order[:count]` (returns count): the edges within
    `range_m` with the agent on their right, by increasing distance, ties in vertex order (an
    insertion after equal keys, as numpy's stable argsort). `out_key`: (m,) scratch."""
    range_sq = range_m * range_m
    count = 0
    for i in range(points.shape[0]):
        j = next_index[i]
        p1x = points[i, 0]
        p1y = points[i, 1]
        ex = points[j, 0] - p1x
        ey = points[j, 1] - p1y
        relx = px - p1x
        rely = py - p1y
        left_of = ex * rely - ey * relx  # leftOf(p1, p2, pos)
        e_sq = ex * ex + ey * ey
        r = (relx * ex + rely * ey) / e_sq
        r = min(max(r, 0.0), 1.0)
        fx = px - (p1x + r * ex)
        fy = py - (p1y + r * ey)
        dist_sq = fx * fx + fy * fy
        line_sq = left_of * left_of / e_sq
        if not (left_of < 0.0 and line_sq < range_sq and dist_sq < range_sq):
            continue
        slot = count
        while slot > 0 and out_key[slot - 1] > dist_sq:
            out_order[slot] = out_order[slot - 1]
            out_key[slot] = out_key[slot - 1]
            slot -= 1
        out_order[slot] = i
        out_key[slot] = dist_sq
        count += 1
    return count


@njit(cache=True)
def _det(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@njit(cache=True)
def _covered(
    lines: FloatArray, m: int, r1x: float, r1y: float, r2x: float, r2y: float, inv_t: float, radius: float
) -> bool:
    """RVO2's already-covered test: both cut-off-scaled endpoints beyond an earlier obstacle
    line of `lines[:m]` by the radius."""
    for q in range(m):
        lpx = lines[q, 0]
        lpy = lines[q, 1]
        ldx = lines[q, 2]
        ldy = lines[q, 3]
        if (
            _det(inv_t * r1x - lpx, inv_t * r1y - lpy, ldx, ldy) - inv_t * radius >= -RVO_EPSILON
            and _det(inv_t * r2x - lpx, inv_t * r2y - lpy, ldx, ldy) - inv_t * radius >= -RVO_EPSILON
        ):
            return True
    return False


@njit(cache=True)
def _push(lines: FloatArray, m: int, point_x: float, point_y: float, dir_x: float, dir_y: float) -> int:
    lines[m, 0] = point_x
    lines[m, 1] = point_y
    lines[m, 2] = dir_x
    lines[m, 3] = dir_y
    return m + 1


@njit(cache=True)
def _obstacle_lines(
    px: float,
    py: float,
    vx: float,
    vy: float,
    radius: float,
    inv_t: float,
    points: FloatArray,
    dirs: FloatArray,
    nxt: IntArray,
    prv: IntArray,
    convex: BoolArray,
    order: IntArray,
    n_order: int,
    lines: FloatArray,
) -> int:
    """`planner.obstacles.obstacle_halfplanes` for the edges `order[:n_order]` into `lines[:m]`
    (returns m), RVO2's cases in RVO2's order (that module's docstring names them)."""
    m = 0
    r_sq = radius * radius
    for q in range(n_order):
        o1 = order[q]
        o2 = nxt[o1]
        r1x = points[o1, 0] - px
        r1y = points[o1, 1] - py
        r2x = points[o2, 0] - px
        r2y = points[o2, 1] - py
        if _covered(lines, m, r1x, r1y, r2x, r2y, inv_t, radius):
            continue
        dist_sq1 = r1x * r1x + r1y * r1y
        dist_sq2 = r2x * r2x + r2y * r2y
        ox = points[o2, 0] - points[o1, 0]
        oy = points[o2, 1] - points[o1, 1]
        s = (-r1x * ox - r1y * oy) / (ox * ox + oy * oy)
        lx = -r1x - s * ox
        ly = -r1y - s * oy
        dist_sq_line = lx * lx + ly * ly

        if s < 0.0 and dist_sq1 <= r_sq:
            # Collision with the left vertex; a non-convex one is left to its other edge.
            if convex[o1]:
                n = math.hypot(r1x, r1y)
                m = _push(lines, m, 0.0, 0.0, -r1y / n, r1x / n)
            continue
        if s > 1.0 and dist_sq2 <= r_sq:
            # Collision with the right vertex, unless the next edge takes care of it.
            if convex[o2] and _det(r2x, r2y, dirs[o2, 0], dirs[o2, 1]) >= 0.0:
                n = math.hypot(r2x, r2y)
                m = _push(lines, m, 0.0, 0.0, -r2y / n, r2x / n)
            continue
        if 0.0 <= s <= 1.0 and dist_sq_line <= r_sq:
            # Collision with the segment.
            m = _push(lines, m, 0.0, 0.0, -dirs[o1, 0], -dirs[o1, 1])
            continue

        # No collision: the legs.
        b1 = o1
        b2 = o2
        if s < 0.0 and dist_sq_line <= r_sq:
            # Oblique view: the left vertex defines the velocity obstacle.
            if not convex[o1]:
                continue
            b2 = b1
            leg1 = math.sqrt(dist_sq1 - r_sq)
            left_dx = (r1x * leg1 - r1y * radius) / dist_sq1
            left_dy = (r1x * radius + r1y * leg1) / dist_sq1
            right_dx = (r1x * leg1 + r1y * radius) / dist_sq1
            right_dy = (-r1x * radius + r1y * leg1) / dist_sq1
        elif s > 1.0 and dist_sq_line <= r_sq:
            # Oblique view: the right vertex defines it.
            if not convex[o2]:
                continue
            b1 = b2
            leg2 = math.sqrt(dist_sq2 - r_sq)
            left_dx = (r2x * leg2 - r2y * radius) / dist_sq2
            left_dy = (r2x * radius + r2y * leg2) / dist_sq2
            right_dx = (r2x * leg2 + r2y * radius) / dist_sq2
            right_dy = (-r2x * radius + r2y * leg2) / dist_sq2
        else:
            # Usual situation.
            if convex[o1]:
                leg1 = math.sqrt(dist_sq1 - r_sq)
                left_dx = (r1x * leg1 - r1y * radius) / dist_sq1
                left_dy = (r1x * radius + r1y * leg1) / dist_sq1
            else:
                # Non-convex left vertex: the left leg extends the cut-off line.
                left_dx = -dirs[o1, 0]
                left_dy = -dirs[o1, 1]
            if convex[o2]:
                leg2 = math.sqrt(dist_sq2 - r_sq)
                right_dx = (r2x * leg2 + r2y * radius) / dist_sq2
                right_dy = (-r2x * radius + r2y * leg2) / dist_sq2
            else:
                right_dx = dirs[o1, 0]
                right_dy = dirs[o1, 1]

        # A leg may not point into the neighbouring edge at a convex vertex: take that edge's
        # cut-off line instead ("foreign" leg: no line if the velocity projects on it).
        left_neighbour = prv[b1]
        left_foreign = False
        right_foreign = False
        if convex[b1] and _det(left_dx, left_dy, -dirs[left_neighbour, 0], -dirs[left_neighbour, 1]) >= 0.0:
            left_dx = -dirs[left_neighbour, 0]
            left_dy = -dirs[left_neighbour, 1]
            left_foreign = True
        if convex[b2] and _det(right_dx, right_dy, dirs[b2, 0], dirs[b2, 1]) <= 0.0:
            right_dx = dirs[b2, 0]
            right_dy = dirs[b2, 1]
            right_foreign = True

        # Cut-off centres.
        lcx = inv_t * (points[b1, 0] - px)
        lcy = inv_t * (points[b1, 1] - py)
        rcx = inv_t * (points[b2, 0] - px)
        rcy = inv_t * (points[b2, 1] - py)
        cvx = rcx - lcx
        cvy = rcy - lcy
        same = b1 == b2
        t = 0.5 if same else ((vx - lcx) * cvx + (vy - lcy) * cvy) / (cvx * cvx + cvy * cvy)
        t_left = (vx - lcx) * left_dx + (vy - lcy) * left_dy
        t_right = (vx - rcx) * right_dx + (vy - rcy) * right_dy

        if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
            # Project on the left cut-off circle.
            wx = vx - lcx
            wy = vy - lcy
            n = math.hypot(wx, wy)
            ux = wx / n
            uy = wy / n
            m = _push(lines, m, lcx + radius * inv_t * ux, lcy + radius * inv_t * uy, uy, -ux)
            continue
        if t > 1.0 and t_right < 0.0:
            # Project on the right cut-off circle.
            wx = vx - rcx
            wy = vy - rcy
            n = math.hypot(wx, wy)
            ux = wx / n
            uy = wy / n
            m = _push(lines, m, rcx + radius * inv_t * ux, rcy + radius * inv_t * uy, uy, -ux)
            continue

        inf = math.inf
        d_cut = inf if (t < 0.0 or t > 1.0 or same) else (vx - (lcx + t * cvx)) ** 2 + (vy - (lcy + t * cvy)) ** 2
        d_left = inf if t_left < 0.0 else (vx - (lcx + t_left * left_dx)) ** 2 + (vy - (lcy + t_left * left_dy)) ** 2
        d_right = (
            inf if t_right < 0.0 else (vx - (rcx + t_right * right_dx)) ** 2 + (vy - (rcy + t_right * right_dy)) ** 2
        )

        if d_cut <= d_left and d_cut <= d_right:
            # Project on the cut-off line.
            dx = -dirs[b1, 0]
            dy = -dirs[b1, 1]
            m = _push(lines, m, lcx + radius * inv_t * -dy, lcy + radius * inv_t * dx, dx, dy)
            continue
        if d_left <= d_right:
            # Project on the left leg.
            if left_foreign:
                continue
            m = _push(lines, m, lcx + radius * inv_t * -left_dy, lcy + radius * inv_t * left_dx, left_dx, left_dy)
            continue
        # Project on the right leg.
        if right_foreign:
            continue
        dx = -right_dx
        dy = -right_dy
        m = _push(lines, m, rcx + radius * inv_t * -dy, rcy + radius * inv_t * dx, dx, dy)
    return m


@njit(cache=True)
def _agent_obstacle_lines(
    px: float,
    py: float,
    vx: float,
    vy: float,
    radius: float,
    tau_obst: float,
    max_speed: float,
    points: FloatArray,
    dirs: FloatArray,
    nxt: IntArray,
    prv: IntArray,
    convex: BoolArray,
    order: IntArray,
    key: FloatArray,
    lines: FloatArray,
) -> int:
    """One agent's obstacle lines into `lines[:m]` (returns m), its edges found by
    `_obstacle_neighbours` within `tau_obst * max_speed + radius` (RVO2's range)."""
    n_order = _obstacle_neighbours(points, nxt, px, py, tau_obst * max_speed + radius, order, key)
    return _obstacle_lines(
        px, py, vx, vy, radius, 1.0 / tau_obst, points, dirs, nxt, prv, convex, order, n_order, lines
    )


@njit(cache=True)
def _free_lps_batch(
    pos: FloatArray,
    vel_ref: FloatArray,
    pref: FloatArray,
    radius: FloatArray,
    max_speed: FloatArray,
    targets: BoolArray,
    neighbours: IntArray,
    share_table: FloatArray,
    inv_tau: float,
    inv_dt: float,
    tau_obst: float,
    points: FloatArray,
    dirs: FloatArray,
    nxt: IntArray,
    prv: IntArray,
    convex: BoolArray,
    out_vel: FloatArray,
    out_feasible: BoolArray,
    out_violation: FloatArray,
) -> None:
    """Every target's LP: its obstacle lines first (hard, RVO2's `numObstLines`), then its
    neighbours' ORCA lines in table order (`planner.fast_orca._orca_batch`'s loop), solved by
    `_solve_velocity`. Rows of non-targets are left as they are."""
    n = pos.shape[0]
    k = neighbours.shape[1]
    n_vertices = points.shape[0]
    size = max(n_vertices + k, 1)
    lines = np.empty((size, 4))
    projected = np.empty((size, 4))
    order = np.empty(max(n_vertices, 1), dtype=np.int64)
    key = np.empty(max(n_vertices, 1))
    for a in range(n):
        if not targets[a]:
            continue
        ax = pos[a, 0]
        ay = pos[a, 1]
        vx = vel_ref[a, 0]
        vy = vel_ref[a, 1]
        n_hard = _agent_obstacle_lines(
            ax, ay, vx, vy, radius[a], tau_obst, max_speed[a], points, dirs, nxt, prv, convex, order, key, lines
        )
        m = n_hard
        for j in range(k):
            b = neighbours[a, j]
            if b < 0:
                break  # padding comes last
            px, py, dx, dy = _orca_line(
                pos[b, 0] - ax,
                pos[b, 1] - ay,
                vx - vel_ref[b, 0],
                vy - vel_ref[b, 1],
                radius[a] + radius[b],
                share_table[a, j],
                vx,
                vy,
                inv_tau,
                inv_dt,
            )
            m = _push(lines, m, px, py, dx, dy)
        rx, ry, feasible, worst = _solve_velocity(lines, m, n_hard, pref[a, 0], pref[a, 1], max_speed[a], projected)
        out_vel[a, 0] = rx
        out_vel[a, 1] = ry
        out_feasible[a] = feasible
        out_violation[a] = worst


# --------------------------------------------------------------------------- Python entries


def _obstacle_arrays(obstacles: Obstacles) -> tuple[FloatArray, FloatArray, IntArray, IntArray, BoolArray]:
    """The kernel's views of `obstacles`: points, directions, next, prev, convex (contiguous,
    int64 indices; `Obstacles` holds them already so, then no copy is made)."""
    return (
        np.ascontiguousarray(obstacles.points_enu_m, dtype=np.float64),
        np.ascontiguousarray(obstacles.directions, dtype=np.float64),
        np.ascontiguousarray(obstacles.next_index, dtype=np.int64),
        np.ascontiguousarray(obstacles.prev_index, dtype=np.int64),
        np.ascontiguousarray(obstacles.is_convex, dtype=np.bool_),
    )


def obstacle_halfplanes_fast(
    pos_enu_m: ArrayLike,
    vel_ref_enu_m_s: ArrayLike,
    radius_m: float,
    obstacles: Obstacles,
    *,
    tau_obst_s: float,
    max_speed_m_s: float,
) -> HalfPlanes:
    """`planner.obstacles.obstacle_halfplanes` (its own neighbour order) by the compiled
    kernel: the same lines to rounding. pos_enu_m `(2,)`, vel_ref_enu_m_s `(2,)`, as there."""
    px, py = (float(c) for c in np.asarray(pos_enu_m, dtype=float))
    vx, vy = (float(c) for c in np.asarray(vel_ref_enu_m_s, dtype=float))
    radius = float(radius_m)
    if not (radius > 0.0 and tau_obst_s > 0.0 and max_speed_m_s >= 0.0):
        raise PlannerInputError("obstacle_halfplanes_fast: radius_m and tau_obst_s must be > 0, max_speed_m_s >= 0")
    points, dirs, nxt, prv, convex = _obstacle_arrays(obstacles)
    size = max(obstacles.n_vertices, 1)
    lines = np.empty((size, 4))
    m = _agent_obstacle_lines(
        px,
        py,
        vx,
        vy,
        radius,
        float(tau_obst_s),
        float(max_speed_m_s),
        points,
        dirs,
        nxt,
        prv,
        convex,
        np.empty(size, dtype=np.int64),
        np.empty(size),
        lines,
    )
    return HalfPlanes._trusted(lines[:m, :2], lines[:m, 2:])


def free_lps_fast(
    pos_enu_m: FloatArray,
    vel_ref_enu_m_s: FloatArray,
    pref_enu_m_s: FloatArray,
    *,
    radius_m: FloatArray,
    max_speed_m_s: FloatArray,
    targets: BoolArray,
    neighbours: IntArray,
    share: FloatArray,
    tau_s: float,
    dt_s: float,
    tau_obst_s: float,
    obstacles: Obstacles,
) -> tuple[FloatArray, BoolArray, FloatArray]:
    """Every target's free-space LP in one compiled call (`_free_lps_batch`): (velocities
    `(n, 2)`, infeasible `(n,)`, violation `(n,)`), zeros in the rows of non-targets.

    The caller (`planner.step_lps._free_fast_lps`) has validated the scene: pos, vel_ref, pref
    `(n, 2)` float64; radius_m, max_speed_m_s `(n,)`; targets `(n,)` bool; neighbours `(n, k)`
    int, nearest first, padded with -1 at the end; share `(n, k)` each pair's responsibility.
    """
    n = pos_enu_m.shape[0]
    out_vel = np.zeros((n, 2))
    out_feasible = np.ones(n, dtype=bool)
    out_violation = np.zeros(n)
    points, dirs, nxt, prv, convex = _obstacle_arrays(obstacles)
    _free_lps_batch(
        np.ascontiguousarray(pos_enu_m, dtype=np.float64),
        np.ascontiguousarray(vel_ref_enu_m_s, dtype=np.float64),
        np.ascontiguousarray(pref_enu_m_s, dtype=np.float64),
        np.ascontiguousarray(radius_m, dtype=np.float64),
        np.ascontiguousarray(max_speed_m_s, dtype=np.float64),
        np.ascontiguousarray(targets, dtype=np.bool_),
        np.ascontiguousarray(neighbours, dtype=np.int64),
        np.ascontiguousarray(share, dtype=np.float64),
        1.0 / float(tau_s),
        1.0 / float(dt_s),
        float(tau_obst_s),
        points,
        dirs,
        nxt,
        prv,
        convex,
        out_vel,
        out_feasible,
        out_violation,
    )
    return out_vel, ~out_feasible, out_violation
