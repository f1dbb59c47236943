"""The per-step fast path (`planner.fast_step.StepPlanner`) against `plan_step`, to 1e-9."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import step_dispatch
from planner.algorithm import AvoidanceParams, NonCooperative, SwarmParams, clearance_floor_m, plan_step
from planner.area import ConvexArea
from planner.density import GaussianMixtureDensity, UniformDensity
from planner.errors import PlannerInputError
from planner.fast_step import StepPlanner
from planner.montecarlo import run_generator, sample_starts
from planner.sim import simulate
from planner.voronoi import coverage_cost, tessellate

PENTAGON = ConvexArea.from_vertices([(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)])
SQUARE = ConvexArea.from_vertices([(0, 0), (20, 0), (20, 20), (0, 20)])
STRIP = ConvexArea.from_vertices([(0, 0), (8, 0), (8, 2), (0, 2)])
S1_START = np.array([(2, 1), (2, 1.5), (2.5, 1), (2.5, 1.5)], dtype=float)
S2_START = np.array([(5, 6), (5, 6.5), (5.5, 6), (5.5, 6.5)], dtype=float)
DENSITY = UniformDensity()

PARAM_CASES = {
    "paper-preferred": AvoidanceParams(mode="paper"),
    "paper-current": AvoidanceParams(mode="paper", reference="current"),
    "paper-full-foreign": AvoidanceParams(mode="paper", foreign_responsibility=1.0),
    "paper-tau-3dt": AvoidanceParams(mode="paper", tau_s=0.3),
    "safe": AvoidanceParams(),
    "safe-current": AvoidanceParams(reference="current"),
    "safe-no-pass": AvoidanceParams(safety_pass=False),
    "safe-floor": AvoidanceParams(min_clearance_m=0.05, foreign_responsibility=0.8),
    "no-avoidance": AvoidanceParams(enabled=False),
    "no-boundary": AvoidanceParams(boundary=False),
    "safe-edge-horizon": AvoidanceParams(boundary_horizon_s=2.8),
    "paper-edge-horizon": AvoidanceParams(mode="paper", boundary_horizon_s=2.8),
}


@pytest.fixture(autouse=True)
def _plan_steps_own_paths() -> Iterator[None]:
    """`plan_step(fast=True)` runs this very kernel for most scenes (`planner.step_dispatch`);
    here the kernel is held to `plan_step`'s own paths, so every test runs inside `uncompiled`."""
    with step_dispatch.uncompiled():
        yield


def _swarms(n: int = 2, **overrides) -> list[SwarmParams]:
    base = dict(radius_m=0.2, max_speed_m_s=1.0, gain=1.0)
    base.update(overrides)
    return [SwarmParams(name=f"S{k + 1}", **base) for k in range(n)]


