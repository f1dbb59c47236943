"""Settling of dense scenes with and without the deadlock resolution.

For each run of a scene: random starts by the Monte Carlo rule (`planner.montecarlo.sample_starts`,
run `r` of seed `S` draws from child `r` of `SeedSequence(S)`), every pair at least the clearance
floor apart (`min_gap_m`, so no run starts inside the floor), then

- the no-avoidance baseline (Lloyd's law as the paper writes it: `AvoidanceParams(enabled=False,
  lloyd_deadband=0)`) until it settles (`--baseline-max-steps`), which gives the run's budget:
  twice the baseline's steps;
- each mode (`MODES`: `off` neither the deadlock resolution nor Lloyd's dead band, `resolve` the
  resolution only, `on` the default planner) flown from the same starts for at most that budget.

Per run and mode it records whether the swarms settled within the budget (the simulator's
criterion: every speed below 1 mm/s for 10 steps, `planner.metrics.settle_step`), the settle
step, the continuous minimum clearance against the floor, and the final coverage cost against
the baseline's (relative increase). Rows go to `--out` as JSON lines (one per run and mode,
appended, so an interrupted campaign keeps what it measured); the summary table is printed.

Scenes:
- `dense4x12`: the dense scene, 4 swarms x 12 vehicles, radius 0.45 m, 1 m/s, gain 1, in a
  regular hexagon of 260 m^2 centred on the origin; every swarm starts anywhere in it;
- `paper3x10`: `configs/paper_3x10.yaml` (the pentagon, 3 x 10 vehicles of 0.2 m, each swarm in
  its own corner region), read with PyYAML.

Run (single process; about 15 s per dense run on one core):
    nice -n 10 python benchmarks/settling.py --scene dense4x12 --runs 100 --out out/settle_dense.jsonl
    nice -n 10 python benchmarks/settling.py --scene paper3x10 --runs 100 --out out/settle_3x10.jsonl
    python benchmarks/settling.py --summarise out/settle_dense.jsonl
    nice -n 10 python benchmarks/settling.py --scene paper_montecarlo --runs 100 --seed 1
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from planner.algorithm import AvoidanceParams, SwarmParams, clearance_floor_m
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.metrics import min_clearance_m
from planner.montecarlo import run_generator, sample_starts
from planner.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
DT_S = 0.1


@dataclass(frozen=True)
class Scene:
    """One benchmark scene: swarms, counts, start regions, area, avoidance parameters."""

    name: str
    swarms: tuple[SwarmParams, ...]
    counts: tuple[int, ...]
    regions_enu_m: tuple[np.ndarray, ...]
    area: ConvexArea
    params: AvoidanceParams


def dense_scene() -> Scene:
    side_m = np.sqrt(2.0 * 260.0 / (3.0 * np.sqrt(3.0)))  # regular hexagon of 260 m^2
    angles = np.linspace(0.0, 2.0 * np.pi, 7)[:-1]
    area = ConvexArea.from_vertices(np.column_stack([side_m * np.cos(angles), side_m * np.sin(angles)]))
    swarms = tuple(SwarmParams(f"S{k + 1}", 0.45, 1.0, 1.0) for k in range(4))
    region = np.asarray(area.vertices_enu_m, dtype=float)
    return Scene("dense4x12", swarms, (12,) * 4, (region,) * 4, area, AvoidanceParams(dt_s=DT_S, tau_s=DT_S))


def paper_3x10_scene() -> Scene:
    cfg = yaml.safe_load((ROOT / "configs/paper_3x10.yaml").read_text())
    control = cfg["control"]
    area = ConvexArea.from_vertices(cfg["area"]["enu_m"])
    swarms = tuple(SwarmParams(s["name"], s["radius_m"], s["max_speed_m_s"], s["gain"]) for s in cfg["swarms"])
    counts = tuple(len(s["vehicles"]) for s in cfg["swarms"])
    regions = tuple(np.asarray(s["start_region_enu_m"], dtype=float) for s in cfg["swarms"])
    params = AvoidanceParams(dt_s=control["dt_s"], tau_s=control["tau_s"], reference=control["reference"])
    return Scene("paper3x10", swarms, counts, regions, area, params)


SCENES = {"dense4x12": dense_scene, "paper3x10": paper_3x10_scene}
#: Each mode's planner: `off` without the deadlock resolution or Lloyd's dead band (the planner
#: before both), `resolve` with the resolution only, `on` the default (both).
MODES = {
    "off": {"deadlock_resolution": False, "lloyd_deadband": 0.0},
    "resolve": {"deadlock_resolution": True, "lloyd_deadband": 0.0},
    "on": {},
}


def run_rows(scene: Scene, run: int, seed: int, modes: list[str], baseline_max_steps: int) -> list[dict]:
    """The baseline and each mode flown from run `run`'s starts: one row per mode."""
    density = UniformDensity()
    floor_m = clearance_floor_m(scene.swarms, scene.params)
    starts = sample_starts(
        run_generator(seed, run), scene.regions_enu_m, scene.swarms, scene.counts, scene.area, min_gap_m=floor_m
    )
    radii = np.concatenate([np.full(c, s.radius_m) for c, s in zip(scene.counts, scene.swarms)])
    start_clearance = min_clearance_m(np.concatenate(starts), radii)
    base = simulate(
        starts,
        scene.swarms,
        scene.area,
        density=density,
        params=replace(scene.params, enabled=False, lloyd_deadband=0.0),
        max_steps=baseline_max_steps,
    )
    base_cost = float(base.cost_history[-1].sum())
    budget = 2 * base.steps
    rows = []
    for mode in modes:
        t0 = time.perf_counter()
        params = replace(scene.params, **MODES[mode])
        res = simulate(starts, scene.swarms, scene.area, density=density, params=params, max_steps=budget)
        cost = float(res.cost_history[-1].sum())
        rows.append(
            {
                "scene": scene.name,
                "run": run,
                "seed": seed,
                "mode": mode,
                "floor_m": floor_m,
                "start_clearance_m": start_clearance,
                "baseline_converged": bool(base.converged),
                "baseline_steps": base.steps,
                "budget_steps": budget,
                "converged": bool(res.converged),
                "steps": res.steps,
                "settle_step": res.settle_step,
                "min_clearance_m": min_clearance_m(res.positions_enu_m, radii),
                "cost": cost,
                "baseline_cost": base_cost,
                "cost_increase": (cost - base_cost) / base_cost,
                "wall_s": time.perf_counter() - t0,
            }
        )
    return rows


