"""A planner step with zones (a free space F), before and after the compiled free-space LPs, one run.

Scenes (issue 25's row with zones):

- `l_field 11`: configs/plan_l_field_zones.yaml as its mission resolves it (the L, the shed and
  the tree, 3 swarms of 4 + 3 + 4, gains 0.5 / 0.6 / 0.7: three views of the gains), its
  vehicles after 40 steps flown from their starts (the step's own velocities, dt 0.1 s);
- `l_field 10x100`: the same F scaled about the origin by sqrt(1000 / 11) (vertices and zones,
  `FreeSpace.from_vertices`), so that 10 swarms x 100 vehicles fly at the mission's density;
  the vehicles placed at random (seed 0) with their discs in F and 2.2 m apart, the swarms
  mixed over the field (converged coverage: each swarm covers all of F), the mission's swarm
  parameters with the gains 0.5 / 0.6 / 0.7 in turn, velocities from one step;
- `convex 10x100` (the comparison row, after only): the same vehicles on the scaled L's convex
  hull without zones, the compiled step (`planner.step_dispatch`).

Timed, each the median of `--steps` calls on the same inputs: the whole `plan_step` and its
free-space stages, `tessellate_free_many`, `_free_goals` (each swarm's free paths), one view's
LPs (`planner.step_lps._free_fast_lps`: all vehicles' obstacle lines, ORCA lines and LP) and
`zone_limit` (a step runs the last two once per view).

"before" is commit `--before` (default 68e67a1, where this work started), extracted with `git
archive` into a temporary folder; "after" is this checkout (or commit `--after`, extracted alike). Each is measured in its own
subprocess (its own `planner` first on `sys.path`), alternately, `--repeats` times; the table gives
the fastest repeat's medians of each and the ratio after / before.

Run: `python benchmarks/bench_free_step.py [--before 68e67a1] [--steps 20] [--repeats 2] [--json]`.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from io import BytesIO
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "configs" / "plan_l_field_zones.yaml"
BIG_SWARMS = 10
BIG_PER_SWARM = 100
SPACING_M = 2.2
STAGES = ("step", "tessellate_free_many", "free_goals", "lps (one view)", "zone_limit (one view)")


def _median_ms(fn: Callable[[], object], steps: int) -> float:
    fn()  # warm: numba's first call, F's caches (inflated regions, roadmaps, obstacles)
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    times.sort()
    return 1e3 * times[len(times) // 2]


def measure(tree: Path, *, steps: int, big_steps: int, convex: bool) -> dict[str, dict[str, float]]:
    """In this process (whose `sys.path` starts at `tree`): per scene, the median ms of each stage."""
    import numpy as np
    import shapely
    from scipy.spatial import cKDTree

    from bridge.mission import load_and_resolve
    from planner.algorithm import _free_goals, _obstacles_of, plan_step
    from planner.area import ConvexArea
    from planner.freecells import tessellate_free_many
    from planner.freepath import zone_limit
    from planner.freespace import FreeSpace
    from planner.params import SwarmParams, _contact_radii, _orca_radii
    from planner.scene import _scene
    from planner.step_lps import _free_fast_lps

    assert Path(sys.modules["planner"].__file__ or "").resolve().is_relative_to(tree.resolve())
    plan = load_and_resolve(MISSION)
    params = plan.avoidance

    def flown(pos, vel, swarms, area, free_space, n_steps):  # type: ignore[no-untyped-def]
        kw = dict(density=plan.density, params=params, free_space=free_space)
        for _ in range(n_steps):
            vel = [np.asarray(v) for v in plan_step(pos, vel, swarms, area, **kw).velocities_enu_m_s]
            pos = [p + params.dt_s * v for p, v in zip(pos, vel)]
        return pos, vel

    def stages(pos, vel, swarms, area, free_space, n_steps):  # type: ignore[no-untyped-def]
        kw = dict(density=plan.density, params=params, free_space=free_space)
        step = plan_step(pos, vel, swarms, area, **kw)
        tess = tessellate_free_many(pos, area, free_space, plan.density)
        scene = _scene(pos, vel, swarms)
        pref_all = np.concatenate(step.preferred_enu_m_s)
        radius_of = _orca_radii(swarms, params)[scene.swarm_of]
        contact_of = _contact_radii(swarms)[scene.swarm_of]
        obstacles = _obstacles_of(free_space)
        targets = np.ones(len(pref_all), dtype=bool)

        def lps() -> object:
            return _free_fast_lps(
                scene=scene,
                targets=targets,
                vel_ref_all=pref_all,
                pref_all=pref_all,
                radius_of=radius_of,
                swarms=swarms,
                params=params,
                obstacles=obstacles,
            )

        lp_v = np.concatenate(step.lp_velocities_enu_m_s)
        return {
            "step": _median_ms(lambda: plan_step(pos, vel, swarms, area, **kw), n_steps),
            "tessellate_free_many": _median_ms(
                lambda: tessellate_free_many(pos, area, free_space, plan.density), n_steps
            ),
            "free_goals": _median_ms(lambda: _free_goals(pos, tess, free_space, swarms, params), n_steps),
            "lps (one view)": _median_ms(lps, n_steps),
            "zone_limit (one view)": _median_ms(
                lambda: zone_limit(scene.pos_all, lp_v, contact_of, free_space, dt_s=params.dt_s), n_steps
            ),
        }

    out: dict[str, dict[str, float]] = {}
    swarms = list(plan.swarm_params)
    pos = [np.asarray(p, dtype=float) for p in plan.starts_enu_m]
    pos, vel = flown(pos, [np.zeros_like(p) for p in pos], swarms, plan.area, plan.free_space, 40)
    out["l_field 11"] = stages(pos, vel, swarms, plan.area, plan.free_space, steps)

    n = BIG_SWARMS * BIG_PER_SWARM
    k = math.sqrt(n / sum(len(p) for p in plan.starts_enu_m))
    free = plan.free_space
    big = FreeSpace.from_vertices(free.outer_enu_m * k, holes=[h * k for h in free.holes_enu_m])
    area = ConvexArea.from_vertices(np.asarray(plan.area.vertices_enu_m) * k)
    rng = np.random.default_rng(0)
    lo, hi = big.outer_enu_m.min(axis=0), big.outer_enu_m.max(axis=0)
    cand = rng.uniform(lo, hi, size=(20 * n, 2))
    radius = max(s.radius_m for s in swarms)
    cand = cand[shapely.covers(big.inflated(radius + 0.05), shapely.points(cand))]
    pts: list[Any] = []
    for p in cand:
        if len(pts) == n:
            break
        if not pts or cKDTree(np.array(pts)).query(p)[0] > SPACING_M:
            pts.append(p)
    assert len(pts) == n, "room for the vehicles"
    swarm_of = rng.permutation(np.arange(n) % BIG_SWARMS)
    pos = [np.array(pts)[swarm_of == s] for s in range(BIG_SWARMS)]
    base = swarms[0]
    big_swarms = [
        SwarmParams(f"s{s}", base.radius_m, base.max_speed_m_s, swarms[s % len(swarms)].gain) for s in range(BIG_SWARMS)
    ]
    pos, vel = flown(pos, [np.zeros_like(p) for p in pos], big_swarms, area, big, 1)
    out["l_field 10x100"] = stages(pos, vel, big_swarms, area, big, big_steps)
    if convex:
        kw = dict(density=plan.density, params=params)
        out["convex 10x100"] = {"step": _median_ms(lambda: plan_step(pos, vel, big_swarms, area, **kw), steps)}
    return out


def _extract(rev: str, into: Path) -> Path:
    """The tree of commit `rev` (bridge/ and planner/) in `into`."""
    data = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", rev, "bridge", "planner"],
        check=True,
        capture_output=True,
    ).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    return into


def _run_child(tree: Path, *, steps: int, big_steps: int, convex: bool) -> dict[str, dict[str, float]]:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        str(tree),
        "--steps",
        str(steps),
        "--big-steps",
        str(big_steps),
    ]
    if convex:
        cmd.append("--convex")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=str(tree))
    result: dict[str, dict[str, float]] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default="68e67a1", help="commit of the 'before' code")
    parser.add_argument("--after", default="", help="commit of the 'after' code (default: this checkout)")
    parser.add_argument("--steps", type=int, default=20, help="timed calls per stage, l_field 11")
    parser.add_argument("--big-steps", type=int, default=5, help="timed calls per stage, 10x100")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--convex", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        sys.path.insert(0, str(args.child))
        print(json.dumps(measure(args.child, steps=args.steps, big_steps=args.big_steps, convex=args.convex)))
        return
    best: dict[str, dict[str, dict[str, float]]] = {}
    with tempfile.TemporaryDirectory(prefix="free-step-") as tmp:
        after_tree = _extract(args.after, Path(tmp) / "after") if args.after else ROOT
        trees = {"before": _extract(args.before, Path(tmp) / "before"), "after": after_tree}
        for _ in range(args.repeats):
            for name, tree in trees.items():
                got = _run_child(tree, steps=args.steps, big_steps=args.big_steps, convex=name == "after")
                mine = best.setdefault(name, {})
                for scene, row in got.items():
                    kept = mine.setdefault(scene, {})
                    for stage, ms in row.items():
                        kept[stage] = min(ms, kept.get(stage, math.inf))
    rows = []
    for scene, after in best["after"].items():
        before = best["before"].get(scene, {})
        for stage in STAGES:
            if stage not in after:
                continue
            b = before.get(stage)
            rows.append(
                {
                    "scene": scene,
                    "stage": stage,
                    "before_ms": None if b is None else round(b, 3),
                    "after_ms": round(after[stage], 3),
                    "ratio": None if b is None else round(after[stage] / b, 3),
                }
            )
    convex = best["after"].get("convex 10x100", {}).get("step")
    zoned = best["after"].get("l_field 10x100", {}).get("step")
    if args.json:
        summary = {"before": args.before, "repeats": args.repeats, "rows": rows}
        if convex and zoned:
            summary["zones_over_convex_10x100"] = round(zoned / convex, 2)
        print(json.dumps(summary, indent=2))
        return
    after_name = args.after or "this checkout"
    print(f"free-space step, before = {args.before}, after = {after_name}; medians, fastest of {args.repeats} repeats")
    print("| scene | stage | before ms | after ms | after / before |")
    print("|---|---|---|---|---|")
    for r in rows:
        b = "-" if r["before_ms"] is None else f"{r['before_ms']:.3f}"
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.3f}"
        print(f"| {r['scene']} | {r['stage']} | {b} | **{r['after_ms']:.3f}** | {ratio} |")
    if convex and zoned:
        print(f"zones 10x100 / convex 10x100 (after): {zoned / convex:.2f}x")


if __name__ == "__main__":
    main()
