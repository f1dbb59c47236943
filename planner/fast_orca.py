"""The batched ORCA stage compiled with numba: every vehicle's half-planes and LP in one call.

The same mathematics and the same numerical choices as the reference path
(`planner.orca.orca_halfplanes` + `boundary_halfplanes` + `planner.linear_program.
solve_velocity`, one vehicle at a time), so that the results agree to 1e-9
(`tests/planner/test_fast_orca.py`):

- ORCA lines: the geometric cases of RVO2's `Agent::computeNewVelocity` (van den Berg et al.
  2011, Section 5) as `planner.orca._orca_lines` writes them: cut-off circle, left leg, right
  leg, overlap (the disc of one time step), with the same degenerate-overlap fallback;
- area edges: `boundary_halfplanes`, including its return construction for a vehicle outside
  the shrunk area (closest point by the same incremental program with an unbounded disc);
- the LP: RVO2's linearProgram1/2/3 as `planner.linear_program` implements them in float64:
  the same relative tolerance (`_REL_TOL` times max(1, max speed, largest |point|)), the same
  chord formula (from the signed distance of the line to the origin), the same parallel
  threshold and tie-breaks, hard lines (the area) first.

Only the per-vehicle Python overhead goes: one validation of the whole scene, then a compiled
loop over the vehicles that reuses two line buffers `(k + n_edges, 4)`. Single-threaded on
purpose (RVO2's figure is single-threaded, CI has 2 cores).

The compiled functions are small and mirror the reference functions one to one; each names the
reference it follows. Lines are rows `(point_x, point_y, direction_x, direction_y)` in RVO2's
`Line` convention: `v` is permitted iff `det(direction, v - point) >= 0`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from planner.errors import PlannerInputError
from planner.linear_program import _PARALLEL_EPS, _REL_TOL, _as_array, _as_scalar
from planner.orca import _DEGENERATE_W, DEFAULT_RETURN_SPEED_FRACTION

if TYPE_CHECKING:
    from planner._types import BoolArray, FloatArray, IntArray

__all__ = ["FastOrcaResult", "orca_velocities_fast", "pair_responsibility"]

# Kernel status codes (the kernel raises nothing; the Python entry turns them into errors).
_OK = 0
_EMPTY_SHRUNK_AREA = 1


@dataclass(frozen=True, eq=False)
class FastOrcaResult:
    """New velocities of every vehicle from `orca_velocities_fast`."""

    velocities_enu_m_s: np.ndarray
    """(n, 2) new velocities, ENU m/s; never faster than each vehicle's max speed."""
    feasible: np.ndarray
    """(n,) bool: linearProgram2 succeeded (the permitted set was non-empty)."""
    max_violation_m_s: np.ndarray
    """(n,) largest violation of any line by the new velocity, m/s; 0.0 where feasible
    (`LPResult.max_violation_m_s`, per vehicle)."""


# --------------------------------------------------------------------------- ORCA lines


