"""One row of each stage: `tessellation`, `orca`, `step` and `fast_step` on a scene (ours and
the baseline checked on the same problem, then timed interleaved), the `zones` row (the step
with zones against the same vehicles' step without them) and the `montecarlo` rows (the paper's
campaign on 1 and 2 worker processes against `plan_step`)."""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely

from bridge.apps.bench.baselines import PyrvoScene, ShapelyPyrvoStep, shapely_centroids
from bridge.apps.bench.ours import (
    _convex_area,
    _fast_step_planner,
    _step_callable,
    _uniform_density,
    our_centroids,
    standard_orca,
)
from bridge.apps.bench.rows import BenchConfig, BenchRow, _repeat_args
from bridge.apps.bench.scenes import MONTECARLO_MISSION, ZONES_PER_SWARM, ZONES_SWARMS, Scene, make_zones_scene
from bridge.apps.bench.timing import _timed, measure_interleaved

if TYPE_CHECKING:
    from planner.montecarlo import CampaignSetup

#: One run's row of a campaign (`bridge.apps.campaign.run_rows`): column -> value.
CampaignRow = dict[str, Any]


def _bench_tessellation(scene: Scene, config: BenchConfig, n: int) -> BenchRow:
    points = scene.positions_enu_m[: scene.vehicles_per_swarm]  # swarm 0's generators
    polygon = shapely.Polygon(scene.area_vertices_enu_m)
    baseline = _timed(lambda: shapely_centroids(points, polygon))
    row = BenchRow(
        stage="tessellation",
        scene=scene.kind,
        swarms=scene.swarms,
        vehicles_per_swarm=scene.vehicles_per_swarm,
        vehicles=n,
        median_ms=None,
        repeats=0,
        per_vehicle_us=None,
        baseline="shapely",
        mean_neighbors=scene.mean_neighbors,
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
        row,
        baseline_median_ms=base_t.median_s * 1e3,
        baseline_repeats=base_t.repeats,
        baseline_per_vehicle_us=base_t.median_s * 1e6 / n,
    )
    if ours_t is None:
        return row
    return replace(
        row,
        median_ms=ours_t.median_s * 1e3,
        repeats=ours_t.repeats,
        per_vehicle_us=ours_t.median_s * 1e6 / n,
        ratio=ours_t.median_s / base_t.median_s,
        max_abs_diff=diff,
    )


def _bench_orca(scene: Scene, config: BenchConfig, n: int, skip: str | None) -> BenchRow:
    rvo = PyrvoScene(scene)
    row = BenchRow(
        stage="orca",
        scene=scene.kind,
        swarms=scene.swarms,
        vehicles_per_swarm=scene.vehicles_per_swarm,
        vehicles=n,
        median_ms=None,
        repeats=0,
        per_vehicle_us=None,
        baseline="pyrvo",
        mean_neighbors=scene.mean_neighbors,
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
                row,
                max_abs_diff=float(diff.max()),
                max_abs_diff_feasible=float(diff[feasible].max()) if feasible.any() else None,
                infeasible_vehicles=int((~feasible).sum()),
            )
            ours_t, rvo_t = measure_interleaved([_timed(lambda: standard_orca(*args)), rvo.run], **_repeat_args(config))
    if ours_t is None:
        (rvo_t,) = measure_interleaved([rvo.run], **_repeat_args(config))
    set_pref_s, do_step_s = rvo_t.part_medians_s
    row = replace(
        row,
        baseline_median_ms=rvo_t.median_s * 1e3,
        baseline_repeats=rvo_t.repeats,
        baseline_do_step_ms=do_step_s * 1e3,
        baseline_set_pref_ms=set_pref_s * 1e3,
        baseline_per_vehicle_us=rvo_t.median_s * 1e6 / n,
    )
    if ours_t is None:
        return row
    return replace(
        row,
        median_ms=ours_t.median_s * 1e3,
        repeats=ours_t.repeats,
        per_vehicle_us=ours_t.median_s * 1e6 / n,
        ratio=ours_t.median_s / rvo_t.median_s,
        ratio_do_step=ours_t.median_s / do_step_s,
    )


