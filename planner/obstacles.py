"""ORCA half-planes for static obstacles, as RVO2 builds them (van den Berg et al. 2011).

`Obstacles` holds polygonal obstacles in RVO2's convention (`RVOSimulator::addObstacle`): each a
ring of vertices, an obstacle counter-clockwise, a boundary (the outer ring of a non-convex
field, keeping agents inside) clockwise, so that the free side of every edge is on its right.
Each vertex knows its successor, the unit direction to it, and whether it is convex
(`leftOf(prev, this, next) >= 0`, RVO2's test).

`obstacle_halfplanes` is the obstacle part of RVO2's `Agent::computeNewVelocity`, case by case:

- *neighbours*: the edges within `tau_obst * max_speed + radius` of the agent with the agent on
  their free (right) side, nearest first (`KdTree::queryObstacleTreeRecursive` and
  `Agent::insertObstacleNeighbor`; RVO2's k-d tree may split an edge in two, which adds a
  collinear convex vertex and changes no permitted set);
- *already covered*: an edge whose both cut-off-scaled endpoints are beyond a previous obstacle
  line by the radius is skipped;
- *collision* with the left vertex, the right vertex or the segment: a line through the origin
  (the agent may only move away); non-convex vertices are ignored (the neighbouring edge
  handles them);
- *oblique view*: both legs from one convex vertex;
- *usual*: legs from each vertex, a non-convex vertex's leg extending the cut-off line; a leg
  pointing into the neighbouring edge is replaced by that edge ("foreign" leg, no line when
  the velocity projects on it);
- the velocity is projected on the left or right cut-off circle, the cut-off line or a leg,
  whichever is nearest, and the line is built there, with full responsibility (a static
  obstacle does not avoid).

The LP takes these lines first and never relaxes them (`solve_velocity(..., n_hard=len)`,
RVO2's `linearProgram3(lines, numObstLines, ...)`). RVO2 computes in float32 with
`RVO_EPSILON = 1e-5` in the covered test; we compute in float64 with the same epsilon.

`planner.fast_obstacles` is the compiled twin of `obstacle_halfplanes` and `Obstacles.neighbours`
(the free-space step's fast path); an edit here goes there too (`tests/planner/
test_fast_obstacles.py` holds the two to 1e-9).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from planner.errors import PlannerInputError
from planner.linear_program import HalfPlanes

__all__ = ["Obstacles", "obstacle_halfplanes", "RVO_EPSILON"]

RVO_EPSILON = 1e-5
"""RVO2's tolerance in the already-covered test, (m/s)."""


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Polygonal obstacles, vertices flat over all rings (RVO2's `obstacles_`). Read-only arrays."""

    points_enu_m: np.ndarray
    """`(m, 2)` vertices, ENU metres, ring after ring."""
    next_index: np.ndarray
    """`(m,)` int: the vertex after each (its ring's first after its last)."""
    prev_index: np.ndarray
    """`(m,)` int: the vertex before each."""
    directions: np.ndarray
    """`(m, 2)` unit direction from each vertex to the next."""
    is_convex: np.ndarray
    """`(m,)` bool: RVO2's `isConvex_`."""

    @classmethod
    def from_rings(cls, rings: Sequence[ArrayLike]) -> Obstacles:
        """Obstacles from rings `(k, 2)` (k >= 2) in RVO2's orientation (the module docstring)."""
        pts, nxt, prv, conv = [], [], [], []
        start = 0
        for r, ring in enumerate(rings):
            v = np.asarray(ring, dtype=float)
            if v.ndim != 2 or v.shape[1] != 2 or len(v) < 2 or not np.isfinite(v).all():
                raise PlannerInputError(f"obstacle ring {r}: expected a finite (k >= 2, 2) array, got {v.shape}")
            k = len(v)
            idx = np.arange(k)
            nxt.append(start + (idx + 1) % k)
            prv.append(start + (idx - 1) % k)
            if k == 2:
                conv.append(np.ones(2, dtype=bool))
            else:
                a, b, c = v[(idx - 1) % k], v, v[(idx + 1) % k]
                left = (a[:, 0] - c[:, 0]) * (b[:, 1] - a[:, 1]) - (a[:, 1] - c[:, 1]) * (b[:, 0] - a[:, 0])
                conv.append(left >= 0.0)
            pts.append(v)
            start += k
        points = np.concatenate(pts) if pts else np.zeros((0, 2))
        next_index = np.concatenate(nxt) if nxt else np.zeros(0, dtype=np.int64)
        d = points[next_index] - points
        length = np.hypot(d[:, 0], d[:, 1])
        if (length == 0).any():
            raise PlannerInputError("obstacle rings must not repeat a vertex consecutively")
        directions = d / length[:, None]
        out = cls(
            points_enu_m=points,
            next_index=next_index,
            prev_index=np.concatenate(prv) if prv else np.zeros(0, dtype=np.int64),
            directions=directions,
            is_convex=np.concatenate(conv) if conv else np.zeros(0, dtype=bool),
        )
        for arr in (out.points_enu_m, out.next_index, out.prev_index, out.directions, out.is_convex):
            arr.setflags(write=False)
        return out

    @property
    def n_vertices(self) -> int:
        return len(self.points_enu_m)

    def neighbours(self, pos_enu_m: np.ndarray, range_m: float) -> np.ndarray:
        """Edges (by first vertex) within `range_m` of the agent, the agent on their right, nearest
        first (ties in vertex order): RVO2's obstacle neighbours."""
        p1 = self.points_enu_m
        p2 = p1[self.next_index]
        e = p2 - p1
        rel = pos_enu_m - p1
        left_of = e[:, 0] * rel[:, 1] - e[:, 1] * rel[:, 0]  # leftOf(p1, p2, pos)
        r = (rel[:, 0] * e[:, 0] + rel[:, 1] * e[:, 1]) / (e[:, 0] ** 2 + e[:, 1] ** 2)
        foot = p1 + np.clip(r, 0.0, 1.0)[:, None] * e
        dist_sq = ((pos_enu_m - foot) ** 2).sum(axis=1)
        range_sq = range_m * range_m
        line_sq = left_of * left_of / (e[:, 0] ** 2 + e[:, 1] ** 2)
        keep = np.flatnonzero((left_of < 0.0) & (line_sq < range_sq) & (dist_sq < range_sq))
        return keep[np.argsort(dist_sq[keep], kind="stable")]


def _det(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def obstacle_halfplanes(
    pos_enu_m: ArrayLike,
    vel_ref_enu_m_s: ArrayLike,
    radius_m: float,
    obstacles: Obstacles,
    *,
    tau_obst_s: float,
    max_speed_m_s: float,
    order: Sequence[int] | None = None,
) -> HalfPlanes:
    """The agent's obstacle ORCA lines, RVO2's cases in RVO2's order (the module docstring).

    pos_enu_m `(2,)`, vel_ref_enu_m_s `(2,)` (RVO2: the current velocity), radius_m > 0,
    tau_obst_s > 0 (RVO2's `timeHorizonObst`), max_speed_m_s >= 0 (with the radius, the range).
    `order`: the edges (by first vertex) to take, in this order, instead of `Obstacles.neighbours`.

    The order matters only through the already-covered test. Two edges meeting at the vertex
    nearest to the agent are at exactly the same distance; RVO2 then keeps its k-d tree's
    traversal order, we keep vertex order. From the far side of a sharp vertex RVO2's order can
    give both legs of the vertex's cone as two nearly opposite lines (a thin strip of permitted
    velocities) where vertex order gives one leg; `tests/planner/test_obstacles_rvo2.py` counts it.
    """
    px, py = (float(c) for c in np.asarray(pos_enu_m, dtype=float))
    vx, vy = (float(c) for c in np.asarray(vel_ref_enu_m_s, dtype=float))
    radius = float(radius_m)
    if not (radius > 0.0 and tau_obst_s > 0.0 and max_speed_m_s >= 0.0):
        raise PlannerInputError("obstacle_halfplanes: radius_m and tau_obst_s must be > 0, max_speed_m_s >= 0")
    inv_t = 1.0 / float(tau_obst_s)
    if order is None:
        chosen: ArrayLike = obstacles.neighbours(np.array([px, py]), float(tau_obst_s) * max_speed_m_s + radius)
    else:
        chosen = order
    edge_order = np.asarray(chosen, dtype=np.int64)
    pts = obstacles.points_enu_m.tolist()
    dirs = obstacles.directions.tolist()
    nxt = obstacles.next_index.tolist()
    prv = obstacles.prev_index.tolist()
    convex = obstacles.is_convex.tolist()
    lines: list[tuple[float, float, float, float]] = []
    r_sq = radius * radius

    def push(point_x: float, point_y: float, dir_x: float, dir_y: float) -> None:
        lines.append((point_x, point_y, dir_x, dir_y))

    for o1 in edge_order.tolist():
        o2 = nxt[o1]
        r1x, r1y = pts[o1][0] - px, pts[o1][1] - py
        r2x, r2y = pts[o2][0] - px, pts[o2][1] - py
        covered = False
        for lpx, lpy, ldx, ldy in lines:
            if (
                _det(inv_t * r1x - lpx, inv_t * r1y - lpy, ldx, ldy) - inv_t * radius >= -RVO_EPSILON
                and _det(inv_t * r2x - lpx, inv_t * r2y - lpy, ldx, ldy) - inv_t * radius >= -RVO_EPSILON
            ):
                covered = True
                break
        if covered:
            continue
        dist_sq1 = r1x * r1x + r1y * r1y
        dist_sq2 = r2x * r2x + r2y * r2y
        ox, oy = pts[o2][0] - pts[o1][0], pts[o2][1] - pts[o1][1]
        s = (-r1x * ox - r1y * oy) / (ox * ox + oy * oy)
        lx, ly = -r1x - s * ox, -r1y - s * oy
        dist_sq_line = lx * lx + ly * ly

        if s < 0.0 and dist_sq1 <= r_sq:
            # Collision with the left vertex; a non-convex one is left to its other edge.
            if convex[o1]:
                n = math.hypot(r1x, r1y)
                push(0.0, 0.0, -r1y / n, r1x / n)
            continue
        if s > 1.0 and dist_sq2 <= r_sq:
            # Collision with the right vertex, unless the next edge takes care of it.
            if convex[o2] and _det(r2x, r2y, dirs[o2][0], dirs[o2][1]) >= 0.0:
                n = math.hypot(r2x, r2y)
                push(0.0, 0.0, -r2y / n, r2x / n)
            continue
        if 0.0 <= s <= 1.0 and dist_sq_line <= r_sq:
            # Collision with the segment.
            push(0.0, 0.0, -dirs[o1][0], -dirs[o1][1])
            continue

        # No collision: the legs.
        b1, b2 = o1, o2
        if s < 0.0 and dist_sq_line <= r_sq:
            # Oblique view: the left vertex defines the velocity obstacle.
            if not convex[o1]:
                continue
            b2 = b1
            leg1 = math.sqrt(dist_sq1 - r_sq)
            left_dx, left_dy = (r1x * leg1 - r1y * radius) / dist_sq1, (r1x * radius + r1y * leg1) / dist_sq1
            right_dx, right_dy = (r1x * leg1 + r1y * radius) / dist_sq1, (-r1x * radius + r1y * leg1) / dist_sq1
        elif s > 1.0 and dist_sq_line <= r_sq:
            # Oblique view: the right vertex defines it.
            if not convex[o2]:
                continue
            b1 = b2
            leg2 = math.sqrt(dist_sq2 - r_sq)
            left_dx, left_dy = (r2x * leg2 - r2y * radius) / dist_sq2, (r2x * radius + r2y * leg2) / dist_sq2
            right_dx, right_dy = (r2x * leg2 + r2y * radius) / dist_sq2, (-r2x * radius + r2y * leg2) / dist_sq2
        else:
            # Usual situation.
            if convex[o1]:
                leg1 = math.sqrt(dist_sq1 - r_sq)
                left_dx, left_dy = (r1x * leg1 - r1y * radius) / dist_sq1, (r1x * radius + r1y * leg1) / dist_sq1
            else:
                # Non-convex left vertex: the left leg extends the cut-off line.
                left_dx, left_dy = -dirs[o1][0], -dirs[o1][1]
            if convex[o2]:
                leg2 = math.sqrt(dist_sq2 - r_sq)
                right_dx, right_dy = (r2x * leg2 + r2y * radius) / dist_sq2, (-r2x * radius + r2y * leg2) / dist_sq2
            else:
                right_dx, right_dy = dirs[o1][0], dirs[o1][1]

        # A leg may not point into the neighbouring edge at a convex vertex: take that edge's
        # cut-off line instead ("foreign" leg: no line if the velocity projects on it).
        left_neighbour = prv[b1]
        left_foreign = right_foreign = False
        if convex[b1] and _det(left_dx, left_dy, -dirs[left_neighbour][0], -dirs[left_neighbour][1]) >= 0.0:
            left_dx, left_dy = -dirs[left_neighbour][0], -dirs[left_neighbour][1]
            left_foreign = True
        if convex[b2] and _det(right_dx, right_dy, dirs[b2][0], dirs[b2][1]) <= 0.0:
            right_dx, right_dy = dirs[b2][0], dirs[b2][1]
            right_foreign = True

        # Cut-off centres.
        lcx, lcy = inv_t * (pts[b1][0] - px), inv_t * (pts[b1][1] - py)
        rcx, rcy = inv_t * (pts[b2][0] - px), inv_t * (pts[b2][1] - py)
        cvx, cvy = rcx - lcx, rcy - lcy
        same = b1 == b2
        t = 0.5 if same else ((vx - lcx) * cvx + (vy - lcy) * cvy) / (cvx * cvx + cvy * cvy)
        t_left = (vx - lcx) * left_dx + (vy - lcy) * left_dy
        t_right = (vx - rcx) * right_dx + (vy - rcy) * right_dy

        if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
            # Project on the left cut-off circle.
            wx, wy = vx - lcx, vy - lcy
            n = math.hypot(wx, wy)
            ux, uy = wx / n, wy / n
            push(lcx + radius * inv_t * ux, lcy + radius * inv_t * uy, uy, -ux)
            continue
        if t > 1.0 and t_right < 0.0:
            # Project on the right cut-off circle.
            wx, wy = vx - rcx, vy - rcy
            n = math.hypot(wx, wy)
            ux, uy = wx / n, wy / n
            push(rcx + radius * inv_t * ux, rcy + radius * inv_t * uy, uy, -ux)
            continue

        inf = math.inf
        d_cut = inf if (t < 0.0 or t > 1.0 or same) else (vx - (lcx + t * cvx)) ** 2 + (vy - (lcy + t * cvy)) ** 2
        d_left = inf if t_left < 0.0 else (vx - (lcx + t_left * left_dx)) ** 2 + (vy - (lcy + t_left * left_dy)) ** 2
        d_right = (
            inf if t_right < 0.0 else (vx - (rcx + t_right * right_dx)) ** 2 + (vy - (rcy + t_right * right_dy)) ** 2
        )

        if d_cut <= d_left and d_cut <= d_right:
            # Project on the cut-off line.
            dx, dy = -dirs[b1][0], -dirs[b1][1]
            push(lcx + radius * inv_t * -dy, lcy + radius * inv_t * dx, dx, dy)
            continue
        if d_left <= d_right:
            # Project on the left leg.
            if left_foreign:
                continue
            push(lcx + radius * inv_t * -left_dy, lcy + radius * inv_t * left_dx, left_dx, left_dy)
            continue
        # Project on the right leg.
        if right_foreign:
            continue
        dx, dy = -right_dx, -right_dy
        push(rcx + radius * inv_t * -dy, rcy + radius * inv_t * dx, dx, dy)

    if not lines:
        return HalfPlanes.empty()
    arr = np.array(lines, dtype=float)
    return HalfPlanes._trusted(arr[:, :2], arr[:, 2:])