def _dense_square_scene(seed: int, counts: list[int], *, spacing_m: float, centre_m: float = 10.0):
    """Swarms interleaved on a jittered grid around (centre, centre), random current velocities."""
    rng = np.random.default_rng(seed)
    total = sum(counts)
    side = int(np.ceil(np.sqrt(total)))
    cells = rng.permutation(side * side)[:total]
    pts = centre_m + spacing_m * (np.stack([cells % side, cells // side], axis=1) - (side - 1) / 2)
    pts = pts + rng.uniform(-0.02, 0.02, pts.shape)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    pos = [pts[bounds[s] : bounds[s + 1]] for s in range(len(counts))]
    vel = [rng.uniform(-1.0, 1.0, (c, 2)) for c in counts]
    return pos, vel


def _fast(pos, vel, swarms, area, params, plan_for=None):
    planner = StepPlanner(
        swarms, area, density=DENSITY, params=params, vehicle_counts=[len(p) for p in pos], plan_for=plan_for
    )
    return planner, planner.step_per_swarm(pos, vel)


def _assert_centroids_match(actual, expected, scale_m: float) -> None:
    """Centroids equal up to rounding, which grows with the scene's coordinates: 1e-12 relative
    plus 1e-11 of `scale_m` (the largest coordinate of the generators and the area, at least 1 m)
    absolute. A swarm spread over 320 m rounds to 1.3e-11 m and is allowed 3.2e-9 m; the scale is
    held below 1e4 m, so the tolerance stays under 1.1e-7 m and an error of 1e-6 m always fails."""
    assert scale_m < 1e4, f"scene too large for a 1e-6 m centroid check: {scale_m} m"
    np.testing.assert_allclose(actual, expected, rtol=1e-12, atol=1e-11 * max(1.0, scale_m))


def _scale_m(pos, area: ConvexArea) -> float:
    """The largest coordinate of the generators `pos` (per swarm) and of the area's vertices, m."""
    return float(max(np.abs(np.concatenate(pos)).max(), np.abs(area.vertices_enu_m).max()))


def _assert_matches(planner: StepPlanner, fast, step, pos, *, atol: float = 1e-9) -> None:
    """Every field the step computed equals `plan_step`'s: velocities to `atol`, flags exactly."""
    assert planner.planned == step.planned
    assert fast.safety_fallback == step.safety_fallback
    for s, sl in enumerate(planner.split(np.arange(planner.n_vehicles))):
        rows = slice(int(planner.swarm_start[s]), int(planner.swarm_start[s + 1]))
        _assert_centroids_match(fast.centroids_enu_m[rows], step.centroids_enu_m[s], _scale_m(pos, planner.area))
        np.testing.assert_allclose(fast.masses[rows], step.tessellations[s].masses, atol=1e-11, rtol=1e-11)
        np.testing.assert_allclose(fast.preferred_enu_m_s[rows], step.preferred_enu_m_s[s], atol=1e-11, rtol=0)
        np.testing.assert_allclose(
            fast.costs[s], coverage_cost(pos[s], step.tessellations[s], DENSITY), rtol=1e-11, atol=1e-12
        )
        assert planner.computed[s] == (step.velocities_enu_m_s[s] is not None), s
        if sl is None:
            continue
        for name in ("velocities_enu_m_s", "lp_velocities_enu_m_s", "max_violation_m_s"):
            np.testing.assert_allclose(
                getattr(fast, name)[rows], getattr(step, name)[s], atol=atol, rtol=0, err_msg=f"{name}[{s}]"
            )
        for name in ("infeasible", "safety_limited", "safety_stopped", "sidestepped", "held"):
            np.testing.assert_array_equal(getattr(fast, name)[rows], getattr(step, name)[s], err_msg=f"{name}[{s}]")


@pytest.mark.parametrize("reference_path", [True, False], ids=["fast", "reference"])
@pytest.mark.parametrize("case", sorted(PARAM_CASES))
def test_paper_scene_2x4_equals_plan_step(case: str, reference_path: bool) -> None:
    swarms = _swarms()
    pos, vel = [S1_START, S2_START], [np.zeros((4, 2)), np.full((4, 2), 0.3)]
    params = PARAM_CASES[case]
    planner, fast = _fast(pos, vel, swarms, PENTAGON, params)
    assert fast.compiled
    step = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params, fast=not reference_path)
    _assert_matches(planner, fast, step, pos)


@pytest.mark.parametrize("seed", range(40))
def test_random_scenes_and_settings_equal_plan_step(seed: int) -> None:
    rng = np.random.default_rng(seed)
    counts = [int(c) for c in rng.integers(1, 14, size=int(rng.integers(1, 5)))]
    pos, vel = _dense_square_scene(
        seed, counts, spacing_m=float(rng.uniform(0.42, 1.5)), centre_m=float(rng.uniform(4.0, 16.0))
    )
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
        min_clearance_m=None if rng.random() < 0.7 else 0.03,
        boundary_horizon_s=None if rng.random() < 0.7 else float(rng.uniform(0.05, 3.0)),
    )
    plan_for = None if rng.random() < 0.6 else [int(rng.integers(len(counts)))]
    planner, fast = _fast(pos, vel, swarms, SQUARE, params, plan_for)
    assert fast.compiled
    for reference_path in (False, True):
        step = plan_step(
            pos, vel, swarms, SQUARE, density=DENSITY, params=params, plan_for=plan_for, fast=not reference_path
        )
        _assert_matches(planner, fast, step, pos)


@pytest.mark.parametrize("seed", range(8))
def test_large_swarms_on_the_cell_grid_equal_plan_step(seed: int) -> None:
    # Swarms of more than 32 generators find their cells' neighbours on a grid: random
    # spreads, some generators outside the area (empty cells), a line of generators.
    rng = np.random.default_rng(100 + seed)
    counts = [int(c) for c in rng.integers(33, 150, size=int(rng.integers(1, 4)))]
    pos = [rng.uniform(-2.0, 22.0, (c, 2)) * rng.uniform(0.3, 1.0) + rng.uniform(0.0, 5.0) for c in counts]
    if seed % 3 == 0:
        pos[0][:, 1] = 10.0 + 1e-3 * np.arange(counts[0])  # nearly collinear
    vel = [rng.uniform(-1.0, 1.0, (c, 2)) for c in counts]
    swarms = _swarms(len(counts), radius_m=0.05)
    params = AvoidanceParams(reference=str(rng.choice(["preferred", "current"])))
    planner, fast = _fast(pos, vel, swarms, SQUARE, params)
    assert fast.compiled
    step = plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=params)
    _assert_matches(planner, fast, step, pos)


