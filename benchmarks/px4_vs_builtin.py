"""The same missions flown on the built-in simulator and on real PX4 SITL, side by side.

    python benchmarks/px4_vs_builtin.py --out out/px4_vs_builtin [MISSION ...]

Runs ``swarmcover demo MISSION --autopilot builtin`` and ``--autopilot px4`` one after the other
(default missions: the shipped Example 2 and the three-swarm .plan area) and prints a markdown
table from each run's summary.json: ground-truth minimum clearance (planner part and whole
flight), contacts, seconds and planner steps to convergence, final positions against the other
backend and against offline simulate, velocity tracking error (commanded vs achieved, from the
planners' telemetry), final coverage cost against the other backend, and CPU of each kind of
process. Every figure comes from the runs it starts; nothing is cached.

``--builtin-velocity-estimate SIGMA:TAU`` flies the built-in simulator with PX4's velocity-estimate
error on every vehicle (`faults.vel_estimate_error_m_s` / `vel_estimate_tau_s`, docs/SITL.md;
PX4 SIH's fit: 0.25:2.5), written into a copy of the mission beside that run's output.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DEFAULT_MISSIONS = ("configs/paper_example2_geo.yaml", "configs/plan_abraham_3swarms.yaml")


def fly(mission: str, autopilot: str, out: Path) -> dict:
    """One demo run; returns its summary."""
    cmd = [
        sys.executable,
        "-m",
        "bridge.apps.cli",
        "demo",
        mission,
        "--autopilot",
        autopilot,
        "--out",
        str(out),
        "--no-live",
        "--timeout",
        "600",
    ]
    # The demo (and its simulator or autopilots) ends with this script (PR_SET_PDEATHSIG).
    from bridge.procs import popen_child

    child = popen_child(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = child.communicate()
    proc = subprocess.CompletedProcess(cmd, child.returncode, stdout, stderr)
    (out / "stdout.txt").write_text(proc.stdout + proc.stderr)
    summary = json.loads((out / "summary.json").read_text())
    summary["exit_code"] = proc.returncode
    return summary


def with_velocity_estimate(mission: str, sigma_m_s: float, tau_s: float, out: Path) -> str:
    """A copy of `mission` in `out` with the velocity-estimate error on every vehicle (its area
    file copied along), for the built-in run."""
    src = REPO / mission
    data = yaml.safe_load(src.read_text(encoding="utf-8"))
    for swarm in data["swarms"]:
        for vehicle in swarm["vehicles"]:
            faults = vehicle.setdefault("faults", {})
            faults.update(vel_estimate_error_m_s=sigma_m_s, vel_estimate_tau_s=tau_s)
    out.mkdir(parents=True, exist_ok=True)
    area_file = data["area"].get("file")
    if area_file:
        (out / area_file).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src.parent / area_file, out / area_file)
    path = out / "mission.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return str(path)


def _total_cost(summary: dict) -> float | None:
    cost = summary.get("agreement_with_simulate", {}).get("total_final_cost", {})
    return cost.get("flown")


def row(mission: str, autopilot: str, s: dict, other: dict | None) -> str:
    reps = s.get("swarm_reports", {})
    conv_s = [r.get("converged_after_s") for r in reps.values()]
    steps = [r.get("steps", 0) for r in reps.values()]
    track = [r.get("tracking_error_m_s") or {} for r in reps.values()]
    med = max((t.get("median", 0.0) for t in track), default=float("nan"))
    p95 = max((t.get("p95", 0.0) for t in track), default=float("nan"))
    cpu = s.get("cpu", {})
    px4 = [v["cpu_percent_of_one_core"] for k, v in cpu.items() if k.startswith("px4")]
    sim = [v["cpu_percent_of_one_core"] for k, v in cpu.items() if k.startswith("built-in")]
    planners = [v["cpu_percent_of_one_core"] for k, v in cpu.items() if k.startswith("planner")]
    vehicles = f"{np.mean(px4):.1f} % each x {len(px4)}" if px4 else (f"{sim[0]:.1f} % (one process)" if sim else "-")
    diff = "-"
    cost_vs = "-"
    if other is not None and _total_cost(s) and _total_cost(other):
        cost_vs = f"{(_total_cost(s) / _total_cost(other) - 1.0) * 100.0:+.2f} %"
    if other is not None:
        a = _finals(s)
        b = _finals(other)
        common = sorted(set(a) & set(b))
        if common:
            d = [float(np.linalg.norm(np.array(a[k]) - np.array(b[k]))) for k in common]
            diff = f"{max(d):.2f} (mean {np.mean(d):.2f})"
    agree = s.get("agreement_with_simulate", {}).get("final_position_error_m", {})
    conv = "no" if not all(c is not None for c in conv_s) else f"{max(conv_s):.1f} s / {max(steps)} steps"
    whole = s.get("whole_recording", {})
    return (
        f"| {Path(mission).stem} | {autopilot} | {s.get('min_clearance_m', float('nan')):.3f} | "
        f"{whole.get('min_clearance_m', float('nan')):.3f} | {s.get('collisions', '-')} "
        f"({whole.get('contacts_3d', '-')} within {whole.get('vertical_separation_m', '-')} m vertically) | "
        f"{s.get('boundary_violations', '-')} | {conv} | {diff} | "
        f"{agree.get('max', float('nan')):.2f} | {cost_vs} | {med:.2f} / {p95:.2f} | {vehicles} | "
        f"{np.mean(planners):.1f} % | {s.get('wall_time_s', 0):.0f} s |"
    )


def _finals(summary: dict) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for rep in summary.get("swarm_reports", {}).values():
        out.update(rep.get("final_positions_enu_m", {}))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("missions", nargs="*", default=list(DEFAULT_MISSIONS))
    parser.add_argument("--out", type=Path, default=Path("out/px4_vs_builtin"))
    parser.add_argument(
        "--builtin-velocity-estimate",
        metavar="SIGMA:TAU",
        default=None,
        help="fly the built-in simulator with this velocity-estimate error (m/s:s), e.g. 0.25:2.5",
    )
    args = parser.parse_args()
    estimate = None
    if args.builtin_velocity_estimate:
        try:
            sigma_text, tau_text = args.builtin_velocity_estimate.split(":")
            estimate = (float(sigma_text), float(tau_text))
        except ValueError:
            parser.error("--builtin-velocity-estimate: SIGMA:TAU, two numbers, e.g. 0.25:2.5")
    lines = [
        "| mission | autopilot | min clearance, OFFBOARD (m) | min clearance, whole flight (m) | contacts | "
        "boundary violations | converged after | final positions vs other backend (m) | "
        "vs offline simulate (m) | final coverage cost vs other backend | tracking error median / p95 (m/s) | "
        "CPU per vehicle process | CPU per planner | wall |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for mission in args.missions:
        base = args.out / Path(mission).stem
        builtin_mission = mission if estimate is None else with_velocity_estimate(mission, *estimate, base / "mission")
        runs = {"builtin": fly(builtin_mission, "builtin", base / "builtin"), "px4": fly(mission, "px4", base / "px4")}
        lines.append(row(mission, "builtin", runs["builtin"], runs["px4"]))
        lines.append(row(mission, "px4", runs["px4"], runs["builtin"]))
        print("\n".join(lines[-2:]), flush=True)
    table = "\n".join(lines)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
