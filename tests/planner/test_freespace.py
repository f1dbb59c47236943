"""FreeSpace: validation with named errors, orientation, circles, queries and inflation."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from planner.errors import AreaError, FreeSpaceError
from planner.freespace import FreeSpace, circle_polygon

L_SHAPE = [(0, 0), (40, 0), (40, 15), (15, 15), (15, 40), (0, 40)]
ZONE = [(25, 4), (31, 4), (31, 9), (25, 9)]


def l_field() -> FreeSpace:
    return FreeSpace.from_vertices(L_SHAPE, holes=[ZONE], circles=[((7.0, 28.0), 3.0)])


def test_rings_are_stored_outer_ccw_holes_cw():
    fs = FreeSpace.from_vertices(L_SHAPE[::-1], holes=[ZONE])
    assert shapely.LinearRing(fs.outer_enu_m).is_ccw
    assert not shapely.LinearRing(fs.holes_enu_m[0]).is_ccw
    assert fs.area_m2 == pytest.approx(40 * 15 + 15 * 25 - 30)
    assert fs.has_holes and not fs.is_convex


def test_circle_polygon_contains_the_disc_within_the_chord_error():
    poly = circle_polygon((3.0, -2.0), 5.0, chord_error_m=0.01)
    ring = shapely.Polygon(poly)
    assert ring.buffer(1e-12).contains(shapely.Point(3, -2).buffer(5.0, quad_segs=64))
    far = np.hypot(poly[:, 0] - 3.0, poly[:, 1] + 2.0).max()
    assert 5.0 < far <= 5.01 + 1e-12


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(outer_enu_m=[(0, 0), (10, 10), (10, 0), (0, 10)]), ["outer ring", "self-intersecting"]),
        (dict(outer_enu_m=[(0, 0), (1, 1), (2, 2)]), ["outer ring", "zero area"]),
        (dict(outer_enu_m=[(0, 0), (1, 1)]), ["outer ring", "3 distinct"]),
        (dict(outer_enu_m=L_SHAPE, holes=[[(50, 50), (60, 50), (60, 60)]]), ["hole 0", "outside"]),
        (dict(outer_enu_m=L_SHAPE, holes=[[(30, 10), (45, 10), (45, 12)]]), ["hole 0", "crosses"]),
        (dict(outer_enu_m=L_SHAPE, holes=[ZONE, [(30, 5), (35, 5), (35, 8)]]), ["hole 0", "hole 1", "overlapping"]),
        (dict(outer_enu_m=L_SHAPE, holes=[[(2, 2), (8, 2), (5, 9), (8, 2.5)]]), ["hole 0", "self-intersecting"]),
        (
            dict(outer_enu_m=L_SHAPE, holes=[[(15, 0), (15, 15), (0, 15), (0, 14), (14, 14), (14, 0)]]),
            ["several pieces"],
        ),
        (dict(outer_enu_m=L_SHAPE, circles=[((100.0, 0.0), 1.0)]), ["circle 0", "outside"]),
        (dict(outer_enu_m=L_SHAPE, circles=[((7.0, 7.0), -1.0)]), ["circle 0", "radius"]),
    ],
)
def test_invalid_free_space_names_the_part_and_the_reason(kwargs, words):
    outer = kwargs.pop("outer_enu_m")
    with pytest.raises(FreeSpaceError) as info:
        FreeSpace.from_vertices(outer, **kwargs)
    for word in words:
        assert word in str(info.value)
    assert isinstance(info.value, AreaError)


def test_zones_covering_everything_give_zero_area():
    with pytest.raises(FreeSpaceError, match="zero area|several pieces|crosses"):
        FreeSpace.from_vertices([(0, 0), (10, 0), (10, 10), (0, 10)], holes=[[(0, 0), (10, 0), (10, 10), (0, 10)]])


def test_contains_and_signed_distance():
    fs = l_field()
    pts = np.array([(5.0, 5.0), (30.0, 30.0), (28.0, 6.0), (7.0, 28.0), (20.0, 10.0), (15.0, 20.0)])
    np.testing.assert_array_equal(fs.contains(pts), [True, False, False, False, True, True])
    d = fs.boundary_distance_m(pts)
    assert d[0] == pytest.approx(5.0)
    assert d[1] == pytest.approx(-15.0)  # (30, 30) to the re-entrant corner's edges: 15 m
    assert d[4] == pytest.approx(5.0)  # 5 m below the top edge and 5 m left of the zone
    assert d[5] == pytest.approx(0.0, abs=1e-12)
    assert fs.boundary_distance_m((20.0, 10.0)) == pytest.approx(d[4])


def test_inflated_free_space_keeps_discs_inside():
    fs = l_field()
    r = 1.0
    inner = fs.inflated(r)
    # Every vertex of the inflated set lies at least r from F's boundary, and hardly more.
    pts = np.asarray(inner.exterior.coords)
    for ring in inner.interiors:
        pts = np.vstack([pts, np.asarray(ring.coords)])
    assert fs.boundary_distance_m(pts).min() >= r - 1e-9
    assert fs.boundary_distance_m(pts).min() <= r * 1.0013  # the 0.12 % of the docstring
    assert inner.area < fs.area_m2
    assert fs.inflated(r) is inner  # cached


def test_check_starts_names_the_vehicle_and_the_part():
    fs = l_field()
    fs.check_starts([(5.0, 5.0), (20.0, 10.0)], 0.5)
    with pytest.raises(FreeSpaceError, match=r"start 1 .*circle 0"):
        fs.check_starts([(5.0, 5.0), (7.0, 24.5)], 0.6)
    with pytest.raises(FreeSpaceError, match=r"start 0 .*outside F"):
        fs.check_starts([(30.0, 30.0)], 0.5)


def test_obstacle_rings_follow_rvo2_orientation():
    rings = l_field().obstacle_rings()
    assert [shapely.LinearRing(r).is_ccw for r in rings] == [True, True, False]


def test_free_space_pickles_with_its_caches():
    import pickle

    from planner.freepath import roadmap

    fs = l_field()
    roadmap(fs, 0.5)
    back = pickle.loads(pickle.dumps(fs))
    assert back.area_m2 == pytest.approx(fs.area_m2)
    np.testing.assert_array_equal(roadmap(back, 0.5).nodes_enu_m, roadmap(fs, 0.5).nodes_enu_m)


def test_room_for_discs_names_a_passage_too_narrow():
    fs = FreeSpace.from_vertices(L_SHAPE, holes=[[(15.5, 0.8), (35, 0.8), (35, 14.2), (15.5, 14.2)]])
    fs.check_room_for(0.3)  # 0.8 m passages above and below the zone to its east end: room for 0.6 m discs
    with pytest.raises(FreeSpaceError, match=r"radius 0\.45 m .*narrower than 0\.9 m .*2 pieces"):
        fs.check_room_for(0.45)
    with pytest.raises(FreeSpaceError, match="no room"):
        fs.check_room_for(30.0)