def test_dense_10x100_scene_equals_plan_step_with_infeasible_lps_and_the_pass_acting() -> None:
    # The bench's dense scene in spirit: tau 1 s, ~10 neighbours within reach, swarms interleaved.
    pos, vel = _dense_square_scene(3, [100] * 10, spacing_m=0.55, centre_m=10.0)
    area = ConvexArea.from_vertices([(-10, -10), (30, -10), (30, 30), (-10, 30)])
    swarms = _swarms(10)
    for params in (
        AvoidanceParams(tau_s=1.0),
        AvoidanceParams(tau_s=1.0, reference="current"),
        AvoidanceParams(tau_s=1.0, mode="paper"),
    ):
        planner, fast = _fast(pos, vel, swarms, area, params)
        step = plan_step(pos, vel, swarms, area, density=DENSITY, params=params)
        _assert_matches(planner, fast, step, pos)
        assert fast.infeasible.any()
        if params.mode == "safe" and params.reference == "current":
            assert fast.safety_limited.any()


def _hexagon_scene(seed: int):
    """planner.deadlock's crowded scene: 3 swarms of 8 (radius 0.45 m) in a 60 m^2 hexagon."""
    side_m = np.sqrt(2.0 * 60.0 / (3.0 * np.sqrt(3.0)))
    angles = np.linspace(0.0, 2.0 * np.pi, 7)[:-1]
    area = ConvexArea.from_vertices(np.column_stack([side_m * np.cos(angles), side_m * np.sin(angles)]))
    swarms = [SwarmParams(f"S{k}", 0.45, 1.0, 1.0) for k in range(3)]
    region = np.asarray(area.vertices_enu_m)
    starts = sample_starts(
        run_generator(seed, 0),
        [region] * 3,
        swarms,
        [8] * 3,
        area,
        min_gap_m=clearance_floor_m(swarms, AvoidanceParams()),
    )
    return area, swarms, starts


@pytest.mark.parametrize("scene", ["strip-swap", "hexagon-crowd"])
def test_deadlock_sidesteps_and_holds_as_plan_step_along_a_flight(scene: str) -> None:
    # A head-on swap (sidesteps) and a crowd (holds): every step of a flight
    # equals plan_step's, the flight fed by plan_step's velocities.
    if scene == "strip-swap":
        area, swarms = STRIP, [SwarmParams("A", 0.2, 1.0, 1.0), SwarmParams("B", 0.2, 1.0, 1.0)]
        starts, steps, wanted = (
            [np.array([(0.5, 1.0), (3.7, 1.0)]), np.array([(4.3, 1.0), (7.5, 1.0)])],
            40,
            {"sidestepped"},
        )
    else:
        (area, swarms, starts), steps, wanted = _hexagon_scene(3), 90, {"held"}
    params = AvoidanceParams()
    planner = StepPlanner(swarms, area, density=DENSITY, params=params, vehicle_counts=[len(p) for p in starts])
    p, v = [x.copy() for x in starts], [np.zeros_like(x) for x in starts]
    seen = set()
    for _ in range(steps):
        fast = planner.step_per_swarm(p, v)
        step = plan_step(p, v, swarms, area, density=DENSITY, params=params)
        _assert_matches(planner, fast, step, p)
        seen |= {name for name in ("sidestepped", "held", "safety_limited") if getattr(fast, name).any()}
        v = [np.asarray(x) for x in step.velocities_enu_m_s]
        p = [a + b * params.dt_s for a, b in zip(p, v)]
    assert wanted <= seen


def test_coincident_generators_go_through_plan_step() -> None:
    swarms = _swarms()
    pos = [S1_START.copy(), S2_START.copy()]
    pos[0][1] = pos[0][0]
    vel = [np.zeros((4, 2)), np.zeros((4, 2))]
    planner, fast = _fast(pos, vel, swarms, PENTAGON, AvoidanceParams())
    assert not fast.compiled
    step = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=AvoidanceParams())
    _assert_matches(planner, fast, step, pos)


