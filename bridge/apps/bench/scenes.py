"""The benchmark scenes (`bridge.apps.bench`'s docstring): their parameters, the sizes,
`make_scene`, which lays out a `dense` or `sparse` scene of S swarms of N vehicles, and
`make_zones_scene`, the `zones` row's L field scaled to 10 x 100."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from planner.area import ConvexArea
    from planner.density import Density
    from planner.freespace import FreeSpace
    from planner.params import AvoidanceParams, SwarmParams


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
STAGES = ("tessellation", "orca", "step", "fast_step", "zones", "montecarlo")
"""Every stage; `BenchConfig.quick` leaves out `zones` (a 10 x 100 scene) and `montecarlo` (tens of seconds)."""
PER_SIZE_STAGES = ("tessellation", "orca", "step", "fast_step")
MONTECARLO_MISSION = "paper_montecarlo.yaml"
"""The shipped mission of the `montecarlo` row (`bridge.apps.resources.shipped_config`)."""
ZONES_MISSION = "plan_l_field_zones.yaml"
"""The shipped mission of the `zones` row: the L field with its shed and tree (`make_zones_scene`)."""
ZONES_SWARMS = 10
ZONES_PER_SWARM = 100
ZONES_SPACING_M = 2.2
"""The `zones` scene's vehicles are placed at least this far apart (centres), discs in F."""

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
    inside: NDArray[np.bool_] = np.all(points @ normals.T <= offsets - margin_m, axis=1)
    return inside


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


@dataclass(frozen=True, eq=False)
class ZonesScene:
    """The `zones` row's scene (`make_zones_scene`): per-swarm arrays, as `plan_step` takes them."""

    free_space: FreeSpace
    """F: the mission's L minus its zones, scaled."""
    area: ConvexArea
    """The mission's area (the L's hull), scaled: where the cells are cut, and the convex side's area."""
    density: Density
    params: AvoidanceParams
    swarms: tuple[SwarmParams, ...]
    positions_enu_m: tuple[NDArray[np.float64], ...]
    velocities_enu_m_s: tuple[NDArray[np.float64], ...]

    @property
    def n_vehicles(self) -> int:
        return sum(len(p) for p in self.positions_enu_m)


def _spaced(candidates: NDArray[np.float64], n: int, spacing_m: float) -> NDArray[np.float64]:
    """The first `n` candidates, in order, each more than `spacing_m` from every one kept before
    (a greedy pass over a grid of `spacing_m` cells)."""
    kept: list[NDArray[np.float64]] = []
    cells: dict[tuple[int, int], list[int]] = {}
    for p in candidates:
        if len(kept) == n:
            break
        cx, cy = int(math.floor(p[0] / spacing_m)), int(math.floor(p[1] / spacing_m))
        near = (k for dx in (-1, 0, 1) for dy in (-1, 0, 1) for k in cells.get((cx + dx, cy + dy), ()))
        if all(math.hypot(*(p - kept[k])) > spacing_m for k in near):
            cells.setdefault((cx, cy), []).append(len(kept))
            kept.append(p)
    if len(kept) < n:
        raise ValueError(f"zones scene: room for {len(kept)} of {n} vehicles")
    return np.array(kept)


def make_zones_scene(*, seed: int = 0) -> ZonesScene:
    """The L field of `ZONES_MISSION` (the L, the shed and the tree) scaled about the origin by
    sqrt(1000 / 11), vertices and zones, so that `ZONES_SWARMS` x `ZONES_PER_SWARM` vehicles fly
    at the mission's density: placed at random (`seed`) with their discs in F and more than
    `ZONES_SPACING_M` apart, the swarms mixed over the field, the mission's swarm parameters
    with its gains 0.5 / 0.6 / 0.7 in turn (three views), velocities and positions after one
    step from rest. `benchmarks/bench_free_step.py`'s 10 x 100 scene (the same for seed 0)."""
    import shapely

    from bridge.apps.resources import shipped_config
    from bridge.mission.resolve import load_and_resolve
    from planner.algorithm import plan_step
    from planner.area import ConvexArea
    from planner.freespace import FreeSpace
    from planner.params import SwarmParams

    plan = load_and_resolve(shipped_config(ZONES_MISSION))
    free = plan.free_space
    assert free is not None, f"{ZONES_MISSION} has zones"
    swarms = list(plan.swarm_params)
    n = ZONES_SWARMS * ZONES_PER_SWARM
    k = math.sqrt(n / sum(len(p) for p in plan.starts_enu_m))
    big = FreeSpace.from_vertices(free.outer_enu_m * k, holes=[h * k for h in free.holes_enu_m])
    area = ConvexArea.from_vertices(np.asarray(plan.area.vertices_enu_m) * k)
    rng = np.random.default_rng(seed)
    lo, hi = big.outer_enu_m.min(axis=0), big.outer_enu_m.max(axis=0)
    candidates = rng.uniform(lo, hi, size=(20 * n, 2))
    radius = max(s.radius_m for s in swarms)
    candidates = candidates[shapely.covers(big.inflated(radius + 0.05), shapely.points(candidates))]
    points = _spaced(candidates, n, ZONES_SPACING_M)
    swarm_of = rng.permutation(np.arange(n) % ZONES_SWARMS)
    pos = [points[swarm_of == s] for s in range(ZONES_SWARMS)]
    base = swarms[0]
    zone_swarms = tuple(
        SwarmParams(f"s{s}", base.radius_m, base.max_speed_m_s, swarms[s % len(swarms)].gain)
        for s in range(ZONES_SWARMS)
    )
    params = plan.avoidance
    step = plan_step(
        pos, [np.zeros_like(p) for p in pos], zone_swarms, area, density=plan.density, params=params, free_space=big
    )
    vel = [np.asarray(v, dtype=float) for v in step.velocities_enu_m_s]
    pos = [p + params.dt_s * v for p, v in zip(pos, vel)]
    return ZonesScene(
        free_space=big,
        area=area,
        density=plan.density,
        params=params,
        swarms=zone_swarms,
        positions_enu_m=tuple(pos),
        velocities_enu_m_s=tuple(vel),
    )
