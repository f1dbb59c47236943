"""ORCA half-planes and the area boundary: RVO2's named geometric cases and ORCA's guarantees.

The guarantees are checked against an independent definition of the truncated velocity
obstacle, `VO^tau_{A|B} = {v | exists t in [0, tau]: |t v - (p_B - p_A)| < r_A + r_B}`,
not against the construction itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planner.errors import PlannerInputError
from planner.orca import (
    FEASIBILITY_TOL,
    HalfPlanes,
    boundary_halfplanes,
    orca_halfplanes,
    orca_halfplanes_batch,
    solve_velocity,
)
from planner.reference import orca_halfplanes_reference

R = 0.5  # agent radius in the named cases, m


def closest_approach_m(rel_pos: np.ndarray, rel_vel: np.ndarray, horizon_s: float) -> float:
    """min over t in [0, horizon] of |rel_pos - t rel_vel| (B relative to A, A moving rel_vel)."""
    speed_sq = float(rel_vel @ rel_vel)
    t = 0.0 if speed_sq == 0.0 else min(max(float(rel_vel @ rel_pos) / speed_sq, 0.0), horizon_s)
    return float(np.hypot(*(rel_pos - t * rel_vel)))


def pair_lines(pos_a, vel_a, pos_b, vel_b, *, radius=R, tau=2.0, dt=0.1, share=0.5):
    """A's and B's half-plane for each other (B's from its own point of view)."""
    pos_a, vel_a, pos_b, vel_b = map(np.asarray, (pos_a, vel_a, pos_b, vel_b))
    line_a = orca_halfplanes(
        pos_a, vel_a, radius, pos_b[None], vel_b[None], radius, tau_s=tau, dt_s=dt, responsibility=share
    )
    line_b = orca_halfplanes(
        pos_b, vel_b, radius, pos_a[None], vel_a[None], radius, tau_s=tau, dt_s=dt, responsibility=share
    )
    return line_a, line_b


def permitted_samples(line: HalfPlanes, rng: np.random.Generator, n: int = 40) -> np.ndarray:
    """(n, 2) velocities permitted by a single line: on it and up to 2 m/s into its side."""
    p, d = line.points[0], line.directions[0]
    inward = np.array([-d[1], d[0]])
    t = rng.uniform(-3.0, 3.0, n)
    depth = np.where(rng.random(n) < 0.3, 0.0, rng.uniform(0.0, 2.0, n))
    return p + t[:, None] * d + depth[:, None] * inward


# ---------------------------------------------------------------- named ORCA cases


def test_head_on_both_agents_swerve_to_their_own_right_and_miss():
    pos_a, vel_a, pos_b, vel_b = [0.0, 0.0], [1.0, 0.0], [4.0, 0.0], [-1.0, 0.0]
    line_a, line_b = pair_lines(pos_a, vel_a, pos_b, vel_b, tau=5.0)
    # Both are on a collision course: each forbids its own current velocity.
    assert line_a.violations(vel_a)[0] > 0 and line_b.violations(vel_b)[0] > 0
    new_a = solve_velocity(line_a, vel_a, 2.0).velocity_enu_m_s
    new_b = solve_velocity(line_b, vel_b, 2.0).velocity_enu_m_s
    # The exactly symmetric case takes RVO2's right leg in both frames, like road traffic.
    assert new_a[1] < 0.0 < new_b[1]
    miss = closest_approach_m(np.subtract(pos_b, pos_a), new_a - new_b, 5.0)
    assert miss >= 2 * R - 1e-9


def test_overtaking_agent_yields_and_the_slower_one_keeps_clear():
    pos_a, vel_a, pos_b, vel_b = [0.0, 0.0], [2.0, 0.0], [2.0, 0.1], [1.0, 0.0]
    line_a, line_b = pair_lines(pos_a, vel_a, pos_b, vel_b, tau=4.0)
    new_a = solve_velocity(line_a, vel_a, 2.0).velocity_enu_m_s
    new_b = solve_velocity(line_b, vel_b, 2.0).velocity_enu_m_s
    assert not np.allclose(new_a, vel_a)
    miss = closest_approach_m(np.subtract(pos_b, pos_a), new_a - new_b, 4.0)
    assert miss >= 2 * R - 1e-9


def test_already_overlapping_uses_the_time_step_and_separates_within_one_step():
    pos_a, vel_a, pos_b, vel_b = [0.0, 0.0], [0.3, 0.0], [0.8, 0.1], [-0.2, 0.0]  # 0.806 < 1.0
    dt = 0.25
    line_a, line_b = pair_lines(pos_a, vel_a, pos_b, vel_b, tau=3.0, dt=dt)
    # tau plays no part once overlapping; dt does.
    other_tau, _ = pair_lines(pos_a, vel_a, pos_b, vel_b, tau=7.0, dt=dt)
    other_dt, _ = pair_lines(pos_a, vel_a, pos_b, vel_b, tau=3.0, dt=0.5)
    assert np.allclose(other_tau.points, line_a.points) and np.allclose(other_tau.directions, line_a.directions)
    assert not np.allclose(other_dt.points, line_a.points)
    new_a = solve_velocity(line_a, vel_a, 5.0).velocity_enu_m_s
    new_b = solve_velocity(line_b, vel_b, 5.0).velocity_enu_m_s
    gap_after = np.hypot(*(np.subtract(pos_b, pos_a) + dt * (new_b - new_a)))
    assert gap_after >= 2 * R - 1e-9


def test_collision_exactly_at_tau_puts_the_current_velocity_on_the_line():
    # Gap 1 m closing at 0.5 m/s: contact exactly at tau = 2 s, on the cut-off circle.
    line_a, _ = pair_lines([0.0, 0.0], [0.25, 0.0], [2.0, 0.0], [-0.25, 0.0], tau=2.0)
    assert line_a.violations([0.25, 0.0])[0] == pytest.approx(0.0, abs=1e-12)


def test_centres_meeting_exactly_at_tau_is_finite_and_takes_the_right_leg():
    # rel_vel = rel_pos / tau: w = 0, RVO2's legs branch (right leg), |u| = r / tau.
    tau = 2.0
    line_a, _ = pair_lines([0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 0.0], tau=tau)
    assert np.all(np.isfinite(line_a.points)) and np.all(np.isfinite(line_a.directions))
    assert line_a.violations([1.0, 0.0])[0] == pytest.approx(0.5 * (2 * R) / tau)
    assert line_a.directions[0][1] > 0.0  # right leg of a cone opening east points north-east


def test_zero_relative_velocity_permits_the_current_velocity_with_room():
    d = 3.0
    tau = 2.0
    line_a, _ = pair_lines([0.0, 0.0], [0.4, 0.2], [d, 0.0], [0.4, 0.2], tau=tau)
    # Cut-off circle case, |u| = (d - r) / tau, and v_A is on the permitted side by half of it.
    assert line_a.violations([0.4, 0.2])[0] == pytest.approx(-0.5 * (d - 2 * R) / tau)


def test_coincident_agents_give_finite_lines():
    for vel_b in ([0.0, 0.0], [0.5, 0.0]):
        line_a, line_b = pair_lines([1.0, 1.0], [0.0, 0.0], [1.0, 1.0], vel_b)
        for line in (line_a, line_b):
            assert np.all(np.isfinite(line.points)) and np.all(np.isfinite(line.directions))
            res = solve_velocity(line, [0.0, 0.0], 1.0)
            assert np.all(np.isfinite(res.velocity_enu_m_s))


def test_overlap_with_relative_velocity_at_the_disc_centre_pushes_apart_reciprocally():
    # rel_vel = rel_pos / dt exactly: RVO2 would divide by zero.
    dt = 0.1
    pos_a, pos_b = np.array([0.0, 0.0]), np.array([0.6, 0.0])
    vel_a, vel_b = np.array([3.0, 0.0]), np.array([-3.0, 0.0])
    line_a, line_b = pair_lines(pos_a, vel_a, pos_b, vel_b, dt=dt)
    assert np.allclose(line_a.directions, -line_b.directions)
    new_a = solve_velocity(line_a, vel_a, 10.0).velocity_enu_m_s
    new_b = solve_velocity(line_b, vel_b, 10.0).velocity_enu_m_s
    assert np.hypot(*(pos_b - pos_a + dt * (new_b - new_a))) >= 2 * R - 1e-9


def test_full_responsibility_takes_the_whole_correction():
    half, _ = pair_lines([0.0, 0.0], [1.0, 0.0], [4.0, 0.3], [-1.0, 0.0], share=0.5)
    full, _ = pair_lines([0.0, 0.0], [1.0, 0.0], [4.0, 0.3], [-1.0, 0.0], share=1.0)
    assert np.allclose(half.directions, full.directions)
    assert full.violations([1.0, 0.0])[0] == pytest.approx(2 * half.violations([1.0, 0.0])[0])


def test_no_others_gives_no_lines():
    hp = orca_halfplanes([0.0, 0.0], [1.0, 0.0], R, np.zeros((0, 2)), np.zeros((0, 2)), R, tau_s=1.0, dt_s=0.1)
    assert len(hp) == 0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"pos_enu_m": [0.0, 0.0, 0.0]}, "pos_enu_m"),
        ({"vel_ref_enu_m_s": [math.nan, 0.0]}, "vel_ref_enu_m_s"),
        ({"radius_m": 0.0}, "radius_m"),
        ({"other_pos_enu_m": [1.0, 2.0]}, "other_pos_enu_m"),
        ({"other_vel_ref_enu_m_s": [[0.0, 0.0], [1.0, 1.0]]}, "other_vel_ref_enu_m_s"),
        ({"other_radius_m": -0.1}, "other_radius_m"),
        ({"other_radius_m": [0.1, 0.2]}, "other_radius_m"),
        ({"tau_s": 0.0}, "tau_s"),
        ({"dt_s": -1.0}, "dt_s"),
        ({"responsibility": 1.5}, "responsibility"),
    ],
)
def test_orca_rejects_bad_input_naming_the_argument(kwargs, field):
    args = {
        "pos_enu_m": [0.0, 0.0],
        "vel_ref_enu_m_s": [1.0, 0.0],
        "radius_m": R,
        "other_pos_enu_m": [[3.0, 0.0]],
        "other_vel_ref_enu_m_s": [[0.0, 0.0]],
        "other_radius_m": R,
        "tau_s": 1.0,
        "dt_s": 0.1,
        "responsibility": 0.5,
    }
    args.update(kwargs)
    positional = [
        args.pop(k)
        for k in (
            "pos_enu_m",
            "vel_ref_enu_m_s",
            "radius_m",
            "other_pos_enu_m",
            "other_vel_ref_enu_m_s",
            "other_radius_m",
        )
    ]
    with pytest.raises(PlannerInputError, match=field):
        orca_halfplanes(*positional, **args)


