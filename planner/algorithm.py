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
  per vehicle against all others, the all-pairs safety pass. `planner.reference.plan_step_reference` is the
  literal per-agent loop of the paper.

With a free space F (`free_space=`; None keeps every result above bit for bit):

- the cells are each swarm's Voronoi cells in `area` cut by F, their masses and centroids over
  the free part (`planner.freecells`);
- Lloyd's law aims at the next point of the shortest free path to a reachable target
  (`planner.freepath`: the centroid, or its projection onto the cell's part in F eroded by the
  disc, Breitenmoser et al. 2010), `u = c (w - x)` limited to the max speed; the other swarms'
  preferred velocities are estimated the same way (the waypoints do not depend on the gain);
- the zones and F's outer ring are RVO2's static obstacles (`planner.obstacles`, horizon
  `AvoidanceParams.obstacle_horizon_s`, built around the same reference velocity as the
  vehicle's own ORCA lines: the preferred one in the paper's variant, RVO2's current one for
  `reference="current"`), their lines first and never relaxed, in place of the area edges; the compiled path has no obstacles, so the fast path builds the vehicles'
  half-planes for all pairs in one numpy pass and solves the LPs one vehicle at a time
  (`_free_fast_lps`), the reference path as without a free space;
- "safe" mode limits each velocity so the disc's straight step stays in F
  (`planner.freepath.zone_limit`) before the safety pass.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, TypeAlias, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.deadlock import DeadlockRule, blocked_vehicles, holding_vehicles, sidestep_objectives
from planner.errors import PlannerInputError
from planner.fast_orca import orca_velocities_fast, pair_responsibility
from planner.neighbours import neighbour_limits, neighbour_table
from planner.orca import (
    HalfPlanes,
    boundary_halfplanes,
    orca_halfplanes,
    orca_halfplanes_batch,
    solve_velocity,
)
from planner.freecells import FreeTessellation, tessellate_free_many
from planner.freepath import free_waypoints, roadmap, zone_limit
from planner.obstacles import Obstacles, obstacle_halfplanes
from planner.safety import safety_pass
from planner.voronoi import Tessellation, tessellate, tessellate_many

if TYPE_CHECKING:
    from planner.area import ConvexArea
    from planner.density import Density
    from planner.freespace import FreeSpace
    from planner.linear_program import LPResult

OWN_SWARM_RESPONSIBILITY = 0.5
"""Share of avoidance inside one swarm: ORCA's reciprocal half (van den Berg et al. 2011)."""

DEFAULT_CLEARANCE_FLOOR_FRACTION = 0.05
"""Default clearance floor: this fraction of the smallest vehicle radius."""

DEFAULT_LLOYD_DEADBAND = 0.015
"""Default Lloyd dead band (`AvoidanceParams.lloyd_deadband`): 1.5 % of the vehicle's radius,
3 mm for the paper's 0.2 m discs, 3 cm for a 2 m drone (the smallest of 1, 1.5 and 2.5 % with
which both dense scenes of `benchmarks/settling.py` settled in every run)."""


@dataclass(frozen=True)
class SwarmParams:
    """One swarm's vehicles: all alike (the paper's swarms are homogeneous)."""

    name: str
    """Swarm name, unique in a mission."""
    radius_m: float
    """Disc radius of each vehicle, metres."""
    max_speed_m_s: float
    """Horizontal speed limit, m/s: Lloyd's law and the LP are limited to it."""
    gain: float
    """Lloyd gain `c` of `u = c (CM - x)`, 1/s."""
    safety_margin_m: float = 0.0
    """Extra radius every planner keeps around this swarm's vehicles (e.g. position error), m."""

    def __post_init__(self) -> None:
        for field_name in ("radius_m", "max_speed_m_s", "gain"):
            value = getattr(self, field_name)
            if not (np.isfinite(value) and value > 0):
                raise PlannerInputError(f"swarm {self.name!r}: {field_name} must be positive, got {value}")
        if not (np.isfinite(self.safety_margin_m) and self.safety_margin_m >= 0):
            raise PlannerInputError(
                f"swarm {self.name!r}: safety_margin_m must be >= 0, got {self.safety_margin_m}"
            )


