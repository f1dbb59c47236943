"""The per-step fast path: a whole `plan_step` of a scene in one compiled call, validated once per run.

`plan_step` validates its inputs, builds per-swarm arrays, tessellates, builds the neighbour
table, solves the LPs, resolves deadlocks and runs the safety pass, each stage a separate numpy
or numba call; at the sizes people fly (2 x 4, 3 x 10) that fixed per-call overhead is nearly
all of a step (1.2-1.5 ms for the paper's 2 x 4 scene). `StepPlanner` takes the swarms, the
area, the density and the parameters once, checks them once, precomputes every per-vehicle
constant (radii, speeds, gains of each view, shares) and keeps its output buffers; `step(pos,
vel)` then runs one compiled kernel (`planner.fast_kernel._step_kernel`) for the stages below
and writes into those buffers. No validation beyond what the inputs need (shape, and finiteness
checked inside the kernel), no per-step Python allocation.

What the kernel computes, stage by stage, each following the reference it names (the results
equal `plan_step`'s, fast or reference path, to 1e-9; `tests/planner/test_fast_step.py`):

1. each swarm's bounded Voronoi cells (`planner.reference.tessellate_reference`'s definition:
   the area clipped by the bisectors of the other generators, Sutherland-Hodgman, nearest
   generators first, stopping when the next bisector lies beyond the cell's farthest vertex,
   which cannot cut it), their uniform-density moments about the generator
   (`planner.density.polygon_moments_batch`), centroids with `planner.voronoi._assemble`'s
   empty- and negligible-cell rules, and each swarm's coverage cost (`coverage_cost`);
2. Lloyd's law for the swarms' own gains and for each view of the gains (`lloyd_velocity`,
   `planner.params._view_gains`);
3. every vehicle's ORCA lines and LP (`planner.fast_orca._orca_batch`'s loop, the same
   compiled helpers) over its neighbours within the `planner.neighbours.neighbour_limits`
   distance, nearest first as `neighbour_table` orders them, found on a cell grid built once
   per step; the lines that permit the whole max-speed disc (most of them: in the bench's
   dense scene ~13 of ~75) are left out of the LP, which they cannot change
   (`planner.fast_kernel._vehicle_lines`), and the LP keeps the tolerance of the full set;
4. the deadlock resolution (`planner.deadlock`: blocked, head-on pairs among the pairs close
   enough to be head-on, sidestep LPs, holds);
5. the safety pass over candidate pairs (`planner.safety.safety_pass`, `_pair_factors`),
   with the half-gap caps between vehicles of different views (`planner_groups`) first; the
   pairs come from a cell grid in no particular order (every rule is a minimum over pairs).

Non-cooperative vehicles (`planner.params.NonCooperative`, `step(..., noncooperative=)`, new
every step) are computed inside the kernel as `plan_step` defines them (`planner.fast_noncoop`):
their given velocity as their reference and result, the grown disc, each other vehicle's line
toward them with responsibility 1 over their horizon, merged into its LP rows in the same order,
and the safety pass leaving them unscaled (each a group of its own for the half-gap rule). A
step without them runs exactly the code and the numbers it ran before.

Supported: a `UniformDensity` and no free space, any number of swarms, views and modes. A step
the kernel does not take (coincident generators, whose shared cells `planner.voronoi` defines
its own way) runs through `plan_step` instead, into the same buffers, and says so
(`FastStep.compiled`). Other densities and free spaces: use `plan_step` (`StepPlanner.supports`).

Single-threaded on purpose, as `planner.fast_orca`. The kernel (`planner.fast_kernel`) calls the
compiled helpers of `planner.fast_cells` (stage 1), `planner.fast_safety` (the cell grids, stage
5), `planner.fast_orca` and `planner.neighbours`; numba's disk cache (`cache=True`) is keyed on
`planner/fast_kernel.py`'s own source only, so after an edit to those helpers touch that file (or
clear its `__pycache__`), or the kernel keeps the old helpers' machine code.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.algorithm import plan_step
from planner.area import ConvexArea
from planner.density import Density, UniformDensity
from planner.errors import PlannerInputError
from planner.fast_kernel import (
    _F_COS_HEAD,
    _F_DENSITY,
    _F_DT,
    _F_EDGE_H,
    _F_FLOOR,
    _F_FOREIGN,
    _F_HOLD,
    _F_MARGIN,
    _F_MAX_PROGRESS,
    _F_MIN_SHARE,
    _F_MIN_SPEED,
    _F_PUSHED,
    _F_RETURN,
    _F_TAU,
    _F_TOL,
    _F_TURN_COS,
    _F_TURN_SIN,
    _HELD,
    _I_DEADLOCK,
    _I_ENABLED,
    _I_GROUPS,
    _I_MAX_ROUNDS,
    _I_PREFERRED,
    _I_RUNS_PASS,
    _INFEASIBLE,
    _LIMITED,
    _N_F,
    _N_FLAGS,
    _N_I,
    _NOT_FINITE,
    _SIDESTEP,
    _STOPPED,
    _step_kernel,
)
from planner.fast_cells import tessellation_from_cells
from planner.fast_orca import _EMPTY_SHRUNK_AREA, _OK
from planner.neighbours import DEFAULT_DIST_MARGIN_M
from planner.orca import DEFAULT_RETURN_SPEED_FRACTION
from planner.params import (
    OWN_SWARM_RESPONSIBILITY,
    AvoidanceParams,
    NonCooperative,
    StepResult,
    SwarmParams,
    clearance_floor_m,
    lloyd_deadband_m,
    planner_groups,
)
from planner.params import _contact_radii, _orca_radii, _resolves_deadlocks, _runs_pass, _view_gains
from planner.safety import DEFAULT_MAX_ROUNDS
from planner.scene import _plan_indices
from planner.voronoi import DEFAULT_COINCIDENT_TOL_M, Tessellation, coverage_cost

__all__ = ["FastStep", "StepPlanner", "StepPlanners", "tessellation_from_cells"]


# --------------------------------------------------------------------------- the Python side


@dataclass(frozen=True, eq=False)
class FastStep:
    """One step's results, flat over the vehicles (swarm by swarm, `StepPlanner.swarm_of`).

    The arrays are the planner's buffers: the next `StepPlanner.step` overwrites them (copy what
    must outlive it). Rows of swarms the step did not compute (`StepPlanner.computed`) are 0.
    """

    velocities_enu_m_s: NDArray[np.float64]
    """`(n, 2)` new velocities, ENU m/s (`StepResult.velocities_enu_m_s`, concatenated)."""
    lp_velocities_enu_m_s: NDArray[np.float64]
    """`(n, 2)` the LP's, after the deadlock resolution, before the safety pass."""
    preferred_enu_m_s: NDArray[np.float64]
    """`(n, 2)` Lloyd velocities with each swarm's own gain."""
    centroids_enu_m: NDArray[np.float64]
    """`(n, 2)` centroids of the own swarm's cells."""
    masses: NDArray[np.float64]
    """`(n,)` cell masses."""
    max_violation_m_s: NDArray[np.float64]
    """`(n,)` the LP's largest half-plane violation, m/s."""
    flags: NDArray[np.bool_]
    """`(n, 5)`: infeasible, safety limited, safety stopped, sidestepped, held (the properties)."""
    costs: NDArray[np.float64]
    """`(n_swarms,)` each swarm's coverage cost of the step's positions (`coverage_cost`)."""
    max_speed: NDArray[np.float64]
    """`(1,)`: the largest new speed `|v|`, m/s (rows not computed are 0)."""
    status: NDArray[np.int64]
    """`(2,)`: [1 if the compiled kernel computed the step (0: `plan_step` did), safety fallback]."""

    @property
    def infeasible(self) -> NDArray[np.bool_]:
        return self.flags[:, _INFEASIBLE]

    @property
    def safety_limited(self) -> NDArray[np.bool_]:
        return self.flags[:, _LIMITED]

    @property
    def safety_stopped(self) -> NDArray[np.bool_]:
        return self.flags[:, _STOPPED]

    @property
    def sidestepped(self) -> NDArray[np.bool_]:
        return self.flags[:, _SIDESTEP]

    @property
    def held(self) -> NDArray[np.bool_]:
        return self.flags[:, _HELD]

    @property
    def compiled(self) -> bool:
        """The compiled kernel computed this step (False: it went through `plan_step`)."""
        return bool(self.status[0])

    @property
    def safety_fallback(self) -> bool:
        return bool(self.status[1])


