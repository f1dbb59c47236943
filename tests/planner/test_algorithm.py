"""Algorithm 1 for every swarm at once: Lloyd's law, the batched step against the literal loop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner.algorithm as algorithm
from planner import step_dispatch
from planner.algorithm import AvoidanceParams, SwarmParams, lloyd_velocity, plan_step
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.errors import PlannerInputError
from planner.reference import plan_step_reference
from planner.safety import unsafe_pairs

PENTAGON = ConvexArea.from_vertices([(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)])
S1_START = np.array([(2, 1), (2, 1.5), (2.5, 1), (2.5, 1.5)], dtype=float)
S2_START = np.array([(5, 6), (5, 6.5), (5.5, 6), (5.5, 6.5)], dtype=float)
DENSITY = UniformDensity()


def _swarms(n: int = 2, **overrides) -> list[SwarmParams]:
    base = dict(radius_m=0.2, max_speed_m_s=1.0, gain=1.0)
    base.update(overrides)
    return [SwarmParams(name=f"S{k + 1}", **base) for k in range(n)]


def _random_scene(seed: int, counts: list[int], radius: float = 0.2):
    """Non-overlapping random positions inside the pentagon, random current velocities."""
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    total = sum(counts)
    while len(pts) < total:
        p = rng.uniform([0.0, 0.0], [8.0, 8.0])
        if PENTAGON.boundary_distance_m(p) >= radius and all(np.linalg.norm(p - q) >= 2 * radius for q in pts):
            pts.append(p)
    pts_arr = np.array(pts)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    positions = [pts_arr[bounds[s] : bounds[s + 1]] for s in range(len(counts))]
    velocities = [rng.uniform(-1.0, 1.0, (c, 2)) * 0.5 for c in counts]
    return positions, velocities


def _assert_same_step(a, b, *, swarms) -> None:
    for s in range(len(swarms)):
        if not a.planned[s]:
            continue
        np.testing.assert_allclose(a.velocities_enu_m_s[s], b.velocities_enu_m_s[s], atol=1e-9, rtol=0)
        np.testing.assert_allclose(a.lp_velocities_enu_m_s[s], b.lp_velocities_enu_m_s[s], atol=1e-9, rtol=0)
        np.testing.assert_array_equal(a.infeasible[s], b.infeasible[s])
        np.testing.assert_allclose(a.preferred_enu_m_s[s], b.preferred_enu_m_s[s], atol=1e-12)


# --- Lloyd's law ------------------------------------------------------------------


def test_lloyd_velocity_points_at_the_centroid_and_is_limited_to_max_speed() -> None:
    pos = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])
    cms = np.array([[3.0, 4.0], [1.1, 1.0], [2.0, 2.0]])
    u = lloyd_velocity(pos, cms, gain=2.0, max_speed_m_s=1.0)
    np.testing.assert_allclose(u[0], [0.6, 0.8])  # capped, same direction
    np.testing.assert_allclose(u[1], [0.2, 0.0])  # c (CM - x), below the cap
    np.testing.assert_array_equal(u[2], [0.0, 0.0])
    assert np.all(np.linalg.norm(u, axis=1) <= 1.0 + 1e-15)


# --- parameters ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(radius_m=0.0), "radius_m"),
        (dict(max_speed_m_s=-1.0), "max_speed_m_s"),
        (dict(gain=float("nan")), "gain"),
        (dict(safety_margin_m=-0.1), "safety_margin_m"),
    ],
)
def test_bad_swarm_params_name_the_field(kwargs, field) -> None:
    base = dict(name="S1", radius_m=0.2, max_speed_m_s=1.0, gain=1.0)
    base.update(kwargs)
    with pytest.raises(PlannerInputError, match=field):
        SwarmParams(**base)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(tau_s=0.0), "tau_s"),
        (dict(reference="future"), "reference"),
        (dict(mode="reckless"), "mode"),
        (dict(foreign_responsibility=1.5), "foreign_responsibility"),
        (dict(estimated_gain=0.0), "estimated_gain"),
    ],
)
def test_bad_avoidance_params_name_the_field(kwargs, field) -> None:
    with pytest.raises(PlannerInputError, match=field):
        AvoidanceParams(**kwargs)


def test_mismatched_inputs_are_rejected() -> None:
    swarms = _swarms()
    with pytest.raises(PlannerInputError, match="velocities_enu_m_s"):
        plan_step(
            [S1_START, S2_START],
            [np.zeros((4, 2)), np.zeros((3, 2))],
            swarms,
            PENTAGON,
            density=DENSITY,
            params=AvoidanceParams(),
        )
    with pytest.raises(PlannerInputError, match="plan_for"):
        plan_step(
            [S1_START, S2_START],
            [np.zeros((4, 2))] * 2,
            swarms,
            PENTAGON,
            density=DENSITY,
            params=AvoidanceParams(),
            plan_for=["S9"],
        )


# --- the batched step equals the literal per-vehicle loop ------------------------------

PARAM_CASES = {
    "paper-preferred": AvoidanceParams(mode="paper"),
    "paper-current": AvoidanceParams(mode="paper", reference="current"),
    "paper-full-foreign": AvoidanceParams(mode="paper", foreign_responsibility=1.0),
    "paper-tau-3dt": AvoidanceParams(mode="paper", tau_s=0.3),
    "safe": AvoidanceParams(),
    "safe-current": AvoidanceParams(reference="current"),
    "no-avoidance": AvoidanceParams(enabled=False),
}


@pytest.mark.parametrize("case", sorted(PARAM_CASES))
def test_batched_step_equals_literal_algorithm_on_paper_example_starts(case: str) -> None:
    swarms = _swarms()
    pos = [S1_START, S2_START]
    vel = [np.zeros((4, 2)), np.zeros((4, 2))]
    params = PARAM_CASES[case]
    a = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    b = plan_step_reference(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    _assert_same_step(a, b, swarms=swarms)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("case", ["paper-preferred", "paper-current", "safe"])
def test_batched_step_equals_literal_algorithm_on_random_scenes(seed: int, case: str) -> None:
    counts = [[3, 4], [5, 2, 3], [1, 6], [4, 4, 4], [2, 2], [6, 5]][seed]
    swarms = [
        SwarmParams(name=f"S{k}", radius_m=0.15 + 0.05 * k, max_speed_m_s=0.8 + 0.3 * k, gain=1.0 + 0.5 * k)
        for k in range(len(counts))
    ]
    pos, vel = _random_scene(seed, counts, radius=0.3)
    params = PARAM_CASES[case]
    if seed % 2:
        params = replace(params, estimated_gain=1.3, foreign_responsibility=0.75)
    a = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    b = plan_step_reference(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    _assert_same_step(a, b, swarms=swarms)


def test_dense_scene_has_infeasible_lps_and_batched_still_equals_literal() -> None:
    # Three swarms packed closely: some LPs are infeasible, the fallback must match too.
    rng = np.random.default_rng(3)
    grid = np.array([(2.0 + 0.42 * i, 1.0 + 0.42 * j) for i in range(4) for j in range(4)])
    grid += rng.uniform(-0.005, 0.005, grid.shape)
    pos = [grid[0:6], grid[6:11], grid[11:16]]
    vel = [np.zeros((len(p), 2)) for p in pos]
    swarms = _swarms(3)
    params = AvoidanceParams(mode="paper", reference="current")
    vel = [rng.uniform(-1, 1, (len(p), 2)) for p in pos]
    a = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    b = plan_step_reference(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    assert np.concatenate(a.infeasible).any()
    _assert_same_step(a, b, swarms=swarms)


@pytest.mark.parametrize("gains", [(1.0, 1.0, 1.0), (1.0, 1.5, 0.8)])
@pytest.mark.parametrize("case", ["paper-preferred", "safe"])
def test_plan_for_one_swarm_commands_what_the_whole_step_commands(case: str, gains) -> None:
    # With different gains every planner assumes its own gain for the others (assumption 2),
    # so each has its own view; planning everyone at once must still match each planner.
    swarms = [
        SwarmParams("A", 0.2, 1.0, gains[0]),
        SwarmParams("B", 0.25, 1.2, gains[1]),
        SwarmParams("C", 0.2, 0.7, gains[2]),
    ]
    pos, vel = _random_scene(11, [4, 3, 5], radius=0.3)
    params = PARAM_CASES[case]
    everyone = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    for s, name in enumerate(["A", "B", "C"]):
        alone = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params, plan_for=[name])
        assert alone.planned == tuple(k == s for k in range(3))
        np.testing.assert_array_equal(alone.velocities_enu_m_s[s], everyone.velocities_enu_m_s[s])
        if params.mode == "paper":
            assert all(alone.velocities_enu_m_s[k] is None for k in range(3) if k != s)
        else:
            # "safe" needs the others' LP results: they are there, as estimates.
            assert all(alone.velocities_enu_m_s[k] is not None for k in range(3))


@pytest.mark.parametrize("fast", [True, False])
def test_each_swarm_is_tessellated_once_per_step(monkeypatch, fast: bool) -> None:
    # Swarms tessellated, one entry per swarm, through `tessellate` or `tessellate_many`.
    calls = []
    real, real_many = algorithm.tessellate, algorithm.tessellate_many

    def counting(points, area, density):
        calls.append(len(points))
        return real(points, area, density)

    def counting_many(positions, area, density):
        calls.extend(len(p) for p in positions)
        return real_many(positions, area, density)

    monkeypatch.setattr(algorithm, "tessellate", counting)
    monkeypatch.setattr(algorithm, "tessellate_many", counting_many)
    swarms = _swarms(3)
    pos, vel = _random_scene(5, [4, 4, 4])
    with step_dispatch.uncompiled():  # the compiled step tessellates inside its kernel
        plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=AvoidanceParams(), fast=fast)
    assert calls == [4, 4, 4]


def test_safe_step_leaves_no_unsafe_pair_even_when_lps_are_infeasible() -> None:
    grid = np.array([(2.0 + 0.41 * i, 1.0 + 0.41 * j) for i in range(5) for j in range(4)])
    pos = [grid[0::3], grid[1::3], grid[2::3]]
    rng = np.random.default_rng(0)
    vel = [rng.uniform(-1, 1, (len(p), 2)) for p in pos]
    swarms = _swarms(3)
    params = AvoidanceParams(reference="current")
    step = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    v = np.concatenate(step.velocities_enu_m_s)
    assert unsafe_pairs(np.concatenate(pos), v, np.full(len(v), 0.2), dt_s=params.dt_s) == []
    assert np.all(np.linalg.norm(v, axis=1) <= 1.0 + 1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["preferred", "current"]))
def test_safe_step_never_leaves_an_unsafe_pair(seed: int, reference: str) -> None:
    rng = np.random.default_rng(seed)
    counts = [int(c) for c in rng.integers(1, 7, size=int(rng.integers(1, 4)))]
    pos, vel = _random_scene(seed, counts, radius=0.2)
    vel = [v * 4.0 for v in vel]
    swarms = _swarms(len(counts), max_speed_m_s=2.0)
    params = AvoidanceParams(reference=reference, foreign_responsibility=float(rng.uniform(0.5, 1.0)))
    step = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    v = np.concatenate(step.velocities_enu_m_s)
    assert unsafe_pairs(np.concatenate(pos), v, np.full(len(v), 0.2), dt_s=params.dt_s) == []
    assert np.all(np.linalg.norm(v, axis=1) <= 2.0 + 1e-12)


def test_velocities_stay_within_max_speed_and_the_area() -> None:
    swarms = _swarms(2, max_speed_m_s=3.0)
    pos, vel = _random_scene(2, [6, 6])
    for params in (AvoidanceParams(), AvoidanceParams(mode="paper")):
        step = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
        for p, v in zip(pos, step.velocities_enu_m_s):
            assert np.all(np.linalg.norm(v, axis=1) <= 3.0 + 1e-12)
            assert np.all(PENTAGON.contains(p + v * params.dt_s, tol_m=1e-9))


def test_no_avoidance_commands_plain_lloyd() -> None:
    swarms = _swarms()
    step = plan_step(
        [S1_START, S2_START],
        [np.zeros((4, 2))] * 2,
        swarms,
        PENTAGON,
        density=DENSITY,
        params=AvoidanceParams(enabled=False),
    )
    for s in range(2):
        expected = lloyd_velocity([S1_START, S2_START][s], step.centroids_enu_m[s], gain=1.0, max_speed_m_s=1.0)
        np.testing.assert_array_equal(step.velocities_enu_m_s[s], expected)


def test_safe_mode_without_the_pass_is_the_lp_on_inflated_radii() -> None:
    # The ablation switch: "safe" without the pass is "paper" with radii grown by the margin.
    pos, vel = _random_scene(4, [4, 5])
    margin = 0.05
    no_pass = plan_step(
        pos, vel, _swarms(), PENTAGON, density=DENSITY, params=AvoidanceParams(safety_pass=False, safe_margin_m=margin)
    )
    paper_big = plan_step(
        pos, vel, _swarms(radius_m=0.2 + margin), PENTAGON, density=DENSITY, params=AvoidanceParams(mode="paper")
    )
    for s in range(2):
        np.testing.assert_array_equal(no_pass.velocities_enu_m_s[s], paper_big.velocities_enu_m_s[s])
        np.testing.assert_array_equal(no_pass.velocities_enu_m_s[s], no_pass.lp_velocities_enu_m_s[s])


# --- the fast path (compiled ORCA, neighbour table, candidate pairs) equals the reference ------

SQUARE = ConvexArea.from_vertices([(0, 0), (20, 0), (20, 20), (0, 20)])


def _assert_same_full_step(a, b) -> None:
    """Every field of two steps: velocities to 1e-9, flags exactly."""
    assert a.planned == b.planned and a.safety_fallback == b.safety_fallback
    for s in range(len(a.planned)):
        np.testing.assert_allclose(a.centroids_enu_m[s], b.centroids_enu_m[s], atol=1e-12, rtol=0)
        np.testing.assert_allclose(a.preferred_enu_m_s[s], b.preferred_enu_m_s[s], atol=1e-12, rtol=0)
        for name in ("velocities_enu_m_s", "lp_velocities_enu_m_s", "max_violation_m_s"):
            x, y = getattr(a, name)[s], getattr(b, name)[s]
            assert (x is None) == (y is None), name
            if x is not None:
                np.testing.assert_allclose(x, y, atol=1e-9, rtol=0, err_msg=name)
        for name in ("infeasible", "safety_limited", "safety_stopped"):
            x, y = getattr(a, name)[s], getattr(b, name)[s]
            assert (x is None) == (y is None), name
            if x is not None:
                np.testing.assert_array_equal(x, y, err_msg=name)


def _dense_square_scene(seed: int, counts: list[int], *, spacing_m: float):
    """Swarms interleaved on a jittered grid in the middle of SQUARE, random current velocities."""
    rng = np.random.default_rng(seed)
    total = sum(counts)
    side = int(np.ceil(np.sqrt(total)))
    cells = rng.permutation(side * side)[:total]
    pts = 10.0 + spacing_m * (np.stack([cells % side, cells // side], axis=1) - (side - 1) / 2)
    pts = pts + rng.uniform(-0.02, 0.02, pts.shape)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    pos = [pts[bounds[s] : bounds[s + 1]] for s in range(len(counts))]
    vel = [rng.uniform(-1.0, 1.0, (c, 2)) for c in counts]
    return pos, vel


@pytest.mark.parametrize("case", sorted(PARAM_CASES))
def test_fast_path_equals_reference_path_on_paper_example_starts(case: str) -> None:
    swarms = _swarms()
    pos, vel = [S1_START, S2_START], [np.zeros((4, 2)), np.zeros((4, 2))]
    params = PARAM_CASES[case]
    fast = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
    slow = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params, fast=False)
    _assert_same_full_step(fast, slow)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("case", ["paper-preferred", "paper-current", "safe", "safe-current"])
def test_fast_path_equals_reference_path_on_dense_scenes(seed: int, case: str) -> None:
    # tau = 1 s as in the benchmark scenes: the neighbour distance (about 6.4 m) leaves out
    # many vehicles of the 20 m square, and the packed grid makes LPs infeasible.
    counts = [[20, 15, 15], [30, 30], [12, 12, 12, 12], [25, 20]][seed]
    swarms = [
        SwarmParams(
            name=f"S{k}",
            radius_m=0.2 + 0.03 * k,
            max_speed_m_s=1.0 + 0.2 * k,
            gain=1.0 + 0.25 * k,
            safety_margin_m=0.01 * (k % 2),
        )
        for k in range(len(counts))
    ]
    pos, vel = _dense_square_scene(seed, counts, spacing_m=0.6)
    params = replace(PARAM_CASES[case], tau_s=1.0)
    if seed % 2:
        params = replace(params, estimated_gain=1.3, foreign_responsibility=0.75)
    fast = plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=params)
    slow = plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=params, fast=False)
    _assert_same_full_step(fast, slow)
    if params.mode == "paper":
        assert np.concatenate(fast.infeasible).any()  # the fallback is covered too


@pytest.mark.parametrize("gains", [(1.0, 1.0, 1.0), (1.0, 1.5, 0.8)])
@pytest.mark.parametrize("case", ["paper-preferred", "safe", "safe-current"])
def test_fast_path_equals_reference_path_for_each_planner(case: str, gains) -> None:
    swarms = [
        SwarmParams("A", 0.2, 1.0, gains[0]),
        SwarmParams("B", 0.25, 1.2, gains[1]),
        SwarmParams("C", 0.2, 0.7, gains[2]),
    ]
    pos, vel = _dense_square_scene(7, [15, 10, 12], spacing_m=0.65)
    params = replace(PARAM_CASES[case], tau_s=1.0)
    for name in ["A", "B", "C"]:
        fast = plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=params, plan_for=[name])
        slow = plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=params, plan_for=[name], fast=False)
        _assert_same_full_step(fast, slow)


def test_fast_path_equals_the_literal_loop_on_a_dense_infeasible_scene() -> None:
    pos, vel = _dense_square_scene(5, [8, 7, 6], spacing_m=0.45)
    swarms = _swarms(3)
    for params in (
        AvoidanceParams(mode="paper", reference="current", tau_s=1.0),
        AvoidanceParams(reference="current", tau_s=1.0, foreign_responsibility=0.8),
    ):
        fast = plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=params)
        literal = plan_step_reference(pos, vel, swarms, SQUARE, density=DENSITY, params=params)
        assert np.concatenate(fast.infeasible).any()
        _assert_same_step(fast, literal, swarms=swarms)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_fast_path_equals_reference_path_on_random_settings(seed: int) -> None:
    rng = np.random.default_rng(seed)
    counts = [int(c) for c in rng.integers(1, 12, size=int(rng.integers(1, 4)))]
    pos, vel = _dense_square_scene(seed, counts, spacing_m=float(rng.uniform(0.45, 1.5)))
    vel = [v * float(rng.uniform(0.0, 3.0)) for v in vel]
    swarms = [
        SwarmParams(
            name=f"S{k}",
            radius_m=float(rng.uniform(0.1, 0.22)),
            max_speed_m_s=float(rng.uniform(0.5, 2.0)),
            gain=float(rng.uniform(0.5, 2.0)),
            safety_margin_m=float(rng.choice([0.0, 0.01])),
        )
        for k in range(len(counts))
    ]
    params = AvoidanceParams(
        tau_s=float(rng.choice([0.1, 0.5, 1.0])),
        reference=str(rng.choice(["preferred", "current"])),
        mode=str(rng.choice(["paper", "safe"])),
        foreign_responsibility=float(rng.choice([0.5, 0.75, 1.0])),
        estimated_gain=None if rng.random() < 0.5 else 1.2,
        boundary=bool(rng.random() < 0.8),
    )
    plan_for = None if rng.random() < 0.5 else [int(rng.integers(len(counts)))]
    fast = plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=params, plan_for=plan_for)
    slow = plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=params, plan_for=plan_for, fast=False)
    _assert_same_full_step(fast, slow)
