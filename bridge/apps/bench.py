"""The benchmark suite behind `swarmcover bench`.

Times three planner stages, each side by side with a baseline on the *same* scene, in one run:

- `tessellation`: bounded Voronoi cells and their centroids for one swarm's generators in the
  paper's pentagon (scaled so the density stays sensible for large n), `planner.voronoi.tessellate`
  against shapely 2 vectorised (`voronoi_polygons(..., extend_to=area, ordered=True)` +
  `intersection` + `centroid`, the cells matched to their generators by `ordered=True`);
- `orca`: standard ORCA (half-planes from the current velocities, one LP per vehicle) over every
  vehicle, the planner's fast path (`planner.neighbours.neighbour_table` +
  `planner.fast_orca.orca_velocities_fast`, the neighbour query included as RVO2's `doStep`
  includes its k-d tree), against RVO2 through `pyrvo` (`do_step` alone, and `do_step` plus the
  Python calls that set preferred velocities).
  Same positions, velocities, preferred velocities, radius, tau, time step, neighbour distance and
  max neighbours; the harness checks that both give the same new velocities (float32 precision);
- `step`: the whole Algorithm 1 step, `planner.algorithm.plan_step`, with its default parameters
  (tau and dt set to the scene's), for every swarm at once. No baseline.
- `fast_step`: the same step through the per-step fast path (`planner.fast_step.StepPlanner`,
  validated once, one compiled call per step), against the whole step a user of shapely and
  pyrvo would write (`ShapelyPyrvoStep`: shapely's cells and centroids for each swarm, Lloyd's
  law in numpy, the preferred velocities handed to pyrvo, `do_step`, the new velocities read
  back), and against `plan_step` on the same scene (`reference_median_ms`, `ratio_reference`);
- `montecarlo` (not per size): the paper's Monte Carlo (`configs/paper_montecarlo.yaml`, 2 x 4,
  with its no-avoidance baseline flight per run) through `bridge.apps.campaign.run_rows`, `mc_runs`
  runs on 1 and 2 worker processes, in runs per minute, against the same campaign's first
  `mc_baseline_runs` runs flown through `plan_step` (serial); the rows of every worker count are
  checked identical to the serial ones (`rows_identical`), and the fast rows against the
  `plan_step` rows (`max_abs_diff`, over every numeric column).

Each size `SxN` (S swarms of N vehicles) gives a `step` row, a `tessellation` row for one swarm
of N generators and an `orca` row for all S*N vehicles, in a `dense` and a `sparse` scene.

Scenes (all vehicles alike: radius `RADIUS_M`, max speed `MAX_SPEED_M_S`, horizon `TAU_S`,
time step `DT_S`; the reach `2 r + 2 v tau` is RVO2's neighbour distance, so no vehicle that
could touch another within tau is left out):

- `dense`: a square grid of spacing `reach / 2.1` (the 12 grid neighbours at distances s,
  sqrt(2) s and 2 s lie within reach, the next ring at sqrt(5) s does not), jittered by
  2 % of the spacing (to break the grid's cocircular ties), 80 % of the points occupied: about
  10 neighbours each, like RVO2's dense benchmark;
- `sparse`: a grid of spacing `reach`, jittered by up to 30 % of it (so no two discs closer
  than 0.4 reach), 80 % occupied: about 1.6 neighbours within reach.
The area is the paper's pentagon scaled about its centroid until it holds the grid; vehicles are
assigned to swarms at random (swarms interleave, so every vehicle meets other swarms). Current
velocities have random directions and speeds up to the max speed; preferred velocities (for
`orca`) have random directions at the max speed, as RVO2's goal-seeking agents do.

Timing: `time.perf_counter`, one warm-up call excluded, then repeats until both a minimum count
and a time budget are reached (capped); medians reported with the number of repeats. The garbage
collector stays on (a control loop runs with it) and is emptied before each series. A call slower
than the budget gets only the repeats that fit in `max_call_s`. A size whose predicted cost
(extrapolated from the two largest sizes measured, growth exponent at least 1, or as n^2 from a
single one) exceeds `max_call_s` is skipped and reported as such, so a slow stage cannot stall
the run (or fill the memory with all-pairs arrays).

This module is I/O-free apart from reading machine facts; the CLI (`bridge.apps.commands.bench`)
prints the table and writes the JSON.
"""

from __future__ import annotations

import gc
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = [
    "BenchConfig",
    "BenchReport",
    "BenchRow",
    "DEFAULT_SIZES",
    "QUICK_SIZES",
    "Scene",
    "Timing",
    "fit_exponents",
    "machine_facts",
    "make_scene",
    "measure",
    "parse_sizes",
    "run_bench",
]

# --- scene parameters ---------------------------------------------------------------------

PENTAGON_ENU_M = ((1.0, 0.0), (6.0, 0.0), (8.0, 5.0), (5.0, 8.0), (0.0, 4.0))
"""The paper's coverage area (its units read as metres)."""
RADIUS_M = 0.2
"""Every vehicle's disc radius (the paper's)."""
MAX_SPEED_M_S = 1.0
"""Every vehicle's max speed."""
TAU_S = 1.0
"""ORCA time horizon for the benchmark scenes: long enough that a grid of non-overlapping discs
can have ~10 neighbours within reach (with the paper's 0.1 s, reach is 0.6 m < 2 diameters)."""
DT_S = 0.1
"""Control period (the paper's)."""
GAIN = 1.0
"""Lloyd gain of every swarm (the paper's)."""
REACH_M = 2.0 * RADIUS_M + 2.0 * MAX_SPEED_M_S * TAU_S
"""Farthest centre distance at which two vehicles can touch within tau: the neighbour distance."""
MAX_NEIGHBORS = 12
"""RVO2's max neighbour count: the dense grid's 12 in-reach neighbours, so none is dropped."""
DENSE_SPACING_M = REACH_M / 2.1
SPARSE_SPACING_M = REACH_M
_JITTER = {"dense": 0.02, "sparse": 0.3}  # share of the spacing, uniform in +/- that
_OCCUPANCY = 0.8  # share of the grid points inside the area that hold a vehicle
SCENE_KINDS = ("dense", "sparse")
STAGES = ("tessellation", "orca", "step", "fast_step", "montecarlo")
"""Every stage; `BenchConfig.quick` leaves out `montecarlo` (tens of seconds)."""
PER_SIZE_STAGES = ("tessellation", "orca", "step", "fast_step")
MONTECARLO_MISSION = "paper_montecarlo.yaml"
"""The shipped mission of the `montecarlo` row (`bridge.apps.resources.shipped_config`)."""

