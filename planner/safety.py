"""The deterministic post-LP safety pass: scale velocities down until no step brings two discs closer than the floor.

Why it exists: Algorithm 1 is only as safe as its linear program. When the
half-planes have no common point, the least-violating fallback (RVO2's linearProgram3) returns a
velocity that breaks some of them, and in dense scenes that lets vehicles touch; pairs already
touching by rounding take ORCA's overlap branch, which aims to separate them within one step but
does not bound what happens between the sampled instants. This pass runs after the LP on every
vehicle's chosen velocity and checks, exactly, the straight-line motion of the coming step:

- a pair that is not in contact (`|p| >= R`, `R = r_i + r_j + f`) must stay at `|p(t)| >= R` for
  every `t in [0, dt]` (closest approach of two linear motions);
- a pair already in contact (closer than `R`: by rounding, from its start, or measured so in
  flight) may only separate: `p . (v_j - v_i) >= 0`, so its distance, a convex function of `t`,
  does not decrease during the step.

`f = min_clearance_m >= 0` is the clearance floor: "contact" is a gap of `f`
between the discs, not 0, so a pair that starts at least `f` apart keeps at least `f` (to the
exact closest approach; the pass stops it `CONTACT_BUFFER_M` before the floor), and rounding can
no longer put two discs into the touching (`-1e-15 m`) state that `f = 0` allows. Every rule
below reads the same with `R` in place of `r_i + r_j`, so the floor costs nothing in the proofs.

A pair that breaks its rule has both velocities scaled by the same factor `alpha`: scaling both
by `alpha` shortens their relative straight-line path to its first `alpha` fraction, so `alpha` is
the first time of contact over `dt` (a quadratic root, computed exactly), taken a hair
(`CONTACT_BUFFER_M`) before contact so the re-check does not flicker on rounding. A vehicle in
several conflicts takes the smallest factor. Scaling one vehicle can create a conflict with a
third one (a follower now closing in), so the pass repeats until nothing changes (a fixed point).
If that has not happened after `max_rounds` rounds, every vehicle still in a conflict is stopped,
repeatedly: stopping is always safe between vehicles not in contact (two stopped vehicles keep
their distance), each such round stops at least one more vehicle, so the pass ends with a
conflict-free set of velocities in at most `n` further rounds.

Scaling a velocity down keeps the vehicle on the segment it would have flown, so a vehicle whose
unscaled step stayed inside the (convex) area still does, and the max speed is not exceeded.

Only pairs that can touch within the step can ever conflict: a pair at centre distance
`d >= r_i + r_j + f + (|v_i| + |v_j|) dt` stays apart for every `t in [0, dt]`, and scaling velocities
down (the only thing the pass does) never brings a new pair within that bound. So the pass works on
these *candidate pairs* (`candidate_pairs`, a k-d tree's `query_pairs`), in the all-pairs order
(`i < j`, lexicographic), and returns exactly what the all-pairs pass returns: each vehicle takes
the minimum of its conflicts' factors, and a pair left out has factor 1 in every round
(`pairs="all"` keeps the O(n^2) pass as the reference; `tests/planner/test_safety.py`).

**Independent planners** (`groups`). A step's velocities may come from several planners that
each run the pass on their own *estimate* of everyone's velocities (`planner.algorithm`: swarms
whose planners assume different gains, e.g. `estimated_gain=None` with swarms of different gains,
compute different views). The pass of one planner then checks its own vehicles against another
planner's vehicles as *it estimates* them, and the velocities actually flown, each vehicle's from
its own planner's pass, were checked by nobody: two such vehicles can cross the floor
(Monte Carlo run 98 of `configs/plan_l_field_zones.yaml`: 0.05 m floor, 0.016 m flown). With
`groups` (one label per vehicle: which planner commands it), every pair of vehicles of different
groups is also held to a rule that needs no estimate, only the positions every planner shares
(the buffered-Voronoi-cell split): each vehicle of the pair may close at most half the pair's
gap to the floor along their centre line within the step, `(v_i . u) dt <= (|p| - R - k) / 2`
(`u = p / |p|`, `k = min(CONTACT_BUFFER_M, (|p| - R) / 2)`), and a pair already closer than `R`
may not close at all (`v_i . u <= 0`). Then, whatever velocity the other planner picks for its
vehicle under the same rule, `(x_j(t) - x_i(t)) . u >= R` (>= `|p|` in contact) for every `t` of
the step, so `|x_j(t) - x_i(t)| >= R`: the floor holds for the flown velocities. The rule is a
per-vehicle cap on the scale, applied before the rounds (which only scale down, keeping it);
`groups=None` (one planner) leaves every result as it was, bit for bit.

Determinism: the pass is a pure function of positions, velocities, radii and the floor, with a fixed order of
operations, so every swarm's planner computes the same result from the same observations
(assumption 2 of the paper), which keeps the independent planners consistent.
"""

