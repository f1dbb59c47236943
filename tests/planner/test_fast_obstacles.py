"""The compiled obstacle lines and free-space LPs (`planner.fast_obstacles`) against the Python
reference: `obstacle_halfplanes` line for line, and `plan_step` on free-space scenes (zones, the
L field of configs/plan_l_field_zones.yaml, random vehicles) equal to `plan_step(fast=False)`."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.algorithm import AvoidanceParams, SwarmParams, _obstacles_of, plan_step
from planner.density import UniformDensity
from planner.fast_obstacles import obstacle_halfplanes_fast
from planner.freespace import FreeSpace
from planner.obstacles import Obstacles, obstacle_halfplanes

ROOT = Path(__file__).resolve().parents[2]
L_SHAPE = [(0, 0), (40, 0), (40, 15), (15, 15), (15, 40), (0, 40)]
FIELD = FreeSpace.from_vertices(L_SHAPE, holes=[[(22, 4), (30, 4), (30, 10), (22, 10)]], circles=[((7.0, 28.0), 3.0)])
SWARMS = [SwarmParams(f"s{k}", 0.5, 2.0, 1.0 + 0.2 * k) for k in range(3)]


@cache
def l_field_plan():
    from bridge.mission import load_and_resolve

    return load_and_resolve(ROOT / "configs" / "plan_l_field_zones.yaml")


def obstacle_sets() -> list[Obstacles]:
    """F of FIELD, the L field's F, and free-standing rings: a convex box, a non-convex
    counter-clockwise L, a clockwise boundary square, a two-vertex segment."""
    box = [(2.0, 2.0), (6.0, 2.0), (6.0, 5.0), (2.0, 5.0)]
    ell = [(-6.0, -6.0), (-3.0, -6.0), (-3.0, -5.0), (-5.0, -5.0), (-5.0, -3.0), (-6.0, -3.0)]
    bound = [(-10.0, -10.0), (-10.0, 10.0), (10.0, 10.0), (10.0, -10.0)]
    segment = [(-2.0, 6.0), (3.0, 7.5)]
    return [
        _obstacles_of(FIELD),
        _obstacles_of(l_field_plan().free_space),
        Obstacles.from_rings([box, ell, bound, segment]),
    ]


@settings(max_examples=60, deadline=None)
@given(
    which=st.integers(0, 2),
    vertex=st.integers(0, 10_000),
    offset=st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0)),
    vel=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
    radius=st.floats(0.2, 1.5),
    tau_obst=st.floats(0.3, 4.0),
    max_speed=st.floats(0.0, 3.5),
)
def test_compiled_obstacle_lines_equal_obstacle_halfplanes(which, vertex, offset, vel, radius, tau_obst, max_speed):
    # Near a vertex (collision, oblique and usual cases, both sides of each edge).
    obstacles = obstacle_sets()[which]
    pos = obstacles.points_enu_m[vertex % obstacles.n_vertices] + np.asarray(offset)
    kw = dict(tau_obst_s=tau_obst, max_speed_m_s=max_speed)
    ref = obstacle_halfplanes(pos, vel, radius, obstacles, **kw)
    got = obstacle_halfplanes_fast(pos, vel, radius, obstacles, **kw)
    assert got.points.shape == ref.points.shape
    np.testing.assert_allclose(got.points, ref.points, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(got.directions, ref.directions, rtol=0.0, atol=1e-9)


def test_compiled_obstacle_lines_on_a_grid_over_the_l_field():
    """Every position of a 1 m grid over the L field's hull, three velocities: the same lines."""
    plan = l_field_plan()
    obstacles = _obstacles_of(plan.free_space)
    lo = obstacles.points_enu_m.min(axis=0) - 3.0
    hi = obstacles.points_enu_m.max(axis=0) + 3.0
    n_lines = 0
    for x in np.arange(lo[0], hi[0], 1.0):
        for y in np.arange(lo[1], hi[1], 1.0):
            for vel in ((0.0, 0.0), (2.5, -1.0), (-1.0, 2.9)):
                ref = obstacle_halfplanes((x, y), vel, 1.3, obstacles, tau_obst_s=1.0, max_speed_m_s=3.0)
                got = obstacle_halfplanes_fast((x, y), vel, 1.3, obstacles, tau_obst_s=1.0, max_speed_m_s=3.0)
                assert got.points.shape == ref.points.shape
                np.testing.assert_allclose(got.points, ref.points, rtol=0.0, atol=1e-9)
                np.testing.assert_allclose(got.directions, ref.directions, rtol=0.0, atol=1e-9)
                n_lines += len(ref.points)
    assert n_lines > 1000