def test_vehicles_outside_the_area_equal_plan_step() -> None:
    # Empty cells (a generator that owns nothing) and the boundary's return construction.
    swarms = _swarms(2)
    pos = [np.array([[-0.5, 2.0], [2.0, 1.0], [3.0, 3.0]]), np.array([[9.5, 9.0], [5.0, 6.0]])]
    vel = [np.zeros((3, 2)), np.zeros((2, 2))]
    for params in (AvoidanceParams(), AvoidanceParams(mode="paper")):
        planner, fast = _fast(pos, vel, swarms, PENTAGON, params)
        step = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params)
        _assert_matches(planner, fast, step, pos)


def test_the_buffers_are_reused_and_inputs_are_checked() -> None:
    swarms = _swarms()
    planner = StepPlanner(swarms, PENTAGON, density=DENSITY, params=AvoidanceParams(), vehicle_counts=[4, 4])
    pos = np.concatenate([S1_START, S2_START])
    first = planner.step(pos, np.zeros((8, 2)))
    assert planner.step(pos, np.zeros((8, 2))) is first
    with pytest.raises(PlannerInputError, match=r"\(8, 2\)"):
        planner.step(pos[:7], np.zeros((7, 2)))
    bad = pos.copy()
    bad[3, 0] = np.nan
    with pytest.raises(PlannerInputError, match="finite"):
        planner.step(bad, np.zeros((8, 2)))
    gaussian = GaussianMixtureDensity(
        weights=np.array([1.0]), means_enu_m=np.array([[4.0, 4.0]]), covariances_enu_m2=np.array([np.eye(2)])
    )
    assert not StepPlanner.supports(gaussian)
    with pytest.raises(PlannerInputError, match="UniformDensity"):
        StepPlanner(swarms, PENTAGON, density=gaussian, params=AvoidanceParams(), vehicle_counts=[4, 4])


@pytest.mark.parametrize(
    "params",
    [AvoidanceParams(), AvoidanceParams(mode="paper", reference="current"), AvoidanceParams(enabled=False)],
    ids=["safe", "paper-current", "lloyd"],
)
def test_every_step_of_a_compiled_simulation_is_plan_steps(params: AvoidanceParams) -> None:
    # Along the whole run, to convergence: each step of the compiled loop equals plan_step from
    # the same instant. (Two whole trajectories need not agree: the LP's least-violating fallback
    # and the deadlock thresholds are discontinuous, so states 1e-15 apart can take steps 1e-3
    # apart; measured on this scene at step 56 of "safe", with plan_step's two paths alike.)
    swarms = _swarms()
    run = simulate([S1_START, S2_START], swarms, PENTAGON, density=DENSITY, params=params, max_steps=400)
    assert run.steps > 50
    for k in range(run.steps):
        pos, vel = run.positions_enu_m[k], run.velocities_enu_m_s[k]
        step = plan_step([pos[:4], pos[4:]], [vel[:4], vel[4:]], swarms, PENTAGON, density=DENSITY, params=params)
        np.testing.assert_allclose(
            run.velocities_enu_m_s[k + 1],
            np.concatenate(step.velocities_enu_m_s),
            atol=1e-9,
            rtol=0,
            err_msg=f"step {k}",
        )
        for name in ("infeasible", "safety_limited", "safety_stopped"):
            np.testing.assert_array_equal(getattr(run, name)[k], np.concatenate(getattr(step, name)))
        costs = [coverage_cost(p, t, DENSITY) for p, t in zip((pos[:4], pos[4:]), step.tessellations)]
        np.testing.assert_allclose(run.cost_history[k], costs, rtol=1e-11, atol=1e-12)


def test_simulate_compiled_and_plan_step_fly_the_same_lloyd_trajectory() -> None:
    # Without avoidance the step is smooth in the positions: whole trajectories agree.
    swarms = _swarms()
    params = AvoidanceParams(enabled=False)
    a = simulate([S1_START, S2_START], swarms, PENTAGON, density=DENSITY, params=params, max_steps=3000)
    b = simulate([S1_START, S2_START], swarms, PENTAGON, density=DENSITY, params=params, max_steps=3000, compiled=False)
    assert a.converged and b.converged and a.steps == b.steps and a.settle_step == b.settle_step
    np.testing.assert_allclose(a.positions_enu_m, b.positions_enu_m, atol=1e-9, rtol=0)
    np.testing.assert_allclose(a.cost_history, b.cost_history, rtol=1e-9, atol=1e-12)
    assert a.summary().keys() == b.summary().keys()