@dataclass(frozen=True)
class AvoidanceParams:
    """How a planner avoids: Algorithm 1's parameters and the collision-free extensions."""

    enabled: bool = True
    """False: plain Lloyd coverage (the paper's Example 1), no ORCA, no boundary, no pass."""
    tau_s: float = 0.1
    """ORCA time horizon, s (the paper: one iteration, i.e. `dt_s`)."""
    dt_s: float = 0.1
    """Control period, s: also ORCA's horizon for pairs already overlapping (RVO2)."""
    reference: Literal["preferred", "current"] = "preferred"
    """Half-planes from preferred velocities (the paper) or current velocities (standard ORCA)."""
    foreign_responsibility: float = 0.5
    """Share of avoidance taken toward another swarm's vehicle: 1/2 (assumption 2) up to 1."""
    estimated_gain: float | None = None
    """Gain assumed for other swarms' vehicles (line 10's c-hat); None: the planner's own gain."""
    boundary: bool = True
    """Area edges as hard constraints keeping every centre inside."""
    mode: Literal["paper", "safe"] = "safe"
    """"paper": Algorithm 1 as stated. "safe": radius buffer for ORCA plus the safety pass."""
    safe_margin_m: float = 0.02
    """"safe" only: radius added for ORCA (not for the safety pass, nor for the metrics), m."""
    safety_pass: bool = True
    """"safe" only: run the post-LP safety pass (False only to measure what the margin does alone)."""
    min_clearance_m: float | None = None
    """"safe" only: the clearance floor, m, the safety pass keeps between discs (radius plus
    `safety_margin_m`) instead of 0: a pair at least this far apart stays so along the step's
    straight-line motion, a pair closer may only separate. None: `DEFAULT_CLEARANCE_FLOOR_FRACTION`
    of the smallest radius among the step's swarms (`clearance_floor_m`); 0: discs may touch."""
    deadlock_resolution: bool = True
    """"safe" only: `planner.deadlock` breaks the stand-offs in which ORCA and Lloyd's law stall
    or creep: a blocked vehicle meeting another head-on in a swap sidesteps to
    its right (a deterministic right-hand rule), one left creeping or pushed back holds still,
    decided alike by every planner from what it observes. False: the LP's velocities as they are."""
    lloyd_deadband: float = DEFAULT_LLOYD_DEADBAND
    """With the deadlock resolution (avoidance on, "safe" mode): Lloyd's dead band, a fraction of
    the vehicle's radius; a vehicle closer than this to its own cell's centroid is given the
    preferred velocity 0 (its own, and as every other planner estimates it). Lloyd's iteration
    converges linearly and, once avoidance has bent the equilibrium, some cells follow their
    vehicle almost one to one: vehicles were seen creeping at 1-3 mm/s, 2 mm from their
    centroids, for hundreds of steps (`benchmarks/settling.py`). 0: the law as written."""
    deadlock_rule: DeadlockRule = DeadlockRule()
    """The resolution's thresholds (`planner.deadlock.DeadlockRule`)."""
    tau_obst_s: float | None = None
    """With a free space only: ORCA's horizon for the static obstacles (the zones and F's outer
    ring, RVO2's `timeHorizonObst`), s. None: max(tau_s, dt_s), so that a velocity the obstacle
    lines permit keeps the disc off every zone for the whole step."""
    boundary_horizon_s: float | None = None
    """Horizon of a convex area's edge constraints, s: the centre may approach an edge at most at
    its distance to it over this horizon, `n . v <= d / h`. None (or anything below `dt_s`):
    `dt_s`, the paper's kinematic vehicle, which may run at full speed until its last step
    before the edge. A real vehicle lags its setpoint; one with a first-order response of time
    constant T, told to stop at the edge from full speed, overshoots it by about `v T`
    (ArduCopter: 0.25-0.9 m at 3 m/s). With `h >= 4 T` its approach `T d'' + d' + d / h = 0`
    is damped: it slows down to the edge without crossing it (`fly` sets `h` from the fitted
    response time, `bridge.flight.controller.EDGE_HORIZON_PER_RESPONSE`). Motion away from or along an
    edge is not constrained, so neither are the equilibria."""

    def __post_init__(self) -> None:
        for field_name in ("tau_s", "dt_s"):
            value = getattr(self, field_name)
            if not (np.isfinite(value) and value > 0):
                raise PlannerInputError(f"avoidance: {field_name} must be positive, got {value}")
        if self.reference not in ("preferred", "current"):
            raise PlannerInputError(
                f"avoidance: reference must be 'preferred' or 'current', got {self.reference!r}"
            )
        if self.mode not in ("paper", "safe"):
            raise PlannerInputError(f"avoidance: mode must be 'paper' or 'safe', got {self.mode!r}")
        if not (np.isfinite(self.lloyd_deadband) and 0.0 <= self.lloyd_deadband < 1.0):
            raise PlannerInputError(f"avoidance: lloyd_deadband must be in [0, 1), got {self.lloyd_deadband}")
        if not (0.0 < self.foreign_responsibility <= 1.0):
            raise PlannerInputError(
                "avoidance: foreign_responsibility must be in (0, 1], "
                f"got {self.foreign_responsibility}"
            )
        if self.estimated_gain is not None and not (
            np.isfinite(self.estimated_gain) and self.estimated_gain > 0
        ):
            raise PlannerInputError(
                f"avoidance: estimated_gain must be positive or None, got {self.estimated_gain}"
            )
        if not (np.isfinite(self.safe_margin_m) and self.safe_margin_m >= 0):
            raise PlannerInputError(
                f"avoidance: safe_margin_m must be >= 0, got {self.safe_margin_m}"
            )
        if self.min_clearance_m is not None and not (
            np.isfinite(self.min_clearance_m) and self.min_clearance_m >= 0
        ):
            raise PlannerInputError(
                f"avoidance: min_clearance_m must be >= 0 or None, got {self.min_clearance_m}"
            )
        if self.boundary_horizon_s is not None and not (
            np.isfinite(self.boundary_horizon_s) and self.boundary_horizon_s > 0
        ):
            raise PlannerInputError(
                f"avoidance: boundary_horizon_s must be positive or None, got {self.boundary_horizon_s}"
            )
        if self.tau_obst_s is not None and not (np.isfinite(self.tau_obst_s) and self.tau_obst_s > 0):
            raise PlannerInputError(
                f"avoidance: tau_obst_s must be positive or None, got {self.tau_obst_s}"
            )

    @property
    def edge_horizon_s(self) -> float:
        """`boundary_horizon_s`, at least `dt_s` (`dt_s` when None)."""
        return max(self.dt_s, float(self.boundary_horizon_s or 0.0))

    @property
    def obstacle_horizon_s(self) -> float:
        """`tau_obst_s`, or max(tau_s, dt_s) when None."""
        return float(self.tau_obst_s) if self.tau_obst_s is not None else max(self.tau_s, self.dt_s)


