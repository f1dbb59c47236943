"""Algorithm 1 of the paper for every swarm at once, plus the collision-free "safe" mode.

One planner step, for the vehicles of the swarms in `plan_for`:

1. each swarm's bounded Voronoi tessellation and centroids, computed **once** per step (the
   paper's per-agent loop recomputes them inside its loop, lines 3-4 and 8-9; same result);
2. every vehicle's preferred velocity by Lloyd's law `u = c (CM - x)` (paper eq. (11), line 5),
   limited to the vehicle's max speed; other swarms' preferred velocities are *estimated* with
   the gain the planning swarm assumes for them (assumption 2, line 10: `estimated_gain`, or
   its own gain when None);
3. for each planned vehicle, ORCA half-planes against every other vehicle, own swarm and other
   swarms alike (lines 6-16), built from the preferred velocities (`reference="preferred"`, the
   paper) or from the current velocities (`reference="current"`, standard ORCA), responsibility
   1/2 inside the own swarm and `foreign_responsibility` toward other swarms; the area edges as
   hard constraints (`boundary=True`); the 2-D linear program over the max-speed disc (line 17).

`mode="paper"` stops there: the literal algorithm. `mode="safe"` (the default) makes it
collision-free where the LP alone is not:

- ORCA works on radii inflated by `safe_margin_m`, so that the LP keeps a small buffer and the
  safety pass below rarely has to act in the common, feasible case;
- the deadlock resolution of `planner.deadlock` (`AvoidanceParams.deadlock_resolution`, on by
  default) then turns the LP objective of blocked vehicles meeting head-on in a swap to their
  right and solves their LPs again (same half-planes), and holds still the blocked vehicles left
  creeping or pushed back: a pure function of the step's observations, so
  every planner decides the same for every vehicle;
- the post-LP safety pass of `planner.safety` then scales down the velocities of vehicles whose
  straight-line step would bring two discs (true radius plus `SwarmParams.safety_margin_m`)
  closer than the clearance floor (`AvoidanceParams.min_clearance_m`; default 5 % of the
  smallest radius of the step's swarms), to a fixed point. ORCA's radii carry
  half the floor each (beside `safe_margin_m`), so the LP already aims past the floor and a pair
  found inside it is "overlapping" for ORCA, whose overlap branch separates it. It needs every vehicle's LP result, so a planner that plans
  only its own swarm (`plan_for`) also runs the LP for the other swarms' vehicles as they would
  (assumption 2: same algorithm, same observations), from the gains it assumes for them.

A planner never sees another swarm's decisions, only positions (and, for "current", measured
velocities); this module never looks at anything else.

Constraint order (the definition both paths share): the area edges first (hard lines, RVO2's
obstacle lines), then the other vehicles by increasing centre distance, ties by increasing flat
index (swarm by swarm), as RVO2's `KdTree::computeAgentNeighbors` and `planner.neighbours` order
them. The feasible optimum does not depend on the order; linearProgram3's least-violating
fallback can, so the literal loop sorts its half-planes the same way.

Two paths compute the same step (`tests/planner/test_algorithm.py`, to 1e-9):

- the fast path (`plan_step(..., fast=True)`, the default): all swarms tessellated in one
  `tessellate_many` call; per view of the gains, one compiled call
  (`planner.fast_orca.orca_velocities_fast`) for every vehicle's half-planes and LP, each vehicle
  seeing only the neighbours within `planner.neighbours.neighbour_limits`' distance (beyond it an
  ORCA line provably cannot cut the max-speed disc, so the LP is the all-pairs one), and the
  safety pass over candidate pairs only (`planner.safety`). It keeps every area edge for every
  vehicle (the reference drops the edges that cannot bind: the same permitted set);
- the reference path (`plan_step(..., fast=False)`): per-swarm `tessellate`, one `_vehicle_lp`
  (`planner.step_lps`) per vehicle against all others, the all-pairs safety pass. `planner.reference.plan_step_reference` is the
  literal per-agent loop of the paper.

With a free space F (`free_space=`; None keeps every result above bit for bit):

- the cells are each swarm's Voronoi cells in `area` cut by F, their masses and centroids over
  the free part (`planner.freecells`: the fast path cuts them compiled, `planner.fast_freecells`;
  the reference path by the definition, shapely's overlay);
- Lloyd's law aims at the next point of the shortest free path to a reachable target
  (`planner.freepath`: the centroid, or its projection onto the cell's part in F eroded by the
  disc, Breitenmoser et al. 2010), `u = c (w - x)` limited to the max speed; the other swarms'
  preferred velocities are estimated the same way (the waypoints do not depend on the gain);
- the zones and F's outer ring are RVO2's static obstacles (`planner.obstacles`, horizon
  `AvoidanceParams.obstacle_horizon_s`, built around the same reference velocity as the
  vehicle's own ORCA lines: the preferred one in the paper's variant, RVO2's current one for
  `reference="current"`), their lines first and never relaxed, in place of the area edges; the fast path builds every
  target's obstacle lines and neighbour lines and solves its LP in one compiled call
  (`planner.step_lps._free_fast_lps` -> `planner.fast_obstacles`), the reference path as
  without a free space;
- "safe" mode limits each velocity so the disc's straight step stays in F
  (`planner.freepath.zone_limit`) before the safety pass; the fast path's views share one
  neighbour table for the free-space LPs and one k-d tree for the safety passes.

Planners of different views (`planner_groups`: swarms whose planners assume different gains)
each run the safety pass on their own estimate of the others' velocities, and a swarm's command
comes from its own planner's view; so the pass also holds every pair of vehicles of different
views to its estimate-free half-gap rule (`planner.safety`, `groups`): the floor holds for the
velocities flown, not only for each view's estimate. One view (equal gains, or every planner
assuming the same): nothing changes.

The two can differ only where the LP's violation tolerance (relative to the largest line
point, which far lines or edges change) decides a line lying within it of the optimum.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from planner.fast_orca import pair_responsibility
from planner.neighbours import neighbour_limits, neighbour_table
from planner.freecells import FreeTessellation, tessellate_free_many
from planner.freepath import free_waypoints, roadmap, zone_limit
from planner.obstacles import Obstacles
from planner.safety import safety_pass
from planner.voronoi import Tessellation, tessellate, tessellate_many

# The step's parameters and result live in planner.params; their public names are re-exported
# here (`from planner.algorithm import SwarmParams` and the like keep working).
from planner.params import (
    DEFAULT_CLEARANCE_FLOOR_FRACTION as DEFAULT_CLEARANCE_FLOOR_FRACTION,
    DEFAULT_LLOYD_DEADBAND as DEFAULT_LLOYD_DEADBAND,
    OWN_SWARM_RESPONSIBILITY as OWN_SWARM_RESPONSIBILITY,
    AvoidanceParams as AvoidanceParams,
    NonCooperative as NonCooperative,
    StepResult as StepResult,
    SwarmParams as SwarmParams,
    clearance_floor_m as clearance_floor_m,
    lloyd_deadband_m as lloyd_deadband_m,
    planner_groups as planner_groups,
)
from planner.params import _contact_radii, _orca_radii, _resolves_deadlocks, _runs_pass, _view_gains
from planner.errors import PlannerInputError
from planner.scene import _plan_indices, _Scene, _scene
from planner.step_lps import _fast_lps, _free_fast_lps, _LPResults, _reference_lps, _resolve_deadlocks

if TYPE_CHECKING:
    from planner.area import ConvexArea
    from planner.density import Density
    from planner.freespace import FreeSpace


def lloyd_velocity(
    positions_enu_m: ArrayLike,
    centroids_enu_m: ArrayLike,
    *,
    gain: float,
    max_speed_m_s: float,
    deadband_m: float = 0.0,
    goals_enu_m: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Lloyd's law `u = c (CM - x)` (paper eq. (11)), each `(n, 2)`, limited to `max_speed_m_s`.

    The limit keeps the direction and scales the length down. `goals_enu_m` (default: the
    centroids) is the point steered to, a free path's next point in a free space. A vehicle
    closer than `deadband_m` to its centroid is given 0 (`AvoidanceParams.lloyd_deadband`).
    """
    pos = np.asarray(positions_enu_m, dtype=float).reshape(-1, 2)
    cms = np.asarray(centroids_enu_m, dtype=float).reshape(-1, 2)
    goals = cms if goals_enu_m is None else np.asarray(goals_enu_m, dtype=float).reshape(-1, 2)
    u: NDArray[np.float64] = gain * (goals - pos)
    speed = np.linalg.norm(u, axis=1)
    too_fast = speed > max_speed_m_s
    u[too_fast] *= (max_speed_m_s / speed[too_fast])[:, None]
    if deadband_m > 0.0:
        off = cms - pos
        u[off[:, 0] ** 2 + off[:, 1] ** 2 < deadband_m**2] = 0.0
    return u