def summarise(rows: list[dict]) -> str:
    """A markdown table: one line per scene and mode."""
    lines = [
        "| scene | mode | runs | settled within 2x baseline | min clearance - floor (m) | runs below floor "
        "| cost increase mean | max | settle step / baseline steps, mean | max |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted({(r["scene"], r["mode"]) for r in rows}, key=lambda k: (k[0], k[1] != "off"))
    for scene, mode in keys:
        sel = [r for r in rows if r["scene"] == scene and r["mode"] == mode]
        settled = [r for r in sel if r["converged"]]
        margin = [r["min_clearance_m"] - r["floor_m"] for r in sel]
        below = sum(1 for m in margin if m < -1e-9)
        inc = [r["cost_increase"] for r in sel]
        ratio = [r["settle_step"] / r["baseline_steps"] for r in settled]
        lines.append(
            f"| {scene} | {mode} | {len(sel)} | {len(settled)} ({100.0 * len(settled) / len(sel):.0f} %) "
            f"| {min(margin):+.4f} | {below} | {100 * np.mean(inc):+.2f} % | {100 * np.max(inc):+.2f} % "
            f"| {np.mean(ratio) if ratio else float('nan'):.2f} | {np.max(ratio) if ratio else float('nan'):.2f} |"
        )
    return "\n".join(lines)


def paper_montecarlo(runs: int, seed: int, modes: list[str]) -> str:
    """`configs/paper_montecarlo.yaml` as `swarmcover montecarlo` flies it (the paper's start
    rule, 3,000 steps, baseline), once per mode: the campaign summaries side by side."""
    from bridge.mission import load_and_resolve
    from planner.montecarlo import CampaignSetup, run_campaign

    plan = load_and_resolve(ROOT / "configs/paper_montecarlo.yaml")
    keys = (
        "runs",
        "runs_with_collision",
        "min_clearance_m",
        "boundary_violations",
        "converged_runs",
        "mean_settle_step",
        "mean_steps",
        "mean_cost_increase",
        "max_cost_increase",
    )
    lines = ["| mode | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for mode in modes:
        setup = CampaignSetup(
            swarms=plan.swarm_params,
            vehicle_counts=tuple(len(s.vehicles) for s in plan.swarms),
            start_regions_enu_m=tuple(s.start_region_enu_m for s in plan.swarms),
            area=plan.area,
            density=plan.density,
            params=replace(plan.avoidance, **MODES[mode]),
            max_steps=plan.max_steps,
            baseline=True,
        )
        summary = run_campaign(setup, runs=runs, seed=seed).summary
        cells = [f"{summary[k]:.6g}" if isinstance(summary[k], float) else str(summary[k]) for k in keys]
        lines.append(f"| {mode} | " + " | ".join(cells) + " |")
        print(lines[-1], file=sys.stderr, flush=True)
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scene",
        choices=sorted(SCENES) + ["paper_montecarlo"],
        default="dense4x12",
        help="paper_montecarlo: the paper's campaign summary per mode instead",
    )
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--first-run", type=int, default=0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--modes", default="off,on")
    parser.add_argument("--baseline-max-steps", type=int, default=6000)
    parser.add_argument("--out", type=Path, default=None, help="JSON lines, appended")
    parser.add_argument(
        "--summarise", type=Path, nargs="*", default=None, help="only print the table of these JSON-lines files"
    )
    parser.add_argument(
        "--below-run", type=int, default=None, help="with --summarise: only runs with a smaller index (paired tables)"
    )
    args = parser.parse_args()
    if args.summarise is not None:
        rows = [json.loads(line) for path in args.summarise for line in path.read_text().splitlines() if line]
        if args.below_run is not None:
            rows = [r for r in rows if r["run"] < args.below_run]
        print(summarise(rows))
        return
    modes = [m for m in args.modes.split(",") if m]
    if args.scene == "paper_montecarlo":
        print(paper_montecarlo(args.runs, args.seed, modes))
        return
    scene = SCENES[args.scene]()
    modes = [m for m in args.modes.split(",") if m]
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    for run in range(args.first_run, args.first_run + args.runs):
        new = run_rows(scene, run, args.seed, modes, args.baseline_max_steps)
        rows.extend(new)
        if args.out is not None:
            with args.out.open("a") as fh:
                for row in new:
                    fh.write(json.dumps(row) + "\n")
        brief = " ".join(
            f"{r['mode']}: {'settled ' + str(r['settle_step']) if r['converged'] else 'NOT settled'}"
            f" clr-floor {r['min_clearance_m'] - r['floor_m']:+.4f} cost {100 * r['cost_increase']:+.2f}%"
            for r in new
        )
        print(f"run {run}: baseline {new[0]['baseline_steps']} steps; {brief}", file=sys.stderr, flush=True)
    print(summarise(rows))


if __name__ == "__main__":
    main()