# ---------------------------------------------------------------- ORCA properties

coord = st.floats(-5.0, 5.0, allow_nan=False)
vel = st.floats(-2.0, 2.0, allow_nan=False)


@st.composite
def pair(draw, *, overlapping: bool):
    """Two agents, placed overlapping or apart by construction (no filtering)."""
    pos_a = np.array([draw(coord), draw(coord)])
    r_a, r_b = draw(st.floats(0.1, 1.0)), draw(st.floats(0.1, 1.0))
    if overlapping:
        dist = (r_a + r_b) * draw(st.floats(0.01, 0.999))
    else:
        dist = (r_a + r_b) * draw(st.floats(1.001, 8.0))
    bearing = draw(st.floats(0.0, 2 * math.pi))
    pos_b = pos_a + dist * np.array([math.cos(bearing), math.sin(bearing)])
    vel_a = np.array([draw(vel), draw(vel)])
    vel_b = np.array([draw(vel), draw(vel)])
    tau = draw(st.floats(0.2, 10.0))
    dt = draw(st.floats(0.01, 0.5))
    return pos_a, vel_a, r_a, pos_b, vel_b, r_b, tau, dt


@settings(deadline=None, max_examples=200)
@given(pair(overlapping=False), st.integers(0, 2**32 - 1))
def test_any_velocity_of_a_full_responsibility_half_plane_avoids_collision_within_tau(case, seed):
    pos_a, vel_a, r_a, pos_b, vel_b, r_b, tau, dt = case
    line = orca_halfplanes(pos_a, vel_a, r_a, pos_b[None], vel_b[None], r_b, tau_s=tau, dt_s=dt, responsibility=1.0)
    for v in permitted_samples(line, np.random.default_rng(seed)):
        miss = closest_approach_m(pos_b - pos_a, v - vel_b, tau)
        assert miss >= (r_a + r_b) * (1 - 1e-9)