@dataclass(frozen=True)
class StepResult:
    """One planner step. Every field is a tuple with one entry per swarm, in input order.

    Entries of swarms not in `plan_for` are estimates where the step needed them ("safe" mode
    runs every vehicle's LP) and None where it did not.
    """

    planned: tuple[bool, ...]
    """The swarm was in `plan_for`: its velocities are commands, not estimates."""
    velocities_enu_m_s: tuple[NDArray[np.float64] | None, ...]
    """New velocities `(n_s, 2)`, ENU m/s: the LP's, after the safety pass in "safe" mode."""
    lp_velocities_enu_m_s: tuple[NDArray[np.float64] | None, ...]
    """The LP's velocities `(n_s, 2)` before the safety pass (equal in "paper" mode), after the
    deadlock resolution's sidesteps and holds in "safe" mode."""
    preferred_enu_m_s: tuple[NDArray[np.float64], ...]
    """Lloyd velocities `(n_s, 2)` with the swarm's own gain, limited to its max speed."""
    centroids_enu_m: tuple[NDArray[np.float64], ...]
    """Centroids `(n_s, 2)` of the swarm's own Voronoi cells (of their free parts with a free space)."""
    tessellations: tuple[Tessellation | FreeTessellation, ...]
    """Each swarm's bounded Voronoi tessellation of the area (with a free space, its cells cut
    by F: `planner.freecells.FreeTessellation`)."""
    infeasible: tuple[NDArray[np.bool_] | None, ...]
    """`(n_s,)`: the LP had no feasible point (the least-violating fallback was taken)."""
    max_violation_m_s: tuple[NDArray[np.float64] | None, ...]
    """`(n_s,)`: the LP result's largest half-plane violation (0 when feasible), m/s."""
    safety_limited: tuple[NDArray[np.bool_] | None, ...]
    """`(n_s,)`: the safety pass scaled the vehicle's velocity down."""
    safety_stopped: tuple[NDArray[np.bool_] | None, ...]
    """`(n_s,)`: the safety pass stopped the vehicle."""
    safety_fallback: bool = field(default=False)
    """Some planner's safety pass needed its stop-everyone-in-conflict fallback."""
    sidestepped: tuple[NDArray[np.bool_] | None, ...] = field(default=())
    """`(n_s,)` per swarm: the deadlock resolution turned the vehicle's LP objective to its right
    (`planner.deadlock`, head-on sidestep); None where the step did not compute the swarm."""
    held: tuple[NDArray[np.bool_] | None, ...] = field(default=())
    """`(n_s,)` per swarm: the deadlock resolution held the blocked vehicle still (stand-off)."""
    waypoints_enu_m: tuple[NDArray[np.float64], ...] = field(default=())
    """With a free space: each swarm's next free-path points `(n_s, 2)`, the `w` of
    `u = c (w - x)` (`planner.freepath`); empty without one (w is the centroid)."""
    zone_limited: tuple[NDArray[np.bool_] | None, ...] = field(default=())
    """With a free space: `(n_s,)` per swarm, the zone limit (`planner.freepath.zone_limit`)
    slowed the vehicle so its disc stays in F; empty without one."""


