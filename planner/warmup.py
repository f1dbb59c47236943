"""Warm the planner's compiled kernels before a flight, and scenes to time a step of a mission's size.

numba compiles a kernel on its first call: on a fresh install the first `plan_step` of a flight
took 4.7 s, dozens of control periods in which the vehicles fly blind. Every
kernel (`planner.fast_orca`, `planner.neighbours`) is compiled with `cache=True`, so numba keeps
the machine code on disk (next to the module, in `__pycache__`, or under `NUMBA_CACHE_DIR` when
that directory is read-only) and later processes only load it; the first process after an
install or an upgrade still compiles.

`warm_up` runs `plan_step` on tiny scenes through every path a flight takes: the fast path in
the flight's own settings (one planner swarm, the others estimated, a one-vehicle stand-in swarm
as the flight gives stale vehicles and unidentified tracks), the other share variant (one scalar
share, or a per-pair share table), and a crowded scene whose linear programs are infeasible
(RVO2's linearProgram3) and whose safety pass scales and stops vehicles. Every compiled kernel
is typed the same way whatever the settings (the share table and the edge arrays are always
arrays), so this compiles or loads each one, once per process.

`timing_scene` places a mission's own number of vehicles in its area, deterministically, so the
caller can time a few steps of the size it will fly (the planner has no clocks; `bridge.flight.controller`
times them and refuses to arm when they do not fit in the control period).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from planner.algorithm import plan_step
from planner.area import ConvexArea
from planner.density import Density
from planner.errors import PlannerInputError
from planner.freespace import FreeSpace
from planner.params import OWN_SWARM_RESPONSIBILITY, AvoidanceParams, SwarmParams

_TIMING_SEED = 20261216
"""Seed of `timing_scene`'s default placement (any fixed value: the scene only has to be the same
every time)."""


def _ring(centre_enu_m: NDArray[np.float64], n: int, radius_m: float, phase_rad: float) -> NDArray[np.float64]:
    angles = phase_rad + 2.0 * np.pi * np.arange(n) / n
    ring: NDArray[np.float64] = centre_enu_m + radius_m * np.column_stack([np.cos(angles), np.sin(angles)])
    return ring


def _tiny_scenes(area: ConvexArea, swarms: Sequence[SwarmParams]) -> list[list[NDArray[np.float64]]]:
    """Two scenes: vehicles spread around the area's centroid, and a crowd packed there."""
    centre = np.asarray(area.centroid_enu_m, dtype=float)
    room_m = float(area.boundary_distance_m(centre))
    if not room_m > 0.0:
        raise PlannerInputError("warm_up: the area's centroid is on its boundary")
    radius = min(s.radius_m for s in swarms)
    spread = [_ring(centre, 2, 0.5 * room_m * (s + 1) / (len(swarms) + 1), 0.7 * s) for s in range(len(swarms))]
    # The crowd: rings of 2.05 r spacing (the first pair overlapping) around the centroid,
    # shrunk to fit the area whatever its size.
    pitch = min(2.05 * radius, 0.8 * room_m / len(swarms))
    crowd = [_ring(centre, 3, pitch * (s + 1), 0.4 * s) for s in range(len(swarms))]
    crowd[0][1] = crowd[0][0] + np.array([0.9 * pitch, 0.0])
    # The last swarm is the one-vehicle stand-in.
    return [[*spread[:-1], spread[-1][:1]], [*crowd[:-1], crowd[-1][:1]]]


def _draw_inside(
    rng: np.random.Generator,
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    counts: Sequence[int],
    accept: Callable[[NDArray[np.float64]], NDArray[np.bool_]],
    *,
    batch: int,
    max_batches: int | None = None,
) -> list[NDArray[np.float64]] | None:
    """Points uniform in the box `lo`-`hi` that `accept` keeps (rejection sampling, `batch` at a
    time), split into one `(counts[s], 2)` array per swarm; None when `max_batches` batches did
    not hold enough."""
    total = sum(counts)
    found = np.zeros((0, 2))
    drawn = 0
    while found.shape[0] < total:
        if max_batches is not None and drawn >= max_batches:
            return None
        points = rng.uniform(lo, hi, size=(batch, 2))
        drawn += 1
        found = np.concatenate([found, points[accept(points)]])
    offsets = np.concatenate([[0], np.cumsum(counts)])
    return [found[offsets[k] : offsets[k + 1]].copy() for k in range(len(counts))]