@settings(deadline=None, max_examples=200)
@given(pair(overlapping=False), st.integers(0, 2**32 - 1))
def test_reciprocal_half_planes_avoid_collision_within_tau(case, seed):
    pos_a, vel_a, r_a, pos_b, vel_b, r_b, tau, dt = case
    line_a = orca_halfplanes(pos_a, vel_a, r_a, pos_b[None], vel_b[None], r_b, tau_s=tau, dt_s=dt)
    line_b = orca_halfplanes(pos_b, vel_b, r_b, pos_a[None], vel_a[None], r_a, tau_s=tau, dt_s=dt)
    rng = np.random.default_rng(seed)
    for v_a, v_b in zip(permitted_samples(line_a, rng), permitted_samples(line_b, rng)):
        miss = closest_approach_m(pos_b - pos_a, v_a - v_b, tau)
        assert miss >= (r_a + r_b) * (1 - 1e-9)


@settings(deadline=None, max_examples=200)
@given(pair(overlapping=False))
def test_current_velocity_is_forbidden_exactly_when_inside_the_velocity_obstacle(case):
    pos_a, vel_a, r_a, pos_b, vel_b, r_b, tau, dt = case
    line = orca_halfplanes(pos_a, vel_a, r_a, pos_b[None], vel_b[None], r_b, tau_s=tau, dt_s=dt)
    miss = closest_approach_m(pos_b - pos_a, vel_a - vel_b, tau)
    assume(abs(miss - (r_a + r_b)) > 1e-6)  # off the VO's boundary
    inside_vo = miss < r_a + r_b
    assert (line.violations(vel_a)[0] > 0.0) == inside_vo