def test_tessellations_from_the_kernel_equal_tessellate() -> None:
    rng = np.random.default_rng(5)
    pos = [rng.uniform(0.0, 20.0, (40, 2)), rng.uniform(0.0, 20.0, (7, 2)), np.array([[25.0, 3.0], [4.0, 4.0]])]
    vel = [np.zeros_like(p) for p in pos]
    swarms = _swarms(3, radius_m=0.05)
    planner, fast = _fast(pos, vel, swarms, SQUARE, AvoidanceParams())
    flat = np.concatenate(pos)
    for p, ours in zip(pos, planner.tessellations(flat)):
        theirs = tessellate(p, SQUARE, DENSITY)
        np.testing.assert_allclose(ours.masses, theirs.masses, rtol=1e-11, atol=1e-12)
        _assert_centroids_match(ours.centroids_enu_m, theirs.centroids_enu_m, _scale_m([p], SQUARE))
        np.testing.assert_allclose(coverage_cost(p, ours, DENSITY), coverage_cost(p, theirs, DENSITY), rtol=1e-11)
        for a, b in zip(ours.cells, theirs.cells):
            assert (len(a) == 0) == (len(b) == 0)
            if len(a):  # the same polygon: every vertex of one on the other's vertex set (up to repeats)
                gaps = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
                assert gaps.min(axis=1).max() < 1e-9 and gaps.min(axis=0).max() < 1e-9


def test_lloyd_dead_band_zeroes_the_same_vehicles_in_every_path() -> None:
    """A vehicle closer to its centroid than the dead band (1.5 % of r = 3 mm) is given u = 0 by
    plan_step (both paths), plan_step_reference and the compiled step, in "safe" mode with the
    deadlock resolution; "paper" mode keeps Lloyd's law as written."""
    from planner.algorithm import lloyd_deadband_m
    from planner.reference import plan_step_reference

    swarms = _swarms()
    pos = [S1_START.copy(), S2_START.copy()]
    band_m = lloyd_deadband_m(AvoidanceParams(), swarms[0])
    assert band_m == pytest.approx(0.003)
    for _ in range(60):  # vehicle 0 of S1 to its own centroid, the others fixed
        pos[0][0] = tessellate(pos[0], PENTAGON, DENSITY).centroids_enu_m[0]
    pos[0][0] += (0.6 * band_m, 0.0)  # off it by less than the band (its cell follows it in part)
    off_m = np.linalg.norm(np.asarray(tessellate(pos[0], PENTAGON, DENSITY).centroids_enu_m[0]) - pos[0][0])
    assert 0.1 * band_m < off_m < 0.9 * band_m
    vel = [np.zeros((4, 2)), np.zeros((4, 2))]
    for params, zeroed in (
        (AvoidanceParams(), True),
        (AvoidanceParams(lloyd_deadband=0.0), False),
        (AvoidanceParams(mode="paper"), False),
        (AvoidanceParams(enabled=False), False),
    ):
        steps = [plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=params, fast=f) for f in (True, False)]
        steps.append(plan_step_reference(pos, vel, swarms, PENTAGON, density=DENSITY, params=params))
        planner, fast = _fast(pos, vel, swarms, PENTAGON, params)
        assert fast.compiled
        for step in steps:
            u = step.preferred_enu_m_s[0]
            assert (np.linalg.norm(u[0]) == 0.0) == zeroed, params
            assert (np.linalg.norm(u[1:], axis=1) > 0.1).all()  # the others far from their centroids
        _assert_matches(planner, fast, steps[0], pos)


