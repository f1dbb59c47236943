"""The parameters and the result of a planner step (`planner.algorithm.plan_step`), and the
quantities every path derives from the parameters alike.

`SwarmParams` (one swarm's vehicles), `AvoidanceParams` (Algorithm 1's parameters and the
collision-free extensions) and `StepResult` (one step, one entry per swarm); the views of the
gains (`planner_groups`), the clearance floor (`clearance_floor_m`), Lloyd's dead band
(`lloyd_deadband_m`), and the radii the LPs and the safety pass use: in "safe" mode ORCA's radii
carry `safe_margin_m` and half the clearance floor each on top of the radius and
`SwarmParams.safety_margin_m` (`planner.algorithm`'s module docstring); the safety pass keeps the
contact radii (radius plus margin) the floor apart. `planner.algorithm` re-exports the public names.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from planner.deadlock import DeadlockRule
from planner.errors import PlannerInputError
from planner.freecells import FreeTessellation
from planner.voronoi import Tessellation

OWN_SWARM_RESPONSIBILITY = 0.5
"""Share of avoidance inside one swarm: ORCA's reciprocal half (van den Berg et al. 2011)."""

DEFAULT_NONCOOPERATIVE_HORIZON_S = 3.0
"""ORCA's horizon toward a non-cooperative vehicle (`NonCooperative.horizon_s`), s: a vehicle
at 3 m/s met head-on by one as fast starts to leave its line 18 m out."""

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
            raise PlannerInputError(f"swarm {self.name!r}: safety_margin_m must be >= 0, got {self.safety_margin_m}")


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
            raise PlannerInputError(f"avoidance: reference must be 'preferred' or 'current', got {self.reference!r}")
        if self.mode not in ("paper", "safe"):
            raise PlannerInputError(f"avoidance: mode must be 'paper' or 'safe', got {self.mode!r}")
        if not (np.isfinite(self.lloyd_deadband) and 0.0 <= self.lloyd_deadband < 1.0):
            raise PlannerInputError(f"avoidance: lloyd_deadband must be in [0, 1), got {self.lloyd_deadband}")
        if not (0.0 < self.foreign_responsibility <= 1.0):
            raise PlannerInputError(
                f"avoidance: foreign_responsibility must be in (0, 1], got {self.foreign_responsibility}"
            )
        if self.estimated_gain is not None and not (np.isfinite(self.estimated_gain) and self.estimated_gain > 0):
            raise PlannerInputError(f"avoidance: estimated_gain must be positive or None, got {self.estimated_gain}")
        if not (np.isfinite(self.safe_margin_m) and self.safe_margin_m >= 0):
            raise PlannerInputError(f"avoidance: safe_margin_m must be >= 0, got {self.safe_margin_m}")
        if self.min_clearance_m is not None and not (np.isfinite(self.min_clearance_m) and self.min_clearance_m >= 0):
            raise PlannerInputError(f"avoidance: min_clearance_m must be >= 0 or None, got {self.min_clearance_m}")
        if self.boundary_horizon_s is not None and not (
            np.isfinite(self.boundary_horizon_s) and self.boundary_horizon_s > 0
        ):
            raise PlannerInputError(
                f"avoidance: boundary_horizon_s must be positive or None, got {self.boundary_horizon_s}"
            )
        if self.tau_obst_s is not None and not (np.isfinite(self.tau_obst_s) and self.tau_obst_s > 0):
            raise PlannerInputError(f"avoidance: tau_obst_s must be positive or None, got {self.tau_obst_s}")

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
    tessellations: Sequence[Tessellation | FreeTessellation]
    """Each swarm's bounded Voronoi tessellation of the area (with a free space, its cells cut
    by F: `planner.freecells.FreeTessellation`); a tuple, or from the compiled step a
    `planner.step_dispatch.LazyTessellations` that builds each when first read."""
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


