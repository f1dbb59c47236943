"""An independent reference for the coverage cost: Lloyd's algorithm on a fine grid of F.

The planner computes cells, masses, centroids and the coverage cost exactly (polygon clipping
and closed-form moments, `planner/freecells.py`). This script checks its figures against a
computation that shares none of that code: F (the mission's area minus its no-fly zones) is
sampled on a square grid of pitch `--pitch-m` (cell centres inside F, tested with matplotlib's
`Path.contains_points`), each sample weighted by the density at it (`Density.value_at`) times
the cell area. Then, per swarm and independently (no avoidance, as the paper's Example 1):

- *the planner's final positions, evaluated on the grid*: every sample goes to its swarm's
  nearest vehicle, cost = sum of weight x squared distance. Against `simulate`'s
  `final_cost` this checks the cost itself (grid error only);
- *grid Lloyd from the mission's starts*: every sample to the nearest vehicle, each vehicle
  moved to its samples' weighted mean, or, when that mean is not one of its own samples (a
  cell bent around a zone), to its own sample nearest the mean (the nearest point of the cell
  to the centroid); until no vehicle moves more than 1e-6 m (or `--max-iter`). Its cost is
  the reference equilibrium the flown or simulated swarms are compared with.

Lloyd's fixed points are local minima, so a reference from the same starts is the fair one;
a run whose avoidance took a swarm into another basin shows as a larger difference, and is
reported, not hidden.

Run (each mission: one `simulate` with avoidance, then the grid; a few seconds to a minute):
    python benchmarks/cost_reference.py configs/paper_pentagon_disc.yaml configs/plan_l_field_zones.yaml \
        configs/geojson_park_holes.yaml configs/paper_example2_geo_disc.yaml
    python benchmarks/cost_reference.py configs/plan_l_field_zones.yaml --demo out/demo-l/summary.json
`--demo` compares a flown `swarmcover demo` summary's final positions too.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.path import Path as MplPath
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bridge.mission import load_and_resolve  # noqa: E402


def free_samples(plan, pitch_m: float) -> tuple[np.ndarray, np.ndarray]:
    """`(points (m, 2), weights (m,))`: grid cell centres inside F and their mass."""
    if plan.free_space is None:
        outer, holes = np.asarray(plan.area.vertices_enu_m, dtype=float), ()
    else:
        outer, holes = plan.free_space.outer_enu_m, plan.free_space.holes_enu_m
    lo, hi = outer.min(axis=0), outer.max(axis=0)
    xs = np.arange(lo[0] + pitch_m / 2, hi[0], pitch_m)
    ys = np.arange(lo[1] + pitch_m / 2, hi[1], pitch_m)
    pts = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    inside = MplPath(outer).contains_points(pts)
    for hole in holes:
        inside &= ~MplPath(hole).contains_points(pts)
    pts = pts[inside]
    return pts, plan.density.value_at(pts) * pitch_m**2


def grid_cost(generators: np.ndarray, pts: np.ndarray, w: np.ndarray) -> float:
    d2, _ = cKDTree(generators).query(pts)
    return float(np.sum(w * d2**2))


def grid_lloyd(
    starts: np.ndarray, pts: np.ndarray, w: np.ndarray, pitch_m: float, max_iter: int
) -> tuple[np.ndarray, int]:
    x = np.array(starts, dtype=float)
    for it in range(1, max_iter + 1):
        _, owner = cKDTree(x).query(pts)
        new = x.copy()
        for i in range(x.shape[0]):
            mine = owner == i
            if not mine.any():
                continue
            p, wi = pts[mine], w[mine]
            mean = (p * wi[:, None]).sum(axis=0) / wi.sum()
            # The mean is the cell's centroid; inside the cell it is the target, else the cell's
            # sample nearest to it (a sample within one pitch of it counts as inside).
            k = int(np.argmin(np.sum((p - mean) ** 2, axis=1)))
            new[i] = mean if np.sum((p[k] - mean) ** 2) <= pitch_m**2 else p[k]
        moved = float(np.max(np.linalg.norm(new - x, axis=1)))
        x = new
        if moved < 1e-6:
            return x, it
    return x, max_iter


def simulate(mission: Path) -> dict:
    with tempfile.TemporaryDirectory() as out:
        run = subprocess.run(
            [sys.executable, "-m", "bridge.apps.cli", "simulate", str(mission), "--out", out],
            capture_output=True,
            text=True,
            check=False,
        )
        if run.returncode != 0:
            raise SystemExit(f"simulate {mission} failed: {run.stderr[-2000:]}")
        return json.loads((Path(out) / "summary.json").read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("missions", nargs="+", type=Path)
    ap.add_argument("--pitch-m", type=float, default=0.05)
    ap.add_argument("--max-iter", type=int, default=3000)
    ap.add_argument("--demo", type=Path, help="a demo summary.json of the (single) mission: compare it too")
    args = ap.parse_args()
    print(
        "| mission | swarm | simulate cost | same positions on the grid | diff | grid Lloyd (no avoidance) "
        "| iterations | simulate vs reference | flown vs reference |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for mission in args.missions:
        plan = load_and_resolve(mission)
        pts, w = free_samples(plan, args.pitch_m)
        summary = simulate(mission)
        flown = None
        if args.demo is not None:
            flown = json.loads(args.demo.read_text())
        for swarm in plan.swarms:
            name = swarm.name
            final = np.asarray(summary["swarms"][name]["final_positions_enu_m"])
            sim_cost = summary["swarms"][name]["final_cost"]
            on_grid = grid_cost(final, pts, w)
            ref_x, iters = grid_lloyd(swarm.starts_enu_m, pts, w, args.pitch_m, args.max_iter)
            ref = grid_cost(ref_x, pts, w)
            flown_col = "-"
            if flown is not None:
                fpos = np.asarray(list(flown["swarm_reports"][name]["final_positions_enu_m"].values()))[:, :2]
                flown_col = f"{grid_cost(fpos, pts, w) / ref - 1:+.2%}"
            print(
                f"| {mission.name} | {name} | {sim_cost:.6g} | {on_grid:.6g} | {on_grid / sim_cost - 1:+.3%} | "
                f"{ref:.6g} | {iters} | {on_grid / ref - 1:+.2%} | {flown_col} |"
            )
    print(f"\ngrid pitch {args.pitch_m} m ({pts.shape[0]} samples in the last mission's F)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