@pytest.mark.parametrize(
    "params",
    [AvoidanceParams(), AvoidanceParams(reference="current", tau_s=1.0), AvoidanceParams(mode="paper", boundary=False)],
    ids=["safe", "current-tau-1", "paper-no-boundary"],
)
def test_spread_out_and_collinear_scenes_equal_plan_step(params: AvoidanceParams) -> None:
    # The step's cell grids (a third of the neighbour distance for the LPs, about one vehicle a
    # cell for the safety pass): clusters 130 m apart give more cells than vehicles (the
    # grids then find cells by bisection), a swarm on one line gives a grid one cell high.
    rng = np.random.default_rng(7)
    area = ConvexArea.from_vertices([(-5, -5), (100, -5), (100, 100), (-5, 100)])
    cluster = [rng.uniform(0.0, 3.0, (6, 2)) + offset for offset in ((0.0, 0.0), (92.0, 90.0))]
    line = np.column_stack([np.linspace(50.0, 54.0, 9), np.full(9, 20.0)])
    pos = [np.concatenate(cluster), line]
    vel = [rng.uniform(-1.0, 1.0, (12, 2)), rng.uniform(-1.0, 1.0, (9, 2))]
    swarms = _swarms(2, radius_m=0.15)
    planner, fast = _fast(pos, vel, swarms, area, params)
    assert fast.compiled
    step = plan_step(pos, vel, swarms, area, density=DENSITY, params=params)
    _assert_matches(planner, fast, step, pos)


def test_a_lone_vehicle_equals_plan_step() -> None:
    pos, vel = [np.array([[3.0, 2.0]])], [np.array([[0.4, -0.2]])]
    swarms = _swarms(1)
    planner, fast = _fast(pos, vel, swarms, PENTAGON, AvoidanceParams())
    assert fast.compiled
    step = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=AvoidanceParams())
    _assert_matches(planner, fast, step, pos)


# --- non-cooperative vehicles (planner.params.NonCooperative) ---------------------------------


def _noncooperative_scene(seed: int, *, max_count: int = 14):
    """A random dense scene (`_dense_square_scene`) with random settings, a plan_for that leaves
    some swarm unplanned (mostly), and random flags, margins (0-1.2 m) and horizon (also
    below tau_s) in the unplanned swarms; the flagged vehicles fly up to 3 m/s."""
    rng = np.random.default_rng(seed)
    counts = [int(c) for c in rng.integers(1, max_count, size=int(rng.integers(2, 5)))]
    pos, vel = _dense_square_scene(
        seed, counts, spacing_m=float(rng.uniform(0.6, 2.0)), centre_m=float(rng.uniform(6.0, 14.0))
    )
    swarms = [
        SwarmParams(
            name=f"S{k}",
            radius_m=float(rng.uniform(0.1, 0.3)),
            max_speed_m_s=float(rng.uniform(0.5, 2.0)),
            gain=float(rng.uniform(0.5, 2.0)),
            safety_margin_m=float(rng.choice([0.0, 0.01])),
        )
        for k in range(len(counts))
    ]
    params = AvoidanceParams(
        tau_s=float(rng.choice([0.1, 0.5, 1.0])),
        reference=str(rng.choice(["preferred", "current"])),
        mode=str(rng.choice(["paper", "safe", "safe"])),
        foreign_responsibility=float(rng.choice([0.5, 0.75, 1.0])),
        estimated_gain=None if rng.random() < 0.5 else 1.2,
        boundary=bool(rng.random() < 0.8),
        min_clearance_m=None if rng.random() < 0.7 else 0.03,
    )
    n_planned = len(counts) if rng.random() < 0.1 else int(rng.integers(1, len(counts)))
    plan_for = sorted(int(s) for s in rng.choice(len(counts), size=n_planned, replace=False))
    flags = tuple(np.zeros(c, dtype=bool) if s in plan_for else rng.random(c) < 0.5 for s, c in enumerate(counts))
    vel = [np.where(f[:, None], 3.0 * v, v) for f, v in zip(flags, vel)]
    noncooperative = NonCooperative(
        flags=flags,
        margin_m=tuple(rng.uniform(0.0, 1.2, c) * (rng.random(c) < 0.8) for c in counts),
        horizon_s=float(rng.choice([0.05, 1.0, 3.0, float(rng.uniform(0.1, 4.0))])),
    )
    return pos, vel, swarms, params, plan_for, noncooperative


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_noncooperative_vehicles_equal_plan_step(seed: int) -> None:
    pos, vel, swarms, params, plan_for, nc = _noncooperative_scene(seed)
    planner = StepPlanner(
        swarms, SQUARE, density=DENSITY, params=params, vehicle_counts=[len(p) for p in pos], plan_for=plan_for
    )
    fast = planner.step_per_swarm(pos, vel, noncooperative=nc)
    assert fast.compiled
    for reference_path in (False, True):
        step = plan_step(
            pos,
            vel,
            swarms,
            SQUARE,
            density=DENSITY,
            params=params,
            plan_for=plan_for,
            fast=not reference_path,
            noncooperative=nc,
        )
        _assert_matches(planner, fast, step, pos)
    flat_flags = np.concatenate(nc.flags)
    rows = np.repeat(np.asarray(planner.computed), planner.vehicle_counts) & flat_flags
    np.testing.assert_array_equal(fast.velocities_enu_m_s[rows], np.concatenate(vel)[rows])
    assert not fast.safety_limited[rows].any()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_noncooperative_vehicles_equal_the_per_vehicle_oracle(seed: int) -> None:
    from planner.reference import plan_step_reference

    pos, vel, swarms, params, plan_for, nc = _noncooperative_scene(seed, max_count=4)
    planner = StepPlanner(
        swarms, SQUARE, density=DENSITY, params=params, vehicle_counts=[len(p) for p in pos], plan_for=plan_for
    )
    fast = planner.step_per_swarm(pos, vel, noncooperative=nc)
    oracle = plan_step_reference(
        pos, vel, swarms, SQUARE, density=DENSITY, params=params, plan_for=plan_for, noncooperative=nc
    )
    for s in plan_for:
        rows = slice(int(planner.swarm_start[s]), int(planner.swarm_start[s + 1]))
        for name in ("velocities_enu_m_s", "lp_velocities_enu_m_s", "max_violation_m_s"):
            np.testing.assert_allclose(getattr(fast, name)[rows], getattr(oracle, name)[s], atol=1e-9, rtol=0)
        for name in ("infeasible", "safety_limited", "safety_stopped", "sidestepped", "held"):
            np.testing.assert_array_equal(getattr(fast, name)[rows], getattr(oracle, name)[s], err_msg=name)