@njit(cache=True)
def _orca_line(
    rpx: float,
    rpy: float,
    rvx: float,
    rvy: float,
    comb_r: float,
    share: float,
    vx: float,
    vy: float,
    inv_tau: float,
    inv_dt: float,
) -> tuple[float, float, float, float]:
    """One ORCA line from `rp = p_B - p_A`, `rv = v_A - v_B` (RVO2 computeNewVelocity; the
    row formula of `planner.orca._orca_lines`). Returns (point_x, point_y, dir_x, dir_y)."""
    dist_sq = rpx * rpx + rpy * rpy
    comb_r_sq = comb_r * comb_r
    overlap = dist_sq <= comb_r_sq
    # Cut-off disc centre rp / t: t = tau normally, one time step when already overlapping.
    inv_t = inv_dt if overlap else inv_tau
    wx = rvx - inv_t * rpx
    wy = rvy - inv_t * rpy
    w_len_sq = wx * wx + wy * wy
    dot1 = wx * rpx + wy * rpy
    if overlap or (dot1 < 0.0 and dot1 * dot1 > comb_r_sq * w_len_sq):
        # Cut-off circle (or the overlap case's one-step disc): u along w, line perpendicular.
        w_len = math.sqrt(w_len_sq)
        if overlap and w_len <= _DEGENERATE_W * comb_r * inv_t:
            # Relative velocity at the disc's centre: push A away from B (east if coincident),
            # as planner.orca._overlap_fallback_direction.
            norm = math.hypot(rpx, rpy)
            if norm > 0.0:
                ex = -rpx / norm
                ey = -rpy / norm
            else:
                ex = 1.0
                ey = 0.0
            w_len = 0.0
        else:
            safe_len = w_len if w_len > 0.0 else 1.0
            ex = wx / safe_len
            ey = wy / safe_len
        scale = comb_r * inv_t - w_len
        return vx + share * (scale * ex), vy + share * (scale * ey), ey, -ex
    # Legs: rp rotated by +/- the cone's half-angle (cos = leg / d, sin = r / d); u goes from
    # the relative velocity to its projection on the leg.
    leg = math.sqrt(max(dist_sq - comb_r_sq, 0.0))
    if rpx * wy - rpy * wx > 0.0:
        # Left leg.
        dx = (rpx * leg - rpy * comb_r) / dist_sq
        dy = (rpx * comb_r + rpy * leg) / dist_sq
    else:
        # Right leg.
        dx = -(rpx * leg + rpy * comb_r) / dist_sq
        dy = -(-rpx * comb_r + rpy * leg) / dist_sq
    proj = rvx * dx + rvy * dy
    return vx + share * (proj * dx - rvx), vy + share * (proj * dy - rvy), dx, dy


@njit(cache=True)
def _boundary_lines(
    px: float,
    py: float,
    normals: FloatArray,
    offsets: FloatArray,
    margin: float,
    dt: float,
    max_speed: float,
    fraction: float,
    lines: FloatArray,
    area_lines: FloatArray,
) -> bool:
    """The area edges as hard lines in `lines[:n_edges]` (`planner.orca.boundary_halfplanes`).

    Line k: `n_k . v <= (offset_k - margin - n_k . p) / dt`. A vehicle outside the shrunk area
    gets each bound relaxed to `n_k . v_r`, v_r its return velocity toward the closest point q
    of the shrunk area (computed in `area_lines`). Returns False when that area is empty.
    """
    n_edges = normals.shape[0]
    outside = False
    for k in range(n_edges):
        nx = normals[k, 0]
        ny = normals[k, 1]
        shrunk = offsets[k] - margin
        along = nx * px + ny * py
        if along > shrunk:
            outside = True
        bound = (shrunk - along) / dt
        lines[k, 0] = bound  # the point b n is stored as b here, scaled below
        lines[k, 2] = -ny  # n rotated +90 degrees: the inside is on the left
        lines[k, 3] = nx
    if outside:
        for k in range(n_edges):
            shrunk = offsets[k] - margin
            area_lines[k, 0] = shrunk * normals[k, 0]
            area_lines[k, 1] = shrunk * normals[k, 1]
            area_lines[k, 2] = -normals[k, 1]
            area_lines[k, 3] = normals[k, 0]
        ok, qx, qy = _closest_permitted_point(area_lines, n_edges, px, py)
        if not ok:
            return False
        gx = qx - px
        gy = qy - py
        gap = math.hypot(gx, gy)
        if gap > 0.0:
            speed = min(gap / dt, fraction * max_speed)
            rx = gx * (speed / gap)
            ry = gy * (speed / gap)
            for k in range(n_edges):
                lines[k, 0] = max(lines[k, 0], normals[k, 0] * rx + normals[k, 1] * ry)
    for k in range(n_edges):
        bound = lines[k, 0]
        lines[k, 0] = bound * normals[k, 0]
        lines[k, 1] = bound * normals[k, 1]
    return True


# --------------------------------------------------------------------------- the 2-D LP


@njit(cache=True)
def _tolerance(lines: FloatArray, m: int, radius: float) -> float:
    """`planner.linear_program._tolerance`: _REL_TOL times the problem's velocity scale."""
    scale = max(1.0, radius)
    for i in range(m):
        scale = max(scale, abs(lines[i, 0]), abs(lines[i, 1]))
    return _REL_TOL * scale