@settings(deadline=None, max_examples=150)
@given(pair(overlapping=True), st.integers(0, 2**32 - 1))
def test_overlapping_reciprocal_half_planes_separate_within_one_step(case, seed):
    pos_a, vel_a, r_a, pos_b, vel_b, r_b, tau, dt = case
    line_a = orca_halfplanes(pos_a, vel_a, r_a, pos_b[None], vel_b[None], r_b, tau_s=tau, dt_s=dt)
    line_b = orca_halfplanes(pos_b, vel_b, r_b, pos_a[None], vel_a[None], r_a, tau_s=tau, dt_s=dt)
    rng = np.random.default_rng(seed)
    for v_a, v_b in zip(permitted_samples(line_a, rng), permitted_samples(line_b, rng)):
        gap = np.hypot(*(pos_b - pos_a + dt * (v_b - v_a)))
        assert gap >= (r_a + r_b) * (1 - 1e-9)


@settings(deadline=None, max_examples=100)
@given(st.integers(0, 2**32 - 1), st.integers(0, 40))
def test_vectorised_construction_equals_the_per_agent_reference(seed, m):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-3, 3, 2)
    others = rng.uniform(-3, 3, (m, 2))
    v = rng.uniform(-2, 2, 2)
    other_v = rng.uniform(-2, 2, (m, 2))
    if m >= 3:
        others[0] = pos + rng.uniform(-0.3, 0.3, 2)  # an overlap
        others[1] = pos + 2.0 * rng.uniform(-1, 1, 2)
        others[2] = pos  # coincident with the same velocity: the degenerate overlap
        other_v[2] = v
    radii = rng.uniform(0.1, 0.6, m)
    shares = rng.uniform(0.0, 1.0, m)
    kwargs = {"tau_s": float(rng.uniform(0.2, 5)), "dt_s": float(rng.uniform(0.02, 0.5)), "responsibility": shares}
    fast = orca_halfplanes(pos, v, 0.4, others, other_v, radii, **kwargs)
    slow = orca_halfplanes_reference(pos, v, 0.4, others, other_v, radii, **kwargs)
    assert np.allclose(fast.points, slow.points, rtol=0, atol=1e-12)
    assert np.allclose(fast.directions, slow.directions, rtol=0, atol=1e-12)


