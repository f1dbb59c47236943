"""The planner's test oracles: each stage written plainly, per vehicle, as the paper states it,
for the fast paths to be checked against (to 1e-9 in `tests/planner`). Nothing in production
calls them.

- `tessellate_reference`: every bounded Voronoi cell clipped on its own by each other
  generator's bisector (`planner.voronoi.tessellate` computes all cells at once);
- `orca_halfplanes_reference`: ORCA's lines agent by agent (`planner.orca.orca_halfplanes_batch`
  and the compiled `planner.fast_orca` compute them for all agents at once);
- `plan_step_reference`: Algorithm 1's loop per vehicle, all-pairs safety pass
  (`planner.algorithm.plan_step`, `planner.fast_step.StepPlanner`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.algorithm import _noncooperative_of, _obstacles_of, lloyd_velocity, path_clearance_m
from planner.area import ConvexArea
from planner.deadlock import blocked_vehicles, holding_vehicles, sidestep_objectives
from planner.density import Density
from planner.freecells import FreeTessellation, tessellate_free
from planner.freepath import free_waypoints, roadmap, zone_limit
from planner.freespace import FreeSpace
from planner.linear_program import HalfPlanes, LPResult, solve_velocity
from planner.obstacles import obstacle_halfplanes
from planner.orca import (
    _DEGENERATE_W,
    _overlap_fallback_direction,
    _validate_orca_inputs,
    boundary_halfplanes,
    orca_halfplanes,
)
from planner.params import (
    OWN_SWARM_RESPONSIBILITY,
    AvoidanceParams,
    NonCooperative,
    StepResult,
    SwarmParams,
    _contact_radii,
    _orca_radii,
    _resolves_deadlocks,
    _runs_pass,
    _view_gains,
    clearance_floor_m,
    lloyd_deadband_m,
    planner_groups,
)
from planner.safety import safety_pass
from planner.scene import _plan_indices, _scene
from planner.step_lps import _boundary_can_bind
from planner.voronoi import (
    DEFAULT_COINCIDENT_TOL_M,
    Tessellation,
    _assemble,
    _clip_polygon,
    _representatives,
    _validated_area,
    _validated_density,
    _validated_positions,
    _validated_tol,
    tessellate,
)


def tessellate_reference(
    positions_enu_m: ArrayLike,
    area: ConvexArea,
    density: Density | None = None,
    *,
    coincident_tol_m: float = DEFAULT_COINCIDENT_TOL_M,
) -> Tessellation:
    """The plain O(n^2) tessellation: each cell is the area clipped by every other generator's bisector.

    Same conventions as `tessellate`; for tests and as the obviously-correct definition.
    """
    x = _validated_positions(positions_enu_m)
    area = _validated_area(area)
    density = _validated_density(density)
    rep = _representatives(x, _validated_tol(coincident_tol_m))
    uniq = np.flatnonzero(rep == np.arange(len(x)))
    origin = area.centroid_enu_m
    g = x[uniq] - origin
    polys = []
    for i in range(len(g)):
        poly = area.vertices_enu_m - origin
        for j in range(len(g)):
            if j == i or len(poly) == 0:
                continue
            normal = g[j] - g[i]
            poly = _clip_polygon(poly, normal, float(normal @ (0.5 * (g[i] + g[j]))))
        polys.append(poly if len(poly) >= 3 else np.zeros((0, 2)))
    counts = np.array([len(p) for p in polys], dtype=np.int64)
    indptr = np.concatenate([[0], np.cumsum(counts)])
    vertices = np.concatenate(polys) + origin
    return _assemble(x, rep, uniq, vertices, indptr, density)


def orca_halfplanes_reference(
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
    """The same half-planes as `orca_halfplanes`, one agent at a time in plain floats,
    following RVO2's control flow line by line; for tests of the vectorised version."""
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
    points, directions = [], []
    inv_tau = 1.0 / tau
    for k in range(len(other_pos)):
        rpx, rpy = float(other_pos[k, 0] - pos[0]), float(other_pos[k, 1] - pos[1])
        rvx, rvy = float(vel[0] - other_vel[k, 0]), float(vel[1] - other_vel[k, 1])
        dist_sq = rpx * rpx + rpy * rpy
        r = radius + float(other_radius[k])
        r_sq = r * r
        if dist_sq > r_sq:
            wx, wy = rvx - inv_tau * rpx, rvy - inv_tau * rpy
            w_len_sq = wx * wx + wy * wy
            dot1 = wx * rpx + wy * rpy
            if dot1 < 0.0 and dot1 * dot1 > r_sq * w_len_sq:
                # Cut-off circle.
                w_len = math.sqrt(w_len_sq)
                ux, uy = wx / w_len, wy / w_len
                dx, dy = uy, -ux
                scale = r * inv_tau - w_len
                ux, uy = scale * ux, scale * uy
            else:
                leg = math.sqrt(dist_sq - r_sq)
                if rpx * wy - rpy * wx > 0.0:
                    # Left leg.
                    dx = (rpx * leg - rpy * r) / dist_sq
                    dy = (rpx * r + rpy * leg) / dist_sq
                else:
                    # Right leg.
                    dx = -(rpx * leg + rpy * r) / dist_sq
                    dy = -(-rpx * r + rpy * leg) / dist_sq
                proj = rvx * dx + rvy * dy
                ux, uy = proj * dx - rvx, proj * dy - rvy
        else:
            # Overlap: the cut-off disc of one time step.
            inv_dt = 1.0 / dt
            wx, wy = rvx - inv_dt * rpx, rvy - inv_dt * rpy
            w_len = math.hypot(wx, wy)
            if w_len <= _DEGENERATE_W * r * inv_dt:
                fx, fy = _overlap_fallback_direction(np.array([[rpx, rpy]]))[0]
                ex, ey, w_len = float(fx), float(fy), 0.0
            else:
                ex, ey = wx / w_len, wy / w_len
            dx, dy = ey, -ex
            scale = r * inv_dt - w_len
            ux, uy = scale * ex, scale * ey
        s = float(share[k])
        points.append((float(vel[0]) + s * ux, float(vel[1]) + s * uy))
        directions.append((dx, dy))
    if not points:
        return HalfPlanes.empty()
    return HalfPlanes(np.array(points), np.array(directions))  # validated: independent path


