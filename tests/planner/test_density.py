"""Densities: exact uniform moments, Gaussian-mixture and raster moments against independent references."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

from planner.density import (
    Density,
    GaussianMixtureDensity,
    RasterDensity,
    UniformDensity,
    polygon_moments,
)
from planner.errors import PlannerInputError

PENTAGON = np.array([(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)], dtype=float)


# -------------------------------------------------------------------- independent references
def _triangle_fan_moments(poly: np.ndarray, about: np.ndarray) -> tuple[float, np.ndarray, float]:
    """Polygon moments as a sum of triangle moments (centroid and the triangle's polar-moment formula)."""
    p = poly - about
    mass, first, polar = 0.0, np.zeros(2), 0.0
    for k in range(1, len(p) - 1):
        a, b, c = p[0], p[k], p[k + 1]
        area = 0.5 * ((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
        mass += area
        first += area * (a + b + c) / 3.0
        polar += area / 6.0 * (a @ a + b @ b + c @ c + a @ b + b @ c + c @ a)
    return mass, first, polar


def _grid_moments(value_at, poly: np.ndarray, about: np.ndarray, n: int = 1500):
    """Midpoint rule on an n x n grid over the polygon's bounding box (points tested with shapely)."""
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    xs = np.linspace(lo[0], hi[0], n + 1)
    ys = np.linspace(lo[1], hi[1], n + 1)
    xc, yc = np.meshgrid(0.5 * (xs[:-1] + xs[1:]), 0.5 * (ys[:-1] + ys[1:]))
    pts = np.column_stack([xc.ravel(), yc.ravel()])
    pts = pts[shapely.contains_xy(shapely.Polygon(poly), pts[:, 0], pts[:, 1])]
    w = value_at(pts) * (xs[1] - xs[0]) * (ys[1] - ys[0])
    d = pts - about
    return float(w.sum()), (d * w[:, None]).sum(axis=0), float(((d * d).sum(axis=1) * w).sum())


def _quad_moments(value_at, poly: np.ndarray, about: np.ndarray, epsrel: float = 1e-11):
    """Adaptive quadrature: y slices between vertex ordinates, x between the convex polygon's sides."""
    ys = np.unique(poly[:, 1])
    a, b = poly, np.roll(poly, -1, axis=0)

    def x_range(y):
        ya, yb = a[:, 1], b[:, 1]
        hit = (np.minimum(ya, yb) <= y) & (y <= np.maximum(ya, yb)) & (ya != yb)
        t = (y - ya[hit]) / (yb[hit] - ya[hit])
        xs = a[hit, 0] + t * (b[hit, 0] - a[hit, 0])
        return xs.min(), xs.max()

    def f(x, y, k):
        v = float(value_at(np.array([x, y])))
        dx, dy = x - about[0], y - about[1]
        return v * (1.0, dx, dy, dx * dx + dy * dy)[k]

    out = np.zeros(4)
    for k in range(4):
        for y0, y1 in zip(ys[:-1], ys[1:]):
            val, _ = integrate.dblquad(
                f,
                y0,
                y1,
                lambda y: x_range(y)[0],
                lambda y: x_range(y)[1],
                args=(k,),
                epsabs=0.0,
                epsrel=epsrel,
            )
            out[k] += val
    return out[0], out[1:3], out[3]


def _assert_moments_close(got, want, rel):
    m, s1, s2 = got
    wm, ws1, ws2 = want
    assert m == pytest.approx(wm, rel=rel)
    np.testing.assert_allclose(s1, ws1, rtol=rel, atol=rel * abs(wm) * 10.0)
    assert s2 == pytest.approx(ws2, rel=rel)


MIXTURE = GaussianMixtureDensity(
    weights=[1.0, 2.5],
    means_enu_m=[[3.0, 3.0], [6.0, 4.5]],
    covariances_enu_m2=[[[1.0, 0.3], [0.3, 0.5]], [[0.2, 0.0], [0.0, 2.0]]],
    floor_per_m2=0.01,
)
rng0 = np.random.default_rng(7)
RASTER = RasterDensity(origin_enu_m=[0.3, -0.2], cell_size_m=0.7, values=rng0.random((12, 11)))


# -------------------------------------------------------------------- uniform
def test_densities_satisfy_the_protocol():
    for density in (UniformDensity(), MIXTURE, RASTER):
        assert isinstance(density, Density)


@pytest.mark.parametrize("about", [None, (3.0, 3.0), (1e5, -2e5)])
def test_uniform_moments_equal_triangle_fan(about):
    a = np.zeros(2) if about is None else np.array(about)
    got = UniformDensity(2.0).moments(PENTAGON, about_enu_m=about)
    m, s1, s2 = _triangle_fan_moments(PENTAGON, a)
    _assert_moments_close(got, (2 * m, 2 * s1, 2 * s2), rel=1e-12)


def test_uniform_default_moments_are_about_the_origin():
    m, s1, s2 = UniformDensity().moments(PENTAGON)
    assert m == pytest.approx(42.5)
    np.testing.assert_allclose(s1 / m, shapely.Polygon(PENTAGON).centroid.coords[0], rtol=1e-14)
    # Parallel-axis theorem: S2 about the origin = S2 about the centroid + M |c|^2.
    c = s1 / m
    _, _, s2c = UniformDensity().moments(PENTAGON, about_enu_m=c)
    assert s2 == pytest.approx(s2c + m * (c @ c), rel=1e-13)


def test_uniform_moments_keep_precision_far_from_the_origin():
    far = PENTAGON + np.array([3.0e6, -4.0e6])
    m, s1, s2 = UniformDensity().moments(far, about_enu_m=far[0] + [1.0, 1.0])
    m0, s10, s20 = UniformDensity().moments(PENTAGON, about_enu_m=PENTAGON[0] + [1.0, 1.0])
    assert m == pytest.approx(m0, rel=1e-12)
    np.testing.assert_allclose(s1, s10, rtol=1e-9)
    assert s2 == pytest.approx(s20, rel=1e-9)


def test_clockwise_polygon_gives_the_same_moments():
    a = UniformDensity().moments(PENTAGON)
    b = UniformDensity().moments(PENTAGON[::-1])
    _assert_moments_close(b, a, rel=1e-14)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.tuples(st.integers(-1000, 1000), st.integers(-1000, 1000)), min_size=3, max_size=10),
    st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
)
def test_polygon_moments_match_triangulation(points, about):
    hull = shapely.MultiPoint(np.array(points, dtype=float) / 100.0).convex_hull
    if hull.geom_type != "Polygon":
        return
    ring = np.array(shapely.orient_polygons(hull).exterior.coords)[:-1]
    a = np.array(about)
    got = polygon_moments(ring, a)
    want = _triangle_fan_moments(ring, a)
    assert got[0] == pytest.approx(want[0], rel=1e-12)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-10, atol=1e-10 * (1 + np.abs(want[1]).max()))
    assert got[2] == pytest.approx(want[2], rel=1e-10)


