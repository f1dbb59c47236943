"""ORCA half-planes (van den Berg et al. 2011) with RVO2's semantics, and the area boundary.

`orca_halfplanes` builds, for one agent A and m others B_k, the half-plane
`ORCA^tau_{A|B}` of the paper's equation for the permitted set: the truncated velocity
obstacle `VO^tau_{A|B}` (a cone cut off by the disc of radius `(r_A + r_B) / tau` around
`(p_B - p_A) / tau`), the vector `u` from the relative velocity to the closest point of its
boundary, and the line through `v_A + responsibility * u` perpendicular to the outward
normal. The geometric cases are RVO2's (`Agent::computeNewVelocity`):

- *cut-off circle*: the relative velocity projects onto the truncating disc;
- *left leg* / *right leg*: it projects onto one of the cone's sides;
- *overlap*: the agents already intersect; RVO2 then uses the disc of time `dt` (one step)
  instead of `tau`, asking to be apart at the end of the coming step.

`boundary_halfplanes` turns the convex area's edges into static lines with full
responsibility (the vehicle's centre stays inside after the step), and the 2-D linear
program lives in `planner.linear_program` (re-exported here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.errors import PlannerInputError
from planner.linear_program import (
    FEASIBILITY_TOL,
    HalfPlanes,
    LPResult,
    _as_array,
    _as_scalar,
    closest_permitted_point,
    solve_velocity,
)

__all__ = [
    "FEASIBILITY_TOL",
    "HalfPlaneBatch",
    "HalfPlanes",
    "LPResult",
    "boundary_halfplanes",
    "orca_halfplanes",
    "orca_halfplanes_batch",
    "solve_velocity",
]

# Below this length (relative to the overlap disc's radius) the overlap case's w has no
# direction of its own; see _overlap_fallback_direction.
_DEGENERATE_W = 1e-12
# Default share of max speed a vehicle outside the area may use to return.
DEFAULT_RETURN_SPEED_FRACTION = 0.5


def _validate_orca_inputs(
    pos_enu_m: object,
    vel_ref_enu_m_s: object,
    radius_m: object,
    other_pos_enu_m: object,
    other_vel_ref_enu_m_s: object,
    other_radius_m: object,
    tau_s: object,
    dt_s: object,
    responsibility: object,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, np.ndarray, float, float, np.ndarray]:
    pos = _as_array(pos_enu_m, "pos_enu_m", (2,))
    vel = _as_array(vel_ref_enu_m_s, "vel_ref_enu_m_s", (2,))
    radius = _as_scalar(radius_m, "radius_m", minimum=0.0, strict=True)
    other_pos = _as_array(other_pos_enu_m, "other_pos_enu_m", (None, 2))
    m = len(other_pos)
    other_vel = _as_array(other_vel_ref_enu_m_s, "other_vel_ref_enu_m_s", (m, 2))
    other_radius = _broadcast_per_other(other_radius_m, "other_radius_m", m)
    if m and other_radius.min() <= 0.0:
        raise PlannerInputError(f"other_radius_m: must be > 0, got min {other_radius.min()!r}")
    tau = _as_scalar(tau_s, "tau_s", minimum=0.0, strict=True)
    dt = _as_scalar(dt_s, "dt_s", minimum=0.0, strict=True)
    share = _broadcast_per_other(responsibility, "responsibility", m)
    if m and (share.min() < 0.0 or share.max() > 1.0):
        raise PlannerInputError("responsibility: must lie in [0, 1]")
    return pos, vel, radius, other_pos, other_vel, other_radius, tau, dt, share


def _broadcast_per_other(value: object, name: str, m: int) -> np.ndarray:
    """A scalar or an (m,) array as a finite (m,) float array."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise PlannerInputError(f"{name}: contains NaN or infinite values")
        return np.full(m, float(value))
    array = np.asarray(value, dtype=np.float64) if not isinstance(value, str) else None
    if array is None or array.ndim > 1 or (array.ndim == 1 and len(array) != m):
        shape = None if array is None else array.shape
        raise PlannerInputError(f"{name}: expected a number or shape ({m},), got {shape}")
    if not np.isfinite(array).all():
        raise PlannerInputError(f"{name}: contains NaN or infinite values")
    return np.broadcast_to(array, (m,)).astype(np.float64)


