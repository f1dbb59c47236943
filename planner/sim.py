"""The offline kinematic simulator: first-order vehicles `x+ = x + v dt` driven by `plan_step`.

Pure: no clock, no I/O. Every swarm's planner sees the true positions (and, for standard ORCA,
the velocities flown in the last step); `plan_step` with every swarm planned gives exactly what
each swarm's own planner would command.

Arrays of a `SimResult` are indexed by instant `k = 0 .. steps` and by vehicle, vehicles
ordered swarm by swarm (`swarm_of` gives each vehicle's swarm index, `vehicle_of` its index in
its swarm). `velocities_enu_m_s[k]` is the velocity flown from instant `k - 1` to `k` (row 0:
the initial velocities), so `positions[k] = positions[k - 1] + velocities[k] * dt_s`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeAlias, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.algorithm import plan_step
from planner.errors import PlannerInputError
from planner.fast_step import StepPlanner
from planner.metrics import (
    SETTLE_SPEED_M_S,
    SETTLE_WINDOW_STEPS,
    boundary_violations,
    collision_pairs,
    max_centroid_distance_m,
    min_clearance_m,
    settle_step,
    zone_violations,
)
from planner.freecells import FreeTessellation, coverage_cost_free, tessellate_free_many
from planner.params import AvoidanceParams, SwarmParams
from planner.voronoi import Tessellation, coverage_cost, tessellate

if TYPE_CHECKING:
    from planner.area import ConvexArea
    from planner.density import Density
    from planner.freespace import FreeSpace


def step_positions(positions_enu_m: ArrayLike, velocities_enu_m_s: ArrayLike, dt_s: float) -> NDArray[np.float64]:
    """First-order kinematics: `x + v dt`, `(n, 2)` each."""
    stepped: NDArray[np.float64] = (
        np.asarray(positions_enu_m, dtype=float) + np.asarray(velocities_enu_m_s, dtype=float) * dt_s
    )
    return stepped


@dataclass(frozen=True)
class SimResult:
    """A simulated run: the trajectory, what the planner flagged, and the final coverage."""

    swarms: tuple[SwarmParams, ...]
    """The swarms, in the order of `swarm_of`."""
    area: ConvexArea
    """The coverage area."""
    params: AvoidanceParams
    """How the planners avoided."""
    swarm_of: NDArray[np.intp]
    """`(n_total,)`: each vehicle's swarm index."""
    vehicle_of: NDArray[np.intp]
    """`(n_total,)`: each vehicle's index inside its swarm."""
    positions_enu_m: NDArray[np.float64]
    """`(steps + 1, n_total, 2)`, ENU m, at each instant."""
    velocities_enu_m_s: NDArray[np.float64]
    """`(steps + 1, n_total, 2)`, ENU m/s: row k flown from instant k - 1 to k; row 0 initial."""
    infeasible: NDArray[np.bool_]
    """`(steps, n_total)`: the vehicle's LP had no feasible point in that step."""
    safety_limited: NDArray[np.bool_]
    """`(steps, n_total)`: the safety pass slowed the vehicle in that step."""
    safety_stopped: NDArray[np.bool_]
    """`(steps, n_total)`: the safety pass stopped the vehicle in that step."""
    cost_history: NDArray[np.float64]
    """`(steps + 1, n_swarms)`: each swarm's coverage cost at each instant."""
    final_tessellations: tuple[Tessellation | FreeTessellation, ...]
    """Each swarm's Voronoi tessellation of the final positions."""
    converged: bool
    """Every vehicle slower than `settle_speed_m_s` for the last `settle_window_steps` steps."""
    settle_step: int | None
    """Steps flown before the final calm stretch began (None if not converged)."""
    settle_speed_m_s: float
    """Convergence speed threshold, m/s."""
    settle_window_steps: int
    """Convergence window, steps."""
    free_space: FreeSpace | None = None
    """The free space flown in, or None: the whole area. With one, the tessellations
    are `FreeTessellation`s and the costs are over F."""

    @property
    def steps(self) -> int:
        """Number of steps flown."""
        return int(self.positions_enu_m.shape[0] - 1)

    @property
    def dt_s(self) -> float:
        """Control period, s."""
        return self.params.dt_s

    def radii_m(self) -> NDArray[np.float64]:
        """`(n_total,)`: every vehicle's true radius (no margins), m."""
        return np.array([self.swarms[s].radius_m for s in self.swarm_of])

    def swarm_positions(self, swarm: int, instant: int = -1) -> NDArray[np.float64]:
        """`(n_s, 2)`: swarm `swarm`'s positions at `instant` (default: the end), ENU m."""
        positions: NDArray[np.float64] = self.positions_enu_m[instant][self.swarm_of == swarm]
        return positions

    def summary(self) -> dict[str, Any]:
        """Every key of the offline `summary.json`, as JSON-ready plain types.

        Clearances are None when there are fewer than two vehicles. `collisions` counts pairs
        (continuous, 1e-9 m tolerance); `infeasible_steps` counts vehicle-steps.
        """
        radii = self.radii_m()
        n_total = radii.shape[0]
        pairs = collision_pairs(self.positions_enu_m, radii)
        continuous = min_clearance_m(self.positions_enu_m, radii) if n_total > 1 else None
        sampled = min_clearance_m(self.positions_enu_m, radii, continuous=False) if n_total > 1 else None
        per_swarm = {}
        for s, swarm in enumerate(self.swarms):
            final = self.swarm_positions(s)
            per_swarm[swarm.name] = {
                "vehicles": int(final.shape[0]),
                "final_cost": float(self.cost_history[-1, s]),
                "final_positions_enu_m": final.tolist(),
                "max_centroid_distance_m": max_centroid_distance_m(final, self.final_tessellations[s].centroids_enu_m),
            }
        return {
            "steps": self.steps,
            "dt_s": float(self.params.dt_s),
            "converged": bool(self.converged),
            "settle_step": self.settle_step,
            "convergence": {
                "speed_threshold_m_s": float(self.settle_speed_m_s),
                "window_steps": int(self.settle_window_steps),
            },
            "min_clearance_m": continuous,
            "min_clearance_sampled_m": sampled,
            "collisions": len(pairs),
            "collision_pairs": [[self._label(i), self._label(j)] for i, j in pairs],
            "boundary_violations": boundary_violations(self.positions_enu_m, self.area),
            **(
                {}
                if self.free_space is None
                else {"zone_violations": zone_violations(self.positions_enu_m, radii, self.free_space)}
            ),
            "infeasible_steps": int(self.infeasible.sum()),
            "safety_limited_steps": int(self.safety_limited.sum()),
            "safety_stopped_steps": int(self.safety_stopped.sum()),
            "avoidance": {
                "enabled": bool(self.params.enabled),
                "mode": self.params.mode,
                "reference": self.params.reference,
                "tau_s": float(self.params.tau_s),
                "foreign_responsibility": float(self.params.foreign_responsibility),
            },
            "total_final_cost": float(self.cost_history[-1].sum()),
            "swarms": per_swarm,
        }

    def _label(self, k: int) -> str:
        return f"{self.swarms[int(self.swarm_of[k])].name}[{int(self.vehicle_of[k])}]"


