"""Bounded Voronoi tessellation: invariants, corner cases, fast path = plain reference, coverage cost."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import QhullError

import planner.voronoi as voronoi
from planner.area import ConvexArea
from planner.density import GaussianMixtureDensity, RasterDensity, UniformDensity
from planner.errors import PlannerInputError
from planner.reference import tessellate_reference
from planner.voronoi import Tessellation, coverage_cost, tessellate, tessellate_many

PENTAGON = ConvexArea.from_vertices([(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)])
RECT = ConvexArea.from_vertices([(0, 0), (4, 0), (4, 2), (0, 2)])
GAUSS = GaussianMixtureDensity(
    weights=[1.0, 2.0],
    means_enu_m=[[3.0, 3.0], [6.0, 4.0]],
    covariances_enu_m2=[[[1.0, 0.3], [0.3, 0.5]], [[0.3, 0.0], [0.0, 1.5]]],
    floor_per_m2=0.02,
)


def _unique_cells(t: Tessellation) -> np.ndarray:
    return np.flatnonzero(t.representatives == np.arange(t.n_generators))


def _signed_area(cell: np.ndarray) -> float:
    x, y = cell[:, 0], cell[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _assert_invariants(t: Tessellation, area: ConvexArea, x: np.ndarray) -> None:
    """Cells partition the area, are CCW convex, hold their centroid, and hold the nearest points."""
    scale = np.sqrt(area.area_m2)
    uniq = _unique_cells(t)
    polys = []
    total = 0.0
    for i in uniq:
        cell = t.cells[i]
        assert cell.shape[1] == 2
        if len(cell) == 0:
            assert t.masses[i] == 0.0
            np.testing.assert_array_equal(t.centroids_enu_m[i], x[i])
            continue
        a = _signed_area(cell)
        assert a > 0.0  # counter-clockwise
        e = np.roll(cell, -1, axis=0) - cell
        turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
        assert (turn >= -1e-9 * scale**2).all()  # convex
        poly = shapely.Polygon(cell)
        polys.append(poly)
        total += a
        assert t.masses[i] == pytest.approx(a, rel=1e-9, abs=1e-12 * scale**2)
        if a > 1e-9 * scale**2:
            centre = shapely.Point(t.centroids_enu_m[i])
            assert poly.distance(centre) <= 1e-9 * scale
        # Inside the area.
        assert area.contains(cell, tol_m=1e-9 * scale).all()
    assert total == pytest.approx(area.area_m2, rel=1e-9)
    assert np.isfinite(t.masses).all() and np.isfinite(t.centroids_enu_m).all()
    # No overlaps (with the areas summing to the area, no gaps either): every sample point clear of
    # all cell boundaries lies in exactly one cell. (Point tests, not GEOS overlays, which can fail
    # on nearly identical polygons.)
    rng = np.random.default_rng(0)
    lo, hi = np.array(area.bounds[:2]), np.array(area.bounds[2:])
    q = rng.uniform(lo, hi, (300, 2))
    q = q[area.contains(q, tol_m=0.0)]
    pts = shapely.points(q)
    clear = np.ones(len(q), dtype=bool)
    hits = np.zeros(len(q), dtype=int)
    for poly in polys:
        clear &= shapely.distance(poly.exterior, pts) > 1e-7 * scale
        hits += shapely.contains_xy(poly, q[:, 0], q[:, 1])
    assert (hits[clear] == 1).all()
    # Points of a cell are no farther from its generator than from any other generator.
    dist = np.linalg.norm(q[:, None, :] - x[None, :, :], axis=2)
    nearest = dist.min(axis=1)
    for i in uniq:
        if len(t.cells[i]) == 0:
            continue
        inside = shapely.contains_xy(shapely.Polygon(t.cells[i]), q[:, 0], q[:, 1])
        assert (dist[inside, i] <= nearest[inside] + 1e-9 * scale).all()


def _assert_same(t: Tessellation, r: Tessellation, area: ConvexArea) -> None:
    scale = np.sqrt(area.area_m2)
    np.testing.assert_array_equal(t.representatives, r.representatives)
    np.testing.assert_allclose(t.masses, r.masses, rtol=0, atol=1e-9 * scale**2)
    # A centroid is a moment over the mass: the moments agree to 1e-9 of the scale, so a sliver
    # cell's centroid only to that over its share of the area (hypothesis found one off by 8e-8).
    share = np.maximum(np.asarray(r.masses, dtype=float), 1e-300) / area.area_m2
    tol = 1e-9 * scale * np.maximum(1.0, 1.0 / share)
    diff = np.abs(np.asarray(t.centroids_enu_m) - np.asarray(r.centroids_enu_m)).max(axis=1)
    assert (diff <= tol).all(), (diff, tol)
    for a, b in zip(t.cells, r.cells):
        if len(a) == 0 or len(b) == 0:
            other = a if len(a) else b
            assert len(other) == 0 or abs(_signed_area(other)) <= 1e-9 * scale**2
            continue
        # Hausdorff distance, not a GEOS overlay (overlays can fail on nearly identical polygons).
        assert shapely.hausdorff_distance(shapely.Polygon(a), shapely.Polygon(b)) <= 1e-9 * scale


# -------------------------------------------------------------------- named cases
def test_one_vehicle_owns_the_whole_area():
    t = tessellate([[3.0, 3.0]], PENTAGON)
    assert shapely.Polygon(t.cells[0]).equals(PENTAGON.to_shapely())
    assert t.masses[0] == pytest.approx(42.5)
    np.testing.assert_allclose(t.centroids_enu_m[0], PENTAGON.centroid_enu_m, rtol=1e-14)


def test_one_vehicle_outside_the_area_still_owns_it():
    t = tessellate([[30.0, -3.0]], PENTAGON)
    assert t.masses[0] == pytest.approx(42.5)


def test_two_vehicles_split_along_their_bisector():
    t = tessellate([[1.0, 1.0], [3.0, 1.0]], RECT)
    assert shapely.Polygon(t.cells[0]).equals(shapely.box(0, 0, 2, 2))
    assert shapely.Polygon(t.cells[1]).equals(shapely.box(2, 0, 4, 2))
    np.testing.assert_allclose(t.masses, [4.0, 4.0])
    np.testing.assert_allclose(t.centroids_enu_m, [[1.0, 1.0], [3.0, 1.0]], atol=1e-15)


def test_collinear_vehicles_get_strips():
    x = np.column_stack([np.array([0.5, 1.0, 2.0, 3.5]), np.full(4, 1.0)])
    t = tessellate(x, RECT)
    # Strip boundaries at the midpoints 0.75, 1.5, 2.75.
    np.testing.assert_allclose(t.masses, 2.0 * np.diff([0.0, 0.75, 1.5, 2.75, 4.0]), rtol=1e-14)
    np.testing.assert_allclose(t.centroids_enu_m[:, 0], [0.375, 1.125, 2.125, 3.375], rtol=1e-14)
    _assert_invariants(t, RECT, x)


def test_collinear_vehicles_along_a_diagonal():
    x = np.array([[1.0, 1.0], [3.0, 3.0], [5.0, 5.0], [2.0, 2.0]])
    t = tessellate(x, PENTAGON)
    _assert_invariants(t, PENTAGON, x)
    _assert_same(t, tessellate_reference(x, PENTAGON), PENTAGON)


def test_coincident_vehicles_share_their_cell_and_its_centroid():
    x = np.array([[1.0, 1.0], [3.0, 1.0], [1.0, 1.0], [1.0, 1.0 + 1e-12]])
    t = tessellate(x, RECT)
    np.testing.assert_array_equal(t.representatives, [0, 1, 0, 0])
    for i in (2, 3):
        assert t.cells[i] is t.cells[0]
        assert t.masses[i] == t.masses[0] == pytest.approx(4.0)
        np.testing.assert_array_equal(t.centroids_enu_m[i], t.centroids_enu_m[0])
    np.testing.assert_allclose(t.centroids_enu_m[0], [1.0, 1.0], atol=1e-15)
    # The shared cell counts once in the cost.
    alone = tessellate(x[:2], RECT)
    assert coverage_cost(x, t) == pytest.approx(coverage_cost(x[:2], alone), rel=1e-14)
    _assert_invariants(t, RECT, x)


def test_all_vehicles_coincident():
    x = np.full((5, 2), 2.5)
    t = tessellate(x, PENTAGON)
    np.testing.assert_array_equal(t.representatives, 0)
    np.testing.assert_allclose(t.masses, 42.5)
    np.testing.assert_allclose(t.centroids_enu_m, np.tile(PENTAGON.centroid_enu_m, (5, 1)), rtol=1e-14)


def test_coincidence_tolerance_is_a_parameter():
    x = np.array([[1.0, 1.0], [1.0, 1.0 + 1e-6]])
    assert tessellate(x, RECT).representatives.tolist() == [0, 1]
    assert tessellate(x, RECT, coincident_tol_m=1e-5).representatives.tolist() == [0, 0]
    assert tessellate(np.array([[1.0, 1.0], [1.0, 1.0]]), RECT, coincident_tol_m=0.0).representatives.tolist() == [0, 0]


def test_generator_outside_the_area_owns_its_nearest_points_or_nothing():
    x = np.array([[-1.0, 1.0], [3.0, 1.0], [30.0, 30.0]])
    t = tessellate(x, RECT)
    assert shapely.Polygon(t.cells[0]).equals(shapely.box(0, 0, 1, 2))
    assert t.cells[2].shape == (0, 2)
    assert t.masses[2] == 0.0
    np.testing.assert_array_equal(t.centroids_enu_m[2], [30.0, 30.0])  # Lloyd keeps it still
    _assert_invariants(t, RECT, x)


def test_cells_keep_precision_far_from_the_enu_origin():
    shift = np.array([2.0e5, -3.0e5])
    x = np.random.default_rng(3).uniform(0.5, 7.5, (40, 2))
    far_area = ConvexArea.from_vertices(PENTAGON.vertices_enu_m + shift)
    t = tessellate(x + shift, far_area)
    t0 = tessellate(x, PENTAGON)
    np.testing.assert_allclose(t.masses, t0.masses, atol=1e-9)
    np.testing.assert_allclose(t.centroids_enu_m - shift, t0.centroids_enu_m, atol=1e-9)
    assert coverage_cost(x + shift, t) == pytest.approx(coverage_cost(x, t0), rel=1e-10)


def test_grid_of_vehicles_cocircular_everywhere():
    gx, gy = np.meshgrid(np.arange(1.0, 7.0), np.arange(1.0, 7.0))
    x = np.column_stack([gx.ravel(), gy.ravel()])
    t = tessellate(x, PENTAGON)
    _assert_invariants(t, PENTAGON, x)
    _assert_same(t, tessellate_reference(x, PENTAGON), PENTAGON)
    # Interior cells are unit squares with 4 vertices (repeated Voronoi vertices are merged).
    centre = np.flatnonzero((x == [3.0, 3.0]).all(axis=1))[0]
    assert len(t.cells[centre]) == 4
    assert t.masses[centre] == pytest.approx(1.0, rel=1e-14)


def test_many_random_vehicles_match_the_reference():
    rng = np.random.default_rng(11)
    x = rng.uniform(-0.5, 8.5, (150, 2))
    t = tessellate(x, PENTAGON)
    _assert_same(t, tessellate_reference(x, PENTAGON), PENTAGON)
    assert t.masses[_unique_cells(t)].sum() == pytest.approx(42.5, rel=1e-12)


def _adversarial(kind: str, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 30))
    x = rng.uniform(0.0, 8.0, (n, 2))
    if kind == "needle":  # two generators 1e-8 m apart (above the coincidence tolerance)
        x[1] = x[0] + rng.normal(0.0, 1e-8, 2)
    elif kind == "nearly-collinear":
        x = np.column_stack([x[:, 0], 3.0 + 1e-10 * rng.normal(size=n)])
    elif kind == "one-far-away":  # would spoil qhull's precision for the others
        x[0] = [1e5, -3e5]
    elif kind == "cocircular-with-centre":
        angle = rng.uniform(0.0, 2.0 * np.pi, n)
        x = np.vstack([np.column_stack([4 + 2 * np.cos(angle), 3 + 2 * np.sin(angle)]), [[4.0, 3.0]]])
    elif kind == "tiny-cluster":
        x = 4.0 + 1e-3 * x
    return x


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize(
    "kind", ["needle", "nearly-collinear", "one-far-away", "cocircular-with-centre", "tiny-cluster"]
)
def test_near_degenerate_scenes_match_the_reference(kind, seed):
    x = _adversarial(kind, seed)
    t = tessellate(x, PENTAGON)
    _assert_same(t, tessellate_reference(x, PENTAGON), PENTAGON)
    assert t.masses[_unique_cells(t)].sum() == pytest.approx(42.5, rel=1e-12)


def test_far_generators_own_nothing_and_change_nothing():
    x = np.array([[2.0, 2.0], [5.0, 3.0], [4.0, 6.0], [3e4, 1e4], [-2e5, 0.0]])
    t = tessellate(x, PENTAGON)
    near = tessellate(x[:3], PENTAGON)
    np.testing.assert_allclose(t.masses[:3], near.masses, rtol=1e-14)
    assert t.cells[3].shape == (0, 2) and t.cells[4].shape == (0, 2)
    np.testing.assert_array_equal(t.centroids_enu_m[3:], x[3:])


@pytest.mark.parametrize("density", [UniformDensity(), GAUSS], ids=["uniform", "gaussian"])
def test_many_swarms_at_once_equal_one_call_per_swarm(density):
    rng = np.random.default_rng(13)
    swarms = [
        rng.uniform(0.5, 7.5, (40, 2)),
        np.array([[3.0, 3.0]]),  # one vehicle: the whole area
        np.array([[2.0, 2.0], [2.0, 2.0], [5.0, 5.0]]),  # coincident
        np.column_stack([np.linspace(1, 7, 5), np.full(5, 3.0)]),  # collinear
        np.array([[2.0, 2.0], [4e4, 0.0]]),  # far away
    ]
    together = tessellate_many(swarms, PENTAGON, density)
    assert len(together) == len(swarms)
    for x, t in zip(swarms, together):
        alone = tessellate(x, PENTAGON, density)
        np.testing.assert_array_equal(t.representatives, alone.representatives)
        np.testing.assert_allclose(t.masses, alone.masses, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(t.centroids_enu_m, alone.centroids_enu_m, rtol=1e-14, atol=1e-14)
        for a, b in zip(t.cells, alone.cells):
            np.testing.assert_array_equal(a, b)


def test_tessellate_many_names_the_bad_swarm():
    with pytest.raises(PlannerInputError, match=r"positions_per_swarm\[1\]\[0\] = \(nan, 1.0\)"):
        tessellate_many([np.ones((2, 2)), [[np.nan, 1.0]]], PENTAGON)
    with pytest.raises(PlannerInputError, match="at least one swarm"):
        tessellate_many([], PENTAGON)
    with pytest.raises(PlannerInputError, match="sequence of \\(n, 2\\) arrays"):
        tessellate_many(np.ones((3, 2)), PENTAGON)


def test_qhull_failure_falls_back_to_the_robust_path(monkeypatch):
    x = np.random.default_rng(5).uniform(0.5, 7.5, (25, 2))
    fast = tessellate(x, PENTAGON)

    def broken(*args, **kwargs):
        raise QhullError("simulated")

    monkeypatch.setattr(voronoi, "Delaunay", broken)
    robust = tessellate(x, PENTAGON)
    _assert_same(robust, fast, PENTAGON)


def test_arrays_are_read_only():
    t = tessellate([[1.0, 1.0], [3.0, 1.0]], RECT)
    for arr in (t.masses, t.centroids_enu_m, t.cells[0], t.generators_enu_m):
        with pytest.raises(ValueError):
            arr[0] = 0.0


# -------------------------------------------------------------------- densities
def test_non_uniform_masses_and_centroids_come_from_the_density():
    x = np.random.default_rng(2).uniform(0.5, 7.5, (12, 2))
    t = tessellate(x, PENTAGON, GAUSS)
    total, _, _ = GAUSS.moments(PENTAGON.vertices_enu_m)
    assert t.masses[_unique_cells(t)].sum() == pytest.approx(total, rel=1e-10)
    for i in range(len(x)):
        m, s1, _ = GAUSS.moments(t.cells[i])
        assert t.masses[i] == pytest.approx(m, rel=1e-10)
        np.testing.assert_allclose(t.centroids_enu_m[i], s1 / m, atol=1e-9)
        assert shapely.Polygon(t.cells[i]).distance(shapely.Point(t.centroids_enu_m[i])) <= 1e-9
    _assert_same(t, tessellate_reference(x, PENTAGON, GAUSS), PENTAGON)


def test_narrow_gaussian_without_floor_keeps_every_centroid_in_its_cell():
    # Most cells sit many standard deviations from the mean, where the closed form cancels and the
    # tail integration takes over: masses stay positive, centroids inside their cells.
    density = GaussianMixtureDensity([1.0], [[3.0, 3.0]], [[[0.1, 0.03], [0.03, 0.05]]])
    x = np.random.default_rng(12).uniform(0.0, 8.0, (400, 2))
    x = x[PENTAGON.contains(x)]
    t = tessellate(x, PENTAGON, density)
    uniq = _unique_cells(t)
    assert t.masses[uniq].sum() == pytest.approx(density.moments(PENTAGON.vertices_enu_m)[0], rel=1e-9)
    assert (t.masses > 0).all()
    for cell, centre in zip(t.cells, t.centroids_enu_m):
        assert shapely.Polygon(cell).distance(shapely.Point(centre)) <= 1e-9


def test_raster_density_with_zero_cells_gives_a_still_generator():
    raster = RasterDensity(origin_enu_m=[0.0, 0.0], cell_size_m=1.0, values=[[1.0, 1.0, 0.0, 0.0]] * 2)
    x = np.array([[1.0, 1.0], [3.0, 1.0]])
    t = tessellate(x, RECT, raster)
    np.testing.assert_allclose(t.masses, [4.0, 0.0])
    np.testing.assert_array_equal(t.centroids_enu_m[1], [3.0, 1.0])


class _ProtocolOnlyDensity:
    """A density with nothing but the protocol's moments(polygon), about the origin."""

    def moments(self, polygon_enu_m):
        return UniformDensity(3.0).moments(polygon_enu_m)