# -------------------------------------------------------------------- Gaussian mixture
@pytest.mark.parametrize("about", [(0.0, 0.0), (3.0, 3.0)])
def test_gaussian_mixture_within_1e3_of_a_fine_grid(about):
    a = np.array(about)
    got = MIXTURE.moments(PENTAGON, about_enu_m=a)
    _assert_moments_close(got, _grid_moments(MIXTURE.value_at, PENTAGON, a), rel=1e-3)


def test_gaussian_mixture_matches_adaptive_quadrature_closely():
    a = np.array([4.0, 2.0])
    cell = np.array([(2.0, 1.0), (5.5, 1.5), (6.0, 4.0), (3.0, 5.0)])
    got = MIXTURE.moments(cell, about_enu_m=a)
    _assert_moments_close(got, _quad_moments(MIXTURE.value_at, cell, a), rel=1e-8)


def test_gaussian_mixture_total_mass_over_a_huge_polygon_is_the_weights():
    huge = np.array([(-1e3, -1e3), (1e3, -1e3), (1e3, 1e3), (-1e3, 1e3)])
    pure = GaussianMixtureDensity(MIXTURE.weights, MIXTURE.means_enu_m, MIXTURE.covariances_enu_m2)
    m, s1, _ = pure.moments(huge)
    assert m == pytest.approx(3.5, rel=1e-12)
    np.testing.assert_allclose(s1, 1.0 * np.array([3.0, 3.0]) + 2.5 * np.array([6.0, 4.5]), rtol=1e-12)