def orca_halfplanes(
    pos_enu_m: object,
    vel_ref_enu_m_s: object,
    radius_m: float,
    other_pos_enu_m: object,
    other_vel_ref_enu_m_s: object,
    other_radius_m: object,
    *,
    tau_s: float,
    dt_s: float,
    responsibility: object = 0.5,
) -> HalfPlanes:
    """One ORCA half-plane for agent A per other agent, in the others' order.

    pos_enu_m: (2,) A's position, m. vel_ref_enu_m_s: (2,) the velocity A's cone is built
    around: its current velocity for standard ORCA, its preferred velocity in the paper's
    Algorithm 1 (line 13). radius_m: A's radius (> 0).
    other_pos_enu_m: (m, 2); other_vel_ref_enu_m_s: (m, 2), the others' reference
    velocities (current, or estimated preferred); other_radius_m: scalar or (m,), > 0.
    tau_s: time horizon (> 0). dt_s: the time step (> 0), used in the overlap case as RVO2
    does. responsibility: scalar or (m,) in [0, 1], A's share of the avoidance; 0.5 is the
    paper's and RVO2's reciprocal share, 1.0 full responsibility (traffic that may not avoid).

    Vectorised over the m others (one pass, a mask per geometric case); see
    `planner.reference.orca_halfplanes_reference` for the same thing written per agent.
    """
    pos, vel, radius, other_pos, other_vel, other_radius, tau, dt, share = _validate_orca_inputs(
        pos_enu_m,
        vel_ref_enu_m_s,
        radius_m,
        other_pos_enu_m,
        other_vel_ref_enu_m_s,
        other_radius_m,
        tau_s,
        dt_s,
        responsibility,
    )
    if len(other_pos) == 0:
        return HalfPlanes.empty()

    px, py, dx, dy = _orca_lines(
        other_pos[:, 0] - pos[0],
        other_pos[:, 1] - pos[1],
        vel[0] - other_vel[:, 0],
        vel[1] - other_vel[:, 1],
        radius + other_radius,
        share,
        vel[0],
        vel[1],
        inv_tau=1.0 / tau,
        inv_dt=1.0 / dt,
    )
    return HalfPlanes._trusted(np.column_stack([px, py]), np.column_stack([dx, dy]))