def test_a_density_with_only_the_protocol_method_works():
    x = np.random.default_rng(4).uniform(0.5, 7.5, (10, 2))
    t = tessellate(x, PENTAGON, _ProtocolOnlyDensity())
    u = tessellate(x, PENTAGON, UniformDensity(3.0))
    np.testing.assert_allclose(t.masses, u.masses, rtol=1e-12)
    np.testing.assert_allclose(t.centroids_enu_m, u.centroids_enu_m, atol=1e-12)
    assert coverage_cost(x, t, _ProtocolOnlyDensity()) == pytest.approx(
        coverage_cost(x, u, UniformDensity(3.0)), rel=1e-10
    )


# -------------------------------------------------------------------- cost
def _grid_cost(x: np.ndarray, area: ConvexArea, value_at, n: int = 1200) -> float:
    lo, hi = np.array(area.bounds[:2]), np.array(area.bounds[2:])
    xs = np.linspace(lo[0], hi[0], n + 1)
    ys = np.linspace(lo[1], hi[1], n + 1)
    xc, yc = np.meshgrid(0.5 * (xs[:-1] + xs[1:]), 0.5 * (ys[:-1] + ys[1:]))
    q = np.column_stack([xc.ravel(), yc.ravel()])
    q = q[shapely.contains_xy(area.to_shapely(), q[:, 0], q[:, 1])]
    d2 = np.full(len(q), np.inf)
    for xi in x:
        d2 = np.minimum(d2, ((q - xi) ** 2).sum(axis=1))
    return float((d2 * value_at(q)).sum() * (xs[1] - xs[0]) * (ys[1] - ys[0]))


