"""ConvexArea: validation with named errors, orientation, half-plane form and queries."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.area import ConvexArea
from planner.errors import AreaError, PlannerInputError

PENTAGON = [(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)]


def test_pentagon_is_ccw_with_outward_unit_normals():
    area = ConvexArea.from_vertices(PENTAGON)
    np.testing.assert_array_equal(area.vertices_enu_m, np.array(PENTAGON, dtype=float))
    np.testing.assert_allclose(np.linalg.norm(area.edge_normals, axis=1), 1.0)
    # Every vertex lies on its own edge line and on the next edge's line.
    v = area.vertices_enu_m
    np.testing.assert_allclose(np.einsum("ij,ij->i", area.edge_normals, v), area.edge_offsets)
    np.testing.assert_allclose(np.einsum("ij,ij->i", area.edge_normals, np.roll(v, -1, axis=0)), area.edge_offsets)
    # Outward: the centroid is strictly inside every edge.
    assert (area.edge_normals @ area.centroid_enu_m < area.edge_offsets).all()
    assert area.area_m2 == pytest.approx(42.5)
    reference = shapely.Polygon(PENTAGON)
    np.testing.assert_allclose(area.centroid_enu_m, np.array(reference.centroid.coords[0]), rtol=1e-15)
    assert area.bounds == reference.bounds
    assert area.to_shapely().equals(reference)


def test_clockwise_input_is_reversed_to_ccw():
    area = ConvexArea.from_vertices(PENTAGON[::-1])
    assert area.area_m2 == pytest.approx(42.5)
    v = area.vertices_enu_m
    signed = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    assert signed > 0


def test_repeated_closing_vertex_and_duplicates_are_dropped():
    area = ConvexArea.from_vertices([(0, 0), (1, 0), (1, 0), (1, 1), (0, 1), (0, 0)])
    assert area.n_vertices == 4


def test_collinear_vertex_is_removed():
    area = ConvexArea.from_vertices([(0, 0), (1, 0), (2, 0), (2, 2), (0, 2)])
    np.testing.assert_array_equal(area.vertices_enu_m, [[0, 0], [2, 0], [2, 2], [0, 2]])


def test_vertex_reflex_within_tolerance_is_accepted_as_collinear():
    dent = [(0, 0), (2, 0), (2, 1), (2 - 1e-10, 2), (2, 3), (0, 3)]
    area = ConvexArea.from_vertices(dent, convexity_tol_m=1e-9)
    assert area.n_vertices == 4
    with pytest.raises(AreaError, match=r"vertex 3 \(2, 2\) makes the polygon non-convex"):
        ConvexArea.from_vertices(dent, convexity_tol_m=1e-11)


def test_contains_and_boundary_distance():
    area = ConvexArea.from_vertices([(0, 0), (4, 0), (4, 2), (0, 2)])
    pts = np.array([[1, 1], [4, 1], [5, 1], [2, 0.5], [4 + 1e-10, 1]])
    np.testing.assert_array_equal(area.contains(pts), [True, True, False, True, True])
    assert not area.contains([4 + 1e-10, 1], tol_m=0.0)
    np.testing.assert_allclose(area.boundary_distance_m(pts), [1.0, 0.0, -1.0, 0.5, -1e-10], atol=1e-15)
    # Single points give scalars.
    assert area.contains([1.0, 1.0]) is True
    assert area.boundary_distance_m([1.0, 1.0]) == pytest.approx(1.0)
    with pytest.raises(PlannerInputError, match="points_enu_m"):
        area.contains(np.zeros((3, 3)))


# -------------------------------------------------------------------- validation errors
@pytest.mark.parametrize(
    ("vertices", "message"),
    [
        ([(0, 0), (1, 1)], r"at least 3 distinct vertices, got 2"),
        ([(0, 0), (1, 1), (0, 0), (1, 1)], r"at least 3 distinct vertices, got 2"),
        ([(0, 0), (1, 1), (1, 0), (0, 1)], r"not simple \(self-intersecting\): edge 0-1 .* meets edge 2-3"),
        ([(0, 0), (2, 0), (1, 0), (1, 1)], r"not simple: at vertex 1 \(2, 0\) the boundary folds back"),
        (
            [(0, 0), (4, 0), (2, 1), (4, 4), (0, 4)],
            r"vertex 2 \(2, 1\) makes the polygon non-convex: it lies 2 m inside",
        ),
        ([(0, 0), (1, 0), (2, 0)], r"zero area: all 3 vertices lie on one line"),
        ([(0, 0), (1, 1), (3, 3), (2, 2)], r"zero area: all 4 vertices lie on one line"),
        ([(0, 0), (1, float("nan")), (0, 1)], r"area vertex 1 \(1.0, nan\) is not finite"),
        ([(0, 0), (1, float("inf")), (0, 1)], r"area vertex 1 .* is not finite"),
        ([(0, 0, 0), (1, 0, 0), (0, 1, 0)], r"shape \(n, 2\), got \(3, 3\)"),
        ([[0, 0], [1, 0], ["a", 1]], r"array of numbers"),
        ([(0, 0), (2, 0), (2, 2), (1, -1), (0, 2)], r"not simple \(self-intersecting\)"),
    ],
)
def test_invalid_polygons_raise_area_error_naming_the_problem(vertices, message):
    with pytest.raises(AreaError, match=message):
        ConvexArea.from_vertices(vertices)


def test_area_error_is_a_value_error():
    with pytest.raises(ValueError):
        ConvexArea.from_vertices([(0, 0), (1, 1)])


def test_negative_tolerance_is_rejected():
    with pytest.raises(AreaError, match="convexity_tol_m"):
        ConvexArea.from_vertices(PENTAGON, convexity_tol_m=-1.0)


def test_arrays_are_read_only():
    area = ConvexArea.from_vertices(PENTAGON)
    with pytest.raises(ValueError):
        area.vertices_enu_m[0, 0] = 3.0


# -------------------------------------------------------------------- properties
@st.composite
def convex_polygons(draw):
    """Convex hulls of random integer-grid points (millimetres), often with collinear points."""
    n = draw(st.integers(3, 12))
    coords = draw(st.lists(st.tuples(st.integers(-5000, 5000), st.integers(-5000, 5000)), min_size=n, max_size=n))
    pts = np.array(coords, dtype=float) / 1000.0
    hull = shapely.MultiPoint(pts).convex_hull
    if hull.geom_type != "Polygon" or hull.area < 1e-3:
        from hypothesis import reject

        reject()
    ring = np.array(hull.exterior.coords)[:-1]
    offset = np.array(draw(st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))))
    return ring + offset


@settings(max_examples=150, deadline=None)
@given(convex_polygons(), st.booleans())
def test_convex_hulls_are_accepted_and_match_shapely(ring, reverse):
    area = ConvexArea.from_vertices(ring[::-1] if reverse else ring)
    reference = shapely.Polygon(ring)
    assert area.area_m2 == pytest.approx(reference.area, rel=1e-9)
    np.testing.assert_allclose(area.centroid_enu_m, np.array(reference.centroid.coords[0]), atol=1e-8)
    rng = np.random.default_rng(0)
    lo, hi = np.array(area.bounds[:2]), np.array(area.bounds[2:])
    pts = rng.uniform(lo - 0.5, hi + 0.5, (200, 2))
    shp = area.to_shapely()
    dist = shapely.distance(shp.exterior, shapely.points(pts))
    inside = shapely.contains_xy(shp, pts[:, 0], pts[:, 1])
    clear = dist > 1e-6
    np.testing.assert_array_equal(area.contains(pts[clear], tol_m=0.0), inside[clear])
    # Inside, the half-plane clearance is the true distance to the boundary; outside it is negative
    # and no larger in size than the true distance.
    bd = area.boundary_distance_m(pts)
    np.testing.assert_allclose(bd[inside & clear], dist[inside & clear], rtol=1e-9, atol=1e-9)
    assert (bd[~inside & clear] < 0).all()
    assert (-bd[~inside & clear] <= dist[~inside & clear] + 1e-9).all()
