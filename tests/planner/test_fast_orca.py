"""The compiled ORCA stage equals the reference path, vehicle by vehicle, to 1e-9.

The reference is `orca_halfplanes` + `boundary_halfplanes` + `solve_velocity`, called once per
vehicle with the same neighbour rows; every scene below checks velocities, the feasible flag and
the max violation, and that the scene really exercises the case it names (overlaps, the
linearProgram3 fallback, vehicles outside the area, max speed 0, empty rows).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from planner.area import ConvexArea
from planner.errors import PlannerInputError
from planner.fast_orca import FastOrcaResult, orca_velocities_fast, pair_responsibility
from planner.orca import HalfPlanes, boundary_halfplanes, orca_halfplanes, solve_velocity

AGREE = 1e-9
PENTAGON = np.array([(1.0, 0.0), (6.0, 0.0), (8.0, 5.0), (5.0, 8.0), (0.0, 4.0)])


def knn_table(pos: np.ndarray, k: int) -> np.ndarray:
    """(n, k) the k nearest others of each vehicle, nearest first, -1 where fewer exist."""
    n = len(pos)
    if n == 0 or k == 0:
        return np.zeros((n, k), dtype=np.int64)
    q = min(k + 1, n)
    _, idx = cKDTree(pos).query(pos, k=q)
    idx = np.asarray(idx).reshape(n, q)
    rows = np.full((n, k), -1, dtype=np.int64)
    for i in range(n):
        others = [j for j in idx[i] if j != i][:k]
        rows[i, : len(others)] = others
    return rows


def reference(pos, vel, pref, radius, max_speed, nb, *, tau, dt, share, area=None, margin=0.0, fraction=0.5):
    """Per-vehicle reference: (velocities (n, 2), feasible (n,), max violation (n,))."""
    n = len(pos)
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    max_speed = np.broadcast_to(np.asarray(max_speed, dtype=float), (n,))
    share = np.broadcast_to(np.asarray(share, dtype=float), nb.shape)
    out_v, out_f, out_m = np.empty((n, 2)), np.empty(n, dtype=bool), np.empty(n)
    for i in range(n):
        parts, n_hard = [], 0
        if area is not None:
            hard = boundary_halfplanes(
                pos[i],
                area.edge_normals,
                area.edge_offsets,
                dt_s=dt,
                max_speed_m_s=float(max_speed[i]),
                margin_m=margin,
                return_speed_fraction=fraction,
            )
            parts.append(hard)
            n_hard = len(hard)
        c = int(np.sum(nb[i] >= 0))
        row = nb[i, :c]
        parts.append(
            orca_halfplanes(
                pos[i],
                vel[i],
                float(radius[i]),
                pos[row].reshape(-1, 2),
                vel[row].reshape(-1, 2),
                radius[row],
                tau_s=tau,
                dt_s=dt,
                responsibility=share[i, :c],
            )
        )
        res = solve_velocity(HalfPlanes.concatenate(*parts), pref[i], float(max_speed[i]), n_hard=n_hard)
        out_v[i], out_f[i], out_m[i] = res.velocity_enu_m_s, res.feasible, res.max_violation_m_s
    return out_v, out_f, out_m


def fast(
    pos, vel, pref, radius, max_speed, nb, *, tau, dt, share, area=None, margin=0.0, fraction=0.5
) -> FastOrcaResult:
    edges = {} if area is None else {"edge_normals": area.edge_normals, "edge_offsets": area.edge_offsets}
    return orca_velocities_fast(
        pos,
        vel,
        pref_enu_m_s=pref,
        radius_m=radius,
        max_speed_m_s=max_speed,
        neighbours=nb,
        tau_s=tau,
        dt_s=dt,
        responsibility=share,
        margin_m=margin,
        return_speed_fraction=fraction,
        **edges,
    )


def assert_agree(args: tuple, **kw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ref_v, ref_f, ref_m = reference(*args, **kw)
    got = fast(*args, **kw)
    np.testing.assert_array_equal(got.feasible, ref_f)
    np.testing.assert_allclose(got.velocities_enu_m_s, ref_v, rtol=0.0, atol=AGREE)
    np.testing.assert_allclose(got.max_violation_m_s, ref_m, rtol=0.0, atol=AGREE)
    speed = np.hypot(*got.velocities_enu_m_s.T)
    max_speed = np.broadcast_to(np.asarray(args[4], dtype=float), speed.shape)
    assert np.all(speed <= max_speed * (1.0 + 1e-12) + 1e-15)
    return ref_v, ref_f, ref_m


def random_scene(rng, n, *, extent, k, speed=1.0, r=(0.1, 0.3)):
    area = ConvexArea.from_vertices(PENTAGON * extent / 8.0)
    pos = area.vertices_enu_m[0] + rng.uniform(0.0, 1.0, (n, 2)) * (np.ptp(area.vertices_enu_m, axis=0))
    inside = np.all(pos @ area.edge_normals.T <= area.edge_offsets, axis=1)
    pos = pos[inside]
    n = len(pos)
    vel = rng.uniform(-speed, speed, (n, 2))
    pref = rng.uniform(-1.5 * speed, 1.5 * speed, (n, 2))
    radius = rng.uniform(*r, n)
    max_speed = rng.uniform(0.2, speed * 1.5, n)
    return area, pos, vel, pref, radius, max_speed, knn_table(pos, k)


# ---------------------------------------------------------------- scenes


def test_dense_scene_agrees_and_exercises_the_fallback_and_overlaps():
    rng = np.random.default_rng(5)
    area, pos, vel, pref, radius, max_speed, nb = random_scene(rng, 400, extent=10.0, k=12)
    share = rng.uniform(0.2, 1.0, nb.shape)
    args = (pos, vel, pref, radius, max_speed, nb)
    _, feasible, _ = assert_agree(args, tau=2.0, dt=0.1, share=share, area=area)
    d = np.hypot(*(pos[nb] - pos[:, None]).transpose(2, 0, 1))
    assert np.any(d <= radius[:, None] + radius[nb]), "no overlapping pair: overlap case untested"
    assert 0 < np.sum(~feasible) < len(pos), "dense scene should mix feasible and fallback vehicles"


def test_crowded_scene_with_many_lines_per_vehicle_agrees_in_the_fallback():
    """Many soft lines per vehicle: linearProgram3 revisits its worst line many times, so
    small differences in which lines it processes would show."""
    rng = np.random.default_rng(12)
    area, pos, vel, pref, radius, max_speed, nb = random_scene(rng, 1500, extent=14.0, k=24, r=(0.2, 0.5))
    args = (pos, vel, pref, radius, max_speed, nb)
    _, feasible, _ = assert_agree(args, tau=4.0, dt=0.1, share=0.5, area=area)
    assert np.mean(~feasible) > 0.5


def test_sparse_scene_agrees_without_boundary_and_with_scalar_share():
    rng = np.random.default_rng(6)
    _, pos, vel, pref, radius, max_speed, nb = random_scene(rng, 300, extent=150.0, k=8)
    _, feasible, _ = assert_agree((pos, vel, pref, 0.25, max_speed, nb), tau=3.0, dt=0.2, share=0.5)
    assert feasible.mean() > 0.9


def test_standard_orca_benchmark_like_grid_agrees():
    rng = np.random.default_rng(7)
    spacing = 2.4 / 2.1
    g = np.stack(np.meshgrid(np.arange(20), np.arange(20)), axis=-1).reshape(-1, 2) * spacing
    pos = g + rng.uniform(-0.02, 0.02, g.shape) * spacing
    ang = rng.uniform(0, 2 * np.pi, len(pos))
    vel = rng.uniform(0, 1, len(pos))[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    ang = rng.uniform(0, 2 * np.pi, len(pos))
    pref = np.column_stack([np.cos(ang), np.sin(ang)])
    assert_agree((pos, vel, pref, 0.2, 1.0, knn_table(pos, 12)), tau=1.0, dt=0.1, share=0.5)


def test_overlapping_and_coincident_pairs_including_the_degenerate_relative_velocity():
    dt = 0.1
    pos = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.0], [5.0, 5.0], [5.1, 5.05], [9.0, 0.0], [9.0, 0.0]])
    vel = np.zeros((7, 2))
    # Vehicles 3 and 4 overlap with v_3 - v_4 = (p_4 - p_3) / dt: w = 0 exactly (the fallback).
    vel[3] = (pos[4] - pos[3]) / dt
    pref = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
    nb = np.array([[1, 2], [2, 0], [1, 0], [4, -1], [3, -1], [6, -1], [5, -1]])
    for share in (0.5, 1.0, 0.0):
        assert_agree((pos, vel, pref, 0.25, 2.0, nb), tau=1.0, dt=dt, share=share)


def test_vehicles_outside_the_area_and_beyond_the_margin_return_as_the_reference_does():
    rng = np.random.default_rng(8)
    area = ConvexArea.from_vertices(PENTAGON)
    # Points around the pentagon, many outside (some outside acute corners), plus inside ones.
    pos = rng.uniform(-2.0, 10.0, (120, 2))
    outside = np.any(pos @ area.edge_normals.T > area.edge_offsets - 0.3, axis=1)
    assert 20 < outside.sum() < 120
    vel = rng.uniform(-1, 1, pos.shape)
    pref = rng.uniform(-1, 1, pos.shape)
    nb = knn_table(pos, 4)
    for margin, fraction in ((0.0, 0.5), (0.3, 0.8)):
        assert_agree(
            (pos, vel, pref, 0.2, rng.uniform(0.0, 1.5, len(pos)), nb),
            tau=1.0,
            dt=0.1,
            share=0.5,
            area=area,
            margin=margin,
            fraction=fraction,
        )


def test_empty_shrunk_area_raises_like_the_reference():
    area = ConvexArea.from_vertices(PENTAGON)
    pos = np.array([[20.0, 20.0]])
    args = (pos, np.zeros((1, 2)), np.zeros((1, 2)), 0.2, 1.0, np.zeros((1, 0), dtype=int))
    with pytest.raises(PlannerInputError, match="margin_m"):
        reference(*args, tau=1.0, dt=0.1, share=0.5, area=area, margin=10.0)
    with pytest.raises(PlannerInputError, match="margin_m"):
        fast(*args, tau=1.0, dt=0.1, share=0.5, area=area, margin=10.0)


def test_max_speed_zero_gives_zero_velocity_and_agrees():
    rng = np.random.default_rng(9)
    area, pos, vel, pref, radius, _, nb = random_scene(rng, 100, extent=8.0, k=6)
    max_speed = np.where(rng.random(len(pos)) < 0.5, 0.0, 1.0)
    assert_agree((pos, vel, pref, radius, max_speed, nb), tau=1.0, dt=0.1, share=0.5, area=area)
    got = fast(pos, vel, pref, radius, max_speed, nb, tau=1.0, dt=0.1, share=0.5, area=area)
    np.testing.assert_array_equal(got.velocities_enu_m_s[max_speed == 0.0], 0.0)


def test_no_neighbours_gives_the_preferred_velocity_limited_to_max_speed():
    rng = np.random.default_rng(10)
    pos = rng.uniform(0, 10, (30, 2))
    pref = rng.uniform(-2, 2, (30, 2))
    for nb in (np.zeros((30, 0), dtype=int), np.full((30, 3), -1)):
        got = fast(pos, pref, pref, 0.2, 1.0, nb, tau=1.0, dt=0.1, share=0.5)
        speed = np.hypot(*pref.T)
        want = pref * np.minimum(1.0, 1.0 / speed)[:, None]
        np.testing.assert_allclose(got.velocities_enu_m_s, want, rtol=0, atol=1e-15)
        assert got.feasible.all() and not got.max_violation_m_s.any()
    none = np.zeros((0, 2))
    empty = fast(none, none, none, 0.2, 1.0, np.zeros((0, 0), dtype=int), tau=1.0, dt=0.1, share=0.5)
    assert empty.velocities_enu_m_s.shape == (0, 2)


def test_pair_responsibility_marks_own_and_foreign_swarms():
    swarm_of = np.array([0, 0, 1, 1])
    nb = np.array([[1, 2], [0, -1], [3, 0], [-1, -1]])
    share = pair_responsibility(swarm_of, nb, foreign=0.8)
    np.testing.assert_array_equal(share, [[0.5, 0.8], [0.5, 0.0], [0.5, 0.8], [0.0, 0.0]])
    rng = np.random.default_rng(11)
    pos = rng.uniform(0, 1.5, (4, 2))
    vel, pref = rng.uniform(-1, 1, (2, 4, 2))
    assert_agree((pos, vel, pref, 0.3, 1.0, nb), tau=1.0, dt=0.1, share=share)


@settings(deadline=None, max_examples=40)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 25),
    k=st.integers(0, 10),
    extent=st.floats(1.0, 30.0),
    tau=st.floats(0.05, 5.0),
    dt=st.floats(0.01, 0.5),
    boundary=st.booleans(),
)
def test_fast_equals_reference_on_random_scenes(seed, n, k, extent, tau, dt, boundary):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, extent, (n, 2))
    vel = rng.uniform(-2, 2, (n, 2))
    pref = rng.uniform(-3, 3, (n, 2))
    radius = rng.uniform(0.05, 1.0, n)
    max_speed = rng.uniform(0.0, 2.5, n)
    nb = knn_table(pos, k)
    share = rng.uniform(0.0, 1.0, nb.shape)
    area = ConvexArea.from_vertices(PENTAGON * extent / 8.0) if boundary else None
    assert_agree((pos, vel, pref, radius, max_speed, nb), tau=tau, dt=dt, share=share, area=area)


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"pos_enu_m": np.zeros((3, 3))}, "pos_enu_m"),
        ({"vel_ref_enu_m_s": np.full((3, 2), np.nan)}, "vel_ref_enu_m_s"),
        ({"pref_enu_m_s": np.zeros((2, 2))}, "pref_enu_m_s"),
        ({"radius_m": 0.0}, "radius_m"),
        ({"radius_m": np.array([0.2, -0.1, 0.2])}, "radius_m"),
        ({"max_speed_m_s": -1.0}, "max_speed_m_s"),
        ({"neighbours": np.array([[0, -1], [0, -1], [0, -1]])}, "itself"),
        ({"neighbours": np.array([[-1, 1], [0, -1], [0, -1]])}, "padding"),
        ({"neighbours": np.array([[3, -1], [0, -1], [0, -1]])}, "indices"),
        ({"neighbours": np.array([[1.0, -1], [0, -1], [0, -1]])}, "integer"),
        ({"neighbours": np.zeros((2, 1), dtype=int)}, "neighbours"),
        ({"tau_s": 0.0}, "tau_s"),
        ({"dt_s": np.inf}, "dt_s"),
        ({"responsibility": 1.5}, "responsibility"),
        ({"responsibility": np.full((3, 2), -0.5)}, "responsibility"),
        ({"responsibility": np.zeros((3, 1))}, "responsibility"),
        ({"edge_normals": np.array([[1.0, 0.0]])}, "both or neither"),
        ({"edge_normals": np.array([[2.0, 0.0]]), "edge_offsets": np.array([1.0])}, "unit"),
        (
            {"margin_m": -0.1, "edge_normals": np.array([[1.0, 0.0]]), "edge_offsets": np.array([9.0])},
            "margin_m",
        ),
        ({"return_speed_fraction": 1.0}, "return_speed_fraction"),
    ],
)
def test_bad_inputs_are_rejected_naming_the_field(change, message):
    kwargs = {
        "pos_enu_m": np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
        "vel_ref_enu_m_s": np.zeros((3, 2)),
        "pref_enu_m_s": np.zeros((3, 2)),
        "radius_m": 0.2,
        "max_speed_m_s": 1.0,
        "neighbours": np.array([[1, -1], [0, 2], [0, -1]]),
        "tau_s": 1.0,
        "dt_s": 0.1,
    }
    kwargs.update(change)
    pos, vel = kwargs.pop("pos_enu_m"), kwargs.pop("vel_ref_enu_m_s")
    with pytest.raises(PlannerInputError, match=message):
        orca_velocities_fast(pos, vel, **kwargs)


def test_results_are_read_only():
    one = np.zeros((1, 2))
    got = fast(one, one, one + 1.0, 0.2, 1.0, np.full((1, 1), -1), tau=1.0, dt=0.1, share=0.5)
    for array in (got.velocities_enu_m_s, got.feasible, got.max_violation_m_s):
        with pytest.raises(ValueError):
            array[...] = 0