class StepPlanner:
    """`plan_step` for one scene's swarms, validated once, one compiled call per step.

    `swarms`, `area`, `density`, `params`, `plan_for`: as `plan_step`'s. `vehicle_counts`: each
    swarm's number of vehicles, fixed for the planner's life (`StepPlanners` keeps one planner
    per set of counts). The non-cooperative vehicles are per step (`step`). `StepPlanner.supports(density,
    free_space)` says whether the compiled kernel takes the scene (a uniform density, no free
    space); the constructor refuses what it does not.
    """

    def __init__(
        self,
        swarms: Sequence[SwarmParams],
        area: ConvexArea,
        *,
        density: Density,
        params: AvoidanceParams,
        vehicle_counts: Sequence[int],
        plan_for: Sequence[int | str] | None = None,
    ) -> None:
        if not self.supports(density):
            raise PlannerInputError(
                f"StepPlanner: the compiled step takes a UniformDensity, got {type(density).__name__}"
            )
        if not isinstance(area, ConvexArea):
            raise PlannerInputError(f"area must be a planner.area.ConvexArea, got {type(area).__name__}")
        if len(swarms) == 0 or len(vehicle_counts) != len(swarms):
            raise PlannerInputError(
                f"need one vehicle count per swarm: {len(vehicle_counts)} counts, {len(swarms)} swarms"
            )
        counts = [int(c) for c in vehicle_counts]
        if min(counts) < 1:
            raise PlannerInputError(f"vehicle_counts: every swarm needs a vehicle, got {counts}")
        self.swarms = tuple(swarms)
        self.area = area
        self.density = density
        self.params = params
        self.plan_for = None if plan_for is None else tuple(plan_for)
        self.vehicle_counts = tuple(counts)
        n_swarms = len(swarms)
        n = sum(counts)
        self.n_vehicles = n
        self.swarm_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.swarm_of = np.repeat(np.arange(n_swarms), counts).astype(np.int64)
        planners = _plan_indices(plan_for, swarms)
        self.planned = tuple(s in planners for s in range(n_swarms))

        # Views of the gains, in plan_step's order; which rows each view computes and writes.
        views: dict[tuple[float, ...], list[int]] = {}
        for s in planners:
            views.setdefault(_view_gains(s, swarms, params), []).append(s)
        view_gain = np.array([[g[s] for s in self.swarm_of] for g in views], dtype=float).reshape(-1, n)
        member = np.array([[s in m for s in self.swarm_of] for m in views.values()], dtype=bool).reshape(-1, n)
        runs_pass = params.enabled and _runs_pass(params)
        target = np.ones_like(member) if runs_pass else member.copy()
        write = np.zeros_like(member)
        source: list[int | None] = [None] * n_swarms
        for v, members in enumerate(views.values()):
            shown = range(n_swarms) if runs_pass else members
            for s in shown:
                if source[s] is not None and s not in members:
                    continue
                source[s] = v
        for s, view in enumerate(source):
            if view is not None:
                write[view, self.swarm_of == s] = True
        if not params.enabled:
            source = [s if s in planners else None for s in range(n_swarms)]
        self.computed = tuple(v is not None for v in source)

        radii = _orca_radii(swarms, params)
        rule = params.deadlock_rule
        fp = np.zeros(_N_F)
        fp[_F_TAU] = params.tau_s
        fp[_F_DT] = params.dt_s
        fp[_F_EDGE_H] = params.edge_horizon_s
        fp[_F_FOREIGN] = params.foreign_responsibility
        fp[_F_FLOOR] = clearance_floor_m(swarms, params)
        fp[_F_DENSITY] = float(cast(UniformDensity, density).value_per_m2)  # supports() checked the type
        fp[_F_TOL] = DEFAULT_COINCIDENT_TOL_M
        fp[_F_MIN_SHARE] = min(OWN_SWARM_RESPONSIBILITY, params.foreign_responsibility)
        fp[_F_MARGIN] = DEFAULT_DIST_MARGIN_M
        fp[_F_RETURN] = DEFAULT_RETURN_SPEED_FRACTION
        fp[_F_MIN_SPEED] = rule.min_speed_m_s
        fp[_F_MAX_PROGRESS] = rule.max_progress
        fp[_F_COS_HEAD] = np.cos(rule.head_on_angle_rad)
        fp[_F_TURN_COS] = np.cos(rule.angle_rad)
        fp[_F_TURN_SIN] = np.sin(rule.angle_rad)
        fp[_F_HOLD] = rule.hold_distance_m
        fp[_F_PUSHED] = rule.pushed_back_distance_m
        ip = np.zeros(_N_I, dtype=np.int64)
        ip[_I_ENABLED] = int(params.enabled)
        ip[_I_PREFERRED] = int(params.reference == "preferred")
        ip[_I_RUNS_PASS] = int(runs_pass)
        ip[_I_DEADLOCK] = int(params.enabled and _resolves_deadlocks(params))
        ip[_I_MAX_ROUNDS] = DEFAULT_MAX_ROUNDS
        view_of = planner_groups(swarms, params)
        ip[_I_GROUPS] = int(view_of is not None)
        group = (
            np.zeros(n, dtype=np.int64)
            if view_of is None
            else np.ascontiguousarray(view_of[self.swarm_of], dtype=np.int64)
        )
        if params.boundary:
            norms = np.hypot(area.edge_normals[:, 0], area.edge_normals[:, 1])
            normals = np.ascontiguousarray(area.edge_normals / norms[:, None])  # as fast_orca
            offsets = np.array(area.edge_offsets, dtype=float)
        else:
            normals, offsets = np.zeros((0, 2)), np.zeros(0)
        k = len(area.vertices_enu_m)
        # A convex k-gon clipped by half-planes keeps at most k + (cuts) vertices; a Voronoi
        # cell has a handful of edges, so k + 64 is room to spare (`_clip` refuses to overflow:
        # such a step goes through plan_step).
        max_vertices = k + min(2 * max(counts), 64) + 2
        self._consts = (
            self.swarm_start,
            self.swarm_of,
            np.array(area.vertices_enu_m, dtype=float),
            normals,
            offsets,
            np.ascontiguousarray(radii[self.swarm_of]),
            np.ascontiguousarray(_contact_radii(swarms)[self.swarm_of]),
            np.array([swarms[int(s)].max_speed_m_s for s in self.swarm_of], dtype=float),
            np.array([lloyd_deadband_m(params, swarms[int(s)]) for s in self.swarm_of], dtype=float),
            np.array([swarms[int(s)].gain for s in self.swarm_of], dtype=float),
            np.ascontiguousarray(view_gain),
            np.ascontiguousarray(target),
            np.ascontiguousarray(write),
            group,
            fp,
            ip,
        )
        self._cell_buf = np.zeros((n, max_vertices, 2))
        self._cell_count = np.zeros(n, dtype=np.int64)
        self._scratch_poly = np.zeros((2, max_vertices, 2))
        self._scratch_n = np.zeros(n)
        self._scratch_done = np.zeros(n, dtype=bool)
        self._scratch_area = np.zeros(n)
        # The step's non-cooperative vehicles, flat (`step(..., noncooperative=)` fills them);
        # the all-False pair stands for None and is never written.
        self._nc_none = (np.zeros(n, dtype=bool), np.zeros(n))
        self._nc_given = (np.zeros(n, dtype=bool), np.zeros(n))
        self._nc_ids = np.zeros(n, dtype=np.int64)  # the kernel's scratch
        self.result = FastStep(
            velocities_enu_m_s=np.zeros((n, 2)),
            lp_velocities_enu_m_s=np.zeros((n, 2)),
            preferred_enu_m_s=np.zeros((n, 2)),
            centroids_enu_m=np.zeros((n, 2)),
            masses=np.zeros(n),
            max_violation_m_s=np.zeros(n),
            flags=np.zeros((n, _N_FLAGS), dtype=bool),
            costs=np.zeros(n_swarms),
            max_speed=np.zeros(1),
            status=np.zeros(2, dtype=np.int64),
        )
        r = self.result
        self._outs = (
            r.velocities_enu_m_s,
            r.lp_velocities_enu_m_s,
            r.preferred_enu_m_s,
            r.centroids_enu_m,
            r.masses,
            r.max_violation_m_s,
            r.flags,
            r.costs,
            r.max_speed,
            self._cell_buf,
            self._cell_count,
            self._scratch_poly,
            self._scratch_n,
            self._scratch_done,
            self._scratch_area,
        )

    @staticmethod
    def supports(density: Density | None, free_space: object | None = None) -> bool:
        """Whether the compiled step takes a scene with this density and free space."""
        return type(density) is UniformDensity and free_space is None

    def step(
        self,
        positions_enu_m: NDArray[np.float64],
        velocities_enu_m_s: NDArray[np.float64],
        *,
        noncooperative: NonCooperative | None = None,
    ) -> FastStep:
        """One step from `positions_enu_m (n, 2)` and the current `velocities_enu_m_s (n, 2)`,
        vehicles swarm by swarm; returns `self.result`, overwritten by the next step.

        `noncooperative` (None: every vehicle runs Algorithm 1): this step's non-cooperative
        vehicles, one `(n_s,)` flag and margin array per swarm as `plan_step` takes them (they
        change from step to step); the planner copies them into its own flat buffers, so a
        step allocates nothing more, and none with None. None of them may be in a swarm this
        planner plans. The results equal `plan_step(..., noncooperative=)`'s: such a vehicle's
        rows are its given velocity, never limited by the pass."""
        flags, margin = self._nc_none
        horizon_s = 0.0
        if noncooperative is not None and noncooperative.any():
            flags, margin = self._noncooperative_buffers(noncooperative)
            horizon_s = float(noncooperative.horizon_s)
        else:
            noncooperative = None
        pos = positions_enu_m
        vel = velocities_enu_m_s
        if not (type(pos) is np.ndarray and pos.dtype == np.float64 and pos.flags.c_contiguous):
            pos = np.ascontiguousarray(pos, dtype=float)
        if not (type(vel) is np.ndarray and vel.dtype == np.float64 and vel.flags.c_contiguous):
            vel = np.ascontiguousarray(vel, dtype=float)
        n = self.n_vehicles
        if pos.shape != (n, 2) or vel.shape != (n, 2):
            raise PlannerInputError(
                f"positions and velocities must have shape ({n}, 2), got {pos.shape} and {vel.shape}"
            )
        status, fallback = _step_kernel(pos, vel, flags, margin, horizon_s, self._nc_ids, *self._consts, *self._outs)
        if status == _OK:
            self.result.status[0] = 1
            self.result.status[1] = int(fallback)
            return self.result
        if status == _NOT_FINITE:
            raise PlannerInputError("positions and velocities must be finite (NaN or infinite found)")
        if status == _EMPTY_SHRUNK_AREA:
            raise PlannerInputError("the area shrunk by the margin is empty (edges too close)")
        return self._step_by_plan_step(pos, vel, noncooperative)

    def _noncooperative_buffers(self, noncooperative: NonCooperative) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """`noncooperative` flat, in the planner's buffers: `(n,)` flags and `(n,)` margins (0
        where cooperative), checked as `plan_step` checks them."""
        counts = [int(np.shape(f)[0]) for f in noncooperative.flags]
        if counts != list(self.vehicle_counts):
            raise PlannerInputError(
                f"noncooperative: flags for {counts} vehicles per swarm, the planner has {list(self.vehicle_counts)}"
            )
        flags, margin = self._nc_given
        for s, planned in enumerate(self.planned):
            sl = slice(int(self.swarm_start[s]), int(self.swarm_start[s + 1]))
            flags[sl] = noncooperative.flags[s]
            if planned and flags[sl].any():
                raise PlannerInputError(
                    f"noncooperative: swarm {self.swarms[s].name!r} is planned here; "
                    "its vehicles cannot be non-cooperative"
                )
            margin[sl] = noncooperative.margin_m[s]
        margin[~flags] = 0.0
        return flags, margin

    def _step_by_plan_step(
        self, pos: NDArray[np.float64], vel: NDArray[np.float64], noncooperative: NonCooperative | None = None
    ) -> FastStep:
        """A step the kernel does not take (coincident generators): `plan_step`, into the buffers."""
        bounds = self.swarm_start
        split = [slice(bounds[s], bounds[s + 1]) for s in range(len(self.swarms))]
        step = plan_step(
            [pos[sl] for sl in split],
            [vel[sl] for sl in split],
            self.swarms,
            self.area,
            density=self.density,
            params=self.params,
            plan_for=self.plan_for,
            noncooperative=noncooperative,
        )
        self._fill_from(step, pos, split)
        return self.result

    def _fill_from(self, step: StepResult, pos: NDArray[np.float64], split: list[slice]) -> None:
        r = self.result
        r.flags[:] = False
        for s, sl in enumerate(split):
            tess = step.tessellations[s]
            r.centroids_enu_m[sl] = step.centroids_enu_m[s]
            r.masses[sl] = tess.masses
            r.preferred_enu_m_s[sl] = step.preferred_enu_m_s[s]
            r.costs[s] = coverage_cost(pos[sl], cast(Tessellation, tess), self.density)  # no free space here
            for name, target in (
                ("velocities_enu_m_s", r.velocities_enu_m_s),
                ("lp_velocities_enu_m_s", r.lp_velocities_enu_m_s),
                ("max_violation_m_s", r.max_violation_m_s),
            ):
                value = getattr(step, name)[s]
                target[sl] = 0.0 if value is None else value
            for column, name in enumerate(("infeasible", "safety_limited", "safety_stopped", "sidestepped", "held")):
                value = getattr(step, name)[s]
                r.flags[sl, column] = False if value is None else value
        r.max_speed[0] = float(np.linalg.norm(r.velocities_enu_m_s, axis=1).max())
        r.status[0] = 0
        r.status[1] = int(step.safety_fallback)

    def tessellations(self, positions_enu_m: NDArray[np.float64]) -> tuple[Tessellation, ...]:
        """Each swarm's tessellation of the last step's positions (`positions_enu_m (n, 2)`, the
        ones given to it), from the kernel's cells: `planner.voronoi.Tessellation`s with the
        step's masses and centroids (their cells equal `tessellate`'s up to rounding, possibly
        with a repeated vertex where generators are cocircular). Only after a compiled step."""
        if not self.result.compiled:
            raise PlannerInputError("tessellations: the last step went through plan_step")
        r = self.result
        return tuple(
            tessellation_from_cells(
                self._cell_buf,
                self._cell_count,
                r.masses,
                r.centroids_enu_m,
                positions_enu_m,
                int(self.swarm_start[s]),
                int(self.swarm_start[s + 1]),
            )
            for s in range(len(self.swarms))
        )

    def step_per_swarm(
        self,
        positions_enu_m: Sequence[ArrayLike],
        velocities_enu_m_s: Sequence[ArrayLike],
        *,
        noncooperative: NonCooperative | None = None,
    ) -> FastStep:
        """`step` from one `(n_s, 2)` array per swarm, as `plan_step` takes them."""
        return self.step(
            np.concatenate(positions_enu_m), np.concatenate(velocities_enu_m_s), noncooperative=noncooperative
        )

    def split(self, values: NDArray[Any]) -> tuple[NDArray[Any] | None, ...]:
        """A flat `(n, ...)` array as one copy per swarm, `None` for swarms not computed."""
        b = self.swarm_start
        return tuple(values[b[s] : b[s + 1]].copy() if self.computed[s] else None for s in range(len(self.swarms)))


