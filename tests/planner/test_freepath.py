"""Reachable targets and shortest free paths: around an L's corner, around a zone, never through one."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planner.density import UniformDensity
from planner.freecells import tessellate_free
from planner.freepath import DEFAULT_PATH_MARGIN_M, free_path, free_waypoints, reachable_target, roadmap
from planner.freespace import QUAD_SEGS, FreeSpace

L_SHAPE = [(0, 0), (40, 0), (40, 15), (15, 15), (15, 40), (0, 40)]
R = 0.5
SAG = R * (1 - math.cos(math.pi / (4 * QUAD_SEGS)))


def assert_path_clear(free: FreeSpace, path: np.ndarray, r: float) -> None:
    """Every segment keeps the disc in F: its distance to F's boundary is at least r (less the sag)."""
    boundary = free.polygon.boundary
    for a, b in zip(path[:-1], path[1:]):
        seg = shapely.LineString([a, b]) if not np.array_equal(a, b) else shapely.Point(a)
        assert free.polygon.covers(seg)
        assert boundary.distance(seg) >= r - SAG - 1e-9


def test_vehicle_behind_the_corner_of_an_l_goes_around_it():
    free = FreeSpace.from_vertices(L_SHAPE)
    graph = roadmap(free, R)
    path = free_path(graph, (35.0, 5.0), (5.0, 35.0))
    assert path is not None and len(path) == 3
    rho = R + DEFAULT_PATH_MARGIN_M
    np.testing.assert_allclose(path[1], (15.0 - rho, 15.0 - rho), atol=1e-9)  # the mitred corner
    assert_path_clear(free, path, R)
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert length < 2 * math.hypot(20, 10) + 1.0


def test_target_beyond_a_hole_routes_around_the_hole():
    free = FreeSpace.from_vertices([(0, 0), (30, 0), (30, 20), (0, 20)], holes=[[(10, 5), (20, 5), (20, 15), (10, 15)]])
    graph = roadmap(free, R)
    path = free_path(graph, (5.0, 10.0), (25.0, 10.0))
    assert path is not None and len(path) == 4  # two corners of the zone
    assert_path_clear(free, path, R)
    assert not shapely.LineString(path).intersects(shapely.Polygon(free.holes_enu_m[0]))
    circle = FreeSpace.from_vertices([(0, 0), (30, 0), (30, 20), (0, 20)], circles=[((15.0, 10.0), 4.0)])
    path = free_path(roadmap(circle, R), (5.0, 10.0), (25.0, 10.0))
    assert path is not None and len(path) > 3
    assert_path_clear(circle, path, R)
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).sum() < 10 + math.pi * 4.6 + 0.5


def test_random_paths_never_cross_an_inflated_zone():
    free = FreeSpace.from_vertices(
        L_SHAPE,
        holes=[[(22, 4), (30, 4), (30, 10), (22, 10)], [(3, 3), (9, 3), (6, 9)]],
        circles=[((7.0, 28.0), 3.0)],
    )
    graph = roadmap(free, R)
    rng = np.random.default_rng(11)
    pts = rng.uniform(0, 40, size=(400, 2))
    pts = pts[shapely.covers(graph.targets, shapely.points(pts))]
    found = 0
    for a, b in zip(pts[0::2], pts[1::2]):
        path = free_path(graph, a, b)
        assert path is not None  # F_r is one piece here: every pair connects
        assert_path_clear(free, path, R)
        found += len(path) > 2
    assert found > 10


def test_centroid_outside_the_l_is_projected_into_the_inflated_cell():
    free = FreeSpace.from_vertices(L_SHAPE)
    tess = tessellate_free(np.array([(35.0, 5.0)]), free.hull_area, free, UniformDensity())
    cm = tess.centroids_enu_m[0]
    assert not free.contains(cm)  # the L's centroid lies in its notch
    graph = roadmap(free, R)
    target = reachable_target(graph, tess.own_piece(0), (35.0, 5.0), cm)
    rho = R + DEFAULT_PATH_MARGIN_M
    # The nearest point of F eroded by r + m: straight below, on the eroded top of the east arm.
    np.testing.assert_allclose(target, (cm[0], 15 - rho), atol=2e-3 * rho)  # the 0.12 % of inflated()
    assert free.boundary_distance_m(target) == pytest.approx(rho, abs=2e-3 * rho)


def test_waypoints_follow_lloyd_in_sight_and_the_path_otherwise():
    free = FreeSpace.from_vertices(L_SHAPE, holes=[[(20, 3), (30, 3), (30, 12), (20, 12)]])
    x = np.array([(35.0, 2.0), (5.0, 35.0)])
    tess = tessellate_free(x, free.hull_area, free, UniformDensity())
    targets, waypoints = free_waypoints(x, tess, roadmap(free, R))
    # The vertical arm's vehicle sees its centroid: plain Lloyd.
    np.testing.assert_array_equal(targets[1], tess.centroids_enu_m[1])
    np.testing.assert_array_equal(waypoints[1], tess.centroids_enu_m[1])
    # The one south-east of the zone has its target behind it: the next waypoint is a corner of
    # the zone's mitred inflation, not the target.
    rho = R + DEFAULT_PATH_MARGIN_M
    assert not shapely.LineString([x[0], targets[0]]).disjoint(shapely.Polygon(free.holes_enu_m[0]))
    corners = np.array([(30 + rho, 12 + rho), (30 + rho, 3 - rho), (20 - rho, 3 - rho), (20 - rho, 12 + rho)])
    assert np.min(np.linalg.norm(corners - waypoints[0], axis=1)) < 1e-9
    for k in range(2):
        assert_path_clear(free, np.array([x[k], waypoints[k]]), R)


