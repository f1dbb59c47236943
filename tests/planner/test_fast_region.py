"""The compiled point and segment predicates (`planner.fast_region`) give shapely's `covers`."""

from __future__ import annotations

import numpy as np
import shapely
import shapely.affinity
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.fast_region import RegionIndex, covers_points, covers_segments
from planner.freepath import roadmap
from planner.freespace import FreeSpace

L_SHAPE = [(0, 0), (40, 0), (40, 15), (15, 15), (15, 40), (0, 40)]
ZONED = FreeSpace.from_vertices(L_SHAPE, holes=[[(22, 4), (30, 4), (30, 10), (22, 10)]], circles=[((7.0, 28.0), 3.0)])
# Two rooms joined by a passage 1 m wide: eroded by 0.75 m, two pieces.
ROOMS = FreeSpace.from_vertices(
    [
        (0, 0),
        (10, 0),
        (10, 4.5),
        (12, 4.5),
        (12, 0),
        (22, 0),
        (22, 10),
        (12, 10),
        (12, 5.5),
        (10, 5.5),
        (10, 10),
        (0, 10),
    ]
)


def _regions() -> dict[str, shapely.Geometry]:
    return {
        "zoned F": ZONED.polygon,
        "zoned F_r": ZONED.inflated(0.75),
        "zoned M (mitred)": roadmap(ZONED, 0.75).targets,
        "rooms F_r (two pieces)": ROOMS.inflated(0.75),
        "empty": ZONED.polygon.buffer(-100.0),
        "far from the origin": shapely.affinity.translate(ZONED.inflated(0.5), 3.0e6, -4.0e6),
    }


REGIONS = _regions()


def _shapely_segments(geom: shapely.Geometry, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array(
        [bool(geom.covers(shapely.LineString([p, q]) if (p != q).any() else shapely.Point(p))) for p, q in zip(a, b)]
    )


def _queries(rng: np.random.Generator, geom: shapely.Geometry, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Random segments over the region's box, and the close calls: segments from and to ring
    vertices, along edges, from edge midpoints, zero-length ones, and ones ending on an edge."""
    lo_e, lo_n, hi_e, hi_n = geom.bounds if not geom.is_empty else (0.0, 0.0, 40.0, 40.0)
    span = max(hi_e - lo_e, hi_n - lo_n)
    a = rng.uniform([lo_e - 2, lo_n - 2], [hi_e + 2, hi_n + 2], size=(k, 2))
    b = a + rng.normal(0.0, 0.05 * span, size=(k, 2))
    parts = [a, b]
    coords = shapely.get_coordinates(geom)
    if len(coords) > 1:
        i = rng.integers(0, len(coords) - 1, k)
        mid = 0.5 * (coords[i] + coords[i + 1])
        t = rng.uniform(0.0, 1.0, (k, 1))
        on_edge = coords[i] + t * (coords[i + 1] - coords[i])
        a2 = np.concatenate([coords[i], mid, coords[i], on_edge, a[: k // 2]])
        b2 = np.concatenate([coords[i + 1], mid + rng.normal(0, 1.0, (k, 2)), coords[i], on_edge, on_edge[: k // 2]])
        parts = [np.concatenate([a, a2]), np.concatenate([b, b2])]
    same = rng.random(len(parts[0])) < 0.05
    parts[1][same] = parts[0][same]
    return parts[0], parts[1]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(sorted(REGIONS)))
def test_compiled_segments_and_points_are_shapelys_covers(seed, name):
    geom = REGIONS[name]
    index = RegionIndex.of(geom)
    rng = np.random.default_rng(seed)
    a, b = _queries(rng, geom, 300)
    np.testing.assert_array_equal(covers_segments(index, a, b), _shapely_segments(geom, a, b))
    np.testing.assert_array_equal(covers_points(index, a), shapely.covers(geom, shapely.points(a)))


def test_most_queries_are_decided_in_the_kernel():
    """The kernel's own answers (not the close calls left to shapely) are most of them."""
    from planner.fast_region import _CLOSE, _segments_kernel

    geom = REGIONS["zoned F_r"]
    index = RegionIndex.of(geom)
    rng = np.random.default_rng(0)
    a = rng.uniform(-2, 42, size=(5000, 2))
    b = a + rng.normal(0.0, 0.5, size=a.shape)
    state = np.empty(len(a), dtype=np.int64)
    _segments_kernel(
        a, b, index.edges, index.grid, index.edge_start, index.edge_ids, index.refs, index.ref_state, state
    )
    assert (state == _CLOSE).mean() < 1e-3
    np.testing.assert_array_equal(covers_segments(index, a, b), _shapely_segments(geom, a, b))


def test_a_segment_along_the_boundary_and_one_touching_a_vertex_are_shapelys():
    square = shapely.Polygon([(0, 0), (10, 0), (10, 10), (0, 10)], [[(4, 4), (4, 6), (6, 6), (6, 4)]])
    index = RegionIndex.of(square)
    a = np.array([(0.0, 0.0), (1.0, 4.0), (4.0, 4.0), (5.0, 5.0), (5.0, 1.0), (-1.0, 5.0), (2.0, 2.0)])
    b = np.array([(10.0, 0.0), (9.0, 4.0), (6.0, 6.0), (5.0, 5.0), (5.0, 9.0), (11.0, 5.0), (4.0, 4.0)])
    want = _shapely_segments(square, a, b)
    np.testing.assert_array_equal(covers_segments(index, a, b), want)
    # along the bottom edge, along the zone's edge, through the zone, inside the zone (a
    # point), across the zone, across everything, ending on the zone's corner
    np.testing.assert_array_equal(want, [True, True, False, False, False, False, True])
