"""`run_bench`: every stage, scene and size of a `BenchConfig`, in increasing size (a size
predicted too slow skipped), then the `zones` and `montecarlo` rows, one progress line per row;
and the growth exponents' fit."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from datetime import datetime, timezone

import numpy as np

from bridge.apps.bench.machine import _load_average, machine_facts
from bridge.apps.bench.rows import BenchConfig, BenchReport, BenchRow, ExponentFit, _finish, _skip_reason
from bridge.apps.bench.scenes import GROWTH_RANGE, make_scene
from bridge.apps.bench.stages import (
    _bench_fast_step,
    _bench_montecarlo,
    _bench_orca,
    _bench_step,
    _bench_tessellation,
    _bench_zones,
)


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
                    continue  # zones and montecarlo: once, below
                row = _finish(row)
                if row.median_ms is not None:
                    # fast_step: the three sides' sum, so the skip sees the slowest one too.
                    call_ms = (
                        row.median_ms + (row.baseline_median_ms or 0.0) + (row.reference_median_ms or 0.0)
                        if stage == "fast_step"
                        else row.median_ms
                    )
                    history.setdefault((stage, kind), []).append((n, call_ms / 1e3))
                rows.append(row)
                say(_progress_line(row))
    if "zones" in config.stages:
        row = _finish(_bench_zones(config))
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
    return f"{row.stage:<12} {row.scene:<6} {row.swarms}x{row.vehicles_per_swarm}: {ours}{base}{ratio}{diff}{note}"


def fit_exponents(rows: Sequence[BenchRow], *, n_range: tuple[int, int] = GROWTH_RANGE) -> list[ExponentFit]:
    """Least-squares slope of log(median) against log(vehicles per swarm), per stage, scene and
    swarm count, over the rows with vehicles per swarm in `n_range` (at least two sizes)."""
    groups: dict[tuple[str, str, int], list[BenchRow]] = {}
    for row in rows:
        if row.median_ms is not None and n_range[0] <= row.vehicles_per_swarm <= n_range[1]:
            groups.setdefault((row.stage, row.scene, row.swarms), []).append(row)
    fits: list[ExponentFit] = []
    for (stage, scene, swarms), members in sorted(groups.items()):
        ns = sorted({r.vehicles_per_swarm for r in members})
        if len(ns) < 2:
            continue
        x = np.log([r.vehicles_per_swarm for r in members])
        y = np.log([r.median_ms for r in members if r.median_ms is not None])  # every member has one (grouping above)
        slope = float(np.polyfit(x, y, 1)[0])
        fits.append(
            {
                "stage": stage,
                "scene": scene,
                "swarms": swarms,
                "n_from": ns[0],
                "n_to": ns[-1],
                "exponent": slope,
                "points": len(members),
            }
        )
    return fits
