"""The paper's scenarios as tests: Examples 1 and 2, its Monte Carlo, and 3 swarms x 10 vehicles.

Geometry from the paper, its units read as metres: the pentagon, S1 and S2's starts, radius
0.2 m, tau = one iteration = dt = 0.1 s, Lloyd gain 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.algorithm import AvoidanceParams, SwarmParams, lloyd_deadband_m
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.montecarlo import CampaignSetup, run_campaign
from planner.sim import simulate

PENTAGON = ConvexArea.from_vertices([(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)])
S1_START = np.array([(2, 1), (2, 1.5), (2.5, 1), (2.5, 1.5)], dtype=float)
S2_START = np.array([(5, 6), (5, 6.5), (5.5, 6), (5.5, 6.5)], dtype=float)
DENSITY = UniformDensity()
DT_S = 0.1
PAPER_REGIONS = (  # like the paper's Figure 5: S1 lower left, S2 upper right
    np.array([[1.5, 0.5], [3.5, 0.5], [3.5, 2.5], [1.5, 2.5]]),
    np.array([[4.0, 5.0], [6.0, 5.0], [6.0, 7.0], [4.0, 7.0]]),
)
CORNER_REGIONS = (  # 2 m x 2 m squares at the corners (6, 0), (5, 8) and (0, 4), clipped
    np.array([[4.5, 0.0], [6.5, 0.0], [6.5, 2.0], [4.5, 2.0]]),
    np.array([[4.0, 6.0], [6.0, 6.0], [6.0, 8.0], [4.0, 8.0]]),
    np.array([[0.0, 3.0], [2.0, 3.0], [2.0, 5.0], [0.0, 5.0]]),
)
PAPER_MC_RUNS_DEFAULT = 20


def _paper_swarms(max_speed_m_s: float = 1.0, n: int = 2) -> tuple[SwarmParams, ...]:
    return tuple(SwarmParams(f"S{k + 1}", 0.2, max_speed_m_s, 1.0) for k in range(n))


def test_example_1_without_avoidance_the_swarms_end_on_top_of_each_other() -> None:
    # The paper's law has no speed limit: a cap that never binds (the largest Lloyd speed here is
    # a few m/s) reproduces the coincidence the paper reports.
    swarms = _paper_swarms(max_speed_m_s=1000.0)
    res = simulate(
        [S1_START, S2_START],
        swarms,
        PENTAGON,
        density=DENSITY,
        params=AvoidanceParams(enabled=False, dt_s=DT_S, tau_s=DT_S),
        max_steps=3000,
        settle_speed_m_s=1e-5,
    )
    assert res.converged
    assert np.linalg.norm(res.velocities_enu_m_s[1:], axis=2).max() < 1000.0  # never binds
    s1, s2 = res.swarm_positions(0), res.swarm_positions(1)
    closest = np.linalg.norm(s1[:, None] - s2[None], axis=2).min(axis=1)
    assert closest.max() < 0.01  # every S1 vehicle sits on an S2 vehicle
    assert res.summary()["collisions"] >= 4


def _example_2(mode: str):
    swarms = _paper_swarms()
    return simulate(
        [S1_START, S2_START],
        swarms,
        PENTAGON,
        density=DENSITY,
        params=AvoidanceParams(mode=mode, dt_s=DT_S, tau_s=DT_S),
        max_steps=3000,
    )


def test_example_2_with_avoidance_no_collision_and_both_swarms_settle() -> None:
    res = _example_2("safe")
    summary = res.summary()
    assert summary["min_clearance_m"] >= 0.0
    assert summary["collisions"] == 0 and summary["boundary_violations"] == 0
    assert summary["converged"]
    for name in ("S1", "S2"):
        # Settled: Lloyd's law stops at the centroid, within its dead band (3 mm at r 0.2 m) or
        # where 1 mm/s at gain 1 is 1 mm away.
        band_m = lloyd_deadband_m(AvoidanceParams(), res.swarms[0])
        assert summary["swarms"][name]["max_centroid_distance_m"] < band_m + 1e-3
    # Apart, where Example 1 put them on top of each other.
    s1, s2 = res.swarm_positions(0), res.swarm_positions(1)
    assert np.linalg.norm(s1[:, None] - s2[None], axis=2).min() >= 0.4


def test_example_2_paper_literal_touches_only_between_the_sampled_instants() -> None:
    # The finding behind "safe" mode: the literal algorithm keeps every sampled instant clear
    # (what the paper measures) but vehicles brought exactly into contact take ORCA's overlap
    # branch, which only asks to be apart at the end of the step, and dip below contact on the
    # way (the chord of the contact circle).
    summary = _example_2("paper").summary()
    assert summary["min_clearance_sampled_m"] >= -1e-9
    assert summary["boundary_violations"] == 0 and summary["converged"]
    assert summary["min_clearance_m"] < 0.0


def _paper_campaign(runs: int, mode: str):
    setup = CampaignSetup(
        swarms=_paper_swarms(),
        vehicle_counts=(4, 4),
        start_regions_enu_m=PAPER_REGIONS,
        area=PENTAGON,
        density=DENSITY,
        params=AvoidanceParams(mode=mode, dt_s=DT_S, tau_s=DT_S),
        max_steps=1500,
        baseline=False,
    )
    return run_campaign(setup, runs=runs, seed=2024)


def test_paper_monte_carlo_no_collision_no_boundary_violation() -> None:
    summary = _paper_campaign(PAPER_MC_RUNS_DEFAULT, "safe").summary
    assert summary["runs"] == PAPER_MC_RUNS_DEFAULT
    assert summary["runs_with_collision"] == 0 and summary["min_clearance_m"] >= 0.0
    assert summary["boundary_violations"] == 0


@pytest.mark.slow
def test_paper_monte_carlo_100_runs() -> None:
    summary = _paper_campaign(100, "safe").summary
    assert summary["runs_with_collision"] == 0 and summary["min_clearance_m"] >= 0.0
    assert summary["boundary_violations"] == 0


@pytest.mark.slow
def test_three_swarms_of_ten_in_the_corners_100_runs_without_collision() -> None:
    setup = CampaignSetup(
        swarms=_paper_swarms(n=3),
        vehicle_counts=(10, 10, 10),
        start_regions_enu_m=CORNER_REGIONS,
        area=PENTAGON,
        density=DENSITY,
        params=AvoidanceParams(dt_s=DT_S, tau_s=DT_S),
        max_steps=1500,
        baseline=False,
    )
    summary = run_campaign(setup, runs=100, seed=2024).summary
    assert summary["runs_with_collision"] == 0 and summary["min_clearance_m"] >= 0.0
    assert summary["boundary_violations"] == 0