@njit(cache=True)
def _linear_program1(
    lines: FloatArray,
    line_no: int,
    radius: float,
    opt_x: float,
    opt_y: float,
    direction_opt: bool,
    tol: float,
) -> tuple[bool, float, float]:
    """RVO2 linearProgram1 (`planner.linear_program._linear_program1`): the optimum on line
    `line_no` subject to the earlier lines and the disc. Returns (ok, x, y)."""
    px = lines[line_no, 0]
    py = lines[line_no, 1]
    dx = lines[line_no, 2]
    dy = lines[line_no, 3]
    dot = px * dx + py * dy
    # Chord half length from the line's signed distance to the origin (no cancellation).
    origin_dist = dx * py - dy * px
    discriminant = radius * radius - origin_dist * origin_dist
    if discriminant < 0.0:
        if abs(origin_dist) - radius > tol:
            return False, 0.0, 0.0  # the disc lies wholly on the forbidden side
        discriminant = 0.0  # tangent within rounding
    sqrt_disc = math.sqrt(discriminant)
    t_left = -dot - sqrt_disc
    t_right = -dot + sqrt_disc

    for i in range(line_no):
        qx = lines[i, 0]
        qy = lines[i, 1]
        ex = lines[i, 2]
        ey = lines[i, 3]
        denominator = dx * ey - dy * ex  # det(d_lineNo, d_i)
        numerator = ex * (py - qy) - ey * (px - qx)  # det(d_i, p_lineNo - p_i)
        if abs(denominator) <= _PARALLEL_EPS:
            # (Anti-)parallel: line i permits all of this line or none of it.
            if numerator < -tol:
                return False, 0.0, 0.0
            continue
        t = numerator / denominator
        if denominator > 0.0:
            t_right = min(t_right, t)  # line i bounds this line on the right
        else:
            t_left = max(t_left, t)  # line i bounds this line on the left
        if t_left > t_right + tol:
            return False, 0.0, 0.0

    if t_left > t_right:
        # Empty by less than the tolerance: one point (three lines through a vertex).
        t_left = 0.5 * (t_left + t_right)
        t_right = t_left

    if direction_opt:
        t = t_right if opt_x * dx + opt_y * dy > 0.0 else t_left
    else:
        t = dx * (opt_x - px) + dy * (opt_y - py)
        t = min(max(t, t_left), t_right)
    return True, px + t * dx, py + t * dy


@njit(cache=True)
def _linear_program2(
    lines: FloatArray,
    m: int,
    radius: float,
    opt_x: float,
    opt_y: float,
    direction_opt: bool,
    tol: float,
) -> tuple[int, float, float]:
    """RVO2 linearProgram2 (`planner.linear_program._linear_program2`): Seidel's incremental
    LP over `lines[:m]`. Returns (index of the first line that made it infeasible, or m;
    x, y of the optimum so far)."""
    if direction_opt:
        rx = opt_x * radius  # opt is a unit vector here
        ry = opt_y * radius
    else:
        norm = math.hypot(opt_x, opt_y)
        if norm > radius:
            # Preferred velocity outside the disc: its projection on the circle.
            rx = opt_x * (radius / norm)
            ry = opt_y * (radius / norm)
        else:
            rx = opt_x
            ry = opt_y
    for i in range(m):
        if lines[i, 2] * (lines[i, 1] - ry) - lines[i, 3] * (lines[i, 0] - rx) > tol:
            ok, nx, ny = _linear_program1(lines, i, radius, opt_x, opt_y, direction_opt, tol)
            if not ok:
                return i, rx, ry
            rx = nx
            ry = ny
    return m, rx, ry


