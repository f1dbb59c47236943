"""What the deadlock resolution costs per planner step: `plan_step` with it off and on.

The states are those of one flight of `configs/paper_3x10.yaml` from its fixed starts (resolution
on, `--steps` steps), or of the dense 4 x 12 scene of `benchmarks/settling.py` (`--scene
dense4x12`, run 0's starts), so the timed steps include the crowded phase where vehicles
sidestep and hold. Each state is planned with the resolution off and on, alternately (so both see
the same machine load), `--repeats` times; the table gives the median per step and the ratio.

Run: `python benchmarks/bench_deadlock_step.py [--scene paper3x10|dense4x12] [--steps 300] [--repeats 3]`.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from settling import ROOT, SCENES  # noqa: E402

from planner.algorithm import clearance_floor_m, plan_step  # noqa: E402
from planner.density import UniformDensity  # noqa: E402
from planner.montecarlo import run_generator, sample_starts  # noqa: E402
from planner.sim import simulate  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", choices=sorted(SCENES), default="paper3x10")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    scene = SCENES[args.scene]()
    density = UniformDensity()
    if args.scene == "paper3x10":
        cfg = yaml.safe_load((ROOT / "configs/paper_3x10.yaml").read_text())
        starts = [np.array([v["start_enu_m"] for v in s["vehicles"]], dtype=float) for s in cfg["swarms"]]
    else:
        starts = sample_starts(
            run_generator(1, 0),
            scene.regions_enu_m,
            scene.swarms,
            scene.counts,
            scene.area,
            min_gap_m=clearance_floor_m(scene.swarms, scene.params),
        )
    flight = simulate(starts, scene.swarms, scene.area, density=density, params=scene.params, max_steps=args.steps)
    bounds = np.concatenate([[0], np.cumsum(scene.counts)])
    states = [
        (
            [flight.positions_enu_m[k][bounds[s] : bounds[s + 1]] for s in range(len(scene.counts))],
            [flight.velocities_enu_m_s[k][bounds[s] : bounds[s + 1]] for s in range(len(scene.counts))],
        )
        for k in range(flight.steps)
    ]
    params = {"off": replace(scene.params, deadlock_resolution=False), "on": scene.params}
    for p in params.values():  # compile / warm outside the timings
        plan_step(*states[0], scene.swarms, scene.area, density=density, params=p)
    times: dict[str, list[float]] = {"off": [], "on": []}
    decided = 0
    for _ in range(args.repeats):
        for pos, vel in states:
            for mode, p in params.items():
                t0 = time.perf_counter()
                step = plan_step(pos, vel, scene.swarms, scene.area, density=density, params=p)
                times[mode].append(time.perf_counter() - t0)
                if mode == "on":
                    decided += int(np.concatenate(step.sidestepped).sum() + np.concatenate(step.held).sum())
    off_ms = 1e3 * statistics.median(times["off"])
    on_ms = 1e3 * statistics.median(times["on"])
    mean_off = 1e3 * statistics.fmean(times["off"])
    mean_on = 1e3 * statistics.fmean(times["on"])
    print(
        "| scene | states | off median ms | on median ms | ratio | off mean ms | on mean ms | ratio | "
        "sidesteps+holds per step |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    print(
        f"| {scene.name} | {len(states)} | {off_ms:.3f} | {on_ms:.3f} | {on_ms / off_ms:.3f} | "
        f"{mean_off:.3f} | {mean_on:.3f} | {mean_on / mean_off:.3f} | "
        f"{decided / (args.repeats * len(states)):.2f} |"
    )


if __name__ == "__main__":
    main()
