"""Monte Carlo campaigns: random starts with the paper's spacing rule, runs, and their summary.

Reproducibility by construction: run `r` of a campaign with seed `S` draws its starts from
`numpy.random.default_rng(SeedSequence(S, spawn_key=(r,)))`, which is exactly the r-th child of
`SeedSequence(S).spawn(runs)`. So `run_one(r, S, setup)` is a pure function of its arguments:
runs can be computed in any order, on any worker, and give the same rows (a later issue runs
them on Dask). Nothing here keeps state between runs.

Start sampling (the paper's Monte Carlo): each swarm's vehicles are drawn uniformly in its
start region (a convex polygon, clipped to the area), one after the other (random sequential
placement), each draw rejected unless the vehicle is at least its radius inside the area and at
least `r_i + r_j` from every vehicle placed so far, of any swarm (`r_i + r_j + min_gap_m` when a
gap is asked for, e.g. the clearance floor, so that no pair starts inside it). A vehicle that cannot be
placed in `tries_per_vehicle` draws restarts the whole draw; after `max_attempts` restarts the
sampler gives up with an error that names the swarm.

With a free space F (`CampaignSetup.free_space`) the start regions are clipped to F
eroded by the vehicle's radius (every start's disc in F, clear of every zone), each run flies in
F, and the rows and summary carry `zone_violations` (continuous); without one nothing changes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from planner.area import ConvexArea
from planner.errors import PlannerInputError
from planner.metrics import SETTLE_SPEED_M_S, SETTLE_WINDOW_STEPS
from planner.params import AvoidanceParams, SwarmParams
from planner.sim import simulate

if TYPE_CHECKING:
    from planner.density import Density
    from planner.freespace import FreeSpace

DEFAULT_TRIES_PER_VEHICLE = 2000
"""Draws for one vehicle before the whole start configuration is drawn again."""

DEFAULT_MAX_ATTEMPTS = 50
"""Whole-configuration restarts before the sampler reports that the starts cannot fit."""


@dataclass(frozen=True)
class CampaignSetup:
    """Everything a run needs besides its index and the seed (picklable, for remote workers)."""

    swarms: tuple[SwarmParams, ...]
    """The swarms, in mission order."""
    vehicle_counts: tuple[int, ...]
    """Number of vehicles of each swarm."""
    start_regions_enu_m: tuple[NDArray[np.float64], ...]
    """One convex polygon `(k_s, 2)`, ENU m, per swarm: where its vehicles start."""
    area: ConvexArea
    """The coverage area."""
    density: Density
    """The coverage density."""
    params: AvoidanceParams
    """How the planners avoid."""
    max_steps: int
    """Step limit of each simulated run."""
    baseline: bool = True
    """Also fly each run's starts without avoidance, for the cost increase."""
    settle_speed_m_s: float = SETTLE_SPEED_M_S
    """Convergence speed threshold, m/s."""
    settle_window_steps: int = SETTLE_WINDOW_STEPS
    """Convergence window, steps."""
    tries_per_vehicle: int = DEFAULT_TRIES_PER_VEHICLE
    """See `sample_starts`."""
    max_attempts: int = DEFAULT_MAX_ATTEMPTS
    """See `sample_starts`."""
    min_gap_m: float = 0.0
    """See `sample_starts`: the smallest clearance between two starts, m (0: the paper's rule)."""
    free_space: FreeSpace | None = None
    """The free space the runs fly in (inside `area`), or None: the whole area."""
    compiled: bool = True
    """Fly each run on `planner.fast_step.StepPlanner` where it takes the scene (`simulate`'s
    `compiled`); False: `plan_step` every step (the same runs to 1e-9, for comparisons)."""

    def __post_init__(self) -> None:
        if len(self.vehicle_counts) != len(self.swarms) or min(self.vehicle_counts, default=0) < 1:
            raise PlannerInputError(f"vehicle_counts: need one count >= 1 per swarm, got {self.vehicle_counts}")
        if len(self.start_regions_enu_m) != len(self.swarms):
            raise PlannerInputError(
                f"start_regions_enu_m: {len(self.start_regions_enu_m)} regions for {len(self.swarms)} swarms"
            )
        if self.max_steps < 0:
            raise PlannerInputError(f"max_steps must be >= 0, got {self.max_steps}")