def test_noncooperative_intruders_in_a_dense_10x100_scene_equal_plan_step() -> None:
    """Flagged vehicles inside the crowd and far outside it (beyond the LP grid's block around
    every vehicle: their lines are merged from the id list, not found on the grid), a 3 s
    horizon over tau 1 s, margins up to 1 m."""
    pos, vel = _dense_square_scene(3, [100] * 10, spacing_m=0.55, centre_m=10.0)
    area = ConvexArea.from_vertices([(-30, -30), (50, -30), (50, 50), (-30, 50)])
    swarms = _swarms(10)
    rng = np.random.default_rng(4)
    flags = [np.zeros(100, dtype=bool) for _ in range(10)]
    flags[9][rng.choice(100, 6, replace=False)] = True
    pos[9][:2] = [(-25.0, 10.0), (45.0, 40.0)]
    flags[9][:2] = True
    vel[9][flags[9]] *= 2.5
    nc = NonCooperative(
        flags=tuple(flags), margin_m=tuple(rng.uniform(0.0, 1.0, 100) for _ in range(10)), horizon_s=3.0
    )
    for params in (AvoidanceParams(tau_s=1.0), AvoidanceParams(tau_s=1.0, reference="current", mode="paper")):
        planner = StepPlanner(
            swarms, area, density=DENSITY, params=params, vehicle_counts=[100] * 10, plan_for=list(range(9))
        )
        fast = planner.step_per_swarm(pos, vel, noncooperative=nc)
        step = plan_step(
            pos, vel, swarms, area, density=DENSITY, params=params, plan_for=list(range(9)), noncooperative=nc
        )
        _assert_matches(planner, fast, step, pos)
        plain = plan_step(pos, vel, swarms, area, density=DENSITY, params=params, plan_for=list(range(9)))
        moved = np.abs(np.concatenate(plain.velocities_enu_m_s[:9]) - fast.velocities_enu_m_s[:900]).max()
        assert moved > 0.1  # the intruders matter