@settings(deadline=None, max_examples=40)
@given(st.integers(0, 2**32 - 1), st.integers(1, 25), st.integers(0, 24))
def test_batch_construction_equals_one_call_per_agent(seed, n, k_max):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-3, 3, (n, 2))
    if n >= 3:
        pos[1] = pos[0] + 0.05  # overlapping
        pos[2] = pos[0]  # coincident
    vel = rng.uniform(-1, 1, (n, 2))
    radii = rng.uniform(0.1, 0.5, n)
    k = min(k_max, n - 1)
    rows = []
    for i in range(n):
        others = rng.permutation([j for j in range(n) if j != i])[: rng.integers(0, k + 1)]
        rows.append(np.concatenate([others, np.full(k - len(others), -1)]))
    neighbours = np.array(rows, dtype=int).reshape(n, k)
    share = rng.uniform(0, 1, (n, k))
    batch = orca_halfplanes_batch(pos, vel, radii, neighbours, tau_s=1.5, dt_s=0.1, responsibility=share)
    for i in range(n):
        row = neighbours[i][neighbours[i] >= 0]
        one = orca_halfplanes(
            pos[i],
            vel[i],
            radii[i],
            pos[row].reshape(-1, 2),
            vel[row].reshape(-1, 2),
            radii[row],
            tau_s=1.5,
            dt_s=0.1,
            responsibility=share[i, : len(row)],
        )
        mine = batch.for_agent(i)
        assert np.array_equal(mine.points, one.points) and np.array_equal(mine.directions, one.directions)


@pytest.mark.parametrize(
    ("neighbours", "match"),
    [
        ([[1], [1]], "lists itself"),
        ([[-1, 1], [0, -1]], "padding"),
        ([[2], [0]], "indices"),
        ([[1.0], [0.0]], "integer"),
        ([[1]], "shape"),
    ],
)
def test_batch_rejects_bad_neighbour_lists(neighbours, match):
    with pytest.raises(PlannerInputError, match=match):
        orca_halfplanes_batch([[0.0, 0.0], [3.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]], R, neighbours, tau_s=1.0, dt_s=0.1)


def test_circle_swap_with_standard_orca_keeps_every_pair_apart():
    # RVO2's Circle example, scaled down: n agents cross to the antipodal point. An exactly
    # symmetric ring deadlocks in the middle, in pyrvo as here (every agent yields the same
    # way); like RVO2's Blocks example, a small seeded perturbation of the preferred
    # velocities breaks the symmetry.
    n, ring_m, dt, tau, max_speed = 12, 6.0, 0.1, 2.0, 1.0
    rng = np.random.default_rng(3)
    angles = 2 * math.pi * np.arange(n) / n
    pos = ring_m * np.column_stack([np.cos(angles), np.sin(angles)])
    goals = -pos
    velocity = np.zeros((n, 2))
    closest_m = math.inf
    infeasible = 0
    for _ in range(800):
        to_goal = goals - pos
        dist = np.hypot(to_goal[:, 0], to_goal[:, 1])
        pref = to_goal * (np.minimum(dist, max_speed) / np.maximum(dist, 1e-12))[:, None]
        jitter_angle = rng.uniform(0.0, 2 * math.pi, n)
        pref += 0.1 * rng.uniform(0.0, 1.0, n)[:, None] * np.column_stack([np.cos(jitter_angle), np.sin(jitter_angle)])
        new = np.empty_like(velocity)
        for i in range(n):
            others = np.arange(n) != i
            hp = orca_halfplanes(pos[i], velocity[i], R, pos[others], velocity[others], R, tau_s=tau, dt_s=dt)
            res = solve_velocity(hp, pref[i], max_speed)
            infeasible += not res.feasible
            new[i] = res.velocity_enu_m_s
        velocity = new
        pos = pos + dt * velocity
        gaps = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
        closest_m = min(closest_m, float(gaps[~np.eye(n, dtype=bool)].min()))
    remaining = np.hypot(*(pos - goals).T)
    assert np.mean(remaining < 0.5) >= 0.75  # the crowd got through the middle
    if infeasible == 0:
        assert closest_m >= 2 * R - 1e-9
    else:
        assert closest_m >= 2 * R * 0.99  # the fallback may graze, never pass through