def _validated_starts(starts: Sequence[ArrayLike], swarms: Sequence[SwarmParams]) -> list[NDArray[np.float64]]:
    if len(starts) != len(swarms):
        raise PlannerInputError(f"got {len(starts)} start arrays for {len(swarms)} swarms")
    names = [s.name for s in swarms]
    if len(set(names)) != len(names):
        raise PlannerInputError(f"swarm names must be unique, got {names}")
    out = []
    for s, value in enumerate(starts):
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1 or not np.all(np.isfinite(arr)):
            raise PlannerInputError(
                f"starts[{s}] ({names[s]}) must be a finite (n_s >= 1, 2) array, got shape {arr.shape}"
            )
        out.append(arr.copy())
    return out


_Rows: TypeAlias = tuple[
    list[NDArray[np.float64]],
    list[NDArray[np.float64]],
    list[NDArray[np.bool_]],
    list[NDArray[np.bool_]],
    list[NDArray[np.bool_]],
    list[list[float]],
]
"""`simulate`'s row lists: positions, velocities, infeasible, limited, stopped, costs."""


def _fly_compiled(
    positions: list[NDArray[np.float64]],
    velocities: list[NDArray[np.float64]],
    swarms: Sequence[SwarmParams],
    area: ConvexArea,
    *,
    density: Density,
    params: AvoidanceParams,
    max_steps: int,
    settle_speed_m_s: float,
    settle_window_steps: int,
    rows: _Rows,
) -> tuple[bool, tuple[Tessellation, ...] | None, list[float] | None]:
    """`simulate`'s loop on one `StepPlanner`: the scene validated once, one compiled call per
    step, the positions and velocities kept flat; appends to `simulate`'s row lists. Returns
    whether the run settled, and the final positions' tessellations and costs from one more
    compiled call (None when that step went through `plan_step`)."""
    pos_rows, vel_rows, infeasible_rows, limited_rows, stopped_rows, cost_rows = rows
    planner = StepPlanner(
        swarms,
        area,
        density=density,
        params=params,
        vehicle_counts=[p.shape[0] for p in positions],
    )
    pos = np.concatenate(positions)
    vel = np.concatenate(velocities)
    dt_s = params.dt_s
    calm_steps = 0
    converged = False
    flag_rows = []
    for _ in range(max_steps):
        step = planner.step(pos, vel)
        cost_rows.append(step.costs.tolist())
        vel = step.velocities_enu_m_s.copy()
        pos = pos + vel * dt_s
        pos_rows.append(pos)
        vel_rows.append(vel)
        flag_rows.append(step.flags.copy())
        # The same test as simulate's loop: every |v| (np.linalg.norm's sqrt) below the speed.
        calm_steps = calm_steps + 1 if step.max_speed[0] < settle_speed_m_s else 0
        if calm_steps >= settle_window_steps:
            converged = True
            break
    for flags in flag_rows:
        infeasible_rows.append(flags[:, 0])
        limited_rows.append(flags[:, 1])
        stopped_rows.append(flags[:, 2])
    final = planner.step(pos, vel)
    if not final.compiled:
        return converged, None, None
    return converged, planner.tessellations(pos), final.costs.tolist()


