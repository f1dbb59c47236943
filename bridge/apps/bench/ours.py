"""Our side of each stage: the planner's tessellation, standard ORCA through its fast path (and
the per-vehicle reference path the tests hold it to), `plan_step` and `StepPlanner` set up for
a scene. The planner is imported inside the functions, when a stage runs."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from bridge.apps.bench.scenes import DT_S, GAIN, MAX_NEIGHBORS, MAX_SPEED_M_S, RADIUS_M, REACH_M, TAU_S, Scene

if TYPE_CHECKING:
    from planner.algorithm import AvoidanceParams, StepResult, SwarmParams
    from planner.area import ConvexArea
    from planner.density import Density, UniformDensity
    from planner.fast_orca import FastOrcaResult
    from planner.fast_step import StepPlanner


def _uniform_density() -> UniformDensity:
    from planner.density import UniformDensity

    return UniformDensity()


def _convex_area(vertices_enu_m: NDArray[np.float64]) -> ConvexArea:
    from planner.area import ConvexArea

    return ConvexArea.from_vertices(vertices_enu_m)


def our_centroids(points_enu_m: NDArray[np.float64], area: ConvexArea, density: Density) -> NDArray[np.float64]:
    """`(n, 2)` cell centroids from `planner.voronoi.tessellate`."""
    from planner.voronoi import tessellate

    return np.asarray(tessellate(points_enu_m, area, density).centroids_enu_m)


def standard_orca(
    positions_enu_m: NDArray[np.float64],
    velocities_enu_m_s: NDArray[np.float64],
    prefs_enu_m_s: NDArray[np.float64],
) -> FastOrcaResult:
    """Standard-ORCA new velocities of every vehicle (a `planner.fast_orca.FastOrcaResult`):
    the planner's fast path.

    What RVO2's `doStep` does, with the planner's pieces: the neighbour table
    (`planner.neighbours.neighbour_table`: each vehicle's `MAX_NEIGHBORS` closest others
    strictly within `REACH_M`, nearest first, RVO2's order, which decides the infeasible
    fallback), then `planner.fast_orca.orca_velocities_fast` with the current velocities as
    reference, reciprocal responsibility and no area boundary (RVO2 has no obstacles here).
    """
    from planner.fast_orca import orca_velocities_fast
    from planner.neighbours import neighbour_table

    table = neighbour_table(positions_enu_m, neighbour_dist_m=REACH_M, max_neighbours=MAX_NEIGHBORS)
    return orca_velocities_fast(
        positions_enu_m,
        velocities_enu_m_s,
        pref_enu_m_s=prefs_enu_m_s,
        radius_m=RADIUS_M,
        max_speed_m_s=MAX_SPEED_M_S,
        neighbours=table.indices,
        tau_s=TAU_S,
        dt_s=DT_S,
        responsibility=0.5,
    )


def standard_orca_velocities_reference(
    positions_enu_m: NDArray[np.float64],
    velocities_enu_m_s: NDArray[np.float64],
    prefs_enu_m_s: NDArray[np.float64],
) -> NDArray[np.float64]:
    """`(n, 2)` the velocities of `standard_orca` through the per-vehicle reference path: a k-d
    tree, then `orca_halfplanes` and `solve_velocity` for one vehicle at a time (for tests)."""
    from planner.orca import orca_halfplanes, solve_velocity

    n = len(positions_enu_m)
    k = min(MAX_NEIGHBORS + 1, n)
    _, neighbors = cKDTree(positions_enu_m).query(positions_enu_m, k=k, distance_upper_bound=REACH_M)
    neighbors = np.asarray(neighbors).reshape(n, k)
    out = np.empty((n, 2))
    for i in range(n):
        row = neighbors[i]
        row = row[(row != i) & (row < n)][:MAX_NEIGHBORS]
        halfplanes = orca_halfplanes(
            positions_enu_m[i],
            velocities_enu_m_s[i],
            RADIUS_M,
            positions_enu_m[row],
            velocities_enu_m_s[row],
            RADIUS_M,
            tau_s=TAU_S,
            dt_s=DT_S,
            responsibility=0.5,
        )
        out[i] = solve_velocity(halfplanes, prefs_enu_m_s[i], MAX_SPEED_M_S).velocity_enu_m_s
    return out


def step_avoidance_params() -> AvoidanceParams:
    """The `AvoidanceParams` the `step` stage uses: the planner's defaults, tau and dt the scene's."""
    from planner.algorithm import AvoidanceParams

    return AvoidanceParams(tau_s=TAU_S, dt_s=DT_S)


def _step_callable(scene: Scene, *, compiled: bool = True) -> Callable[[], StepResult]:
    """`plan_step` on the scene as a flight calls it (`compiled`: through the compiled step where
    it takes the scene, `planner.step_dispatch`), or its own uncompiled fast path (the baseline the
    compiled step replaced)."""
    from planner.algorithm import SwarmParams, plan_step
    from planner.step_dispatch import uncompiled

    area = _convex_area(scene.area_vertices_enu_m)
    density = _uniform_density()
    swarms = [
        SwarmParams(name=f"S{s + 1}", radius_m=RADIUS_M, max_speed_m_s=MAX_SPEED_M_S, gain=GAIN)
        for s in range(scene.swarms)
    ]
    params = step_avoidance_params()
    positions = scene.per_swarm(scene.positions_enu_m)
    velocities = scene.per_swarm(scene.velocities_enu_m_s)

    def step() -> StepResult:
        return plan_step(positions, velocities, swarms, area, density=density, params=params)

    def step_uncompiled() -> StepResult:
        with uncompiled():
            return step()

    return step if compiled else step_uncompiled


def _scene_swarms(scene: Scene) -> list[SwarmParams]:
    from planner.algorithm import SwarmParams

    return [
        SwarmParams(name=f"S{s + 1}", radius_m=RADIUS_M, max_speed_m_s=MAX_SPEED_M_S, gain=GAIN)
        for s in range(scene.swarms)
    ]


def _fast_step_planner(scene: Scene) -> StepPlanner:
    """A `planner.fast_step.StepPlanner` for the scene's swarms, with `step_avoidance_params`."""
    from planner.fast_step import StepPlanner

    return StepPlanner(
        _scene_swarms(scene),
        _convex_area(scene.area_vertices_enu_m),
        density=_uniform_density(),
        params=step_avoidance_params(),
        vehicle_counts=[scene.vehicles_per_swarm] * scene.swarms,
    )
