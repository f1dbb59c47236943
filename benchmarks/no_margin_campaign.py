"""The two-swarm mission without any configured margin, flown again and again.

    python benchmarks/no_margin_campaign.py --runs 10 --autopilot builtin --out out/no_margin
    python benchmarks/no_margin_campaign.py --runs 3 --autopilot px4 --out out/no_margin_px4
    python benchmarks/no_margin_campaign.py --runs 1 --pos-noise 1.0 --out out/noise_1m
    python benchmarks/no_margin_campaign.py --runs 4 --margins off --out out/no_margin_before

The mission is the shipped Example 2 geo (two swarms of four, r 2 m, 3 m/s) with every
`safety_margin_m` and `auto_margin` removed: the margins it flies with are the ones the flight
derives by default (the filters' measured noise, the link latency, the speed x response time
of the vehicles). ``--margins off`` flies it as before measured margins (no measured margin, no
speed margin). ``--pos-noise SIGMA`` adds that much GPS noise (1 sigma per axis) to every
built-in vehicle's reported position. Each run is ``swarmcover demo``; the table is printed from
the runs' summary.json files (ground-truth clearance against the mission's clearance floor,
contacts, time to converge, the largest margin used). Nothing is cached.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
MISSION = REPO / "configs" / "paper_example2_geo.yaml"


def mission_file(out: Path, *, margins: str, pos_noise_m: float) -> Path:
    data = yaml.safe_load(MISSION.read_text(encoding="utf-8"))
    for swarm in data["swarms"]:
        swarm.pop("safety_margin_m", None)
        swarm.pop("auto_margin", None)
    control = data.setdefault("control", {})
    if margins == "off":
        control["measured_margin"] = False
        control["tracking_margin_time_s"] = 0.0
    if pos_noise_m > 0.0:
        sitl = data.setdefault("sitl", {})
        sitl.setdefault("faults", {})["pos_noise_m"] = pos_noise_m
    # The area file (if any) stays where the shipped mission found it.
    area = data.get("area", {})
    if isinstance(area, dict) and "file" in area:
        area["file"] = str((MISSION.parent / area["file"]).resolve())
    out.mkdir(parents=True, exist_ok=True)
    path = out / "mission.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def fly(mission: Path, autopilot: str, out: Path) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "bridge.apps.cli",
        "demo",
        str(mission),
        "--autopilot",
        autopilot,
        "--out",
        str(out),
        "--no-live",
        "--timeout",
        "900",
    ]
    # The demo (and its simulator or autopilots) ends with this script (PR_SET_PDEATHSIG).
    from bridge.procs import popen_child

    child = popen_child(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = child.communicate()
    proc = subprocess.CompletedProcess(cmd, child.returncode, stdout, stderr)
    (out / "stdout.txt").write_text(proc.stdout + proc.stderr)
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    summary["exit_code"] = proc.returncode
    return summary


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--autopilot", default="builtin", choices=("builtin", "px4"))
    ap.add_argument("--margins", default="default", choices=("default", "off"))
    ap.add_argument("--pos-noise", type=float, default=0.0, help="GPS noise sigma (m), built-in only")
    ap.add_argument("--out", type=Path, default=REPO / "out" / "no_margin")
    args = ap.parse_args()
    mission = mission_file(args.out, margins=args.margins, pos_noise_m=args.pos_noise)
    sys.path.insert(0, str(REPO))
    from bridge.mission import load_and_resolve
    from planner.algorithm import clearance_floor_m

    plan = load_and_resolve(mission)
    floor = clearance_floor_m(plan.swarm_params, plan.avoidance)
    print(f"mission {mission} on {args.autopilot}, margins {args.margins}, pos noise {args.pos_noise} m")
    print(
        "| run | exit | min clearance planner / whole (m) | contacts (3-D samples) | converged after (s) "
        "| largest margin (m) | filter sigma max (m) | latency (ms) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    worst = float("inf")
    contacts_total = 0
    for k in range(args.runs):
        s = fly(mission, args.autopilot, args.out / f"run{k:02d}")
        reps = s.get("swarm_reports", {}).values()
        whole = s.get("whole_recording", {})
        conv = [r.get("converged_after_s") for r in reps]
        conv_txt = "no" if not conv or None in conv else f"{max(conv):.1f}"
        margin = max((r.get("margin_max_m") or 0.0 for r in reps), default=float("nan"))
        sigma = max((r.get("filter_sigma_max_m") or 0.0 for r in reps), default=float("nan"))
        lat = max((r.get("link_latency_s") or 0.0 for r in reps), default=float("nan"))
        mc, wc = s.get("min_clearance_m"), whole.get("min_clearance_m")
        c3 = whole.get("contacts_3d", "-")
        contacts_total += int(c3) if isinstance(c3, int) else 0
        worst = min(worst, mc if mc is not None else float("inf"))
        print(
            f"| {k} | {s['exit_code']} | {mc if mc is None else f'{mc:.3f}'} / "
            f"{wc if wc is None else f'{wc:.3f}'} | {c3} | {conv_txt} | {margin:.2f} | {sigma:.2f} | "
            f"{lat * 1000:.1f} |",
            flush=True,
        )
    print(
        f"\nworst ground-truth clearance of the planner part: {worst:.3f} m; clearance floor "
        f"{floor:.3f} m; contact samples in all: {contacts_total}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