@dataclass(frozen=True)
class CampaignResult:
    """A campaign: one row per run (in run order) and the campaign summary."""

    rows: tuple[dict[str, Any], ...]
    """`run_one`'s rows, plain JSON/CSV-ready values."""
    summary: dict[str, Any]
    """`summarise_runs(rows)`."""


def run_generator(seed: int, run_index: int) -> np.random.Generator:
    """The generator of run `run_index`: child `run_index` of `SeedSequence(seed).spawn(...)`."""
    if run_index < 0:
        raise PlannerInputError(f"run_index must be >= 0, got {run_index}")
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run_index,)))


def _placeable_region(
    region_enu_m: ArrayLike,
    area: ConvexArea,
    radius_m: float,
    name: str,
    free_space: FreeSpace | None = None,
) -> shapely.Polygon:
    """The start region clipped to the area shrunk by the radius (and to F eroded by it, with a
    free space); an error if nothing is left."""
    try:
        region = ConvexArea.from_vertices(region_enu_m)
    except PlannerInputError as exc:
        raise PlannerInputError(f"start region of swarm {name!r}: {exc}") from None
    inner = area.to_shapely().buffer(-radius_m, join_style="mitre")
    placeable = region.to_shapely().intersection(inner)
    if free_space is not None:
        placeable = placeable.intersection(free_space.inflated(radius_m))
    if placeable.is_empty or placeable.area <= 0.0:
        where = "the area" if free_space is None else "the free space (clear of every zone)"
        raise PlannerInputError(f"start region of swarm {name!r} has no point at least {radius_m} m inside {where}")
    return placeable


def sample_starts(
    rng: np.random.Generator,
    start_regions_enu_m: Sequence[ArrayLike],
    swarms: Sequence[SwarmParams],
    vehicle_counts: Sequence[int],
    area: ConvexArea,
    *,
    tries_per_vehicle: int = DEFAULT_TRIES_PER_VEHICLE,
    max_attempts: int = DEFAULT_MAX_ATTEMPTS,
    min_gap_m: float = 0.0,
    free_space: FreeSpace | None = None,
) -> list[NDArray[np.float64]]:
    """Random starts, one `(vehicle_counts[s], 2)` array per swarm, with the paper's spacing rule.

    Regions are convex polygons `(k_s, 2)`, ENU m (see the module docstring for the rule).
    `min_gap_m` (>= 0, m): every pair starts at least `r_i + r_j + min_gap_m` apart (0 is the
    paper's rule and draws exactly its numbers). `free_space`: every start's disc also in F
    (None: the area alone, the same draws as before). Raises `PlannerInputError` naming the
    swarm when its vehicles cannot be placed.
    """
    if not (np.isfinite(min_gap_m) and min_gap_m >= 0.0):
        raise PlannerInputError(f"min_gap_m must be finite and >= 0, got {min_gap_m}")
    if not (len(start_regions_enu_m) == len(swarms) == len(vehicle_counts)):
        raise PlannerInputError(
            f"need one start region and one count per swarm: {len(start_regions_enu_m)} regions, "
            f"{len(vehicle_counts)} counts, {len(swarms)} swarms"
        )
    if tries_per_vehicle < 1 or max_attempts < 1:
        raise PlannerInputError("tries_per_vehicle and max_attempts must be at least 1")
    regions = [
        _placeable_region(r, area, sw.radius_m, sw.name, free_space) for r, sw in zip(start_regions_enu_m, swarms)
    ]
    radii = np.concatenate([np.full(int(c), sw.radius_m) for c, sw in zip(vehicle_counts, swarms)])
    owner = np.repeat(np.arange(len(swarms)), [int(c) for c in vehicle_counts])
    for _attempt in range(max_attempts):
        placed = np.empty((radii.shape[0], 2))
        failed_swarm = _place_all(
            rng,
            regions,
            radii,
            owner,
            area,
            placed,
            tries_per_vehicle,
            float(min_gap_m),
            free_space,
        )
        if failed_swarm is None:
            bounds = np.concatenate([[0], np.cumsum(vehicle_counts)])
            return [placed[bounds[s] : bounds[s + 1]].copy() for s in range(len(swarms))]
    assert failed_swarm is not None  # the loop returns as soon as no swarm fails
    sw = swarms[failed_swarm]
    raise PlannerInputError(
        f"cannot fit the starts of swarm {sw.name!r}: {vehicle_counts[failed_swarm]} vehicles of "
        f"radius {sw.radius_m} m at least r_i + r_j apart and r inside the area did not fit in its "
        f"start region after {max_attempts} attempts of {tries_per_vehicle} draws per vehicle"
    )


