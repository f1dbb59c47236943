"""The benchmark's rows (`BenchRow`), settings (`BenchConfig`) and report (`BenchReport`); the
speed target of each row, and the skip rule for a size predicted too slow."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TypedDict

from bridge.apps.bench.machine import MachineFacts
from bridge.apps.bench.scenes import DEFAULT_SIZES, PER_SIZE_STAGES, QUICK_SIZES, SCENE_KINDS, STAGES


@dataclass(frozen=True)
class BenchRow:
    """One line of the table and one object of the JSON list."""

    stage: str
    """`tessellation`, `orca`, `step`, `fast_step`, `zones` or `montecarlo`."""
    scene: str
    """`dense` or `sparse`; `l_field` for `zones`, `paper` for `montecarlo`."""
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
    """`shapely`, `pyrvo`, `shapely+pyrvo`, `plan_step`, or `convex` (the `zones` row: the same
    vehicles' step without the zones), where a baseline ran."""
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
    (fast_step dense 10x1000), `ratio<=2` (zones: with zones / without), `<=10 s, identical`
    (montecarlo, 100 runs, 2 workers)."""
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
        """Small sizes, few repeats, no zones row and no Monte Carlo: the whole run in a few seconds."""
        base = cls(
            sizes=QUICK_SIZES,
            stages=PER_SIZE_STAGES,
            min_repeats=2,
            max_repeats=5,
            budget_s=0.05,
            max_call_s=5.0,
            mc_runs=4,
            mc_baseline_runs=2,
        )
        return replace(base, **changes)  # type: ignore[arg-type]  # any fields; replace() checks their names


class ExponentFit(TypedDict):
    """One fitted growth exponent (`bridge.apps.bench.run.fit_exponents`)."""

    stage: str
    scene: str
    swarms: int
    n_from: int
    n_to: int
    exponent: float
    points: int


@dataclass(frozen=True)
class BenchReport:
    rows: tuple[BenchRow, ...]
    exponents: tuple[ExponentFit, ...]
    """Fitted growth exponents: `stage`, `scene`, `swarms`, `n_from`, `n_to`, `exponent`, `points`."""
    machine: MachineFacts = field(default_factory=MachineFacts)

    def rows_as_dicts(self) -> list[dict[str, object]]:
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
    if stage == "zones":
        return "ratio<=2"  # the step with zones at most twice the same vehicles' convex step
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
    if row.stage == "zones":
        return row.ratio <= 2.0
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


def _skip_reason(
    history: Mapping[tuple[str, str], Sequence[tuple[int, float]]],
    key: tuple[str, str],
    n: int,
    config: BenchConfig,
) -> str | None:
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


class RepeatArgs(TypedDict):
    """`measure_interleaved`'s repeat settings, from a `BenchConfig`."""

    min_repeats: int
    max_repeats: int
    budget_s: float
    long_call_s: float | None


def _repeat_args(config: BenchConfig) -> RepeatArgs:
    return {
        "min_repeats": config.min_repeats,
        "max_repeats": config.max_repeats,
        "budget_s": config.budget_s,
        "long_call_s": config.max_call_s,
    }
