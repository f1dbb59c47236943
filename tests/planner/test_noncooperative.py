"""Vehicles that do not run Algorithm 1 (`planner.params.NonCooperative`): avoided in full, at
the velocity they are seen to fly, never steered by our safety pass.

The offline encounter tests fly the planner's velocities exactly (`x += v dt`) against an
intruder that holds its heading whatever happens; the same encounter with the intruder taken for
a cooperating member of a known swarm (the paper's assumption 2, what flights did before) makes
the discs meet, so each encounter is a real one.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.algorithm import AvoidanceParams, NonCooperative, SwarmParams, plan_step
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.errors import PlannerInputError
from planner.freespace import FreeSpace
from planner.safety import safety_pass

SQUARE = ConvexArea.from_vertices([(0, 0), (100, 0), (100, 100), (0, 100)])
DENSITY = UniformDensity()
OWN = SwarmParams(name="S1", radius_m=1.0, max_speed_m_s=3.0, gain=0.5)
OTHER = SwarmParams(name="S2", radius_m=1.0, max_speed_m_s=3.0, gain=0.5)
#: The square with a no-fly zone (clockwise hole) away from the random scenes' middle.
FIELD = FreeSpace.from_vertices(
    [(0, 0), (100, 0), (100, 100), (0, 100)], holes=[[(60, 60), (60, 70), (70, 70), (70, 60)]]
)


def _flags(*masks: list[bool], margin_m: float = 0.0) -> NonCooperative:
    return NonCooperative(
        flags=tuple(np.array(m, dtype=bool) for m in masks),
        margin_m=tuple(np.full(len(m), margin_m) for m in masks),
    )


def _random_scene(seed: int, counts: tuple[int, ...]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    while len(pts) < sum(counts):
        p = rng.uniform(5.0, 95.0, 2)
        if all(np.linalg.norm(p - q) >= 4.0 for q in pts) and FIELD.boundary_distance_m(p) > 3.0:
            pts.append(p)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    positions = [np.array(pts[bounds[s] : bounds[s + 1]]) for s in range(len(counts))]
    velocities = [rng.uniform(-3.0, 3.0, (c, 2)) for c in counts]
    return positions, velocities


def _encounter(
    *, intruder_speed_m_s: float, treat_as_noncooperative: bool, offset_m: float = 0.0, steps: int = 400
) -> float:
    """An own vehicle hovering at its centroid (the square's middle), an intruder flying east
    straight at it (`offset_m` north of the line) and on, reacting to nobody. Returns the
    smallest disc clearance over the flight (sampled every 0.1 s and at 10 sub-steps)."""
    params = AvoidanceParams()
    own = np.array([[50.0, 50.0]])
    intruder = np.array([[10.0, 50.0 + offset_m]])
    v_intruder = np.array([[intruder_speed_m_s, 0.0]])
    v_own = np.zeros((1, 2))
    worst = np.inf
    for _ in range(steps):
        nc = _flags([False], [True]) if treat_as_noncooperative else None
        step = plan_step(
            [own, intruder],
            [v_own, v_intruder],
            [OWN, OTHER],
            SQUARE,
            density=DENSITY,
            params=params,
            plan_for=[0],
            noncooperative=nc,
        )
        v_own = np.asarray(step.velocities_enu_m_s[0])
        for k in range(1, 11):
            a = own + v_own * params.dt_s * k / 10
            b = intruder + v_intruder * params.dt_s * k / 10
            worst = min(worst, float(np.linalg.norm(a - b)) - OWN.radius_m - OTHER.radius_m)
        own = own + v_own * params.dt_s
        intruder = intruder + v_intruder * params.dt_s
        if intruder[0, 0] > 99.0:
            break
    return worst


@pytest.mark.parametrize("speed_fraction", [0.5, 1.0])
def test_head_on_intruder_taken_for_a_cooperating_vehicle_hits(speed_fraction: float) -> None:
    """What flights did before: the intruder's ICAO is S2's, so it was given half of every
    avoidance and never took it."""
    assert _encounter(intruder_speed_m_s=speed_fraction * OWN.max_speed_m_s, treat_as_noncooperative=False) < 0.0


@pytest.mark.parametrize("speed_fraction", [0.5, 0.75, 1.0])
@pytest.mark.parametrize("offset_m", [0.0, 0.7, 1.5])
def test_head_on_intruder_avoided_in_full(speed_fraction: float, offset_m: float) -> None:
    """No faster than our own vehicles: a kinematic vehicle keeps clear of it."""
    clearance = _encounter(
        intruder_speed_m_s=speed_fraction * OWN.max_speed_m_s, treat_as_noncooperative=True, offset_m=offset_m
    )
    assert clearance >= 0.0


def test_noncooperative_result_is_its_own_velocity_and_never_scaled() -> None:
    positions, velocities = _random_scene(3, (4, 3))
    nc = _flags([False] * 4, [True, False, True])
    step = plan_step(
        positions,
        velocities,
        [OWN, OTHER],
        SQUARE,
        density=DENSITY,
        params=AvoidanceParams(),
        plan_for=[0],
        noncooperative=nc,
    )
    got = np.asarray(step.velocities_enu_m_s[1])
    np.testing.assert_array_equal(got[[0, 2]], velocities[1][[0, 2]])
    assert not np.any(np.asarray(step.safety_limited[1])[[0, 2]])


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("with_free_space", [False, True])
def test_fast_and_reference_paths_agree(seed: int, with_free_space: bool) -> None:
    positions, velocities = _random_scene(seed, (5, 4, 1))
    swarms = [OWN, OTHER, SwarmParams(name="T", radius_m=1.5, max_speed_m_s=1e-4, gain=1.0)]
    rng = np.random.default_rng(seed)
    nc = NonCooperative(
        flags=(np.zeros(5, bool), rng.random(4) < 0.5, np.ones(1, bool)),
        margin_m=(np.zeros(5), rng.uniform(0, 2, 4), np.array([0.5])),
    )
    free = FIELD if with_free_space else None
    kw = dict(density=DENSITY, params=AvoidanceParams(), plan_for=[0], noncooperative=nc, free_space=free)
    fast = plan_step(positions, velocities, swarms, SQUARE, fast=True, **kw)  # type: ignore[arg-type]
    ref = plan_step(positions, velocities, swarms, SQUARE, fast=False, **kw)  # type: ignore[arg-type]
    np.testing.assert_allclose(fast.velocities_enu_m_s[0], ref.velocities_enu_m_s[0], atol=1e-9, rtol=0)
    np.testing.assert_allclose(fast.lp_velocities_enu_m_s[0], ref.lp_velocities_enu_m_s[0], atol=1e-9, rtol=0)


def test_all_cooperative_is_bit_for_bit_the_plain_step() -> None:
    positions, velocities = _random_scene(11, (5, 4))
    kw = dict(density=DENSITY, params=AvoidanceParams(), plan_for=[0])
    plain = plan_step(positions, velocities, [OWN, OTHER], SQUARE, **kw)  # type: ignore[arg-type]
    none = plan_step(positions, velocities, [OWN, OTHER], SQUARE, noncooperative=NonCooperative.none_of([5, 4]), **kw)  # type: ignore[arg-type]
    np.testing.assert_array_equal(plain.velocities_enu_m_s[0], none.velocities_enu_m_s[0])


def test_a_planned_swarm_cannot_hold_noncooperative_vehicles() -> None:
    positions, velocities = _random_scene(1, (2, 2))
    with pytest.raises(PlannerInputError, match="is planned here"):
        plan_step(
            positions,
            velocities,
            [OWN, OTHER],
            SQUARE,
            density=DENSITY,
            params=AvoidanceParams(),
            plan_for=[0],
            noncooperative=_flags([True, False], [False, False]),
        )


def test_safety_pass_never_stops_a_vehicle_in_front_of_an_uncontrolled_one() -> None:
    """Fleeing at full speed ahead of an intruder that closes faster: the plain pass would
    scale the fleeing vehicle down (the pair's straight-line step breaks the floor); with the
    intruder uncontrolled it keeps its whole escape velocity."""
    pos = np.array([[0.0, 0.0], [-2.3, 0.0]])
    vel = np.array([[3.0, 0.0], [7.0, 0.0]])
    radii = np.array([1.0, 1.0])
    plain = safety_pass(pos, vel, radii, dt_s=0.1)
    assert plain.scale[0] < 1.0
    free = safety_pass(pos, vel, radii, dt_s=0.1, uncontrolled=np.array([False, True]))
    np.testing.assert_array_equal(free.velocities_enu_m_s, vel)
    # ... but it may not close on it faster than half their gap a step.
    toward = safety_pass(
        pos, np.array([[-3.0, 0.0], [0.0, 0.0]]), radii, dt_s=0.1, uncontrolled=np.array([False, True])
    )
    gap = 2.3 - 2.0 - 0.0
    assert -toward.velocities_enu_m_s[0, 0] * 0.1 <= gap / 2 + 1e-12
