"""`plan_step` through the compiled step: one `planner.fast_step.StepPlanner` per scene shape, kept.

`plan_step` validates its inputs and runs each stage as its own numpy or numba call; at the sizes
people fly, that fixed overhead is most of a step (2.4 ms for the paper's 2 x 4, where the
compiled step takes 0.05 ms). A flight calls `plan_step` every control period with the same
swarms, area, density and parameters and vehicle counts that change only when a track appears
or goes, so the compiled planner for each shape is built once and kept (`_CACHE`, the last
`CACHE_SIZE` shapes), and each step is one compiled call plus the `StepResult` built from its
buffers (copies: the planner's buffers are overwritten by its next step).

What the compiled step takes (`compiled_takes`): the fast path of a scene with a
`UniformDensity`, no free space, no vehicle flagged non-cooperative and no empty swarm; everything else
runs `plan_step`'s own paths. A step the kernel gives back (coincident generators) runs
`plan_step`'s fast path, as `StepPlanner` does. Results equal `plan_step`'s own paths to 1e-9
(`tests/planner/test_fast_step.py` holds the kernel to them; `tests/planner/test_step_dispatch.py`
holds this module's `StepResult` to them field by field).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.area import ConvexArea
from planner.density import Density, UniformDensity
from planner.fast_step import StepPlanner
from planner.params import AvoidanceParams, NonCooperative, StepResult, SwarmParams
from planner.scene import _scene

__all__ = ["CACHE_SIZE", "compiled_step", "compiled_takes", "uncompiled"]

#: Scene shapes kept (a flight sees a handful: its own swarm with 0, 1, 2... tracked groups).
CACHE_SIZE = 16

#: FastStep.flags columns, in the order StepResult names them.
_FLAG_FIELDS = ("infeasible", "safety_limited", "safety_stopped", "sidestepped", "held")


@dataclass
class _Entry:
    area: ConvexArea
    density: Density
    planner: StepPlanner
    lock: threading.Lock


_CACHE: OrderedDict[tuple[object, ...], _Entry] = OrderedDict()
_CACHE_LOCK = threading.Lock()
_INSIDE = threading.local()
"""Set while a compiled step runs: its fallback calls `plan_step`, which must not come back here."""


@contextmanager
def uncompiled() -> Iterator[None]:
    """Within it, this thread's `plan_step(fast=True)` calls take `plan_step`'s own fast path
    (what tests and benchmarks compare the compiled step with)."""
    before = getattr(_INSIDE, "active", False)
    _INSIDE.active = True
    try:
        yield
    finally:
        _INSIDE.active = before


def compiled_takes(
    positions_enu_m: Sequence[ArrayLike],
    density: Density,
    free_space: object | None,
    noncooperative: NonCooperative | None,
) -> bool:
    """Whether `plan_step(fast=True)` of this scene runs as one compiled call (a `NonCooperative`
    that flags nobody is the plain step, as in `plan_step`)."""
    if getattr(_INSIDE, "active", False):
        return False
    if noncooperative is not None and noncooperative.any():
        return False
    if free_space is not None or type(density) is not UniformDensity:
        return False
    return all(np.shape(p)[:1] != (0,) for p in positions_enu_m)


def _planner_for(
    swarms: Sequence[SwarmParams],
    area: ConvexArea,
    density: Density,
    params: AvoidanceParams,
    counts: tuple[int, ...],
    plan_for: Sequence[int | str] | None,
) -> _Entry:
    key = (tuple(swarms), id(area), density, params, counts, None if plan_for is None else tuple(plan_for))
    with _CACHE_LOCK:
        entry = _CACHE.get(key)
        if entry is not None and entry.area is area:
            _CACHE.move_to_end(key)
            return entry
    planner = StepPlanner(swarms, area, density=density, params=params, vehicle_counts=counts, plan_for=plan_for)
    entry = _Entry(area, density, planner, threading.Lock())
    with _CACHE_LOCK:
        _CACHE[key] = entry  # the area object is kept: its id cannot be reused while cached
        _CACHE.move_to_end(key)
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    return entry


def compiled_step(
    positions_enu_m: Sequence[ArrayLike],
    velocities_enu_m_s: Sequence[ArrayLike],
    swarms: Sequence[SwarmParams],
    area: ConvexArea,
    *,
    density: Density,
    params: AvoidanceParams,
    plan_for: Sequence[int | str] | None,
) -> StepResult | None:
    """`plan_step`'s `StepResult` from the compiled step, or None when the kernel gave the step
    back (coincident generators: the caller runs its own fast path)."""
    scene = _scene(positions_enu_m, velocities_enu_m_s, swarms)  # plan_step's own checks and messages
    pos, vel = scene.pos_all, scene.vel_all
    counts = tuple(p.shape[0] for p in scene.positions)
    entry = _planner_for(swarms, area, density, params, counts, plan_for)
    planner = entry.planner
    with entry.lock:
        with uncompiled():
            r = planner.step(pos, vel)
        if not r.compiled:
            return None
        tessellations = planner.tessellations(pos)
        b = planner.swarm_start
        n_swarms = len(swarms)

        def per_swarm(values: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
            return tuple(values[b[s] : b[s + 1]].copy() for s in range(n_swarms))

        flags = {name: planner.split(r.flags[:, k]) for k, name in enumerate(_FLAG_FIELDS)}
        return StepResult(
            planned=planner.planned,
            velocities_enu_m_s=planner.split(r.velocities_enu_m_s),
            lp_velocities_enu_m_s=planner.split(r.lp_velocities_enu_m_s),
            preferred_enu_m_s=per_swarm(r.preferred_enu_m_s),
            centroids_enu_m=per_swarm(r.centroids_enu_m),
            tessellations=tessellations,
            infeasible=flags["infeasible"],
            max_violation_m_s=planner.split(r.max_violation_m_s),
            safety_limited=flags["safety_limited"],
            safety_stopped=flags["safety_stopped"],
            safety_fallback=r.safety_fallback,
            sidestepped=flags["sidestepped"],
            held=flags["held"],
        )