def _bench_step(scene: Scene, config: BenchConfig, n: int, skip: str | None) -> BenchRow:
    row = BenchRow(
        stage="step",
        scene=scene.kind,
        swarms=scene.swarms,
        vehicles_per_swarm=scene.vehicles_per_swarm,
        vehicles=n,
        median_ms=None,
        repeats=0,
        per_vehicle_us=None,
        mean_neighbors=scene.mean_neighbors,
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
        stage="fast_step",
        scene=scene.kind,
        swarms=scene.swarms,
        vehicles_per_swarm=scene.vehicles_per_swarm,
        vehicles=n,
        median_ms=None,
        repeats=0,
        per_vehicle_us=None,
        baseline="shapely+pyrvo",
        reference="plan_step",
        mean_neighbors=scene.mean_neighbors,
    )
    if skip:
        return replace(row, note=skip)
    try:
        planner = _fast_step_planner(scene)
        reference = _step_callable(scene, compiled=False)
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
    # plan_step plans every swarm here (no plan_for), so no swarm's velocities are None.
    ref_v = np.concatenate([v for v in reference().velocities_enu_m_s if v is not None])
    ref_diff = float(np.max(np.abs(ours.velocities_enu_m_s - ref_v)))
    try:
        ours_t, ref_t, base_t = measure_interleaved(
            [_timed(lambda: planner.step(pos, vel)), _timed(reference), baseline.run],
            **_repeat_args(config),
        )
    except MemoryError:
        return replace(row, note=f"failed: MemoryError at {n} vehicles")
    return replace(
        row,
        median_ms=ours_t.median_s * 1e3,
        repeats=ours_t.repeats,
        per_vehicle_us=ours_t.median_s * 1e6 / n,
        baseline_median_ms=base_t.median_s * 1e3,
        baseline_repeats=base_t.repeats,
        baseline_per_vehicle_us=base_t.median_s * 1e6 / n,
        ratio=ours_t.median_s / base_t.median_s,
        reference_median_ms=ref_t.median_s * 1e3,
        ratio_reference=ours_t.median_s / ref_t.median_s,
        max_abs_diff=centroid_diff,
        max_abs_diff_reference=ref_diff,
    )


def _bench_zones(config: BenchConfig) -> BenchRow:
    """The `zones` row: `plan_step` with the free space of `make_zones_scene` (the L field with
    its zones, 10 x 100) against `plan_step` of the same vehicles on the same area without zones
    (the compiled step, `planner.step_dispatch`), interleaved; `ratio` zones / convex (issue 25:
    at most 2). `max_abs_diff`: the step's free-cell centroids (the compiled cut) against the
    shapely path's, the definition (m)."""
    from planner.algorithm import plan_step
    from planner.freecells import _tessellate_free_shapely
    from planner.voronoi import _validated_swarms

    n = ZONES_SWARMS * ZONES_PER_SWARM
    row = BenchRow(
        stage="zones",
        scene="l_field",
        swarms=ZONES_SWARMS,
        vehicles_per_swarm=ZONES_PER_SWARM,
        vehicles=n,
        median_ms=None,
        repeats=0,
        per_vehicle_us=None,
        baseline="convex",
    )
    scene = make_zones_scene(seed=config.seed)
    pos, vel, swarms, area = scene.positions_enu_m, scene.velocities_enu_m_s, scene.swarms, scene.area

    def zoned() -> object:
        return plan_step(
            pos, vel, swarms, area, density=scene.density, params=scene.params, free_space=scene.free_space
        )

    def convex() -> object:
        return plan_step(pos, vel, swarms, area, density=scene.density, params=scene.params)

    step = plan_step(pos, vel, swarms, area, density=scene.density, params=scene.params, free_space=scene.free_space)
    oracle = _tessellate_free_shapely(_validated_swarms(pos), area, scene.free_space, scene.density)
    diff = max(float(np.max(np.abs(np.asarray(c) - t.centroids_enu_m))) for c, t in zip(step.centroids_enu_m, oracle))
    ours_t, convex_t = measure_interleaved([_timed(zoned), _timed(convex)], **_repeat_args(config))
    return replace(
        row,
        median_ms=ours_t.median_s * 1e3,
        repeats=ours_t.repeats,
        per_vehicle_us=ours_t.median_s * 1e6 / n,
        baseline_median_ms=convex_t.median_s * 1e3,
        baseline_repeats=convex_t.repeats,
        baseline_per_vehicle_us=convex_t.median_s * 1e6 / n,
        ratio=ours_t.median_s / convex_t.median_s,
        max_abs_diff=diff,
        note=(
            f"{ZONES_SWARMS}x{ZONES_PER_SWARM} on the L field of configs/plan_l_field_zones.yaml scaled by "
            "sqrt(1000/11) (the L, a shed and a tree), 3 views; baseline: the same step without the zones "
            "(compiled); max |diff|: free-cell centroids against the shapely path's (m)"
        ),
    )