def test_vehicle_overlapping_a_zone_heads_out_of_it():
    free = FreeSpace.from_vertices(L_SHAPE, holes=[[(22, 4), (30, 4), (30, 10), (22, 10)]])
    x = np.array([(21.8, 7.0)])
    tess = tessellate_free(x, free.hull_area, free, UniformDensity())
    _, waypoints = free_waypoints(x, tess, roadmap(free, R))
    assert waypoints[0, 0] == pytest.approx(22 - R - DEFAULT_PATH_MARGIN_M, abs=2e-3)


def test_zone_limit_stops_a_disc_at_the_zone_and_leaves_others():
    from planner.freepath import zone_limit

    free = FreeSpace.from_vertices(L_SHAPE, holes=[[(22, 4), (30, 4), (30, 10), (22, 10)]])
    x = np.array([(20.0, 7.0), (5.0, 5.0), (14.0, 20.0)])
    v = np.array([(20.0, 0.0), (1.0, 0.0), (10.0, 0.0)])  # into the zone; free; out of the L
    out, limited = zone_limit(x, v, R, free, dt_s=0.1)
    np.testing.assert_array_equal(limited, [True, False, True])
    np.testing.assert_array_equal(out[1], v[1])
    assert 20.0 + out[0, 0] * 0.1 == pytest.approx(22 - R, abs=2e-3)
    assert 14.0 + out[2, 0] * 0.1 == pytest.approx(15 - R, abs=2e-3)
    for k in range(3):
        assert_path_clear(free, np.array([x[k], x[k] + out[k] * 0.1]), R)


def test_a_vehicle_sitting_on_a_node_heads_for_the_next_one():
    free = FreeSpace.from_vertices([(0, 0), (30, 0), (30, 20), (0, 20)], holes=[[(10, 5), (20, 5), (20, 15), (10, 15)]])
    graph = roadmap(free, R)
    path = free_path(graph, (5.0, 10.0), (25.0, 10.0))
    on_node = path[1]
    again = free_path(graph, on_node, (25.0, 10.0))
    from planner.freepath import _next_point

    assert np.hypot(*(_next_point(again) - on_node)) > 1.0


def _zone_limit_one_by_one(x, v, r, free, dt_s, iterations=30):
    """zone_limit as its definition reads, vehicle by vehicle (the reference for its batched
    common case)."""
    from planner.freepath import _sees

    v = np.array(v, dtype=float)
    limited = np.zeros(len(x), dtype=bool)
    for i in range(len(x)):
        region = free.inflated(float(r[i]))
        end = x[i] + v[i] * dt_s
        if np.array_equal(end, x[i]) or _sees(region, x[i], end) or not region.covers(shapely.Point(x[i])):
            continue
        lo, hi = 0.0, 1.0
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if _sees(region, x[i], x[i] + mid * v[i] * dt_s):
                lo = mid
            else:
                hi = mid
        v[i] *= lo
        limited[i] = True
    return v, limited


ZONED = FreeSpace.from_vertices(L_SHAPE, holes=[[(22, 4), (30, 4), (30, 10), (22, 10)]], circles=[((7.0, 28.0), 3.0)])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), speed=st.floats(0.0, 60.0))
def test_zone_limit_equals_its_vehicle_by_vehicle_definition(seed, n, speed):
    from planner.freepath import zone_limit

    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 41, size=(n, 2))  # some outside F_r, in zones or out of the L
    v = rng.uniform(-speed, speed, size=(n, 2))
    v[rng.random(n) < 0.2] = 0.0
    r = rng.choice([0.5, 0.75, 1.0], size=n)
    got_v, got_limited = zone_limit(x, v, r, ZONED, dt_s=0.1)
    want_v, want_limited = _zone_limit_one_by_one(x, v, r, ZONED, 0.1)
    np.testing.assert_array_equal(got_v, want_v)
    np.testing.assert_array_equal(got_limited, want_limited)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 25))
def test_free_waypoints_batched_common_case_equals_the_per_vehicle_test(seed, n):
    """A vehicle takes its centroid (target and waypoint) exactly when the per-vehicle test of
    the definition holds: in sight in F_r, in M, in its own cell; the others as before."""
    from planner.freepath import _nearest, _next_point, _part_near, _sees

    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 40, size=(4 * n, 2))
    x = x[shapely.covers(ZONED.polygon, shapely.points(x))][:n]
    assume(len(x) > 0)  # a draw with no point in F has no swarm to tessellate
    tess = tessellate_free(x, ZONED.hull_area, ZONED, UniformDensity())
    graph = roadmap(ZONED, R)
    targets, waypoints = free_waypoints(x, tess, graph)
    cms = tess.centroids_enu_m
    for i in range(len(x)):
        straight = (
            _sees(graph.sight, x[i], cms[i])
            and graph.targets.covers(shapely.Point(cms[i]))
            and tess.free_cells[i].covers(shapely.Point(cms[i]))
        )
        if straight:
            np.testing.assert_array_equal(targets[i], cms[i])
            np.testing.assert_array_equal(waypoints[i], cms[i])
        else:
            target = reachable_target(graph, tess.own_piece(i), x[i], cms[i])
            np.testing.assert_array_equal(targets[i], target)
            here = shapely.Point(x[i])
            if not graph.sight.covers(here):
                back = _part_near(graph.targets, here)
                want = x[i] if back.is_empty else _nearest(back, here)
            else:
                path = free_path(graph, x[i], target)
                want = x[i] if path is None else _next_point(path)
            np.testing.assert_array_equal(waypoints[i], want)
