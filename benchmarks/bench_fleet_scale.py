"""The fleet at scale: 100 simulated vehicles in 4 swarms flown over UDP at 10 Hz.

Writes a mission into a temporary directory (4 swarms of 25 vehicles on one 10 x 10 grid, one
5 x 5 block per swarm, in a square area large enough for them to spread; one UDP port each from
a free block on 127.0.0.1), starts the built-in simulator for all of them
(`bridge.backends.builtin.SimulatorProcess`, with the manifest's `setpoint_log_csv` on) and one
``swarmcover fly --swarm`` planner process per swarm (`bridge.apps.supervise.supervise_swarms`), flies
`--seconds` of planner control (then every swarm holds), and reports:

- setpoint period jitter at the simulator's receive side: per vehicle, the inter-arrival times of
  its SET_POSITION_TARGET_LOCAL_NED messages (simulation time at which the simulator's loop read
  them, on its wall clock) while every swarm flies under planner control (from each swarm's
  report: OFFBOARD start to the end of its duration); p50 and p99 per vehicle, then
  the median and worst over vehicles, the pooled p50 / p99 / p99.9 / max, and the share of
  intervals longer than 1.5 periods (PX4 drops OFFBOARD after no setpoint for 0.5 s: counted too);
- CPU use of every process (psutil, sampled each `--sample-s`): the simulator and each planner
  process, as percent of one core, mean over the all-OFFBOARD window (from each swarm's report)
  and the highest sample; the share of the window its threads spent runnable but waiting for a
  CPU (Linux schedstat, summed over threads: above 0 % the machine was short of cores); the sum
  over the processes, and the machine's load average;
- each swarm's planner step time (mean, max), achieved control rate, setpoint send rate, the
  simulator's achieved physics rate and skipped ticks, and the smallest ground-truth clearance;
- the flight loop end to end, from each swarm's report (`setpoint_latency_ms`): every new
  setpoint's delay from the receipt of the telemetry it was planned from, and from its control
  step's start, to its first send; p50, p99 and max per swarm, and over the swarms.

Prints a table and writes JSON (`--json`, default `fleet_scale.json` in the working directory).

    python benchmarks/bench_fleet_scale.py [--seconds 30] [--swarms 4] [--per-swarm 25]
        [--rate-hz 10] [--adsb-rate-hz 2] [--physics-rate-hz 50] [--planner-nice N]
        [--safety-margin-m 0.5] [--no-auto-margin]
        [--json fleet_scale.json] [--keep DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bridge.apps.flown import read_ground_truth  # noqa: E402
from bridge.apps.netports import free_udp_port_block  # noqa: E402
from bridge.apps.supervise import supervise_swarms  # noqa: E402
from bridge.backends.builtin import SimulatorProcess, build_manifest, write_manifest  # noqa: E402
from bridge.mission import load_and_resolve  # noqa: E402
from planner.metrics import min_clearance_m  # noqa: E402

#: PX4 leaves OFFBOARD when no setpoint arrives for this long (COM_OF_LOSS_T default), s.
OFFBOARD_LOSS_S = 0.5


# --- the mission --------------------------------------------------------------------------
def fleet_mission(
    *,
    swarms: int,
    per_swarm: int,
    base_port: int,
    spacing_m: float,
    rate_hz: float,
    adsb_rate_hz: float,
    adsb_range_m: float,
    physics_rate_hz: float = 50.0,
    safety_margin_m: float = 0.5,
    auto_margin: bool = True,
) -> dict[str, Any]:
    """4 x 25 (by default) vehicles on one grid, a square block per swarm, in a square area.

    Blocks of `ceil(sqrt(per_swarm))` columns sit side by side, swarms interleave at the block
    edges, and the area leaves room for every swarm to spread over it (so they cross each other's
    paths and avoidance works). Vehicle k (over the fleet) has system id k + 1 and port base + k.
    """
    side = math.ceil(math.sqrt(per_swarm))
    blocks = math.ceil(math.sqrt(swarms))
    grid_m = blocks * side * spacing_m
    margin_m = 2.0 * spacing_m
    half_m = grid_m / 2.0 + margin_m
    out_swarms = []
    k = 0
    for s in range(swarms):
        bx, by = s % blocks, s // blocks
        vehicles = []
        for v in range(per_swarm):
            col, row = v % side, v // side
            e = -grid_m / 2.0 + (bx * side + col + 0.5) * spacing_m
            n = -grid_m / 2.0 + (by * side + row + 0.5) * spacing_m
            vehicles.append(
                {
                    "start_enu_m": [round(e, 3), round(n, 3)],
                    "system_id": k + 1,
                    "url": f"udpin:127.0.0.1:{base_port + k}",
                }
            )
            k += 1
        swarm: dict[str, Any] = {
            "name": f"S{s + 1}",
            "radius_m": 2.0,
            "max_speed_m_s": 3.0,
            "gain": 1.0,
            "altitude_m": 20.0,
            "safety_margin_m": safety_margin_m,
            "vehicles": vehicles,
        }
        if auto_margin:
            # Margin grows with each vehicle's telemetry / traffic age (max speed x age), as a
            # flight over a loaded link should be planned.
            swarm["auto_margin"] = {}
        out_swarms.append(swarm)
    return {
        "name": f"fleet-scale-{swarms}x{per_swarm}",
        "origin": {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_amsl_m": 488.0},
        "area": {"enu_m": [[-half_m, -half_m], [half_m, -half_m], [half_m, half_m], [-half_m, half_m]]},
        "density": "uniform",
        "control": {
            "dt_s": round(1.0 / rate_hz, 6),
            "tau_s": 1.0,
            "avoidance": True,
            "planner": "safe",
            "reference": "preferred",
            "rate_hz": rate_hz,
            "max_steps": 100000,
        },
        "swarms": out_swarms,
        "sitl": {"adsb_rate_hz": adsb_rate_hz, "adsb_range_m": adsb_range_m, "physics_rate_hz": physics_rate_hz},
    }


# --- CPU sampling ---------------------------------------------------------------------------
class CpuSampler:
    """Samples (monotonic time, cpu seconds, rss) of the simulator and every `fly` child."""

    def __init__(self, sim_pid: int, period_s: float, *, planner_nice: int | None = None) -> None:
        self.period_s = period_s
        self.planner_nice = planner_nice
        self.samples: dict[str, list[tuple[float, float, int]]] = {}
        #: label -> [(monotonic s, run-queue wait s summed over threads)], from /proc schedstat.
        self.waits: dict[str, list[tuple[float, float]]] = {}
        self._procs: dict[int, tuple[str, psutil.Process]] = {sim_pid: ("sitl", psutil.Process(sim_pid))}
        self._me = psutil.Process(os.getpid())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cpu-sampler", daemon=True)

    def start(self) -> CpuSampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _discover(self) -> None:
        for child in self._me.children(recursive=True):
            if child.pid in self._procs:
                continue
            try:
                cmd = child.cmdline()
            except psutil.Error:
                continue
            if "fly" in cmd and "--swarm" in cmd:
                self._procs[child.pid] = (f"fly {cmd[cmd.index('--swarm') + 1]}", child)

    def _renice_planners(self) -> None:
        # Linux nice values are per thread: renice every thread of every planner, each sample,
        # so threads started later (one per link) follow. Raising our children's niceness needs
        # no privilege.
        for label, proc in list(self._procs.values()):
            if not label.startswith("fly"):
                continue
            try:
                for thread in proc.threads():
                    t = psutil.Process(thread.id)
                    if t.nice() != self.planner_nice:
                        t.nice(self.planner_nice)
            except psutil.Error:
                continue

    def _run(self) -> None:
        while not self._stop.is_set():
            self._discover()
            if self.planner_nice is not None:
                self._renice_planners()
            now_s = time.monotonic()
            for label, proc in list(self._procs.values()):
                try:
                    with proc.oneshot():
                        t = proc.cpu_times()
                        cpu_s = t.user + t.system + t.children_user + t.children_system
                        rss = proc.memory_info().rss
                except psutil.Error:
                    continue
                self.samples.setdefault(label, []).append((now_s, cpu_s, rss))
                wait_s = _runqueue_wait_s(proc.pid)
                if wait_s is not None:
                    self.waits.setdefault(label, []).append((now_s, wait_s))
            self._stop.wait(self.period_s)

    def usage(self, t0_s: float, t1_s: float) -> dict[str, dict[str, float | None]]:
        """Per process: mean % of one core over [t0, t1] (interpolated), highest sample %, max RSS."""
        out: dict[str, dict[str, float | None]] = {}
        for label, rows in sorted(self.samples.items()):
            arr = np.array([(t, c) for t, c, _ in rows])
            inside = [(t, c, m) for t, c, m in rows if t0_s <= t <= t1_s]
            mean = None
            if arr.shape[0] >= 2 and arr[0, 0] <= t0_s and t1_s > t0_s:
                end_s = min(t1_s, arr[-1, 0])
                c0, c1 = np.interp([t0_s, end_s], arr[:, 0], arr[:, 1])
                mean = 100.0 * (c1 - c0) / (end_s - t0_s) if end_s > t0_s else None
            peaks = [100.0 * (c2 - c1) / (t2 - t1) for (t1, c1, _), (t2, c2, _) in zip(inside, inside[1:]) if t2 > t1]
            waits = self.waits.get(label, [])
            wait_pct = None
            if len(waits) >= 2 and waits[0][0] <= t0_s and t1_s > t0_s:
                w = np.array(waits)
                end_s = min(t1_s, w[-1, 0])
                w0, w1 = np.interp([t0_s, end_s], w[:, 0], w[:, 1])
                wait_pct = 100.0 * (w1 - w0) / (end_s - t0_s) if end_s > t0_s else None
            out[label] = {
                "cpu_mean_pct": mean,
                "cpu_peak_pct": max(peaks) if peaks else None,
                "runqueue_wait_pct": wait_pct,
                "rss_max_mb": max(m for _, _, m in rows) / 2**20,
            }
        return out


def _runqueue_wait_s(pid: int) -> float | None:
    """Seconds the threads of `pid` spent runnable but waiting for a CPU (Linux schedstat), summed."""
    total_ns = 0
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            fields = (task / "schedstat").read_text().split()
            total_ns += int(fields[1])
    except (OSError, IndexError, ValueError):
        return None
    return total_ns / 1e9


# --- analysis -------------------------------------------------------------------------------
def all_offboard_window_s(truth: dict[str, Any]) -> tuple[float, float]:
    """First and last simulation time (s) at which every vehicle is in OFFBOARD."""
    every = (truth["mode"] == "OFFBOARD").all(axis=1)
    idx = np.flatnonzero(every)
    if idx.size < 2:
        raise RuntimeError("the vehicles were never all in OFFBOARD together: see the logs")
    return float(truth["time_s"][idx[0]]), float(truth["time_s"][idx[-1]])


def setpoint_jitter(log_csv: Path, window_s: tuple[float, float], period_s: float) -> dict[str, Any]:
    """Inter-arrival statistics of the setpoints each vehicle received in `window_s` (monotonic s).

    Times are the simulator's wall-clock read times (`monotonic_s`), not simulation time, which
    loses the ticks the simulator skips after a stall.
    """
    arrivals: dict[int, list[float]] = {}
    with log_csv.open(newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            if row["msg"] != "SET_POSITION_TARGET_LOCAL_NED":
                continue
            t = float(row["monotonic_s"])
            if window_s[0] <= t <= window_s[1]:
                arrivals.setdefault(int(row["system_id"]), []).append(t)
    per_vehicle = {}
    pooled = []
    for sid, times in sorted(arrivals.items()):
        gaps = np.diff(np.sort(np.array(times)))
        if gaps.size == 0:
            continue
        pooled.append(gaps)
        per_vehicle[sid] = {
            "n": int(gaps.size),
            "p50_ms": 1e3 * float(np.percentile(gaps, 50)),
            "p99_ms": 1e3 * float(np.percentile(gaps, 99)),
            "max_ms": 1e3 * float(gaps.max()),
        }
    if not pooled:
        raise RuntimeError(f"no setpoint received in the OFFBOARD window {window_s}")
    allg = np.concatenate(pooled)
    p50 = [v["p50_ms"] for v in per_vehicle.values()]
    p99 = [v["p99_ms"] for v in per_vehicle.values()]
    return {
        "period_ms": 1e3 * period_s,
        "vehicles": len(per_vehicle),
        "intervals": int(allg.size),
        "per_vehicle_p50_ms": {"median": float(np.median(p50)), "min": float(min(p50)), "max": float(max(p50))},
        "per_vehicle_p99_ms": {"median": float(np.median(p99)), "max": float(max(p99))},
        "pooled_ms": {
            "p1": 1e3 * float(np.percentile(allg, 1)),
            "p50": 1e3 * float(np.percentile(allg, 50)),
            "p99": 1e3 * float(np.percentile(allg, 99)),
            "p99_9": 1e3 * float(np.percentile(allg, 99.9)),
            "max": 1e3 * float(allg.max()),
            "mean": 1e3 * float(allg.mean()),
            "std": 1e3 * float(allg.std()),
        },
        "share_over_1_5_periods": float(np.mean(allg > 1.5 * period_s)),
        "gaps_over_offboard_loss": int(np.sum(allg > OFFBOARD_LOSS_S)),
        "mean_rate_hz": float(allg.size / sum(g.sum() for g in pooled)),
        "per_vehicle": {str(k): v for k, v in per_vehicle.items()},
    }


def _flight_window_monotonic(reports: dict[str, dict[str, Any]]) -> tuple[float, float]:
    """[latest OFFBOARD start, earliest flight end] over the swarms, on CLOCK_MONOTONIC."""
    starts, ends = [], []
    for rep in reports.values():
        t0 = rep.get("start_monotonic_s")
        offboard = [e["t_s"] for e in rep.get("events", []) if e.get("text") == "all vehicles in OFFBOARD"]
        if t0 is None or not offboard:
            raise RuntimeError(f"swarm {rep.get('swarm')} never reached OFFBOARD: {rep.get('outcome')}")
        starts.append(t0 + offboard[0])
        ends.append(t0 + offboard[0] + float(rep.get("flight_s") or 0.0))
    return max(starts), min(ends)


def _sitl_exit_line(log_path: Path) -> dict[str, Any]:
    text = log_path.read_text(encoding="utf-8", errors="replace") if log_path.exists() else ""
    m = re.search(r"stopped after (\d+) physics ticks in ([\d.]+) s \(([\d.]+) Hz\), (\d+) skipped", text)
    if m is None:
        return {"exit_line": None}
    return {
        "physics_ticks": int(m[1]),
        "wall_s": float(m[2]),
        "physics_rate_hz": float(m[3]),
        "ticks_skipped": int(m[4]),
    }


# --- main -----------------------------------------------------------------------------------
def run(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    n = args.swarms * args.per_swarm
    # 2n ports: the planners listen on the first n, the simulated vehicles bind the second n (left
    # to the kernel, a vehicle's ephemeral port could land on a planner's port before it binds).
    base = free_udp_port_block(2 * n)
    mission = fleet_mission(
        swarms=args.swarms,
        per_swarm=args.per_swarm,
        base_port=base,
        spacing_m=args.spacing_m,
        rate_hz=args.rate_hz,
        adsb_rate_hz=args.adsb_rate_hz,
        adsb_range_m=args.adsb_range_m,
        physics_rate_hz=args.physics_rate_hz,
        safety_margin_m=args.safety_margin_m,
        auto_margin=args.auto_margin,
    )
    mission_path = work / "fleet.yaml"
    mission_path.write_text(yaml.safe_dump(mission, sort_keys=False), encoding="utf-8")
    plan = load_and_resolve(mission_path)
    manifest = build_manifest(plan, ground_truth_csv=work / "truth.csv")
    manifest["gcs_port"] = None  # no GCS watch stream: nobody listens, and it doubles the traffic
    manifest["setpoint_log_csv"] = str(work / "setpoints.csv")
    for k, vehicle in enumerate(manifest["vehicles"]):
        vehicle["bind_port"] = base + n + k
    manifest_path = write_manifest(manifest, work / "sitl_manifest.json")
    load_before = os.getloadavg()
    print(
        f"{n} vehicles in {args.swarms} swarms, control {args.rate_hz:g} Hz, ADS-B {args.adsb_rate_hz:g} Hz "
        f"within {args.adsb_range_m:g} m, UDP 127.0.0.1:{base}-{base + n - 1}; flying {args.seconds:g} s "
        f"after OFFBOARD (work dir {work})",
        flush=True,
    )
    t0 = time.monotonic()
    sim = SimulatorProcess(manifest_path, log_path=work / "sitl.log", ready_timeout_s=60.0).start()
    assert sim.process is not None
    sampler = CpuSampler(sim.process.pid, args.sample_s, planner_nice=args.planner_nice).start()
    error = None
    try:
        reports = supervise_swarms(
            mission_path,
            [s.name for s in plan.swarms],
            duration_s=args.seconds,
            land_at_end=False,
            log_dir=work / "logs",
            report_dir=work,
            live=False,
            timeout_s=args.seconds + 240.0,
            child_console_level="WARNING",
        )
    except Exception as exc:  # noqa: BLE001 - report what we have, then fail
        error = exc
        reports = getattr(exc, "reports", {})
    finally:
        sampler.stop()
        sim.stop()
    wall_s = time.monotonic() - t0
    load_after = os.getloadavg()
    if error is not None and not reports:
        raise error

    truth = read_ground_truth(work / "truth.csv", plan)
    window_sim = all_offboard_window_s(truth)
    window_mono = _flight_window_monotonic(reports)
    jitter = setpoint_jitter(work / "setpoints.csv", window_mono, 1.0 / args.rate_hz)
    cpu = sampler.usage(*window_mono)
    in_window = (truth["time_s"] >= window_sim[0]) & (truth["time_s"] <= window_sim[1])
    pos = truth["pos_enu_m"][in_window][..., :2]
    radii = np.array([s.params.radius_m for s in plan.swarms for _ in s.vehicles])
    clearance = {
        "min_clearance_sampled_m": float(min_clearance_m(pos, radii, continuous=False)),
        "min_clearance_m": float(min_clearance_m(pos, radii)),
        "samples": int(pos.shape[0]),
    }
    swarms = {}
    for name, rep in sorted(reports.items()):
        rates = list((rep.get("setpoint_rate_hz") or {}).values())
        swarms[name] = {
            "outcome": rep.get("outcome"),
            "steps": rep.get("steps"),
            "flight_s": rep.get("flight_s"),
            "plan_time_mean_ms": rep.get("plan_time_mean_ms"),
            "plan_time_max_ms": rep.get("plan_time_max_ms"),
            "step_time_mean_ms": rep.get("step_time_mean_ms"),
            "step_time_p99_ms": rep.get("step_time_p99_ms"),
            "setpoint_latency_ms": rep.get("setpoint_latency_ms") or {},
            "control_rate_hz": (rep.get("steps") or 0) / rep["flight_s"] if rep.get("flight_s") else None,
            "setpoint_send_rate_hz_min": min(rates) if rates else None,
            "infeasible_steps": rep.get("infeasible_steps"),
            "min_clearance_telemetry_m": rep.get("min_clearance_telemetry_m"),
            "exit_status": rep.get("exit_status"),
        }
    total = sum(v["cpu_mean_pct"] or 0.0 for v in cpu.values())
    lats = [
        s["setpoint_latency_ms"]
        for s in swarms.values()
        if {"from_telemetry", "from_step"} <= set(s["setpoint_latency_ms"])
    ]
    pooled_lat = (
        None
        if not lats
        else {
            f"{key}_{q}": float(np.median([x[key][q] for x in lats]) if q == "p50" else max(x[key][q] for x in lats))
            for key in ("from_telemetry", "from_step")
            for q in ("p50", "p99")
        }
    )
    return {
        "setpoint_latency_pooled_ms": pooled_lat,
        "vehicles": n,
        "swarms": args.swarms,
        "per_swarm": args.per_swarm,
        "rate_hz": args.rate_hz,
        "adsb_rate_hz": args.adsb_rate_hz,
        "adsb_range_m": args.adsb_range_m,
        "seconds": args.seconds,
        "physics_rate_hz": args.physics_rate_hz,
        "safety_margin_m": args.safety_margin_m,
        "auto_margin": args.auto_margin,
        "cores": psutil.cpu_count(),
        "load_average_before": list(load_before),
        "load_average_after": list(load_after),
        "wall_s": wall_s,
        "offboard_window_sim_s": list(window_sim),
        "flight_window_s": window_mono[1] - window_mono[0],
        "planner_nice": args.planner_nice,
        "ground_truth": clearance,
        "setpoint_jitter": jitter,
        "cpu": cpu,
        "cpu_total_pct": total,
        "swarm_reports": swarms,
        "simulator": _sitl_exit_line(work / "sitl.log"),
        "error": None if error is None else str(error),
    }


def print_report(r: dict[str, Any]) -> None:
    j = r["setpoint_jitter"]
    pooled = j["pooled_ms"]
    print()
    print(
        f"=== fleet at scale: {r['vehicles']} vehicles, {r['swarms']} swarms, {r['rate_hz']:g} Hz, "
        f"{r['flight_window_s']:.0f} s all in OFFBOARD ==="
    )
    print(
        f"setpoint inter-arrival at the simulator (period {j['period_ms']:.0f} ms, {j['intervals']} intervals, "
        f"{j['vehicles']} vehicles):"
    )
    print(
        f"  per vehicle p50: median {j['per_vehicle_p50_ms']['median']:.1f} ms "
        f"(range {j['per_vehicle_p50_ms']['min']:.1f}-{j['per_vehicle_p50_ms']['max']:.1f}); "
        f"per vehicle p99: median {j['per_vehicle_p99_ms']['median']:.1f} ms, "
        f"worst {j['per_vehicle_p99_ms']['max']:.1f} ms"
    )
    print(
        f"  pooled: p1 {pooled['p1']:.1f}  p50 {pooled['p50']:.1f}  p99 {pooled['p99']:.1f}  "
        f"p99.9 {pooled['p99_9']:.1f}  max {pooled['max']:.1f} ms (std {pooled['std']:.1f} ms); "
        f"{100 * j['share_over_1_5_periods']:.2f} % over 1.5 periods, {j['gaps_over_offboard_loss']} gaps over "
        f"{OFFBOARD_LOSS_S:g} s; mean rate {j['mean_rate_hz']:.2f} Hz"
    )
    print(
        f"CPU (% of one core, mean over the flight / highest 1-s sample), planner nice {r['planner_nice']}, "
        f"{r['cores']} cores, load average {r['load_average_before'][0]:.2f} -> {r['load_average_after'][0]:.2f}:"
    )
    for label, c in r["cpu"].items():
        mean = "-" if c["cpu_mean_pct"] is None else f"{c['cpu_mean_pct']:.0f}"
        peak = "-" if c["cpu_peak_pct"] is None else f"{c['cpu_peak_pct']:.0f}"
        wait = "-" if c.get("runqueue_wait_pct") is None else f"{c['runqueue_wait_pct']:.0f}"
        print(
            f"  {label:10s} mean {mean:>4s} %  peak {peak:>4s} %  waiting for a CPU {wait:>4s} %  "
            f"rss {c['rss_max_mb']:.0f} MB"
        )
    print(f"  total      mean {r['cpu_total_pct']:.0f} %")
    for name, s in r["swarm_reports"].items():
        pt = "-" if s["plan_time_mean_ms"] is None else f"{s['plan_time_mean_ms']:.1f}/{s['plan_time_max_ms']:.1f}"
        rate = "-" if s["control_rate_hz"] is None else f"{s['control_rate_hz']:.2f}"
        send = "-" if s["setpoint_send_rate_hz_min"] is None else f"{s['setpoint_send_rate_hz_min']:.2f}"
        st = "-" if s["step_time_mean_ms"] is None else f"{s['step_time_mean_ms']:.1f}/{s['step_time_p99_ms']:.1f}"
        print(
            f"  swarm {name}: {s['outcome']}, {s['steps']} steps ({rate} Hz), plan time mean/max {pt} ms, "
            f"whole step mean/p99 {st} ms, lowest setpoint send rate {send} Hz, exit {s['exit_status']}"
        )
        lat = s["setpoint_latency_ms"]
        if lat:
            print(
                "    telemetry -> setpoint on the wire: "
                + "; ".join(
                    f"{label} p50 {lat[key]['p50']:.1f} p99 {lat[key]['p99']:.1f} max {lat[key]['max']:.1f} ms"
                    for key, label in (("from_telemetry", "from its receipt"), ("from_step", "from the step's start"))
                    if key in lat
                )
                + f" ({lat['from_step']['n']:.0f} setpoints)"
            )
    pooled_lat = r.get("setpoint_latency_pooled_ms")
    if pooled_lat:
        print(
            "telemetry -> setpoint, every swarm (medians of the swarms' p50, worst p99): "
            f"from receipt p50 {pooled_lat['from_telemetry_p50']:.1f} p99 {pooled_lat['from_telemetry_p99']:.1f} ms; "
            f"from the step's start p50 {pooled_lat['from_step_p50']:.1f} p99 {pooled_lat['from_step_p99']:.1f} ms"
        )
    gt = r["ground_truth"]
    print(
        f"ground truth (10 Hz samples, all in OFFBOARD): min clearance {gt['min_clearance_sampled_m']:.2f} m "
        f"at the samples, {gt['min_clearance_m']:.2f} m between them (radius 2 m, negative = overlap)"
    )
    sim = r["simulator"]
    if sim.get("physics_rate_hz") is not None:
        print(f"simulator: {sim['physics_rate_hz']:.2f} Hz physics, {sim['ticks_skipped']} ticks skipped")
    if r["error"]:
        print(f"error: {r['error']}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=30.0, help="planner-controlled flight (s)")
    p.add_argument("--swarms", type=int, default=4)
    p.add_argument("--per-swarm", type=int, default=25)
    p.add_argument("--rate-hz", type=float, default=10.0, help="control and setpoint rate")
    p.add_argument("--spacing-m", type=float, default=15.0, help="start grid spacing (m)")
    p.add_argument("--adsb-rate-hz", type=float, default=2.0, help="traffic reports per second per vehicle pair")
    p.add_argument("--adsb-range-m", type=float, default=2000.0)
    p.add_argument("--physics-rate-hz", type=float, default=50.0, help="the simulator's physics rate")
    p.add_argument("--safety-margin-m", type=float, default=0.5, help="fixed avoidance margin (m)")
    p.add_argument(
        "--auto-margin",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="margin from telemetry age (the mission's auto_margin)",
    )
    p.add_argument("--sample-s", type=float, default=1.0, help="CPU sampling period")
    p.add_argument(
        "--planner-nice",
        type=int,
        default=None,
        help="renice the planner processes (e.g. 5) to see how much jitter is CPU starvation",
    )
    p.add_argument("--json", type=Path, default=Path("fleet_scale.json"))
    p.add_argument("--keep", type=Path, default=None, help="keep the mission, logs and CSVs in this directory")
    args = p.parse_args()
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        work = args.keep
    else:
        work = Path(tempfile.mkdtemp(prefix="fleet-scale-"))
    try:
        result = run(args, work)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    print_report(result)
    args.json.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.json}")
    return 0 if result["error"] is None else 1


if __name__ == "__main__":
    sys.exit(main())