def lloyd_velocity(
    positions_enu_m: ArrayLike, centroids_enu_m: ArrayLike, *, gain: float, max_speed_m_s: float,
    deadband_m: float = 0.0, goals_enu_m: ArrayLike | None = None,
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
        u[off[:, 0] ** 2 + off[:, 1] ** 2 < deadband_m ** 2] = 0.0
    return u


# --- input handling -----------------------------------------------------------------------


def _as_swarm_arrays(
    values: Sequence[ArrayLike], counts: Sequence[int] | None, what: str
) -> list[NDArray[np.float64]]:
    arrays = []
    for s, value in enumerate(values):
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
            raise PlannerInputError(f"{what}[{s}] must have shape (n_s >= 1, 2), got {arr.shape}")
        if counts is not None and arr.shape[0] != counts[s]:
            raise PlannerInputError(
                f"{what}[{s}] has {arr.shape[0]} rows, positions_enu_m[{s}] has {counts[s]}"
            )
        if not np.all(np.isfinite(arr)):
            raise PlannerInputError(f"{what}[{s}] contains NaN or infinite values")
        arrays.append(arr)
    return arrays


def _plan_indices(plan_for: Sequence[int | str] | None, swarms: Sequence[SwarmParams]) -> list[int]:
    if plan_for is None:
        return list(range(len(swarms)))
    names = [s.name for s in swarms]
    out = []
    for item in plan_for:
        if isinstance(item, str):
            if item not in names:
                raise PlannerInputError(f"plan_for: no swarm named {item!r} (swarms: {names})")
            out.append(names.index(item))
        elif isinstance(item, (int, np.integer)) and 0 <= int(item) < len(swarms):
            out.append(int(item))
        else:
            raise PlannerInputError(f"plan_for: {item!r} is not a swarm index or name")
    return sorted(set(out))


@dataclass(frozen=True)
class _Scene:
    """Validated step inputs, flattened over swarms (vehicle order: swarm by swarm)."""

    positions: list[NDArray[np.float64]]
    velocities: list[NDArray[np.float64]]
    pos_all: NDArray[np.float64]
    vel_all: NDArray[np.float64]
    swarm_of: NDArray[np.intp]
    offsets: NDArray[np.intp]


def _scene(
    positions_enu_m: Sequence[ArrayLike],
    velocities_enu_m_s: Sequence[ArrayLike],
    swarms: Sequence[SwarmParams],
) -> _Scene:
    if len(positions_enu_m) != len(swarms) or len(velocities_enu_m_s) != len(swarms):
        raise PlannerInputError(
            f"got {len(swarms)} swarms, {len(positions_enu_m)} position arrays and "
            f"{len(velocities_enu_m_s)} velocity arrays: one of each per swarm"
        )
    if len(swarms) == 0:
        raise PlannerInputError("at least one swarm is needed")
    positions = _as_swarm_arrays(positions_enu_m, None, "positions_enu_m")
    counts = [p.shape[0] for p in positions]
    velocities = _as_swarm_arrays(velocities_enu_m_s, counts, "velocities_enu_m_s")
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.intp)
    return _Scene(
        positions=positions,
        velocities=velocities,
        pos_all=np.concatenate(positions),
        vel_all=np.concatenate(velocities),
        swarm_of=np.repeat(np.arange(len(swarms)), counts),
        offsets=offsets,
    )