from __future__ import annotations

from dataclasses import dataclass

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from planner.errors import PlannerInputError

CONTACT_BUFFER_M = 1e-6
"""A limited pair is stopped this far (at most half its current gap) before contact."""

DEFAULT_MAX_ROUNDS = 50
"""Scaling rounds before the pass falls back to stopping the vehicles still in conflict."""

_CANDIDATE_SLACK_REL = 1e-9
"""Candidate bound widened by this fraction (plus as many metres): rounding in the closest-approach
test (a few ulp of the squared distance) can then never flag a pair outside the bound."""


@dataclass(frozen=True)
class SafetyResult:
    """What the safety pass did to one step's velocities."""

    velocities_enu_m_s: NDArray[np.float64]
    """Safe velocities, `(n, 2)`, ENU m/s: each input velocity times its `scale`."""
    scale: NDArray[np.float64]
    """Factor applied to each vehicle's velocity, `(n,)`, in `[0, 1]`."""
    limited: NDArray[np.bool_]
    """`(n,)`: the vehicle wanted to move and its velocity was scaled down (`scale < 1`)."""
    stopped: NDArray[np.bool_]
    """`(n,)`: the vehicle was stopped (`scale == 0`) while it wanted to move."""
    rounds: int
    """Rounds of the pass until its fixed point (0: nothing to do)."""
    fallback: bool
    """The scaling rounds did not reach a fixed point and vehicles were stopped instead."""