def _free_scene(free_space: FreeSpace, swarms: Sequence[SwarmParams], *, seed: int) -> list[NDArray[np.float64]]:
    """Two vehicles per swarm (one for the last, the stand-in) inside F, each disc clear of its
    edges and zones, drawn from F's bounding box with a fixed seed (the same scene every time)."""
    radius_m = max(s.radius_m for s in swarms)

    def clear(points: NDArray[np.float64]) -> NDArray[np.bool_]:
        inside: NDArray[np.bool_] = np.asarray(free_space.boundary_distance_m(points)) > radius_m
        inside &= np.asarray(free_space.contains(points, tol_m=0.0), dtype=bool)
        return inside

    bounds = free_space.bounds
    scene = _draw_inside(
        np.random.default_rng(seed),
        np.array(bounds[:2]),
        np.array(bounds[2:]),
        [2] * (len(swarms) - 1) + [1],
        clear,
        batch=64,
        max_batches=64,
    )
    if scene is None:
        raise PlannerInputError("warm_up: no room for a vehicle's disc in the free space")
    return scene


def warm_up(
    area: ConvexArea,
    *,
    density: Density,
    swarms: Sequence[SwarmParams],
    params: AvoidanceParams,
    free_space: FreeSpace | None = None,
) -> int:
    """Run `plan_step` through every compiled path a flight uses (module docstring); returns the
    number of steps run.

    `swarms` and `params` are the flight's (the result does not depend on them beyond which
    paths run; a mission's own are best). A stand-in one-vehicle swarm is added as the flight
    adds its obstacles. `free_space`: the mission's F (no-fly zones, a non-convex area), whose
    steps run kernels of their own (the cells cut by F, the zones' constraints): a scene inside
    it is stepped too. Raises `PlannerInputError` when `swarms` is empty.
    """
    if not swarms:
        raise PlannerInputError("warm_up: at least one swarm is needed")
    obstacle = SwarmParams("warm-up obstacle", swarms[0].radius_m, 1e-4, 1.0, safety_margin_m=0.1)
    every = [*swarms, obstacle]
    other_share = 1.0 if params.foreign_responsibility == OWN_SWARM_RESPONSIBILITY else OWN_SWARM_RESPONSIBILITY
    variants = [params, replace(params, foreign_responsibility=other_share)]
    if params.enabled and params.mode == "safe":
        # A long horizon over a short step makes the crowd's LPs infeasible and the pass busy.
        variants.append(replace(params, tau_s=20.0 * params.dt_s))
    steps = 0
    for scene in _tiny_scenes(area, every):
        velocities = [np.zeros_like(p) for p in scene]
        velocities[0][0] = (swarms[0].max_speed_m_s, 0.0)  # the "current" reference sees motion
        for variant in variants:
            plan_step(scene, velocities, every, area, density=density, params=variant, plan_for=[0])
            steps += 1
    if free_space is not None:
        scene = _free_scene(free_space, every, seed=_TIMING_SEED)
        velocities = [np.zeros_like(p) for p in scene]
        velocities[0][0] = (swarms[0].max_speed_m_s, 0.0)
        for variant in variants:
            plan_step(
                scene, velocities, every, area, density=density, params=variant, plan_for=[0], free_space=free_space
            )
            steps += 1
    return steps


def timing_scene(
    area: ConvexArea, vehicle_counts: Sequence[int], *, seed: int = _TIMING_SEED
) -> list[NDArray[np.float64]]:
    """Positions for a step of a mission's size: one `(vehicle_counts[s], 2)` array per swarm,
    uniform in `area` (rejection sampling from its bounding box), the same for the same seed.

    Discs may overlap: the scene is for timing a step, not for flying it.
    """
    counts = [int(c) for c in vehicle_counts]
    if not counts or min(counts) < 1:
        raise PlannerInputError(f"timing_scene: every swarm needs at least one vehicle, got {counts}")
    scene = _draw_inside(
        np.random.default_rng(seed),
        area.vertices_enu_m.min(axis=0),
        area.vertices_enu_m.max(axis=0),
        counts,
        lambda points: np.asarray(area.contains(points, tol_m=0.0), dtype=bool),
        batch=4 * sum(counts),
    )
    assert scene is not None  # no batch limit: drawn until enough
    return scene