class StepPlanners:
    """`StepPlanner`s for one area and density, one per (swarms, params, vehicle counts,
    plan_for), built on first use and kept, the least recently used dropped past
    `max_planners`.

    A planner's vehicle counts are fixed, and in flight the number of foreign vehicles observed
    changes from step to step (tracks appear and time out), as may the swarms' measured margins:
    building a planner costs 0.05 ms for 2 x 4 (about three of its 0.02 ms steps) and 0.8 ms for
    10 x 100 (a fifth of its step), measured on the bench's scenes (the kernel is compiled once,
    not per planner); a kept one is found in 2-5 us. So a flight calls `get(...)` every step and
    builds only when the scene's shape is new. The planners share nothing: a `FastStep` stays
    valid until the next step of the same planner.
    """

    def __init__(self, area: ConvexArea, *, density: Density, max_planners: int = 16) -> None:
        if not StepPlanner.supports(density):
            raise PlannerInputError(
                f"StepPlanners: the compiled step takes a UniformDensity, got {type(density).__name__}"
            )
        if max_planners < 1:
            raise PlannerInputError(f"StepPlanners: max_planners must be >= 1, got {max_planners}")
        self.area = area
        self.density = density
        self.max_planners = int(max_planners)
        self._planners: OrderedDict[tuple[object, ...], StepPlanner] = OrderedDict()

    def get(
        self,
        swarms: Sequence[SwarmParams],
        *,
        params: AvoidanceParams,
        vehicle_counts: Sequence[int],
        plan_for: Sequence[int | str] | None = None,
    ) -> StepPlanner:
        """The planner for these swarms (frozen values, compared by value), parameters, counts
        and `plan_for`: the kept one, or a new `StepPlanner` (whose checks apply)."""
        key = (
            tuple(swarms),
            params,
            tuple(int(c) for c in vehicle_counts),
            None if plan_for is None else tuple(plan_for),
        )
        planner = self._planners.get(key)
        if planner is not None:
            self._planners.move_to_end(key)
            return planner
        planner = StepPlanner(
            swarms, self.area, density=self.density, params=params, vehicle_counts=vehicle_counts, plan_for=plan_for
        )
        self._planners[key] = planner
        if len(self._planners) > self.max_planners:
            self._planners.popitem(last=False)
        return planner

    def __len__(self) -> int:
        return len(self._planners)
