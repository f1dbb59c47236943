"""Monte Carlo scale-out on this machine: the same campaign serial, on 2 local processes, on Dask.

Times `bridge.apps.campaign.run_rows` (what `swarmcover montecarlo` runs) for one campaign three ways,
in one run (interleaved rounds in rotated order, medians), and checks that the three give identical rows:

- ``serial``: this process (`--workers 1`);
- ``processes``: a local process pool of `--workers` processes (`--workers 2`), pool start-up
  included (the command pays it every time);
- ``dask``: a `distributed.LocalCluster` of `--workers` single-threaded worker processes on
  127.0.0.1 (`--scheduler tcp://...`); the cluster's start-up is timed apart, since a cluster
  normally outlives one campaign, and the campaign time includes scattering the setup.

Prints wall times, speedups over serial (and the parallel efficiency, speedup / workers), the
CPU seconds each executor's processes used and so the cores they really got (CPU / wall), the
machine's core count and its load average before and after (the machine may be shared: a load
above the core count means the workers competed with other jobs), and writes them as JSON.

    python benchmarks/bench_montecarlo_scale.py [--mission configs/paper_montecarlo.yaml]
        [--runs 12] [--repeats 3] [--seed 1] [--workers 2] [--max-steps N] [--json mc_scale.json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bridge.apps.campaign import run_rows  # noqa: E402
from bridge.apps.commands.offline import _campaign_setup  # noqa: E402
from bridge.mission import load_and_resolve  # noqa: E402


def _process_cpu_s() -> float:
    """CPU seconds (user + system) of the calling process, all threads."""
    t = psutil.Process().cpu_times()
    return t.user + t.system


def _children_cpu_s() -> float:
    """CPU seconds of this process's reaped children (the process pool's workers, once joined)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _timed(label: str, fn: Any) -> tuple[float, Any]:
    print(f"{label} ...", end=" ", flush=True)
    t0 = time.perf_counter()
    value = fn()
    wall_s = time.perf_counter() - t0
    print(f"{wall_s:.2f} s", flush=True)
    return wall_s, value


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mission", type=Path, default=ROOT / "configs" / "paper_montecarlo.yaml")
    p.add_argument("--runs", type=int, default=12)
    p.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="interleaved rounds of the three executors, each round in a rotated order",
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--max-steps", type=int, default=None, help="step limit per run (default: the mission's)")
    p.add_argument("--no-baseline", action="store_true", help="skip the no-avoidance flight of each run")
    p.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = p.parse_args()

    from distributed import Client, LocalCluster

    plan = load_and_resolve(args.mission)
    max_steps = plan.max_steps if args.max_steps is None else args.max_steps
    setup = _campaign_setup(plan, max_steps=max_steps, baseline=not args.no_baseline)
    load_before = os.getloadavg()
    print(
        f"campaign: {plan.name}, {args.runs} runs (seed {args.seed}), max {max_steps} steps, "
        f"baseline {'off' if args.no_baseline else 'on'}; {psutil.cpu_count()} cores, "
        f"load average {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}"
    )

    # dashboard on any free port of 127.0.0.1 (None still took the shared 8787 here).
    cluster_s, cluster = _timed(
        f"LocalCluster start ({args.workers} workers)",
        lambda: LocalCluster(
            n_workers=args.workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=":0",
            silence_logs=40,
        ),
    )
    times: dict[str, list[float]] = {"serial": [], "processes": [], "dask": []}
    # CPU seconds the executor's processes used, per round: with wall time, the cores it really
    # got (a shared machine gives a session's processes a share, not both cores).
    cpu: dict[str, list[float]] = {"serial": [], "processes": [], "dask": []}
    rows: dict[str, Any] = {}
    try:
        with Client(cluster.scheduler_address, set_as_default=False) as client:

            def dask_cpu_s() -> float:
                return sum(client.run(_process_cpu_s).values())

            cpu_of = {"serial": _process_cpu_s, "processes": _children_cpu_s, "dask": dask_cpu_s}
            runners = {
                "serial": lambda: run_rows(setup, runs=args.runs, seed=args.seed),
                "processes": lambda: run_rows(setup, runs=args.runs, seed=args.seed, workers=args.workers),
                "dask": lambda: run_rows(setup, runs=args.runs, seed=args.seed, client=client),
            }
            # Interleaved rounds, the order rotated each round: the shared machine's load drifts,
            # and each executor should see the same drift in every position; medians reported.
            names = list(runners)
            for k in range(args.repeats):
                for name in names[k % 3 :] + names[: k % 3]:
                    fn = runners[name]
                    cpu0_s = cpu_of[name]()
                    wall_s, rows[name] = _timed(f"round {k + 1}: {name}", fn)
                    times[name].append(wall_s)
                    cpu[name].append(cpu_of[name]() - cpu0_s)
    finally:
        cluster.close()
    load_after = os.getloadavg()
    serial_s, procs_s, dask_s = (statistics.median(times[n]) for n in ("serial", "processes", "dask"))
    serial_rows, procs_rows, dask_rows = rows["serial"], rows["processes"], rows["dask"]

    identical = serial_rows == procs_rows == dask_rows
    mean_steps = sum(r["steps"] for r in serial_rows) / len(serial_rows)
    result = {
        "mission": plan.name,
        "runs": args.runs,
        "seed": args.seed,
        "max_steps": max_steps,
        "baseline": not args.no_baseline,
        "mean_steps": mean_steps,
        "workers": args.workers,
        "cores": psutil.cpu_count(),
        "load_average_before": list(load_before),
        "load_average_after": list(load_after),
        "repeats": args.repeats,
        "times_s": times,
        "cpu_s": cpu,
        "cores_used": {n: [c / w for c, w in zip(cpu[n], times[n])] for n in times},
        "serial_s": serial_s,
        "processes_s": procs_s,
        "dask_s": dask_s,
        "dask_cluster_start_s": cluster_s,
        "speedup_processes": serial_s / procs_s,
        "speedup_dask": serial_s / dask_s,
        "speedup_dask_with_cluster_start": serial_s / (dask_s + cluster_s),
        "serial_s_per_run": serial_s / args.runs,
        "rows_identical": identical,
    }
    print()
    print(
        f"{'executor':28s} {'wall s':>8s} {'s/run':>7s} {'speedup':>8s} {'efficiency':>10s} "
        f"{'CPU s/run':>9s} {'cores got':>9s}"
    )
    for label, key, wall_s in (
        ("serial", "serial", serial_s),
        (f"processes x{args.workers}", "processes", procs_s),
        (f"dask LocalCluster x{args.workers}", "dask", dask_s),
        ("  + cluster start", None, dask_s + cluster_s),
    ):
        speedup = serial_s / wall_s
        eff = speedup if label == "serial" else speedup / args.workers
        extra = ""
        if key is not None:
            extra = (
                f" {statistics.median(cpu[key]) / args.runs:9.3f} "
                f"{statistics.median(c / w for c, w in zip(cpu[key], times[key])):9.2f}"
            )
        print(f"{label:28s} {wall_s:8.2f} {wall_s / args.runs:7.3f} {speedup:8.2f} {eff:10.0%}{extra}")
    print(
        "per round (wall s / cores got): "
        + "; ".join(f"{n} " + ", ".join(f"{w:.1f}/{c / w:.2f}" for w, c in zip(times[n], cpu[n])) for n in times)
    )
    print(f"rows identical across executors: {'yes' if identical else 'NO'}")
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f} (1 min) on {psutil.cpu_count()} cores")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
