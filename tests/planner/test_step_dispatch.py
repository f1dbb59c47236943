"""`plan_step` through the compiled step (`planner.step_dispatch`): the same `StepResult`, field by
field, as `plan_step`'s own fast path and as its reference path, on the scenes a flight gives it
(one planned swarm, foreign swarms estimated, a one-vehicle stand-in group), every mode."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import step_dispatch
from planner.algorithm import AvoidanceParams, NonCooperative, SwarmParams, plan_step
from planner.area import ConvexArea
from planner.density import GaussianMixtureDensity, UniformDensity
from planner.voronoi import Tessellation

SQUARE = ConvexArea.from_vertices([(0, 0), (30, 0), (30, 30), (0, 30)])
DENSITY = UniformDensity()
PARAMS = {
    "safe": AvoidanceParams(),
    "paper": AvoidanceParams(mode="paper"),
    "safe-current": AvoidanceParams(reference="current"),
    "foreign-0.8": AvoidanceParams(foreign_responsibility=0.8),
    "off": AvoidanceParams(enabled=False),
}
FIELDS = (
    "velocities_enu_m_s",
    "lp_velocities_enu_m_s",
    "preferred_enu_m_s",
    "centroids_enu_m",
    "infeasible",
    "max_violation_m_s",
    "safety_limited",
    "safety_stopped",
    "sidestepped",
    "held",
)


def _scene(seed: int, counts: list[int]):
    rng = np.random.default_rng(seed)
    pos = [rng.uniform(2.0, 28.0, (c, 2)) for c in counts]
    vel = [rng.uniform(-1.0, 1.0, (c, 2)) for c in counts]
    swarms = [
        SwarmParams(name=f"S{k}", radius_m=0.5, max_speed_m_s=2.0 + 0.5 * k, gain=1.0 + 0.2 * k)
        for k in range(len(counts))
    ]
    return pos, vel, swarms


def _assert_same(actual, expected) -> None:
    assert actual.planned == expected.planned
    assert actual.safety_fallback == expected.safety_fallback
    for name in FIELDS:
        a, e = getattr(actual, name), getattr(expected, name)
        assert len(a) == len(e), name
        for s, (x, y) in enumerate(zip(a, e)):
            assert (x is None) == (y is None), (name, s, x, y)
            if x is not None:
                np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, err_msg=f"{name}[{s}]")
    for t_a, t_e in zip(actual.tessellations, expected.tessellations):
        assert isinstance(t_a, Tessellation)
        np.testing.assert_allclose(t_a.masses, t_e.masses, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(t_a.centroids_enu_m, t_e.centroids_enu_m, rtol=0, atol=1e-9)


@pytest.mark.parametrize("mode", sorted(PARAMS))
@pytest.mark.parametrize("counts", [[4, 4], [6, 3, 1], [1, 5]])
def test_the_compiled_plan_step_equals_its_own_paths(mode: str, counts: list[int]) -> None:
    pos, vel, swarms = _scene(7 + sum(counts), counts)
    params = PARAMS[mode]
    kw = dict(density=DENSITY, params=params, plan_for=[0])
    compiled = plan_step(pos, vel, swarms, SQUARE, **kw)
    with step_dispatch.uncompiled():
        python_fast = plan_step(pos, vel, swarms, SQUARE, **kw)
    reference = plan_step(pos, vel, swarms, SQUARE, fast=False, **kw)
    _assert_same(compiled, python_fast)
    _assert_same(compiled, reference)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    counts=st.lists(st.integers(1, 6), min_size=1, max_size=4),
    mode=st.sampled_from(sorted(PARAMS)),
    plan_all=st.booleans(),
)
def test_the_compiled_plan_step_equals_its_fast_path_property(seed, counts, mode, plan_all) -> None:
    pos, vel, swarms = _scene(seed, counts)
    kw = dict(density=DENSITY, params=PARAMS[mode], plan_for=None if plan_all else [0])
    compiled = plan_step(pos, vel, swarms, SQUARE, **kw)
    with step_dispatch.uncompiled():
        python_fast = plan_step(pos, vel, swarms, SQUARE, **kw)
    _assert_same(compiled, python_fast)


def _kept_planners() -> int:
    return sum(len(planners._planners) for _, planners in step_dispatch._KEPT.values())


def test_a_flight_s_changing_track_count_reuses_one_planner_per_shape() -> None:
    step_dispatch._KEPT.clear()
    for counts in ([4, 2], [4, 3], [4, 2], [4, 3]):
        pos, vel, swarms = _scene(1, counts)
        plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=PARAMS["safe"], plan_for=[0])
    assert _kept_planners() == 2


def test_non_cooperative_vehicles_run_compiled_and_equal_plan_step_s_own_paths() -> None:
    pos, vel, swarms = _scene(21, [4, 3, 2])
    flags = (np.zeros(4, bool), np.array([False, True, False]), np.array([True, True]))
    margins = (np.zeros(4), np.array([0.0, 0.7, 0.0]), np.array([0.3, 1.1]))
    nc = NonCooperative(flags=flags, margin_m=margins, horizon_s=3.0)
    kw = dict(density=DENSITY, params=PARAMS["safe"], plan_for=[0], noncooperative=nc)
    step_dispatch._KEPT.clear()
    compiled = plan_step(pos, vel, swarms, SQUARE, **kw)
    assert _kept_planners() == 1
    with step_dispatch.uncompiled():
        python_fast = plan_step(pos, vel, swarms, SQUARE, **kw)
    reference = plan_step(pos, vel, swarms, SQUARE, fast=False, **kw)
    _assert_same(compiled, python_fast)
    _assert_same(compiled, reference)


def test_a_planner_busy_in_another_thread_s_step_is_not_entered() -> None:
    pos, vel, swarms = _scene(4, [4, 4])
    kw = dict(density=DENSITY, params=PARAMS["safe"], plan_for=[0])
    step_dispatch._KEPT.clear()
    plan_step(pos, vel, swarms, SQUARE, **kw)
    ((_, planners),) = step_dispatch._KEPT.values()
    (planner,) = planners._planners.values()
    token = step_dispatch._TOKENS[planner]
    token.pop()  # as if another thread were in its step
    try:
        before = planner.result.velocities_enu_m_s.copy()
        moved = [p + 0.5 for p in pos]
        busy = plan_step(moved, vel, swarms, SQUARE, **kw)
        np.testing.assert_array_equal(planner.result.velocities_enu_m_s, before)  # buffers untouched
    finally:
        token.append(True)
    with step_dispatch.uncompiled():
        expected = plan_step(moved, vel, swarms, SQUARE, **kw)
    _assert_same(busy, expected)


def test_results_are_copies_not_the_planner_s_buffers() -> None:
    pos, vel, swarms = _scene(3, [4, 4])
    kw = dict(density=DENSITY, params=PARAMS["safe"], plan_for=[0])
    first = plan_step(pos, vel, swarms, SQUARE, **kw)
    kept = first.velocities_enu_m_s[0].copy()
    pos2 = [p + 1.0 for p in pos]
    plan_step(pos2, vel, swarms, SQUARE, **kw)
    np.testing.assert_array_equal(first.velocities_enu_m_s[0], kept)


def test_what_the_kernel_does_not_take_runs_plan_step_s_own_paths() -> None:
    pos, vel, swarms = _scene(5, [3, 3])
    gaussian = GaussianMixtureDensity(
        weights=np.array([1.0]),
        means_enu_m=np.array([[15.0, 15.0]]),
        covariances_enu_m2=np.array([[[25.0, 0.0], [0.0, 25.0]]]),
    )
    assert not step_dispatch.compiled_takes(pos, gaussian, None, None)
    assert not step_dispatch.compiled_takes([pos[0], np.zeros((0, 2))], DENSITY, None, None)
    assert not step_dispatch.compiled_takes(pos, DENSITY, object(), None)  # a free space
    assert step_dispatch.compiled_takes(pos, DENSITY, None, None)
    with step_dispatch.uncompiled():
        assert not step_dispatch.compiled_takes(pos, DENSITY, None, None)
    result = plan_step(pos, vel, swarms, SQUARE, density=gaussian, params=PARAMS["safe"], plan_for=[0])
    assert result.velocities_enu_m_s[0].shape == (3, 2)


def test_coincident_generators_fall_back_and_still_match() -> None:
    pos, vel, swarms = _scene(9, [4, 3])
    pos[0][1] = pos[0][0]  # shared cell: the kernel gives the step back
    kw = dict(density=DENSITY, params=PARAMS["safe"], plan_for=[0])
    compiled = plan_step(pos, vel, swarms, SQUARE, **kw)
    with step_dispatch.uncompiled():
        python_fast = plan_step(pos, vel, swarms, SQUARE, **kw)
    _assert_same(compiled, python_fast)


def test_tessellations_read_after_the_next_step_are_still_this_step_s() -> None:
    pos, vel, swarms = _scene(8, [5, 4])
    kw = dict(density=DENSITY, params=PARAMS["safe"], plan_for=[0])
    first = plan_step(pos, vel, swarms, SQUARE, **kw)
    assert isinstance(first.tessellations, step_dispatch.LazyTessellations)
    plan_step([p[::-1] + 0.3 for p in pos], vel, swarms, SQUARE, **kw)  # overwrites the planner's buffers
    with step_dispatch.uncompiled():
        expected = plan_step(pos, vel, swarms, SQUARE, **kw)
    assert len(first.tessellations) == 2
    for lazy, eager in zip(first.tessellations, expected.tessellations):
        np.testing.assert_allclose(lazy.masses, eager.masses, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(lazy.centroids_enu_m, eager.centroids_enu_m, rtol=0, atol=1e-9)
        for c_lazy, c_eager in zip(lazy.cells, eager.cells):
            assert _polygon_area(c_lazy) == pytest.approx(_polygon_area(c_eager), rel=1e-9)
    assert first.tessellations[-1] is first.tessellations[1]  # built once
    with pytest.raises(IndexError):
        first.tessellations[2]


def _polygon_area(vertices) -> float:
    x, y = np.asarray(vertices, dtype=float).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