def paper_campaign_setup(*, compiled: bool = True) -> CampaignSetup:
    """The `montecarlo` row's campaign: `MONTECARLO_MISSION` as `swarmcover montecarlo` sets it
    up (its own max_steps, the no-avoidance baseline flight per run)."""
    from bridge.apps.commands.offline import _campaign_setup
    from bridge.apps.resources import shipped_config
    from bridge.mission.resolve import load_and_resolve

    plan = load_and_resolve(shipped_config(MONTECARLO_MISSION))
    setup = _campaign_setup(plan, max_steps=plan.max_steps, baseline=True)
    return replace(setup, compiled=compiled)


def _runs_differing(rows_a: Sequence[CampaignRow], rows_b: Sequence[CampaignRow]) -> int:
    """How many runs differ in some column by more than 1e-9 (relative to max(1, |value|))."""
    return sum(
        1
        for a, b in zip(rows_a, rows_b)
        if any(
            not (isinstance(v, float) and isinstance(b.get(k), float) and abs(v - b[k]) <= 1e-9 * max(1.0, abs(v)))
            and v != b.get(k)
            for k, v in a.items()
        )
    )


def _numeric_diff(rows_a: Sequence[CampaignRow], rows_b: Sequence[CampaignRow]) -> float:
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
    from planner.step_dispatch import uncompiled

    setup = paper_campaign_setup(compiled=True)
    runs, seed = config.mc_runs, config.mc_seed
    # Warm the compiled kernels (and their disk cache, which worker processes load).
    run_rows(replace(setup, max_steps=5), runs=1, seed=seed)
    gc.collect()
    start = time.perf_counter()
    with uncompiled():  # the baseline: plan_step's own fast path every step, not the compiled step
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
        out.append(
            BenchRow(
                stage="montecarlo",
                scene="paper",
                swarms=2,
                vehicles_per_swarm=4,
                vehicles=8,
                median_ms=wall_s * 1e3,
                repeats=1,
                per_vehicle_us=None,
                baseline="plan_step",
                baseline_median_ms=base_s * 1e3,
                baseline_repeats=1,
                ratio=(wall_s / runs) / (base_s / config.mc_baseline_runs),
                max_abs_diff=_numeric_diff(rows, base_rows),
                workers=workers,
                runs=runs,
                runs_per_minute=60.0 * runs / wall_s,
                baseline_runs=config.mc_baseline_runs,
                baseline_runs_per_minute=60.0 * config.mc_baseline_runs / base_s,
                rows_identical=identical,
                note=(
                    f"{runs} runs seed {seed}, {workers} worker(s); baseline: runs 0-"
                    f"{config.mc_baseline_runs - 1} through plan_step, serial; ratio per run; "
                    f"{_runs_differing(rows, base_rows)} of those runs differ from plan_step's "
                    "beyond 1e-9 (each step agrees to 1e-9; LP-fallback and deadlock thresholds "
                    "make whole runs diverge from rounding)"
                ),
            )
        )
    return out