def test_gaussian_far_tail_keeps_relative_precision():
    # The polygon is about 14 standard deviations from the mean: the triangle sum would cancel.
    density = GaussianMixtureDensity([1.0], [[-4.0, -4.0]], [[[0.5, 0.1], [0.1, 0.4]]])
    cell = np.array([(1.0, 0.0), (2.5, 0.2), (2.0, 1.5)])
    a = np.array([1.5, 0.5])
    got = density.moments(cell, about_enu_m=a)
    assert 0.0 < got[0] < 1e-15
    _assert_moments_close(got, _quad_moments(density.value_at, cell, a, epsrel=1e-10), rel=1e-6)
    # Centre of mass inside the cell, toward the mean.
    centre = a + got[1] / got[0]
    assert shapely.Polygon(cell).contains(shapely.Point(centre))


def test_gaussian_value_at_integrates_like_the_weights():
    density = GaussianMixtureDensity([2.0], [[0.0, 0.0]], [[[1.0, 0.0], [0.0, 4.0]]], floor_per_m2=0.0)
    assert density.value_at(np.zeros(2)) == pytest.approx(2.0 / (2 * np.pi * 2.0))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(weights=[0.0], means_enu_m=[[0, 0]], covariances_enu_m2=[np.eye(2)]), "weights must be finite and > 0"),
        (dict(weights=[-1.0], means_enu_m=[[0, 0]], covariances_enu_m2=[np.eye(2)]), "weights must be finite and > 0"),
        (
            dict(weights=[1.0], means_enu_m=[[0, 0, 0]], covariances_enu_m2=[np.eye(2)]),
            r"means_enu_m must have shape \(1, 2\)",
        ),
        (dict(weights=[1.0], means_enu_m=[[np.nan, 0]], covariances_enu_m2=[np.eye(2)]), "means_enu_m must be finite"),
        (
            dict(weights=[1.0], means_enu_m=[[0, 0]], covariances_enu_m2=[[[1, 2], [2, 1]]]),
            r"covariances_enu_m2\[0\] is not positive definite",
        ),
        (
            dict(weights=[1.0], means_enu_m=[[0, 0]], covariances_enu_m2=[[[1, 0], [0, 0]]]),
            r"covariances_enu_m2\[0\] is not positive definite",
        ),
        (
            dict(weights=[1.0], means_enu_m=[[0, 0]], covariances_enu_m2=[[[1, 0.5], [0, 1]]]),
            r"covariances_enu_m2\[0\] is not symmetric",
        ),
        (
            dict(weights=[1.0, 1.0], means_enu_m=[[0, 0], [1, 1]], covariances_enu_m2=[np.eye(2)]),
            r"covariances_enu_m2 must have shape \(2, 2, 2\)",
        ),
        (
            dict(weights=[1.0], means_enu_m=[[0, 0]], covariances_enu_m2=[np.eye(2)], floor_per_m2=-1.0),
            "floor_per_m2 must be finite and >= 0",
        ),
        (dict(weights=[], means_enu_m=[], covariances_enu_m2=[]), "weights must be a non-empty"),
    ],
)
def test_gaussian_mixture_validates_parameters(kwargs, message):
    with pytest.raises(PlannerInputError, match=message):
        GaussianMixtureDensity(**kwargs)


# -------------------------------------------------------------------- raster
@pytest.mark.parametrize("about", [(0.0, 0.0), (4.0, 3.0)])
def test_raster_within_1e3_of_a_fine_grid(about):
    a = np.array(about)
    got = RASTER.moments(PENTAGON, about_enu_m=a)
    _assert_moments_close(got, _grid_moments(RASTER.value_at, PENTAGON, a, n=2000), rel=1e-3)