def simulate(
    starts: Sequence[ArrayLike],
    swarms: Sequence[SwarmParams],
    area: ConvexArea,
    *,
    density: Density,
    params: AvoidanceParams,
    max_steps: int,
    settle_speed_m_s: float = SETTLE_SPEED_M_S,
    settle_window_steps: int = SETTLE_WINDOW_STEPS,
    initial_velocities: Sequence[ArrayLike] | None = None,
    free_space: FreeSpace | None = None,
    compiled: bool = True,
) -> SimResult:
    """Fly every swarm from `starts` (one `(n_s, 2)` array each, ENU m) until settled or `max_steps`.

    Vehicles start at rest unless `initial_velocities` is given. The run stops as soon as every
    vehicle has been slower than `settle_speed_m_s` for `settle_window_steps` steps.
    `free_space`: fly in F (`plan_step(..., free_space=)`); every start's disc (radius plus
    safety margin) must lie in F (`FreeSpace.check_starts`, raising `FreeSpaceError`).
    `compiled` (default): where `planner.fast_step.StepPlanner` takes the scene (a uniform
    density, no free space), the run is validated once and each step is one compiled call
    (the same steps as `plan_step` to 1e-9); False, or any other scene: `plan_step` per step.
    """
    if max_steps < 0:
        raise PlannerInputError(f"max_steps must be >= 0, got {max_steps}")
    if settle_window_steps < 1 or not settle_speed_m_s > 0:
        raise PlannerInputError("settle_window_steps must be >= 1 and settle_speed_m_s > 0")
    positions = _validated_starts(starts, swarms)
    counts = [p.shape[0] for p in positions]
    if initial_velocities is None:
        velocities = [np.zeros_like(p) for p in positions]
    else:
        velocities = _validated_starts(initial_velocities, swarms)
        if [v.shape[0] for v in velocities] != counts:
            raise PlannerInputError("initial_velocities must have one row per vehicle")
    swarm_of = np.repeat(np.arange(len(swarms)), counts)
    vehicle_of = np.concatenate([np.arange(c) for c in counts])
    if free_space is not None:
        free_space.check_starts(
            np.concatenate(positions),
            np.array([swarms[int(s)].radius_m + swarms[int(s)].safety_margin_m for s in swarm_of]),
        )

    def costs(
        pos: Sequence[NDArray[np.float64]], tessellations: Sequence[Tessellation | FreeTessellation]
    ) -> list[float]:
        if free_space is None:
            convex = cast("Sequence[Tessellation]", tessellations)  # no free space: convex cells
            return [coverage_cost(pos[s], convex[s], density) for s in range(len(swarms))]
        free = cast("Sequence[FreeTessellation]", tessellations)  # a free space: cells cut by F
        return [coverage_cost_free(t) for t in free]

    offsets = np.concatenate([[0], np.cumsum(counts)])

    pos_rows = [np.concatenate(positions)]
    vel_rows = [np.concatenate(velocities)]
    infeasible_rows: list[NDArray[np.bool_]] = []
    limited_rows: list[NDArray[np.bool_]] = []
    stopped_rows: list[NDArray[np.bool_]] = []
    cost_rows: list[list[float]] = []
    calm_steps = 0
    converged = False
    final_compiled = final_costs = None

    if compiled and StepPlanner.supports(density, free_space):
        converged, final_compiled, final_costs = _fly_compiled(
            positions,
            velocities,
            swarms,
            area,
            density=density,
            params=params,
            max_steps=max_steps,
            settle_speed_m_s=settle_speed_m_s,
            settle_window_steps=settle_window_steps,
            rows=(pos_rows, vel_rows, infeasible_rows, limited_rows, stopped_rows, cost_rows),
        )
        positions = [pos_rows[-1][offsets[s] : offsets[s + 1]].copy() for s in range(len(swarms))]
        max_steps = 0  # flown
    for _ in range(max_steps):
        step = plan_step(
            positions,
            velocities,
            swarms,
            area,
            density=density,
            params=params,
            free_space=free_space,
        )
        cost_rows.append(costs(positions, step.tessellations))
        velocities = [np.asarray(v, dtype=float) for v in step.velocities_enu_m_s]
        positions = [step_positions(p, v, params.dt_s) for p, v in zip(positions, velocities)]
        pos_rows.append(np.concatenate(positions))
        vel_rows.append(np.concatenate(velocities))
        # Every swarm is planned (plan_for=None): no entry is None.
        infeasible_rows.append(np.concatenate(cast("tuple[NDArray[np.bool_], ...]", step.infeasible)))
        limited_rows.append(np.concatenate(cast("tuple[NDArray[np.bool_], ...]", step.safety_limited)))
        stopped_rows.append(np.concatenate(cast("tuple[NDArray[np.bool_], ...]", step.safety_stopped)))
        calm = bool(np.all(np.linalg.norm(vel_rows[-1], axis=1) < settle_speed_m_s))
        calm_steps = calm_steps + 1 if calm else 0
        if calm_steps >= settle_window_steps:
            converged = True
            break

    final_tess: tuple[Tessellation | FreeTessellation, ...]
    if final_compiled is not None:
        final_tess = final_compiled
        cost_rows.append(cast("list[float]", final_costs))  # returned with final_compiled
    elif free_space is None:
        final_tess = tuple(tessellate(p, area, density) for p in positions)
        cost_rows.append(costs(positions, final_tess))
    else:
        final_tess = tessellate_free_many(positions, area, free_space, density)
        cost_rows.append(costs(positions, final_tess))
    vel_traj = np.array(vel_rows)
    settled_at = settle_step(vel_traj[1:], speed_threshold_m_s=settle_speed_m_s, window_steps=settle_window_steps)
    n_total = int(offsets[-1])
    empty = np.zeros((0, n_total), dtype=bool)
    return SimResult(
        swarms=tuple(swarms),
        area=area,
        params=params,
        swarm_of=swarm_of,
        vehicle_of=vehicle_of,
        positions_enu_m=np.array(pos_rows),
        velocities_enu_m_s=vel_traj,
        infeasible=np.array(infeasible_rows) if infeasible_rows else empty,
        safety_limited=np.array(limited_rows) if limited_rows else empty,
        safety_stopped=np.array(stopped_rows) if stopped_rows else empty,
        cost_history=np.array(cost_rows),
        final_tessellations=final_tess,
        converged=converged,
        settle_step=settled_at if converged else None,
        settle_speed_m_s=float(settle_speed_m_s),
        settle_window_steps=int(settle_window_steps),
        free_space=free_space,
    )