def _place_all(
    rng: np.random.Generator,
    regions: Sequence[shapely.Polygon],
    radii: NDArray[np.float64],
    owner: NDArray[np.intp],
    area: ConvexArea,
    placed: NDArray[np.float64],
    tries_per_vehicle: int,
    min_gap_m: float = 0.0,
    free_space: FreeSpace | None = None,
) -> int | None:
    """Fill `placed` vehicle by vehicle; the failing vehicle's swarm, or None on success."""
    for k in range(radii.shape[0]):
        region = regions[owner[k]]
        min_e, min_n, max_e, max_n = region.bounds
        # Draw in batches (same stream of numbers for a given seed) and take the first fit.
        remaining = tries_per_vehicle
        found = False
        while remaining > 0 and not found:
            batch = min(remaining, 64)
            remaining -= batch
            cand = np.column_stack([rng.uniform(min_e, max_e, batch), rng.uniform(min_n, max_n, batch)])
            ok = shapely.contains_xy(region, cand[:, 0], cand[:, 1])
            ok &= area.boundary_distance_m(cand) >= radii[k]
            if free_space is not None and ok.any():
                ok &= free_space.boundary_distance_m(cand) >= radii[k]
            if k:
                gaps = np.linalg.norm(cand[:, None, :] - placed[None, :k, :], axis=2)
                ok &= np.all(gaps >= radii[k] + radii[None, :k] + min_gap_m, axis=1)
            hits = np.flatnonzero(ok)
            if hits.size:
                placed[k] = cand[hits[0]]
                found = True
        if not found:
            return int(owner[k])
    return None


def starts_for_run(run_index: int, seed: int, setup: CampaignSetup) -> list[NDArray[np.float64]]:
    """The starts run `run_index` of a campaign with `seed` flies (reproducible, order-free)."""
    return sample_starts(
        run_generator(seed, run_index),
        setup.start_regions_enu_m,
        setup.swarms,
        setup.vehicle_counts,
        setup.area,
        tries_per_vehicle=setup.tries_per_vehicle,
        max_attempts=setup.max_attempts,
        min_gap_m=setup.min_gap_m,
        **({} if setup.free_space is None else {"free_space": setup.free_space}),
    )


def run_one(run_index: int, seed: int, setup: CampaignSetup) -> dict[str, Any]:
    """Run `run_index` of the campaign `seed`: draw its starts, fly them, return one flat row.

    Keys: `run`, `seed`, the `SimResult.summary()` scalars (`steps`, `settle_step`,
    `converged`, `min_clearance_m`, `min_clearance_sampled_m`, `collisions`,
    `boundary_violations`, `infeasible_steps`, `safety_limited_steps`, `safety_stopped_steps`,
    `total_final_cost`), each swarm's `final_cost_<name>` and `max_centroid_distance_m_<name>`,
    and with the baseline `baseline_total_final_cost` and `cost_increase` (relative:
    `(cost - baseline) / baseline`, the same starts flown without avoidance).
    """
    starts = starts_for_run(run_index, seed, setup)
    result = simulate(
        starts,
        setup.swarms,
        setup.area,
        density=setup.density,
        params=setup.params,
        max_steps=setup.max_steps,
        settle_speed_m_s=setup.settle_speed_m_s,
        settle_window_steps=setup.settle_window_steps,
        compiled=setup.compiled,
        free_space=setup.free_space,
    )
    summary = result.summary()
    row: dict[str, Any] = {"run": int(run_index), "seed": int(seed)}
    for key in (
        "steps",
        "settle_step",
        "converged",
        "min_clearance_m",
        "min_clearance_sampled_m",
        "collisions",
        "boundary_violations",
        "infeasible_steps",
        "safety_limited_steps",
        "safety_stopped_steps",
        "total_final_cost",
    ):
        row[key] = summary[key]
    if setup.free_space is not None:
        row["zone_violations"] = summary["zone_violations"]
    for name, swarm_summary in summary["swarms"].items():
        row[f"final_cost_{name}"] = swarm_summary["final_cost"]
        row[f"max_centroid_distance_m_{name}"] = swarm_summary["max_centroid_distance_m"]
    if setup.baseline:
        baseline = simulate(
            starts,
            setup.swarms,
            setup.area,
            density=setup.density,
            params=replace(setup.params, enabled=False),
            max_steps=setup.max_steps,
            settle_speed_m_s=setup.settle_speed_m_s,
            settle_window_steps=setup.settle_window_steps,
            compiled=setup.compiled,
            free_space=setup.free_space,
        )
        base_cost = float(baseline.cost_history[-1].sum())
        row["baseline_total_final_cost"] = base_cost
        row["baseline_steps"] = baseline.steps
        row["cost_increase"] = (row["total_final_cost"] - base_cost) / base_cost if base_cost > 0 else 0.0
    return row