# --- sizes --------------------------------------------------------------------------------

DEFAULT_SIZES: tuple[tuple[int, int], ...] = ((2, 4), (4, 25), (10, 100), (10, 1000), (10, 10000))
"""(swarms, vehicles per swarm): the speed targets' sizes plus 10x10,000 for the growth exponent."""
QUICK_SIZES: tuple[tuple[int, int], ...] = ((2, 4), (4, 25))
GROWTH_RANGE = (1000, 10000)
"""Vehicles per swarm between which the growth exponent is fitted (swarm count fixed)."""


def parse_sizes(text: str) -> tuple[tuple[int, int], ...]:
    """`"2x4,4x25"` -> `((2, 4), (4, 25))`. Raises ValueError naming the bad item."""
    sizes = []
    for item in text.replace(" ", "").split(","):
        if not item:
            continue
        parts = item.lower().split("x")
        try:
            swarms, per_swarm = (int(p) for p in parts)
        except ValueError:
            raise ValueError(f"size {item!r}: expected SWARMSxVEHICLES, e.g. 10x100") from None
        if swarms < 1 or per_swarm < 2:
            raise ValueError(f"size {item!r}: need at least 1 swarm of at least 2 vehicles")
        sizes.append((swarms, per_swarm))
    if not sizes:
        raise ValueError("no sizes given")
    return tuple(sizes)


