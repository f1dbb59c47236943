"""Timing of the benchmark's callables: `measure_interleaved` times several side by side (the
warm-up excluded, repeats until a count and a time budget are reached), `Timing` its medians."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np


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
        [run],
        min_repeats=min_repeats,
        max_repeats=max_repeats,
        budget_s=budget_s,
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