def summarise_runs(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The campaign summary from `run_one` rows (any order).

    `min_clearance_m` is the minimum over runs (continuous); `mean_steps` averages the steps
    flown; `mean_cost_increase` averages the relative cost increase over no avoidance (None
    without a baseline); `mean_settle_step` averages over converged runs.
    """
    rows = sorted(rows, key=lambda r: r["run"])
    n = len(rows)

    def finite_min(key: str) -> float | None:
        values = [r[key] for r in rows if r[key] is not None]
        return float(min(values)) if values else None

    settled = [r["settle_step"] for r in rows if r["converged"] and r["settle_step"] is not None]
    increases = [r["cost_increase"] for r in rows if "cost_increase" in r]
    zones = (
        {}
        if not any("zone_violations" in r for r in rows)
        else {
            "runs_with_zone_violation": sum(1 for r in rows if r.get("zone_violations", 0) > 0),
            "zone_violations": int(sum(r.get("zone_violations", 0) for r in rows)),
        }
    )
    return {
        "runs": n,
        "runs_with_collision": sum(1 for r in rows if r["collisions"] > 0),
        "collisions": int(sum(r["collisions"] for r in rows)),
        "min_clearance_m": finite_min("min_clearance_m"),
        "min_clearance_sampled_m": finite_min("min_clearance_sampled_m"),
        "runs_with_boundary_violation": sum(1 for r in rows if r["boundary_violations"] > 0),
        "boundary_violations": int(sum(r["boundary_violations"] for r in rows)),
        **zones,
        "converged_runs": sum(1 for r in rows if r["converged"]),
        "mean_steps": float(np.mean([r["steps"] for r in rows])) if n else None,
        "mean_settle_step": float(np.mean(settled)) if settled else None,
        "infeasible_steps": int(sum(r["infeasible_steps"] for r in rows)),
        "runs_with_infeasible_step": sum(1 for r in rows if r["infeasible_steps"] > 0),
        "safety_limited_steps": int(sum(r.get("safety_limited_steps", 0) for r in rows)),
        "safety_stopped_steps": int(sum(r["safety_stopped_steps"] for r in rows)),
        "mean_cost_increase": float(np.mean(increases)) if increases else None,
        "max_cost_increase": float(np.max(increases)) if increases else None,
    }


def run_campaign(
    setup: CampaignSetup,
    *,
    runs: int,
    seed: int,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> CampaignResult:
    """Runs `0 .. runs - 1` in order, calling `progress(done, runs, row)` after each one."""
    if runs < 1:
        raise PlannerInputError(f"runs must be at least 1, got {runs}")
    rows = []
    for r in range(runs):
        row = run_one(r, seed, setup)
        rows.append(row)
        if progress is not None:
            progress(r + 1, runs, row)
    summary = summarise_runs(rows)
    summary["seed"] = int(seed)
    return CampaignResult(rows=tuple(rows), summary=summary)
