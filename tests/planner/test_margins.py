"""`SwarmParams.safety_margin_m` reaches the ORCA radii.

Two one-vehicle swarms of a square both head for its centroid (each is alone in its own
tessellation), so they must stop short of each other. With a margin `m` on both, the planner
keeps discs of radius `r + m` apart along the whole straight-line motion (the safety pass's
contact radii), so the final gap grows by `2 m` over the margin-free run. This is what the
flight's automatic margin (`bridge.flight.tracking.MarginModel`) feeds each control period.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.algorithm import AvoidanceParams, SwarmParams
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.metrics import min_clearance_m
from planner.sim import simulate

SQUARE = ConvexArea.from_vertices([(0, 0), (10, 0), (10, 10), (0, 10)])
RADIUS_M = 0.3


def _head_on(margin_m: float, mode: str = "safe"):
    swarms = [
        SwarmParams(name=f"S{k}", radius_m=RADIUS_M, max_speed_m_s=1.0, gain=1.0, safety_margin_m=margin_m)
        for k in (1, 2)
    ]
    starts = [np.array([[1.0, 5.0]]), np.array([[9.0, 5.2]])]
    return simulate(starts, swarms, SQUARE, density=UniformDensity(), params=AvoidanceParams(mode=mode), max_steps=800)


@pytest.mark.parametrize("margin_m", [0.25, 1.0])
def test_safety_margin_keeps_discs_of_radius_plus_margin_apart(margin_m: float) -> None:
    res = _head_on(margin_m)
    radii = np.full(2, RADIUS_M + margin_m)
    assert min_clearance_m(res.positions_enu_m, radii) >= -1e-9
    # Both want the centroid: they end pressed together at the inflated contact distance.
    final_gap = float(np.linalg.norm(res.positions_enu_m[-1, 0] - res.positions_enu_m[-1, 1]))
    assert final_gap == pytest.approx(2 * (RADIUS_M + margin_m), abs=0.15)


def test_margin_widens_the_final_gap_by_twice_the_margin() -> None:
    bare = _head_on(0.0)
    padded = _head_on(0.5)
    gap = [float(np.linalg.norm(r.positions_enu_m[-1, 0] - r.positions_enu_m[-1, 1])) for r in (bare, padded)]
    assert gap[1] - gap[0] == pytest.approx(1.0, abs=0.1)


def test_paper_mode_honours_the_margin_too() -> None:
    res = _head_on(0.5, mode="paper")
    radii = np.full(2, RADIUS_M + 0.5)
    # Algorithm 1 without the safety pass: ORCA's discrete-time guarantee, checked at the steps.
    assert min_clearance_m(res.positions_enu_m, radii, continuous=False) >= -1e-6
