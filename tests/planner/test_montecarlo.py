"""Monte Carlo: the spacing rule, reproducibility independent of run order, the campaign summary."""

from __future__ import annotations

import numpy as np
import pytest

from planner.algorithm import AvoidanceParams, SwarmParams
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.errors import PlannerInputError
from planner.montecarlo import (
    CampaignSetup,
    run_campaign,
    run_generator,
    run_one,
    sample_starts,
    starts_for_run,
    summarise_runs,
)

PENTAGON = ConvexArea.from_vertices([(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)])
REGIONS = (
    np.array([[1.5, 0.5], [3.5, 0.5], [3.5, 2.5], [1.5, 2.5]]),
    np.array([[4.0, 5.0], [6.0, 5.0], [6.0, 7.0], [4.0, 7.0]]),
)
SWARMS = (SwarmParams("S1", 0.2, 1.0, 1.0), SwarmParams("S2", 0.2, 1.0, 1.0))


def _setup(**overrides) -> CampaignSetup:
    base = dict(
        swarms=SWARMS,
        vehicle_counts=(4, 4),
        start_regions_enu_m=REGIONS,
        area=PENTAGON,
        density=UniformDensity(),
        params=AvoidanceParams(),
        max_steps=15,
    )
    base.update(overrides)
    return CampaignSetup(**base)


def test_run_generator_is_the_spawned_child() -> None:
    children = np.random.SeedSequence(42).spawn(5)
    for r in range(5):
        expected = np.random.default_rng(children[r]).random(3)
        np.testing.assert_array_equal(run_generator(42, r).random(3), expected)


@pytest.mark.parametrize("seed", range(20))
def test_starts_follow_the_spacing_rule(seed: int) -> None:
    swarms = (SwarmParams("S1", 0.2, 1.0, 1.0), SwarmParams("S2", 0.3, 1.0, 1.0))
    starts = sample_starts(np.random.default_rng(seed), REGIONS, swarms, (6, 5), PENTAGON)
    assert [s.shape for s in starts] == [(6, 2), (5, 2)]
    radii = np.concatenate([np.full(6, 0.2), np.full(5, 0.3)])
    pts = np.concatenate(starts)
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=2) - (radii[:, None] + radii[None])
    np.fill_diagonal(gaps, np.inf)
    assert gaps.min() >= 0.0
    assert np.all(PENTAGON.boundary_distance_m(pts) >= radii)
    for s, region in enumerate(REGIONS):
        lo, hi = region.min(axis=0), region.max(axis=0)
        assert np.all((starts[s] >= lo) & (starts[s] <= hi))


def test_starts_cover_the_region_uniformly_enough() -> None:
    # One vehicle, many draws: the mean is near the region's centre (clipped to the area).
    swarms = (SwarmParams("S1", 0.05, 1.0, 1.0),)
    region = (np.array([[2.0, 2.0], [4.0, 2.0], [4.0, 4.0], [2.0, 4.0]]),)
    pts = np.array([sample_starts(run_generator(1, r), region, swarms, (1,), PENTAGON)[0][0] for r in range(400)])
    np.testing.assert_allclose(pts.mean(axis=0), [3.0, 3.0], atol=0.12)


def test_crowded_region_is_a_clear_error_naming_the_swarm() -> None:
    tiny = (np.array([[2.0, 1.0], [2.6, 1.0], [2.6, 1.6], [2.0, 1.6]]), REGIONS[1])
    with pytest.raises(PlannerInputError, match="'S1'"):
        sample_starts(np.random.default_rng(0), tiny, SWARMS, (9, 1), PENTAGON, tries_per_vehicle=200, max_attempts=3)
    outside = (np.array([[10.0, 10.0], [11.0, 10.0], [11.0, 11.0]]), REGIONS[1])
    with pytest.raises(PlannerInputError, match="S1"):
        sample_starts(np.random.default_rng(0), outside, SWARMS, (1, 1), PENTAGON)


def test_a_run_does_not_depend_on_the_order_runs_are_computed() -> None:
    setup = _setup()
    seen = []
    campaign = run_campaign(setup, runs=3, seed=9, progress=lambda done, total, row: seen.append((done, total)))
    assert seen == [(1, 3), (2, 3), (3, 3)]
    alone = run_one(2, 9, setup)  # computed on its own, after the others
    assert alone == campaign.rows[2]
    assert campaign.rows[0] != campaign.rows[1]
    for r in range(3):
        first = starts_for_run(r, 9, setup)
        again = starts_for_run(r, 9, setup)
        for a, b in zip(first, again):
            np.testing.assert_array_equal(a, b)


def test_campaign_summary_counts_rows() -> None:
    rows = [
        dict(
            run=1,
            collisions=0,
            min_clearance_m=0.3,
            min_clearance_sampled_m=0.35,
            boundary_violations=0,
            converged=True,
            steps=100,
            settle_step=90,
            infeasible_steps=2,
            safety_stopped_steps=0,
            cost_increase=0.1,
        ),
        dict(
            run=0,
            collisions=2,
            min_clearance_m=-0.01,
            min_clearance_sampled_m=0.01,
            boundary_violations=1,
            converged=False,
            steps=300,
            settle_step=None,
            infeasible_steps=0,
            safety_stopped_steps=4,
            cost_increase=0.3,
        ),
    ]
    summary = summarise_runs(rows)
    assert summary["runs"] == 2 and summary["runs_with_collision"] == 1
    assert summary["min_clearance_m"] == -0.01 and summary["converged_runs"] == 1
    assert summary["mean_steps"] == 200 and summary["mean_settle_step"] == 90
    assert summary["mean_cost_increase"] == pytest.approx(0.2)
    assert summary["runs_with_boundary_violation"] == 1


def test_campaign_rows_are_plain_values() -> None:
    row = run_one(0, 1, _setup(max_steps=5))
    for key, value in row.items():
        assert value is None or isinstance(value, (bool, int, float, str)), key
    assert {"cost_increase", "baseline_total_final_cost", "final_cost_S1", "final_cost_S2"} <= row.keys()