# --- scenes -------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Scene:
    """One benchmark scene: every vehicle of every swarm, flattened swarm by swarm."""

    kind: str
    """`dense` or `sparse` (module docstring)."""
    swarms: int
    vehicles_per_swarm: int
    area_vertices_enu_m: NDArray[np.float64]
    """`(5, 2)` the scaled pentagon, ENU m, counter-clockwise."""
    positions_enu_m: NDArray[np.float64]
    """`(n, 2)` ENU m, swarm 0's vehicles first."""
    velocities_enu_m_s: NDArray[np.float64]
    """`(n, 2)` current velocities, ENU m/s."""
    pref_velocities_enu_m_s: NDArray[np.float64]
    """`(n, 2)` preferred velocities for the `orca` stage, ENU m/s."""
    mean_neighbors: float
    """Mean count of other vehicles within `REACH_M`."""

    @property
    def n_vehicles(self) -> int:
        return self.swarms * self.vehicles_per_swarm

    def per_swarm(self, values: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        """Split an `(n, ...)` array into one `(vehicles_per_swarm, ...)` array per swarm."""
        return [np.ascontiguousarray(v) for v in np.split(values, self.swarms)]


def _polygon_area(vertices: NDArray[np.float64]) -> float:
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _inside_margin(vertices: NDArray[np.float64], points: NDArray[np.float64], margin_m: float) -> NDArray[np.bool_]:
    """`(m,)` points at least `margin_m` inside a CCW convex polygon."""
    edges = np.roll(vertices, -1, axis=0) - vertices
    normals = np.column_stack([edges[:, 1], -edges[:, 0]]) / np.hypot(edges[:, 0], edges[:, 1])[:, None]
    offsets = np.einsum("ij,ij->i", normals, vertices)
    return np.all(points @ normals.T <= offsets - margin_m, axis=1)


def _f32(values: NDArray[np.float64]) -> NDArray[np.float64]:
    return values.astype(np.float32).astype(np.float64)


def make_scene(kind: str, swarms: int, vehicles_per_swarm: int, *, seed: int = 0) -> Scene:
    """Build a `dense` or `sparse` scene (module docstring) of `swarms x vehicles_per_swarm`."""
    if kind not in SCENE_KINDS:
        raise ValueError(f"scene kind must be one of {SCENE_KINDS}, got {kind!r}")
    rng = np.random.default_rng([seed, swarms, vehicles_per_swarm, SCENE_KINDS.index(kind)])
    n = swarms * vehicles_per_swarm
    spacing = DENSE_SPACING_M if kind == "dense" else SPARSE_SPACING_M
    base = np.array(PENTAGON_ENU_M)
    centre = base.mean(axis=0)
    # Area needed for n vehicles at the occupancy, then grow until the grid holds them.
    scale = math.sqrt(n * spacing**2 / _OCCUPANCY / _polygon_area(base))
    while True:
        area = centre + scale * (base - centre)
        lo, hi = area.min(axis=0), area.max(axis=0)
        xs = np.arange(lo[0], hi[0] + spacing, spacing)
        ys = np.arange(lo[1], hi[1] + spacing, spacing)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        grid = grid + rng.uniform(-1.0, 1.0, grid.shape) * _JITTER[kind] * spacing
        # A vehicle's disc starts inside the area, with one step of room to spare.
        grid = grid[_inside_margin(area, grid, RADIUS_M + MAX_SPEED_M_S * DT_S)]
        if len(grid) >= n:
            break
        scale *= 1.05
    # Random subset, random swarm membership. Every input is rounded to float32 so that RVO2
    # (float32 inside) and the planner (float64) start from exactly the same numbers.
    positions = _f32(grid[rng.permutation(len(grid))[:n]])
    headings = rng.uniform(0.0, 2.0 * math.pi, n)
    speeds = rng.uniform(0.0, MAX_SPEED_M_S, n)
    velocities = speeds[:, None] * np.column_stack([np.cos(headings), np.sin(headings)])
    pref_headings = rng.uniform(0.0, 2.0 * math.pi, n)
    prefs = MAX_SPEED_M_S * np.column_stack([np.cos(pref_headings), np.sin(pref_headings)])
    velocities, prefs = _f32(velocities), _f32(prefs)
    counts = cKDTree(positions).query_ball_point(positions, REACH_M, return_length=True)
    return Scene(
        kind=kind,
        swarms=swarms,
        vehicles_per_swarm=vehicles_per_swarm,
        area_vertices_enu_m=area,
        positions_enu_m=positions,
        velocities_enu_m_s=velocities,
        pref_velocities_enu_m_s=prefs,
        mean_neighbors=float(np.mean(counts) - 1.0),
    )


# --- timing -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Timing:
    """Medians of one measured series (warm-up excluded)."""

    median_s: float
    """Median over the repeats of the sum of the parts, s."""
    part_medians_s: tuple[float, ...]
    """Median of each part separately, s (one part for a plain callable)."""
    repeats: int
    warmup_s: float
    """Duration of the excluded warm-up call, s."""


def measure(
    run: Callable[[], Sequence[float]],
    *,
    min_repeats: int,
    max_repeats: int,
    budget_s: float,
    long_call_s: float | None = None,
) -> Timing:
    """`measure_interleaved` of a single series."""
    (timing,) = measure_interleaved(
        [run], min_repeats=min_repeats, max_repeats=max_repeats, budget_s=budget_s,
        long_call_s=long_call_s,
    )
    return timing


def measure_interleaved(
    runs: Sequence[Callable[[], Sequence[float]]],
    *,
    min_repeats: int,
    max_repeats: int,
    budget_s: float,
    long_call_s: float | None = None,
) -> tuple[Timing, ...]:
    """Time several callables side by side: each is called once to warm up, then all of them
    in turn, repeat after repeat, until `min_repeats` and `budget_s` are both reached (or
    `max_repeats`). Interleaving keeps a ratio fair on a shared machine whose load drifts.

    Each run times itself and returns the duration of each of its parts in seconds, so
    untimed set-up can live inside it. When the warm-ups together take longer than the
    budget, the series gets only as many repeats as fit in `long_call_s` (at least 1, at
    most `min_repeats`).
    """
    gc.collect()
    warmups = []
    for run in runs:
        start = time.perf_counter()
        run()
        warmups.append(time.perf_counter() - start)
    per_repeat_s = sum(warmups)
    if per_repeat_s > budget_s:
        fit = int(long_call_s // per_repeat_s) if long_call_s is not None else min_repeats
        min_repeats = max_repeats = max(1, min(min_repeats, fit))
    samples: list[list[tuple[float, ...]]] = [[] for _ in runs]
    series_start = time.perf_counter()
    done = 0
    while done < max_repeats and (done < min_repeats or time.perf_counter() - series_start < budget_s):
        for run, series in zip(runs, samples):
            series.append(tuple(run()))
        done += 1
    timings = []
    for series, warmup_s in zip(samples, warmups):
        parts = np.array(series, dtype=float)
        timings.append(
            Timing(
                median_s=float(np.median(parts.sum(axis=1))),
                part_medians_s=tuple(float(x) for x in np.median(parts, axis=0)),
                repeats=len(series),
                warmup_s=warmup_s,
            )
        )
    return tuple(timings)


def _timed(fn: Callable[[], object]) -> Callable[[], tuple[float]]:
    def run() -> tuple[float]:
        start = time.perf_counter()
        fn()
        return (time.perf_counter() - start,)

    return run


# --- baselines ----------------------------------------------------------------------------


def shapely_centroids(points_enu_m: NDArray[np.float64], area: shapely.Polygon) -> NDArray[np.float64]:
    """`(n, 2)` centroids of the bounded Voronoi cells of `points_enu_m (n, 2)`, shapely 2 vectorised.

    `ordered=True` (GEOS >= 3.12) returns the cells in the generators' order, so matching each
    cell to its generator costs nothing extra.
    """
    cells = shapely.get_parts(
        shapely.voronoi_polygons(shapely.multipoints(points_enu_m), extend_to=area, ordered=True)
    )
    return shapely.get_coordinates(shapely.centroid(shapely.intersection(cells, area)))


class PyrvoScene:
    """An RVO2 simulator (through `pyrvo`) holding one scene's agents, reset before each step."""

    def __init__(self, scene: Scene) -> None:
        import pyrvo  # benchmark and test dependency only

        self._pyrvo = pyrvo
        # timeStep, neighborDist, maxNeighbors, timeHorizon, timeHorizonObst, radius, maxSpeed
        self.sim = pyrvo.RVOSimulator(
            DT_S, REACH_M, MAX_NEIGHBORS, TAU_S, TAU_S, RADIUS_M, MAX_SPEED_M_S
        )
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


# --- our stages ---------------------------------------------------------------------------


def _uniform_density():
    from planner.density import UniformDensity

    return UniformDensity()


def _convex_area(vertices_enu_m: NDArray[np.float64]):
    from planner.area import ConvexArea

    return ConvexArea.from_vertices(vertices_enu_m)


def our_centroids(points_enu_m: NDArray[np.float64], area, density) -> NDArray[np.float64]:
    """`(n, 2)` cell centroids from `planner.voronoi.tessellate`."""
    from planner.voronoi import tessellate

    return np.asarray(tessellate(points_enu_m, area, density).centroids_enu_m)


def standard_orca(
    positions_enu_m: NDArray[np.float64],
    velocities_enu_m_s: NDArray[np.float64],
    prefs_enu_m_s: NDArray[np.float64],
):
    """Standard-ORCA new velocities of every vehicle (a `planner.fast_orca.FastOrcaResult`):
    the planner's fast path.

    What RVO2's `doStep` does, with the planner's pieces: the neighbour table
    (`planner.neighbours.neighbour_table`: each vehicle's `MAX_NEIGHBORS` closest others
    strictly within `REACH_M`, nearest first, RVO2's order, which decides the infeasible
    fallback), then `planner.fast_orca.orca_velocities_fast` with the current velocities as
    reference, reciprocal responsibility and no area boundary (RVO2 has no obstacles here).
    """
    from planner.fast_orca import orca_velocities_fast
    from planner.neighbours import neighbour_table

    table = neighbour_table(positions_enu_m, neighbour_dist_m=REACH_M, max_neighbours=MAX_NEIGHBORS)
    return orca_velocities_fast(
        positions_enu_m,
        velocities_enu_m_s,
        pref_enu_m_s=prefs_enu_m_s,
        radius_m=RADIUS_M,
        max_speed_m_s=MAX_SPEED_M_S,
        neighbours=table.indices,
        tau_s=TAU_S,
        dt_s=DT_S,
        responsibility=0.5,
    )


def standard_orca_velocities_reference(
    positions_enu_m: NDArray[np.float64],
    velocities_enu_m_s: NDArray[np.float64],
    prefs_enu_m_s: NDArray[np.float64],
) -> NDArray[np.float64]:
    """`(n, 2)` the velocities of `standard_orca` through the per-vehicle reference path: a k-d
    tree, then `orca_halfplanes` and `solve_velocity` for one vehicle at a time (for tests)."""
    from planner.orca import orca_halfplanes, solve_velocity

    n = len(positions_enu_m)
    k = min(MAX_NEIGHBORS + 1, n)
    _, neighbors = cKDTree(positions_enu_m).query(positions_enu_m, k=k, distance_upper_bound=REACH_M)
    neighbors = np.asarray(neighbors).reshape(n, k)
    out = np.empty((n, 2))
    for i in range(n):
        row = neighbors[i]
        row = row[(row != i) & (row < n)][:MAX_NEIGHBORS]
        halfplanes = orca_halfplanes(
            positions_enu_m[i], velocities_enu_m_s[i], RADIUS_M,
            positions_enu_m[row], velocities_enu_m_s[row], RADIUS_M,
            tau_s=TAU_S, dt_s=DT_S, responsibility=0.5,
        )
        out[i] = solve_velocity(halfplanes, prefs_enu_m_s[i], MAX_SPEED_M_S).velocity_enu_m_s
    return out


def step_avoidance_params():
    """The `AvoidanceParams` the `step` stage uses: the planner's defaults, tau and dt the scene's."""
    from planner.algorithm import AvoidanceParams

    return AvoidanceParams(tau_s=TAU_S, dt_s=DT_S)


def _step_callable(scene: Scene) -> Callable[[], object]:
    from planner.algorithm import SwarmParams, plan_step

    area = _convex_area(scene.area_vertices_enu_m)
    density = _uniform_density()
    swarms = [
        SwarmParams(name=f"S{s + 1}", radius_m=RADIUS_M, max_speed_m_s=MAX_SPEED_M_S, gain=GAIN)
        for s in range(scene.swarms)
    ]
    params = step_avoidance_params()
    positions = scene.per_swarm(scene.positions_enu_m)
    velocities = scene.per_swarm(scene.velocities_enu_m_s)

    def step() -> object:
        return plan_step(positions, velocities, swarms, area, density=density, params=params)

    return step


def _scene_swarms(scene: Scene):
    from planner.algorithm import SwarmParams

    return [
        SwarmParams(name=f"S{s + 1}", radius_m=RADIUS_M, max_speed_m_s=MAX_SPEED_M_S, gain=GAIN)
        for s in range(scene.swarms)
    ]


def _fast_step_planner(scene: Scene):
    """A `planner.fast_step.StepPlanner` for the scene's swarms, with `step_avoidance_params`."""
    from planner.fast_step import StepPlanner

    return StepPlanner(
        _scene_swarms(scene), _convex_area(scene.area_vertices_enu_m), density=_uniform_density(),
        params=step_avoidance_params(), vehicle_counts=[scene.vehicles_per_swarm] * scene.swarms,
    )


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


# --- rows, config, report -----------------------------------------------------------------


@dataclass(frozen=True)
class BenchRow:
    """One line of the table and one object of the JSON list."""

    stage: str
    """`tessellation`, `orca` or `step`."""
    scene: str
    """`dense` or `sparse`."""
    swarms: int
    vehicles_per_swarm: int
    vehicles: int
    """Vehicles the stage handles: one swarm's for `tessellation`, all for `orca` and `step`."""
    median_ms: float | None
    """Our median, ms (None when skipped or unavailable)."""
    repeats: int
    per_vehicle_us: float | None
    """`median_ms` per vehicle handled, microseconds."""
    baseline: str | None = None
    """`shapely` or `pyrvo`, where a baseline ran."""
    baseline_median_ms: float | None = None
    """For pyrvo: `do_step` plus the preferred-velocity calls (what the speed target is set against)."""
    baseline_repeats: int | None = None
    ratio: float | None = None
    """`median_ms / baseline_median_ms` (below 1: ours is faster)."""
    baseline_do_step_ms: float | None = None
    """pyrvo only: median of `do_step` alone, ms."""
    baseline_set_pref_ms: float | None = None
    """pyrvo only: median of the preferred-velocity calls alone, ms."""
    ratio_do_step: float | None = None
    """pyrvo only: `median_ms / baseline_do_step_ms` (the stretch target)."""
    baseline_per_vehicle_us: float | None = None
    max_abs_diff: float | None = None
    """Ours against the baseline on this scene: centroids (m) or new velocities (m/s)."""
    max_abs_diff_feasible: float | None = None
    """orca only: `max_abs_diff` over the vehicles whose LP was feasible (the infeasible
    fallback, linearProgram3, is more sensitive to RVO2's float32 arithmetic)."""
    infeasible_vehicles: int | None = None
    """orca only: vehicles whose LP was infeasible (least-violating fallback taken)."""
    mean_neighbors: float | None = None
    """Mean count of other vehicles within reach in the scene."""
    reference: str | None = None
    """fast_step only: `plan_step`, timed interleaved on the same scene."""
    reference_median_ms: float | None = None
    """fast_step only: `plan_step`'s median, ms."""
    ratio_reference: float | None = None
    """fast_step only: `median_ms / reference_median_ms`."""
    max_abs_diff_reference: float | None = None
    """fast_step only: largest difference of the new velocities from `plan_step`'s, m/s."""
    workers: int | None = None
    """montecarlo only: worker processes (1: serial in this process)."""
    runs: int | None = None
    """montecarlo only: runs of the timed campaign."""
    runs_per_minute: float | None = None
    """montecarlo only: `runs` over the campaign's wall time (process start-up included)."""
    baseline_runs: int | None = None
    """montecarlo only: runs of the baseline campaign (`plan_step`, serial)."""
    baseline_runs_per_minute: float | None = None
    rows_identical: bool | None = None
    """montecarlo only: the campaign's rows equal the serial campaign's exactly (runs.csv)."""
    target: str | None = None
    """The speed target for this row: `ratio<=1` (orca, dense, 1,000 and 10,000 vehicles),
    `ratio<=0.5` (tessellation, 1,000 generators), `<10 ms` (step 10x100), `<150 ms` (10x1000),
    `<=0.1 ms, ratio<=1` (fast_step 2x4), `<=5 ms` (fast_step dense 10x100), `<=50 ms`
    (fast_step dense 10x1000), `<=10 s, identical` (montecarlo, 100 runs, 2 workers)."""
    target_met: bool | None = None
    note: str | None = None
    """Why a row was skipped or is unavailable, or what is unusual about it."""


@dataclass(frozen=True)
class BenchConfig:
    """What to run and how long to spend on each measurement."""

    sizes: tuple[tuple[int, int], ...] = DEFAULT_SIZES
    scenes: tuple[str, ...] = SCENE_KINDS
    stages: tuple[str, ...] = STAGES
    min_repeats: int = 5
    max_repeats: int = 50
    budget_s: float = 2.0
    """Time to spend on repeats of one measurement once `min_repeats` are done, s."""
    max_call_s: float = 60.0
    """Skip a size whose predicted single call exceeds this, s."""
    seed: int = 0
    mc_runs: int = 100
    """montecarlo: runs of each timed campaign."""
    mc_workers: tuple[int, ...] = (1, 2)
    """montecarlo: worker counts, one row each."""
    mc_baseline_runs: int = 10
    """montecarlo: runs of the `plan_step` campaign (the first of the same seed's)."""
    mc_seed: int = 1
    """montecarlo: the campaign's seed (the mission file's example command uses 1)."""

    @classmethod
    def quick(cls, **changes: object) -> BenchConfig:
        """Small sizes, few repeats, no Monte Carlo: the whole run in a few seconds."""
        base = cls(sizes=QUICK_SIZES, stages=PER_SIZE_STAGES, min_repeats=2, max_repeats=5,
                   budget_s=0.05, max_call_s=5.0, mc_runs=4, mc_baseline_runs=2)
        return replace(base, **changes)  # type: ignore[arg-type]


@dataclass(frozen=True)
class BenchReport:
    rows: tuple[BenchRow, ...]
    exponents: tuple[dict, ...]
    """Fitted growth exponents: `stage`, `scene`, `swarms`, `n_from`, `n_to`, `exponent`, `points`."""
    machine: dict = field(default_factory=dict)

    def rows_as_dicts(self) -> list[dict]:
        return [asdict(r) for r in self.rows]


def _target(stage: str, scene: str, swarms: int, per_swarm: int, vehicles: int) -> str | None:
    """The speed target set for a row, if any."""
    if stage == "orca" and scene == "dense" and vehicles in (1000, 10000):
        return "ratio<=1"  # vs pyrvo do_step + set_pref; stretch: ratio_do_step < 1
    if stage == "tessellation" and per_swarm == 1000:
        return "ratio<=0.5"  # 2x faster than shapely
    if stage == "step" and (swarms, per_swarm) == (10, 100):
        return "<10 ms"
    if stage == "step" and (swarms, per_swarm) == (10, 1000):
        return "<150 ms"
    if stage == "fast_step" and (swarms, per_swarm) == (2, 4):
        return "<=0.1 ms, ratio<=1"
    if stage == "fast_step" and scene == "dense" and (swarms, per_swarm) == (10, 100):
        return "<=5 ms"
    if stage == "fast_step" and scene == "dense" and (swarms, per_swarm) == (10, 1000):
        return "<=50 ms"
    return None


def _target_met(row: BenchRow) -> bool | None:
    if row.target is None or row.median_ms is None:
        return None
    if row.stage == "step":
        limit = 10.0 if row.vehicles_per_swarm == 100 else 150.0
        return row.median_ms < limit
    if row.stage == "fast_step":
        if row.vehicles_per_swarm == 4:
            return row.median_ms <= 0.1 and row.ratio is not None and row.ratio <= 1.0
        return row.median_ms <= (5.0 if row.vehicles_per_swarm == 100 else 50.0)
    if row.stage == "montecarlo":
        return row.median_ms <= 10_000.0 and bool(row.rows_identical)
    if row.ratio is None:
        return None
    return row.ratio <= (0.5 if row.stage == "tessellation" else 1.0)


def _predicted_s(measured: Sequence[tuple[int, float]], n: int) -> tuple[float, float] | None:
    """(seconds, exponent): a call at size `n` extrapolated from the two largest sizes measured
    (exponent at least 1), or as n^2 from a single one; None before any measurement."""
    if not measured:
        return None
    n_last, s_last = measured[-1]
    exponent = 2.0
    if len(measured) >= 2:
        n_prev, s_prev = measured[-2]
        if n_last > n_prev and s_last > 0 and s_prev > 0:
            exponent = max(1.0, math.log(s_last / s_prev) / math.log(n_last / n_prev))
    return s_last * (n / n_last) ** exponent, exponent


def _skip_reason(history: dict, key: tuple[str, str], n: int, config: BenchConfig) -> str | None:
    """Why a size is skipped: its call, extrapolated from smaller sizes, exceeds `max_call_s`."""
    prediction = _predicted_s(history.get(key, ()), n)
    if prediction is None or prediction[0] <= config.max_call_s:
        return None
    n_last, s_last = history[key][-1]
    return (
        f"skipped: predicted {prediction[0]:.0f} s per call (from {s_last:.3g} s at n={n_last}, "
        f"growth exponent {prediction[1]:.2f}) > max_call_s {config.max_call_s:g}"
    )


def _finish(row: BenchRow) -> BenchRow:
    if row.stage == "montecarlo":
        target = "<=10 s, identical" if row.workers == 2 and row.runs == 100 else None
        return replace(row, target=target, target_met=_target_met(replace(row, target=target)))
    row = replace(row, target=_target(row.stage, row.scene, row.swarms, row.vehicles_per_swarm, row.vehicles))
    return replace(row, target_met=_target_met(row))


def _repeat_args(config: BenchConfig) -> dict:
    return {
        "min_repeats": config.min_repeats, "max_repeats": config.max_repeats,
        "budget_s": config.budget_s, "long_call_s": config.max_call_s,
    }


def _bench_tessellation(scene: Scene, config: BenchConfig, n: int) -> BenchRow:
    points = scene.positions_enu_m[: scene.vehicles_per_swarm]  # swarm 0's generators
    polygon = shapely.Polygon(scene.area_vertices_enu_m)
    baseline = _timed(lambda: shapely_centroids(points, polygon))
    row = BenchRow(
        stage="tessellation", scene=scene.kind, swarms=scene.swarms,
        vehicles_per_swarm=scene.vehicles_per_swarm, vehicles=n, median_ms=None, repeats=0,
        per_vehicle_us=None, baseline="shapely", mean_neighbors=scene.mean_neighbors,
    )
    try:
        area = _convex_area(scene.area_vertices_enu_m)
        density = _uniform_density()
        diff = float(np.max(np.abs(our_centroids(points, area, density) - shapely_centroids(points, polygon))))
    except ImportError as exc:
        (base_t,) = measure_interleaved([baseline], **_repeat_args(config))
        ours_t, row = None, replace(row, note=f"unavailable: {exc}")
    else:
        ours_t, base_t = measure_interleaved(
            [_timed(lambda: our_centroids(points, area, density)), baseline], **_repeat_args(config)
        )
    row = replace(
        row, baseline_median_ms=base_t.median_s * 1e3, baseline_repeats=base_t.repeats,
        baseline_per_vehicle_us=base_t.median_s * 1e6 / n,
    )
    if ours_t is None:
        return row
    return replace(
        row, median_ms=ours_t.median_s * 1e3, repeats=ours_t.repeats,
        per_vehicle_us=ours_t.median_s * 1e6 / n, ratio=ours_t.median_s / base_t.median_s,
        max_abs_diff=diff,
    )


def _bench_orca(scene: Scene, config: BenchConfig, n: int, skip: str | None) -> BenchRow:
    rvo = PyrvoScene(scene)
    row = BenchRow(
        stage="orca", scene=scene.kind, swarms=scene.swarms,
        vehicles_per_swarm=scene.vehicles_per_swarm, vehicles=n, median_ms=None, repeats=0,
        per_vehicle_us=None, baseline="pyrvo", mean_neighbors=scene.mean_neighbors,
    )
    args = (scene.positions_enu_m, scene.velocities_enu_m_s, scene.pref_velocities_enu_m_s)
    ours_t = None
    if skip:
        row = replace(row, note=skip)
    else:
        try:
            ours = standard_orca(*args)
        except ImportError as exc:
            row = replace(row, note=f"unavailable: {exc}")
        else:
            diff = np.max(np.abs(ours.velocities_enu_m_s - rvo.new_velocities()), axis=1)
            feasible = np.asarray(ours.feasible)
            row = replace(
                row, max_abs_diff=float(diff.max()),
                max_abs_diff_feasible=float(diff[feasible].max()) if feasible.any() else None,
                infeasible_vehicles=int((~feasible).sum()),
            )
            ours_t, rvo_t = measure_interleaved(
                [_timed(lambda: standard_orca(*args)), rvo.run], **_repeat_args(config)
            )
    if ours_t is None:
        (rvo_t,) = measure_interleaved([rvo.run], **_repeat_args(config))
    set_pref_s, do_step_s = rvo_t.part_medians_s
    row = replace(
        row, baseline_median_ms=rvo_t.median_s * 1e3, baseline_repeats=rvo_t.repeats,
        baseline_do_step_ms=do_step_s * 1e3, baseline_set_pref_ms=set_pref_s * 1e3,
        baseline_per_vehicle_us=rvo_t.median_s * 1e6 / n,
    )
    if ours_t is None:
        return row
    return replace(
        row, median_ms=ours_t.median_s * 1e3, repeats=ours_t.repeats,
        per_vehicle_us=ours_t.median_s * 1e6 / n, ratio=ours_t.median_s / rvo_t.median_s,
        ratio_do_step=ours_t.median_s / do_step_s,
    )


def _bench_step(scene: Scene, config: BenchConfig, n: int, skip: str | None) -> BenchRow:
    row = BenchRow(
        stage="step", scene=scene.kind, swarms=scene.swarms,
        vehicles_per_swarm=scene.vehicles_per_swarm, vehicles=n, median_ms=None, repeats=0,
        per_vehicle_us=None, mean_neighbors=scene.mean_neighbors,
    )
    if skip:
        return replace(row, note=skip)
    try:
        step = _step_callable(scene)
    except ImportError as exc:
        return replace(row, note=f"unavailable: {exc}")
    try:
        (t,) = measure_interleaved([_timed(step)], **_repeat_args(config))
    except MemoryError:
        # All-pairs arrays at this size do not fit: report it rather than stop the run.
        return replace(row, note=f"failed: MemoryError at {n} vehicles")
    return replace(row, median_ms=t.median_s * 1e3, repeats=t.repeats, per_vehicle_us=t.median_s * 1e6 / n)


def _bench_fast_step(scene: Scene, config: BenchConfig, n: int, skip: str | None) -> BenchRow:
    row = BenchRow(
        stage="fast_step", scene=scene.kind, swarms=scene.swarms,
        vehicles_per_swarm=scene.vehicles_per_swarm, vehicles=n, median_ms=None, repeats=0,
        per_vehicle_us=None, baseline="shapely+pyrvo", reference="plan_step",
        mean_neighbors=scene.mean_neighbors,
    )
    if skip:
        return replace(row, note=skip)
    try:
        planner = _fast_step_planner(scene)
        reference = _step_callable(scene)
    except ImportError as exc:
        return replace(row, note=f"unavailable: {exc}")
    baseline = ShapelyPyrvoStep(scene)
    pos = np.ascontiguousarray(scene.positions_enu_m)
    vel = np.ascontiguousarray(scene.velocities_enu_m_s)
    ours = planner.step(pos, vel)
    # The same problem on each side: our centroids against shapely's, our velocities against
    # plan_step's (the baseline's ORCA is RVO2's standard one, no area: not the same velocities).
    shapely_cms = np.concatenate([shapely_centroids(p, baseline.polygon) for p in baseline.positions])
    centroid_diff = float(np.max(np.abs(ours.centroids_enu_m - shapely_cms)))
    ref_v = np.concatenate(reference().velocities_enu_m_s)
    ref_diff = float(np.max(np.abs(ours.velocities_enu_m_s - ref_v)))
    try:
        ours_t, ref_t, base_t = measure_interleaved(
            [_timed(lambda: planner.step(pos, vel)), _timed(reference), baseline.run],
            **_repeat_args(config),
        )
    except MemoryError:
        return replace(row, note=f"failed: MemoryError at {n} vehicles")
    return replace(
        row, median_ms=ours_t.median_s * 1e3, repeats=ours_t.repeats,
        per_vehicle_us=ours_t.median_s * 1e6 / n, baseline_median_ms=base_t.median_s * 1e3,
        baseline_repeats=base_t.repeats, baseline_per_vehicle_us=base_t.median_s * 1e6 / n,
        ratio=ours_t.median_s / base_t.median_s, reference_median_ms=ref_t.median_s * 1e3,
        ratio_reference=ours_t.median_s / ref_t.median_s, max_abs_diff=centroid_diff,
        max_abs_diff_reference=ref_diff,
    )


def paper_campaign_setup(*, compiled: bool = True):
    """The `montecarlo` row's campaign: `MONTECARLO_MISSION` as `swarmcover montecarlo` sets it
    up (its own max_steps, the no-avoidance baseline flight per run)."""
    from bridge.apps.commands.offline import _campaign_setup
    from bridge.apps.resources import shipped_config
    from bridge.mission.resolve import load_and_resolve

    plan = load_and_resolve(shipped_config(MONTECARLO_MISSION))
    setup = _campaign_setup(plan, max_steps=plan.max_steps, baseline=True)
    return replace(setup, compiled=compiled)


def _runs_differing(rows_a: Sequence[dict], rows_b: Sequence[dict]) -> int:
    """How many runs differ in some column by more than 1e-9 (relative to max(1, |value|))."""
    return sum(
        1 for a, b in zip(rows_a, rows_b)
        if any(
            not (isinstance(v, float) and isinstance(b.get(k), float)
                 and abs(v - b[k]) <= 1e-9 * max(1.0, abs(v))) and v != b.get(k)
            for k, v in a.items()
        )
    )


def _numeric_diff(rows_a: Sequence[dict], rows_b: Sequence[dict]) -> float:
    """Largest absolute difference over the numeric columns of two row lists (same runs)."""
    worst = 0.0
    for a, b in zip(rows_a, rows_b):
        for key, value in a.items():
            other = b.get(key)
            if isinstance(value, bool) or isinstance(other, bool):
                worst = max(worst, float(value != other))
            elif isinstance(value, (int, float)) and isinstance(other, (int, float)):
                worst = max(worst, abs(float(value) - float(other)))
            elif value != other:
                worst = math.inf
    return worst


def _bench_montecarlo(config: BenchConfig) -> list[BenchRow]:
    """The `montecarlo` rows (module docstring): one per worker count."""
    from bridge.apps.campaign import run_rows

    setup = paper_campaign_setup(compiled=True)
    runs, seed = config.mc_runs, config.mc_seed
    # Warm the compiled kernels (and their disk cache, which worker processes load).
    run_rows(replace(setup, max_steps=5), runs=1, seed=seed)
    gc.collect()
    start = time.perf_counter()
    base_rows = run_rows(replace(setup, compiled=False), runs=config.mc_baseline_runs, seed=seed)
    base_s = time.perf_counter() - start
    serial_rows = None
    out = []
    for workers in config.mc_workers:
        gc.collect()
        start = time.perf_counter()
        rows = run_rows(setup, runs=runs, seed=seed, workers=workers)
        wall_s = time.perf_counter() - start
        if serial_rows is None and workers == 1:
            serial_rows = rows
        identical = None if serial_rows is None else rows == serial_rows
        out.append(BenchRow(
            stage="montecarlo", scene="paper", swarms=2, vehicles_per_swarm=4, vehicles=8,
            median_ms=wall_s * 1e3, repeats=1, per_vehicle_us=None, baseline="plan_step",
            baseline_median_ms=base_s * 1e3, baseline_repeats=1,
            ratio=(wall_s / runs) / (base_s / config.mc_baseline_runs),
            max_abs_diff=_numeric_diff(rows, base_rows), workers=workers, runs=runs,
            runs_per_minute=60.0 * runs / wall_s, baseline_runs=config.mc_baseline_runs,
            baseline_runs_per_minute=60.0 * config.mc_baseline_runs / base_s,
            rows_identical=identical,
            note=(f"{runs} runs seed {seed}, {workers} worker(s); baseline: runs 0-"
                  f"{config.mc_baseline_runs - 1} through plan_step, serial; ratio per run; "
                  f"{_runs_differing(rows, base_rows)} of those runs differ from plan_step's "
                  "beyond 1e-9 (each step agrees to 1e-9; LP-fallback and deadlock thresholds "
                  "make whole runs diverge from rounding)"),
        ))
    return out


def run_bench(config: BenchConfig, *, progress: Callable[[str], None] | None = None) -> BenchReport:
    """Run every stage, scene and size of `config`; `progress` gets one line per row."""
    say = progress or (lambda _line: None)
    machine = machine_facts()  # before the run: the load average it started under
    rows: list[BenchRow] = []
    # (stage, scene) -> [(n, seconds per call)] measured so far in increasing n, for skipping.
    history: dict[tuple[str, str], list[tuple[int, float]]] = {}
    sizes = sorted(config.sizes, key=lambda s: (s[0] * s[1], s))
    for swarms, per_swarm in sizes:
        for kind in config.scenes:
            scene = make_scene(kind, swarms, per_swarm, seed=config.seed)
            for stage in config.stages:
                n = per_swarm if stage == "tessellation" else swarms * per_swarm
                if stage == "tessellation":
                    if any(r.stage == stage and r.scene == kind and r.vehicles == n for r in rows):
                        continue  # one swarm of N generators: the same for every swarm count
                    row = _bench_tessellation(scene, config, n)
                elif stage == "orca":
                    row = _bench_orca(scene, config, n, _skip_reason(history, (stage, kind), n, config))
                elif stage == "step":
                    row = _bench_step(scene, config, n, _skip_reason(history, (stage, kind), n, config))
                elif stage == "fast_step":
                    row = _bench_fast_step(scene, config, n, _skip_reason(history, (stage, kind), n, config))
                else:
                    continue  # montecarlo: once, below
                row = _finish(row)
                if row.median_ms is not None:
                    # fast_step: the three sides' sum, so the skip sees the slowest one too.
                    call_ms = row.median_ms + (row.baseline_median_ms or 0.0) + (row.reference_median_ms or 0.0) \
                        if stage == "fast_step" else row.median_ms
                    history.setdefault((stage, kind), []).append((n, call_ms / 1e3))
                rows.append(row)
                say(_progress_line(row))
    if "montecarlo" in config.stages:
        for row in _bench_montecarlo(config):
            row = _finish(row)
            rows.append(row)
            say(_progress_line(row))
    machine["load_average_1_5_15_end"] = _load_average()
    machine["finished_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    return BenchReport(rows=tuple(rows), exponents=tuple(fit_exponents(rows)), machine=machine)


def _progress_line(row: BenchRow) -> str:
    ours = "-" if row.median_ms is None else f"{row.median_ms:.3f} ms"
    base = "" if row.baseline_median_ms is None else f", {row.baseline} {row.baseline_median_ms:.3f} ms"
    ratio = "" if row.ratio is None else f", ratio {row.ratio:.2f}"
    diff = "" if row.max_abs_diff is None else f", max |diff| {row.max_abs_diff:.2e}"
    note = "" if row.note is None else f" ({row.note})"
    if row.stage == "montecarlo":
        return (
            f"montecarlo   paper  2x4, {row.workers} worker(s): {row.runs} runs in {ours} "
            f"({row.runs_per_minute:.0f} runs/min; plan_step {row.baseline_runs_per_minute:.0f} runs/min), "
            f"identical to serial: {row.rows_identical}, max |diff| vs plan_step {row.max_abs_diff:.2e}"
        )
    if row.stage == "fast_step":
        note = f", plan_step {row.reference_median_ms:.3f} ms" + note if row.reference_median_ms else note
    return (
        f"{row.stage:<12} {row.scene:<6} {row.swarms}x{row.vehicles_per_swarm}: "
        f"{ours}{base}{ratio}{diff}{note}"
    )


def fit_exponents(rows: Sequence[BenchRow], *, n_range: tuple[int, int] = GROWTH_RANGE) -> list[dict]:
    """Least-squares slope of log(median) against log(vehicles per swarm), per stage, scene and
    swarm count, over the rows with vehicles per swarm in `n_range` (at least two sizes)."""
    groups: dict[tuple[str, str, int], list[BenchRow]] = {}
    for row in rows:
        if row.median_ms is not None and n_range[0] <= row.vehicles_per_swarm <= n_range[1]:
            groups.setdefault((row.stage, row.scene, row.swarms), []).append(row)
    fits = []
    for (stage, scene, swarms), members in sorted(groups.items()):
        ns = sorted({r.vehicles_per_swarm for r in members})
        if len(ns) < 2:
            continue
        x = np.log([r.vehicles_per_swarm for r in members])
        y = np.log([r.median_ms for r in members])
        slope = float(np.polyfit(x, y, 1)[0])
        fits.append(
            {"stage": stage, "scene": scene, "swarms": swarms, "n_from": ns[0], "n_to": ns[-1],
             "exponent": slope, "points": len(members)}
        )
    return fits


# --- machine facts ------------------------------------------------------------------------


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and commit else None


def _load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def machine_facts() -> dict:
    """What the figures depend on: CPU, thread settings, library versions, load, commit."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    load = _load_average()
    try:
        step_params: dict | None = asdict(step_avoidance_params())
    except ImportError:
        step_params = None
    env_keys = (
        "OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
        "NUMBA_NUM_THREADS",
    )
    return {
        "utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "cpu_model": _cpu_model(),
        "load_average_1_5_15": load,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "scipy": _version("scipy"),
        "shapely": shapely.__version__,
        "geos": ".".join(str(v) for v in shapely.geos_version),
        "pyrvo": _version("pyrvo"),
        "numba": _version("numba"),
        "env": {key: os.environ.get(key) for key in env_keys},
        "git_commit": _git_commit(),
        "scene": {
            "radius_m": RADIUS_M, "max_speed_m_s": MAX_SPEED_M_S, "tau_s": TAU_S, "dt_s": DT_S,
            "gain": GAIN, "neighbor_dist_m": REACH_M, "max_neighbors": MAX_NEIGHBORS,
            "dense_spacing_m": DENSE_SPACING_M, "sparse_spacing_m": SPARSE_SPACING_M,
        },
        "step_avoidance_params": step_params,
    }


# --- markdown -----------------------------------------------------------------------------


def _md(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _diff(row: BenchRow) -> str:
    text = _md(row.max_abs_diff, ".1e")
    if row.infeasible_vehicles and row.max_abs_diff_feasible is not None:
        text += f" ({row.max_abs_diff_feasible:.1e} on feasible; {row.infeasible_vehicles} infeasible)"
    return text


def format_markdown(report: BenchReport) -> str:
    """The report as a GitHub markdown table, then the growth exponents and notes (README)."""
    lines = [
        "| stage | scene | size | n | ours ms | us/veh | reps | baseline | base ms | base us/veh "
        "| ratio | do_step ms | ratio do_step | plan_step ms | ratio plan_step | runs/min "
        "| max abs diff | target | met |",
        "|---|---|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in report.rows:
        met = "-" if r.target_met is None else ("yes" if r.target_met else "**no**")
        lines.append(
            f"| {r.stage} | {r.scene} | {r.swarms}x{r.vehicles_per_swarm} | {r.vehicles} "
            f"| {_md(r.median_ms, '.3f')} | {_md(r.per_vehicle_us, '.2f')} | {r.repeats} "
            f"| {r.baseline or '-'} | {_md(r.baseline_median_ms, '.3f')} "
            f"| {_md(r.baseline_per_vehicle_us, '.2f')} | {_md(r.ratio, '.2f')} "
            f"| {_md(r.baseline_do_step_ms, '.3f')} | {_md(r.ratio_do_step, '.2f')} "
            f"| {_md(r.reference_median_ms, '.3f')} | {_md(r.ratio_reference, '.3f')} "
            f"| {_md(r.runs_per_minute, '.0f')} | {_diff(r)} | {r.target or ('skipped' if (r.note or '').startswith('skipped') else '')} | {met} |"
        )
    lines.append("")
    for fit in report.exponents:
        lines.append(
            f"- growth exponent, {fit['stage']} {fit['scene']} {fit['swarms']}xN, "
            f"N {fit['n_from']}..{fit['n_to']}: **{fit['exponent']:.2f}** ({fit['points']} points)"
        )
    for r in report.rows:
        if r.note:
            lines.append(f"- {r.stage} {r.scene} {r.swarms}x{r.vehicles_per_swarm}: {r.note}")
    m = report.machine
    lines.append(
        f"- machine: {m.get('cpu_model')}, cpu_count {m.get('cpu_count')}, load average (1, 5, 15 "
        f"min) at start {m.get('load_average_1_5_15')}, at end {m.get('load_average_1_5_15_end')}, Python {m.get('python')}, numpy {m.get('numpy')}, "
        f"shapely {m.get('shapely')} (GEOS {m.get('geos')}), pyrvo {m.get('pyrvo')}, "
        f"OPENBLAS_CORETYPE={m.get('env', {}).get('OPENBLAS_CORETYPE')}, commit {m.get('git_commit')}, "
        f"{m.get('utc')}"
    )
    return "\n".join(lines) + "\n"
