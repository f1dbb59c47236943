"""The neighbour table (RVO2's limited neighbours) and the safe limits derived from the scene.

Tables are checked against a brute-force definition (others strictly within the distance,
nearest first, by the same squared distance); the limits by the invariant they promise (a
vehicle beyond the distance has an ORCA line that permits the whole max-speed disc) and by the
limited ORCA stage equalling the all-pairs one.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.area import ConvexArea
from planner.errors import PlannerInputError
from planner.fast_orca import orca_velocities_fast
from planner.neighbours import neighbour_limits, neighbour_table
from planner.orca import orca_halfplanes, solve_velocity


def brute_rows(pos: np.ndarray, dist: float) -> list[list[int]]:
    """Every vehicle's others with squared distance < dist^2, by (squared distance, index)."""
    rel = pos[None, :, :] - pos[:, None, :]
    d_sq = rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1]
    rows = []
    for i in range(len(pos)):
        others = [j for j in range(len(pos)) if j != i and d_sq[i, j] < dist * dist]
        rows.append(sorted(others, key=lambda j: (d_sq[i, j], j)))
    return rows


def check_table(table, pos, dist, k, *, exact_ties: bool) -> None:
    rows = brute_rows(pos, dist)
    width = max((len(r) for r in rows), default=0) if k is None else k
    assert table.indices.shape == (len(pos), width)
    rel = pos[None, :, :] - pos[:, None, :]
    d_sq = rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1]
    for i, want in enumerate(rows):
        got = table.indices[i]
        c = int(table.counts[i])
        assert c == min(len(want), width)
        assert np.all(got[c:] == -1) and np.all(got[:c] >= 0)
        assert table.saturated[i] == (len(want) > width)
        if exact_ties:
            assert got[:c].tolist() == want[:c]
        else:  # the same distances in the same order; ties may be ordered either way
            np.testing.assert_array_equal(d_sq[i, got[:c]], d_sq[i, want[:c]])
            assert set(got[:c].tolist()) - set(want) == set()


@settings(deadline=None, max_examples=60)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 60),
    dist=st.floats(0.05, 3.0),
    k=st.one_of(st.none(), st.integers(0, 15)),
    snap=st.booleans(),
)
def test_table_matches_brute_force(seed, n, dist, k, snap):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, 4.0, (n, 2))
    if snap:  # many equal distances and coincident vehicles
        pos = np.round(pos * 2.0) / 2.0
    grid = neighbour_table(pos, neighbour_dist_m=dist, max_neighbours=k)
    check_table(grid, pos, dist, k, exact_ties=True)
    tree = neighbour_table(pos, neighbour_dist_m=dist, max_neighbours=k, method="kdtree")
    check_table(tree, pos, dist, k, exact_ties=False)


def test_spread_out_scene_uses_bisection_and_agrees_with_the_tree():
    rng = np.random.default_rng(1)
    # Two clusters 1e5 m apart: far more grid cells than vehicles.
    pos = np.vstack([rng.uniform(0, 5, (200, 2)), 1.0e5 + rng.uniform(0, 5, (200, 2))])
    grid = neighbour_table(pos, neighbour_dist_m=1.0, max_neighbours=6)
    check_table(grid, pos, 1.0, 6, exact_ties=True)
    assert grid.saturated.any() and not grid.saturated.all()


def test_unlimited_table_is_never_saturated_and_as_wide_as_the_most_crowded_row():
    rng = np.random.default_rng(2)
    pos = rng.uniform(0, 10, (500, 2))
    table = neighbour_table(pos, neighbour_dist_m=1.5, max_neighbours=None)
    assert not table.saturated.any()
    assert table.counts.max() == table.indices.shape[1] > 5


def test_bad_table_inputs_are_rejected():
    pos = np.zeros((3, 2))
    for kwargs, message in (
        ({"neighbour_dist_m": 0.0, "max_neighbours": 2}, "neighbour_dist_m"),
        ({"neighbour_dist_m": 1.0, "max_neighbours": -1}, "max_neighbours"),
        ({"neighbour_dist_m": 1.0, "max_neighbours": 2.5}, "max_neighbours"),
        ({"neighbour_dist_m": 1.0, "max_neighbours": 2, "method": "brute"}, "method"),
    ):
        with pytest.raises(PlannerInputError, match=message):
            neighbour_table(pos, **kwargs)
    with pytest.raises(PlannerInputError, match="pos_enu_m"):
        neighbour_table(np.full((3, 2), np.nan), neighbour_dist_m=1.0, max_neighbours=2)
    empty = neighbour_table(np.zeros((0, 2)), neighbour_dist_m=1.0, max_neighbours=3)
    assert empty.indices.shape == (0, 3)


# ---------------------------------------------------------------- safe limits


def test_limits_follow_the_documented_formula():
    limits = neighbour_limits(np.array([0.2, 0.3]), np.array([1.0, 2.0]), tau_s=0.5, margin_m=0.0)
    # 2 r_max + tau ((V + W) / s + 2 W) with W = V = 2, s = 1/2.
    assert limits.neighbour_dist_m == pytest.approx(0.6 + 0.5 * (4.0 / 0.5 + 4.0))
    assert limits.contact_dist_m == pytest.approx(0.6 + 2.0 * 2.0 * 0.5)
    assert limits.neighbour_dist_m > limits.contact_dist_m
    assert limits.max_neighbours > 0
    full = neighbour_limits(0.2, 1.0, tau_s=1.0, min_responsibility=1.0, margin_m=0.0)
    assert full.neighbour_dist_m == pytest.approx(0.4 + 4.0)
    for kwargs, message in (
        ({"min_responsibility": 0.0}, "min_responsibility"),
        ({"min_responsibility": 1.5}, "min_responsibility"),
        ({"tau_s": 0.0}, "tau_s"),
        ({"margin_m": -1.0}, "margin_m"),
    ):
        with pytest.raises(PlannerInputError, match=message):
            neighbour_limits(0.2, 1.0, **{"tau_s": 1.0, **kwargs})


