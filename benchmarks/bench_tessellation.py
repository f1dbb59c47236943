"""Time `planner.voronoi.tessellate` (cells, masses, centroids) against shapely 2 in one run.

    python benchmarks/bench_tessellation.py [--sizes 100 1000 10000] [--repeats 21] [--json FILE]

Scene: n generators uniform in the paper's pentagon [(1,0),(6,0),(8,5),(5,8),(0,4)], scaled about
its centroid by sqrt(n / 1000) for n > 1000 so the density of generators stays that of 1,000 in
the original pentagon. Uniform density.

Baseline: shapely 2 vectorised, `voronoi_polygons(multipoints, extend_to=area, ordered=True)` (the
cells in the generators' order), `intersection` with the area, `centroid` and `area`, coordinates
back to numpy. Both sides get the same points; the script checks they agree (centroids to 1e-9 of
the area's size) before timing. Each stage: one warm-up call, then `--repeats` timed calls
(time.perf_counter); the table gives the median and the minimum, and the ratio of medians. Run
on a quiet machine: the two stages alternate call by call so that load changes hit both alike.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.area import ConvexArea  # noqa: E402
from planner.voronoi import tessellate  # noqa: E402

PENTAGON = np.array([(1, 0), (6, 0), (8, 5), (5, 8), (0, 4)], dtype=float)


def scene(n: int, seed: int = 0) -> tuple[ConvexArea, np.ndarray]:
    base = ConvexArea.from_vertices(PENTAGON)
    scale = max(1.0, np.sqrt(n / 1000.0))
    c = base.centroid_enu_m
    area = ConvexArea.from_vertices(c + scale * (PENTAGON - c))
    rng = np.random.default_rng(seed)
    lo, hi = np.array(area.bounds[:2]), np.array(area.bounds[2:])
    pts = np.zeros((0, 2))
    while len(pts) < n:
        p = rng.uniform(lo, hi, (2 * n, 2))
        pts = np.vstack([pts, p[area.contains(p, tol_m=0.0)]])
    return area, pts[:n]


def shapely_baseline(points: np.ndarray, area: shapely.Polygon) -> tuple[np.ndarray, np.ndarray]:
    cells = shapely.get_parts(shapely.voronoi_polygons(shapely.multipoints(points), extend_to=area, ordered=True))
    clipped = shapely.intersection(cells, area)
    return shapely.get_coordinates(shapely.centroid(clipped)), shapely.area(clipped)


def ours(points: np.ndarray, area: ConvexArea) -> tuple[np.ndarray, np.ndarray]:
    t = tessellate(points, area)
    return t.centroids_enu_m, t.masses


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000])
    parser.add_argument("--repeats", type=int, default=21)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    rows = []
    print(f"{'n':>7} {'ours median':>12} {'ours min':>9} {'shapely median':>15} {'shapely min':>12} {'ratio':>6}")
    for n in args.sizes:
        area, pts = scene(n)
        poly = area.to_shapely()
        c_ours, m_ours = ours(pts, area)
        c_base, m_base = shapely_baseline(pts, poly)
        size = np.sqrt(area.area_m2)
        err = float(np.abs(c_ours - c_base).max())
        if err > 1e-9 * size or np.abs(m_ours - m_base).max() > 1e-9 * size**2:
            print(f"n={n}: results disagree (centroids differ by {err:.3g} m)", file=sys.stderr)
            return 1
        t_ours, t_base = [], []
        for _ in range(args.repeats):
            start = time.perf_counter()
            ours(pts, area)
            t_ours.append(time.perf_counter() - start)
            start = time.perf_counter()
            shapely_baseline(pts, poly)
            t_base.append(time.perf_counter() - start)
        row = {
            "n": n,
            "ours_median_ms": 1e3 * statistics.median(t_ours),
            "ours_min_ms": 1e3 * min(t_ours),
            "shapely_median_ms": 1e3 * statistics.median(t_base),
            "shapely_min_ms": 1e3 * min(t_base),
        }
        row["speedup"] = row["shapely_median_ms"] / row["ours_median_ms"]
        rows.append(row)
        print(
            f"{n:>7} {row['ours_median_ms']:>12.3f} {row['ours_min_ms']:>9.3f} "
            f"{row['shapely_median_ms']:>15.3f} {row['shapely_min_ms']:>12.3f} {row['speedup']:>5.2f}x"
        )
    if len(rows) >= 2:
        a, b = rows[-2], rows[-1]
        slope = np.log(b["ours_median_ms"] / a["ours_median_ms"]) / np.log(b["n"] / a["n"])
        print(f"growth exponent {a['n']} -> {b['n']}: {slope:.2f} (n log n is about 1.1 there)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