@njit(cache=True)
def _linear_program3(
    lines: FloatArray,
    m: int,
    n_hard: int,
    begin_line: int,
    radius: float,
    rx: float,
    ry: float,
    tol: float,
    projected: FloatArray,
) -> tuple[float, float]:
    """RVO2 linearProgram3 (`planner.linear_program._linear_program3`): minimise the largest
    violation of `lines[n_hard:m]` keeping `lines[:n_hard]` hard, from linearProgram2's
    partial optimum; `projected` is a scratch buffer of at least m rows."""
    distance = 0.0
    for k in range(n_hard):
        for c in range(4):
            projected[k, c] = lines[k, c]
    for i in range(begin_line, m):
        px = lines[i, 0]
        py = lines[i, 1]
        dx = lines[i, 2]
        dy = lines[i, 3]
        if dx * (py - ry) - dy * (px - rx) <= distance + tol:
            continue
        count = n_hard  # the hard lines stay at the front of `projected`
        for j in range(n_hard, i):
            qx = lines[j, 0]
            qy = lines[j, 1]
            ex = lines[j, 2]
            ey = lines[j, 3]
            determinant = dx * ey - dy * ex  # det(d_i, d_j)
            if abs(determinant) <= _PARALLEL_EPS:
                if dx * ex + dy * ey > 0.0:
                    # Same direction: minimising i's violation also minimises j's.
                    continue
                # Opposite directions: equal violation halfway between the lines.
                bx = 0.5 * (px + qx)
                by = 0.5 * (py + qy)
            else:
                s = (ex * (py - qy) - ey * (px - qx)) / determinant
                bx = px + s * dx
                by = py + s * dy
            nx = ex - dx
            ny = ey - dy
            norm = math.hypot(nx, ny)
            projected[count, 0] = bx
            projected[count, 1] = by
            projected[count, 2] = nx / norm
            projected[count, 3] = ny / norm
            count += 1
        fail, cx, cy = _linear_program2(projected, count, radius, -dy, dx, True, tol)
        if fail == count:
            rx = cx
            ry = cy
        # else rounding: keep the previous result, as RVO2 does.
        distance = dx * (py - ry) - dy * (px - rx)
    return rx, ry


@njit(cache=True)
def _closest_permitted_point(lines: FloatArray, m: int, target_x: float, target_y: float) -> tuple[bool, float, float]:
    """`planner.linear_program.closest_permitted_point`: (ok, x, y), the point of the lines'
    intersection closest to the target (an unbounded disc)."""
    scale = max(1.0, abs(target_x), abs(target_y))
    tol = max(_tolerance(lines, m, 1.0), _REL_TOL * scale)
    fail, x, y = _linear_program2(lines, m, math.inf, target_x, target_y, False, tol)
    return fail == m, x, y


@njit(cache=True)
def _solve_velocity(
    lines: FloatArray,
    m: int,
    n_hard: int,
    pref_x: float,
    pref_y: float,
    radius: float,
    projected: FloatArray,
) -> tuple[float, float, bool, float]:
    """`planner.linear_program.solve_velocity` on `lines[:m]`, hard lines first:
    (vx, vy, feasible, max_violation)."""
    return _solve_velocity_tol(lines, m, n_hard, pref_x, pref_y, radius, projected, _tolerance(lines, m, radius))


@njit(cache=True)
def _solve_velocity_tol(
    lines: FloatArray,
    m: int,
    n_hard: int,
    pref_x: float,
    pref_y: float,
    radius: float,
    projected: FloatArray,
    tol: float,
) -> tuple[float, float, bool, float]:
    """`_solve_velocity` with the tolerance given: the caller's `_tolerance` over a line set of
    which `lines[:m]` keeps only the lines that can bind (`planner.fast_kernel._vehicle_lines`)."""
    fail, rx, ry = _linear_program2(lines, m, radius, pref_x, pref_y, False, tol)
    feasible = fail == m
    if not feasible:
        # Hard lines infeasible on their own: every line is treated as soft.
        hard = n_hard if fail >= n_hard else 0
        rx, ry = _linear_program3(lines, m, hard, fail, radius, rx, ry, tol, projected)
    speed = math.hypot(rx, ry)
    if speed > radius:
        # Only rounding can put it outside; never report a speed above the limit.
        if speed > 0.0:
            rx = rx * (radius / speed)
            ry = ry * (radius / speed)
        else:
            rx = 0.0
            ry = 0.0
    worst = 0.0
    if not feasible:
        for i in range(m):
            v = lines[i, 2] * (lines[i, 1] - ry) - lines[i, 3] * (lines[i, 0] - rx)
            worst = max(worst, v)
    return rx, ry, feasible, worst


# --------------------------------------------------------------------------- the batch


