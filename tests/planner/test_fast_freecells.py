"""The compiled cut of the cells by F (`planner.fast_freecells`, `tessellate_free_many`'s default
path) against the shapely path (`planner.freecells._tessellate_free_shapely`), kept as the oracle.

What "equal" means here: masses and polar moments within 1e-9 of their own value (1e-5 for the
non-uniform densities, whose moments cancel on slivers far from a component's mean), plus 1e-12 of
the convex cell's (1e-10 for polar moments), grown to a cell of at least 1 m across (the rounding-residue regime: a cut
leaving a sliver of the cell); centres of mass within 1e-9 of the cell's size (at least 1 m). Measured over 300 random scenes of the small
L (uniform, Gaussian-mixture and raster densities): masses within 3.4e-11 of their own value
(3e-13 of the convex cell's), centres within 5e-11 of the cell's size; the free parts' geometry
within 1e-9 (Hausdorff)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.area import ConvexArea
from planner.density import GaussianMixtureDensity, RasterDensity, UniformDensity
from planner.errors import FreeSpaceError
from planner.fast_freecells import CUT, EMPTY, WHOLE, cut_cells, free_pieces
from planner.freecells import FreeTessellation, _tessellate_free_shapely, tessellate_free_many
from planner.freespace import FreeSpace
from planner.voronoi import _moments_batch, _validated_swarms

# The small L of test_freecells (10 m arms, a square zone and a circle).
L_SHAPE = [(0, 0), (10, 0), (10, 4), (4, 4), (4, 10), (0, 10)]
FIELD = FreeSpace.from_vertices(
    L_SHAPE, holes=[[(6.0, 1.0), (8.0, 1.0), (8.0, 2.5), (6.0, 2.5)]], circles=[((2.0, 7.0), 1.0)]
)
# configs/plan_l_field_zones.yaml's L (80 m arms, 30 m wide, the shed and the tree), and the
# bench's 10 x 100 version of it (scaled about the origin by sqrt(1000 / 11)).
MISSION_L = FreeSpace.from_vertices(
    [(0, 0), (80, 0), (80, 30), (30, 30), (30, 80), (0, 80)],
    holes=[[(50.0, 9.0), (66.0, 9.0), (66.0, 21.0), (50.0, 21.0)]],
    circles=[((15.0, 55.0), 6.0)],
)
BIG_K = math.sqrt(1000 / 11)
BIG_L = FreeSpace.from_vertices(MISSION_L.outer_enu_m * BIG_K, holes=[h * BIG_K for h in MISSION_L.holes_enu_m])
DENSITIES = {
    "uniform": UniformDensity(1.7),
    "mixture": GaussianMixtureDensity(
        [3.0, 1.0],
        [[2.0, 2.0], [8.0, 3.0]],
        [[[4.0, 0.5], [0.5, 2.0]], [[1.0, 0.0], [0.0, 1.0]]],
        floor_per_m2=0.05,
    ),
    "raster": RasterDensity(
        origin_enu_m=[-3.5, -3.5], cell_size_m=1.7, values=np.random.default_rng(3).random((11, 11)) + 0.1
    ),
}


def _convex_moments(t: FreeTessellation, i: int, density) -> tuple[float, float, float]:
    """(mass, polar moment about the generator, size) of generator i's convex cell, the first two
    as a cell of at least 1 m across would have them (the scale of the absolute tolerances)."""
    cell = t.base.cells[i]
    if len(cell) < 3:
        return 0.0, 0.0, 1.0
    m, _, s2 = _moments_batch(density, cell, np.array([0, len(cell)]), t.generators_enu_m[i : i + 1])
    extent = float(np.ptp(cell, axis=0).max())
    size = max(1.0, extent)
    # A cell under 1 m across keeps the rounding of coordinates of metres: its residue regime is
    # a 1 m cell's (a 5 mm cell of a Gaussian mixture's tail: 2e-14 on 1e-6, seed 49).
    grow = (size / extent) ** 2 if extent > 0 else 1.0
    return float(m[0]) * grow, float(s2[0]) * grow**2, size


def assert_equal_to_shapely(positions, area: ConvexArea, free: FreeSpace, density) -> tuple[FreeTessellation, ...]:
    """The compiled path equals the shapely path (the module docstring's tolerances); returns it."""
    got = tessellate_free_many(positions, area, free, density)
    want = _tessellate_free_shapely(_validated_swarms(positions), area, free, density)
    assert len(got) == len(want)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g.generators_enu_m, w.generators_enu_m)
        np.testing.assert_array_equal(g.representatives, w.representatives)
        # A non-uniform density is integrated over each path's own pieces: a Gaussian mixture's
        # analytic moments about a generator metres from the component's mean cancel on a sliver
        # (relative 2e-8 on masses, seeds 14 and 49; 2.4e-6 on a 0.0003 m^2 piece's polar moment,
        # seed 315): that conditioning, not the cut, bounds the agreement there.
        uniform = isinstance(density, UniformDensity)
        rtol = 1e-9 if uniform else 1e-5
        for i in range(w.n_generators):
            mv, pv, size = _convex_moments(w, i, density)
            assert abs(g.masses[i] - w.masses[i]) <= rtol * abs(w.masses[i]) + 1e-12 * mv, (i, g.masses[i], w.masses[i])
            # A sliver's polar moment about a generator metres away cancels more: 3.6e-12 of the
            # convex cell's (seed 315: a 0.0003 m^2 free part of a 1.9 m cell of a mixture).
            assert abs(g.polar_moments[i] - w.polar_moments[i]) <= rtol * abs(w.polar_moments[i]) + 1e-10 * pv
            if w.masses[i] > 1e-9 * mv:  # a centre, not a ratio of rounding residues
                atol = 1e-9 * size if uniform else 1e-5 * size
                np.testing.assert_allclose(g.centroids_enu_m[i], w.centroids_enu_m[i], rtol=0.0, atol=atol)
            if w.masses[i] == 0.0 and g.masses[i] == 0.0:
                np.testing.assert_array_equal(g.centroids_enu_m[i], g.generators_enu_m[i])
    return got


