"""The vehicles' LPs of one planner step (`planner.algorithm.plan_step`), for one view of the gains.

- `_vehicle_lp` / `_reference_lps`: the reference path, one vehicle at a time against all
  others (with a free space, RVO2's obstacle lines instead of the area edges);
- `_fast_lps`: every target vehicle's LP in one compiled call (`planner.fast_orca`), each
  vehicle over its neighbour table's row;
- `_free_fast_lps`: with a free space, every target's obstacle lines and LP in one compiled
  call (`planner.fast_obstacles`), each vehicle over its neighbour table's row;
- `_resolve_deadlocks`: `planner.deadlock`'s head-on sidestep and stand-off hold on one view's LPs.

Constraint order (the definition all paths share; `planner.algorithm`'s module docstring): the
area edges first (hard lines, RVO2's obstacle lines), then the other vehicles by increasing
centre distance, ties by increasing flat index (swarm by swarm).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, TypeAlias

import numpy as np
from numpy.typing import NDArray

from planner.deadlock import blocked_vehicles, holding_vehicles, sidestep_objectives
from planner.fast_obstacles import free_lps_fast
from planner.fast_orca import orca_velocities_fast, pair_responsibility
from planner.neighbours import neighbour_limits, neighbour_table
from planner.obstacles import Obstacles, obstacle_halfplanes
from planner.orca import (
    HalfPlanes,
    boundary_halfplanes,
    orca_halfplanes,
    solve_velocity,
)
from planner.params import OWN_SWARM_RESPONSIBILITY, AvoidanceParams, SwarmParams
from planner.scene import _Scene

if TYPE_CHECKING:
    from planner.area import ConvexArea
    from planner.linear_program import LPResult


def _by_distance(pos_k: NDArray[np.float64], pos_others: NDArray[np.float64]) -> NDArray[np.intp]:
    """Order of `pos_others (m, 2)` by increasing distance to `pos_k`, ties by position in the
    array (the module docstring's constraint order; the same squared distance as the grid)."""
    d = pos_others - pos_k
    return np.argsort(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1], kind="stable")


# --- the LP of one vehicle ----------------------------------------------------------------


def _boundary_can_bind(
    pos_enu_m: NDArray[np.float64], area: ConvexArea, swarm: SwarmParams, params: AvoidanceParams
) -> bool:
    """Whether any area edge can constrain a velocity of the max-speed disc in the coming step.

    A vehicle farther than `max_speed * h` (h the edge horizon) from every edge stays inside
    whatever velocity of the disc it picks, so its edge lines are redundant (they cut nothing
    off the disc) and are left out: the LP's permitted set is the same, only cheaper to build.
    The small factor keeps lines that are tangent to the disc up to rounding.
    """
    reach_m = swarm.max_speed_m_s * params.edge_horizon_s
    return bool(area.boundary_distance_m(pos_enu_m) <= reach_m * (1.0 + 1e-9) + 1e-12)


def _vehicle_lp(
    k: int,
    *,
    scene: _Scene,
    vel_ref_all: NDArray[np.float64],
    pref_k: NDArray[np.float64],
    radius_of: NDArray[np.float64],
    swarms: Sequence[SwarmParams],
    area: ConvexArea,
    params: AvoidanceParams,
    obstacles: Obstacles | None = None,
) -> LPResult:
    """Half-planes of vehicle `k` (flat index) against all others and the area, then the LP.

    Constraint order: the area edges first (hard, RVO2's obstacle lines), then the other
    vehicles by increasing distance (the module docstring). With `obstacles` (a free space),
    RVO2's obstacle lines for the zones and F's outer ring replace the area edges, always hard.
    """
    s = int(scene.swarm_of[k])
    swarm = swarms[s]
    parts: list[HalfPlanes] = []
    n_hard = 0
    if obstacles is not None:
        hard = obstacle_halfplanes(
            scene.pos_all[k],
            vel_ref_all[k],
            radius_of[k],
            obstacles,
            tau_obst_s=params.obstacle_horizon_s,
            max_speed_m_s=swarm.max_speed_m_s,
        )
        parts.append(hard)
        n_hard = len(hard.points)
    elif params.boundary and _boundary_can_bind(scene.pos_all[k], area, swarm, params):
        hard = boundary_halfplanes(
            scene.pos_all[k],
            area.edge_normals,
            area.edge_offsets,
            dt_s=params.edge_horizon_s,
            max_speed_m_s=swarm.max_speed_m_s,
            margin_m=0.0,
        )
        parts.append(hard)
        n_hard = len(hard.points)
    others = np.flatnonzero(np.arange(scene.pos_all.shape[0]) != k)
    others = others[_by_distance(scene.pos_all[k], scene.pos_all[others])]
    if others.size:
        share = np.where(scene.swarm_of[others] == s, OWN_SWARM_RESPONSIBILITY, params.foreign_responsibility)
        lines = orca_halfplanes(
            scene.pos_all[k],
            vel_ref_all[k],
            radius_of[k],
            scene.pos_all[others],
            vel_ref_all[others],
            radius_of[others],
            tau_s=params.tau_s,
            dt_s=params.dt_s,
            responsibility=share,
        )
        if scene.noncoop is not None and np.any(scene.noncoop[others]):
            # Toward a non-cooperative vehicle: the whole avoidance, over its own horizon; the
            # rows keep the distance order.
            nc = scene.noncoop[others]
            far = orca_halfplanes(
                scene.pos_all[k],
                vel_ref_all[k],
                radius_of[k],
                scene.pos_all[others],
                vel_ref_all[others],
                radius_of[others],
                tau_s=max(params.tau_s, scene.noncoop_horizon_s),
                dt_s=params.dt_s,
                responsibility=1.0,
            )
            lines = HalfPlanes._trusted(
                np.where(nc[:, None], far.points, lines.points),
                np.where(nc[:, None], far.directions, lines.directions),
            )
        parts.append(lines)
    return solve_velocity(HalfPlanes.concatenate(*parts), pref_k, swarm.max_speed_m_s, n_hard=n_hard)


