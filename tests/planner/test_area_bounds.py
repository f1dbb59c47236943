"""Input bounds of the planner's areas (issue 24): vertex, hole and coordinate caps, and every
geometric check in O(n log n), with the results of the quadratic checks it replaced."""

from __future__ import annotations

import time

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.area import MAX_AREA_VERTICES, ConvexArea, _first_crossing, farthest_pair
from planner.errors import AreaError, FreeSpaceError
from planner.freespace import MAX_AREA_HOLES, FreeSpace, _first_overlap, circle_polygon, overlapping_pairs

SQUARE = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]


def circle(n: int, radius_m: float = 100.0) -> np.ndarray:
    angle = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return radius_m * np.column_stack([np.cos(angle), np.sin(angle)])


@pytest.mark.parametrize("n", [10_000, MAX_AREA_VERTICES])
def test_large_convex_areas_are_accepted_quickly(n: int) -> None:
    start = time.perf_counter()
    area = ConvexArea.from_vertices(circle(n))
    assert area.n_vertices == n
    assert area.diameter_m == pytest.approx(200.0, rel=1e-6)
    assert time.perf_counter() - start < 5.0


def test_collinear_vertices_by_the_thousand_are_dropped_quickly() -> None:
    side = np.linspace(0.0, 1.0, 2500, endpoint=False)
    ring = np.concatenate(
        [
            np.column_stack([side, np.zeros_like(side)]),
            np.column_stack([np.ones_like(side), side]),
            np.column_stack([1.0 - side, np.ones_like(side)]),
            np.column_stack([np.zeros_like(side), 1.0 - side]),
        ]
    )
    start = time.perf_counter()
    area = ConvexArea.from_vertices(ring)
    assert area.vertices_enu_m.tolist() == [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    assert time.perf_counter() - start < 5.0


def test_vertex_and_coordinate_caps_name_the_count_and_the_vertex() -> None:
    with pytest.raises(AreaError, match=f"the area has 200000 vertices \\(at most {MAX_AREA_VERTICES}\\)"):
        ConvexArea.from_vertices(circle(200_000))
    with pytest.raises(AreaError, match=r"area vertex 1 \(1e\+300, 0\) lies beyond 1e\+09 m from the origin"):
        ConvexArea.from_vertices([[0.0, 0.0], [1e300, 0.0], [1e300, 1e300]])
    with pytest.raises(FreeSpaceError, match="outer ring: 200000 vertices"):
        FreeSpace.from_vertices(circle(200_000))


def test_zone_count_is_capped_before_any_geometry() -> None:
    holes = [circle(3, 1.0) + [50.0, 50.0]] * 10_000  # all overlapping: the cap must speak first
    start = time.perf_counter()
    with pytest.raises(
        FreeSpaceError, match=f"free space: 10000 zones \\(10000 holes, 0 circles; at most {MAX_AREA_HOLES}\\)"
    ):
        FreeSpace.from_vertices(SQUARE, holes=holes)
    assert time.perf_counter() - start < 1.0


def test_many_zones_within_the_cap_are_checked_quickly() -> None:
    centres = [(5.0 + 4.5 * (k % 20), 5.0 + 4.5 * (k // 20)) for k in range(MAX_AREA_HOLES - 100)]
    holes = [circle(6, 1.0) + c for c in centres]
    start = time.perf_counter()
    fs = FreeSpace.from_vertices(SQUARE, holes=holes)
    assert len(fs.holes_enu_m) == MAX_AREA_HOLES - 100
    assert time.perf_counter() - start < 10.0


def test_a_huge_circle_is_refused_by_the_area_extent_not_a_zero_division() -> None:
    assert len(circle_polygon([0.0, 0.0], 1e12)) == MAX_AREA_VERTICES  # capped, still circumscribed
    assert len(circle_polygon([0.0, 0.0], 1.0)) == 11
    with pytest.raises(FreeSpaceError, match=r"circle 0: radius_m 1e\+12 m is beyond the area's extent"):
        FreeSpace.from_vertices(SQUARE, circles=[([50.0, 50.0], 1e12)])


def test_a_capped_circle_polygon_still_contains_its_circle() -> None:
    r = 1e9
    poly = circle_polygon([0.0, 0.0], r)
    edge_mid = 0.5 * (poly + np.roll(poly, -1, axis=0))
    assert np.hypot(edge_mid[:, 0], edge_mid[:, 1]).min() >= r * (1 - 1e-12)


# --- the O(n log n) checks against the quadratic ones they replaced -----------------------------


def brute_farthest_sq(points: np.ndarray) -> float:
    d = points[:, None, :] - points[None, :, :]
    return float(np.einsum("ijk,ijk->ij", d, d).max())


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(-20, 20), st.integers(-20, 20)), min_size=2, max_size=40))
def test_farthest_pair_matches_brute_force(coords: list[tuple[int, int]]) -> None:
    points = np.array(coords, dtype=float)
    a, b, d_sq = farthest_pair(points)
    assert d_sq == brute_farthest_sq(points)
    assert float((b - a) @ (b - a)) == d_sq


def brute_first_crossing(start: np.ndarray, end: np.ndarray) -> tuple[int, int] | None:
    from planner.area import _segments_intersect

    n = len(start)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))
    i, j = i[keep], j[keep]
    hit = _segments_intersect(start[i], end[i], start[j], end[j])
    return (int(i[hit][0]), int(j[hit][0])) if hit.any() else None


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(-4, 4), st.integers(-4, 4)), min_size=4, max_size=30))
def test_first_crossing_matches_the_pairwise_scan(coords: list[tuple[int, int]]) -> None:
    start = np.array(coords, dtype=float)
    end = np.roll(start, -1, axis=0)
    assert _first_crossing(start, end) == brute_first_crossing(start, end)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 20), st.integers(0, 20), st.integers(1, 4)), min_size=2, max_size=25))
def test_first_overlap_matches_the_pairwise_loop(boxes: list[tuple[int, int, int]]) -> None:
    polys = [shapely.box(x, y, x + w, y + w) for x, y, w in boxes]
    expected = next(
        ((a, b) for a in range(len(polys)) for b in range(a + 1, len(polys)) if polys[a].intersects(polys[b])), None
    )
    assert _first_overlap(polys) == expected


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 20), st.integers(0, 20), st.integers(1, 4)), min_size=0, max_size=25))
def test_overlapping_pairs_match_the_pairwise_loop(boxes: list[tuple[int, int, int]]) -> None:
    polys = [shapely.box(x, y, x + w, y + w) for x, y, w in boxes]
    expected = [(a, b) for a in range(len(polys)) for b in range(a + 1, len(polys)) if polys[a].intersects(polys[b])]
    a, b = overlapping_pairs(polys)
    assert list(zip(a.tolist(), b.tolist())) == expected
