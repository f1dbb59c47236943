"""The offline simulator: kinematics, stopping at convergence, the summary's keys and types."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner.algorithm import AvoidanceParams, SwarmParams, lloyd_deadband_m
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.errors import PlannerInputError
from planner.sim import simulate, step_positions

SQUARE = ConvexArea.from_vertices([(0, 0), (4, 0), (4, 4), (0, 4)])
DENSITY = UniformDensity()

SUMMARY_KEYS = {
    "min_clearance_m",
    "min_clearance_sampled_m",
    "collisions",
    "boundary_violations",
    "converged",
    "steps",
    "infeasible_steps",
    "swarms",
}
SWARM_KEYS = {"final_cost", "final_positions_enu_m", "max_centroid_distance_m"}


def test_step_positions_is_first_order_kinematics() -> None:
    np.testing.assert_allclose(step_positions([[1.0, 2.0]], [[0.5, -1.0]], 0.2), [[1.1, 1.8]])


def test_trajectory_follows_x_plus_v_dt_exactly() -> None:
    swarms = [SwarmParams("A", 0.2, 1.0, 1.0), SwarmParams("B", 0.2, 1.0, 1.0)]
    starts = [np.array([[0.5, 0.5], [1.0, 0.5]]), np.array([[3.5, 3.5]])]
    res = simulate(starts, swarms, SQUARE, density=DENSITY, params=AvoidanceParams(), max_steps=25)
    assert res.positions_enu_m.shape == (res.steps + 1, 3, 2)
    assert res.velocities_enu_m_s.shape == res.positions_enu_m.shape
    np.testing.assert_array_equal(res.positions_enu_m[1:], res.positions_enu_m[:-1] + res.velocities_enu_m_s[1:] * 0.1)
    np.testing.assert_array_equal(res.velocities_enu_m_s[0], 0.0)
    assert res.swarm_of.tolist() == [0, 0, 1] and res.vehicle_of.tolist() == [0, 1, 0]
    assert res.steps == 25 and not res.converged


def test_single_swarm_settles_on_a_centroidal_configuration_and_stops() -> None:
    swarms = [SwarmParams("A", 0.1, 1.0, 1.0)]
    starts = [np.array([[0.5, 0.5], [1.0, 0.6], [0.6, 1.2], [1.5, 1.4]])]
    res = simulate(
        starts,
        swarms,
        SQUARE,
        density=DENSITY,
        params=AvoidanceParams(),
        max_steps=3000,
        settle_speed_m_s=1e-3,
        settle_window_steps=5,
    )
    assert res.converged and res.steps < 3000
    summary = res.summary()
    # Stopped moving where Lloyd's law stops: at the centroids, within its dead band (1.5 % of
    # the radius, planner.algorithm.lloyd_deadband_m) or where speed / gain < 1 mm.
    band_m = lloyd_deadband_m(AvoidanceParams(), swarms[0])
    assert band_m == pytest.approx(0.0015)
    assert summary["swarms"]["A"]["max_centroid_distance_m"] < band_m + 1e-3
    # The last 5 steps were calm, the one before was not.
    speeds = np.linalg.norm(res.velocities_enu_m_s[1:], axis=2).max(axis=1)
    assert np.all(speeds[-5:] < 1e-3) and speeds[-6] >= 1e-3
    assert summary["settle_step"] == res.steps - 5
    # Coverage cost decreased along the way (Lloyd descends V).
    assert res.cost_history[-1, 0] < res.cost_history[0, 0]


def test_summary_has_every_key_and_is_strict_json() -> None:
    swarms = [SwarmParams("A", 0.2, 1.0, 1.0), SwarmParams("B", 0.2, 1.0, 1.0)]
    starts = [np.array([[0.5, 0.5], [1.0, 0.5]]), np.array([[3.5, 3.5], [3.0, 3.5]])]
    summary = simulate(starts, swarms, SQUARE, density=DENSITY, params=AvoidanceParams(), max_steps=10).summary()
    assert SUMMARY_KEYS <= summary.keys()
    for name in ("A", "B"):
        assert SWARM_KEYS <= summary["swarms"][name].keys()
        assert np.array(summary["swarms"][name]["final_positions_enu_m"]).shape == (2, 2)
    json.dumps(summary, allow_nan=False)
    assert isinstance(summary["converged"], bool) and isinstance(summary["collisions"], int)


def test_zero_steps_is_the_start() -> None:
    swarms = [SwarmParams("A", 0.2, 1.0, 1.0)]
    res = simulate(
        [np.array([[1.0, 1.0], [2.0, 2.0]])], swarms, SQUARE, density=DENSITY, params=AvoidanceParams(), max_steps=0
    )
    assert res.steps == 0 and res.summary()["min_clearance_m"] == pytest.approx(np.sqrt(2) - 0.4)


def test_bad_starts_are_rejected() -> None:
    swarms = [SwarmParams("A", 0.2, 1.0, 1.0), SwarmParams("A", 0.2, 1.0, 1.0)]
    with pytest.raises(PlannerInputError, match="unique"):
        simulate(
            [np.zeros((1, 2)) + 1, np.zeros((1, 2)) + 2],
            swarms,
            SQUARE,
            density=DENSITY,
            params=AvoidanceParams(),
            max_steps=1,
        )
    with pytest.raises(PlannerInputError, match="starts"):
        simulate([np.zeros((1, 3))], swarms[:1], SQUARE, density=DENSITY, params=AvoidanceParams(), max_steps=1)