@settings(deadline=None, max_examples=200)
@given(
    seed=st.integers(0, 2**32 - 1),
    share=st.floats(0.05, 1.0),
    tau=st.floats(0.05, 5.0),
    beyond=st.floats(0.0, 2.0),
)
def test_a_vehicle_beyond_the_limit_has_a_line_that_permits_the_whole_disc(seed, share, tau, beyond):
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.05, 1.0, 2)
    v_max = rng.uniform(0.0, 3.0, 2)
    limits = neighbour_limits(r, v_max, tau_s=tau, min_responsibility=share, margin_m=0.0)
    direction = rng.normal(size=2)
    rel = direction / np.linalg.norm(direction) * (limits.neighbour_dist_m + beyond)
    # Reference velocities anywhere within each vehicle's speed limit.
    vel = [
        v_max[i] * np.sqrt(rng.uniform()) * np.array([np.cos(a), np.sin(a)])
        for i, a in enumerate(rng.uniform(0, 2 * np.pi, 2))
    ]
    line = orca_halfplanes(
        np.zeros(2), vel[0], r[0], rel[None], vel[1][None], r[1], tau_s=tau, dt_s=0.1, responsibility=share
    )
    p, d = line.points[0], line.directions[0]
    # The largest violation over |v| <= V is det(d, p) + V.
    assert d[0] * p[1] - d[1] * p[0] + v_max[0] <= 1e-9


def test_a_vehicle_beyond_contact_but_within_the_limit_can_change_the_velocity():
    """The module docstring's example: the RVO2-style contact distance is not enough."""
    r, v, tau = 0.2, 1.0, 1.0
    limits = neighbour_limits(r, v, tau_s=tau)
    d = 2 * r + 3 * v * tau
    assert limits.contact_dist_m < d < limits.neighbour_dist_m
    other_pos, other_vel = np.array([[d, 0.0]]), np.array([[-v, 0.0]])
    line = orca_halfplanes([0, 0], [-v, 0], r, other_pos, other_vel, r, tau_s=tau, dt_s=0.1)
    alone = solve_velocity(line.__class__.empty(), [v, 0.0], v).velocity_enu_m_s
    with_j = solve_velocity(line, [v, 0.0], v).velocity_enu_m_s
    np.testing.assert_allclose(alone, [v, 0.0])
    np.testing.assert_allclose(with_j, [v / 2, 0.0], atol=1e-12)


@pytest.mark.parametrize("reference", ["preferred", "current"])
def test_limited_stage_equals_all_pairs_on_a_dense_scene(reference):
    rng = np.random.default_rng(3)
    n, r, v_max, tau, dt = 600, 0.2, 1.0, 1.0, 0.1
    pentagon = np.array([(1.0, 0.0), (6.0, 0.0), (8.0, 5.0), (5.0, 8.0), (0.0, 4.0)])
    area = ConvexArea.from_vertices(pentagon * 5.0)
    pos = rng.uniform(0, 40, (4 * n, 2))
    pos = pos[np.all(pos @ area.edge_normals.T <= area.edge_offsets, axis=1)][:n]
    ang = rng.uniform(0, 2 * np.pi, (2, n))
    speed = v_max * np.sqrt(rng.uniform(size=(2, n)))  # uniform in the max-speed disc
    pref = speed[0, :, None] * np.column_stack([np.cos(ang[0]), np.sin(ang[0])])
    current = speed[1, :, None] * np.column_stack([np.cos(ang[1]), np.sin(ang[1])])
    vel_ref = pref if reference == "preferred" else current
    swarm_of = rng.integers(0, 3, n)
    limits = neighbour_limits(r, v_max, tau_s=tau, min_responsibility=0.5)
    limited = neighbour_table(pos, neighbour_dist_m=limits.neighbour_dist_m, max_neighbours=None)
    # All pairs, in the same order RVO2 uses (increasing distance, ties by index).
    everyone = neighbour_table(pos, neighbour_dist_m=1e6, max_neighbours=n - 1)
    assert limited.indices.shape[1] < everyone.indices.shape[1] // 4

    def run(table):
        share = np.where(swarm_of[np.maximum(table, 0)] == swarm_of[:, None], 0.5, 0.8)
        return orca_velocities_fast(
            pos,
            vel_ref,
            pref_enu_m_s=pref,
            radius_m=r,
            max_speed_m_s=v_max,
            neighbours=table,
            tau_s=tau,
            dt_s=dt,
            responsibility=share,
            edge_normals=area.edge_normals,
            edge_offsets=area.edge_offsets,
        )

    a, b = run(limited.indices), run(everyone.indices)
    np.testing.assert_allclose(a.velocities_enu_m_s, b.velocities_enu_m_s, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(a.feasible, b.feasible)
    assert 0 < np.sum(~b.feasible) < n, "the scene should mix feasible and fallback vehicles"
    # RVO2's usual contact distance drops lines that matter.
    contact = neighbour_table(pos, neighbour_dist_m=limits.contact_dist_m, max_neighbours=None)
    c = run(contact.indices)
    assert np.abs(c.velocities_enu_m_s - b.velocities_enu_m_s).max() > 1e-3