@dataclass(frozen=True)
class NonCooperative:
    """The vehicles of a step that are not assumed to run Algorithm 1 (`plan_step(...,
    noncooperative=)`): a transiting aircraft, a hand-flown drone, another operator's software,
    or a member of a known swarm whose observed motion departs from its swarm's law.

    The paper's reciprocity (assumption 2: every vehicle estimates the others' preferred
    velocities alike and takes its share of each avoidance) is a hypothesis about the other
    vehicles, and these are the ones it failed for. Each is taken to keep flying the velocity
    given for it in the step's `velocities_enu_m_s` (its observed one) and to react to nobody:

    - its ORCA reference velocity is that velocity (not a Lloyd estimate), and every other
      vehicle takes the whole of the avoidance toward it (responsibility 1, not 1/2);
    - its disc is grown by `margin_m` (m, per vehicle: its closing speed times the response
      time, its position uncertainty; the caller's measure) for the LPs and the safety pass;
    - its "command" in the result is its given velocity, and the safety pass never scales it
      (nothing we compute changes what it flies); toward it, a planned vehicle keeps only the
      pass's estimate-free rule (it may close at most half the gap along the centre line in a
      step), since slowing down, the pass's remedy between cooperating vehicles, is no remedy
      against an aircraft that keeps coming.

    A vehicle stays in its swarm for the tessellations, so its swarm's other cells, and the
    Lloyd velocity its swarm's law would give it (`StepResult.preferred_enu_m_s`, what a
    reciprocity test compares its motion with), are computed as before.
    """

    flags: tuple[NDArray[np.bool_], ...]
    """One `(n_s,)` mask per swarm of the step: True for a non-cooperative vehicle."""
    margin_m: tuple[NDArray[np.float64], ...]
    """One `(n_s,)` array per swarm: the extra radius of each non-cooperative vehicle, m (>= 0;
    ignored where `flags` is False)."""
    horizon_s: float = DEFAULT_NONCOOPERATIVE_HORIZON_S
    """ORCA's time horizon toward these vehicles, s (at least `AvoidanceParams.tau_s`). The
    reciprocal horizon of one control period lets two vehicles that both give way wait until
    the last step; one that does not give way, met head-on, must be left sideways early: with
    one period the nearest permitted velocity is straight ahead of it (the velocity obstacle's
    cap), and the vehicle is herded until an area edge pins it (`tests/planner/
    test_noncooperative.py`)."""

    @classmethod
    def none_of(cls, counts: Sequence[int]) -> NonCooperative:
        """Every vehicle cooperative: swarms of `counts` vehicles."""
        return cls(
            flags=tuple(np.zeros(int(n), dtype=bool) for n in counts),
            margin_m=tuple(np.zeros(int(n)) for n in counts),
        )

    def __post_init__(self) -> None:
        if len(self.flags) != len(self.margin_m):
            raise PlannerInputError(
                f"noncooperative: {len(self.flags)} flag arrays and {len(self.margin_m)} margin arrays"
            )
        for s, (flags, margin) in enumerate(zip(self.flags, self.margin_m)):
            f = np.asarray(flags)
            m = np.asarray(margin, dtype=float)
            if f.ndim != 1 or f.dtype != np.bool_ or m.shape != f.shape:
                raise PlannerInputError(
                    f"noncooperative[{s}]: flags (n_s,) bool and margin_m (n_s,), got {f.shape} {f.dtype} and {m.shape}"
                )
            if not (np.all(np.isfinite(m)) and np.all(m >= 0.0)):
                raise PlannerInputError(f"noncooperative[{s}]: margin_m must be finite and >= 0")
        if not (np.isfinite(self.horizon_s) and self.horizon_s > 0.0):
            raise PlannerInputError(f"noncooperative: horizon_s must be positive, got {self.horizon_s}")

    def any(self) -> bool:
        """Whether any vehicle is non-cooperative."""
        return any(bool(np.any(f)) for f in self.flags)


# --- quantities derived from the parameters ------------------------------------------------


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