# --- deadlock resolution (planner.deadlock) -------------------------------------------------


_LPResults: TypeAlias = tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]
"""One view's LP velocities `(n, 2)`, infeasible `(n,)` and largest violations `(n,)`."""
_LPs: TypeAlias = Callable[[NDArray[np.bool_], NDArray[np.float64]], _LPResults]
"""`lps(targets, objective)`: the targets' LPs with one view's half-planes, for `objective (n, 2)`."""


def _resolve_deadlocks(
    lps: _LPs,
    *,
    scene: _Scene,
    targets: NDArray[np.bool_],
    pref_all: NDArray[np.float64],
    goals_all: NDArray[np.float64],
    lp_v: NDArray[np.float64],
    infeasible: NDArray[np.bool_],
    violation: NDArray[np.float64],
    radius_of: NDArray[np.float64],
    params: AvoidanceParams,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
    """The head-on sidestep and the stand-off hold of `planner.deadlock` on one view's LPs.

    `lps(targets, objective)` solves the targets' LPs again with the same half-planes for other
    objectives. Returns (velocities, infeasible, violation, sidestep mask, hold mask), `(n, ...)`.
    """
    rule = params.deadlock_rule
    blocked = blocked_vehicles(pref_all, lp_v, rule=rule) & targets
    sidestep, objective = sidestep_objectives(
        scene.pos_all, pref_all, goals_all, blocked, radius_of, tau_s=params.tau_s, rule=rule
    )
    if sidestep.any():
        side_v, side_inf, side_viol = lps(sidestep, objective)
        lp_v = np.where(sidestep[:, None], side_v, lp_v)
        infeasible = np.where(sidestep, side_inf, infeasible)
        violation = np.where(sidestep, side_viol, violation)
    hold = holding_vehicles(lp_v, pref_all, blocked, tau_s=params.tau_s, rule=rule)
    if hold.any():
        lp_v = np.where(hold[:, None], 0.0, lp_v)
    return lp_v, infeasible, violation, sidestep, hold


# --- the batched step ---------------------------------------------------------------------


def _fast_lps(
    *,
    scene: _Scene,
    targets: NDArray[np.bool_],
    vel_ref_all: NDArray[np.float64],
    pref_all: NDArray[np.float64],
    radius_of: NDArray[np.float64],
    max_speed_of: NDArray[np.float64],
    neighbours: NDArray[np.int64],
    share: float | NDArray[np.float64],
    area: ConvexArea,
    params: AvoidanceParams,
    swarms: Sequence[SwarmParams],
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """Every target vehicle's LP in one compiled call: (velocities (n, 2), infeasible (n,),
    violation (n,)); rows of non-targets get no neighbour lines (cheap, and never used).

    With non-cooperative vehicles (`scene.noncoop`), the targets within their longer horizon's
    reach (`neighbour_limits` at that horizon and full responsibility: beyond it their lines
    cannot cut the speed disc) take the reference LP (`_vehicle_lp`) instead: a few vehicles
    near an intruder, the compiled kernel keeping one horizon for everyone else."""
    if not targets.all():
        neighbours = np.where(targets[:, None], neighbours, -1)
    res = orca_velocities_fast(
        scene.pos_all,
        vel_ref_all,
        pref_enu_m_s=pref_all,
        radius_m=radius_of,
        max_speed_m_s=max_speed_of,
        neighbours=neighbours,
        tau_s=params.tau_s,
        dt_s=params.dt_s,
        responsibility=share,
        edge_normals=area.edge_normals if params.boundary else None,
        edge_offsets=area.edge_offsets if params.boundary else None,
        margin_m=0.0,
        edge_horizon_s=params.edge_horizon_s,
    )
    lp_v, infeasible, violation = res.velocities_enu_m_s, ~res.feasible, res.max_violation_m_s
    if scene.noncoop is not None:
        ref_speed = np.hypot(vel_ref_all[:, 0], vel_ref_all[:, 1])
        reach_m = neighbour_limits(
            radius_of,
            max_speed_of,
            tau_s=max(params.tau_s, scene.noncoop_horizon_s),
            min_responsibility=1.0,
            ref_speed_m_s=np.maximum(ref_speed, max_speed_of),
        ).neighbour_dist_m
        nc_pos = scene.pos_all[scene.noncoop]
        d = scene.pos_all[:, None, :] - nc_pos[None, :, :]
        near = np.any(d[..., 0] ** 2 + d[..., 1] ** 2 < reach_m**2, axis=1) & targets
        if near.any():
            ref_v, ref_infeasible, ref_violation = _reference_lps(
                scene=scene,
                targets=near,
                vel_ref_all=vel_ref_all,
                pref_all=pref_all,
                radius_of=radius_of,
                swarms=swarms,
                area=area,
                params=params,
            )
            lp_v = np.where(near[:, None], ref_v, lp_v)
            infeasible = np.where(near, ref_infeasible, infeasible)
            violation = np.where(near, ref_violation, violation)
    return lp_v, infeasible, violation


def _reference_lps(
    *,
    scene: _Scene,
    targets: NDArray[np.bool_],
    vel_ref_all: NDArray[np.float64],
    pref_all: NDArray[np.float64],
    radius_of: NDArray[np.float64],
    swarms: Sequence[SwarmParams],
    area: ConvexArea,
    params: AvoidanceParams,
    obstacles: Obstacles | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """`_fast_lps` one vehicle at a time against all others (`_vehicle_lp`); with `obstacles`
    (a free space) RVO2's obstacle lines instead of the area edges."""
    lp_v = np.zeros_like(scene.pos_all)
    infeasible = np.zeros(scene.pos_all.shape[0], dtype=bool)
    violation = np.zeros(scene.pos_all.shape[0])
    for k in np.flatnonzero(targets):
        res = _vehicle_lp(
            int(k),
            scene=scene,
            vel_ref_all=vel_ref_all,
            pref_k=pref_all[k],
            radius_of=radius_of,
            swarms=swarms,
            area=area,
            params=params,
            obstacles=obstacles,
        )
        lp_v[k] = res.velocity_enu_m_s
        infeasible[k] = not res.feasible
        violation[k] = res.max_violation_m_s
    return lp_v, infeasible, violation


def _free_fast_lps(
    *,
    scene: _Scene,
    targets: NDArray[np.bool_],
    vel_ref_all: NDArray[np.float64],
    pref_all: NDArray[np.float64],
    radius_of: NDArray[np.float64],
    swarms: Sequence[SwarmParams],
    params: AvoidanceParams,
    obstacles: Obstacles,
    tables: dict[float, tuple[NDArray[np.int64], NDArray[np.float64]]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """`_reference_lps` with obstacles, every target's LP in one compiled call
    (`planner.fast_obstacles.free_lps_fast`: RVO2's obstacle lines, hard, then the vehicles' ORCA
    lines, nearest first as `_by_distance` orders them).

    The vehicles' lines come from a neighbour table at `neighbour_limits`' vacuous distance
    (every line it leaves out permits the whole max-speed disc, so the LP is the all-pairs one,
    `planner.neighbours`' module docstring), the bound taken over this call's reference
    velocities; the same limiting as the convex fast path (`_fast_lps`). `tables` (the step's,
    for the same scene): the neighbour and share tables built so far, by neighbour distance; a
    view whose distance is there reuses them (the same table it would build), a new one is added."""
    pos = scene.pos_all
    if pos.shape[0] == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool), np.zeros(0)
    max_speed_of = np.array([s.max_speed_m_s for s in swarms], dtype=float)[scene.swarm_of]
    ref_speed = float(np.max(np.hypot(vel_ref_all[:, 0], vel_ref_all[:, 1]), initial=0.0))
    limits = neighbour_limits(
        radius_of,
        max_speed_of,
        tau_s=params.tau_s,
        min_responsibility=min(OWN_SWARM_RESPONSIBILITY, params.foreign_responsibility),
        ref_speed_m_s=ref_speed,
    )
    dist = float(limits.neighbour_dist_m)
    kept = None if tables is None else tables.get(dist)
    if kept is None:
        table = neighbour_table(pos, neighbour_dist_m=dist, max_neighbours=None).indices
        share = pair_responsibility(
            scene.swarm_of,
            table,
            own=OWN_SWARM_RESPONSIBILITY,
            foreign=params.foreign_responsibility,
            full_toward=scene.noncoop,
        )
        if tables is not None:
            tables[dist] = (table, share)
    else:
        table, share = kept
    return free_lps_fast(
        pos,
        vel_ref_all,
        pref_all,
        radius_m=radius_of,
        max_speed_m_s=max_speed_of,
        targets=targets,
        neighbours=table,
        share=share,
        tau_s=params.tau_s,
        dt_s=params.dt_s,
        tau_obst_s=params.obstacle_horizon_s,
        obstacles=obstacles,
    )
