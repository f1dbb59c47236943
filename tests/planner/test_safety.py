"""The post-LP safety pass: no step it returns brings two discs into contact."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.metrics import continuous_clearance_m
from planner.safety import DEFAULT_MAX_ROUNDS, candidate_pairs, safety_pass, unsafe_pairs

DT_S = 0.1


def _step_clearance(pos: np.ndarray, vel: np.ndarray, radii: np.ndarray) -> np.ndarray:
    return continuous_clearance_m(np.stack([pos, pos + vel * DT_S]), radii)[0]


def test_head_on_pair_stops_just_before_contact() -> None:
    pos = np.array([[0.0, 0.0], [0.5, 0.0]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0]])  # closes 0.2 m in the step, gap is 0.1 m
    result = safety_pass(pos, vel, [0.2, 0.2], dt_s=DT_S)
    # Both scaled by the same factor: first contact after half the step.
    np.testing.assert_allclose(result.scale, [0.5, 0.5], atol=1e-5)
    clearance = _step_clearance(pos, result.velocities_enu_m_s, np.array([0.2, 0.2]))
    assert 0.0 <= clearance[0] < 1e-5
    assert result.limited.all() and not result.stopped.any()


def test_safe_velocities_are_left_alone() -> None:
    pos = np.array([[0.0, 0.0], [2.0, 0.0]])
    vel = np.array([[0.0, 1.0], [0.0, 1.0]])
    result = safety_pass(pos, vel, [0.2, 0.2], dt_s=DT_S)
    np.testing.assert_array_equal(result.velocities_enu_m_s, vel)
    assert result.rounds == 0 and not result.limited.any()


def test_pair_in_contact_by_rounding_may_separate_but_not_approach() -> None:
    pos = np.array([[0.0, 0.0], [0.4 - 1e-12, 0.0]])
    apart = np.array([[-1.0, 0.0], [1.0, 0.0]])
    assert unsafe_pairs(pos, apart, [0.2, 0.2], dt_s=DT_S) == []
    closing = np.array([[0.3, 0.0], [0.0, 1.0]])
    result = safety_pass(pos, closing, [0.2, 0.2], dt_s=DT_S)
    assert result.stopped.all()
    np.testing.assert_array_equal(result.velocities_enu_m_s, 0.0)


def test_scaling_a_leader_also_slows_its_follower() -> None:
    # A convoy heading east into a parked vehicle: the leader must stop short, and the follower
    # (safe against the unscaled leader) then has to slow down as well - the fixed point.
    pos = np.array([[0.0, 0.0], [0.45, 0.0], [0.9, 0.0]])
    vel = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    radii = np.array([0.2, 0.2, 0.2])
    result = safety_pass(pos, vel, radii, dt_s=DT_S)
    assert result.rounds >= 2
    assert _step_clearance(pos, result.velocities_enu_m_s, radii).min() >= 0.0
    assert result.scale[0] > 0.0


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 12))
def test_result_is_conflict_free_and_never_faster(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    radii = rng.uniform(0.05, 0.3, n)
    # Non-overlapping random starts in a small box so that many steps conflict.
    pos = []
    while len(pos) < n:
        p = rng.uniform(0.0, 2.0, 2)
        if all(np.linalg.norm(p - q) >= radii[len(pos)] + radii[k] for k, q in enumerate(pos)):
            pos.append(p)
    pos = np.array(pos)
    vel = rng.uniform(-4.0, 4.0, (n, 2))
    result = safety_pass(pos, vel, radii, dt_s=DT_S)
    assert _step_clearance(pos, result.velocities_enu_m_s, radii).min() >= -1e-12
    assert unsafe_pairs(pos, result.velocities_enu_m_s, radii, dt_s=DT_S) == []
    assert np.all((result.scale >= 0.0) & (result.scale <= 1.0))
    # Scaling only: each result is the input shortened along its own direction.
    np.testing.assert_allclose(result.velocities_enu_m_s, result.scale[:, None] * vel)


def test_pass_is_deterministic_and_order_independent() -> None:
    rng = np.random.default_rng(7)
    pos = np.array([[0.0, 0.0], [0.5, 0.1], [1.0, -0.1], [0.4, 0.6]])
    vel = rng.uniform(-3, 3, (4, 2))
    radii = np.full(4, 0.2)
    a = safety_pass(pos, vel, radii, dt_s=DT_S)
    perm = np.array([2, 0, 3, 1])
    b = safety_pass(pos[perm], vel[perm], radii[perm], dt_s=DT_S)
    np.testing.assert_allclose(a.velocities_enu_m_s[perm], b.velocities_enu_m_s, atol=1e-15)


@pytest.mark.parametrize("bad_dt", [0.0, -1.0])
def test_bad_time_step_is_rejected(bad_dt: float) -> None:
    with pytest.raises(ValueError, match="dt_s"):
        safety_pass(np.zeros((1, 2)), np.zeros((1, 2)), [0.1], dt_s=bad_dt)


# --- candidate pairs: the same pass at O(n log n) -------------------------------------------


def _dense_scene(seed: int, n: int, *, cells: int, speed_m_s: float):
    """n discs (radii 0.1-0.3 m) on distinct random cells of a jittered cells x cells grid of
    0.62 m (never overlapping, often within reach of each other), random velocities."""
    rng = np.random.default_rng(seed)
    picked = rng.choice(cells * cells, size=n, replace=False)
    pos = 0.62 * np.stack([picked % cells, picked // cells], axis=1).astype(float)
    pos += rng.uniform(-0.01, 0.01, pos.shape)
    return pos, rng.uniform(-speed_m_s, speed_m_s, (n, 2)), rng.uniform(0.1, 0.3, n)


def _assert_same_pass(a, b) -> None:
    np.testing.assert_array_equal(a.velocities_enu_m_s, b.velocities_enu_m_s)
    np.testing.assert_array_equal(a.scale, b.scale)
    np.testing.assert_array_equal(a.limited, b.limited)
    np.testing.assert_array_equal(a.stopped, b.stopped)
    assert (a.rounds, a.fallback) == (b.rounds, b.fallback)


@pytest.mark.parametrize("seed", range(4))
def test_candidate_pair_pass_equals_all_pairs_on_dense_scenes(seed: int) -> None:
    n = [150, 300, 400, 250][seed]
    pos, vel, radii = _dense_scene(seed, n, cells=[13, 20, 30, 16][seed], speed_m_s=4.0)
    a = safety_pass(pos, vel, radii, dt_s=DT_S, pairs="candidates")
    b = safety_pass(pos, vel, radii, dt_s=DT_S, pairs="all")
    assert b.limited.sum() >= 10 and b.rounds >= 2  # the scene exercises the pass
    _assert_same_pass(a, b)


def test_candidate_pair_pass_equals_all_pairs_in_the_fallback() -> None:
    pos, vel, radii = _dense_scene(9, 200, cells=15, speed_m_s=6.0)
    a = safety_pass(pos, vel, radii, dt_s=DT_S, max_rounds=1, pairs="candidates")
    b = safety_pass(pos, vel, radii, dt_s=DT_S, max_rounds=1, pairs="all")
    assert b.fallback and b.rounds > 1 and DEFAULT_MAX_ROUNDS > 1
    _assert_same_pass(a, b)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 60), st.floats(0.0, 8.0))
def test_candidate_pairs_hold_every_pair_that_can_touch(seed: int, n: int, speed: float) -> None:
    pos, vel, radii = _dense_scene(seed, n, cells=9, speed_m_s=speed)
    i, j = candidate_pairs(pos, vel, radii, dt_s=DT_S)
    got = set(zip(i.tolist(), j.tolist()))
    assert len(got) == len(i) and np.all(i < j)
    assert list(zip(i.tolist(), j.tolist())) == sorted(got)  # the all-pairs order
    # Every pair within the bound is a candidate (and so is every unsafe one).
    a, b = np.triu_indices(n, k=1)
    bound = radii[a] + radii[b] + (np.hypot(*vel[a].T) + np.hypot(*vel[b].T)) * DT_S
    within = np.hypot(*(pos[b] - pos[a]).T) < bound
    assert set(zip(a[within].tolist(), b[within].tolist())) <= got
    assert set(unsafe_pairs(pos, vel, radii, dt_s=DT_S)) <= got
    _assert_same_pass(safety_pass(pos, vel, radii, dt_s=DT_S), safety_pass(pos, vel, radii, dt_s=DT_S, pairs="all"))


def test_unknown_pairs_mode_is_rejected() -> None:
    with pytest.raises(ValueError, match="pairs"):
        safety_pass(np.zeros((2, 2)), np.zeros((2, 2)), [0.1, 0.1], dt_s=DT_S, pairs="some")
