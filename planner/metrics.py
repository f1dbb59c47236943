"""Run metrics: clearance (continuous and sampled), collisions, boundary violations, settling.

Positions come as a trajectory `(n_steps + 1, n_vehicles, 2)` in local ENU metres; between two
step instants every vehicle moves on a straight line (the simulator's `x+ = x + v dt`), so the
closest approach of a pair within a step is that of two linear motions and is computed exactly:
for the relative position `p(s) = p0 + s (p1 - p0)`, `s in [0, 1]`, the minimum of `|p(s)|` is at
`s* = clip(-p0 . d / |d|^2, 0, 1)` with `d = p1 - p0`.

Clearance of a pair is `distance - r_i - r_j`: negative means the discs overlap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from planner.errors import PlannerInputError

if TYPE_CHECKING:
    from planner.area import ConvexArea
    from planner.freespace import FreeSpace

COLLISION_TOL_M = 1e-9
"""A pair collides when its clearance drops below `-COLLISION_TOL_M`."""

BOUNDARY_TOL_M = 1e-9
"""A vehicle violates the boundary when its centre is outside the area by more than this."""

SETTLE_SPEED_M_S = 1e-3
"""Default convergence threshold: every vehicle slower than this ..."""

SETTLE_WINDOW_STEPS = 10
"""... for this many consecutive steps counts as settled."""


def _trajectory(positions_enu_m: ArrayLike) -> NDArray[np.float64]:
    traj = np.asarray(positions_enu_m, dtype=float)
    if traj.ndim == 2:
        traj = traj[None, :, :]
    if traj.ndim != 3 or traj.shape[2] != 2:
        raise PlannerInputError(f"positions_enu_m must have shape (n_steps + 1, n_vehicles, 2), got {traj.shape}")
    if not np.all(np.isfinite(traj)):
        raise PlannerInputError("positions_enu_m contains NaN or infinite values")
    return traj


def _radii(radii_m: ArrayLike, n_vehicles: int) -> NDArray[np.float64]:
    radii = np.asarray(radii_m, dtype=float).reshape(-1)
    if radii.shape != (n_vehicles,):
        raise PlannerInputError(f"radii_m must have shape ({n_vehicles},), got {radii.shape}")
    if np.any(radii < 0) or not np.all(np.isfinite(radii)):
        raise PlannerInputError("radii_m must be finite and non-negative")
    return radii


def pair_indices(n_vehicles: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Index arrays `(i, j)`, `i < j`, of every unordered pair of `n_vehicles` vehicles."""
    return np.triu_indices(n_vehicles, k=1)