def assert_same_free_cells(got: FreeTessellation, want: FreeTessellation, fresh: FreeTessellation) -> None:
    """The lazily built free parts (all at once in `got`, one by one in `fresh`, another
    compiled tessellation of the same scene) are the shapely path's (Hausdorff 1e-9), slivers
    aside: a cut the compiled path finds empty may be a rounding sliver on the shapely path."""
    for i, (a, b) in enumerate(zip(got.free_cells, want.free_cells)):
        assert fresh.free_cell(i).equals_exact(a, tolerance=0.0)
        if a.is_empty or b.is_empty:
            assert a.is_empty and (b.is_empty or b.area <= 1e-12 * max(shapely.Polygon(got.base.cells[i]).area, 1.0))
            continue
        assert shapely.hausdorff_distance(a, b) <= 1e-9 * max(1.0, math.sqrt(a.area))


def _positions(rng: np.random.Generator, free: FreeSpace, counts: list[int], pad: float) -> list[np.ndarray]:
    """Random generators over F's box (padded: some outside the area), some put in the zones'
    centres and on zone vertices (cells wholly in a zone, cells touching one)."""
    lo_e, lo_n, hi_e, hi_n = free.bounds
    span = max(hi_e - lo_e, hi_n - lo_n)
    out = []
    specials = [h.mean(axis=0) for h in free.holes_enu_m] + [h[0] for h in free.holes_enu_m]
    for k in counts:
        x = rng.uniform([lo_e - pad * span, lo_n - pad * span], [hi_e + pad * span, hi_n + pad * span], size=(k, 2))
        for j in range(k):
            if specials and rng.random() < 0.15:
                x[j] = specials[int(rng.integers(len(specials)))] + rng.normal(0.0, 1e-3 * span, 2)
        out.append(x)
    return out


@settings(max_examples=60, deadline=None, derandomize=True)  # see the note above the random-areas test
@given(
    seed=st.integers(0, 2**32 - 1),
    counts=st.lists(st.integers(1, 14), min_size=1, max_size=4),
    name=st.sampled_from(sorted(DENSITIES)),
    wide=st.booleans(),
)
def test_compiled_cut_equals_shapely_on_the_small_l(seed, counts, name, wide):
    rng = np.random.default_rng(seed)
    area = ConvexArea.from_vertices([(-3, -3), (13, -3), (13, 13), (-3, 13)]) if wide else FIELD.hull_area
    positions = _positions(rng, FIELD, counts, 0.3 if wide else 0.0)
    got = assert_equal_to_shapely(positions, area, FIELD, DENSITIES[name])
    want = _tessellate_free_shapely(_validated_swarms(positions), area, FIELD, DENSITIES[name])
    fresh = tessellate_free_many(positions, area, FIELD, DENSITIES[name])
    for g, w, f in zip(got, want, fresh):
        assert_same_free_cells(g, w, f)


