"""ORCA with static obstacles against RVO2 itself (`pyrvo`'s add_obstacle / process_obstacles).

Random scenes: 1-4 convex obstacles (counter-clockwise), sometimes a non-convex one (an L,
counter-clockwise), and a clockwise boundary ring (RVO2's way of keeping agents inside a
region): none, a square, or a non-convex L-shaped one (30 % each for the last two), 2-8 agents of radius 0.3-0.6 m outside every obstacle, random
current and preferred velocities, tau 0.5-3 s, tau_obst 0.5-3 s, dt 0.1 s. Each scene is one
`do_step()`; our side builds `obstacle_halfplanes` then the agents' `orca_halfplanes` (nearest
first) and solves with the obstacle lines hard. Inputs are rounded to float32 first.

Where both are feasible (our LP feasible, and RVO2's velocity violates none of our lines by more
than VIOLATION_TOL), the velocities agree to VELOCITY_TOL when our lines are built in the
obstacle order RVO2 used (its k-d tree breaks distance ties); the worst cases measured on 600
scenes before the tolerance was fixed are stated in the tests.
"""

from __future__ import annotations

import numpy as np
import pyrvo
import pytest
import shapely

from planner.obstacles import Obstacles, obstacle_halfplanes
from planner.orca import HalfPlanes, orca_halfplanes, solve_velocity

VELOCITY_TOL = 5e-5
VIOLATION_TOL = 1e-4
N_SCENES = 300


def f32(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


L_BOUNDARY = [(-12, -12), (12, -12), (12, 0), (0, 0), (0, 12), (-12, 12)]  # counter-clockwise


def random_scene(rng: np.random.Generator):
    """Obstacles, agents and parameters (the module docstring), all float32-representable."""
    rings = []
    kind = rng.choice(["none", "box", "l"], p=[0.4, 0.3, 0.3])
    if kind == "l":
        # A non-convex boundary: the L clockwise; its re-entrant corner is a convex vertex.
        room = shapely.Polygon(L_BOUNDARY)
        rings.append(f32(L_BOUNDARY[::-1]))
    else:
        room = shapely.box(-12, -12, 12, 12)
        if kind == "box":
            rings.append(f32([(-12, -12), (-12, 12), (12, 12), (12, -12)]))  # clockwise
    inner = room.buffer(-0.8)
    shapes = []
    for _ in range(rng.integers(1, 5)):
        c = rng.uniform(-8, 8, size=2)
        k = rng.integers(3, 7)
        ang = np.sort(rng.uniform(0, 2 * np.pi, size=k))
        rad = rng.uniform(0.5, 2.5)
        ring = c + rad * np.column_stack([np.cos(ang), np.sin(ang)])
        poly = shapely.Polygon(ring).convex_hull
        if any(poly.intersects(p) for p in shapes) or not inner.contains(poly):
            continue
        ring = np.asarray(poly.exterior.coords)[:-1]  # CCW from shapely's hull
        if not shapely.LinearRing(ring).is_ccw:
            ring = ring[::-1]
        rings.append(f32(ring))
        shapes.append(poly.buffer(0.8))
    if rng.random() < 0.4:
        c = rng.uniform(-6, 6, size=2)
        ring = c + np.array([(0, 0), (3, 0), (3, 1), (1, 1), (1, 3), (0, 3)], dtype=float)
        poly = shapely.Polygon(ring)
        if not any(poly.intersects(p) for p in shapes) and inner.contains(poly):
            rings.append(f32(ring))
            shapes.append(poly.buffer(0.8))
    blocked = shapely.union_all(shapes) if shapes else shapely.Polygon()
    n = int(rng.integers(2, 9))
    pos = []
    while len(pos) < n:
        p = rng.uniform(-11, 11, size=2)
        point = shapely.Point(p)
        if not inner.contains(point) or blocked.contains(point) or any(np.hypot(*(p - q)) < 1.3 for q in pos):
            continue
        pos.append(p)
    pos = f32(pos)
    radius = float(f32(rng.uniform(0.3, 0.6)))
    max_speed = float(f32(rng.uniform(0.5, 3.0)))
    vel = f32(rng.uniform(-1, 1, size=(n, 2)) * max_speed)
    pref = f32(rng.uniform(-1.5, 1.5, size=(n, 2)) * max_speed)
    tau = float(f32(rng.uniform(0.5, 3.0)))
    tau_obst = float(f32(rng.uniform(0.5, 3.0)))
    return rings, pos, vel, pref, radius, max_speed, tau, tau_obst


def _our_edge(obstacles: Obstacles, a, b) -> int:
    """Our edge holding RVO2's edge a -> b (RVO2's k-d tree may have split ours in two)."""
    p1 = obstacles.points_enu_m
    e = p1[obstacles.next_index] - p1
    length = np.hypot(e[:, 0], e[:, 1])
    off = lambda q: np.abs(e[:, 0] * (q[1] - p1[:, 1]) - e[:, 1] * (q[0] - p1[:, 0])) / length  # noqa: E731
    along = lambda q: ((q[0] - p1[:, 0]) * e[:, 0] + (q[1] - p1[:, 1]) * e[:, 1]) / length**2  # noqa: E731
    ok = (off(a) < 1e-4) & (off(b) < 1e-4) & (along(a) > -1e-6) & (along(b) < 1 + 1e-6) & (along(b) > along(a))
    return int(np.flatnonzero(ok)[0])


def rvo_step(rings, pos, vel, pref, radius, max_speed, tau, tau_obst, dt):
    """pyrvo's new velocities `(n, 2)` and each agent's obstacle neighbours as our edges."""
    n = len(pos)
    sim = pyrvo.RVOSimulator(dt, 1.0e4, n, tau, tau_obst, radius, max_speed)
    for ring in rings:
        sim.add_obstacle([tuple(p) for p in ring])
    sim.process_obstacles()
    for i in range(n):
        sim.add_agent(tuple(pos[i]), 1.0e4, n, tau, tau_obst, radius, max_speed, tuple(vel[i]))
        sim.set_agent_pref_velocity(i, tuple(pref[i]))
    sim.do_step()
    obstacles = Obstacles.from_rings(rings)
    orders = []
    for i in range(n):
        order = []
        for q in range(sim.get_agent_num_obstacle_neighbors(i)):
            k = sim.get_agent_obstacle_neighbor(i, q)
            a = sim.get_obstacle_vertex(k).to_tuple()
            b = sim.get_obstacle_vertex(sim.get_next_obstacle_vertex(k)).to_tuple()
            order.append(_our_edge(obstacles, a, b))
        orders.append(order)
    return np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)]), orders