# ---------------------------------------------------------------- boundary


def polygon_edges(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals and offsets of a CCW convex polygon (inside: n·p <= offset)."""
    edges = np.roll(vertices, -1, axis=0) - vertices
    normals = np.column_stack([edges[:, 1], -edges[:, 0]])
    normals /= np.hypot(normals[:, 0], normals[:, 1])[:, None]
    return normals, np.einsum("ij,ij->i", normals, vertices)


PENTAGON = np.array([[1.0, 0.0], [6.0, 0.0], [8.0, 5.0], [5.0, 8.0], [0.0, 4.0]])  # the paper's area
SLIVER = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 1.5]])  # an 8.5 degree corner at the origin


def test_boundary_inside_permits_any_step_that_stays_inside():
    normals, offsets = polygon_edges(PENTAGON)
    hp = boundary_halfplanes([4.0, 4.0], normals, offsets, dt_s=0.1, max_speed_m_s=1.0)
    assert len(hp) == 5
    res = solve_velocity(hp, [0.7, -0.7], 1.0, n_hard=5)
    assert res.feasible and np.allclose(res.velocity_enu_m_s, [0.7, -0.7])


def test_boundary_on_the_edge_forbids_any_outward_component():
    normals, offsets = polygon_edges(PENTAGON)
    pos = np.array([3.0, 0.0])  # on the south edge
    hp = boundary_halfplanes(pos, normals, offsets, dt_s=0.1, max_speed_m_s=1.0)
    res = solve_velocity(hp, [0.3, -1.0], 1.0, n_hard=len(hp))
    assert res.feasible
    assert res.velocity_enu_m_s[1] >= -1e-12
    assert res.velocity_enu_m_s[0] == pytest.approx(0.3)


def test_boundary_with_margin_keeps_the_centre_that_far_inside():
    normals, offsets = polygon_edges(PENTAGON)
    pos = np.array([3.0, 0.5])
    hp = boundary_halfplanes(pos, normals, offsets, dt_s=0.5, max_speed_m_s=1.0, margin_m=0.3)
    v = solve_velocity(hp, [0.0, -1.0], 1.0, n_hard=len(hp)).velocity_enu_m_s
    assert (pos + 0.5 * v)[1] == pytest.approx(0.3)


def test_boundary_slightly_outside_returns_within_one_step():
    normals, offsets = polygon_edges(PENTAGON)
    pos = np.array([3.0, -0.02])  # 2 cm outside: telemetry noise
    hp = boundary_halfplanes(pos, normals, offsets, dt_s=0.1, max_speed_m_s=1.0)
    res = solve_velocity(hp, [0.0, -1.0], 1.0, n_hard=len(hp))
    assert res.feasible
    assert np.all(normals @ (pos + 0.1 * res.velocity_enu_m_s) <= offsets + 1e-9)


def test_boundary_far_outside_an_acute_corner_stays_feasible_and_heads_back():
    normals, offsets = polygon_edges(SLIVER)
    pos = np.array([-3.0, -0.1])  # outside both edges of the sharp corner
    violated = normals @ pos > offsets
    assert violated.sum() == 2
    for pref in ([0.0, 0.0], [-1.0, -1.0], [1.0, 0.1]):
        hp = boundary_halfplanes(pos, normals, offsets, dt_s=0.1, max_speed_m_s=1.0)
        res = solve_velocity(hp, pref, 1.0, n_hard=len(hp))
        assert res.feasible
        assert np.all(normals[violated] @ res.velocity_enu_m_s < 0.0)


def test_boundary_with_max_speed_zero_outside_is_still_feasible():
    normals, offsets = polygon_edges(PENTAGON)
    hp = boundary_halfplanes([3.0, -1.0], normals, offsets, dt_s=0.1, max_speed_m_s=0.0)
    res = solve_velocity(hp, [1.0, 1.0], 0.0, n_hard=len(hp))
    assert res.feasible and np.array_equal(res.velocity_enu_m_s, [0.0, 0.0])


def test_boundary_margin_that_empties_the_area_is_an_input_error():
    normals, offsets = polygon_edges(SLIVER)
    with pytest.raises(PlannerInputError, match="margin_m"):
        boundary_halfplanes([5.0, 0.3], normals, offsets, dt_s=0.1, max_speed_m_s=1.0, margin_m=2.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"pos_enu_m": [1.0]}, "pos_enu_m"),
        ({"edge_normals": [[2.0, 0.0]]}, "edge_normals"),
        ({"edge_offsets": [1.0, 2.0]}, "edge_offsets"),
        ({"dt_s": 0.0}, "dt_s"),
        ({"max_speed_m_s": -1.0}, "max_speed_m_s"),
        ({"margin_m": -0.1}, "margin_m"),
        ({"return_speed_fraction": 1.0}, "return_speed_fraction"),
    ],
)
def test_boundary_rejects_bad_input_naming_the_argument(kwargs, field):
    args = {
        "pos_enu_m": [0.0, 0.0],
        "edge_normals": [[1.0, 0.0]],
        "edge_offsets": [1.0],
        "dt_s": 0.1,
        "max_speed_m_s": 1.0,
    }
    args.update(kwargs)
    with pytest.raises(PlannerInputError, match=field):
        boundary_halfplanes(args.pop("pos_enu_m"), args.pop("edge_normals"), args.pop("edge_offsets"), **args)


@st.composite
def convex_polygon(draw):
    """A random convex polygon: sorted angles on a wobbly circle, hulled."""
    from scipy.spatial import ConvexHull

    k = draw(st.integers(3, 9))
    angles = np.sort(np.array([draw(st.floats(0.0, 2 * math.pi)) for _ in range(k)]))
    radii = np.array([draw(st.floats(1.0, 5.0)) for _ in range(k)])
    pts = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
    try:
        hull = ConvexHull(pts)
    except Exception:
        assume(False)
    vertices = pts[hull.vertices]  # CCW
    normals, offsets = polygon_edges(vertices)
    assume(np.all(offsets > 0.05))  # the origin well inside
    return normals, offsets


@settings(deadline=None, max_examples=150)
@given(
    convex_polygon(),
    st.floats(-1.2, 1.2),
    st.floats(-1.2, 1.2),
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.just(0.0) | st.floats(0.01, 2.0),
    st.floats(0.02, 0.5),
)
def test_boundary_lines_are_always_feasible_and_never_lose_ground(poly, fx, fy, pe, pn, max_speed, dt):
    normals, offsets = poly
    # A position anywhere from deep inside to outside the polygon.
    pos = np.array([fx, fy]) * float(np.max(offsets)) * 1.5
    hp = boundary_halfplanes(pos, normals, offsets, dt_s=dt, max_speed_m_s=max_speed)
    res = solve_velocity(hp, [pe, pn], max_speed, n_hard=len(hp))
    assert res.feasible
    v = res.velocity_enu_m_s
    after = normals @ (pos + dt * v) - offsets
    before = normals @ pos - offsets
    tol = FEASIBILITY_TOL * max(1.0, max_speed, float(np.max(np.abs(hp.points)))) * dt
    if np.all(before <= 0):
        assert np.all(after <= tol)  # stays inside
    else:
        # Every edge it is outside of gets no worse, and is strictly improved when it may move.
        assert np.all(after[before > 0] <= before[before > 0] + tol)
        if max_speed > 0:
            assert np.all(after[before > 0] < before[before > 0])