def _lloyd_rows(
    pos: NDArray[np.float64],
    cms: NDArray[np.float64],
    goals: NDArray[np.float64],
    max_speed_of: NDArray[np.float64],
    deadband_sq_of: NDArray[np.float64],
    gain_of: NDArray[np.float64],
) -> NDArray[np.float64]:
    """`lloyd_velocity` of every row `(n, 2)` at once, with per-row gains, max speeds and squared
    deadbands `(n,)` (the same operations, row by row: the same numbers)."""
    u: NDArray[np.float64] = gain_of[:, None] * (goals - pos)
    speed = np.linalg.norm(u, axis=1)
    too_fast = speed > max_speed_of
    u[too_fast] *= (max_speed_of[too_fast] / speed[too_fast])[:, None]
    off = cms - pos
    u[off[:, 0] ** 2 + off[:, 1] ** 2 < deadband_sq_of] = 0.0
    return u


def plan_step(
    positions_enu_m: Sequence[ArrayLike],
    velocities_enu_m_s: Sequence[ArrayLike],
    swarms: Sequence[SwarmParams],
    area: ConvexArea,
    *,
    density: Density,
    params: AvoidanceParams,
    plan_for: Sequence[int | str] | None = None,
    fast: bool = True,
    free_space: FreeSpace | None = None,
    noncooperative: NonCooperative | None = None,
) -> StepResult:
    """One control step of Algorithm 1 for the vehicles of the swarms in `plan_for` (all if None).

    `positions_enu_m` and `velocities_enu_m_s` hold one `(n_s, 2)` array per swarm (ENU m and
    m/s; velocities are the current ones, used by `reference="current"`). Each swarm's
    tessellation is computed once. Planner swarms that assume the same gains for everyone
    (always, unless swarms differ in gain and `estimated_gain` is None) share their work, so
    planning every swarm at once gives exactly what each swarm's own planner would command.
    `fast`: the compiled, neighbour-limited path (default) or the plain reference path (the
    module docstring); they agree to 1e-9.

    `free_space` (None: everything above, unchanged): the free space F (`planner.freespace`),
    contained in `area`; the module docstring's "With a free space" says what changes.

    `noncooperative` (None: every vehicle runs Algorithm 1, everything above unchanged): the
    vehicles taken to fly their given velocities and react to nobody
    (`planner.params.NonCooperative` says how they are avoided); none may belong to a swarm in
    `plan_for` (a vehicle we command is ours to command).

    With `fast`, a scene of a uniform density without free space runs as one compiled call
    (`planner.step_dispatch`, the kernel of `planner.fast_step`, kept per scene shape); the result
    is the same to 1e-9.
    """
    if fast:
        from planner.step_dispatch import compiled_step, compiled_takes  # it imports this module

        if compiled_takes(positions_enu_m, density, free_space, noncooperative):
            result = compiled_step(
                positions_enu_m,
                velocities_enu_m_s,
                swarms,
                area,
                density=density,
                params=params,
                plan_for=plan_for,
                noncooperative=noncooperative,
            )
            if result is not None:
                return result
    scene = _scene(positions_enu_m, velocities_enu_m_s, swarms)
    planners = _plan_indices(plan_for, swarms)
    nc_all, nc_margin_all = _noncooperative_of(noncooperative, scene, planners, swarms)
    if nc_all is not None:
        assert noncooperative is not None
        scene = replace(scene, noncoop=nc_all, noncoop_horizon_s=noncooperative.horizon_s)
    n_swarms = len(swarms)

    obstacles = None
    tessellations: tuple[Tessellation | FreeTessellation, ...]
    if free_space is None:
        if fast:
            tessellations = tuple(tessellate_many(scene.positions, area, density))
        else:
            tessellations = tuple(tessellate(p, area, density) for p in scene.positions)
        centroids = tuple(np.asarray(t.centroids_enu_m, dtype=float) for t in tessellations)
        goals = centroids
    else:
        # The reference path cuts the cells by the definition (shapely), the fast one compiled.
        free_tessellations = tessellate_free_many(scene.positions, area, free_space, density, compiled=fast)
        tessellations = free_tessellations
        centroids = tuple(np.asarray(t.centroids_enu_m, dtype=float) for t in tessellations)
        goals = _free_goals(scene.positions, free_tessellations, free_space, swarms, params)
        obstacles = _obstacles_of(free_space)

    # Lloyd's law for every vehicle at once, with each vehicle's swarm's gain, speed and
    # deadband: row by row the numbers of `lloyd_velocity` swarm by swarm.
    lloyd_rows = (
        scene.pos_all,
        np.concatenate(centroids),
        np.concatenate(goals),
        np.array([s.max_speed_m_s for s in swarms], dtype=float)[scene.swarm_of],
        np.array([lloyd_deadband_m(params, s) ** 2 for s in swarms], dtype=float)[scene.swarm_of],
    )

    def prefs(gains: Sequence[float]) -> list[NDArray[np.float64]]:
        flat = _lloyd_rows(*lloyd_rows, np.asarray(gains, dtype=float)[scene.swarm_of])
        return [flat[scene.offsets[s] : scene.offsets[s + 1]] for s in range(n_swarms)]

    own_prefs = prefs([s.gain for s in swarms])
    none: list[NDArray[Any] | None] = [None] * n_swarms
    # Each key is a StepResult field of its own array type (float velocities, bool masks).
    out: dict[str, list[Any]] = {
        "velocities_enu_m_s": list(none),
        "lp_velocities_enu_m_s": list(none),
        "infeasible": list(none),
        "max_violation_m_s": list(none),
        "safety_limited": list(none),
        "safety_stopped": list(none),
        "sidestepped": list(none),
        "held": list(none),
    }
    if free_space is not None:
        out["zone_limited"] = list(none)
    fallback = False

    if not params.enabled:
        for s in planners:
            v = own_prefs[s].copy()
            out["velocities_enu_m_s"][s] = v
            out["lp_velocities_enu_m_s"][s] = v.copy()
            n = v.shape[0]
            out["infeasible"][s] = np.zeros(n, dtype=bool)
            out["max_violation_m_s"][s] = np.zeros(n)
            out["safety_limited"][s] = np.zeros(n, dtype=bool)
            out["safety_stopped"][s] = np.zeros(n, dtype=bool)
            out["sidestepped"][s] = np.zeros(n, dtype=bool)
            out["held"][s] = np.zeros(n, dtype=bool)
            if free_space is not None:
                out["zone_limited"][s] = np.zeros(n, dtype=bool)
    else:
        radius_of = _orca_radii(swarms, params)[scene.swarm_of]
        contact_of = _contact_radii(swarms)[scene.swarm_of]
        floor_m = clearance_floor_m(swarms, params)
        view_of = planner_groups(swarms, params)
        groups = None if view_of is None else view_of[scene.swarm_of]
        max_speed_of = np.array([s.max_speed_m_s for s in swarms])[scene.swarm_of]
        if nc_all is not None:
            # Grown by their margins; as fast as they are seen to fly (the neighbour limits and
            # the LP's speed bound take each reference velocity to lie within its max speed).
            radius_of = radius_of + nc_margin_all
            contact_of = contact_of + nc_margin_all
            nc_speed = np.hypot(scene.vel_all[:, 0], scene.vel_all[:, 1])
            max_speed_of = np.where(nc_all, np.maximum(max_speed_of, nc_speed), max_speed_of)
        # The free-space LPs' neighbour tables, kept for the step by neighbour distance (views
        # whose reference speeds bound the same distance share one: `_free_fast_lps`).
        free_tables: dict[float, tuple[NDArray[np.int64], NDArray[np.float64]]] = {}
        if fast and obstacles is None:
            # The neighbour table depends on positions, radii and speed bounds only, not on
            # the gains of a view: one table and one share table for the whole step (the
            # free-space LPs find their own neighbours).
            if params.reference == "preferred":
                ref_speed = None  # preferred velocities are limited to the max speeds
            else:
                ref_speed = float(np.max(np.hypot(scene.vel_all[:, 0], scene.vel_all[:, 1])))
            limits = neighbour_limits(
                radius_of,
                max_speed_of,
                tau_s=params.tau_s,
                min_responsibility=min(OWN_SWARM_RESPONSIBILITY, params.foreign_responsibility),
                ref_speed_m_s=ref_speed,
            )
            table = neighbour_table(scene.pos_all, neighbour_dist_m=limits.neighbour_dist_m, max_neighbours=None)
            share: float | NDArray[np.float64]
            if params.foreign_responsibility == OWN_SWARM_RESPONSIBILITY and nc_all is None:
                share = OWN_SWARM_RESPONSIBILITY  # one share for every pair: no (n, k) table
            else:
                share = pair_responsibility(
                    scene.swarm_of,
                    table.indices,
                    own=OWN_SWARM_RESPONSIBILITY,
                    foreign=params.foreign_responsibility,
                    full_toward=nc_all,
                )
        # The views' safety passes share the positions: one k-d tree for all of them.
        pass_tree = cKDTree(scene.pos_all) if fast and _runs_pass(params) and len(scene.pos_all) > 1 else None
        # Group the planner swarms by the gains they assume: one computation per distinct view.
        views: dict[tuple[float, ...], list[int]] = {}
        for s in planners:
            views.setdefault(_view_gains(s, swarms, params), []).append(s)
        for gains, members in views.items():
            pref_all = np.concatenate(prefs(gains))
            if nc_all is not None:
                # A non-cooperative vehicle's "preference" is what it is seen to fly.
                pref_all = np.where(nc_all[:, None], scene.vel_all, pref_all)
            vel_ref_all = pref_all if params.reference == "preferred" else scene.vel_all
            # "paper": only the members' vehicles; "safe": everyone's, for the safety pass.
            if _runs_pass(params):
                targets = np.ones(scene.pos_all.shape[0], dtype=bool)
            else:
                targets = np.isin(scene.swarm_of, members)
            if nc_all is not None:
                targets = targets & ~nc_all  # nothing here decides what they fly

            def lps(lp_targets: NDArray[np.bool_], objective: NDArray[np.float64]) -> _LPResults:
                # The view's LPs for `objective` (the preferred velocities, or the deadlock
                # resolution's sidestep objectives): the same half-planes either way.
                if obstacles is not None and fast and nc_all is None:
                    # RVO2's obstacle lines (the compiled path has none); with non-cooperative
                    # vehicles (their own horizon), the reference LPs below.
                    return _free_fast_lps(
                        scene=scene,
                        targets=lp_targets,
                        vel_ref_all=vel_ref_all,
                        pref_all=objective,
                        radius_of=radius_of,
                        swarms=swarms,
                        params=params,
                        obstacles=obstacles,
                        tables=free_tables,
                    )
                if obstacles is not None:
                    return _reference_lps(
                        scene=scene,
                        targets=lp_targets,
                        vel_ref_all=vel_ref_all,
                        pref_all=objective,
                        radius_of=radius_of,
                        swarms=swarms,
                        area=area,
                        params=params,
                        obstacles=obstacles,
                    )
                if fast:
                    return _fast_lps(
                        scene=scene,
                        targets=lp_targets,
                        vel_ref_all=vel_ref_all,
                        pref_all=objective,
                        radius_of=radius_of,
                        max_speed_of=max_speed_of,
                        neighbours=table.indices,
                        share=share,
                        area=area,
                        params=params,
                        swarms=swarms,
                    )
                return _reference_lps(
                    scene=scene,
                    targets=lp_targets,
                    vel_ref_all=vel_ref_all,
                    pref_all=objective,
                    radius_of=radius_of,
                    swarms=swarms,
                    area=area,
                    params=params,
                )

            lp_v, infeasible, violation = lps(targets, pref_all)
            sidestep = np.zeros(scene.pos_all.shape[0], dtype=bool)
            hold = np.zeros(scene.pos_all.shape[0], dtype=bool)
            if _resolves_deadlocks(params):
                lp_v, infeasible, violation, sidestep, hold = _resolve_deadlocks(
                    lps,
                    scene=scene,
                    targets=targets,
                    pref_all=pref_all,
                    goals_all=np.concatenate(goals),
                    lp_v=lp_v,
                    infeasible=infeasible,
                    violation=violation,
                    radius_of=radius_of,
                    params=params,
                )
            if nc_all is not None:
                lp_v = np.where(nc_all[:, None], scene.vel_all, lp_v)
                infeasible = infeasible & ~nc_all
                violation = np.where(nc_all, 0.0, violation)
            zoned = np.zeros(scene.pos_all.shape[0], dtype=bool)
            pass_v = lp_v
            if free_space is not None and params.mode == "safe":
                # Keep every disc in F along its step, before the pairs' pass (which only slows
                # vehicles further, so it keeps this true).
                pass_v, zoned = zone_limit(scene.pos_all, lp_v, contact_of, free_space, dt_s=params.dt_s)
                if nc_all is not None:
                    pass_v = np.where(nc_all[:, None], scene.vel_all, pass_v)
                    zoned = zoned & ~nc_all
            if _runs_pass(params):
                safe = safety_pass(
                    scene.pos_all,
                    pass_v,
                    contact_of,
                    dt_s=params.dt_s,
                    min_clearance_m=floor_m,
                    pairs="candidates" if fast else "all",
                    groups=groups,
                    uncontrolled=nc_all,
                    tree=pass_tree,
                )
                final_v, limited, stopped = safe.velocities_enu_m_s, safe.limited, safe.stopped
                fallback = fallback or safe.fallback
                shown: Sequence[int] = range(n_swarms)
            else:
                final_v = pass_v
                limited = stopped = np.zeros(scene.pos_all.shape[0], dtype=bool)
                shown = members
            for s in shown:
                # A planned swarm's own entries win over another view's estimate of it.
                if out["velocities_enu_m_s"][s] is not None and s not in members:
                    continue
                sl = slice(scene.offsets[s], scene.offsets[s + 1])
                out["velocities_enu_m_s"][s] = final_v[sl].copy()
                out["lp_velocities_enu_m_s"][s] = lp_v[sl].copy()
                out["infeasible"][s] = infeasible[sl].copy()
                out["max_violation_m_s"][s] = violation[sl].copy()
                out["safety_limited"][s] = limited[sl].copy()
                out["safety_stopped"][s] = stopped[sl].copy()
                out["sidestepped"][s] = sidestep[sl].copy()
                out["held"][s] = hold[sl].copy()
                if free_space is not None:
                    out["zone_limited"][s] = zoned[sl].copy()

    extra = {} if free_space is None else {"waypoints_enu_m": tuple(goals)}
    return StepResult(
        planned=tuple(s in planners for s in range(n_swarms)),
        preferred_enu_m_s=tuple(own_prefs),
        centroids_enu_m=centroids,
        tessellations=tessellations,
        safety_fallback=fallback,
        **extra,
        **{key: tuple(value) for key, value in out.items()},
    )


