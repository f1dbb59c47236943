"""Cells on a non-convex free space: moments over the free part against independent references."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.area import ConvexArea
from planner.density import GaussianMixtureDensity, RasterDensity, UniformDensity
from planner.freecells import coverage_cost_free, tessellate_free, tessellate_free_many
from planner.freespace import FreeSpace
from planner.voronoi import coverage_cost, tessellate

# An L of 10 m arms with a square zone and a circular one (the grid reference resolves them).
L_SHAPE = [(0, 0), (10, 0), (10, 4), (4, 4), (4, 10), (0, 10)]
FIELD = FreeSpace.from_vertices(
    L_SHAPE, holes=[[(6.0, 1.0), (8.0, 1.0), (8.0, 2.5), (6.0, 2.5)]], circles=[((2.0, 7.0), 1.0)]
)
GENERATORS = np.array([(1.0, 1.0), (5.0, 3.0), (9.0, 2.0), (2.0, 5.0), (3.0, 9.0)])
DENSITIES = {
    "uniform": UniformDensity(2.0),
    "mixture": GaussianMixtureDensity(
        [3.0, 1.0],
        [[2.0, 2.0], [8.0, 3.0]],
        [[[4.0, 0.5], [0.5, 2.0]], [[1.0, 0.0], [0.0, 1.0]]],
        floor_per_m2=0.05,
    ),
    "raster": RasterDensity(
        origin_enu_m=[-0.5, -0.5], cell_size_m=1.1, values=np.random.default_rng(3).random((11, 11)) + 0.1
    ),
}


def grid_reference(free: FreeSpace, gens: np.ndarray, density, h: float = 0.005):
    """Masses and centres of the free parts of the Voronoi cells, by the midpoint rule on a grid."""
    lo_e, lo_n, hi_e, hi_n = free.bounds
    e = np.arange(lo_e + h / 2, hi_e, h)
    n = np.arange(lo_n + h / 2, hi_n, h)
    ee, nn = np.meshgrid(e, n)
    pts = np.column_stack([ee.ravel(), nn.ravel()])
    pts = pts[shapely.contains_xy(free.polygon, pts[:, 0], pts[:, 1])]
    phi = density.value_at(pts) * h * h
    d = ((pts[:, None, :] - gens[None, :, :]) ** 2).sum(axis=2)
    owner = np.argmin(d, axis=1)
    mass = np.bincount(owner, phi, minlength=len(gens))
    first = np.column_stack([np.bincount(owner, phi * pts[:, k], minlength=len(gens)) for k in (0, 1)])
    return mass, first / mass[:, None]


@pytest.mark.parametrize("name", sorted(DENSITIES))
def test_free_cell_moments_match_a_fine_grid(name):
    density = DENSITIES[name]
    tess = tessellate_free(GENERATORS, FIELD.hull_area, FIELD, density)
    mass, centre = grid_reference(FIELD, GENERATORS, density)
    # Measured against the 5 mm grid: masses within 6e-6 relative, centres within 2e-5 m (all
    # three densities); asserted with margin: 1e-4 relative (the brief asked 1e-3), 1e-3 m.
    np.testing.assert_allclose(tess.masses, mass, rtol=1e-4)
    np.testing.assert_allclose(tess.centroids_enu_m, centre, atol=1e-3)


def test_uniform_free_cells_equal_shapely_areas_and_centroids():
    tess = tessellate_free(GENERATORS, FIELD.hull_area, FIELD, UniformDensity())
    for i in range(len(GENERATORS)):
        cell = tess.free_cells[i]
        assert tess.masses[i] == pytest.approx(cell.area, rel=1e-12)
        np.testing.assert_allclose(tess.centroids_enu_m[i], np.asarray(cell.centroid.coords)[0], atol=1e-9)
    assert tess.masses.sum() == pytest.approx(FIELD.area_m2, rel=1e-12)


def test_cells_in_several_pieces_and_a_generator_in_a_zone():
    # A generator in the L's notch owns the ends of both arms, in two pieces; one sits in a zone.
    tess = tessellate_free(np.array([(7.0, 7.0), (1.0, 1.0)]), FIELD.hull_area, FIELD, UniformDensity())
    assert isinstance(tess.free_cells[0], shapely.MultiPolygon)
    assert len(shapely.get_parts(tess.free_cells[0])) == 2
    assert isinstance(tess.own_piece(0), shapely.Polygon)
    assert tess.masses.sum() == pytest.approx(FIELD.area_m2, rel=1e-12)
    gens = np.array([(7.0, 7.0), (1.0, 1.0), (7.0, 1.8)])
    tess = tessellate_free(gens, FIELD.hull_area, FIELD, UniformDensity())
    assert tess.masses.sum() == pytest.approx(FIELD.area_m2, rel=1e-12)
    assert tess.masses[2] > 0.0  # the zone is cut out, the rest of its cell is still its own


def test_convex_free_space_without_zones_matches_the_convex_tessellation():
    square = ConvexArea.from_vertices([(0, 0), (10, 0), (10, 8), (0, 8)])
    free = FreeSpace.from_area(square)
    rng = np.random.default_rng(5)
    gens = rng.uniform([0, 0], [10, 8], size=(7, 2))
    for density in DENSITIES.values():
        ref = tessellate(gens, square, density)
        tess = tessellate_free(gens, square, free, density)
        np.testing.assert_allclose(tess.masses, ref.masses, rtol=1e-9)
        np.testing.assert_allclose(tess.centroids_enu_m, ref.centroids_enu_m, atol=1e-9)
        assert coverage_cost_free(tess) == pytest.approx(coverage_cost(gens, ref, density), rel=1e-9)


def test_coverage_cost_on_free_space_matches_a_grid():
    tess = tessellate_free(GENERATORS, FIELD.hull_area, FIELD, UniformDensity())
    h = 0.005
    lo_e, lo_n, hi_e, hi_n = FIELD.bounds
    ee, nn = np.meshgrid(np.arange(lo_e + h / 2, hi_e, h), np.arange(lo_n + h / 2, hi_n, h))
    pts = np.column_stack([ee.ravel(), nn.ravel()])
    pts = pts[shapely.contains_xy(FIELD.polygon, pts[:, 0], pts[:, 1])]
    d = ((pts[:, None, :] - GENERATORS[None, :, :]) ** 2).sum(axis=2)
    assert coverage_cost_free(tess) == pytest.approx(d.min(axis=1).sum() * h * h, rel=1e-3)


def test_many_swarms_equal_one_at_a_time():
    rng = np.random.default_rng(9)
    swarms = [rng.uniform(0, 4, size=(k, 2)) for k in (3, 4, 1)]
    many = tessellate_free_many(swarms, FIELD.hull_area, FIELD, DENSITIES["mixture"])
    for x, t in zip(swarms, many):
        one = tessellate_free(x, FIELD.hull_area, FIELD, DENSITIES["mixture"])
        np.testing.assert_allclose(t.masses, one.masses, rtol=1e-12)
        np.testing.assert_allclose(t.centroids_enu_m, one.centroids_enu_m, atol=1e-12)


def _cut_every_cell(positions, area, free, density):
    """The definition, cell by cell: each distinct convex cell cut by F with shapely's overlay,
    its moments by triangles (`free_moments`); (masses, centroids, polar, free cells) per swarm."""
    from planner.freecells import _areal, free_moments
    from planner.voronoi import tessellate_many

    out = []
    for t in tessellate_many(positions, area, UniformDensity()):
        first = np.flatnonzero(t.representatives == np.arange(t.n_generators))
        ptr = t.cell_indptr
        cells = [
            shapely.Polygon(t.cell_vertices_enu_m[ptr[c] : ptr[c + 1]])
            if ptr[c + 1] - ptr[c] >= 3
            else shapely.Polygon()
            for c in range(len(first))
        ]
        cut = [_areal(shapely.intersection(c, free.polygon)) for c in cells]
        mass, s1, polar = free_moments(cut, t.generators_enu_m[first], density)
        x = t.generators_enu_m[first]
        centre = np.where(mass[:, None] > 0.0, x + s1 / np.where(mass > 0.0, mass, 1.0)[:, None], x)
        slot = t.cell_slot
        out.append((mass[slot], centre[slot], [cut[k] for k in slot]))
    return out


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    counts=st.lists(st.integers(1, 12), min_size=1, max_size=3),
    name=st.sampled_from(["uniform", "mixture"]),
    wide=st.booleans(),
)
def test_cells_inside_f_skip_the_overlay_and_equal_every_cell_cut(seed, counts, name, wide):
    """`tessellate_free_many` takes a cell that F (joined with the outside of the area) covers as
    its own free part; against every cell cut by F: the same masses and centres to 1e-9, the
    same free cells to 1e-9 (Hausdorff). `wide`: an area larger than F's hull."""
    rng = np.random.default_rng(seed)
    area = ConvexArea.from_vertices([(-2, -2), (12, -2), (12, 12), (-2, 12)]) if wide else FIELD.hull_area
    lo, hi = (-2.0, 12.0) if wide else (0.0, 10.0)
    positions = [rng.uniform(lo, hi, size=(k, 2)) for k in counts]
    got = tessellate_free_many(positions, area, FIELD, DENSITIES[name])
    want = _cut_every_cell(positions, area, FIELD, DENSITIES[name])
    for t, (mass, centre, cells) in zip(got, want):
        np.testing.assert_allclose(t.masses, mass, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(t.centroids_enu_m, centre, rtol=0.0, atol=1e-9)
        for a, b in zip(t.free_cells, cells):
            assert a.is_empty == b.is_empty
            if not a.is_empty:
                assert shapely.hausdorff_distance(a, b) <= 1e-9
