"""A planner step's inputs, validated and flattened over the swarms (vehicle order: swarm by
swarm), and the planning swarms' indices: shared by `planner.algorithm.plan_step`,
`planner.fast_step.StepPlanner` and `planner.reference.plan_step_reference`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner.errors import PlannerInputError
from planner.params import SwarmParams

# --- input handling -----------------------------------------------------------------------


def _as_swarm_arrays(values: Sequence[ArrayLike], counts: Sequence[int] | None, what: str) -> list[NDArray[np.float64]]:
    arrays = []
    for s, value in enumerate(values):
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
            raise PlannerInputError(f"{what}[{s}] must have shape (n_s >= 1, 2), got {arr.shape}")
        if counts is not None and arr.shape[0] != counts[s]:
            raise PlannerInputError(f"{what}[{s}] has {arr.shape[0]} rows, positions_enu_m[{s}] has {counts[s]}")
        if not np.all(np.isfinite(arr)):
            raise PlannerInputError(f"{what}[{s}] contains NaN or infinite values")
        arrays.append(arr)
    return arrays


def _plan_indices(plan_for: Sequence[int | str] | None, swarms: Sequence[SwarmParams]) -> list[int]:
    if plan_for is None:
        return list(range(len(swarms)))
    names = [s.name for s in swarms]
    out = []
    for item in plan_for:
        if isinstance(item, str):
            if item not in names:
                raise PlannerInputError(f"plan_for: no swarm named {item!r} (swarms: {names})")
            out.append(names.index(item))
        elif isinstance(item, (int, np.integer)) and 0 <= int(item) < len(swarms):
            out.append(int(item))
        else:
            raise PlannerInputError(f"plan_for: {item!r} is not a swarm index or name")
    return sorted(set(out))


@dataclass(frozen=True)
class _Scene:
    """Validated step inputs, flattened over swarms (vehicle order: swarm by swarm)."""

    positions: list[NDArray[np.float64]]
    velocities: list[NDArray[np.float64]]
    pos_all: NDArray[np.float64]
    vel_all: NDArray[np.float64]
    swarm_of: NDArray[np.intp]
    offsets: NDArray[np.intp]
    noncoop: NDArray[np.bool_] | None = None
    """`(n,)`: the non-cooperative vehicles (`planner.params.NonCooperative`), toward which
    every vehicle takes the whole avoidance; None: every vehicle cooperates."""
    noncoop_horizon_s: float = 0.0
    """ORCA's horizon toward the non-cooperative vehicles, s (`NonCooperative.horizon_s`)."""


def _scene(
    positions_enu_m: Sequence[ArrayLike],
    velocities_enu_m_s: Sequence[ArrayLike],
    swarms: Sequence[SwarmParams],
) -> _Scene:
    if len(positions_enu_m) != len(swarms) or len(velocities_enu_m_s) != len(swarms):
        raise PlannerInputError(
            f"got {len(swarms)} swarms, {len(positions_enu_m)} position arrays and "
            f"{len(velocities_enu_m_s)} velocity arrays: one of each per swarm"
        )
    if len(swarms) == 0:
        raise PlannerInputError("at least one swarm is needed")
    positions = _as_swarm_arrays(positions_enu_m, None, "positions_enu_m")
    counts = [p.shape[0] for p in positions]
    velocities = _as_swarm_arrays(velocities_enu_m_s, counts, "velocities_enu_m_s")
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.intp)
    return _Scene(
        positions=positions,
        velocities=velocities,
        pos_all=np.concatenate(positions),
        vel_all=np.concatenate(velocities),
        swarm_of=np.repeat(np.arange(len(swarms)), counts),
        offsets=offsets,
    )