def _assert_steps_equal(fast, ref, n_swarms: int) -> None:
    for s in range(n_swarms):
        for name in ("velocities_enu_m_s", "lp_velocities_enu_m_s", "max_violation_m_s"):
            np.testing.assert_allclose(getattr(fast, name)[s], getattr(ref, name)[s], rtol=0.0, atol=1e-9)
        for name in ("infeasible", "zone_limited", "safety_limited", "sidestepped", "held"):
            np.testing.assert_array_equal(getattr(fast, name)[s], getattr(ref, name)[s])
        np.testing.assert_allclose(fast.preferred_enu_m_s[s], ref.preferred_enu_m_s[s], atol=1e-12)
        np.testing.assert_allclose(fast.waypoints_enu_m[s], ref.waypoints_enu_m[s], atol=1e-12)


def random_free_scene(rng: np.random.Generator, counts: tuple[int, ...], spacing_m: float):
    """Positions with every disc (0.5 m) in FIELD, `spacing_m` apart, random velocities."""
    region = FIELD.inflated(0.55)
    pts: list[np.ndarray] = []
    while len(pts) < sum(counts):
        p = rng.uniform(0, 40, size=2)
        if region.covers(shapely.Point(p)) and all(np.hypot(*(p - q)) > spacing_m for q in pts):
            pts.append(p)
    bounds = np.cumsum((0,) + counts)
    pos = [np.array(pts[bounds[s] : bounds[s + 1]]) for s in range(len(counts))]
    vel = [rng.uniform(-2, 2, size=(c, 2)) for c in counts]
    return pos, vel


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    counts=st.lists(st.integers(1, 6), min_size=1, max_size=3).map(tuple),
    spacing=st.floats(1.05, 4.0),
    mode=st.sampled_from(["safe", "paper"]),
    reference=st.sampled_from(["preferred", "current"]),
    tau=st.floats(0.3, 3.0),
    foreign=st.sampled_from([0.5, 0.8, 1.0]),
)
def test_plan_step_on_free_space_equals_the_reference_path(seed, counts, spacing, mode, reference, tau, foreign):
    pos, vel = random_free_scene(np.random.default_rng(seed), counts, spacing)
    params = AvoidanceParams(mode=mode, reference=reference, tau_s=tau, foreign_responsibility=foreign)
    swarms = SWARMS[: len(counts)]
    kw = dict(density=UniformDensity(), params=params, free_space=FIELD)
    fast = plan_step(pos, vel, swarms, FIELD.hull_area, fast=True, **kw)
    ref = plan_step(pos, vel, swarms, FIELD.hull_area, fast=False, **kw)
    _assert_steps_equal(fast, ref, len(counts))


def test_the_l_field_mission_flown_30_steps_equals_the_reference_path_each_step():
    """configs/plan_l_field_zones.yaml from its starts: both paths step by step, each fed the
    fast path's velocities, equal at every step."""
    plan = l_field_plan()
    pos = [np.asarray(p, dtype=float) for p in plan.starts_enu_m]
    vel = [np.zeros_like(p) for p in pos]
    kw = dict(density=plan.density, params=plan.avoidance, free_space=plan.free_space)
    n = len(plan.swarm_params)
    for _ in range(30):
        fast = plan_step(pos, vel, plan.swarm_params, plan.area, fast=True, **kw)
        ref = plan_step(pos, vel, plan.swarm_params, plan.area, fast=False, **kw)
        _assert_steps_equal(fast, ref, n)
        vel = [np.asarray(v) for v in fast.velocities_enu_m_s]
        pos = [p + plan.avoidance.dt_s * v for p, v in zip(pos, vel)]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), reference=st.sampled_from(["preferred", "current"]))
def test_the_l_field_with_random_vehicles_equals_the_reference_path(seed, reference):
    """The L field's F and swarms, vehicles packed at random (some against the zones)."""
    plan = l_field_plan()
    rng = np.random.default_rng(seed)
    region = plan.free_space.inflated(1.05)
    lo, hi = plan.free_space.outer_enu_m.min(axis=0), plan.free_space.outer_enu_m.max(axis=0)
    pts: list[np.ndarray] = []
    counts = [len(p) for p in plan.starts_enu_m]
    while len(pts) < sum(counts):
        p = rng.uniform(lo, hi)
        if region.covers(shapely.Point(p)) and all(np.hypot(*(p - q)) > 2.1 for q in pts):
            pts.append(p)
    bounds = np.cumsum([0] + counts)
    pos = [np.array(pts[bounds[s] : bounds[s + 1]]) for s in range(len(counts))]
    vel = [rng.uniform(-3, 3, size=(c, 2)) for c in counts]
    params = AvoidanceParams(
        mode=plan.avoidance.mode, reference=reference, tau_s=plan.avoidance.tau_s, dt_s=plan.avoidance.dt_s
    )
    kw = dict(density=plan.density, params=params, free_space=plan.free_space)
    fast = plan_step(pos, vel, plan.swarm_params, plan.area, fast=True, **kw)
    ref = plan_step(pos, vel, plan.swarm_params, plan.area, fast=False, **kw)
    _assert_steps_equal(fast, ref, len(counts))
