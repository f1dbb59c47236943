"""The table of the planners compared: the paper's literal Algorithm 1 against the final ("safe") planner.

Two campaigns, each flown by both planners on the same starts (same seed, same run indices):
the paper's Monte Carlo (2 swarms x 4 vehicles, S1 lower left, S2 upper right, radius 0.2 m)
and 3 swarms x 10 vehicles (radius 0.2 m) started in three corners of the pentagon.

    python benchmarks/campaign_table.py --runs 100 --jobs 2
    python benchmarks/campaign_table.py --examples     # Example 1 and 2 figures only

Columns: runs with a collision (continuous, 1e-9 m), the minimum continuous clearance over all
runs and the same at the step instants only (as the paper measures), infeasible LP vehicle-steps
(and the runs that had any), vehicle-steps the safety pass slowed down / stopped, the mean relative increase of the
final coverage cost over the same starts flown without avoidance, converged runs and the mean
number of steps to settle (speed below 1 mm/s for 10 steps). Runs are independent, so
`--jobs N` spreads them over N processes without changing any figure.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.algorithm import AvoidanceParams, SwarmParams  # noqa: E402
from planner.area import ConvexArea  # noqa: E402
from planner.density import UniformDensity  # noqa: E402
from planner.montecarlo import CampaignSetup, run_one, summarise_runs  # noqa: E402

PENTAGON = ConvexArea.from_vertices([(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)])
DT_S = 0.1
PAPER_REGIONS = (
    np.array([[1.5, 0.5], [3.5, 0.5], [3.5, 2.5], [1.5, 2.5]]),
    np.array([[4.0, 5.0], [6.0, 5.0], [6.0, 7.0], [4.0, 7.0]]),
)
CORNER_REGIONS = (
    np.array([[4.5, 0.0], [6.5, 0.0], [6.5, 2.0], [4.5, 2.0]]),  # corner (6, 0)
    np.array([[4.0, 6.0], [6.0, 6.0], [6.0, 8.0], [4.0, 8.0]]),  # corner (5, 8)
    np.array([[0.0, 3.0], [2.0, 3.0], [2.0, 5.0], [0.0, 5.0]]),  # corner (0, 4)
)


def scenarios(max_steps: int) -> dict[str, CampaignSetup]:
    """The two campaigns, flown by the default planner; the table swaps `mode`."""
    params = AvoidanceParams(dt_s=DT_S, tau_s=DT_S)
    two = tuple(SwarmParams(f"S{k + 1}", 0.2, 1.0, 1.0) for k in range(2))
    three = tuple(SwarmParams(f"S{k + 1}", 0.2, 1.0, 1.0) for k in range(3))
    return {
        "paper MC 2x4": CampaignSetup(
            swarms=two,
            vehicle_counts=(4, 4),
            start_regions_enu_m=PAPER_REGIONS,
            area=PENTAGON,
            density=UniformDensity(),
            params=params,
            max_steps=max_steps,
        ),
        "3x10 corners": CampaignSetup(
            swarms=three,
            vehicle_counts=(10, 10, 10),
            start_regions_enu_m=CORNER_REGIONS,
            area=PENTAGON,
            density=UniformDensity(),
            params=params,
            max_steps=max_steps,
        ),
    }


def _run(args: tuple[int, int, CampaignSetup]) -> dict:
    run_index, seed, setup = args
    return run_one(run_index, seed, setup)


def campaign_rows(setup: CampaignSetup, *, runs: int, seed: int, jobs: int, label: str) -> list[dict]:
    """One row per run, computed on `jobs` processes (the rows do not depend on it)."""
    tasks = [(r, seed, setup) for r in range(runs)]
    start = time.monotonic()
    rows = []
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for k, row in enumerate(pool.map(_run, tasks), start=1):
                rows.append(row)
                print(f"\r{label}: {k}/{runs}", end="", file=sys.stderr, flush=True)
    else:
        for k, task in enumerate(tasks, start=1):
            rows.append(_run(task))
            print(f"\r{label}: {k}/{runs}", end="", file=sys.stderr, flush=True)
    print(f"\r{label}: {runs} runs in {time.monotonic() - start:.0f} s", file=sys.stderr)
    return rows


def with_cost_increase(rows: list[dict], baseline_rows: list[dict]) -> list[dict]:
    """Rows with `cost_increase` relative to the same run flown without avoidance."""
    out = []
    for row, base in zip(rows, baseline_rows):
        assert row["run"] == base["run"]
        b = base["total_final_cost"]
        out.append({**row, "cost_increase": (row["total_final_cost"] - b) / b})
    return out


def variant(params: AvoidanceParams, spec: str) -> AvoidanceParams:
    """`paper`, `safe`, or ablations of safe: `safe-margin0` (pass only), `safe-nopass` (margin
    only), `safe-nodeadband` (Lloyd's law without its dead band), `safe-noresolution` (neither the
    deadlock rule nor the dead band)."""
    if spec == "paper":
        return replace(params, mode="paper")
    if spec == "safe":
        return replace(params, mode="safe")
    if spec == "safe-margin0":
        return replace(params, mode="safe", safe_margin_m=0.0)
    if spec == "safe-nopass":
        return replace(params, mode="safe", safety_pass=False)
    if spec == "safe-nodeadband":
        return replace(params, mode="safe", lloyd_deadband=0.0)
    if spec == "safe-noresolution":
        return replace(params, mode="safe", deadlock_resolution=False)
    raise SystemExit(f"unknown planner variant {spec!r}")


def examples() -> list[str]:
    """Example 1 (no avoidance, a speed cap that never binds) and Example 2 (both planners)."""
    from planner.sim import simulate

    s1 = np.array([(2, 1), (2, 1.5), (2.5, 1), (2.5, 1.5)], dtype=float)
    s2 = np.array([(5, 6), (5, 6.5), (5.5, 6), (5.5, 6.5)], dtype=float)
    out = []
    fast = tuple(SwarmParams(f"S{k + 1}", 0.2, 1000.0, 1.0) for k in range(2))
    r = simulate(
        [s1, s2],
        fast,
        PENTAGON,
        density=UniformDensity(),
        params=AvoidanceParams(enabled=False, dt_s=DT_S, tau_s=DT_S),
        max_steps=5000,
        settle_speed_m_s=1e-5,
    )
    gap = np.linalg.norm(r.swarm_positions(0)[:, None] - r.swarm_positions(1)[None], axis=2).min(axis=1)
    out.append(
        f"Example 1 (no avoidance, cap 1000 m/s, settle 1e-5 m/s): {r.steps} steps, "
        f"converged {r.converged}, closest S2 vehicle to each S1 vehicle at the end "
        f"{np.array2string(gap, precision=7)} m (max {gap.max():.2e} m)"
    )
    swarms = tuple(SwarmParams(f"S{k + 1}", 0.2, 1.0, 1.0) for k in range(2))
    for mode in ("paper", "safe"):
        sm = simulate(
            [s1, s2],
            swarms,
            PENTAGON,
            density=UniformDensity(),
            params=AvoidanceParams(mode=mode, dt_s=DT_S, tau_s=DT_S),
            max_steps=3000,
        ).summary()
        out.append(
            f"Example 2 ({mode}): steps {sm['steps']} (settled after {sm['settle_step']}), "
            f"converged {sm['converged']}, min clearance {sm['min_clearance_m']:.3e} m continuous / "
            f"{sm['min_clearance_sampled_m']:.3e} m sampled, collisions {sm['collisions']}, "
            f"boundary violations {sm['boundary_violations']}, infeasible {sm['infeasible_steps']}, "
            f"max centroid distance "
            + ", ".join(f"{n} {v['max_centroid_distance_m']:.1e} m" for n, v in sm["swarms"].items())
        )
    return out


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--max-steps", type=int, default=1500)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--scenario", choices=["all", "paper", "3x10"], default="all")
    parser.add_argument(
        "--modes",
        default="paper,safe",
        help="comma-separated: paper, safe, safe-margin0, safe-nopass, safe-nodeadband, safe-noresolution",
    )
    parser.add_argument("--no-baseline", action="store_true", help="skip the no-avoidance runs")
    parser.add_argument("--rows-out", help="also write every run's row to this JSON file")
    parser.add_argument("--examples", action="store_true", help="print the Example 1 and 2 figures and stop")
    args = parser.parse_args(argv)
    if args.examples:
        print("\n".join(examples()))
        return 0

    chosen = scenarios(args.max_steps)
    if args.scenario == "paper":
        chosen = {k: v for k, v in chosen.items() if k.startswith("paper")}
    elif args.scenario == "3x10":
        chosen = {k: v for k, v in chosen.items() if k.startswith("3x10")}
    header = (
        "| scenario | planner | runs | runs with collision | min continuous clearance (m) "
        "| min sampled clearance (m) | infeasible vehicle-steps (runs) | safety pass: slowed / stopped vehicle-steps "
        "| mean cost increase | converged | mean steps to settle |"
    )
    lines = [header, "|" + "---|" * 11]
    all_rows: dict[str, list[dict]] = {}
    for name, setup in chosen.items():
        # The baseline (no avoidance) is the same for both planners: fly it once.
        base_setup = replace(setup, params=replace(setup.params, enabled=False), baseline=False)
        baseline = (
            None
            if args.no_baseline
            else campaign_rows(base_setup, runs=args.runs, seed=args.seed, jobs=args.jobs, label=f"{name} no avoidance")
        )
        for mode in args.modes.split(","):
            run_setup = replace(setup, params=variant(setup.params, mode), baseline=False)
            label = {"paper": "paper-literal", "safe": "final (safe)"}.get(mode, mode)
            rows = campaign_rows(run_setup, runs=args.runs, seed=args.seed, jobs=args.jobs, label=f"{name} {label}")
            if baseline is not None:
                rows = with_cost_increase(rows, baseline)
            all_rows[f"{name} {mode}"] = rows
            s = summarise_runs(rows)
            lines.append(
                f"| {name} | {label} | {s['runs']} | {s['runs_with_collision']} "
                f"| {_fmt(s['min_clearance_m'], '.4f')} | {_fmt(s['min_clearance_sampled_m'], '.4f')} "
                f"| {s['infeasible_steps']} ({s['runs_with_infeasible_step']}) | {s['safety_limited_steps']} / {s['safety_stopped_steps']} "
                f"| {_fmt(None if s['mean_cost_increase'] is None else 100 * s['mean_cost_increase'], '.2f')} % "
                f"| {s['converged_runs']}/{s['runs']} | {_fmt(s['mean_settle_step'], '.0f')} |"
            )
            print(lines[-1], file=sys.stderr)
        if baseline is None:
            continue
        all_rows[f"{name} none"] = baseline
        b = summarise_runs(baseline)
        lines.append(
            f"| {name} | no avoidance | {b['runs']} | {b['runs_with_collision']} "
            f"| {_fmt(b['min_clearance_m'], '.4f')} | {_fmt(b['min_clearance_sampled_m'], '.4f')} "
            "| - | - | 0 % "
            f"| {b['converged_runs']}/{b['runs']} | {_fmt(b['mean_settle_step'], '.0f')} |"
        )
    print("\n".join(lines))
    if args.rows_out:
        Path(args.rows_out).write_text(json.dumps(all_rows, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