@settings(max_examples=25, deadline=None, derandomize=True)  # see the note above the random-areas test
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 120), swarms=st.integers(1, 4))
def test_compiled_cut_equals_shapely_on_the_mission_l_and_its_10x100_scale(seed, n, swarms):
    rng = np.random.default_rng(seed)
    for free in (MISSION_L, BIG_L):
        positions = _positions(rng, free, [n] * swarms, 0.0)
        assert_equal_to_shapely(positions, free.hull_area, free, UniformDensity())


def _random_free_space(rng: np.random.Generator) -> FreeSpace | None:
    """A star-shaped outer ring (often non-convex) with up to 5 zones (polygons and circles)
    inside it, apart; None when the draw is not a valid F."""
    n = int(rng.integers(3, 13))
    angles = np.sort(rng.uniform(0.0, 2 * np.pi, n))
    radii = rng.uniform(0.4, 1.0, n) * 50.0
    outer = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]) + rng.uniform(-100, 100, 2)
    poly = shapely.Polygon(outer)
    if not poly.is_valid or poly.area < 100.0:
        return None
    holes: list[np.ndarray] = []
    circles: list[tuple[np.ndarray, float]] = []
    taken: list[shapely.Geometry] = []
    for _ in range(int(rng.integers(0, 6))):
        lo_e, lo_n, hi_e, hi_n = poly.bounds
        c = rng.uniform([lo_e, lo_n], [hi_e, hi_n])
        room = float(poly.exterior.distance(shapely.Point(c))) if poly.contains(shapely.Point(c)) else 0.0
        size = 0.7 * min([room] + [float(t.distance(shapely.Point(c))) for t in taken])
        if size < 1.0:
            continue
        if rng.random() < 0.5:
            m = int(rng.integers(3, 9))
            a = np.sort(rng.uniform(0.0, 2 * np.pi, m))
            ring = c + np.column_stack([np.cos(a), np.sin(a)]) * rng.uniform(0.3, 1.0, (m, 1)) * size
            if not shapely.Polygon(ring).is_valid or shapely.Polygon(ring).area < 1e-3:
                continue
            holes.append(ring)
            taken.append(shapely.Polygon(ring))
        else:
            r = float(rng.uniform(0.3, 0.9)) * size - 0.1  # its polygon grows it by the chord error
            if r < 0.2:
                continue
            circles.append((c, r))
            taken.append(shapely.Point(c).buffer(r + 0.1))
    try:
        return FreeSpace.from_vertices(outer, holes=holes, circles=circles)
    except FreeSpaceError:
        return None


# The same examples on every run, developer's or CI's: random exploration of this space (800
# examples) finds rare mismatches that are not rounding of the comparison but open questions of
# the compiled cut (`test_known_mismatches_of_the_compiled_cut_in_random_areas` below); a
# newcomer's first run must not meet them at random.
@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 2**32 - 1),
    counts=st.lists(st.integers(1, 30), min_size=1, max_size=3),
    name=st.sampled_from(sorted(DENSITIES)),
    wide=st.booleans(),
)
def test_compiled_cut_equals_shapely_in_random_areas_with_zones(seed, counts, name, wide):
    rng = np.random.default_rng(seed)
    free = _random_free_space(rng)
    if free is None:
        return
    area = free.hull_area
    if wide:
        lo_e, lo_n, hi_e, hi_n = free.bounds
        area = ConvexArea.from_vertices(
            [(lo_e - 20, lo_n - 20), (hi_e + 20, lo_n - 20), (hi_e + 20, hi_n + 20), (lo_e - 20, hi_n + 20)]
        )
    density = DENSITIES[name]
    if name == "mixture":  # the mixture's components where this F lies
        c = free.outer_enu_m.mean(axis=0)
        density = GaussianMixtureDensity(
            [3.0, 1.0], [c, c + 10.0], [[[400.0, 50.0], [50.0, 200.0]], [[100.0, 0.0], [0.0, 100.0]]], floor_per_m2=0.05
        )
    elif name == "raster":
        lo = free.outer_enu_m.min(axis=0) - 25.0
        density = RasterDensity(origin_enu_m=lo, cell_size_m=9.3, values=rng.random((16, 16)) + 0.1)
    positions = _positions(rng, free, counts, 0.1 if wide else 0.0)
    got = assert_equal_to_shapely(positions, area, free, density)
    want = _tessellate_free_shapely(_validated_swarms(positions), area, free, density)
    fresh = tessellate_free_many(positions, area, free, density)
    for g, w, f in zip(got, want, fresh):
        assert_same_free_cells(g, w, f)


