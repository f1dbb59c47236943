"""plan_step on a non-convex free space: unchanged without one, fast = reference = literal loop,
free paths in the preferred velocities, and the L-shaped field with two zones flown offline."""

from __future__ import annotations

import time

import numpy as np
import pytest
import shapely

from planner.algorithm import AvoidanceParams, SwarmParams, plan_step
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.freespace import FreeSpace
from planner.metrics import zone_clearance_m, zone_violations
from planner.reference import plan_step_reference
from planner.sim import simulate

L_SHAPE = [(0, 0), (40, 0), (40, 15), (15, 15), (15, 40), (0, 40)]
FIELD = FreeSpace.from_vertices(L_SHAPE, holes=[[(22, 4), (30, 4), (30, 10), (22, 10)]], circles=[((7.0, 28.0), 3.0)])
SWARMS = [SwarmParams(f"s{k}", 0.5, 2.0, 1.0 + 0.2 * k) for k in range(3)]


def starts_3x4() -> list[np.ndarray]:
    return [np.array([(2.0 + 1.5 * i, 2.0 + 1.5 * k) for i in range(4)]) for k in range(3)]


def fields(step):
    return [
        step.velocities_enu_m_s,
        step.lp_velocities_enu_m_s,
        step.preferred_enu_m_s,
        step.centroids_enu_m,
        step.infeasible,
        step.safety_limited,
        step.held,
    ]


def test_no_free_space_is_exactly_todays_step():
    area = ConvexArea.from_vertices([(0, 0), (20, 0), (20, 12), (0, 12)])
    rng = np.random.default_rng(2)
    pos = [rng.uniform([1, 1], [19, 11], size=(4, 2)) for _ in range(2)]
    vel = [rng.uniform(-1, 1, size=(4, 2)) for _ in range(2)]
    swarms = SWARMS[:2]
    for fast in (True, False):
        a = plan_step(pos, vel, swarms, area, density=UniformDensity(), params=AvoidanceParams(), fast=fast)
        b = plan_step(
            pos, vel, swarms, area, density=UniformDensity(), params=AvoidanceParams(), fast=fast, free_space=None
        )
        for x, y in zip(fields(a), fields(b)):
            for u, w in zip(x, y):
                np.testing.assert_array_equal(u, w)
        assert a.waypoints_enu_m == () and a.zone_limited == ()


def random_free_scene(rng: np.random.Generator, counts=(3, 2)):
    """Positions with every disc (0.5 m) in F, at least 1.1 m apart, and random velocities."""
    region = FIELD.inflated(0.55)
    pts: list[np.ndarray] = []
    while len(pts) < sum(counts):
        p = rng.uniform(0, 40, size=2)
        if region.covers(shapely.Point(p)) and all(np.hypot(*(p - q)) > 1.1 for q in pts):
            pts.append(p)
    bounds = np.cumsum((0,) + tuple(counts))
    pos = [np.array(pts[bounds[s] : bounds[s + 1]]) for s in range(len(counts))]
    vel = [rng.uniform(-1, 1, size=(c, 2)) for c in counts]
    return pos, vel


@pytest.mark.parametrize(
    "mode, reference, seed",
    [("safe", "preferred", 0), ("paper", "preferred", 1), ("safe", "current", 2), ("paper", "current", 3)],
)
def test_fast_reference_and_literal_loop_agree_on_free_space(mode, reference, seed):
    pos, vel = random_free_scene(np.random.default_rng(seed))
    if seed == 0:  # one vehicle with its target behind the zone, one behind the L's corner
        pos[0][0], pos[0][1] = (33.0, 2.0), (5.0, 33.0)
    params = AvoidanceParams(mode=mode, reference=reference, tau_s=0.5)
    swarms = SWARMS[:2]
    kw = dict(density=UniformDensity(), params=params, free_space=FIELD)
    fast = plan_step(pos, vel, swarms, FIELD.hull_area, fast=True, **kw)
    ref = plan_step(pos, vel, swarms, FIELD.hull_area, fast=False, **kw)
    loop = plan_step_reference(pos, vel, swarms, FIELD.hull_area, **kw)
    for other in (ref, loop):
        for s in range(2):
            np.testing.assert_allclose(fast.velocities_enu_m_s[s], other.velocities_enu_m_s[s], atol=1e-9)
            np.testing.assert_allclose(fast.preferred_enu_m_s[s], other.preferred_enu_m_s[s], atol=1e-12)
            np.testing.assert_allclose(fast.waypoints_enu_m[s], other.waypoints_enu_m[s], atol=1e-12)


