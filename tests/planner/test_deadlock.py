"""The deadlock resolution (planner.deadlock): a head-on swap that stalls without it, consistent
decisions across independent planners, the clearance floor kept, the rule's geometric cases."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planner.algorithm import AvoidanceParams, SwarmParams, clearance_floor_m, plan_step
from planner.area import ConvexArea
from planner.deadlock import (
    DeadlockRule,
    blocked_vehicles,
    head_on_pairs,
    holding_vehicles,
    sidestep_objectives,
)
from planner.density import UniformDensity
from planner.errors import PlannerInputError
from planner.metrics import min_clearance_m
from planner.montecarlo import run_generator, sample_starts
from planner.reference import plan_step_reference
from planner.sim import simulate

DENSITY = UniformDensity()
STRIP = ConvexArea.from_vertices([(0, 0), (8, 0), (8, 2), (0, 2)])
STRIP_SWARMS = (SwarmParams("A", 0.2, 1.0, 1.0), SwarmParams("B", 0.2, 1.0, 1.0))
# On the strip's axis: A's inner vehicle (x 3.7) has its centroid at x ~5, B's (x 4.3) at ~3:
# each one's goal lies behind the other, exactly head-on, mirror-symmetric about x = 4.
STRIP_A = np.array([(0.5, 1.0), (3.7, 1.0)])
STRIP_B = np.array([(4.3, 1.0), (7.5, 1.0)])


def _strip_run(on: bool, steps: int = 200):
    return simulate(
        [STRIP_A, STRIP_B],
        STRIP_SWARMS,
        STRIP,
        density=DENSITY,
        params=AvoidanceParams(deadlock_resolution=on),
        max_steps=steps,
    )


def _pressed() -> list[np.ndarray]:
    """The strip's pair where it stalls without the resolution: 0.45 m apart (ORCA's contact)."""
    return [STRIP_A + [[0.0, 0.0], [0.075, 0.0]], STRIP_B - [[0.075, 0.0], [0.0, 0.0]]]


def test_head_on_swap_stalls_without_the_resolution_and_passes_with_it() -> None:
    off, on = _strip_run(False), _strip_run(True)
    # Without: the pair presses together on the axis and stops there (a deadlock, calm but stuck).
    a_off, b_off = off.positions_enu_m[-1, 1], off.positions_enu_m[-1, 2]
    assert a_off[0] < b_off[0]  # never passed
    assert np.abs(off.positions_enu_m[:, :, 1] - 1.0).max() == 0.0  # nothing broke the symmetry
    # With: both turn to their right, pass, and the swarms settle, far cheaper.
    a_on, b_on = on.positions_enu_m[-1, 1], on.positions_enu_m[-1, 2]
    assert a_on[0] > b_on[0] + 1.0
    assert on.converged
    assert on.cost_history[-1].sum() < 0.7 * off.cost_history[-1].sum()


def test_head_on_pair_turns_to_its_own_right() -> None:
    # The first step of the swap: A (heading east) sidesteps south, B (heading west) north.
    v = [np.zeros((2, 2)), np.zeros((2, 2))]
    pos = [STRIP_A.copy(), STRIP_B.copy()]
    for _ in range(8):  # until they press together
        step = plan_step(pos, v, STRIP_SWARMS, STRIP, density=DENSITY, params=AvoidanceParams())
        if step.sidestepped[0][1]:
            break
        v = [np.asarray(x) for x in step.velocities_enu_m_s]
        pos = [p + x * 0.1 for p, x in zip(pos, v)]
    assert step.sidestepped[0][1] and step.sidestepped[1][0]
    assert step.velocities_enu_m_s[0][1][1] < 0.0 < step.velocities_enu_m_s[1][0][1]


def test_resolution_keeps_the_clearance_floor_on_the_strip() -> None:
    on = _strip_run(True)
    floor = clearance_floor_m(STRIP_SWARMS, on.params)
    assert floor > 0.0
    assert min_clearance_m(on.positions_enu_m, on.radii_m()) >= floor - 1e-9


def _dense_scene(seed: int):
    side_m = np.sqrt(2.0 * 60.0 / (3.0 * np.sqrt(3.0)))  # a 60 m^2 hexagon: crowded
    angles = np.linspace(0.0, 2.0 * np.pi, 7)[:-1]
    area = ConvexArea.from_vertices(np.column_stack([side_m * np.cos(angles), side_m * np.sin(angles)]))
    swarms = tuple(SwarmParams(f"S{k}", 0.45, 1.0, 1.0) for k in range(3))
    params = AvoidanceParams()
    region = np.asarray(area.vertices_enu_m)
    starts = sample_starts(
        run_generator(seed, 0), [region] * 3, swarms, [8] * 3, area, min_gap_m=clearance_floor_m(swarms, params)
    )
    return area, swarms, params, starts


def _fly(area, swarms, params, starts, steps):
    pos, vel = [s.copy() for s in starts], [np.zeros_like(s) for s in starts]
    for _ in range(steps):
        step = plan_step(pos, vel, swarms, area, density=DENSITY, params=params)
        vel = [np.asarray(v) for v in step.velocities_enu_m_s]
        pos = [p + v * params.dt_s for p, v in zip(pos, vel)]
    return pos, vel


def test_each_planner_alone_takes_the_batch_decisions() -> None:
    # Non-cooperation: the planner of one swarm, from the same observations, commands exactly what
    # the batch step commands, sidesteps and holds included, for every swarm in turn.
    area, swarms, params, starts = _dense_scene(3)
    pos, vel = _fly(area, swarms, params, starts, 60)
    batch = plan_step(pos, vel, swarms, area, density=DENSITY, params=params)
    decided = np.concatenate(batch.sidestepped) | np.concatenate(batch.held)
    assert decided.any()  # the scene exercises the rule
    for s in range(len(swarms)):
        alone = plan_step(pos, vel, swarms, area, density=DENSITY, params=params, plan_for=[s])
        np.testing.assert_array_equal(alone.velocities_enu_m_s[s], batch.velocities_enu_m_s[s])
        # ... and what it expects of every other swarm is what that swarm's planner decides.
        for t in range(len(swarms)):
            np.testing.assert_array_equal(alone.sidestepped[t], batch.sidestepped[t])
            np.testing.assert_array_equal(alone.held[t], batch.held[t])


def test_fast_path_reference_path_and_literal_loop_agree_with_the_resolution() -> None:
    pos = _pressed()
    vel = [np.zeros((2, 2)), np.zeros((2, 2))]
    args = (pos, vel, STRIP_SWARMS, STRIP)
    fast = plan_step(*args, density=DENSITY, params=AvoidanceParams())
    ref = plan_step(*args, density=DENSITY, params=AvoidanceParams(), fast=False)
    lit = plan_step_reference(*args, density=DENSITY, params=AvoidanceParams())
    assert fast.sidestepped[0][1] and fast.sidestepped[1][0]
    for other in (ref, lit):
        for s in range(2):
            np.testing.assert_allclose(fast.velocities_enu_m_s[s], other.velocities_enu_m_s[s], atol=1e-9, rtol=0)
            np.testing.assert_array_equal(fast.sidestepped[s], other.sidestepped[s])
            np.testing.assert_array_equal(fast.held[s], other.held[s])


def test_dense_flight_with_the_resolution_never_goes_below_the_floor() -> None:
    area, swarms, params, starts = _dense_scene(5)
    result = simulate(starts, swarms, area, density=DENSITY, params=params, max_steps=150)
    floor = clearance_floor_m(swarms, params)
    assert result.summary()["min_clearance_m"] >= floor - 1e-9


def test_switch_off_gives_the_plain_lp() -> None:
    pos = _pressed()
    vel = [np.zeros((2, 2)), np.zeros((2, 2))]
    on = plan_step(pos, vel, STRIP_SWARMS, STRIP, density=DENSITY, params=AvoidanceParams())
    off = plan_step(pos, vel, STRIP_SWARMS, STRIP, density=DENSITY, params=AvoidanceParams(deadlock_resolution=False))
    assert not np.concatenate(off.sidestepped).any() and not np.concatenate(off.held).any()
    assert abs(off.velocities_enu_m_s[0][1][1]) < 1e-12  # without: no sideways motion at all
    assert on.velocities_enu_m_s[0][1][1] < -0.1  # with: a clear step to the right (south)
    paper = plan_step(pos, vel, STRIP_SWARMS, STRIP, density=DENSITY, params=AvoidanceParams(mode="paper"))
    assert not np.concatenate([m for m in paper.sidestepped if m is not None]).any()


# --- the rule's geometric cases ------------------------------------------------------------

RADII = np.array([0.5, 0.5])


def test_swap_is_head_on_but_a_shared_goal_is_not() -> None:
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    pref = np.array([[0.5, 0.0], [-0.5, 0.0]])
    swap_goals = np.array([[2.0, 0.0], [-1.0, 0.0]])  # each beyond the other
    shared_goals = np.array([[0.5, 0.0], [0.5, 0.0]])  # the same point between them
    i, j = head_on_pairs(pos, pref, swap_goals, RADII, tau_s=0.1, head_on_angle_rad=np.pi / 3)
    assert list(zip(i, j)) == [(0, 1)]
    i, j = head_on_pairs(pos, pref, shared_goals, RADII, tau_s=0.1, head_on_angle_rad=np.pi / 3)
    assert i.size == 0
    # Facing away, or too far apart: no pair.
    i, _ = head_on_pairs(pos, -pref, -swap_goals, RADII, tau_s=0.1, head_on_angle_rad=np.pi / 3)
    assert i.size == 0
    far = pos * 3.0
    i, _ = head_on_pairs(far, pref, swap_goals * 3.0, RADII, tau_s=0.1, head_on_angle_rad=np.pi / 3)
    assert i.size == 0


def test_blocked_swap_turns_clockwise_and_a_blocked_shared_goal_holds() -> None:
    rule = DeadlockRule()
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    pref = np.array([[0.5, 0.0], [-0.5, 0.0]])
    lp_v = np.array([[0.001, 0.0], [-0.001, 0.0]])  # ORCA lets them creep only
    blocked = blocked_vehicles(pref, lp_v, rule=rule)
    assert blocked.all()
    mask, objective = sidestep_objectives(
        pos, pref, np.array([[2.0, 0.0], [-1.0, 0.0]]), blocked, RADII, tau_s=0.1, rule=rule
    )
    assert mask.all()
    turn = np.array([[np.cos(rule.angle_rad), -np.sin(rule.angle_rad)]]) * 0.5
    np.testing.assert_allclose(objective, np.vstack([turn, -turn]), atol=1e-12)
    # Right of east is south, right of west is north: cross product negative (clockwise).
    cross = pref[:, 0] * objective[:, 1] - pref[:, 1] * objective[:, 0]
    assert np.all(cross < 0.0)
    mask, objective = sidestep_objectives(
        pos, pref, np.array([[0.5, 0.0], [0.5, 0.0]]), blocked, RADII, tau_s=0.1, rule=rule
    )
    assert not mask.any() and np.array_equal(objective, pref)
    assert holding_vehicles(lp_v, pref, blocked, tau_s=0.1, rule=rule).all()
    # Pushed back (against its preference) by a neighbour's half of the avoidance: holds while
    # it covers less than pushed_back_distance_m in the horizon, goes on above it or unblocked;
    # the same speed over a ten times longer horizon is no longer a creep.
    back = np.array([[-0.02, 0.0], [0.02, 0.0]])
    assert holding_vehicles(back, pref, blocked, tau_s=0.1, rule=rule).all()
    assert not holding_vehicles(back * 3.0, pref, blocked, tau_s=0.1, rule=rule).any()
    assert not holding_vehicles(back, pref, np.zeros(2, dtype=bool), tau_s=0.1, rule=rule).any()
    assert not holding_vehicles(back, pref, blocked, tau_s=1.0, rule=rule).any()
    # A vehicle making progress is never blocked, one at its centroid neither.
    assert not blocked_vehicles(pref, pref * 0.9, rule=rule).any()
    assert not blocked_vehicles(pref * 1e-5, np.zeros((2, 2)), rule=rule).any()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"angle_rad": 0.0}, "angle_rad"),
        ({"max_progress": 1.5}, "max_progress"),
        ({"head_on_angle_rad": 2.0}, "head_on_angle_rad"),
        ({"min_speed_m_s": 0.0}, "min_speed_m_s"),
        ({"hold_distance_m": -1.0}, "hold_distance_m"),
        ({"pushed_back_distance_m": np.nan}, "pushed_back_distance_m"),
    ],
)
def test_bad_rule_names_the_field(kwargs, field) -> None:
    with pytest.raises(PlannerInputError, match=field):
        DeadlockRule(**kwargs)


def test_starts_respect_a_min_gap() -> None:
    area, swarms, params, starts = _dense_scene(1)
    allp = np.concatenate(starts)
    d = np.linalg.norm(allp[:, None] - allp[None], axis=2) + np.eye(len(allp)) * 1e9
    assert d.min() >= 0.9 + clearance_floor_m(swarms, params) - 1e-12
    with pytest.raises(PlannerInputError, match="min_gap_m"):
        sample_starts(run_generator(1, 0), [np.asarray(area.vertices_enu_m)], swarms[:1], [2], area, min_gap_m=-1.0)


def test_replace_keeps_the_rule() -> None:
    params = replace(AvoidanceParams(), deadlock_rule=DeadlockRule(hold_distance_m=0.0))
    assert params.deadlock_rule.hold_distance_m == 0.0 and params.deadlock_resolution
