"""The baselines each stage is timed against: shapely 2's vectorised Voronoi cells and
centroids, RVO2 through `pyrvo` (`PyrvoScene`), and the whole step written with both
(`ShapelyPyrvoStep`, the `fast_step` baseline)."""

from __future__ import annotations

import time

import numpy as np
import shapely
from numpy.typing import NDArray

from bridge.apps.bench.scenes import DT_S, GAIN, MAX_NEIGHBORS, MAX_SPEED_M_S, RADIUS_M, REACH_M, TAU_S, Scene


def shapely_centroids(points_enu_m: NDArray[np.float64], area: shapely.Polygon) -> NDArray[np.float64]:
    """`(n, 2)` centroids of the bounded Voronoi cells of `points_enu_m (n, 2)`, shapely 2 vectorised.

    `ordered=True` (GEOS >= 3.12) returns the cells in the generators' order, so matching each
    cell to its generator costs nothing extra.
    """
    cells = shapely.get_parts(shapely.voronoi_polygons(shapely.multipoints(points_enu_m), extend_to=area, ordered=True))
    centroids: NDArray[np.float64] = shapely.get_coordinates(shapely.centroid(shapely.intersection(cells, area)))
    return centroids


class PyrvoScene:
    """An RVO2 simulator (through `pyrvo`) holding one scene's agents, reset before each step."""

    def __init__(self, scene: Scene) -> None:
        import pyrvo  # benchmark and test dependency only

        self._pyrvo = pyrvo
        # timeStep, neighborDist, maxNeighbors, timeHorizon, timeHorizonObst, radius, maxSpeed
        self.sim = pyrvo.RVOSimulator(DT_S, REACH_M, MAX_NEIGHBORS, TAU_S, TAU_S, RADIUS_M, MAX_SPEED_M_S)
        self._positions = [tuple(p) for p in scene.positions_enu_m.tolist()]
        self._velocities = [tuple(v) for v in scene.velocities_enu_m_s.tolist()]
        self._prefs = scene.pref_velocities_enu_m_s
        for p in self._positions:
            self.sim.add_agent(p)
        self.reset()

    def reset(self) -> None:
        """Put every agent back at the scene's position and current velocity (untimed)."""
        sim = self.sim
        for i, (p, v) in enumerate(zip(self._positions, self._velocities)):
            sim.set_agent_position(i, p)
            sim.set_agent_velocity(i, v)

    def set_prefs(self) -> None:
        """The Python calls that hand RVO2 the preferred velocities, one per agent, from the
        `(n, 2)` array a planner would hold (`tolist` first: the fastest way in measured)."""
        set_pref = self.sim.set_agent_pref_velocity
        for i, v in enumerate(self._prefs.tolist()):
            set_pref(i, v)

    def run(self) -> tuple[float, float]:
        """One timed step from the scene's state: (set_pref seconds, do_step seconds)."""
        self.reset()
        start = time.perf_counter()
        self.set_prefs()
        mid = time.perf_counter()
        self.sim.do_step()
        return mid - start, time.perf_counter() - mid

    def new_velocities(self) -> NDArray[np.float64]:
        """`(n, 2)` the agents' velocities after one step from the scene's state."""
        self.reset()
        self.set_prefs()
        self.sim.do_step()
        get = self.sim.get_agent_velocity
        return np.array([get(i).to_tuple() for i in range(len(self._positions))])


class ShapelyPyrvoStep:
    """The whole coverage-and-avoidance step written with shapely and pyrvo (the `fast_step`
    baseline): each swarm's bounded Voronoi centroids (`shapely_centroids`), Lloyd's law
    `u = c (CM - x)` limited to the max speed (numpy), the preferred velocities handed to RVO2
    one agent at a time, `do_step`, and the new velocities read back. RVO2 has no area edges
    here (a user would add them as obstacles: more work on the baseline's side, not less)."""

    def __init__(self, scene: Scene) -> None:
        self.rvo = PyrvoScene(scene)
        self.polygon = shapely.Polygon(scene.area_vertices_enu_m)
        self.positions = scene.per_swarm(scene.positions_enu_m)
        self.n = scene.n_vehicles

    def velocities(self) -> NDArray[np.float64]:
        """`(n, 2)` the step's new velocities."""
        centroids = np.concatenate([shapely_centroids(p, self.polygon) for p in self.positions])
        u = GAIN * (centroids - np.concatenate(self.positions))
        speed = np.hypot(u[:, 0], u[:, 1])
        fast = speed > MAX_SPEED_M_S
        u[fast] *= (MAX_SPEED_M_S / speed[fast])[:, None]
        sim = self.rvo.sim
        set_pref = sim.set_agent_pref_velocity
        for i, v in enumerate(u.tolist()):
            set_pref(i, v)
        sim.do_step()
        get = sim.get_agent_velocity
        return np.array([get(i).to_tuple() for i in range(self.n)])

    def run(self) -> tuple[float]:
        """One timed step from the scene's state (the agents' reset untimed)."""
        self.rvo.reset()
        start = time.perf_counter()
        self.velocities()
        return (time.perf_counter() - start,)
