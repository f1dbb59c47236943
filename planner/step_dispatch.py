"""`plan_step` through the compiled step: `planner.fast_step.StepPlanner`s kept per scene shape.

`plan_step` validates its inputs and runs each stage as its own numpy or numba call; at the sizes
people fly, that fixed overhead is most of a step (1.2 ms for the paper's 2 x 4, where the
compiled step takes 0.05 ms). A flight calls `plan_step` every control period with the same
swarms, area, density and parameters, and vehicle counts that change only when a track appears
or goes, so the compiled planner of each shape is built once and kept (`StepPlanners`, one per
area and density, the last `AREAS_KEPT` of them), and each step is one compiled call plus the
`StepResult` built from its buffers (copies: a planner's buffers are overwritten by its next step).

What the compiled step takes (`compiled_takes`): the fast path of a scene with a
`UniformDensity`, no free space and no empty swarm, non-cooperative vehicles included; every
other scene runs `plan_step`'s own paths. A step the kernel gives back (coincident generators)
runs `plan_step`'s fast path. Results equal `plan_step`'s own paths to 1e-9
(`tests/planner/test_fast_step.py` holds the kernel to them; `tests/planner/test_step_dispatch.py`
this module's `StepResult`, field by field).

Concurrency without locks (the planner imports no threading): each kept planner has one token,
taken with an atomic `list.pop` for the step and put back after its results are copied out; a
caller that finds it taken (another thread in the middle of that planner's step) runs `plan_step`'s
own path instead, with the same result. `uncompiled()` switches the compiled step off for the
whole process while it lasts (for tests and benchmarks comparing the paths).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterator, Sequence
from typing import overload
from contextlib import contextmanager
from weakref import WeakKeyDictionary

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.area import ConvexArea
from planner.density import Density, UniformDensity
from planner.fast_step import StepPlanner, StepPlanners, tessellation_from_cells
from planner.params import AvoidanceParams, NonCooperative, StepResult, SwarmParams
from planner.scene import _scene
from planner.voronoi import Tessellation

__all__ = ["AREAS_KEPT", "LazyTessellations", "compiled_step", "compiled_takes", "uncompiled"]

#: Areas (with their densities) whose planners are kept; a flight or a campaign has one.
AREAS_KEPT = 4

#: FastStep.flags columns, in the order StepResult names them.
_FLAG_FIELDS = ("infeasible", "safety_limited", "safety_stopped", "sidestepped", "held")

_KEPT: OrderedDict[tuple[int, Density], tuple[ConvexArea, StepPlanners]] = OrderedDict()
"""Per (id(area), density): the area itself (so its id is not reused while kept) and its planners."""
_TOKENS: WeakKeyDictionary[StepPlanner, list[bool]] = WeakKeyDictionary()
"""Per kept planner: its one token while no step runs on it (gone with the planner)."""
_UNCOMPILED: list[None] = []
"""One entry per `uncompiled()` and per compiled step under way (whose fallback calls
`plan_step`): list.append and list.pop are atomic, where `+= 1` is not."""


@contextmanager
def uncompiled() -> Iterator[None]:
    """Within it, `plan_step(fast=True)` calls take `plan_step`'s own fast path (what tests and
    benchmarks compare the compiled step with)."""
    _UNCOMPILED.append(None)
    try:
        yield
    finally:
        _UNCOMPILED.pop()


def compiled_takes(
    positions_enu_m: Sequence[ArrayLike],
    density: Density,
    free_space: object | None,
    noncooperative: NonCooperative | None,
) -> bool:
    """Whether `plan_step(fast=True)` of this scene runs as one compiled call."""
    if _UNCOMPILED:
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
) -> StepPlanner:
    key = (id(area), density)
    kept = _KEPT.get(key)
    if kept is None or kept[0] is not area:
        kept = (area, StepPlanners(area, density=density))
        _KEPT[key] = kept
        while len(_KEPT) > AREAS_KEPT:
            _KEPT.popitem(last=False)
    _KEPT.move_to_end(key)
    return kept[1].get(swarms, params=params, vehicle_counts=counts, plan_for=plan_for)


def compiled_step(
    positions_enu_m: Sequence[ArrayLike],
    velocities_enu_m_s: Sequence[ArrayLike],
    swarms: Sequence[SwarmParams],
    area: ConvexArea,
    *,
    density: Density,
    params: AvoidanceParams,
    plan_for: Sequence[int | str] | None,
    noncooperative: NonCooperative | None = None,
) -> StepResult | None:
    """`plan_step`'s `StepResult` from the compiled step, or None when the kernel gave the step
    back (coincident generators) or another thread is stepping the same planner: the caller
    then runs its own fast path."""
    scene = _scene(positions_enu_m, velocities_enu_m_s, swarms)  # plan_step's own checks and messages
    pos, vel = scene.pos_all, scene.vel_all
    counts = tuple(p.shape[0] for p in scene.positions)
    planner = _planner_for(swarms, area, density, params, counts, plan_for)
    tokens = _TOKENS.setdefault(planner, [True])
    try:
        tokens.pop()  # atomic: one step at a time on this planner's buffers
    except IndexError:
        return None  # another thread is in this planner's step: plan_step's own path
    _UNCOMPILED.append(None)  # its fallback (coincident generators) calls plan_step
    try:
        r = planner.step(pos, vel, noncooperative=noncooperative)
        if not r.compiled:
            return None
        return _result(planner, pos)
    finally:
        _UNCOMPILED.pop()
        tokens.append(True)


class LazyTessellations(Sequence[Tessellation]):
    """A step's tessellations, one per swarm, built when first asked for: most callers read the
    velocities every step and the cells a few times a second (the flight's status), and building
    them cost half of a 2 x 4 step. The kernel's cell buffers are copied now (the planner's next
    step overwrites them); the `Tessellation`s, equal to `StepPlanner.tessellations`', later."""

    def __init__(self, planner: StepPlanner, positions_enu_m: NDArray[np.float64]) -> None:
        n = planner.n_vehicles
        self._cells = planner._cell_buf[:n].copy()
        self._counts = planner._cell_count[:n].copy()
        self._masses = planner.result.masses.copy()
        self._centroids = planner.result.centroids_enu_m.copy()
        self._positions = positions_enu_m
        self._bounds = planner.swarm_start.copy()
        self._built: list[Tessellation | None] = [None] * (len(self._bounds) - 1)

    def __len__(self) -> int:
        return len(self._built)

    @overload
    def __getitem__(self, index: int) -> Tessellation: ...

    @overload
    def __getitem__(self, index: slice) -> Sequence[Tessellation]: ...

    def __getitem__(self, index: int | slice) -> Tessellation | Sequence[Tessellation]:
        if isinstance(index, slice):
            return tuple(self[k] for k in range(len(self))[index])
        k = range(len(self))[index]  # IndexError as a tuple's
        built = self._built[k]
        if built is None:
            lo, hi = int(self._bounds[k]), int(self._bounds[k + 1])
            built = tessellation_from_cells(
                self._cells, self._counts, self._masses, self._centroids, self._positions, lo, hi
            )
            self._built[k] = built
        return built


def _result(planner: StepPlanner, pos: NDArray[np.float64]) -> StepResult:
    """The `StepResult` of the planner's last (compiled) step, copied out of its buffers."""
    r = planner.result
    b = planner.swarm_start
    n_swarms = len(planner.swarms)

    def per_swarm(values: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        return tuple(values[b[s] : b[s + 1]].copy() for s in range(n_swarms))

    flags = {name: planner.split(r.flags[:, k]) for k, name in enumerate(_FLAG_FIELDS)}
    return StepResult(
        planned=planner.planned,
        velocities_enu_m_s=planner.split(r.velocities_enu_m_s),
        lp_velocities_enu_m_s=planner.split(r.lp_velocities_enu_m_s),
        preferred_enu_m_s=per_swarm(r.preferred_enu_m_s),
        centroids_enu_m=per_swarm(r.centroids_enu_m),
        tessellations=LazyTessellations(planner, pos),
        infeasible=flags["infeasible"],
        max_violation_m_s=planner.split(r.max_violation_m_s),
        safety_limited=flags["safety_limited"],
        safety_stopped=flags["safety_stopped"],
        safety_fallback=r.safety_fallback,
        sidestepped=flags["sidestepped"],
        held=flags["held"],
    )