def our_step(rings, pos, vel, pref, radius, max_speed, tau, tau_obst, dt, orders=None):
    """Our velocities, feasibility and lines; `orders`: each agent's obstacle edges in RVO2's order."""
    obstacles = Obstacles.from_rings(rings)
    out, feasible, lines_all = [], [], []
    for i in range(len(pos)):
        obst = obstacle_halfplanes(
            pos[i],
            vel[i],
            radius,
            obstacles,
            tau_obst_s=tau_obst,
            max_speed_m_s=max_speed,
            order=None if orders is None else orders[i],
        )
        others = np.array([j for j in range(len(pos)) if j != i])
        d = ((pos[others] - pos[i]) ** 2).sum(axis=1)
        others = others[np.argsort(d, kind="stable")]
        agents = orca_halfplanes(pos[i], vel[i], radius, pos[others], vel[others], radius, tau_s=tau, dt_s=dt)
        lines = HalfPlanes.concatenate(obst, agents)
        res = solve_velocity(lines, pref[i], max_speed, n_hard=len(obst))
        out.append(res.velocity_enu_m_s)
        feasible.append(res.feasible)
        lines_all.append(lines)
    return np.array(out), np.array(feasible), lines_all


def run_scenes(n_scenes: int, seed: int, *, rvo2_order: bool = True):
    """Velocity differences (m/s) of the agents feasible on both sides, and how many were not.
    `rvo2_order`: our obstacle lines built in RVO2's neighbour order (else our own order)."""
    rng = np.random.default_rng(seed)
    diffs = []
    skipped = 0
    for _ in range(n_scenes):
        scene = random_scene(rng)
        theirs, orders = rvo_step(*scene, 0.1)
        ours, feasible, lines = our_step(*scene, 0.1, orders=orders if rvo2_order else None)
        for i in range(len(ours)):
            both = feasible[i] and (len(lines[i]) == 0 or lines[i].violations(theirs[i]).max() <= VIOLATION_TOL)
            if both:
                diffs.append(float(np.hypot(*(ours[i] - theirs[i]))))
            else:
                skipped += 1
    return np.array(diffs), skipped