def closest_approach_fraction(
    rel_start_m: NDArray[np.float64], rel_displacement_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Fraction `s* in [0, 1]` of a step at which `|rel_start + s * rel_displacement|` is smallest.

    `rel_start_m (..., 2)` is the relative position at the start of the step and
    `rel_displacement_m (..., 2)` its change over the step; both motions are linear, so the
    squared distance is a convex quadratic in `s` and its minimiser is clipped to the step.
    """
    dd = np.einsum("...k,...k->...", rel_displacement_m, rel_displacement_m)
    pd = np.einsum("...k,...k->...", rel_start_m, rel_displacement_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(dd > 0.0, -pd / np.where(dd > 0.0, dd, 1.0), 0.0)
    return np.clip(s, 0.0, 1.0)


def sampled_clearance_m(positions_enu_m: ArrayLike, radii_m: ArrayLike) -> NDArray[np.float64]:
    """Clearance of every pair at every step instant, shape `(n_steps + 1, n_pairs)`.

    Pairs are ordered as `pair_indices(n_vehicles)`.
    """
    traj = _trajectory(positions_enu_m)
    radii = _radii(radii_m, traj.shape[1])
    i, j = pair_indices(traj.shape[1])
    rel = traj[:, j, :] - traj[:, i, :]
    clearance: NDArray[np.float64] = np.linalg.norm(rel, axis=2) - (radii[i] + radii[j])[None, :]
    return clearance


def continuous_clearance_m(positions_enu_m: ArrayLike, radii_m: ArrayLike) -> NDArray[np.float64]:
    """Smallest clearance of every pair within every step, shape `(n_steps, n_pairs)`.

    Exact for straight-line motion between step instants (the closest approach of two linear
    motions, see the module docstring). Pairs are ordered as `pair_indices(n_vehicles)`.
    """
    traj = _trajectory(positions_enu_m)
    radii = _radii(radii_m, traj.shape[1])
    i, j = pair_indices(traj.shape[1])
    rel = traj[:, j, :] - traj[:, i, :]
    start, disp = rel[:-1], rel[1:] - rel[:-1]
    s = closest_approach_fraction(start, disp)
    closest = start + s[..., None] * disp
    clearance: NDArray[np.float64] = np.linalg.norm(closest, axis=2) - (radii[i] + radii[j])[None, :]
    return clearance


def min_clearance_m(positions_enu_m: ArrayLike, radii_m: ArrayLike, *, continuous: bool = True) -> float:
    """Minimum over the run and all pairs of `distance - r_i - r_j` (negative = overlap).

    `continuous=True` measures along each step's straight-line motion; `False` only at the step
    instants (as the paper measures). `inf` when there are fewer than two vehicles. A trajectory
    of a single instant has no motion, so both variants then return the sampled value.
    """
    traj = _trajectory(positions_enu_m)
    if traj.shape[1] < 2:
        return float("inf")
    if continuous and traj.shape[0] >= 2:
        values = continuous_clearance_m(traj, radii_m)
    else:
        values = sampled_clearance_m(traj, radii_m)
    return float(values.min())


def collision_pairs(
    positions_enu_m: ArrayLike, radii_m: ArrayLike, *, tol_m: float = COLLISION_TOL_M
) -> list[tuple[int, int]]:
    """Pairs `(i, j)`, `i < j`, that ever overlap by more than `tol_m`, measured continuously.

    The start instant counts too, so a run that starts overlapping reports that pair.
    """
    traj = _trajectory(positions_enu_m)
    if traj.shape[1] < 2:
        return []
    hit = sampled_clearance_m(traj, radii_m).min(axis=0) < -tol_m
    if traj.shape[0] >= 2:
        hit |= continuous_clearance_m(traj, radii_m).min(axis=0) < -tol_m
    i, j = pair_indices(traj.shape[1])
    return [(int(a), int(b)) for a, b in zip(i[hit], j[hit])]


def boundary_excess_m(
    positions_enu_m: ArrayLike, edge_normals: ArrayLike, edge_offsets: ArrayLike
) -> NDArray[np.float64]:
    """How far each centre lies outside a convex area, `(...)` (negative or zero inside).

    The area is `{p : edge_normals @ p <= edge_offsets}` (outward unit normals `(m, 2)`, offsets
    `(m,)`), so the largest signed distance to an edge line is the distance outside. A convex
    area and straight-line motion mean a step whose end points are inside stays inside, so
    checking the step instants is exact.
    """
    pts = np.asarray(positions_enu_m, dtype=float)
    normals = np.asarray(edge_normals, dtype=float)
    offsets = np.asarray(edge_offsets, dtype=float)
    outside: NDArray[np.float64] = (pts @ normals.T - offsets).max(axis=-1)
    return outside


def boundary_violations(positions_enu_m: ArrayLike, area: ConvexArea, *, tol_m: float = BOUNDARY_TOL_M) -> int:
    """Number of vehicle-steps (all instants, start included) with the centre outside by > `tol_m`.

    `positions_enu_m (n_steps + 1, n_vehicles, 2)` or `(n_vehicles, 2)`.
    """
    traj = _trajectory(positions_enu_m)
    excess = boundary_excess_m(traj, area.edge_normals, area.edge_offsets)
    return int(np.count_nonzero(excess > tol_m))


def zone_clearance_m(positions_enu_m: ArrayLike, radii_m: ArrayLike, free_space: FreeSpace) -> NDArray[np.float64]:
    """Continuous clearance of every disc to the free space's boundary (the zones and F's outer
    ring), metres: `(n_steps, n_vehicles)` for a trajectory (each step's straight segment, the
    minimum over the whole segment), `(1, n_vehicles)` for a single instant `(n_vehicles, 2)`.

    `distance(segment, boundary of F) - r` when the segment lies in F, `-r - distance(segment, F)`
    when it does not (negative either way; a segment crossing a zone gets -r). Exact for
    straight-line motion: shapely computes the segment's distance to the polygonal boundary.
    """
    traj = _trajectory(positions_enu_m)
    radii = _radii(radii_m, traj.shape[1])
    if traj.shape[0] == 1:
        starts, ends = traj[0], traj[0]
    else:
        starts, ends = traj[:-1].reshape(-1, 2), traj[1:].reshape(-1, 2)
    same = np.all(starts == ends, axis=1)
    geoms = np.empty(len(starts), dtype=object)
    if (~same).any():
        geoms[~same] = shapely.linestrings(np.stack([starts[~same], ends[~same]], axis=1))
    if same.any():
        geoms[same] = shapely.points(starts[same])
    poly = free_space.polygon
    inside = shapely.covers(poly, geoms)
    to_boundary = shapely.distance(poly.boundary, geoms)
    outside = shapely.distance(poly, geoms)
    r = np.tile(radii, len(starts) // len(radii))
    clearance: NDArray[np.float64] = np.where(inside, to_boundary - r, -r - outside)
    return clearance.reshape(-1, traj.shape[1])


def zone_violations(
    positions_enu_m: ArrayLike, radii_m: ArrayLike, free_space: FreeSpace, *, tol_m: float = BOUNDARY_TOL_M
) -> int:
    """Number of vehicle-steps in which a disc enters a zone or leaves F, continuously (the
    whole straight segment between two instants), beyond `tol_m`; plus vehicles whose disc is
    not in F at the first instant. `positions_enu_m (n_steps + 1, n_vehicles, 2)` or `(n_vehicles, 2)`."""
    traj = _trajectory(positions_enu_m)
    first = zone_clearance_m(traj[:1], radii_m, free_space)
    count = int(np.count_nonzero(first < -tol_m))
    if traj.shape[0] > 1:
        count += int(np.count_nonzero(zone_clearance_m(traj, radii_m, free_space) < -tol_m))
    return count


def settle_step(
    velocities_enu_m_s: ArrayLike,
    *,
    speed_threshold_m_s: float = SETTLE_SPEED_M_S,
    window_steps: int = SETTLE_WINDOW_STEPS,
) -> int | None:
    """First step from which every vehicle stays slower than the threshold, or None.

    `velocities_enu_m_s (n_steps, n_vehicles, 2)`: row `k` is the velocity flown during step
    `k + 1` (from instant `k` to `k + 1`). The run has settled when the calm tail (every speed
    below `speed_threshold_m_s` until the end) is at least `window_steps` long; the returned
    value is the number of steps flown before that tail began.
    """
    vel = np.asarray(velocities_enu_m_s, dtype=float)
    if vel.ndim != 3 or vel.shape[2] != 2:
        raise PlannerInputError(f"velocities_enu_m_s must have shape (n_steps, n_vehicles, 2), got {vel.shape}")
    if window_steps < 1:
        raise PlannerInputError(f"window_steps must be at least 1, got {window_steps}")
    if vel.shape[0] == 0:
        return None
    calm = (np.linalg.norm(vel, axis=2) < speed_threshold_m_s).all(axis=1)
    moving = np.flatnonzero(~calm)
    first_calm = int(moving[-1]) + 1 if moving.size else 0
    if vel.shape[0] - first_calm < window_steps:
        return None
    return first_calm


@dataclass(frozen=True)
class SettleState:
    """Where the settle criterion with hysteresis stands after some steps (`settle_update`)."""

    calm_steps: int = 0
    """Consecutive steps, up to now, in which every speed stayed below the threshold in force."""
    settled: bool = False
    """The criterion holds: `window_steps` calm steps below the entry threshold were seen and no
    speed has reached the exit threshold since."""


def settle_update(
    state: SettleState,
    speeds_m_s: ArrayLike,
    *,
    enter_speed_m_s: float = SETTLE_SPEED_M_S,
    leave_speed_m_s: float | None = None,
    window_steps: int = SETTLE_WINDOW_STEPS,
) -> SettleState:
    """One step of the settle criterion, with hysteresis against noisy speeds: the next state.

    `speeds_m_s (n_vehicles,)`: this step's speeds (commanded or flown), m/s. Not settled yet, a
    step is calm when every speed is below `enter_speed_m_s`, and `window_steps` calm steps in a
    row settle the swarms (the offline criterion of `settle_step`). Once settled, the swarms stay
    settled until some speed reaches `leave_speed_m_s` (>= the entry threshold; None: the same,
    i.e. no hysteresis), so that noise around the entry threshold does not toggle the state.
    Leaving resets the count. Pure: the caller keeps the state (a flight loop, a simulator).
    """
    leave = enter_speed_m_s if leave_speed_m_s is None else float(leave_speed_m_s)
    if not (np.isfinite(enter_speed_m_s) and enter_speed_m_s > 0.0):
        raise PlannerInputError(f"enter_speed_m_s must be positive, got {enter_speed_m_s}")
    if not (np.isfinite(leave) and leave >= enter_speed_m_s):
        raise PlannerInputError(
            f"leave_speed_m_s must be >= enter_speed_m_s ({enter_speed_m_s}), got {leave_speed_m_s}"
        )
    if window_steps < 1:
        raise PlannerInputError(f"window_steps must be at least 1, got {window_steps}")
    speeds = np.asarray(speeds_m_s, dtype=float).reshape(-1)
    if not np.all(np.isfinite(speeds)):
        raise PlannerInputError("speeds_m_s contains NaN or infinite values")
    fastest = float(speeds.max()) if speeds.size else 0.0
    if state.settled:
        if fastest < leave:
            return SettleState(calm_steps=state.calm_steps + 1, settled=True)
        return SettleState(calm_steps=0, settled=False)
    calm_steps = state.calm_steps + 1 if fastest < enter_speed_m_s else 0
    return SettleState(calm_steps=calm_steps, settled=calm_steps >= window_steps)


def settle_step_hysteresis(
    velocities_enu_m_s: ArrayLike,
    *,
    enter_speed_m_s: float = SETTLE_SPEED_M_S,
    leave_speed_m_s: float | None = None,
    window_steps: int = SETTLE_WINDOW_STEPS,
) -> int | None:
    """`settle_step` with `settle_update`'s hysteresis: steps flown before the calm window that
    settled the run for good (settled at the end), or None.

    `velocities_enu_m_s (n_steps, n_vehicles, 2)` as `settle_step`. With `leave_speed_m_s` None
    (or equal to the entry threshold) this is `settle_step` exactly.
    """
    vel = np.asarray(velocities_enu_m_s, dtype=float)
    if vel.ndim != 3 or vel.shape[2] != 2:
        raise PlannerInputError(f"velocities_enu_m_s must have shape (n_steps, n_vehicles, 2), got {vel.shape}")
    state = SettleState()
    began: int | None = None
    for k, speeds in enumerate(np.linalg.norm(vel, axis=2)):
        was_settled = state.settled
        state = settle_update(
            state,
            speeds,
            enter_speed_m_s=enter_speed_m_s,
            leave_speed_m_s=leave_speed_m_s,
            window_steps=window_steps,
        )
        if state.settled and not was_settled:
            began = k + 1 - window_steps
    return began if state.settled else None


def max_centroid_distance_m(positions_enu_m: ArrayLike, centroids_enu_m: ArrayLike) -> float:
    """Largest distance between a vehicle and the centroid of its cell, `(n, 2)` each."""
    pos = np.asarray(positions_enu_m, dtype=float).reshape(-1, 2)
    cms = np.asarray(centroids_enu_m, dtype=float).reshape(-1, 2)
    if pos.shape != cms.shape:
        raise PlannerInputError(f"shapes differ: positions {pos.shape}, centroids {cms.shape}")
    if pos.shape[0] == 0:
        return 0.0
    return float(np.linalg.norm(pos - cms, axis=1).max())