def test_raster_is_exact_on_a_polygon_made_of_whole_cells():
    values = np.arange(12.0).reshape(3, 4)  # row 0 is the south edge
    raster = RasterDensity(origin_enu_m=[10.0, 20.0], cell_size_m=(2.0, 1.0), values=values)
    square = np.array([(12.0, 20.0), (16.0, 20.0), (16.0, 22.0), (12.0, 22.0)])  # columns 1-2, rows 0-1
    m, s1, s2 = raster.moments(square)
    cells = [(r, c) for r in (0, 1) for c in (1, 2)]
    want_m = sum(values[r, c] * 2.0 for r, c in cells)
    assert m == pytest.approx(want_m, rel=1e-14)
    want_s1 = sum(values[r, c] * 2.0 * np.array([10 + 2 * c + 1, 20 + r + 0.5]) for r, c in cells)
    np.testing.assert_allclose(s1, want_s1, rtol=1e-14)


def test_raster_matches_adaptive_pieces_on_a_cut_polygon():
    values = np.array([[1.0, 2.0], [3.0, 4.0]])
    raster = RasterDensity(origin_enu_m=[0.0, 0.0], cell_size_m=1.0, values=values)
    tri = np.array([(0.0, 0.0), (2.0, 0.0), (0.0, 2.0)])
    m, s1, _ = raster.moments(tri)
    # The triangle covers cell (0,0) fully and half of cells (0,1) and (1,0); nothing of (1,1).
    assert m == pytest.approx(1.0 + 0.5 * 2.0 + 0.5 * 3.0, rel=1e-14)


def test_raster_on_a_fine_grid_is_processed_in_chunks_exactly():
    # 800 x 800 cells under the pentagon: millions of clipped pieces, taken in several chunks.
    raster = RasterDensity(origin_enu_m=[0.0, 0.0], cell_size_m=0.01, values=np.full((800, 800), 2.0))
    m, s1, s2 = raster.moments(PENTAGON)
    um, us1, us2 = UniformDensity(2.0).moments(PENTAGON)
    assert m == pytest.approx(um, rel=1e-12)
    np.testing.assert_allclose(s1, us1, rtol=1e-12)
    assert s2 == pytest.approx(us2, rel=1e-12)


def test_raster_is_zero_outside_its_grid():
    raster = RasterDensity(origin_enu_m=[0.0, 0.0], cell_size_m=1.0, values=np.ones((2, 2)))
    far = np.array([(10.0, 10.0), (11.0, 10.0), (11.0, 11.0)])
    assert raster.moments(far)[0] == 0.0
    assert raster.value_at(np.array([[0.5, 0.5], [2.5, 0.5], [-0.1, 0.5]])).tolist() == [1.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            dict(origin_enu_m=[0, 0], cell_size_m=1.0, values=[[1.0, -0.5]]),
            r"values must be >= 0, got -0.5 at row 0, column 1",
        ),
        (dict(origin_enu_m=[0, 0], cell_size_m=1.0, values=[[1.0, np.nan]]), "values must be finite"),
        (dict(origin_enu_m=[0, 0], cell_size_m=1.0, values=[1.0, 2.0]), r"values must be a non-empty \(ny, nx\) array"),
        (dict(origin_enu_m=[0, 0], cell_size_m=0.0, values=[[1.0]]), "cell_size_m must be finite and > 0"),
        (dict(origin_enu_m=[0, 0], cell_size_m=(1.0, -1.0), values=[[1.0]]), "cell_size_m must be finite and > 0"),
        (dict(origin_enu_m=[0, np.inf], cell_size_m=1.0, values=[[1.0]]), "origin_enu_m must be a finite"),
    ],
)
def test_raster_validates_parameters(kwargs, message):
    with pytest.raises(PlannerInputError, match=message):
        RasterDensity(**kwargs)


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_uniform_validates_value(value):
    with pytest.raises(PlannerInputError, match="value_per_m2 must be finite and > 0"):
        UniformDensity(value)


def test_moments_reject_bad_polygons():
    with pytest.raises(PlannerInputError, match="polygon_enu_m must have shape"):
        UniformDensity().moments(np.zeros((3, 3)))
    with pytest.raises(PlannerInputError, match="polygon_enu_m has non-finite"):
        MIXTURE.moments(np.array([(0, 0), (1, np.nan), (0, 1)]))
    with pytest.raises(PlannerInputError, match="about_enu_m"):
        RASTER.moments(PENTAGON, about_enu_m=[1.0])