def test_obstacle_lines_keep_a_disc_off_a_wall_it_heads_for():
    wall = Obstacles.from_rings([[(0.0, 0.0), (10.0, 0.0), (10.0, 1.0), (0.0, 1.0)]])
    lines = obstacle_halfplanes((5.0, 2.0), (0.0, -2.0), 0.5, wall, tau_obst_s=1.0, max_speed_m_s=2.0)
    res = solve_velocity(lines, np.array([0.0, -2.0]), 2.0, n_hard=len(lines))
    # The disc may close the 0.5 m gap in tau_obst at most: v_n >= -(1.0 - 0.5) / 1.0.
    assert res.feasible and res.velocity_enu_m_s[1] == pytest.approx(-0.5, abs=1e-9)
    assert res.velocity_enu_m_s[0] == pytest.approx(0.0, abs=1e-9)


def test_boundary_ring_keeps_the_disc_inside():
    box = Obstacles.from_rings([[(0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)]])  # clockwise
    lines = obstacle_halfplanes((9.0, 5.0), (3.0, 0.0), 0.5, box, tau_obst_s=1.0, max_speed_m_s=3.0)
    res = solve_velocity(lines, np.array([3.0, 0.0]), 3.0, n_hard=len(lines))
    assert res.velocity_enu_m_s[0] == pytest.approx(0.5, abs=1e-9)
    assert not box.is_convex.any()  # a clockwise ring: each corner is the inside of a corner (RVO2)


def test_velocities_agree_with_rvo2_where_feasible():
    """Obstacle lines in RVO2's neighbour order (read back from pyrvo). Measured on 600 scenes
    (seeds 1 and 2): 2,986 agents compared, 18 left out (infeasible on either side); worst
    2.8e-5 m/s, 99th percentile 6e-7 m/s, RVO2's float32 rounding. Tolerance VELOCITY_TOL =
    5e-5 m/s, the agents-only cross-check's (test_orca_rvo2.py)."""
    diffs, skipped = run_scenes(N_SCENES, seed=1)
    assert len(diffs) > 0.8 * (len(diffs) + skipped)
    assert diffs.max() <= VELOCITY_TOL, (diffs.max(), np.percentile(diffs, 99))


def test_our_own_neighbour_order_differs_from_rvo2_only_at_rare_ties():
    """Our order (distance, ties in vertex order) instead of RVO2's k-d tree order: on the same
    600 scenes 1 agent of 2,986 differs (by 2.6 m/s: RVO2's order built both legs of a sharp
    vertex's cone, a thin strip around zero; see `obstacle_halfplanes`); all others within
    VELOCITY_TOL."""
    diffs, _ = run_scenes(N_SCENES, seed=1, rvo2_order=False)
    assert np.count_nonzero(diffs > VELOCITY_TOL) <= 0.002 * len(diffs)


def test_a_velocity_the_obstacle_lines_permit_keeps_the_disc_off_every_obstacle_for_tau_obst():
    """The invariant behind the lines: moving at any permitted velocity for `tau_obst`, the
    disc meets no obstacle (the agents' lines left out; the preferred velocity random)."""
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(150):
        rings, pos, _, pref, radius, max_speed, _, tau_obst = random_scene(rng)
        obstacles = Obstacles.from_rings(rings)
        walls = [shapely.LinearRing(r) for r in rings]
        for i in range(len(pos)):
            v_ref = pref[i] * rng.uniform(0, 1)
            lines = obstacle_halfplanes(pos[i], v_ref, radius, obstacles, tau_obst_s=tau_obst, max_speed_m_s=max_speed)
            res = solve_velocity(lines, pref[i], max_speed, n_hard=len(lines))
            if not res.feasible:
                continue
            seg = shapely.LineString([pos[i], pos[i] + res.velocity_enu_m_s * tau_obst])
            if seg.length == 0.0:
                continue
            clearance = min(w.distance(seg) for w in walls) - radius
            assert clearance >= -1e-6, clearance
            checked += 1
    assert checked > 500
