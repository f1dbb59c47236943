"""The clearance floor between vehicles planned by different views of the gains.

Swarms whose planners assume different gains (`estimated_gain=None` with swarms of different
gains) compute different views; each runs the LP and the safety pass on its own estimate of the
others' velocities, and each swarm flies its own planner's result. Before the fix the velocities
flown together were checked by no pass: Monte Carlo run 98 of `configs/plan_l_field_zones.yaml`
(`swarmcover montecarlo ... --seed 1`) put north[2] and corner[2] 0.016 m apart under a 0.05 m
floor at step 277. The scene below is that step, extracted from the run (positions, velocities,
the L field's free space as the mission resolves it).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.algorithm import (
    AvoidanceParams,
    SwarmParams,
    clearance_floor_m,
    plan_step,
    planner_groups,
)
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.freespace import FreeSpace
from planner.metrics import continuous_clearance_m, pair_indices
from planner.safety import safety_pass, unsafe_pairs

TOL_M = 1e-9

# --- run 98, step 277 (configs/plan_l_field_zones.yaml, seed 1) ----------------------------
AREA_ENU_M = [
    (80.00318886895714, 0.0005331805261903355),
    (80.00278894270865, 30.00472346231127),
    (29.998887162195135, 79.99642983940569),
    (1.843396546519216e-10, 79.99635487141427),
    (0.0, 0.0),
]

OUTER_ENU_M = [
    (0.0, 0.0),
    (80.00318886895714, 0.0005331805261903355),
    (80.00278894270865, 30.00472346231127),
    (29.99913702749792, 30.004265253234415),
    (29.998887162195135, 79.99642983940569),
    (1.843396546519216e-10, 79.99635487141427),
]

HOLES_ENU_M = [
    [
        (44.00237080013288, 19.999249063103967),
        (59.998374065653024, 19.999387645616018),
        (59.99849396944985, 8.004381620313188),
        (44.00245873654799, 8.004243037491905),
    ],
    [
        (19.860788377896718, 54.491241525546954),
        (19.30272902671983, 53.081744498874116),
        (18.411674479737066, 51.855313130253414),
        (17.24361297120474, 50.88900861307433),
        (15.871938101533663, 50.24354741397065),
        (14.382837247452562, 49.9594862339223),
        (12.86987609215321, 50.05467368157566),
        (11.42811954930496, 50.523128779519716),
        (10.14815848490462, 51.33541677109332),
        (9.110417559995977, 52.44049861439964),
        (8.380101853435193, 53.768937953017),
        (8.003099786978767, 55.23726405764196),
        (8.003099786978769, 56.75321659899526),
        (8.380101853435194, 58.221542703620216),
        (9.110417559995978, 59.54998204223759),
        (10.148158484904618, 60.655063885543896),
        (11.428119549304956, 61.4673518771175),
        (12.86987609215321, 61.93580697506156),
        (14.382837247452565, 62.03099442271492),
        (15.871938101533665, 61.746933242666564),
        (17.24361297120474, 61.101472043562886),
        (18.41167447973707, 60.1351675263838),
        (19.302729026719835, 58.908736157763094),
        (19.860788377896718, 57.499239131090256),
        (20.05078761183455, 55.99524032831861),
    ],
]

POSITIONS_ENU_M = [
    (46.76289887467653, 22.177151974800605),
    (14.942409640042543, 40.62616190835729),
    (72.97697381274152, 15.932192716203664),
    (57.9675346198263, 5.897375866204351),
    (16.343146923626772, 20.700842518527327),
    (15.371152333763566, 63.18530105640507),
    (49.81237866677377, 21.05776862950868),
    (67.37007703424163, 10.997611137369724),
    (17.490488485148465, 18.333726549460167),
    (50.399823357292874, 23.02372232774114),
    (20.74404817793451, 58.732650981744975),
]

VELOCITIES_ENU_M_S = [
    (-2.137125055214323, -0.4620600917752036),
    (-0.5479016927022027, 1.1555985664457857),
    (-0.605111821947645, 0.5316167906481057),
    (-1.5212146864474505, -0.5795819177268564),
    (-0.06789931360627932, -0.1164885181104644),
    (0.0022387629986205583, -0.012807509496472845),
    (-2.2969054277884116, -0.0149857115692007),
    (0.8703053797580637, 1.2280673482654667),
    (-0.49071671581657444, 0.2587714722960552),
    (-2.6115314893408867, 0.028450059553116972),
    (-0.2205874241823018, 0.6076772301201749),
]

SWARMS = (
    SwarmParams("east", 1.0, 3.0, 0.5),
    SwarmParams("north", 1.0, 3.0, 0.6),
    SwarmParams("corner", 1.0, 3.0, 0.7),
)
COUNTS = (4, 3, 4)
PARAMS = AvoidanceParams(tau_s=1.0, dt_s=0.1, min_clearance_m=0.05)


def _split(flat) -> list[np.ndarray]:
    bounds = np.concatenate([[0], np.cumsum(COUNTS)])
    arr = np.asarray(flat, dtype=float)
    return [arr[bounds[s] : bounds[s + 1]] for s in range(len(COUNTS))]


def _step_clearance(pos: np.ndarray, vel: np.ndarray, radii: np.ndarray, dt_s: float) -> np.ndarray:
    return continuous_clearance_m(np.stack([pos, pos + vel * dt_s]), radii)[0]


def _check_floor_kept(pos: np.ndarray, vel: np.ndarray, radii: np.ndarray, floor_m: float, dt_s: float) -> None:
    i, j = pair_indices(len(pos))
    start = np.linalg.norm(pos[j] - pos[i], axis=1) - radii[i] - radii[j]
    during = _step_clearance(pos, vel, radii, dt_s)
    apart = start >= floor_m
    assert during[apart].min(initial=np.inf) >= floor_m - TOL_M
    assert np.all(during[~apart] >= start[~apart] - TOL_M)


@pytest.fixture(scope="module")
def field() -> tuple[ConvexArea, FreeSpace]:
    return ConvexArea.from_vertices(AREA_ENU_M), FreeSpace.from_vertices(OUTER_ENU_M, holes=HOLES_ENU_M)


def test_run98_step277_floor_holds_between_views_of_different_gains(field) -> None:
    area, free_space = field
    pos = np.array(POSITIONS_ENU_M)
    radii = np.ones(len(pos))
    floor = clearance_floor_m(SWARMS, PARAMS)
    assert floor == 0.05
    step = plan_step(
        _split(pos),
        _split(VELOCITIES_ENU_M_S),
        SWARMS,
        area,
        density=UniformDensity(),
        params=PARAMS,
        free_space=free_space,
    )
    flown = np.concatenate(step.velocities_enu_m_s)
    # north[2] (6) and corner[2] (9) start 0.0518 m apart; before the fix they flew to 0.0157 m.
    assert unsafe_pairs(pos, flown, radii, dt_s=PARAMS.dt_s, min_clearance_m=floor) == []
    _check_floor_kept(pos, flown, radii, floor, PARAMS.dt_s)
    gap_6_9 = _step_clearance(pos[[6, 9]], flown[[6, 9]], radii[[6, 9]], PARAMS.dt_s)[0]
    assert gap_6_9 >= floor - TOL_M
    # Every swarm's own planner (plan_for=[s], as in flight) commands what the joint step does,
    # and the reference path agrees.
    ref = plan_step(
        _split(pos),
        _split(VELOCITIES_ENU_M_S),
        SWARMS,
        area,
        density=UniformDensity(),
        params=PARAMS,
        free_space=free_space,
        fast=False,
    )
    for s in range(len(SWARMS)):
        own = plan_step(
            _split(pos),
            _split(VELOCITIES_ENU_M_S),
            SWARMS,
            area,
            density=UniformDensity(),
            params=PARAMS,
            free_space=free_space,
            plan_for=[s],
        )
        np.testing.assert_array_equal(own.velocities_enu_m_s[s], step.velocities_enu_m_s[s])
        np.testing.assert_allclose(ref.velocities_enu_m_s[s], step.velocities_enu_m_s[s], atol=1e-9, rtol=0)


def test_planner_groups_label_the_views() -> None:
    same = tuple(SwarmParams(f"s{k}", 1.0, 3.0, 0.5) for k in range(3))
    assert planner_groups(same, AvoidanceParams()) is None
    np.testing.assert_array_equal(planner_groups(SWARMS, AvoidanceParams()), [0, 1, 2])
    mixed = (SwarmParams("a", 1.0, 3.0, 0.5), SwarmParams("b", 1.0, 3.0, 0.7), SwarmParams("c", 1.0, 3.0, 0.5))
    np.testing.assert_array_equal(planner_groups(mixed, AvoidanceParams()), [0, 1, 0])
    # Every planner assuming the others' gain equal to its own and to everyone's: one view.
    assert planner_groups(same, AvoidanceParams(estimated_gain=0.5)) is None
    # An estimated gain that is nobody's own: each planner's view differs in its own swarm.
    np.testing.assert_array_equal(planner_groups(same, AvoidanceParams(estimated_gain=1.0)), [0, 1, 2])


def _scene(seed: int, n: int, radius_m: float, floor_m: float, speed_m_s: float):
    rng = np.random.default_rng(seed)
    pos: list[np.ndarray] = []
    box = 2.0 + 0.35 * n
    while len(pos) < n:
        p = rng.uniform(0.0, box, 2)
        if all(np.linalg.norm(p - q) >= 2.0 * radius_m for q in pos):  # some inside the floor
            pos.append(p)

    def vel() -> np.ndarray:
        angle = rng.uniform(0.0, 2.0 * np.pi, n)
        speed = speed_m_s * np.sqrt(rng.uniform(0.0, 1.0, n))
        return np.column_stack([speed * np.cos(angle), speed * np.sin(angle)])

    return np.array(pos), vel, rng


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 40),
    n_groups=st.integers(2, 4),
    floor_m=st.floats(0.0, 0.2),
    speed_m_s=st.floats(0.1, 8.0),
)
def test_independent_planners_keep_the_floor_whatever_they_estimate(
    seed: int, n: int, n_groups: int, floor_m: float, speed_m_s: float
) -> None:
    # Each group's planner passes its own estimate of everyone's velocities (all different) and
    # keeps only its own vehicles' results: the velocities flown together still keep the floor.
    pos, draw, rng = _scene(seed, n, 0.2, floor_m, speed_m_s)
    groups = rng.integers(0, n_groups, n)
    radii = np.full(n, 0.2)
    flown = np.zeros((n, 2))
    for g in range(n_groups):
        estimate = draw()
        res = safety_pass(pos, estimate, radii, dt_s=0.1, min_clearance_m=floor_m, groups=groups)
        ref = safety_pass(pos, estimate, radii, dt_s=0.1, min_clearance_m=floor_m, groups=groups, pairs="all")
        np.testing.assert_array_equal(res.velocities_enu_m_s, ref.velocities_enu_m_s)
        flown[groups == g] = res.velocities_enu_m_s[groups == g]
    _check_floor_kept(pos, flown, radii, floor_m, 0.1)


@pytest.mark.parametrize("seed", range(4))
def test_one_group_leaves_the_pass_unchanged(seed: int) -> None:
    pos, draw, _ = _scene(seed, 30, 0.2, 0.05, 4.0)
    vel = draw()
    a = safety_pass(pos, vel, np.full(30, 0.2), dt_s=0.1, min_clearance_m=0.05)
    b = safety_pass(pos, vel, np.full(30, 0.2), dt_s=0.1, min_clearance_m=0.05, groups=np.zeros(30, int))
    np.testing.assert_array_equal(a.velocities_enu_m_s, b.velocities_enu_m_s)
