"""The clearance floor: the safety pass keeps discs `min_clearance_m` apart, not 0.

Invariants on dense random scenes, not golden numbers: along every step's straight-line motion
a pair that starts at least the floor apart keeps at least the floor (to 1e-9 m), a pair that
starts closer does not get closer; the fast and reference paths agree with a floor; the
default floor is 5 % of the smallest radius.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.algorithm import (
    DEFAULT_CLEARANCE_FLOOR_FRACTION,
    AvoidanceParams,
    SwarmParams,
    clearance_floor_m,
    plan_step,
)
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.errors import PlannerInputError
from planner.metrics import continuous_clearance_m, pair_indices
from planner.safety import safety_pass, unsafe_pairs
from planner.sim import simulate

DT_S = 0.1
TOL_M = 1e-9
HEXAGON = ConvexArea.from_vertices(
    [(10.0 * np.cos(a), 10.0 * np.sin(a)) for a in np.linspace(0.0, 2.0 * np.pi, 7)[:-1]]
)


def _scene(
    seed: int, n: int, *, box_m: float, radius_m: float, floor_m: float, speed_m_s: float, closer: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`n` discs in a `box_m` square, pairwise at least `2 r + floor` apart except `closer`
    pairs placed inside the floor; velocities uniform in the speed disc (many closing pairs)."""
    rng = np.random.default_rng(seed)
    pos: list[np.ndarray] = []
    need = 2.0 * radius_m + floor_m
    while len(pos) < n:
        p = rng.uniform(0.0, box_m, 2)
        if all(np.linalg.norm(p - q) >= need for q in pos):
            pos.append(p)
    out = np.array(pos)
    for k in range(min(closer, n // 2)):
        # Vehicle 2k+1 moved to inside the floor of vehicle 2k (still not overlapping).
        direction = rng.normal(size=2)
        direction /= np.linalg.norm(direction)
        out[2 * k + 1] = out[2 * k] + direction * (2.0 * radius_m + rng.uniform(0.1, 0.9) * floor_m)
    angle = rng.uniform(0.0, 2.0 * np.pi, n)
    speed = speed_m_s * np.sqrt(rng.uniform(0.0, 1.0, n))
    vel = np.column_stack([speed * np.cos(angle), speed * np.sin(angle)])
    return out, vel, np.full(n, radius_m)


def _step_clearance(pos: np.ndarray, vel: np.ndarray, radii: np.ndarray, dt_s: float) -> np.ndarray:
    """Each pair's smallest clearance along the straight-line step, `(n_pairs,)`."""
    return continuous_clearance_m(np.stack([pos, pos + vel * dt_s]), radii)[0]


def _check_floor_kept(pos: np.ndarray, safe_vel: np.ndarray, radii: np.ndarray, floor_m: float) -> None:
    i, j = pair_indices(len(pos))
    start = np.linalg.norm(pos[j] - pos[i], axis=1) - radii[i] - radii[j]
    during = _step_clearance(pos, safe_vel, radii, DT_S)
    apart = start >= floor_m
    assert during[apart].min(initial=np.inf) >= floor_m - TOL_M
    # Pairs already inside the floor may only separate: never closer than where they started.
    assert np.all(during[~apart] >= start[~apart] - TOL_M)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 60),
    floor_m=st.floats(0.0, 0.3),
    speed_m_s=st.floats(0.1, 8.0),
    closer=st.integers(0, 4),
)
def test_pass_keeps_the_floor_along_every_step_on_dense_scenes(
    seed: int, n: int, floor_m: float, speed_m_s: float, closer: int
) -> None:
    pos, vel, radii = _scene(
        seed, n, box_m=4.0 + 0.3 * n, radius_m=0.2, floor_m=floor_m, speed_m_s=speed_m_s, closer=closer
    )
    result = safety_pass(pos, vel, radii, dt_s=DT_S, min_clearance_m=floor_m)
    _check_floor_kept(pos, result.velocities_enu_m_s, radii, floor_m)
    assert unsafe_pairs(pos, result.velocities_enu_m_s, radii, dt_s=DT_S, min_clearance_m=floor_m) == []
    assert np.all(np.linalg.norm(result.velocities_enu_m_s, axis=1) <= np.linalg.norm(vel, axis=1) + 1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_floor_holds_in_the_stop_everyone_fallback(seed: int) -> None:
    # One scaling round only: the vehicles still in conflict are stopped, the floor still holds.
    pos, vel, radii = _scene(seed, 50, box_m=8.0, radius_m=0.3, floor_m=0.1, speed_m_s=6.0, closer=3)
    result = safety_pass(pos, vel, radii, dt_s=DT_S, min_clearance_m=0.1, max_rounds=1)
    _check_floor_kept(pos, result.velocities_enu_m_s, radii, 0.1)


@pytest.mark.parametrize("seed", range(8))
def test_candidate_pairs_with_a_floor_equal_all_pairs(seed: int) -> None:
    pos, vel, radii = _scene(seed, 70, box_m=9.0, radius_m=0.2, floor_m=0.25, speed_m_s=4.0, closer=2)
    a = safety_pass(pos, vel, radii, dt_s=DT_S, min_clearance_m=0.25, pairs="candidates")
    b = safety_pass(pos, vel, radii, dt_s=DT_S, min_clearance_m=0.25, pairs="all")
    np.testing.assert_array_equal(a.velocities_enu_m_s, b.velocities_enu_m_s)
    assert a.rounds == b.rounds and a.fallback == b.fallback


def test_head_on_pair_stops_at_the_floor_not_at_contact() -> None:
    pos = np.array([[0.0, 0.0], [0.6, 0.0]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0]])  # gap 0.2 m closes in 0.1 s
    touch = safety_pass(pos, vel, [0.2, 0.2], dt_s=DT_S, min_clearance_m=0.0)
    floor = safety_pass(pos, vel, [0.2, 0.2], dt_s=DT_S, min_clearance_m=0.1)
    end_touch = np.linalg.norm(np.diff(pos + touch.velocities_enu_m_s * DT_S, axis=0)) - 0.4
    end_floor = np.linalg.norm(np.diff(pos + floor.velocities_enu_m_s * DT_S, axis=0)) - 0.4
    assert 0.0 < end_touch < 1e-5
    assert 0.1 <= end_floor < 0.1 + 1e-5


