"""The compiled ORCA stage (`planner.fast_orca`) against RVO2 (`pyrvo`) on the same scenes.

Scenes are `bridge.apps.bench.make_scene`'s `dense` (grid, about 10 neighbours each) and `sparse`
ones, standard ORCA (cones around the current velocities, reciprocal shares, no area), RVO2's
neighbour distance and max neighbours (`bridge.apps.bench.REACH_M`, `MAX_NEIGHBORS`). Timed per
repeat, medians over the repeats:

- `table`: `planner.neighbours.neighbour_table` (its compiled cell grid, the default; RVO2's
  doStep builds and queries its k-d tree inside), and for comparison `kd`, the same table from
  `scipy.spatial.cKDTree` (`method="kdtree"`);
- `kernel`: `orca_velocities_fast` on that table (validation, lines, LPs);
- ours = table + kernel, against pyrvo `do_step` alone and `do_step` plus the Python calls that
  set the preferred velocities (what the speed target is set against; `bridge.apps.bench.PyrvoScene`).

It also checks the answers: max |ours - pyrvo| (float32 against float64) and max |ours -
`bridge.apps.bench.standard_orca_velocities_reference`| (the per-vehicle reference path, must be <= 1e-9;
skipped above `--reference-max` vehicles, it takes ~50 us per vehicle).

Run: `python benchmarks/bench_fast_orca.py [--sizes 1000,10000] [--repeats 15]`.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from bridge.apps.bench import (
    DT_S,
    MAX_NEIGHBORS,
    MAX_SPEED_M_S,
    RADIUS_M,
    REACH_M,
    TAU_S,
    PyrvoScene,
    make_scene,
    standard_orca_velocities_reference,
)
from planner.fast_orca import orca_velocities_fast
from planner.neighbours import neighbour_table


def ours(scene, method: str = "grid") -> tuple[np.ndarray, float, float]:
    """(new velocities, table seconds, kernel seconds) for one standard-ORCA step."""
    start = time.perf_counter()
    table = neighbour_table(
        scene.positions_enu_m, neighbour_dist_m=REACH_M, max_neighbours=MAX_NEIGHBORS, method=method
    )
    mid = time.perf_counter()
    result = orca_velocities_fast(
        scene.positions_enu_m,
        scene.velocities_enu_m_s,
        pref_enu_m_s=scene.pref_velocities_enu_m_s,
        radius_m=RADIUS_M,
        max_speed_m_s=MAX_SPEED_M_S,
        neighbours=table.indices,
        tau_s=TAU_S,
        dt_s=DT_S,
        responsibility=0.5,
    )
    end = time.perf_counter()
    return result.velocities_enu_m_s, mid - start, end - mid


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,10000", help="total vehicles, comma-separated")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--reference-max", type=int, default=2000)
    args = parser.parse_args()

    ours(make_scene("dense", 1, 16))  # compile (or load the numba cache) outside the timings
    header = (
        f"{'scene':<7}{'n':>7}{'nbrs':>6}  {'kd':>8}{'table':>8}{'kernel':>8}{'ours':>8}"
        f"{'do_step':>9}{'+pref':>8}   us/veh: {'ours':>5}{'rvo':>6}  "
        f"{'ratio':>6}{'vs do':>7}  {'|d rvo|':>8}{'|d ref|':>9}"
    )
    print(header)
    for n in (int(s) for s in args.sizes.split(",")):
        for kind in ("dense", "sparse"):
            scene = make_scene(kind, 1, n)
            rvo = PyrvoScene(scene)
            rvo.run()
            t_kd, t_table, t_kernel, t_ours, t_pref, t_step = [], [], [], [], [], []
            for _ in range(args.repeats):
                t_kd.append(ours(scene, "kdtree")[1])
                _, a, b = ours(scene)
                t_table.append(a)
                t_kernel.append(b)
                t_ours.append(a + b)
                p, s = rvo.run()
                t_pref.append(p)
                t_step.append(s)
            v_ours, _, _ = ours(scene)
            d_rvo = float(np.max(np.abs(v_ours - rvo.new_velocities())))
            d_ref = (
                float(
                    np.max(
                        np.abs(
                            v_ours
                            - standard_orca_velocities_reference(
                                scene.positions_enu_m, scene.velocities_enu_m_s, scene.pref_velocities_enu_m_s
                            )
                        )
                    )
                )
                if n <= args.reference_max
                else float("nan")
            )
            med = {
                k: statistics.median(v) * 1e3
                for k, v in (
                    ("kd", t_kd),
                    ("table", t_table),
                    ("kernel", t_kernel),
                    ("ours", t_ours),
                    ("step", t_step),
                    ("pref", t_pref),
                )
            }
            rvo_total = med["step"] + med["pref"]
            print(
                f"{kind:<7}{n:>7}{scene.mean_neighbors:>6.1f}  {med['kd']:>8.2f}{med['table']:>8.2f}"
                f"{med['kernel']:>8.2f}"
                f"{med['ours']:>8.2f}{med['step']:>9.2f}{rvo_total:>8.2f}   us/veh: "
                f"{med['ours'] * 1e3 / n:>5.2f}{rvo_total * 1e3 / n:>6.2f}  "
                f"{med['ours'] / rvo_total:>6.2f}{med['ours'] / med['step']:>7.2f}  "
                f"{d_rvo:>8.1e}{d_ref:>9.1e}"
            )
    print("times in ms (medians); ratio = ours / (do_step + set_pref), vs do = ours / do_step")


if __name__ == "__main__":
    main()