@njit(cache=True)
def _orca_batch(
    pos: FloatArray,
    vel_ref: FloatArray,
    pref: FloatArray,
    radius: FloatArray,
    max_speed: FloatArray,
    neighbours: IntArray,
    share_table: FloatArray,
    share_scalar: float,
    use_table: bool,
    inv_tau: float,
    inv_dt: float,
    dt: float,
    normals: FloatArray,
    offsets: FloatArray,
    margin: float,
    fraction: float,
    out_vel: FloatArray,
    out_feasible: BoolArray,
    out_violation: FloatArray,
) -> int:
    """Every vehicle's lines (area edges first, then its neighbours in table order) and LP.
    Returns a status code: _OK, or _EMPTY_SHRUNK_AREA (a vehicle outside, nowhere to return)."""
    n = pos.shape[0]
    k = neighbours.shape[1]
    n_edges = normals.shape[0]
    size = max(k + n_edges, 1)
    lines = np.empty((size, 4))
    projected = np.empty((size, 4))
    area_lines = np.empty((max(n_edges, 1), 4))
    for a in range(n):
        ax = pos[a, 0]
        ay = pos[a, 1]
        vx = vel_ref[a, 0]
        vy = vel_ref[a, 1]
        if n_edges > 0:
            if not _boundary_lines(ax, ay, normals, offsets, margin, dt, max_speed[a], fraction, lines, area_lines):
                return _EMPTY_SHRUNK_AREA
        m = n_edges
        for j in range(k):
            b = neighbours[a, j]
            if b < 0:
                break  # padding comes last
            share = share_table[a, j] if use_table else share_scalar
            px, py, dx, dy = _orca_line(
                pos[b, 0] - ax,
                pos[b, 1] - ay,
                vx - vel_ref[b, 0],
                vy - vel_ref[b, 1],
                radius[a] + radius[b],
                share,
                vx,
                vy,
                inv_tau,
                inv_dt,
            )
            lines[m, 0] = px
            lines[m, 1] = py
            lines[m, 2] = dx
            lines[m, 3] = dy
            m += 1
        rx, ry, feasible, worst = _solve_velocity(lines, m, n_edges, pref[a, 0], pref[a, 1], max_speed[a], projected)
        out_vel[a, 0] = rx
        out_vel[a, 1] = ry
        out_feasible[a] = feasible
        out_violation[a] = worst
    return _OK


# --------------------------------------------------------------------------- public entry


def _per_vehicle(value: object, name: str, n: int, *, strict: bool) -> np.ndarray:
    """A scalar or an (n,) array as a finite contiguous (n,) float64 array, > 0 (strict) or >= 0."""
    if np.ndim(cast("ArrayLike", value)) == 0:  # np.ndim takes any object (a non-array is 0-d)
        number = _as_scalar(value, name, minimum=0.0, strict=strict)
        return np.full(n, number)
    array = _as_array(value, name, (n,))
    if n and (array.min() < 0.0 or (strict and array.min() == 0.0)):
        relation = ">" if strict else ">="
        raise PlannerInputError(f"{name}: must be {relation} 0, got min {array.min()!r}")
    return np.ascontiguousarray(array)


def _neighbour_table(neighbours: object, n: int) -> np.ndarray:
    nb = np.asarray(neighbours)
    if nb.ndim != 2 or nb.shape[0] != n:
        raise PlannerInputError(f"neighbours: expected shape ({n}, k), got {nb.shape}")
    if nb.size and not np.issubdtype(nb.dtype, np.integer):
        raise PlannerInputError(f"neighbours: expected integer indices, got dtype {nb.dtype}")
    nb = np.ascontiguousarray(nb, dtype=np.int64)
    if nb.size:
        if nb.max() >= n or nb.min() < -1:
            raise PlannerInputError(f"neighbours: indices must lie in [-1, {n}), got [{nb.min()}, {nb.max()}]")
        valid = nb >= 0
        if np.any(nb == np.arange(n)[:, None]):
            raise PlannerInputError("neighbours: an agent lists itself")
        # Padding last: once a row holds -1, it holds nothing else.
        if np.any(valid[:, 1:] & ~valid[:, :-1]):
            raise PlannerInputError("neighbours: -1 padding must come after the valid entries")
    return nb