@pytest.mark.parametrize("density", [UniformDensity(), GAUSS], ids=["uniform", "gaussian"])
def test_cost_closed_form_matches_numerical_integration(density):
    x = np.random.default_rng(8).uniform(0.5, 7.5, (9, 2))
    t = tessellate(x, PENTAGON, density)
    assert coverage_cost(x, t, density) == pytest.approx(_grid_cost(x, PENTAGON, density.value_at), rel=1e-3)


def test_cost_is_the_closed_form_from_the_three_moments():
    x = np.random.default_rng(9).uniform(0.5, 7.5, (7, 2))
    t = tessellate(x, PENTAGON, GAUSS)
    want = 0.0
    for xi, cell in zip(x, t.cells):
        m, s1, s2 = GAUSS.moments(cell)  # about the origin, as the contract states them
        want += (xi @ xi) * m - 2.0 * xi @ s1 + s2
    assert coverage_cost(x, t, GAUSS) == pytest.approx(want, rel=1e-9)


def test_cost_falls_as_lloyd_iterates():
    x = np.random.default_rng(10).uniform(1.0, 3.0, (6, 2))
    costs = []
    for _ in range(15):
        t = tessellate(x, PENTAGON)
        costs.append(coverage_cost(x, t))
        x = np.array(t.centroids_enu_m)
    assert all(b <= a + 1e-12 for a, b in zip(costs, costs[1:]))