def plan_step_reference(
    positions_enu_m: Sequence[ArrayLike],
    velocities_enu_m_s: Sequence[ArrayLike],
    swarms: Sequence[SwarmParams],
    area: ConvexArea,
    *,
    density: Density,
    params: AvoidanceParams,
    plan_for: Sequence[int | str] | None = None,
    free_space: FreeSpace | None = None,
    noncooperative: NonCooperative | None = None,
) -> StepResult:
    """Algorithm 1 written line by line for each vehicle, tessellations recomputed in the loop.

    Slow on purpose: the oracle `plan_step` is tested against. Vehicle `(i, j)` (vehicle i of
    swarm j) runs lines 1-17 itself, one half-plane at a time, and hands its half-planes to the LP
    nearest vehicle first (the module docstring's constraint order); "safe" mode then applies the same
    radius buffer and safety pass as `plan_step` (the pass is not part of the paper). In "safe"
    mode a planner swarm also runs the loop for the other swarms' vehicles, with its own view of
    the gains, exactly as `plan_step` documents. `free_space` as in `plan_step`: lines 3-5 and
    8-10 take the free cells and the free path's next point, the hard lines are the obstacles'.
    `noncooperative` as in `plan_step` (`planner.params.NonCooperative`), read vehicle by
    vehicle: such a vehicle runs no loop of its own, flies its given velocity, and the loop of
    every other vehicle takes the whole of the avoidance toward it, over its horizon, around its
    disc grown by its margin; the safety pass leaves it unscaled (`uncontrolled`).
    """
    scene = _scene(positions_enu_m, velocities_enu_m_s, swarms)
    # The same input errors as plan_step (counts; no non-cooperative vehicle in a planned
    # swarm); below, each vehicle's flag and margin are read from `noncooperative` itself.
    planners = _plan_indices(plan_for, swarms)
    _noncooperative_of(noncooperative, scene, planners, swarms)

    def is_noncooperative(i: int, j: int) -> bool:
        """Vehicle i of swarm j is taken to fly its given velocity and react to nobody."""
        return noncooperative is not None and bool(noncooperative.flags[j][i])

    def extra_radius_m(i: int, j: int) -> float:
        """Vehicle (i, j)'s non-cooperative margin, m (0 for a cooperating vehicle)."""
        return float(noncooperative.margin_m[j][i]) if noncooperative is not None and is_noncooperative(i, j) else 0.0

    # ORCA's horizon toward a non-cooperative vehicle (never shorter than the reciprocal one).
    tau_noncoop_s = params.tau_s if noncooperative is None else max(params.tau_s, noncooperative.horizon_s)
    obstacles = None if free_space is None else _obstacles_of(free_space)
    path_radius = _orca_radii(swarms, params) if params.enabled else _contact_radii(swarms)

    def cell_target(
        x_swarm: NDArray[np.float64], s: int, i: int
    ) -> tuple[Tessellation | FreeTessellation, NDArray[np.float64], NDArray[np.float64]]:
        """Lines 3-4 (and 8-9): swarm s's tessellation, vehicle i's centroid and goal."""
        if free_space is None:
            tess = tessellate(x_swarm, area, density)
            cm = np.asarray(tess.centroids_enu_m)[i]
            return tess, cm, cm
        free_tess = tessellate_free(x_swarm, area, free_space, density, compiled=False)  # the definition
        goals = free_waypoints(x_swarm, free_tess, roadmap(free_space, path_clearance_m(path_radius[s])))[1]
        return free_tess, np.asarray(free_tess.centroids_enu_m)[i], goals[i]

    n_swarms = len(swarms)
    X = scene.positions  # line 1: X <- update(X), as given
    orca_radius = _orca_radii(swarms, params)
    contact = _contact_radii(swarms)

    def desired_velocity(
        goal: NDArray[np.float64], cm: NDArray[np.float64], x: NDArray[np.float64], c: float, s: int
    ) -> NDArray[np.float64]:  # line 5 / line 10
        u: NDArray[np.float64] = lloyd_velocity(
            x[None, :],
            cm[None, :],
            goals_enu_m=goal[None, :],
            gain=c,
            max_speed_m_s=swarms[s].max_speed_m_s,
            deadband_m=lloyd_deadband_m(params, swarms[s]),
        )[0]
        return u

    def algorithm_1(i: int, j: int, gains: Sequence[float], objective: NDArray[np.float64] | None = None) -> LPResult:
        x_ij = X[j][i]  # line 2
        _, cm_ij, goal_ij = cell_target(X[j], j, i)  # lines 3-4
        v_pref = desired_velocity(goal_ij, cm_ij, x_ij, gains[j], j)  # line 5
        v_ref = v_pref if params.reference == "preferred" else scene.velocities[j][i]
        planes: list[HalfPlanes] = []
        n_hard = 0
        if obstacles is not None:
            hard = obstacle_halfplanes(
                x_ij,
                v_ref,
                orca_radius[j],
                obstacles,
                tau_obst_s=params.obstacle_horizon_s,
                max_speed_m_s=swarms[j].max_speed_m_s,
            )
            planes.append(hard)
            n_hard = len(hard.points)
        elif params.boundary and _boundary_can_bind(x_ij, area, swarms[j], params):
            hard = boundary_halfplanes(
                x_ij,
                area.edge_normals,
                area.edge_offsets,
                dt_s=params.edge_horizon_s,
                max_speed_m_s=swarms[j].max_speed_m_s,
                margin_m=0.0,
            )
            planes.append(hard)
            n_hard = len(hard.points)
        vehicle_planes: list[HalfPlanes] = []
        centre_dist_sq: list[float] = []
        for l in range(n_swarms):  # line 6
            for k in range(X[l].shape[0]):  # line 7
                if (k, l) == (i, j):
                    continue
                if is_noncooperative(k, l):
                    # Not estimated by line 10: it flies what it is seen to fly, avoids nobody,
                    # so (i, j) takes the whole avoidance over the longer horizon, its disc grown.
                    other_ref = scene.velocities[l][k]
                    share, tau_s = 1.0, tau_noncoop_s
                else:
                    _, cm_kl, goal_kl = cell_target(X[l], l, k)  # lines 8-9
                    v_hat = desired_velocity(goal_kl, cm_kl, X[l][k], gains[l], l)  # line 10
                    other_ref = v_hat if params.reference == "preferred" else scene.velocities[l][k]
                    share = OWN_SWARM_RESPONSIBILITY if l == j else params.foreign_responsibility
                    tau_s = params.tau_s
                d = X[l][k] - x_ij
                centre_dist_sq.append(float(d[0] * d[0] + d[1] * d[1]))
                vehicle_planes.append(  # lines 11-12: VO and its ORCA half-plane
                    orca_halfplanes(
                        x_ij,
                        v_ref,
                        orca_radius[j],
                        X[l][k][None, :],
                        other_ref[None, :],
                        np.array([orca_radius[l] + extra_radius_m(k, l)]),
                        tau_s=tau_s,
                        dt_s=params.dt_s,
                        responsibility=np.array([share]),
                    )
                )
        # The intersection (line 14) is order-free; the LP sees the vehicles nearest first, ties
        # in loop order (the module docstring's constraint order).
        planes.extend(vehicle_planes[q] for q in np.argsort(centre_dist_sq, kind="stable"))
        # lines 14, 16, 17: intersect with the speed disc and pick the closest to v_pref.
        # The deadlock resolution's sidestep: the same half-planes, another objective.
        target = v_pref if objective is None else objective
        return solve_velocity(HalfPlanes.concatenate(*planes), target, swarms[j].max_speed_m_s, n_hard=n_hard)

    own_prefs = []
    centroids = []
    goals = []
    tessellations = []
    for s in range(n_swarms):
        per = [cell_target(X[s], s, i) for i in range(X[s].shape[0])]
        tessellations.append(per[0][0])
        centroids.append(np.array([p[1] for p in per], dtype=float))
        goals.append(np.array([p[2] for p in per], dtype=float))
        own_prefs.append(
            np.array(
                [
                    desired_velocity(goals[s][i], centroids[s][i], X[s][i], swarms[s].gain, s)
                    for i in range(X[s].shape[0])
                ]
            )
        )

    none: list[NDArray[Any] | None] = [None] * n_swarms
    vel, lp_vel, infeas, viol, lim, stop, side, held = (list(none) for _ in range(8))
    zoned = list(none)
    fallback = False
    for p in planners:
        if not params.enabled:
            v = own_prefs[p].copy()
            zoned[p] = np.zeros(len(v), dtype=bool)
            vel[p], lp_vel[p] = v, v.copy()
            infeas[p] = np.zeros(len(v), dtype=bool)
            viol[p] = np.zeros(len(v))
            lim[p] = np.zeros(len(v), dtype=bool)
            stop[p] = np.zeros(len(v), dtype=bool)
            side[p] = np.zeros(len(v), dtype=bool)
            held[p] = np.zeros(len(v), dtype=bool)
            continue
        gains = _view_gains(p, swarms, params)
        who = range(n_swarms) if _runs_pass(params) else [p]
        # A non-cooperative vehicle runs no loop: nothing here decides what it flies.
        results = {
            (i, j): algorithm_1(i, j, gains) for j in who for i in range(X[j].shape[0]) if not is_noncooperative(i, j)
        }
        keys = [(i, j) for j in range(n_swarms) for i in range(X[j].shape[0])]
        noncoop_all = np.array([is_noncooperative(i, j) for (i, j) in keys])
        margin_all = np.array([extra_radius_m(i, j) for (i, j) in keys])
        hold_all = np.zeros(len(keys), dtype=bool)
        side_all = np.zeros(len(keys), dtype=bool)
        if _resolves_deadlocks(params):
            # planner.deadlock on this planner's view: every vehicle's LP (safe mode) is known.
            view_pref = np.array(
                [
                    scene.velocities[j][i]  # its "preference" is what it is seen to fly
                    if is_noncooperative(i, j)
                    else desired_velocity(goals[j][i], centroids[j][i], X[j][i], gains[j], j)
                    for (i, j) in keys
                ]
            )
            rule = params.deadlock_rule
            lp_now = np.array([results[key].velocity_enu_m_s if key in results else np.zeros(2) for key in keys])
            is_target = np.array([key in results for key in keys])
            blocked = blocked_vehicles(view_pref, lp_now, rule=rule) & is_target
            side_all, objective = sidestep_objectives(
                scene.pos_all,
                view_pref,
                np.concatenate(goals),
                blocked,
                orca_radius[scene.swarm_of] + margin_all,
                tau_s=params.tau_s,
                rule=rule,
            )
            for q in np.flatnonzero(side_all):
                results[keys[q]] = algorithm_1(*keys[q], gains, objective=objective[q])
            lp_now = np.array([results[key].velocity_enu_m_s if key in results else np.zeros(2) for key in keys])
            hold_all = holding_vehicles(lp_now, view_pref, blocked, tau_s=params.tau_s, rule=rule)

        def lp_velocity(i: int, j: int) -> NDArray[np.float64]:
            if is_noncooperative(i, j):
                given: NDArray[np.float64] = scene.velocities[j][i]
                return given
            k = int(scene.offsets[j]) + i
            return np.zeros(2) if hold_all[k] else results[(i, j)].velocity_enu_m_s

        limit_zones = free_space is not None and params.mode == "safe"
        zoned[p] = np.zeros(X[p].shape[0], dtype=bool)  # as plan_step: no zone limit, none limited
        sl = slice(scene.offsets[p], scene.offsets[p + 1])
        if _runs_pass(params):
            lp_all = np.array([lp_velocity(i, j) for (i, j) in keys])
            # As plan_step: the disc's step kept in F, then the pairs' pass.
            if limit_zones and free_space is not None:
                lp_all, zoned_all = zone_limit(
                    scene.pos_all, lp_all, contact[scene.swarm_of] + margin_all, free_space, dt_s=params.dt_s
                )
                # Nor does the zone limit change what a non-cooperative vehicle flies.
                lp_all[noncoop_all] = scene.vel_all[noncoop_all]
                zoned_all[noncoop_all] = False
                zoned[p] = zoned_all[sl].copy()
            view_of = planner_groups(swarms, params)
            safe = safety_pass(
                scene.pos_all,
                lp_all,
                contact[scene.swarm_of] + margin_all,
                dt_s=params.dt_s,
                min_clearance_m=clearance_floor_m(swarms, params),
                pairs="all",
                groups=None if view_of is None else view_of[scene.swarm_of],
                uncontrolled=noncoop_all if noncoop_all.any() else None,
            )
            fallback = fallback or safe.fallback
            v_final, l_mask, s_mask = safe.velocities_enu_m_s[sl], safe.limited[sl], safe.stopped[sl]
        else:
            v_final = np.array([lp_velocity(i, p) for i in range(X[p].shape[0])])
            if limit_zones and free_space is not None:
                v_final, zoned[p] = zone_limit(X[p], v_final, contact[p], free_space, dt_s=params.dt_s)
            l_mask = s_mask = np.zeros(X[p].shape[0], dtype=bool)
        vel[p] = np.array(v_final)
        lp_vel[p] = np.array([lp_velocity(i, p) for i in range(X[p].shape[0])])
        own = slice(scene.offsets[p], scene.offsets[p + 1])
        side[p], held[p] = side_all[own].copy(), hold_all[own].copy()
        infeas[p] = np.array([not results[(i, p)].feasible for i in range(X[p].shape[0])])
        viol[p] = np.array([results[(i, p)].max_violation_m_s for i in range(X[p].shape[0])])
        lim[p], stop[p] = np.array(l_mask), np.array(s_mask)

    extra: dict[str, tuple[Any, ...]] = (
        {} if free_space is None else {"waypoints_enu_m": tuple(goals), "zone_limited": tuple(zoned)}
    )
    return StepResult(
        planned=tuple(s in planners for s in range(n_swarms)),
        velocities_enu_m_s=tuple(vel),
        lp_velocities_enu_m_s=tuple(lp_vel),
        preferred_enu_m_s=tuple(own_prefs),
        centroids_enu_m=tuple(centroids),
        tessellations=tuple(tessellations),
        infeasible=tuple(infeas),
        max_violation_m_s=tuple(viol),
        safety_limited=tuple(lim),
        safety_stopped=tuple(stop),
        safety_fallback=fallback,
        sidestepped=tuple(side),
        held=tuple(held),
        **extra,
    )