def _noncooperative_of(
    noncooperative: NonCooperative | None,
    scene: _Scene,
    planners: Sequence[int],
    swarms: Sequence[SwarmParams],
) -> tuple[NDArray[np.bool_] | None, NDArray[np.float64]]:
    """`noncooperative` flattened like the scene: `(n,)` flags (None when no vehicle is
    non-cooperative) and `(n,)` margins (0 where cooperative)."""
    n = scene.pos_all.shape[0]
    if noncooperative is None or not noncooperative.any():
        return None, np.zeros(n)
    counts = [p.shape[0] for p in scene.positions]
    got = [np.asarray(f).shape[0] for f in noncooperative.flags]
    if got != counts:
        raise PlannerInputError(f"noncooperative: flags for {got} vehicles per swarm, the step has {counts}")
    for s in planners:
        if np.any(noncooperative.flags[s]):
            raise PlannerInputError(
                f"noncooperative: swarm {swarms[s].name!r} is planned here; its vehicles cannot be non-cooperative"
            )
    flags = np.concatenate([np.asarray(f, dtype=bool) for f in noncooperative.flags])
    margin = np.concatenate([np.asarray(m, dtype=float) for m in noncooperative.margin_m])
    return flags, np.where(flags, margin, 0.0)


# --- the free space ------------------------------------------------------------