# -------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("positions", "message"),
    [
        ([[1.0, 1.0], [np.nan, 2.0]], r"positions_enu_m\[1\] = \(nan, 2.0\) is not finite"),
        ([[1.0, 1.0], [np.inf, 2.0]], r"positions_enu_m\[1\] .* is not finite"),
        ([1.0, 2.0], r"positions_enu_m must have shape \(n, 2\), got \(2,\)"),
        ([[1.0, 2.0, 3.0]], r"positions_enu_m must have shape \(n, 2\), got \(1, 3\)"),
        (np.zeros((0, 2)), r"positions_enu_m must hold at least one generator"),
        ([["a", 1.0]], r"positions_enu_m must be an \(n, 2\) array of numbers"),
    ],
)
def test_bad_positions_raise_planner_input_error(positions, message):
    with pytest.raises(PlannerInputError, match=message):
        tessellate(positions, PENTAGON)
    with pytest.raises(PlannerInputError, match=message):
        tessellate_reference(positions, PENTAGON)


def test_other_bad_arguments():
    with pytest.raises(PlannerInputError, match="area must be a planner.area.ConvexArea"):
        tessellate([[1.0, 1.0]], [(0, 0), (1, 0), (0, 1)])
    with pytest.raises(PlannerInputError, match="density must have a moments"):
        tessellate([[1.0, 1.0]], PENTAGON, density=3.0)
    with pytest.raises(PlannerInputError, match="coincident_tol_m"):
        tessellate([[1.0, 1.0]], PENTAGON, coincident_tol_m=-1.0)
    t = tessellate([[1.0, 1.0], [2.0, 2.0]], PENTAGON)
    with pytest.raises(PlannerInputError, match="has 3 generators but the tessellation has 2"):
        coverage_cost(np.ones((3, 2)), t)
    with pytest.raises(PlannerInputError, match=r"positions_enu_m\[0\]"):
        coverage_cost([[np.nan, 1.0], [2.0, 2.0]], t)