def _orca_lines(
    rpx: np.ndarray,
    rpy: np.ndarray,
    rvx: np.ndarray,
    rvy: np.ndarray,
    comb_r: np.ndarray,
    share: np.ndarray,
    vx: np.ndarray | float,
    vy: np.ndarray | float,
    *,
    inv_tau: float,
    inv_dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """ORCA lines from relative positions `rp = p_B - p_A` and velocities `rv = v_A - v_B`
    (arrays of one common shape), combined radii, shares and A's reference velocity `v`:
    (point_x, point_y, direction_x, direction_y), each of that shape.

    Every row is evaluated with each case's formula and the right one kept (np.where):
    fewer numpy calls than masked sub-arrays, the same value per row.
    """
    dist_sq = rpx * rpx + rpy * rpy
    comb_r_sq = comb_r * comb_r
    overlap = dist_sq <= comb_r_sq
    # Cut-off disc centre rel_pos / t: t = tau normally, the time step dt when overlapping.
    inv_t = np.where(overlap, inv_dt, inv_tau)
    # w: from the cut-off centre to the relative velocity.
    wx, wy = rvx - inv_t * rpx, rvy - inv_t * rpy
    w_len_sq = wx * wx + wy * wy
    dot1 = wx * rpx + wy * rpy
    # Cut-off circle: w points back toward A and within the cone's half-angle; overlapping
    # pairs always project on their (one-step) disc.
    on_circle = overlap | ((dot1 < 0.0) & (dot1 * dot1 > comb_r_sq * w_len_sq))

    # Circle cases: u = (r / t - |w|) w / |w|, direction perpendicular to w.
    w_len = np.sqrt(w_len_sq)
    degenerate = overlap & (w_len <= _DEGENERATE_W * comb_r * inv_t)
    safe_len = np.where(w_len > 0.0, w_len, 1.0)
    ex, ey = wx / safe_len, wy / safe_len
    if degenerate.any():
        fallback = _overlap_fallback_direction(np.stack([rpx[degenerate], rpy[degenerate]], axis=-1))
        ex[degenerate], ey[degenerate] = fallback[:, 0], fallback[:, 1]
        w_len = np.where(degenerate, 0.0, w_len)
    circle_scale = comb_r * inv_t - w_len

    # Leg cases: the legs are rel_pos rotated by +/- the cone's half-angle (cos = leg/d,
    # sin = r/d); u goes from the relative velocity to its projection on the leg.
    safe_dist_sq = np.where(overlap, 1.0, dist_sq)
    leg = np.sqrt(np.maximum(dist_sq - comb_r_sq, 0.0))
    is_left = (rpx * wy - rpy * wx) > 0.0  # det(rel_pos, w) > 0
    leg_dx = np.where(is_left, rpx * leg - rpy * comb_r, -(rpx * leg + rpy * comb_r)) / safe_dist_sq
    leg_dy = np.where(is_left, rpx * comb_r + rpy * leg, -(-rpx * comb_r + rpy * leg)) / safe_dist_sq
    proj = rvx * leg_dx + rvy * leg_dy

    dx = np.where(on_circle, ey, leg_dx)
    dy = np.where(on_circle, -ex, leg_dy)
    ux = np.where(on_circle, circle_scale * ex, proj * leg_dx - rvx)
    uy = np.where(on_circle, circle_scale * ey, proj * leg_dy - rvy)
    # The line goes through v_A + share * u (the paper's v_A + w/2 for share 1/2).
    return vx + share * ux, vy + share * uy, dx, dy


@dataclass(frozen=True, eq=False)
class HalfPlaneBatch:
    """ORCA half-planes of n agents, each against up to k neighbours (`orca_halfplanes_batch`)."""

    points: np.ndarray
    """(n, k, 2) line points, ENU m/s; NaN in padded slots."""
    directions: np.ndarray
    """(n, k, 2) unit line directions; NaN in padded slots."""
    counts: np.ndarray
    """(n,) int: agent i's lines are the first counts[i] of its row."""

    def for_agent(self, i: int) -> HalfPlanes:
        """Agent i's half-planes, in its neighbour order."""
        c = int(self.counts[i])
        return HalfPlanes._trusted(self.points[i, :c], self.directions[i, :c])


def orca_halfplanes_batch(
    pos_enu_m: object,
    vel_ref_enu_m_s: object,
    radius_m: object,
    neighbours: object,
    *,
    tau_s: float,
    dt_s: float,
    responsibility: object = 0.5,
) -> HalfPlaneBatch:
    """`orca_halfplanes` for every agent of a scene in one numpy pass.

    pos_enu_m: (n, 2); vel_ref_enu_m_s: (n, 2); radius_m: scalar or (n,), > 0.
    neighbours: (n, k) int, row i lists the agents i avoids (never i itself), padded at
    the end with -1 (k may be 0). responsibility: scalar or (n, k) in [0, 1], agent i's
    share toward neighbours[i, j]. Agent i's lines equal
    `orca_halfplanes(pos[i], vel[i], r[i], pos[nb], vel[nb], r[nb], ...)` with `nb` its row.
    """
    pos = _as_array(pos_enu_m, "pos_enu_m", (None, 2))
    n = len(pos)
    vel = _as_array(vel_ref_enu_m_s, "vel_ref_enu_m_s", (n, 2))
    radius = _broadcast_per_other(radius_m, "radius_m", n)
    if n and radius.min() <= 0.0:
        raise PlannerInputError(f"radius_m: must be > 0, got min {radius.min()!r}")
    nb = np.asarray(neighbours)
    if nb.ndim != 2 or nb.shape[0] != n:
        raise PlannerInputError(f"neighbours: expected shape ({n}, k), got {nb.shape}")
    if nb.size and not np.issubdtype(nb.dtype, np.integer):
        raise PlannerInputError(f"neighbours: expected integer indices, got dtype {nb.dtype}")
    nb = nb.astype(np.intp, copy=False)
    k = nb.shape[1]
    valid = nb >= 0
    counts = valid.sum(axis=1)
    if nb.size:
        if nb.max() >= n or nb.min() < -1:
            raise PlannerInputError(f"neighbours: indices must lie in [-1, {n}), got [{nb.min()}, {nb.max()}]")
        if np.any(valid & (nb == np.arange(n)[:, None])):
            raise PlannerInputError("neighbours: an agent lists itself")
        if np.any(valid != (np.arange(k)[None, :] < counts[:, None])):
            raise PlannerInputError("neighbours: -1 padding must come after the valid entries")
    tau = _as_scalar(tau_s, "tau_s", minimum=0.0, strict=True)
    dt = _as_scalar(dt_s, "dt_s", minimum=0.0, strict=True)
    if isinstance(responsibility, (int, float)) and not isinstance(responsibility, bool):
        share = _broadcast_per_other(responsibility, "responsibility", n * k).reshape(n, k)
    else:
        share = _as_array(responsibility, "responsibility", (n, k))
    if share.size and (share[valid].min(initial=0.5) < 0.0 or share[valid].max(initial=0.5) > 1.0):
        raise PlannerInputError("responsibility: must lie in [0, 1]")

    # Padded slots point at the agent itself: a finite (degenerate overlap) line, then NaN.
    other = np.where(valid, nb, np.arange(n)[:, None])
    px, py, dx, dy = _orca_lines(
        pos[other, 0] - pos[:, None, 0],
        pos[other, 1] - pos[:, None, 1],
        vel[:, None, 0] - vel[other, 0],
        vel[:, None, 1] - vel[other, 1],
        radius[:, None] + radius[other],
        share,
        vel[:, None, 0],
        vel[:, None, 1],
        inv_tau=1.0 / tau,
        inv_dt=1.0 / dt,
    )
    points = np.stack([px, py], axis=-1)
    directions = np.stack([dx, dy], axis=-1)
    points[~valid] = np.nan
    directions[~valid] = np.nan
    for array in (points, directions, counts):
        array.setflags(write=False)
    return HalfPlaneBatch(points=points, directions=directions, counts=counts)


def _overlap_fallback_direction(rel_pos: np.ndarray) -> np.ndarray:
    """(k, 2) unit w for the overlap case when the relative velocity sits exactly at the
    centre of the one-step disc (RVO2 would divide by zero there).

    Any direction leaves the disc equally fast; take the one pushing A away from B
    (-rel_pos), which B mirrors, so the pair still separates reciprocally. Coincident agents
    (rel_pos = 0) have no such direction: east is used for both, which keeps the result
    finite but does not separate them; a caller with coincident vehicles must break the tie.
    """
    norm = np.hypot(rel_pos[:, 0], rel_pos[:, 1])
    away = -rel_pos / np.where(norm > 0.0, norm, 1.0)[:, None]
    east = np.broadcast_to(np.array([1.0, 0.0]), rel_pos.shape)
    return np.where((norm > 0.0)[:, None], away, east)


def boundary_halfplanes(
    pos_enu_m: object,
    edge_normals: object,
    edge_offsets: object,
    *,
    dt_s: float,
    max_speed_m_s: float,
    margin_m: float = 0.0,
    return_speed_fraction: float = DEFAULT_RETURN_SPEED_FRACTION,
) -> HalfPlanes:
    """The convex area's n edges as hard velocity constraints, one line per edge, in order.

    The vehicle's centre must be inside the area shrunk by `margin_m` after the coming
    step: `n_k · (p + v dt) <= offset_k - margin`, i.e. `n_k · v <= (offset_k - margin -
    n_k · p) / dt` (full responsibility: the boundary does not move).

    A vehicle already outside the shrunk area (telemetry noise, a margin larger than its
    clearance) would get bounds no velocity in the disc may meet, in particular outside an
    acute corner. Instead it is sent back: with q the closest point of the shrunk area, the
    return velocity `v_r` points at q with speed `min(|q - p| / dt, fraction * max_speed)`,
    and each bound is relaxed to at least `n_k · v_r`. So `v_r` (strictly inside the disc,
    since the fraction is below 1) satisfies every line and the set stays feasible; a vehicle
    that can get back within one step keeps the exact bounds.

    pos_enu_m: (2,). edge_normals: (n, 2) outward unit normals. edge_offsets: (n,), inside iff
    `edge_normals @ p <= edge_offsets` (`planner.area.ConvexArea` fields). dt_s > 0,
    max_speed_m_s >= 0, margin_m >= 0, 0 < return_speed_fraction < 1.
    Raises PlannerInputError when the area shrunk by the margin is empty.
    """
    pos = _as_array(pos_enu_m, "pos_enu_m", (2,))
    normals = _as_array(edge_normals, "edge_normals", (None, 2))
    n = len(normals)
    offsets = _as_array(edge_offsets, "edge_offsets", (n,))
    dt = _as_scalar(dt_s, "dt_s", minimum=0.0, strict=True)
    max_speed = _as_scalar(max_speed_m_s, "max_speed_m_s", minimum=0.0, strict=False)
    margin = _as_scalar(margin_m, "margin_m", minimum=0.0, strict=False)
    fraction = _as_scalar(return_speed_fraction, "return_speed_fraction", minimum=0.0, strict=True)
    if fraction >= 1.0:
        raise PlannerInputError(f"return_speed_fraction: must be < 1, got {fraction!r}")
    if n == 0:
        return HalfPlanes.empty()
    norms = np.hypot(normals[:, 0], normals[:, 1])
    if np.any(np.abs(norms - 1.0) > 1e-6):
        k = int(np.argmax(np.abs(norms - 1.0)))
        raise PlannerInputError(f"edge_normals: row {k} is not a unit vector (norm {norms[k]!r})")
    normals = normals / norms[:, None]

    shrunk_offsets = offsets - margin
    # Line k of n·x <= b in RVO2's convention: direction n rotated +90°, point b n.
    directions = np.column_stack([-normals[:, 1], normals[:, 0]])
    bounds = (shrunk_offsets - normals @ pos) / dt

    if np.any(normals @ pos > shrunk_offsets):
        area_lines = HalfPlanes._trusted(shrunk_offsets[:, None] * normals, directions)
        q = closest_permitted_point(area_lines, pos)
        if q is None:
            raise PlannerInputError(f"margin_m: the area shrunk by {margin!r} m is empty (edges too close)")
        gap = q - pos
        gap_m = float(np.hypot(gap[0], gap[1]))
        if gap_m > 0.0:
            speed = min(gap_m / dt, fraction * max_speed)
            v_return = gap * (speed / gap_m)
            bounds = np.maximum(bounds, normals @ v_return)

    return HalfPlanes._trusted(bounds[:, None] * normals, directions)