def _view_gains(planner: int, swarms: Sequence[SwarmParams], params: AvoidanceParams) -> tuple[float, ...]:
    """Gains planner swarm `planner` uses for each swarm: its own, and c-hat for the others."""
    own = swarms[planner].gain
    other = params.estimated_gain if params.estimated_gain is not None else own
    return tuple(own if s == planner else other for s in range(len(swarms)))


def planner_groups(swarms: Sequence[SwarmParams], params: AvoidanceParams) -> NDArray[np.intp] | None:
    """Which view of the gains each swarm's own planner computes, `(n_swarms,)` labels (first
    appearance order), or None when every swarm's planner computes the same view.

    Each swarm's commands come from its own planner's view (`_view_gains`), whatever `plan_for`
    a call takes, so this depends on the swarms and parameters only. Planners of different
    views estimate each other's velocities differently; the safety pass then holds their pairs to
    its estimate-free half-gap rule (`planner.safety`, `groups`), or the velocities flown, each
    from its own planner, could cross the floor between two vehicles of different views.
    """
    labels: dict[tuple[float, ...], int] = {}
    out = np.array(
        [labels.setdefault(_view_gains(s, swarms, params), len(labels)) for s in range(len(swarms))],
        dtype=np.intp,
    )
    return out if len(labels) > 1 else None


def clearance_floor_m(swarms: Sequence[SwarmParams], params: AvoidanceParams) -> float:
    """The clearance floor the safety pass keeps, m: `params.min_clearance_m`, or by default
    `DEFAULT_CLEARANCE_FLOOR_FRACTION` of the smallest radius in `swarms` (0 in "paper" mode,
    which has no pass)."""
    if params.mode != "safe":
        return 0.0
    if params.min_clearance_m is not None:
        return float(params.min_clearance_m)
    return DEFAULT_CLEARANCE_FLOOR_FRACTION * min(s.radius_m for s in swarms)


def _orca_radii(swarms: Sequence[SwarmParams], params: AvoidanceParams) -> NDArray[np.float64]:
    # "safe": the LP's buffer on top of half the floor per vehicle (the module docstring).
    extra = params.safe_margin_m + 0.5 * clearance_floor_m(swarms, params) if params.mode == "safe" else 0.0
    return np.array([s.radius_m + s.safety_margin_m + extra for s in swarms])


def _runs_pass(params: AvoidanceParams) -> bool:
    return params.mode == "safe" and params.safety_pass


def _resolves_deadlocks(params: AvoidanceParams) -> bool:
    return params.mode == "safe" and params.deadlock_resolution


def lloyd_deadband_m(params: AvoidanceParams, swarm: SwarmParams) -> float:
    """The dead band of `swarm`'s Lloyd law, m: `lloyd_deadband` of its radius where the step
    resolves stand-offs (avoidance on, "safe" mode, `deadlock_resolution`), else 0 (the paper's
    law, as Example 1 and the no-avoidance baselines use it)."""
    if not (params.enabled and _resolves_deadlocks(params)):
        return 0.0
    return params.lloyd_deadband * swarm.radius_m