def _free_goals(
    positions: Sequence[NDArray[np.float64]],
    tessellations: Sequence[FreeTessellation],
    free_space: FreeSpace,
    swarms: Sequence[SwarmParams],
    params: AvoidanceParams,
) -> tuple[NDArray[np.float64], ...]:
    """Each swarm's next free-path points `(n_s, 2)`: `planner.freepath.free_waypoints` with a
    visibility graph for the swarm's ORCA radius (the disc ORCA keeps off the zones; the contact
    radius when avoidance is off). Gain-free, so every view of the gains shares them: another
    swarm's preferred velocities are estimated with the same free-space rules (line 10)."""
    radii = _orca_radii(swarms, params) if params.enabled else _contact_radii(swarms)
    return tuple(
        free_waypoints(positions[s], tessellations[s], roadmap(free_space, path_clearance_m(radii[s])))[1]
        for s in range(len(swarms))
    )


#: The free paths' clearance is the ORCA radius rounded up to this (m). In flight the radius moves
#: every step (measured margins: telemetry age, filter spread, speed), and a visibility graph
#: built for each exact value cost a real PX4 flight 100-500 ms a step, over its 100 ms period.
#: Rounding up keeps the paths conservative (a disc a quarter metre bigger); ORCA's obstacle
#: lines still use the exact radius.
PATH_CLEARANCE_STEP_M = 0.25


def path_clearance_m(radius_m: float) -> float:
    """The clearance of the free paths for an ORCA radius `radius_m` (PATH_CLEARANCE_STEP_M)."""
    r = float(radius_m)
    return math.ceil(r / PATH_CLEARANCE_STEP_M - 1e-9) * PATH_CLEARANCE_STEP_M


def _obstacles_of(free_space: FreeSpace) -> Obstacles:
    """RVO2 obstacles of F: the zones counter-clockwise, the outer ring clockwise (cached on F)."""
    key = ("obstacles",)
    if key not in free_space._cache:
        free_space._cache[key] = Obstacles.from_rings(free_space.obstacle_rings())
    return cast(Obstacles, free_space._cache[key])  # only this function stores under this key