def test_plan_for_one_swarm_commands_what_planning_all_commands():
    pos = starts_3x4()
    vel = [np.zeros_like(p) for p in pos]
    params = AvoidanceParams(estimated_gain=1.0)
    kw = dict(density=UniformDensity(), params=params, free_space=FIELD)
    every = plan_step(pos, vel, SWARMS, FIELD.hull_area, **kw)
    for s in range(3):
        one = plan_step(pos, vel, SWARMS, FIELD.hull_area, plan_for=[s], **kw)
        assert one.planned == tuple(k == s for k in range(3))
        np.testing.assert_allclose(one.velocities_enu_m_s[s], every.velocities_enu_m_s[s], atol=1e-9)


def test_preferred_velocity_goes_around_a_zone_not_through_it():
    # One vehicle south-east of the zone, its target behind it.
    pos = [np.array([(35.0, 2.0)]), np.array([(5.0, 35.0)])]
    vel = [np.zeros((1, 2)), np.zeros((1, 2))]
    step = plan_step(
        pos, vel, SWARMS[:2], FIELD.hull_area, density=UniformDensity(), params=AvoidanceParams(), free_space=FIELD
    )
    w = step.waypoints_enu_m[0][0]
    assert not np.allclose(w, step.centroids_enu_m[0][0])
    u = step.preferred_enu_m_s[0][0]
    assert np.hypot(*u) == pytest.approx(2.0)  # capped at max speed
    np.testing.assert_allclose(u / np.hypot(*u), (w - pos[0][0]) / np.hypot(*(w - pos[0][0])), atol=1e-12)


def test_three_swarms_on_an_l_with_two_zones_converge_without_collision_or_zone_violation():
    params = AvoidanceParams()
    t0 = time.perf_counter()
    res = simulate(
        starts_3x4(),
        SWARMS,
        FIELD.hull_area,
        density=UniformDensity(),
        params=params,
        max_steps=1000,
        free_space=FIELD,
    )
    elapsed = time.perf_counter() - t0
    summary = res.summary()
    assert res.converged
    assert summary["collisions"] == 0
    assert summary["zone_violations"] == 0
    assert zone_violations(res.positions_enu_m, res.radii_m(), FIELD) == 0
    assert zone_clearance_m(res.positions_enu_m, res.radii_m(), FIELD).min() >= 0.0
    # Every vehicle ends near its reachable target, and the cost fell.
    assert res.cost_history[-1].sum() < res.cost_history[0].sum()
    assert elapsed < 60.0


def test_start_inside_a_zone_is_refused():
    from planner.errors import FreeSpaceError

    starts = starts_3x4()
    starts[0][0] = (25.0, 6.0)
    with pytest.raises(FreeSpaceError, match="start 0 .*hole 0"):
        simulate(
            starts,
            SWARMS,
            FIELD.hull_area,
            density=UniformDensity(),
            params=AvoidanceParams(),
            max_steps=1,
            free_space=FIELD,
        )


