"""Soak: a long `swarmcover demo --duration` flight with every process's memory and CPU sampled.

    python benchmarks/soak.py --duration 1800 --out out/soak          # the half-hour soak
    python benchmarks/soak.py --duration 120 --out out/soak2          # the CI-sized one

It writes a copy of the mission (the shipped geographic Example 2 by default, every vehicle on
free UDP ports on 127.0.0.1, a low altitude so takeoff and landing are short), runs
``python -m bridge.apps.cli demo MISSION --duration D`` and, every `--period-s`, samples with psutil
the demo supervisor and each of its descendants (the simulator, one planner per swarm): RSS
(MB) and CPU (% of one core over the last period). Output in `--out`:

- ``samples.csv``: ``t_s, pid, role, rss_mb, cpu_percent`` (role: ``demo``, ``sitl``,
  ``fly-<swarm>``);
- ``soak.json``: per role the least-squares RSS slope (MB/min) over the second half of the
  samples taken while the swarms were planning, the RSS at the start and end of that window and
  its maximum, mean and max CPU, the number of samples; the flight's own figures from the
  demo's summary (min clearance, collisions, planner steps, setpoint rate); and the verdict;
- ``demo/``: the demo's output (summary.json, logs, tlogs).

The verdict fails when any process's slope exceeds `--max-slope-mb-min` (default
`DEFAULT_MAX_SLOPE_MB_MIN`). Why the second half: the first minutes hold one-off growth
(imports, caches, numba, the first tessellations, socket buffers); a leak is what keeps growing
after that. Exit status: 0 pass, 1 fail (growth or a failed flight), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MISSION = ROOT / "configs" / "paper_example2_geo.yaml"
#: RSS growth that fails the soak, MB per minute over the second half of the planning window.
#: A Python process's RSS moves by a few MB as its allocator takes and returns arenas; over a
#: one-minute window that is well under 2 MB/min, while a leak of one setpoint-sized object per
#: message (20 Hz x 8 vehicles) would show as several MB/min.
DEFAULT_MAX_SLOPE_MB_MIN = 2.0
#: Sampling period, s.
DEFAULT_PERIOD_S = 1.0
MB = 1024.0 * 1024.0


@dataclass(frozen=True)
class Sample:
    """One process at one instant."""

    t_s: float
    """Seconds since the demo started."""
    pid: int
    role: str
    rss_mb: float
    cpu_percent: float
    """CPU over the last sampling period, % of one core."""


@dataclass(frozen=True)
class RoleFigures:
    """Memory and CPU of one process over the soak."""

    role: str
    samples: int
    slope_mb_min: float | None
    """Least-squares RSS slope over the second half of the planning window, MB/min."""
    rss_window_start_mb: float | None
    rss_window_end_mb: float | None
    rss_max_mb: float
    cpu_mean_percent: float
    cpu_max_percent: float


def role_of(cmdline: Sequence[str]) -> str:
    """Name a process of the demo from its command line."""
    args = list(cmdline)
    if "sitl" in args and "-m" in args:
        return "sitl"
    if "fly" in args and "--swarm" in args:
        return f"fly-{args[args.index('--swarm') + 1]}"
    if "demo" in args:
        return "demo"
    return "other"


def rss_slope_mb_min(t_s: np.ndarray, rss_mb: np.ndarray) -> float | None:
    """Least-squares slope of RSS against time, MB per minute (None with fewer than 3 samples)."""
    if len(t_s) < 3 or float(np.ptp(t_s)) <= 0.0:
        return None
    slope_mb_s = np.polyfit(np.asarray(t_s, dtype=float), np.asarray(rss_mb, dtype=float), 1)[0]
    return float(slope_mb_s * 60.0)


def second_half(t_s: np.ndarray, start_s: float, end_s: float) -> np.ndarray:
    """Mask of the samples in the second half of [start_s, end_s]."""
    middle_s = 0.5 * (start_s + end_s)
    return (t_s >= middle_s) & (t_s <= end_s)


def figures(samples: list[Sample], *, window_start_s: float, window_end_s: float) -> dict[str, RoleFigures]:
    """Per-role figures; the slope over the second half of [window_start_s, window_end_s]."""
    out: dict[str, RoleFigures] = {}
    for role in sorted({s.role for s in samples}):
        mine = [s for s in samples if s.role == role]
        t = np.array([s.t_s for s in mine])
        rss = np.array([s.rss_mb for s in mine])
        cpu = np.array([s.cpu_percent for s in mine])
        mask = second_half(t, window_start_s, window_end_s)
        slope = rss_slope_mb_min(t[mask], rss[mask])
        out[role] = RoleFigures(
            role=role,
            samples=len(mine),
            slope_mb_min=slope,
            rss_window_start_mb=float(rss[mask][0]) if mask.any() else None,
            rss_window_end_mb=float(rss[mask][-1]) if mask.any() else None,
            rss_max_mb=float(rss.max()),
            cpu_mean_percent=float(cpu.mean()),
            cpu_max_percent=float(cpu.max()),
        )
    return out


def write_mission(out: Path, source: Path, *, altitude_m: float) -> Path:
    """A copy of `source` with every vehicle on free 127.0.0.1 ports and the given altitude."""
    import shutil

    import yaml

    from bridge.apps.netports import free_udp_port_block

    data = yaml.safe_load(source.read_text(encoding="utf-8"))
    n = sum(len(s["vehicles"]) for s in data["swarms"])
    base = free_udp_port_block(n)
    i = 0
    for swarm in data["swarms"]:
        swarm["altitude_m"] = altitude_m
        for vehicle in swarm["vehicles"]:
            vehicle["url"] = f"udpin:127.0.0.1:{base + i}"
            i += 1
    area_file = data["area"].get("file")
    if area_file:
        (out / area_file).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(source.parent / area_file, out / area_file)
    path = out / "mission.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def planning_window(demo_out: Path, t0_wall_s: float) -> tuple[float, float] | None:
    """(first, last) second since the demo started in which any planner status said "flying"."""
    first = last = None
    for log in sorted((demo_out / "logs").glob("fly-*.log")):
        for line in log.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if rec.get("status", {}).get("phase") == "flying":
                t = float(rec["t"]) - t0_wall_s
                first = t if first is None else min(first, t)
                last = t if last is None else max(last, t)
    return None if first is None or last is None else (first, last)


def run_soak(
    *,
    duration_s: float,
    out: Path,
    mission: Path = DEFAULT_MISSION,
    period_s: float = DEFAULT_PERIOD_S,
    max_slope_mb_min: float = DEFAULT_MAX_SLOPE_MB_MIN,
    altitude_m: float = 5.0,
) -> dict[str, Any]:
    """Fly the soak and sample it; returns what `soak.json` holds (also written)."""
    import psutil

    out.mkdir(parents=True, exist_ok=True)
    mission_copy = write_mission(out, mission, altitude_m=altitude_m)
    demo_out = out / "demo"
    t0_wall_s = time.time()
    t0_s = time.monotonic()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bridge.apps.cli",
            "demo",
            str(mission_copy),
            "--out",
            str(demo_out),
            "--no-live",
            "--duration",
            str(duration_s),
            "--timeout",
            str(duration_s + 180.0),
            "--log-level",
            "INFO",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        cwd=ROOT,
    )
    console: list[bytes] = []
    import threading

    pump = threading.Thread(target=lambda: console.extend(proc.stdout or []), daemon=True)
    pump.start()
    samples: list[Sample] = []
    tracked: dict[int, psutil.Process] = {}
    root = psutil.Process(proc.pid)
    next_s = time.monotonic()
    while proc.poll() is None:
        try:
            family = [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            break
        now_s = time.monotonic() - t0_s
        for p in family:
            if p.pid not in tracked:
                tracked[p.pid] = p
                try:
                    p.cpu_percent(None)  # the first call only starts the measurement
                except psutil.Error:
                    pass
                continue
            p = tracked[p.pid]  # the object whose previous cpu_percent call starts this period
            try:
                with p.oneshot():
                    cmdline = p.cmdline()
                    if p.status() == psutil.STATUS_ZOMBIE or not cmdline:
                        continue  # exited, not yet reaped: no command line to name it by, no memory
                    samples.append(
                        Sample(
                            t_s=now_s,
                            pid=p.pid,
                            role=role_of(cmdline),
                            rss_mb=p.memory_info().rss / MB,
                            cpu_percent=p.cpu_percent(None),
                        )
                    )
            except psutil.Error:
                continue  # it exited between the listing and the reading
        next_s += period_s
        time.sleep(max(0.0, next_s - time.monotonic()))
    proc.wait()
    pump.join(timeout=5)

    with (out / "samples.csv").open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t_s", "pid", "role", "rss_mb", "cpu_percent"])
        for s in samples:
            writer.writerow([f"{s.t_s:.2f}", s.pid, s.role, f"{s.rss_mb:.3f}", f"{s.cpu_percent:.1f}"])

    window = planning_window(demo_out, t0_wall_s)  # log times are wall clock; samples count from t0
    if window is None:
        window = (0.0, max((s.t_s for s in samples), default=0.0))
    per_role = figures(samples, window_start_s=window[0], window_end_s=window[1])
    summary_path = demo_out / "summary.json"
    flight: dict[str, Any] = {"exit_status": proc.returncode}
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        whole = summary.get("whole_recording", {})
        flight.update(
            {
                "min_clearance_m": whole.get("min_clearance_m"),
                "boundary_violations": whole.get("boundary_violations"),
                "all_disarmed_at_end": whole.get("all_disarmed_at_end"),
                "collisions": summary.get("collisions"),
                "planner_steps": {k: r.get("steps") for k, r in summary.get("swarm_reports", {}).items()},
                "lowest_setpoint_rate_hz": min(
                    (
                        min(r["setpoint_rate_hz"].values())
                        for r in summary.get("swarm_reports", {}).values()
                        if r.get("setpoint_rate_hz")
                    ),
                    default=None,
                ),
                "plan_time_mean_ms": {
                    k: r.get("plan_time_mean_ms") for k, r in summary.get("swarm_reports", {}).items()
                },
            }
        )
    growing = [f.role for f in per_role.values() if f.slope_mb_min is not None and f.slope_mb_min > max_slope_mb_min]
    roles_seen = set(per_role)
    expected = {"demo", "sitl"}
    problems = []
    if growing:
        problems.append(f"memory grows in {', '.join(growing)}")
    if proc.returncode != 0:
        problems.append(f"demo exited with status {proc.returncode}")
    if not expected <= roles_seen or not any(r.startswith("fly-") for r in roles_seen):
        problems.append(f"processes missing from the samples (seen: {', '.join(sorted(roles_seen))})")
    result = {
        "duration_s": duration_s,
        "period_s": period_s,
        "max_slope_mb_min": max_slope_mb_min,
        "planning_window_s": list(window),
        "slope_window_s": [0.5 * (window[0] + window[1]), window[1]],
        "roles": {k: asdict(v) for k, v in per_role.items()},
        "flight": flight,
        "passed": not problems,
        "problems": problems,
        "console_tail": b"".join(console).decode("utf-8", "replace")[-3000:],
    }
    (out / "soak.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=1800.0, help="planning time of the flight, s")
    parser.add_argument("--out", type=Path, default=Path("out/soak"))
    parser.add_argument("--mission", type=Path, default=DEFAULT_MISSION)
    parser.add_argument("--period-s", type=float, default=DEFAULT_PERIOD_S, help="sampling period, s")
    parser.add_argument("--max-slope-mb-min", type=float, default=DEFAULT_MAX_SLOPE_MB_MIN)
    parser.add_argument("--altitude-m", type=float, default=5.0)
    args = parser.parse_args(argv)
    if args.duration <= 0 or args.period_s <= 0:
        print("error: --duration and --period-s must be > 0", file=sys.stderr)
        return 2
    if not args.mission.exists():
        print(f"error: --mission: {args.mission} not found", file=sys.stderr)
        return 2
    result = run_soak(
        duration_s=args.duration,
        out=args.out,
        mission=args.mission,
        period_s=args.period_s,
        max_slope_mb_min=args.max_slope_mb_min,
        altitude_m=args.altitude_m,
    )
    print(
        f"soak of {args.duration:.0f} s: planning window {result['planning_window_s'][0]:.0f}-"
        f"{result['planning_window_s'][1]:.0f} s, slope over "
        f"{result['slope_window_s'][0]:.0f}-{result['slope_window_s'][1]:.0f} s"
    )
    for role, f in result["roles"].items():
        slope = "-" if f["slope_mb_min"] is None else f"{f['slope_mb_min']:+.3f}"
        print(
            f"  {role:10s} RSS max {f['rss_max_mb']:7.1f} MB, slope {slope} MB/min, "
            f"CPU mean {f['cpu_mean_percent']:5.1f} % (max {f['cpu_max_percent']:5.1f} %)"
        )
    print(f"  flight: {json.dumps(result['flight'])}")
    print("PASS" if result["passed"] else "FAIL: " + "; ".join(result["problems"]))
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