def pair_responsibility(
    swarm_of: object,
    neighbours: object,
    *,
    own: float = 0.5,
    foreign: float,
    full_toward: object | None = None,
) -> np.ndarray:
    """(n, k) share of the avoidance vehicle i takes toward `neighbours[i, j]`: `own` inside
    its swarm (ORCA's reciprocal 1/2), `foreign` toward another swarm, 1.0 toward a vehicle of
    `full_toward` ((n,) bool: the non-cooperative ones, `planner.params.NonCooperative`); 0.0 in
    padded slots.

    swarm_of: (n,) int swarm index of each vehicle. neighbours: (n, k) int, padded with -1.
    """
    swarms = np.asarray(swarm_of)
    nb = np.asarray(neighbours)
    if swarms.ndim != 1 or nb.ndim != 2 or nb.shape[0] != swarms.shape[0]:
        raise PlannerInputError(f"swarm_of (n,) and neighbours (n, k): got shapes {swarms.shape} and {nb.shape}")
    for name, share in (("own", own), ("foreign", foreign)):
        if not (math.isfinite(share) and 0.0 <= share <= 1.0):
            raise PlannerInputError(f"{name}: must lie in [0, 1], got {share!r}")
    slot = np.where(nb >= 0, nb, 0)
    same = swarms[slot] == swarms[:, None]
    shares: np.ndarray = np.where(same, own, foreign)
    if full_toward is not None:
        full = np.asarray(full_toward, dtype=bool)
        if full.shape != swarms.shape:
            raise PlannerInputError(f"full_toward must be (n,) bool, got shape {full.shape}")
        shares = np.where(full[slot], 1.0, shares)
    return np.where(nb >= 0, shares, 0.0)


def _kernel_array(array: np.ndarray) -> np.ndarray:
    """`array`, C-contiguous and writable (a copy only when it is not). numba types read-only
    arrays apart from writable ones, so a read-only input (the area's edges, a neighbour table)
    would compile a second `_orca_batch`, possibly in the middle of a flight
    (`planner.warmup`); with this every call has the one signature."""
    return array if array.flags.c_contiguous and array.flags.writeable else np.array(array, order="C")