@pytest.mark.xfail(strict=True, reason="open: free parts of slivers (Hausdorff, emptiness) differ from shapely's")
@pytest.mark.parametrize(
    ("seed", "counts", "name"),
    [(3975325, [1, 1], "raster"), (1000000, [12, 5], "raster"), (260, [26], "mixture")],
)
def test_known_mismatches_of_the_compiled_cut_in_random_areas(seed, counts, name):
    """Found by 800-example runs of the test above: the lazily built free parts differ from the
    shapely path's beyond `assert_same_free_cells`' tolerances (masses and centres agree). Strict:
    once fixed, this says so."""
    test_compiled_cut_equals_shapely_in_random_areas_with_zones.hypothesis.inner_test(
        seed=seed, counts=counts, name=name, wide=False
    )


@pytest.mark.xfail(strict=True, reason="open: a cut cell's centre 7.4e-9 m from shapely's (tolerance 1e-9 m)")
def test_known_mismatch_of_the_compiled_cut_on_the_mission_l() -> None:
    """Found by a developer's run (seed 155, 18 vehicles in 2 swarms, uniform density)."""
    test_compiled_cut_equals_shapely_on_the_mission_l_and_its_10x100_scale.hypothesis.inner_test(
        seed=155, n=18, swarms=2
    )


def _states(t: FreeTessellation) -> np.ndarray:
    state = t._cells._state
    assert state is not None  # the compiled path's
    return state


def test_a_cell_wholly_inside_a_zone_is_empty_and_its_generator_stands_still():
    # A generator at a big square zone's centre, ringed by eight others close in: its cell is in the zone.
    free = FreeSpace.from_vertices(
        [(0, 0), (40, 0), (40, 40), (0, 40)], holes=[[(10, 10), (30, 10), (30, 30), (10, 30)]]
    )
    ring = [(20 + 6 * math.cos(a), 20 + 6 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)]
    x = np.array([(20.0, 20.0), *ring, (5.0, 5.0), (35.0, 35.0)])
    (t,) = assert_equal_to_shapely([x], free.hull_area, free, UniformDensity())
    assert t.masses[0] == 0.0 and t.polar_moments[0] == 0.0
    np.testing.assert_array_equal(t.centroids_enu_m[0], x[0])
    assert _states(t)[0] == EMPTY
    assert t.free_cell(0).is_empty and t.own_piece(0).is_empty
    assert t.masses.sum() == pytest.approx(free.area_m2, rel=1e-12)


def test_a_cell_split_in_two_by_a_zone_keeps_both_pieces_and_owns_the_one_it_is_in():
    # Five generators in a row: vertical strips 2 m wide; a bar zone across the middle strip.
    free = FreeSpace.from_vertices(
        [(0, 0), (10, 0), (10, 10), (0, 10)], holes=[[(3.5, 6.0), (6.5, 6.0), (6.5, 6.5), (3.5, 6.5)]]
    )
    x = np.array([(1.0, 5.0), (3.0, 5.0), (5.0, 5.0), (7.0, 5.0), (9.0, 5.0)])
    (t,) = assert_equal_to_shapely([x], free.hull_area, free, UniformDensity())
    assert _states(t)[2] == CUT
    cell = t.free_cells[2]
    assert isinstance(cell, shapely.MultiPolygon) and len(shapely.get_parts(cell)) == 2
    assert t.masses[2] == pytest.approx(2.0 * 10.0 - 2.0 * 0.5, rel=1e-12)
    piece = t.own_piece(2)
    assert isinstance(piece, shapely.Polygon) and piece.covers(shapely.Point(x[2]))
    assert piece.area == pytest.approx(2.0 * 6.0, rel=1e-12)
    assert _states(t)[0] == WHOLE and t.masses[0] == pytest.approx(20.0, rel=1e-12)


def test_a_cell_round_a_zone_has_a_hole_and_the_notch_of_the_l_splits_one():
    # The zone inside generator 0's cell: a Polygon with a hole; (7, 7) owns both arms' ends.
    free = FreeSpace.from_vertices([(0, 0), (10, 0), (10, 10), (0, 10)], circles=[((2.5, 2.5), 1.0)])
    (t,) = assert_equal_to_shapely([np.array([(2.5, 2.0), (8.0, 8.0)])], free.hull_area, free, UniformDensity())
    assert len(t.free_cells[0].interiors) == 1
    (t,) = assert_equal_to_shapely([np.array([(7.0, 7.0), (1.0, 1.0)])], FIELD.hull_area, FIELD, UniformDensity())
    assert isinstance(t.free_cells[0], shapely.MultiPolygon) and len(shapely.get_parts(t.free_cells[0])) == 2