def test_zone_violations_are_continuous_between_samples():
    # Both samples clear of the zone, the straight step between them through it.
    traj = np.array([[(21.0, 7.0)], [(31.0, 7.0)]])
    assert zone_violations(traj[:1], [0.5], FIELD) == 0
    assert zone_violations(traj, [0.5], FIELD) == 1
    # Grazing: the disc touches the zone's edge within the tolerance, then leaves F's outer ring.
    graze = np.array([[(21.5, 2.0)], [(21.5, 7.0)], [(14.8, 20.0)]])
    clearance = zone_clearance_m(graze, [0.5], FIELD)
    assert clearance[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert zone_violations(graze, [0.5], FIELD) == 1


def test_paper_example_2_in_the_pentagon_with_a_central_no_fly_disc():
    # The paper's pentagon and Example 2's starts (radius 0.2 m, 1 m/s, gain 1), a disc of 1 m
    # radius at the pentagon's centroid as no-fly zone.
    pentagon = ConvexArea.from_vertices([(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)])
    free = FreeSpace.from_vertices(
        pentagon.vertices_enu_m, circles=[(pentagon.centroid_enu_m, 1.0)], chord_error_m=0.01
    )
    starts = [
        np.array([(2, 1), (2, 1.5), (2.5, 1), (2.5, 1.5)], dtype=float),
        np.array([(5, 6), (5, 6.5), (5.5, 6), (5.5, 6.5)], dtype=float),
    ]
    swarms = [SwarmParams(f"S{k + 1}", 0.2, 1.0, 1.0) for k in range(2)]
    res = simulate(
        starts,
        swarms,
        pentagon,
        density=UniformDensity(),
        params=AvoidanceParams(),
        max_steps=1500,
        free_space=free,
    )
    summary = res.summary()
    assert res.converged
    assert summary["collisions"] == 0 and summary["zone_violations"] == 0
    # Nobody is left where the disc is: every final disc clear of it.
    final = res.positions_enu_m[-1]
    assert (np.hypot(*(final - pentagon.centroid_enu_m).T) >= 1.0 + 0.2).all()


def test_monte_carlo_starts_and_runs_in_the_free_space():
    from planner.montecarlo import CampaignSetup, run_campaign, sample_starts

    regions = (
        np.array([(16.0, 0.0), (40.0, 0.0), (40.0, 15.0), (16.0, 15.0)]),  # over the polygon zone
        np.array([(0.0, 20.0), (15.0, 20.0), (15.0, 40.0), (0.0, 40.0)]),  # over the circle zone
        np.array([(0.0, 0.0), (15.0, 0.0), (15.0, 15.0), (0.0, 15.0)]),
    )
    rng = np.random.default_rng(4)
    starts = sample_starts(rng, regions, SWARMS, (4, 4, 4), FIELD.hull_area, free_space=FIELD)
    FIELD.check_starts(np.concatenate(starts), 0.5)
    setup = CampaignSetup(
        swarms=tuple(SWARMS),
        vehicle_counts=(4, 4, 4),
        start_regions_enu_m=regions,
        area=FIELD.hull_area,
        density=UniformDensity(),
        params=AvoidanceParams(),
        max_steps=1000,
        baseline=False,
        free_space=FIELD,
    )
    result = run_campaign(setup, runs=2, seed=11)
    assert result.summary["runs_with_collision"] == 0
    assert result.summary["runs_with_zone_violation"] == 0
    assert result.summary["converged_runs"] == 2


def test_rooms_joined_by_a_passage_too_narrow_for_the_discs_settle_on_their_own_side():
    # F is one piece, F eroded by the discs is two: the mass beyond the 0.8 m passage is out of
    # reach, and the vehicles whose cells reach into it settle at the passage's mouth.
    outer = [
        (0, 0),
        (10, 0),
        (10, 4.6),
        (12, 4.6),
        (12, 0),
        (22, 0),
        (22, 10),
        (12, 10),
        (12, 5.4),
        (10, 5.4),
        (10, 10),
        (0, 10),
    ]
    free = FreeSpace.from_vertices(outer, circles=[((5.0, 5.0), 1.5)])
    assert free.inflated(0.5).geom_type == "MultiPolygon"
    swarms = [SwarmParams(f"s{k}", 0.5, 2.0, 1.0) for k in range(2)]
    starts = [np.array([(1.0 + 1.2 * i, 1.0) for i in range(4)]), np.array([(1.0 + 1.2 * i, 9.0) for i in range(3)])]
    res = simulate(
        starts,
        swarms,
        free.hull_area,
        density=UniformDensity(),
        params=AvoidanceParams(),
        max_steps=1000,
        free_space=free,
    )
    summary = res.summary()
    assert res.converged
    assert summary["collisions"] == 0 and summary["zone_violations"] == 0
    assert (res.positions_enu_m[-1][:, 0] < 10.0).all()


def test_a_vehicle_behind_the_corner_of_the_l_flies_around_it_to_its_mass():
    # All the mass in the east arm, the vehicle at the top of the north arm: its centroid is out
    # of sight behind the re-entrant corner (15, 15), so it must round the corner.
    from planner.density import GaussianMixtureDensity

    free = FreeSpace.from_vertices(L_SHAPE)
    density = GaussianMixtureDensity([100.0], [[34.0, 7.0]], [[[4.0, 0.0], [0.0, 4.0]]])
    swarm = [SwarmParams("solo", 0.5, 2.0, 1.0)]
    res = simulate(
        [np.array([(5.0, 35.0)])],
        swarm,
        free.hull_area,
        density=density,
        params=AvoidanceParams(),
        max_steps=1000,
        free_space=free,
    )
    assert res.converged
    assert res.summary()["zone_violations"] == 0
    path = res.positions_enu_m[:, 0]
    # It passed the corner on F's side (south-west of it), never cutting the notch.
    assert free.contains(path).all()
    assert np.min(np.hypot(path[:, 0] - 15.0, path[:, 1] - 15.0)) < 1.0
    np.testing.assert_allclose(path[-1], res.final_tessellations[0].centroids_enu_m[0], atol=0.05)


def _grid_lloyd_cost(free: FreeSpace, starts: np.ndarray, *, clearance_m: float, h: float = 0.1, iterations: int = 100):
    """An independent reference: Lloyd's iteration on the grid points of F (cells by nearest
    generator, centres by point means); a centre not on a point of the cell clear of the zones
    by `clearance_m` is replaced by the nearest such point. Returns the converged cost."""
    lo_e, lo_n, hi_e, hi_n = free.bounds
    ee, nn = np.meshgrid(np.arange(lo_e + h / 2, hi_e, h), np.arange(lo_n + h / 2, hi_n, h))
    pts = np.column_stack([ee.ravel(), nn.ravel()])
    pts = pts[shapely.contains_xy(free.polygon, pts[:, 0], pts[:, 1])]
    clear = shapely.contains_xy(free.inflated(clearance_m), pts[:, 0], pts[:, 1])
    x = starts.copy()
    for _ in range(iterations):
        owner = np.argmin(((pts[:, None, :] - x[None, :, :]) ** 2).sum(axis=2), axis=1)
        for i in range(len(x)):
            cm = pts[owner == i].mean(axis=0)
            cand = pts[(owner == i) & clear]
            nearest = cand[np.argmin(((cand - cm) ** 2).sum(axis=1))]
            x[i] = cm if np.hypot(*(nearest - cm)) < h else nearest
    owner = np.argmin(((pts[:, None, :] - x[None, :, :]) ** 2).sum(axis=2), axis=1)
    return float(((pts - x[owner]) ** 2).sum() * h * h)


def test_final_cost_on_the_l_matches_an_independent_grid_lloyd():
    """Measured on 4 random starts of 5 vehicles (this one: -3.0e-5): our final cost within 3.1e-5 of the 10 cm grid
    Lloyd's, relative (both settle in the same configuration); asserted to 1 %."""
    rng = np.random.default_rng(0)
    region = FIELD.inflated(0.55)
    starts = []
    while len(starts) < 5:
        p = rng.uniform(0, 40, size=2)
        if region.covers(shapely.Point(p)) and all(np.hypot(*(p - q)) > 1.2 for q in starts):
            starts.append(p)
    starts = np.array(starts)
    res = simulate(
        [starts],
        SWARMS[:1],
        FIELD.hull_area,
        density=UniformDensity(),
        params=AvoidanceParams(),
        max_steps=2000,
        free_space=FIELD,
    )
    assert res.converged
    reference = _grid_lloyd_cost(FIELD, starts, clearance_m=0.55)
    assert res.cost_history[-1, 0] == pytest.approx(reference, rel=0.01)


L_MC_RUNS = 30


@pytest.mark.slow
def test_monte_carlo_on_the_l_with_two_zones_has_no_collision_and_no_zone_violation():
    """`pytest -m slow -k monte_carlo_on_the_l`: 30 runs of 3 swarms of 4 vehicles (0.5 m,
    2 m/s, gains 1.0 / 1.2 / 1.4), starts anywhere in F (seed 5), paper reference, 1000 steps.
    Measured (2026-12-18, 175 s for the 30 runs): 0 runs with a collision, 0 with a zone
    violation, smallest clearance 2.7 mm (the paper's spacing rule lets starts touch); 24 of 30
    settle (mean settle step 326). The 6 others are a livelock: three vehicles of different
    swarms whose centroids lie together at a zone's edge wedge against it and push each other
    (the phantom push of ORCA on preferred velocities, `planner.deadlock`) faster than the hold
    thresholds; in four such runs of another campaign, `reference="current"` settled them."""
    from planner.montecarlo import CampaignSetup, run_campaign

    whole = np.array([(0.0, 0.0), (40.0, 0.0), (40.0, 40.0), (0.0, 40.0)])
    setup = CampaignSetup(
        swarms=tuple(SWARMS),
        vehicle_counts=(4, 4, 4),
        start_regions_enu_m=(whole, whole, whole),
        area=FIELD.hull_area,
        density=UniformDensity(),
        params=AvoidanceParams(),
        max_steps=1000,
        baseline=False,
        free_space=FIELD,
    )
    summary = run_campaign(setup, runs=L_MC_RUNS, seed=5).summary
    assert summary["runs_with_collision"] == 0
    assert summary["runs_with_zone_violation"] == 0
    assert summary["converged_runs"] >= 0.7 * L_MC_RUNS