def test_a_bad_floor_is_rejected() -> None:
    with pytest.raises(PlannerInputError, match="min_clearance_m"):
        safety_pass(np.zeros((2, 2)), np.zeros((2, 2)), [0.1, 0.1], dt_s=DT_S, min_clearance_m=-0.01)
    with pytest.raises(PlannerInputError, match="min_clearance_m"):
        AvoidanceParams(min_clearance_m=float("nan"))


def test_default_floor_is_five_percent_of_the_smallest_radius_and_paper_mode_has_none() -> None:
    swarms = (SwarmParams("A", 0.4, 1.0, 1.0), SwarmParams("B", 0.2, 1.0, 1.0, safety_margin_m=0.3))
    assert DEFAULT_CLEARANCE_FLOOR_FRACTION == 0.05
    assert clearance_floor_m(swarms, AvoidanceParams()) == pytest.approx(0.01)
    assert clearance_floor_m(swarms, AvoidanceParams(min_clearance_m=0.3)) == 0.3
    assert clearance_floor_m(swarms, AvoidanceParams(min_clearance_m=0.0)) == 0.0
    assert clearance_floor_m(swarms, AvoidanceParams(mode="paper", min_clearance_m=0.3)) == 0.0


def _dense_swarms(
    seed: int,
    *,
    n_swarms: int,
    per_swarm: int,
    radius_m: float,
    floor_m: float,
) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    pos: list[np.ndarray] = []
    need = 2.0 * radius_m + floor_m
    while len(pos) < n_swarms * per_swarm:
        p = rng.uniform(-8.0, 8.0, 2)
        if HEXAGON.boundary_distance_m(p) > radius_m and all(np.linalg.norm(p - q) >= need for q in pos):
            pos.append(p)
    arr = np.array(pos)
    return [arr[s * per_swarm : (s + 1) * per_swarm] for s in range(n_swarms)]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("floor_m", [None, 0.15])
def test_plan_step_keeps_the_floor_and_fast_equals_reference(seed: int, floor_m: float | None) -> None:
    swarms = tuple(SwarmParams(f"S{k}", 0.45, 3.0, 1.0) for k in range(4))
    # tau of 1 s over a 0.1 s step: ORCA's LP is often infeasible here, so the pass has work.
    params = AvoidanceParams(tau_s=1.0, dt_s=DT_S, min_clearance_m=floor_m)
    floor = clearance_floor_m(swarms, params)
    positions = _dense_swarms(seed, n_swarms=4, per_swarm=12, radius_m=0.45, floor_m=floor)
    velocities = [np.zeros_like(p) for p in positions]
    fast = plan_step(positions, velocities, swarms, HEXAGON, density=UniformDensity(), params=params)
    ref = plan_step(positions, velocities, swarms, HEXAGON, density=UniformDensity(), params=params, fast=False)
    for a, b in zip(fast.velocities_enu_m_s, ref.velocities_enu_m_s):
        np.testing.assert_allclose(a, b, atol=1e-9, rtol=0)
    pos_all = np.concatenate(positions)
    _check_floor_kept(pos_all, np.concatenate(fast.velocities_enu_m_s), np.full(len(pos_all), 0.45), floor)


def test_dense_four_swarm_flight_never_goes_below_the_floor() -> None:
    # benchmarks/settling.py's dense scene, shortened: 4 x 12 discs of 0.45 m in a 260 m^2 hexagon.
    side_m = np.sqrt(2.0 * 260.0 / (3.0 * np.sqrt(3.0)))
    area = ConvexArea.from_vertices(
        [(side_m * np.cos(a), side_m * np.sin(a)) for a in np.linspace(0.0, 2.0 * np.pi, 7)[:-1]]
    )
    swarms = tuple(SwarmParams(f"S{k}", 0.45, 1.0, 1.0) for k in range(4))
    params = AvoidanceParams(tau_s=DT_S, dt_s=DT_S)
    floor = clearance_floor_m(swarms, params)
    rng = np.random.default_rng(12)
    pos: list[np.ndarray] = []
    while len(pos) < 48:
        p = rng.uniform(-side_m, side_m, 2)
        if area.boundary_distance_m(p) > 0.45 and all(np.linalg.norm(p - q) >= 0.9 + floor for q in pos):
            pos.append(p)
    starts = [np.array(pos[s * 12 : (s + 1) * 12]) for s in range(4)]
    result = simulate(starts, swarms, area, density=UniformDensity(), params=params, max_steps=150)
    assert result.summary()["min_clearance_m"] >= floor - TOL_M