@pytest.mark.parametrize("name", sorted(DENSITIES))
def test_generators_outside_f_in_a_zone_beyond_the_l_and_beyond_the_area(name):
    area = ConvexArea.from_vertices([(-5, -5), (15, -5), (15, 15), (-5, 15)])
    x = np.array([(7.0, 1.75), (2.0, 7.0), (8.0, 8.0), (-4.0, 12.0), (40.0, -30.0), (1.0, 1.0), (3.0, 2.0)])
    (t,) = assert_equal_to_shapely([x], area, FIELD, DENSITIES[name])
    # The far generator owns nothing of the area; the one beyond the L only what lies outside F.
    assert t.masses[4] == 0.0 and t.masses[3] == 0.0
    np.testing.assert_array_equal(t.centroids_enu_m[3], x[3])
    assert t.masses[0] > 0.0  # in the square zone: the rest of its cell is its own


def test_coincident_generators_share_a_cell_through_the_shapely_path():
    x = np.array([(1.0, 1.0), (1.0, 1.0), (3.0, 2.0), (1.0 + 1e-12, 1.0)])
    (t,) = tessellate_free_many([x], FIELD.hull_area, FIELD, UniformDensity())
    (w,) = _tessellate_free_shapely(_validated_swarms([x]), FIELD.hull_area, FIELD, UniformDensity())
    np.testing.assert_array_equal(t.masses, w.masses)
    np.testing.assert_array_equal(t.representatives, [0, 0, 2, 0])
    assert t.masses[1] == t.masses[0] > 0.0 and t.polar_moments[1] == 0.0
    assert t._cells._state is None  # the shapely path's cells, given


@settings(max_examples=30, deadline=None, derandomize=True)  # see the note above the random-areas test
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40))
def test_in_cells_is_whether_the_free_cell_covers_a_point_of_f(seed, n):
    rng = np.random.default_rng(seed)
    (t,) = tessellate_free_many([rng.uniform(0, 10, size=(n, 2))], FIELD.hull_area, FIELD, UniformDensity())
    inner = FIELD.polygon.buffer(-0.05)
    for _ in range(5):
        pts = rng.uniform(0, 10, size=(n, 2))
        pts = np.where(shapely.covers(inner, shapely.points(pts))[:, None], pts, t.centroids_enu_m)
        keep = shapely.covers(inner, shapely.points(pts))
        want = shapely.covers(np.asarray(t.free_cells, dtype=object), shapely.points(pts))
        np.testing.assert_array_equal(t.in_cells(pts)[keep], want[keep])


def test_the_decomposition_tiles_f_and_is_cached_on_it():
    pieces = free_pieces(BIG_L)
    assert free_pieces(BIG_L) is pieces
    tri = pieces.triangles
    area = 0.5 * np.sum(
        (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
        - (tri[:, 1, 1] - tri[:, 0, 1]) * (tri[:, 2, 0] - tri[:, 0, 0])
    )
    assert area == pytest.approx(BIG_L.area_m2, rel=1e-12)
    assert len(pieces.edges) == sum(len(r) for r in (BIG_L.outer_enu_m, *BIG_L.holes_enu_m))


def test_cut_cells_grows_its_piece_buffers():
    # Many cells, every one cut: the kernel's first buffers are too small for the pieces of a
    # triangulation this fine, and the call grows them.
    circles = [((x, y), 0.3) for x in np.arange(1.0, 10.0, 1.0) for y in np.arange(1.0, 10.0, 1.0)]
    free = FreeSpace.from_vertices([(0, 0), (10, 0), (10, 10), (0, 10)], circles=circles)
    rng = np.random.default_rng(4)
    (t,) = assert_equal_to_shapely([rng.uniform(0, 10, size=(6, 2))], free.hull_area, free, DENSITIES["raster"])
    pos = np.ascontiguousarray(t.generators_enu_m)
    buf = np.zeros((6, 16, 2))
    count = np.zeros(6, dtype=np.int64)
    for i, cell in enumerate(t.base.cells):
        buf[i, : len(cell)] = cell - pos[i]
        count[i] = len(cell)
    state, moments, pieces = cut_cells(pos, buf, count, free, pieces=True)
    assert pieces is not None and len(pieces[2]) > 4 * 6 + 16  # more than the first buffer held
    np.testing.assert_allclose(moments[:, 0], [c.area for c in t.free_cells], rtol=1e-12)
    assert (state == CUT).all()