def _pair_factors(
    rel_pos_m: NDArray[np.float64], rel_disp_m: NDArray[np.float64], contact_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Largest common velocity factor in `[0, 1]` that keeps each pair's step safe, `(n_pairs,)`.

    `rel_pos_m (n_pairs, 2)` is `x_j - x_i`, `rel_disp_m (n_pairs, 2)` is `(v_j - v_i) dt` and
    `contact_m (n_pairs,)` is `r_i + r_j + f` (the floor included). 1 means the pair is already safe.
    """
    dist_sq = np.einsum("pk,pk->p", rel_pos_m, rel_pos_m)
    disp_sq = np.einsum("pk,pk->p", rel_disp_m, rel_disp_m)
    b = np.einsum("pk,pk->p", rel_pos_m, rel_disp_m)
    factors = np.ones(rel_pos_m.shape[0])

    # Case "already in contact" (closer than the floor): only separating motion (b >= 0) is allowed; the
    # common factor cannot change the sign of b, so the only safe choice is to stop both.
    in_contact = dist_sq < contact_m**2
    factors[in_contact & (b < 0.0)] = 0.0

    # Case "apart": unsafe when the closest approach within the step is below contact.
    apart = ~in_contact & (b < 0.0) & (disp_sq > 0.0)
    s_star = np.clip(-b[apart] / disp_sq[apart], 0.0, 1.0)
    closest_sq = dist_sq[apart] + 2.0 * s_star * b[apart] + s_star**2 * disp_sq[apart]
    unsafe_idx = np.flatnonzero(apart)[closest_sq < contact_m[apart] ** 2]
    if unsafe_idx.size:
        gap = np.sqrt(dist_sq[unsafe_idx]) - contact_m[unsafe_idx]
        target = contact_m[unsafe_idx] + np.minimum(CONTACT_BUFFER_M, 0.5 * gap)
        a, bb = disp_sq[unsafe_idx], b[unsafe_idx]
        c = dist_sq[unsafe_idx] - target**2  # >= 0: the pair starts at least `target` apart
        disc = np.maximum(bb * bb - a * c, 0.0)
        # Smaller root of a s^2 + 2 bb s + c = 0 in the cancellation-free form c / (-bb + sqrt).
        first_touch = c / (-bb + np.sqrt(disc))
        factors[unsafe_idx] = np.clip(first_touch, 0.0, 1.0)
    return factors


def _group_caps(
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    radii: NDArray[np.float64],
    dt_s: float,
    floor_m: float,
    groups: NDArray[np.int64],
    all_pairs: bool,
    tree: cKDTree | None = None,
) -> NDArray[np.float64]:
    """Each vehicle's largest scale in `[0, 1]` that keeps the half-gap rule (module docstring)
    toward every vehicle of another group, `(n,)`.

    A pair can bind only if `|p| < R + 4 |v| dt` for one of its velocities (the budget is at
    least a quarter of the gap); the pairs come from a k-d tree at that bound (or all pairs with
    `all_pairs`): the minimum over pairs is the same either way.
    """
    n = pos.shape[0]
    cap = np.ones(n)
    if n < 2:
        return cap
    if all_pairs:
        i, j = np.triu_indices(n, k=1)
    else:
        speed = np.hypot(vel[:, 0], vel[:, 1])
        bound = 2.0 * float(radii.max()) + floor_m + 4.0 * float(speed.max()) * dt_s
        bound += _CANDIDATE_SLACK_REL * (1.0 + bound)
        pairs = (cKDTree(pos) if tree is None else tree).query_pairs(bound, output_type="ndarray")
        if pairs.size == 0:
            return cap
        i, j = pairs[:, 0].astype(np.intp), pairs[:, 1].astype(np.intp)
    cross = groups[i] != groups[j]
    i, j = i[cross], j[cross]
    if i.size == 0:
        return cap
    p = pos[j] - pos[i]
    dist = np.hypot(p[:, 0], p[:, 1])
    ok = dist > 0.0  # coincident centres: no direction to split along
    i, j, p, dist = i[ok], j[ok], p[ok], dist[ok]
    u = p / dist[:, None]
    gap = dist - (radii[i] + radii[j] + floor_m)
    budget = np.where(gap > 0.0, 0.5 * (gap - np.minimum(CONTACT_BUFFER_M, 0.5 * gap)), 0.0)
    for who, sign in ((i, 1.0), (j, -1.0)):
        # How far the vehicle moves toward the other one along the centre line in the step.
        closing = sign * (vel[who, 0] * u[:, 0] + vel[who, 1] * u[:, 1]) * dt_s
        over = closing > budget
        if np.any(over):
            np.minimum.at(cap, who[over], budget[over] / closing[over])
    return cap


def candidate_pairs(
    positions_enu_m: ArrayLike,
    velocities_enu_m_s: ArrayLike,
    radii_m: ArrayLike,
    *,
    dt_s: float,
    min_clearance_m: float = 0.0,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Pairs `(i, j)`, `i < j` in lexicographic order, that can come into contact within one step.

    `i (p,)`, `j (p,)`: every pair with `|x_j - x_i| < r_i + r_j + f + (|v_i| + |v_j|) dt`, `f` the
    floor `min_clearance_m` (widened by a hair against rounding); the others cannot conflict, now
    or after any scaling down. From a k-d tree's `query_pairs` at the largest such bound, then the
    exact per-pair bound.
    """
    pos, vel, radii = _validated(positions_enu_m, velocities_enu_m_s, radii_m, dt_s)
    return _candidates(pos, vel, radii, dt_s, _validated_floor(min_clearance_m))


def _candidates(
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    radii: NDArray[np.float64],
    dt_s: float,
    floor_m: float,
    tree: cKDTree | None = None,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    n = pos.shape[0]
    if n < 2:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty.copy()
    reach = radii + np.hypot(vel[:, 0], vel[:, 1]) * dt_s
    bound = 2.0 * float(reach.max()) + floor_m
    bound += _CANDIDATE_SLACK_REL * (1.0 + bound)
    pairs = (cKDTree(pos) if tree is None else tree).query_pairs(bound, output_type="ndarray")
    if pairs.size == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty.copy()
    i = np.minimum(pairs[:, 0], pairs[:, 1]).astype(np.intp)
    j = np.maximum(pairs[:, 0], pairs[:, 1]).astype(np.intp)
    pair_bound = reach[i] + reach[j] + floor_m
    pair_bound += _CANDIDATE_SLACK_REL * (1.0 + pair_bound)
    d = pos[j] - pos[i]
    keep = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] < pair_bound * pair_bound
    i, j = i[keep], j[keep]
    order = np.lexsort((j, i))  # the all-pairs (np.triu_indices) order
    return i[order], j[order]


def unsafe_pairs(
    positions_enu_m: ArrayLike,
    velocities_enu_m_s: ArrayLike,
    radii_m: ArrayLike,
    *,
    dt_s: float,
    min_clearance_m: float = 0.0,
) -> list[tuple[int, int]]:
    """Pairs `(i, j)`, `i < j`, whose coming straight-line step breaks the pass's rules (floor
    `min_clearance_m`)."""
    pos, vel, radii = _validated(positions_enu_m, velocities_enu_m_s, radii_m, dt_s)
    floor_m = _validated_floor(min_clearance_m)
    i, j = np.triu_indices(pos.shape[0], k=1)
    f = _pair_factors(pos[j] - pos[i], (vel[j] - vel[i]) * dt_s, radii[i] + radii[j] + floor_m)
    bad = f < 1.0
    return [(int(a), int(b)) for a, b in zip(i[bad], j[bad])]


def _validated(
    positions_enu_m: ArrayLike, velocities_enu_m_s: ArrayLike, radii_m: ArrayLike, dt_s: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    pos = np.asarray(positions_enu_m, dtype=float).reshape(-1, 2)
    vel = np.asarray(velocities_enu_m_s, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii_m, dtype=float).reshape(-1)
    if not (pos.shape == vel.shape and radii.shape == (pos.shape[0],)):
        raise PlannerInputError(f"shapes differ: positions {pos.shape}, velocities {vel.shape}, radii {radii.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(radii))):
        raise PlannerInputError("positions, velocities and radii must be finite")
    if not dt_s > 0.0:
        raise PlannerInputError(f"dt_s must be positive, got {dt_s}")
    return pos, vel, radii


def _validated_floor(min_clearance_m: float) -> float:
    floor_m = float(min_clearance_m)
    if not (np.isfinite(floor_m) and floor_m >= 0.0):
        raise PlannerInputError(f"min_clearance_m must be finite and >= 0, got {min_clearance_m!r}")
    return floor_m


def safety_pass(
    positions_enu_m: ArrayLike,
    velocities_enu_m_s: ArrayLike,
    radii_m: ArrayLike,
    *,
    dt_s: float,
    min_clearance_m: float = 0.0,
    max_rounds: int = DEFAULT_MAX_ROUNDS,
    pairs: Literal["candidates", "all"] = "candidates",
    groups: ArrayLike | None = None,
    uncontrolled: ArrayLike | None = None,
    tree: cKDTree | None = None,
) -> SafetyResult:
    """Scale velocities down until no pair's coming step breaks the rules of the module docstring.

    `positions_enu_m (n, 2)`, `velocities_enu_m_s (n, 2)` (the LP's choices), `radii_m (n,)` (the
    contact radii, margins included). `min_clearance_m` (>= 0, m): the floor `f` kept between
    discs (0: the discs may touch). `pairs`: "candidates" (default) checks only the pairs that
    can touch within the step (`candidate_pairs`), "all" every pair (the O(n^2) reference); the
    results are the same. `groups (n,)` (None: one planner commands every vehicle): which
    planner commands each vehicle; pairs of different groups also keep the half-gap rule of the
    module docstring, so the floor holds whatever each planner's estimate of the others' velocities.
    `uncontrolled (n,)` bool (None: none): vehicles nobody here commands and that react to
    nobody (`planner.params.NonCooperative`): their velocities are never scaled, their pairs
    take no part in the rounds (scaling the other vehicle down does not make a pair safe when
    one side keeps coming, and stopping in front of it is worse), and toward each of them every
    other vehicle keeps the half-gap rule (each is a group of its own), so no vehicle we command
    closes on one faster than half their gap a step. None leaves every result bit for bit.
    `tree`: a `scipy.spatial.cKDTree` of these positions, if the caller has one (a step's views
    share the positions: one tree for all its passes); the pairs, and so the results, are the same.
    Returns the safe velocities and what was changed.
    """
    pos, vel, radii = _validated(positions_enu_m, velocities_enu_m_s, radii_m, dt_s)
    floor_m = _validated_floor(min_clearance_m)
    n = pos.shape[0]
    if tree is not None and tree.n != n:
        raise PlannerInputError(f"tree: built on {tree.n} positions, the pass has {n}")
    if pairs not in ("candidates", "all"):
        raise PlannerInputError(f"pairs must be 'candidates' or 'all', got {pairs!r}")
    free: NDArray[np.bool_] | None = None
    if uncontrolled is not None:
        free = np.asarray(uncontrolled).reshape(-1)
        if free.shape != (n,) or free.dtype != np.bool_:
            raise PlannerInputError(f"uncontrolled must be one bool per vehicle ({n}), got {free.shape} {free.dtype}")
        if not free.any():
            free = None
    if groups is None and free is None:
        scale = np.ones(n)
    else:
        group_of = np.zeros(n, dtype=np.int64) if groups is None else np.asarray(groups).reshape(-1)
        if group_of.shape != (n,):
            raise PlannerInputError(f"groups must have one label per vehicle ({n}), got {group_of.shape}")
        if free is not None:
            group_of = group_of.astype(np.int64)  # a copy: each uncontrolled vehicle its own group
            group_of[free] = int(group_of.max()) + 1 + np.arange(int(free.sum()))
        scale = _group_caps(pos, vel, radii, dt_s, floor_m, group_of, pairs == "all", tree)
        if free is not None:
            scale[free] = 1.0
    if pairs == "candidates":
        i, j = _candidates(pos, vel, radii, dt_s, floor_m, tree)
    else:
        i, j = np.triu_indices(n, k=1)
    if free is not None:
        keep = ~(free[i] | free[j])
        i, j = i[keep], j[keep]
    rel_pos = pos[j] - pos[i]
    contact = radii[i] + radii[j] + floor_m
    rounds = 0
    fallback = False

    def factors() -> NDArray[np.float64]:
        v = scale[:, None] * vel
        return _pair_factors(rel_pos, (v[j] - v[i]) * dt_s, contact)

    f = factors()
    while np.any(f < 1.0):
        rounds += 1
        conflict = f < 1.0
        if rounds <= max_rounds:
            # Each vehicle takes the smallest factor among its conflicts (a fixed order: minimum).
            per_vehicle = np.ones(n)
            np.minimum.at(per_vehicle, i[conflict], f[conflict])
            np.minimum.at(per_vehicle, j[conflict], f[conflict])
            scale = scale * per_vehicle
        else:
            # Fallback: stop everyone still in a conflict (safe for pairs not in contact).
            fallback = True
            scale[i[conflict]] = 0.0
            scale[j[conflict]] = 0.0
        f = factors()
        if rounds > max_rounds + n + 1:  # pragma: no cover - impossible by the argument above
            break

    moving = np.linalg.norm(vel, axis=1) > 0.0
    return SafetyResult(
        velocities_enu_m_s=scale[:, None] * vel,
        scale=scale,
        limited=(scale < 1.0) & moving,
        stopped=(scale == 0.0) & moving,
        rounds=rounds,
        fallback=fallback,
    )