# -------------------------------------------------------------------- properties
@st.composite
def scenes(draw):
    """An area (the pentagon or a random convex hull) and generators on a 1 cm grid, with deliberate
    duplicates, collinear runs and points outside the area."""
    if draw(st.booleans()):
        area = PENTAGON
    else:
        pts = draw(st.lists(st.tuples(st.integers(0, 800), st.integers(0, 800)), min_size=3, max_size=8))
        hull = shapely.MultiPoint(np.array(pts, dtype=float) / 100.0).convex_hull
        if hull.geom_type != "Polygon" or hull.area < 0.5:
            area = PENTAGON
        else:
            area = ConvexArea.from_vertices(np.array(hull.exterior.coords)[:-1])
    n = draw(st.integers(1, 25))
    cm = st.integers(-100, 900)
    x = np.array(draw(st.lists(st.tuples(cm, cm), min_size=n, max_size=n)), dtype=float) / 100.0
    kind = draw(st.sampled_from(["free", "duplicates", "collinear", "grid"]))
    if kind == "duplicates" and n > 1:
        idx = draw(st.lists(st.integers(0, n - 1), min_size=n, max_size=n))
        x = x[idx]
    elif kind == "collinear":
        t = x[:, 0]
        x = np.column_stack([t, 0.5 * t + 1.0])
    elif kind == "grid":
        x = np.round(x)
    return area, x


@settings(max_examples=200, deadline=None)
@given(scenes())
def test_tessellation_invariants_and_reference_agreement(scene):
    area, x = scene
    t = tessellate(x, area)
    _assert_invariants(t, area, x)
    _assert_same(t, tessellate_reference(x, area), area)
    cost = coverage_cost(x, t)
    assert np.isfinite(cost) and cost >= 0.0


def test_a_rounding_sliver_counts_as_an_empty_cell():
    # Found by hypothesis: the generator just outside the area, below the edge its twin stands on,
    # is left a sliver of ~4e-16 m^2 by the all-pairs reference and nothing by the fast path.
    # Both must call it empty: mass 0 and the generator's own position as its centre.
    area = ConvexArea.from_vertices([[2.15, 0.0], [5.09, 7.06], [0.0, 6.52], [0.0, 0.0]])
    x = np.array([[0.0, 1.0], [0.0, -1.0]])
    fast, ref = tessellate(x, area), tessellate_reference(x, area)
    _assert_same(fast, ref, area)
    for t in (fast, ref):
        assert t.masses[1] == 0.0
        np.testing.assert_array_equal(t.centroids_enu_m[1], x[1])
        assert t.masses[0] == pytest.approx(area.area_m2, rel=1e-12)