def _contact_radii(swarms: Sequence[SwarmParams]) -> NDArray[np.float64]:
    return np.array([s.radius_m + s.safety_margin_m for s in swarms])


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
            scene.pos_all[k], vel_ref_all[k], radius_of[k], obstacles,
            tau_obst_s=params.obstacle_horizon_s, max_speed_m_s=swarm.max_speed_m_s,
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
        share = np.where(
            scene.swarm_of[others] == s, OWN_SWARM_RESPONSIBILITY, params.foreign_responsibility
        )
        parts.append(
            orca_halfplanes(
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
        )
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
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """Every target vehicle's LP in one compiled call: (velocities (n, 2), infeasible (n,),
    violation (n,)); rows of non-targets get no neighbour lines (cheap, and never used)."""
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
    return res.velocities_enu_m_s, ~res.feasible, res.max_violation_m_s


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
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """`_reference_lps` with obstacles, the vehicles' half-planes built for everyone in one numpy
    pass (`orca_halfplanes_batch`, all pairs, each row nearest first as `_by_distance` orders
    them); the obstacle lines and the LP one vehicle at a time."""
    pos = scene.pos_all
    n = pos.shape[0]
    d = pos[None, :, :] - pos[:, None, :]
    dist_sq = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
    np.fill_diagonal(dist_sq, np.inf)
    neighbours = np.argsort(dist_sq, axis=1, kind="stable")[:, : n - 1]
    share = np.where(
        scene.swarm_of[neighbours] == scene.swarm_of[:, None],
        OWN_SWARM_RESPONSIBILITY, params.foreign_responsibility,
    )
    batch = orca_halfplanes_batch(
        pos, vel_ref_all, radius_of, neighbours, tau_s=params.tau_s, dt_s=params.dt_s,
        responsibility=share,
    )
    lp_v = np.zeros_like(pos)
    infeasible = np.zeros(n, dtype=bool)
    violation = np.zeros(n)
    for k in np.flatnonzero(targets).tolist():
        swarm = swarms[int(scene.swarm_of[k])]
        hard = obstacle_halfplanes(
            pos[k], vel_ref_all[k], radius_of[k], obstacles,
            tau_obst_s=params.obstacle_horizon_s, max_speed_m_s=swarm.max_speed_m_s,
        )
        res = solve_velocity(
            HalfPlanes.concatenate(hard, batch.for_agent(k)), pref_all[k], swarm.max_speed_m_s,
            n_hard=len(hard.points),
        )
        lp_v[k] = res.velocity_enu_m_s
        infeasible[k] = not res.feasible
        violation[k] = res.max_violation_m_s
    return lp_v, infeasible, violation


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
    """
    scene = _scene(positions_enu_m, velocities_enu_m_s, swarms)
    planners = _plan_indices(plan_for, swarms)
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
        free_tessellations = tessellate_free_many(scene.positions, area, free_space, density)
        tessellations = free_tessellations
        centroids = tuple(np.asarray(t.centroids_enu_m, dtype=float) for t in tessellations)
        goals = _free_goals(scene.positions, free_tessellations, free_space, swarms, params)
        obstacles = _obstacles_of(free_space)

    def prefs(gains: Sequence[float]) -> list[NDArray[np.float64]]:
        return [
            lloyd_velocity(
                scene.positions[s], centroids[s], goals_enu_m=goals[s],
                gain=gains[s], max_speed_m_s=swarms[s].max_speed_m_s,
                deadband_m=lloyd_deadband_m(params, swarms[s]),
            )
            for s in range(n_swarms)
        ]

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
        if fast:
            # The neighbour table depends on positions, radii and speed bounds only, not on
            # the gains of a view: one table and one share table for the whole step.
            if params.reference == "preferred":
                ref_speed = None  # preferred velocities are limited to the max speeds
            else:
                ref_speed = float(np.max(np.hypot(scene.vel_all[:, 0], scene.vel_all[:, 1])))
            limits = neighbour_limits(
                radius_of, max_speed_of, tau_s=params.tau_s,
                min_responsibility=min(OWN_SWARM_RESPONSIBILITY, params.foreign_responsibility),
                ref_speed_m_s=ref_speed,
            )
            table = neighbour_table(
                scene.pos_all, neighbour_dist_m=limits.neighbour_dist_m, max_neighbours=None
            )
            share: float | NDArray[np.float64]
            if params.foreign_responsibility == OWN_SWARM_RESPONSIBILITY:
                share = OWN_SWARM_RESPONSIBILITY  # one share for every pair: no (n, k) table
            else:
                share = pair_responsibility(
                    scene.swarm_of, table.indices,
                    own=OWN_SWARM_RESPONSIBILITY, foreign=params.foreign_responsibility,
                )
        # Group the planner swarms by the gains they assume: one computation per distinct view.
        views: dict[tuple[float, ...], list[int]] = {}
        for s in planners:
            views.setdefault(_view_gains(s, swarms, params), []).append(s)
        for gains, members in views.items():
            pref_all = np.concatenate(prefs(gains))
            vel_ref_all = pref_all if params.reference == "preferred" else scene.vel_all
            # "paper": only the members' vehicles; "safe": everyone's, for the safety pass.
            if _runs_pass(params):
                targets = np.ones(scene.pos_all.shape[0], dtype=bool)
            else:
                targets = np.isin(scene.swarm_of, members)

            def lps(lp_targets: NDArray[np.bool_], objective: NDArray[np.float64]) -> _LPResults:
                # The view's LPs for `objective` (the preferred velocities, or the deadlock
                # resolution's sidestep objectives): the same half-planes either way.
                if obstacles is not None and fast:
                    # RVO2's obstacle lines (the compiled path has none).
                    return _free_fast_lps(
                        scene=scene, targets=lp_targets, vel_ref_all=vel_ref_all,
                        pref_all=objective, radius_of=radius_of, swarms=swarms, params=params,
                        obstacles=obstacles,
                    )
                if obstacles is not None:
                    return _reference_lps(
                        scene=scene, targets=lp_targets, vel_ref_all=vel_ref_all,
                        pref_all=objective, radius_of=radius_of, swarms=swarms, area=area,
                        params=params, obstacles=obstacles,
                    )
                if fast:
                    return _fast_lps(
                        scene=scene, targets=lp_targets, vel_ref_all=vel_ref_all,
                        pref_all=objective, radius_of=radius_of, max_speed_of=max_speed_of,
                        neighbours=table.indices, share=share, area=area, params=params,
                    )
                return _reference_lps(
                    scene=scene, targets=lp_targets, vel_ref_all=vel_ref_all, pref_all=objective,
                    radius_of=radius_of, swarms=swarms, area=area, params=params,
                )

            lp_v, infeasible, violation = lps(targets, pref_all)
            sidestep = np.zeros(scene.pos_all.shape[0], dtype=bool)
            hold = np.zeros(scene.pos_all.shape[0], dtype=bool)
            if _resolves_deadlocks(params):
                lp_v, infeasible, violation, sidestep, hold = _resolve_deadlocks(
                    lps, scene=scene, targets=targets, pref_all=pref_all,
                    goals_all=np.concatenate(goals), lp_v=lp_v, infeasible=infeasible,
                    violation=violation, radius_of=radius_of, params=params,
                )
            zoned = np.zeros(scene.pos_all.shape[0], dtype=bool)
            pass_v = lp_v
            if free_space is not None and params.mode == "safe":
                # Keep every disc in F along its step, before the pairs' pass (which only slows
                # vehicles further, so it keeps this true).
                pass_v, zoned = zone_limit(
                    scene.pos_all, lp_v, contact_of, free_space, dt_s=params.dt_s
                )
            if _runs_pass(params):
                safe = safety_pass(
                    scene.pos_all, pass_v, contact_of, dt_s=params.dt_s, min_clearance_m=floor_m,
                    pairs="candidates" if fast else "all", groups=groups,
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


# --- the literal per-agent loop (for tests) -----------------------------------------------


