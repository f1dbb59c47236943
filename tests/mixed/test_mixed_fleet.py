"""One swarm on real PX4, the other on real ArduCopter, flown end to end by `swarmcover demo
--autopilot S1=px4,S2=ardupilot`: the planners pick each vehicle's strategy from its heartbeat
(OFFBOARD on PX4, GUIDED on ArduCopter), and each swarm knows the other only from the ADS-B
reports its own autopilots relay, which cross from one backend to the other."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.ardupilot.test_ardupilot_flights import example2_on_free_ports, max_boundary_excess_m

pytestmark = pytest.mark.long

REPO = Path(__file__).resolve().parents[2]


def test_example2_with_one_swarm_on_px4_and_one_on_arducopter(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    mission = example2_on_free_ports(tmp_path)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bridge.apps.cli",
            "demo",
            str(mission),
            "--autopilot",
            "S1=px4,S2=ardupilot",
            "--out",
            str(out),
            "--no-live",
            "--timeout",
            "300",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=420,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"], summary["swarm_reports"]
    assert summary["collisions"] == 0
    whole = summary["whole_recording"]
    assert whole["min_clearance_m"] > 0.0, whole
    assert whole["contacts_3d"] == 0, whole
    assert whole["all_disarmed_at_end"], whole["final_modes"]
    assert whole["boundary_violations"] == 0 and max_boundary_excess_m(summary, out, mission) <= 0.0
    for name, rep in summary["swarm_reports"].items():
        # Each planner heard the other swarm's four vehicles, relayed by its own autopilots.
        assert rep["tracks_seen"] >= 4, (name, rep["tracks_seen"], rep["traffic_reports"])
    events = {name: " ".join(link["events"]) for name, link in summary["links"].items()}
    assert all("GUID_TIMEOUT" in events[f"S2-{i}"] for i in range(4)), events  # ArduCopter's strategy
    assert not any("GUID_TIMEOUT" in events[f"S1-{i}"] for i in range(4)), events  # PX4's
    assert sum(1 for k in summary["cpu"] if k.startswith("px4")) == 4
    assert sum(1 for k in summary["cpu"] if k.startswith("arducopter")) == 4