def test_noncooperative_flags_change_from_step_to_step_on_one_planner() -> None:
    """One planner along a flight, the flags and margins new every step (and none at all every
    third): each step equals plan_step's, and a step without them equals a fresh planner's."""
    swarms = _swarms(3)
    pos, vel = _dense_square_scene(8, [6, 5, 4], spacing_m=1.2)
    params = AvoidanceParams()
    planner = StepPlanner(swarms, SQUARE, density=DENSITY, params=params, vehicle_counts=[6, 5, 4], plan_for=[0])
    rng = np.random.default_rng(8)
    for k in range(12):
        nc = None
        if k % 3:
            nc = NonCooperative(
                flags=(np.zeros(6, dtype=bool), rng.random(5) < 0.5, rng.random(4) < 0.5),
                margin_m=(np.zeros(6), rng.uniform(0, 1, 5), rng.uniform(0, 1, 4)),
                horizon_s=float(rng.uniform(0.5, 3.0)),
            )
        fast = planner.step_per_swarm(pos, vel, noncooperative=nc)
        step = plan_step(pos, vel, swarms, SQUARE, density=DENSITY, params=params, plan_for=[0], noncooperative=nc)
        _assert_matches(planner, fast, step, pos)
        if nc is None:
            _, fresh = _fast(pos, vel, swarms, SQUARE, params, plan_for=[0])
            np.testing.assert_array_equal(fast.velocities_enu_m_s, fresh.velocities_enu_m_s)
        v_own = np.asarray(step.velocities_enu_m_s[0])
        pos = [pos[0] + v_own * params.dt_s, *(p + v * params.dt_s for p, v in zip(pos[1:], vel[1:]))]


def test_noncooperative_input_is_checked_and_coincident_generators_take_plan_step() -> None:
    swarms = _swarms()
    planner = StepPlanner(
        swarms, PENTAGON, density=DENSITY, params=AvoidanceParams(), vehicle_counts=[4, 4], plan_for=[0]
    )
    pos = [S1_START.copy(), S2_START.copy()]
    vel = [np.zeros((4, 2)), np.full((4, 2), 0.3)]
    with pytest.raises(PlannerInputError, match="is planned here"):
        flagged_own = NonCooperative(
            flags=(np.ones(4, dtype=bool), np.zeros(4, dtype=bool)), margin_m=(np.zeros(4), np.zeros(4))
        )
        planner.step_per_swarm(pos, vel, noncooperative=flagged_own)
    with pytest.raises(PlannerInputError, match="vehicles per swarm"):
        short = NonCooperative(
            flags=(np.zeros(4, dtype=bool), np.ones(3, dtype=bool)), margin_m=(np.zeros(4), np.zeros(3))
        )
        planner.step_per_swarm(pos, vel, noncooperative=short)
    nc = NonCooperative(
        flags=(np.zeros(4, dtype=bool), np.array([True, False, True, False])), margin_m=(np.zeros(4), np.full(4, 0.2))
    )
    pos[1][1] = pos[1][0]  # coincident generators: the step goes through plan_step
    fast = planner.step_per_swarm(pos, vel, noncooperative=nc)
    assert not fast.compiled
    step = plan_step(
        pos, vel, swarms, PENTAGON, density=DENSITY, params=AvoidanceParams(), plan_for=[0], noncooperative=nc
    )
    _assert_matches(planner, fast, step, pos)


def test_step_planners_keep_one_planner_per_scene_shape() -> None:
    from planner.fast_step import StepPlanners

    swarms = _swarms()
    planners = StepPlanners(PENTAGON, density=DENSITY, max_planners=2)
    a = planners.get(swarms, params=AvoidanceParams(), vehicle_counts=[4, 4], plan_for=[0])
    assert planners.get(list(swarms), params=AvoidanceParams(), vehicle_counts=(4, 4), plan_for=[0]) is a
    b = planners.get(swarms, params=AvoidanceParams(), vehicle_counts=[4, 3], plan_for=[0])
    assert b is not a and b.vehicle_counts == (4, 3)
    pos, vel = [S1_START, S2_START[:3]], [np.zeros((4, 2)), np.zeros((3, 2))]
    step = plan_step(pos, vel, swarms, PENTAGON, density=DENSITY, params=AvoidanceParams(), plan_for=[0])
    _assert_matches(b, b.step_per_swarm(pos, vel), step, pos)
    assert planners.get(swarms, params=AvoidanceParams(), vehicle_counts=[4, 4], plan_for=[0]) is a  # most recent
    c = planners.get(_swarms(radius_m=0.25), params=AvoidanceParams(), vehicle_counts=[4, 4], plan_for=[0])
    assert c is not a and len(planners) == 2  # the least recently used (4, 3) planner went
    assert planners.get(swarms, params=AvoidanceParams(), vehicle_counts=[4, 3], plan_for=[0]) is not b
    with pytest.raises(PlannerInputError, match="UniformDensity"):
        StepPlanners(PENTAGON, density=object())  # type: ignore[arg-type]
