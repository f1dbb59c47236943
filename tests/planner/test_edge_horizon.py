"""The area edges' horizon (`AvoidanceParams.boundary_horizon_s`): a vehicle that lags its
setpoint, sent at full speed toward an edge, crosses it with the paper's one-step horizon and
stays inside with a horizon of four response times; away from the edges nothing changes."""

from __future__ import annotations

import numpy as np
import pytest

from planner.algorithm import AvoidanceParams, SwarmParams, plan_step
from planner.area import ConvexArea
from planner.density import GaussianMixtureDensity, UniformDensity
from planner.errors import PlannerInputError

SQUARE = ConvexArea.from_vertices([(0, 0), (60, 0), (60, 60), (0, 60)])
SWARM = SwarmParams(name="S1", radius_m=2.0, max_speed_m_s=3.0, gain=100.0)  # Lloyd saturates: full speed


def _fly_to_corner(params: AvoidanceParams, *, response_s: float, steps: int = 300) -> float:
    """A lone vehicle whose centroid is 0.1 m from a corner (all the density there), run at full
    speed toward it (a large gain), its true velocity following the command as a first-order lag
    of `response_s`. Returns its largest distance outside the area (<= 0: it stayed inside)."""
    density = GaussianMixtureDensity([100.0], [[59.9, 59.9]], [[[0.001, 0.0], [0.0, 0.001]]])
    dt = params.dt_s
    pos = np.array([[30.0, 30.0]])
    vel = np.zeros((1, 2))
    worst = -np.inf
    for _ in range(steps):
        step = plan_step([pos], [vel], [SWARM], SQUARE, density=density, params=params)
        cmd = step.velocities_enu_m_s[0]
        vel = vel + (cmd - vel) * (1.0 - np.exp(-dt / response_s))
        pos = pos + vel * dt
        worst = max(worst, float(np.max(pos - 60.0)))
    return worst


def test_a_lagging_vehicle_crosses_the_edge_with_one_step_and_stays_inside_with_four_response_times() -> None:
    response_s = 0.7
    one_step = _fly_to_corner(AvoidanceParams(), response_s=response_s)
    damped = _fly_to_corner(AvoidanceParams(boundary_horizon_s=4 * response_s), response_s=response_s)
    assert one_step > 0.3  # the paper's kinematic horizon: runs to the last step, overshoots
    assert damped <= 0.0


def test_the_horizon_only_slows_the_approach_to_an_edge() -> None:
    params = AvoidanceParams(boundary_horizon_s=2.8)
    density = UniformDensity()
    # Far from every edge, and moving away from the nearest one: the same step as without it.
    pos = [np.array([[30.0, 30.0], [5.0, 30.0]])]
    vel = [np.array([[1.0, -1.0], [2.0, 0.5]])]
    with_h = plan_step(pos, vel, [SWARM], SQUARE, density=density, params=params)
    without = plan_step(pos, vel, [SWARM], SQUARE, density=density, params=AvoidanceParams())
    np.testing.assert_allclose(with_h.velocities_enu_m_s[0], without.velocities_enu_m_s[0], atol=1e-12)
    # Near an edge the outward component is at most distance / horizon.
    pos = [np.array([[58.0, 30.0]])]
    step = plan_step(pos, [np.zeros((1, 2))], [SWARM], SQUARE, density=density, params=params)
    assert step.velocities_enu_m_s[0][0, 0] <= 2.0 / 2.8 + 1e-9


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_horizon_is_refused(bad: float) -> None:
    with pytest.raises(PlannerInputError, match="boundary_horizon_s"):
        AvoidanceParams(boundary_horizon_s=bad)


def test_a_horizon_below_the_period_is_the_period() -> None:
    assert AvoidanceParams(boundary_horizon_s=0.01).edge_horizon_s == pytest.approx(0.1)
    assert AvoidanceParams().edge_horizon_s == pytest.approx(0.1)
