"""Deadlock and livelock resolution: a consistent sidestep to the right and a stand-off hold, the same in every planner.

The stand-off. Lloyd's law sends each vehicle to the centroid of its own
swarm's cell, and non-cooperating swarms tessellate the area independently, so vehicles of
different swarms often want each other's place, or the same place. Reciprocal avoidance then
leaves them pressed together at ORCA's contact distance: the LP's optimum is the projection of
the preferred velocity onto the pair's ORCA line, i.e. only its small tangential part. Exactly
head-on that is zero (a deadlock: calm, but stuck far from both goals); otherwise the vehicles
creep sideways at millimetres per second (a livelock: never calm), rolling around each other and
pushing their neighbours, until the swarms' slow relaxation releases a jam and starts a new
transient. In dense scenes (4 swarms x 12 in a 260 m^2 hexagon) that kept swarms from settling for thousands of steps.

The rule has two parts, both for *blocked* vehicles (condition 1):

1. a vehicle `i` whose preferred velocity `u_i` is at least `min_speed_m_s` and whose
   LP velocity `v_i` makes less than `max_progress` of it (`v_i . u_i < max_progress |u_i|^2`).

- *Sidestep (deadlock).* A blocked vehicle that meets another head-on in a swap (condition 2:
  some `j` within `(|u_i| + |u_j|) tau` of ORCA's contact distance lies ahead, `u_i` within
  `head_on_angle_rad` of `x_j - x_i`, `u_j` within the same angle of `x_i - x_j`, and each one's
  goal, its cell's centroid, lies beyond the other's centre) solves its LP again, with the same
  half-planes, for the objective `u_i` turned clockwise by `angle_rad` (to its right, seen along
  `u_i`). Both vehicles of the pair see the same geometry from opposite sides, so both turn to
  their own right and pass each other, as two vessels meeting end-on both alter course to
  starboard (COLREGs rule 14).
- *Hold (livelock).* A blocked vehicle whose velocity, after any sidestep, would cover less
  than `hold_distance_m` within ORCA's time horizon, or points against its preferred velocity
  and would cover less than `pushed_back_distance_m`, holds still (velocity 0). The thresholds
  are distances over the horizon, not speeds, because ORCA's own speed scale is a gap over
  `tau`: with a long horizon vehicles slide slower for the same geometry, and a fixed speed
  would freeze them early, wherever the transient left them. The second case is the phantom push of
  ORCA on preferred velocities (the paper's reference): a held or pressing neighbour's half-plane
  is built from its preferred velocity, so it keeps pushing the vehicle back, step after step,
  although it does not come. A vehicle pressed against one that wants the same
  place, or that does not move out of its way, cannot reach its goal while the other stays:
  the point it creeps toward is the nearest reachable one, a few centimetres off, and creeping
  there takes longer than the whole coverage. Holding makes that stand-off the settled state at
  once; a sidestep there would only make the two circle their shared goal. When a neighbour
  moves on, the vehicle is no longer blocked and Lloyd's law takes it on.

Why it keeps the paper's non-cooperation (assumption 2): the decision is a pure function of
what every planner observes (positions, hence each swarm's tessellation, preferred velocities
with the gains the planner assumes, and the LP it runs for every vehicle in "safe" mode), with
no randomness and a fixed order of operations. Every swarm's planner therefore takes the same
decision for every vehicle, its own and the others', without any message: a planner that plans
only its own swarm (`plan_for`) commands exactly what the batch step commands. The rule changes
only the LP's objective, never a half-plane, so the sidestep velocity is one ORCA permits; a hold
is a stop. The safety pass (`planner.safety`, the clearance floor) still has the last word on
both: it runs on these velocities like on any LP result.

References. RVO2's example scenarios (van den Berg, Guy, Snape, Lin, Manocha; `examples/
Blocks.cpp`: "Perturb a little to avoid deadlocks due to perfect symmetry") add a *random*
perturbation to the preferred velocity; a random draw is not the same in independent planners,
so this module replaces it with a deterministic turn to the right. The right-hand rule for
deadlocks of reciprocal avoidance is that of D. Zhou, Z. Wang, S. Bandyopadhyay and M. Schwager,
"Fast, on-line collision avoidance for dynamic vehicles using buffered Voronoi cells", IEEE
Robotics and Automation Letters 2(2), 2017 (when a robot is stuck on its cell's boundary it
heads for a point to its right), also used, with priorities, by Y. Chen, C. Wang, M. Guo and
Z. Li, "Multi-robot trajectory planning with feasibility guarantee and deadlock resolution: an
obstacle-dense environment", arXiv:2210.04231 (2022). Y. Chen, M. Guo and Z. Li, "Deadlock
resolution and recursive feasibility in MPC-based multi-robot trajectory generation",
arXiv:2202.06071, show such a deadlock to be a force equilibrium of robots pressed against each
other's constraints, which is the stand-off described above. The hold is this module's own choice (the
"wait" of priority schemes, taken by every blocked vehicle alike, so it needs no priority order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from planner.errors import PlannerInputError


@dataclass(frozen=True)
class DeadlockRule:
    """The head-on rule's thresholds (the module docstring), all applied alike by every planner."""

    angle_rad: float = np.pi / 3.0
    """Clockwise turn of the LP's objective for a sidestepping vehicle, rad, in (0, pi/2]."""
    max_progress: float = 0.25
    """Blocked: the LP velocity's component along the preferred one is below this fraction."""
    head_on_angle_rad: float = np.pi / 3.0
    """Head-on: each preferred velocity within this angle of the line to the other vehicle, rad."""
    min_speed_m_s: float = 1e-4
    """Preferred speeds below this never sidestep (the vehicle is at its centroid), m/s."""
    hold_distance_m: float = 0.001
    """A blocked vehicle whose LP velocity (after any sidestep) would cover less than this within
    ORCA's time horizon (`|v| tau < hold_distance_m`: 0.01 m/s at tau 0.1 s) holds still: the
    stand-off is taken as settled instead of crept along, m (0: never hold). With Lloyd's dead
    band (`AvoidanceParams.lloyd_deadband`) half of the first value, 0.002 m, settles the dense
    scenes as well and costs the paper's Monte Carlo less coverage (`benchmarks/settling.py`)."""
    pushed_back_distance_m: float = 0.0025
    """A blocked vehicle that the LP sends against its preferred velocity (`v . u < 0`: pushed
    back by a pressing neighbour's half of the avoidance) and that would cover less than this
    within the time horizon (0.025 m/s at tau 0.1 s) holds still too, m (0: never)."""

    def __post_init__(self) -> None:
        if not (0.0 < self.angle_rad <= 0.5 * np.pi):
            raise PlannerInputError(f"sidestep angle_rad must be in (0, pi/2], got {self.angle_rad}")
        if not (0.0 < self.max_progress <= 1.0):
            raise PlannerInputError(f"sidestep max_progress must be in (0, 1], got {self.max_progress}")
        if not (0.0 < self.head_on_angle_rad < 0.5 * np.pi):
            raise PlannerInputError(f"sidestep head_on_angle_rad must be in (0, pi/2), got {self.head_on_angle_rad}")
        if not (np.isfinite(self.min_speed_m_s) and self.min_speed_m_s > 0.0):
            raise PlannerInputError(f"sidestep min_speed_m_s must be positive, got {self.min_speed_m_s}")
        for name in ("hold_distance_m", "pushed_back_distance_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise PlannerInputError(f"deadlock rule {name} must be >= 0, got {value}")


def head_on_pairs(
    positions_enu_m: NDArray[np.float64],
    preferred_enu_m_s: NDArray[np.float64],
    goals_enu_m: NDArray[np.float64],
    radii_m: NDArray[np.float64],
    *,
    tau_s: float,
    head_on_angle_rad: float,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Pairs `(i, j)`, `i < j`, that meet head-on (condition 2 of the module docstring).

    `positions_enu_m (n, 2)`, `preferred_enu_m_s (n, 2)`, `radii_m (n,)` (ORCA's radii). A pair
    is within `(|u_i| + |u_j|) tau_s` of contact and each preferred velocity points within
    `head_on_angle_rad` of the other vehicle. Lexicographic order.
    """
    n = positions_enu_m.shape[0]
    empty = np.zeros(0, dtype=np.intp)
    if n < 2:
        return empty, empty.copy()
    speed = np.hypot(preferred_enu_m_s[:, 0], preferred_enu_m_s[:, 1])
    bound = 2.0 * float(radii_m.max()) + 2.0 * float(speed.max()) * tau_s
    bound += 1e-9 * (1.0 + bound)
    pairs = cKDTree(positions_enu_m).query_pairs(bound, output_type="ndarray")
    if pairs.size == 0:
        return empty, empty.copy()
    i = np.minimum(pairs[:, 0], pairs[:, 1]).astype(np.intp)
    j = np.maximum(pairs[:, 0], pairs[:, 1]).astype(np.intp)
    order = np.lexsort((j, i))
    i, j = i[order], j[order]
    d = positions_enu_m[j] - positions_enu_m[i]
    dist = np.hypot(d[:, 0], d[:, 1])
    close = dist <= radii_m[i] + radii_m[j] + (speed[i] + speed[j]) * tau_s
    cos_min = np.cos(head_on_angle_rad)
    # u_i . d >= cos |u_i| |d| and u_j . (-d) >= cos |u_j| |d|; zero speeds never face anything.
    faces_i = np.einsum("pk,pk->p", preferred_enu_m_s[i], d) > cos_min * speed[i] * dist
    faces_j = -np.einsum("pk,pk->p", preferred_enu_m_s[j], d) > cos_min * speed[j] * dist
    # A swap, not a shared goal: each goal lies beyond the other vehicle's centre along the line.
    beyond_i = np.einsum("pk,pk->p", goals_enu_m[i] - positions_enu_m[i], d) > dist * dist
    beyond_j = -np.einsum("pk,pk->p", goals_enu_m[j] - positions_enu_m[j], d) > dist * dist
    keep = close & faces_i & faces_j & beyond_i & beyond_j & (dist > 0.0)
    return i[keep], j[keep]


def blocked_vehicles(
    preferred_enu_m_s: NDArray[np.float64],
    lp_velocities_enu_m_s: NDArray[np.float64],
    *,
    rule: DeadlockRule,
) -> NDArray[np.bool_]:
    """`(n,)`: the LP velocity makes less than `rule.max_progress` of a preferred velocity of at
    least `rule.min_speed_m_s` (condition 1 of the module docstring)."""
    speed_sq: NDArray[np.float64] = np.einsum("nk,nk->n", preferred_enu_m_s, preferred_enu_m_s)
    progress: NDArray[np.float64] = np.einsum("nk,nk->n", lp_velocities_enu_m_s, preferred_enu_m_s)
    return (speed_sq >= rule.min_speed_m_s**2) & (progress < rule.max_progress * speed_sq)


def sidestep_objectives(
    positions_enu_m: NDArray[np.float64],
    preferred_enu_m_s: NDArray[np.float64],
    goals_enu_m: NDArray[np.float64],
    blocked: NDArray[np.bool_],
    radii_m: NDArray[np.float64],
    *,
    tau_s: float,
    rule: DeadlockRule,
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Which vehicles sidestep this step, and the LP objectives to solve for: `(n,)`, `(n, 2)`.

    Inputs as `head_on_pairs`, plus `blocked (n,)` from `blocked_vehicles`. A blocked vehicle of
    a head-on pair sidesteps; the objectives are the preferred velocities, turned clockwise by
    `rule.angle_rad` where the mask is set (the module docstring's rule).
    """
    pref = np.asarray(preferred_enu_m_s, dtype=float)
    mask = np.zeros(pref.shape[0], dtype=bool)
    if blocked.any():
        i, j = head_on_pairs(
            positions_enu_m,
            pref,
            goals_enu_m,
            radii_m,
            tau_s=tau_s,
            head_on_angle_rad=rule.head_on_angle_rad,
        )
        mask[i] = True
        mask[j] = True
        mask &= blocked
    objective = pref.copy()
    if mask.any():
        c, s = np.cos(rule.angle_rad), np.sin(rule.angle_rad)
        u = pref[mask]
        # Clockwise turn (to the right in ENU): (x, y) -> (c x + s y, -s x + c y).
        objective[mask] = np.column_stack([c * u[:, 0] + s * u[:, 1], -s * u[:, 0] + c * u[:, 1]])
    return mask, objective


def holding_vehicles(
    velocities_enu_m_s: NDArray[np.float64],
    preferred_enu_m_s: NDArray[np.float64],
    blocked: NDArray[np.bool_],
    *,
    tau_s: float,
    rule: DeadlockRule,
) -> NDArray[np.bool_]:
    """`(n,)`: blocked vehicles whose velocity `(n, 2)` (the LP's, after any sidestep) covers
    less than `rule.hold_distance_m` within the time horizon `tau_s`, or points against the
    preferred velocity `(n, 2)` and covers less than `rule.pushed_back_distance_m`: they hold
    still (the module docstring's stand-off)."""
    dist_sq: NDArray[np.float64] = np.einsum("nk,nk->n", velocities_enu_m_s, velocities_enu_m_s) * (tau_s * tau_s)
    hold = dist_sq < rule.hold_distance_m**2
    backward: NDArray[np.bool_] = np.einsum("nk,nk->n", velocities_enu_m_s, preferred_enu_m_s) < 0.0
    hold |= backward & (dist_sq < rule.pushed_back_distance_m**2)
    return blocked & hold
