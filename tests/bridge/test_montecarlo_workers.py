"""The paper's Monte Carlo on the compiled step: 2 worker processes write the serial runs.csv."""

from __future__ import annotations

from dataclasses import replace

from bridge.apps.bench import paper_campaign_setup
from bridge.apps.campaign import run_rows
from bridge.apps.outputs import write_runs_csv


def test_two_workers_write_the_serial_runs_csv_byte_for_byte(tmp_path) -> None:
    setup = replace(paper_campaign_setup(compiled=True), max_steps=120)
    serial = run_rows(setup, runs=6, seed=1, workers=1)
    parallel = run_rows(setup, runs=6, seed=1, workers=2)
    a = write_runs_csv(tmp_path / "serial.csv", serial)
    b = write_runs_csv(tmp_path / "parallel.csv", parallel)
    assert a.read_bytes() == b.read_bytes()
    assert [row["run"] for row in parallel] == list(range(6))


def test_the_compiled_campaign_flies_the_plan_step_no_avoidance_baseline() -> None:
    # The no-avoidance flight of each run is smooth in the positions: compiled and plan_step
    # fly the same one. (With avoidance each step agrees to 1e-9, tests/planner/test_fast_step.py,
    # but whole runs need not: the LP's fallback and the deadlock thresholds are discontinuous.)
    setup = replace(paper_campaign_setup(compiled=True), max_steps=120)
    fast = run_rows(setup, runs=3, seed=1)
    slow = run_rows(replace(setup, compiled=False), runs=3, seed=1)
    for a, b in zip(fast, slow):
        assert a.keys() == b.keys()
        assert a["baseline_steps"] == b["baseline_steps"]
        assert abs(a["baseline_total_final_cost"] - b["baseline_total_final_cost"]) <= 1e-9