def orca_velocities_fast(
    pos_enu_m: object,
    vel_ref_enu_m_s: object,
    *,
    pref_enu_m_s: object,
    radius_m: object,
    max_speed_m_s: object,
    neighbours: object,
    tau_s: float,
    dt_s: float,
    responsibility: object = 0.5,
    edge_normals: object | None = None,
    edge_offsets: object | None = None,
    margin_m: float = 0.0,
    return_speed_fraction: float = DEFAULT_RETURN_SPEED_FRACTION,
    edge_horizon_s: float | None = None,
) -> FastOrcaResult:
    """ORCA new velocities for n vehicles at once, compiled; equal to the reference path.

    For vehicle i, the same as
    `solve_velocity(HalfPlanes.concatenate(boundary_halfplanes(pos[i], edge_normals,
    edge_offsets, dt_s=dt_s, max_speed_m_s=max_speed[i], margin_m=margin_m,
    return_speed_fraction=...), orca_halfplanes(pos[i], vel_ref[i], radius[i], pos[nb],
    vel_ref[nb], radius[nb], tau_s=tau_s, dt_s=dt_s, responsibility=share[i, :c])),
    pref[i], max_speed[i], n_hard=len(edges))` with `nb = neighbours[i, :c]` its valid
    entries (to 1e-9; the boundary lines are left out when `edge_normals` is None).

    pos_enu_m: (n, 2) m. vel_ref_enu_m_s: (n, 2) the velocities the cones are built around
    (current for standard ORCA, preferred / estimated preferred for Algorithm 1).
    pref_enu_m_s: (n, 2) preferred velocities (the LP's objective). radius_m: scalar or (n,),
    > 0. max_speed_m_s: scalar or (n,), >= 0. neighbours: (n, k) int, row i the vehicles i
    avoids in the order the LP sees them (RVO2: increasing distance,
    `planner.neighbours.neighbour_table`), never i itself, padded at the end with -1.
    tau_s, dt_s: > 0. responsibility: scalar or (n, k) in [0, 1] (`pair_responsibility`).
    edge_normals (m, 2) outward unit normals and edge_offsets (m,) of a convex area (inside
    iff `normals @ p <= offsets`), margin_m >= 0, 0 < return_speed_fraction < 1: as
    `boundary_halfplanes`. Raises PlannerInputError on a bad input, naming it, and when a
    vehicle is outside the area shrunk by the margin and that area is empty.
    """
    pos = np.ascontiguousarray(_as_array(pos_enu_m, "pos_enu_m", (None, 2)))
    n = len(pos)
    vel = np.ascontiguousarray(_as_array(vel_ref_enu_m_s, "vel_ref_enu_m_s", (n, 2)))
    pref = np.ascontiguousarray(_as_array(pref_enu_m_s, "pref_enu_m_s", (n, 2)))
    radius = _per_vehicle(radius_m, "radius_m", n, strict=True)
    max_speed = _per_vehicle(max_speed_m_s, "max_speed_m_s", n, strict=False)
    nb = _neighbour_table(neighbours, n)
    k = nb.shape[1]
    tau = _as_scalar(tau_s, "tau_s", minimum=0.0, strict=True)
    dt = _as_scalar(dt_s, "dt_s", minimum=0.0, strict=True)
    if np.ndim(cast("ArrayLike", responsibility)) == 0:  # np.ndim takes any object (a non-array is 0-d)
        share_scalar = _as_scalar(responsibility, "responsibility", minimum=0.0, strict=False)
        if share_scalar > 1.0:
            raise PlannerInputError(f"responsibility: must lie in [0, 1], got {share_scalar!r}")
        share_table = np.zeros((1, 1))
        use_table = False
    else:
        share_table = np.ascontiguousarray(_as_array(responsibility, "responsibility", (n, k)))
        valid_shares = share_table[nb >= 0]
        if valid_shares.size and (valid_shares.min() < 0.0 or valid_shares.max() > 1.0):
            raise PlannerInputError("responsibility: must lie in [0, 1]")
        share_scalar = 0.0
        use_table = True

    if (edge_normals is None) != (edge_offsets is None):
        raise PlannerInputError("edge_normals and edge_offsets: give both or neither")
    if edge_normals is None:
        normals = np.zeros((0, 2))
        offsets = np.zeros(0)
    else:
        normals = _as_array(edge_normals, "edge_normals", (None, 2))
        offsets = np.ascontiguousarray(_as_array(edge_offsets, "edge_offsets", (len(normals),)))
        norms = np.hypot(normals[:, 0], normals[:, 1])
        if np.any(np.abs(norms - 1.0) > 1e-6):
            bad = int(np.argmax(np.abs(norms - 1.0)))
            raise PlannerInputError(f"edge_normals: row {bad} is not a unit vector (norm {norms[bad]!r})")
        normals = np.ascontiguousarray(normals / norms[:, None])  # as boundary_halfplanes
    margin = _as_scalar(margin_m, "margin_m", minimum=0.0, strict=False)
    fraction = _as_scalar(return_speed_fraction, "return_speed_fraction", minimum=0.0, strict=True)
    if fraction >= 1.0:
        raise PlannerInputError(f"return_speed_fraction: must be < 1, got {fraction!r}")

    out_vel = np.empty((n, 2))
    out_feasible = np.empty(n, dtype=np.bool_)
    out_violation = np.empty(n)
    pos, vel, pref, radius, max_speed, nb, share_table, normals, offsets = (
        _kernel_array(a) for a in (pos, vel, pref, radius, max_speed, nb, share_table, normals, offsets)
    )
    # The area edges' horizon (`AvoidanceParams.boundary_horizon_s`): their lines are the
    # boundary_halfplanes of that horizon; the kernel's `dt` argument serves only them.
    edge_h = dt if edge_horizon_s is None else _as_scalar(edge_horizon_s, "edge_horizon_s", minimum=0.0, strict=True)
    status = _orca_batch(
        pos,
        vel,
        pref,
        radius,
        max_speed,
        nb,
        share_table,
        share_scalar,
        use_table,
        1.0 / tau,
        1.0 / dt,
        edge_h,
        normals,
        offsets,
        margin,
        fraction,
        out_vel,
        out_feasible,
        out_violation,
    )
    if status == _EMPTY_SHRUNK_AREA:
        raise PlannerInputError(f"margin_m: the area shrunk by {margin!r} m is empty (edges too close)")
    for array in (out_vel, out_feasible, out_violation):
        array.setflags(write=False)
    return FastOrcaResult(velocities_enu_m_s=out_vel, feasible=out_feasible, max_violation_m_s=out_violation)
