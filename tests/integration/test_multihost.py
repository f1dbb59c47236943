"""One host per swarm: the shipped Example 2 flown by two independent `fly --swarm` processes, each
on its own "host", against the built-in simulator on a third (docs/MULTIHOST.md).

Linux routes all of 127.0.0.0/8 on `lo`, so distinct loopback addresses stand in for the hosts:
the simulator on 127.0.0.1, S1's planner bound on 127.0.0.2, S2's on 127.0.0.3. Each host has its
own copy of the mission naming its own bind address for its own swarm (`udpin:127.0.0.2:PORT`;
the other swarm's URLs are left as they were: a planner opens only its own swarm's links); the
simulator's host has the plain copy and is told where each swarm's planner is
(`swarmcover sitl MISSION --planner-host S1=127.0.0.2,S2=127.0.0.3`). Every process runs in its
own session and process group, nothing supervises the planners, and nothing passes between them:
each learns the other swarm from the ADS-B reports its own vehicles relay.

Checked: each planner's sockets are bound on its own address only; both swarms converge with 0
contacts and 0 boundary violations on the simulator's ground truth, every vehicle lands and
disarms; and the result agrees with `swarmcover demo` of the same mission (all on 127.0.0.1,
supervised) within the spread two real-time runs have anyway (`COST_TOL_RELATIVE`,
`CENTROID_TOL_M`). Every process ends with the test.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
import psutil
import pytest
import yaml

from bridge.apps.flown import agreement_with_simulate, contacts_3d, offboard_window, read_ground_truth, truth_result
from bridge.mission import load_and_resolve
from bridge.procs import popen_child, stop_child
from tests.integration.test_fly_mission_files import mission_variant, swarmcover, vehicle_count, wait_for_truth

pytestmark = [pytest.mark.long, pytest.mark.timeout(600)]

REPO = Path(__file__).resolve().parents[2]
#: The stand-in hosts: the simulator's and one per swarm's planner (all on `lo`).
SIM_HOST = "127.0.0.1"
PLANNER_HOSTS = {"S1": "127.0.0.2", "S2": "127.0.0.3"}
#: Flown one host per swarm against flown by `demo`: the total final coverage cost. Neither run is
#: bit-identical to the other (or to itself): the planners step on wall-clock ticks, telemetry and
#: ADS-B arrive with real-time jitter, and Example 2's competing pairs have several equilibria,
#: so which one a swarm settles in depends on that jitter. The cost of those equilibria agrees
#: within half a percent (the demo against offline `simulate`: 0.40-0.43 %, README), so 2 % is
#: the bound `tests/integration/test_demo_example2.py` keeps against offline.
COST_TOL_RELATIVE = 0.02
#: A swarm's mean final position, multi-host against demo: at a Lloyd equilibrium it is the area's
#: centroid whichever equilibrium was found (test_demo_example2.CENTROID_TOL_M, measured 0.9-2.7 m
#: against offline). Vehicle by vehicle the equilibria part by up to 17 m, so positions are
#: reported, not bounded.
CENTROID_TOL_M = 6.0
FLIGHT_TIMEOUT_S = 240.0


def host_copy(sim_mission: Path, folder: Path, swarm: str, address: str) -> Path:
    """The mission as the host of `swarm` holds it: its own vehicles' URLs bound on `address`."""
    data = yaml.safe_load(sim_mission.read_text(encoding="utf-8"))
    for entry in data["swarms"]:
        if entry["name"] == swarm:
            for vehicle in entry["vehicles"]:
                port = vehicle["url"].rsplit(":", 1)[1]
                vehicle["url"] = f"udpin:{address}:{port}"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "mission.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def start(cmd: list[str], log: IO[bytes]) -> subprocess.Popen[bytes]:
    """A process as another host would run it: its own session and process group (a signal to
    one reaches no other), ending with this test if the test dies (`bridge.procs.popen_child`)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return popen_child(
        [sys.executable, "-m", "bridge.apps.cli", *cmd],
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        cwd=REPO,
        env=env,
        start_new_session=True,
    )


def wait_for_line(path: Path, text: str, proc: subprocess.Popen[bytes], *, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in path.read_text(encoding="utf-8", errors="replace"):
            return
        assert proc.poll() is None, path.read_text(encoding="utf-8", errors="replace")[-3000:]
        time.sleep(0.2)
    raise AssertionError(f"no {text!r} in {path} within {timeout_s} s")


def bound_addresses(proc: subprocess.Popen[bytes]) -> set[str]:
    """The local IPv4 addresses of the UDP sockets a process holds."""
    return {c.laddr.ip for c in psutil.Process(proc.pid).net_connections(kind="udp4") if c.laddr}


def score(plan: Any, truth_csv: Path) -> dict[str, Any]:
    """Ground-truth figures of a flight, as the demo computes them (`bridge.apps.flown`)."""
    truth = read_ground_truth(truth_csv, plan)
    flown = truth_result(plan, truth, offboard_window(truth), converged=True)
    radii = np.array([s.params.radius_m for s in plan.swarms for _ in s.vehicles])
    summary = flown.summary()
    return {
        "final_enu_m": flown.positions_enu_m[-1],
        "swarm_of": flown.swarm_of,
        "cost": float(flown.cost_history[-1].sum()),
        "min_clearance_m": summary["min_clearance_m"],
        "collisions": summary["collisions"],
        "boundary_violations": summary["boundary_violations"],
        "contacts_3d": contacts_3d(truth["pos_enu_m"], radii)["contacts_3d"],
        "all_disarmed_at_end": bool(not truth["armed"][-1].any()),
        "offline": agreement_with_simulate(plan, flown),
    }


def fly_one_host_per_swarm(tmp_path: Path, base: int) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Simulator + one independent `fly --swarm` per stand-in host; returns (score, reports)."""
    (tmp_path / "sim-host").mkdir(parents=True)
    sim_mission = mission_variant(tmp_path / "sim-host", base)
    copies = {s: host_copy(sim_mission, tmp_path / f"host-{s}", s, a) for s, a in PLANNER_HOSTS.items()}
    truth = tmp_path / "sim-host" / "truth.csv"
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs: dict[str, IO[bytes]] = {}
    children: list[psutil.Process] = []
    try:
        logs["sim"] = (tmp_path / "sim-host" / "sitl.log").open("wb")
        hosts = ",".join(f"{s}={a}" for s, a in PLANNER_HOSTS.items())
        procs["sim"] = start(
            ["sitl", str(sim_mission), "--ground-truth", str(truth), "--planner-host", hosts], logs["sim"]
        )
        wait_for_line(tmp_path / "sim-host" / "sitl.log", "sitl: ready", procs["sim"], timeout_s=30)
        for swarm, mission in copies.items():
            folder = mission.parent
            logs[swarm] = (folder / "fly.log").open("wb")
            procs[swarm] = start(
                [
                    "fly",
                    str(mission),
                    "--swarm",
                    swarm,
                    "--land-at-end",
                    "--no-live",
                    "--report",
                    str(folder / "report.json"),
                    "--log-level",
                    "WARNING",
                ],
                logs[swarm],
            )
        wait_for_truth(
            truth,
            lambda rows: len(rows) == vehicle_count() and all(r["mode"] == "OFFBOARD" for r in rows.values()),
            timeout_s=90,
            what="every vehicle in OFFBOARD",
        )
        # Each planner holds sockets on its own host's address and nowhere else.
        for swarm, address in PLANNER_HOSTS.items():
            assert bound_addresses(procs[swarm]) == {address}, (swarm, bound_addresses(procs[swarm]))
        children = [c for p in procs.values() for c in psutil.Process(p.pid).children(recursive=True)]
        deadline = time.monotonic() + FLIGHT_TIMEOUT_S
        for swarm in PLANNER_HOSTS:
            code = procs[swarm].wait(timeout=max(1.0, deadline - time.monotonic()))
            log = (copies[swarm].parent / "fly.log").read_text(encoding="utf-8", errors="replace")
            assert code == 0, log[-3000:]
            assert "Traceback" not in log, log[-3000:]
        wait_for_truth(
            truth,
            lambda rows: all(r["armed"] == "0" for r in rows.values()),
            timeout_s=60,
            what="every vehicle landed and disarmed",
        )
    finally:
        for name in ("S1", "S2", "sim"):  # planners first: they hold their vehicles as they stop
            if name in procs:
                stop_child(procs[name], name=name, signals=(signal.SIGINT, signal.SIGTERM, signal.SIGKILL))
        _, alive = psutil.wait_procs(children, timeout=10)
        for log in logs.values():
            log.close()
    assert not alive, [c.cmdline() for c in alive]
    assert all(p.returncode is not None for p in procs.values())
    sitl_log = (tmp_path / "sim-host" / "sitl.log").read_text(encoding="utf-8")
    for swarm, address in PLANNER_HOSTS.items():
        assert sitl_log.count(f"sends_to=udp:{address}:") == 4, sitl_log[:3000]
    reports = {s: json.loads((m.parent / "report.json").read_text()) for s, m in copies.items()}
    return score(load_and_resolve(copies["S1"]), truth), reports


def test_one_host_per_swarm_flies_example2_as_the_demo_does(tmp_path: Path, free_udp_base_port) -> None:
    n = vehicle_count()
    t0 = time.monotonic()
    multi, reports = fly_one_host_per_swarm(tmp_path / "multihost", free_udp_base_port(n))
    multi_s = time.monotonic() - t0
    for swarm, report in reports.items():
        assert report["converged"] and report["outcome"] == "converged", (swarm, report["outcome"])
        assert report["error"] is None
        # It knew the other swarm's 4 vehicles only from the ADS-B reports its own vehicles relayed.
        assert report["tracks_seen"] == 4, (swarm, report["tracks_seen"])
        assert len(report["traffic_reports"]) == 4 and min(report["traffic_reports"].values()) > 100
        assert min(report["setpoint_rate_hz"].values()) > 9.0
    assert multi["collisions"] == 0 and multi["min_clearance_m"] >= 0.0
    assert multi["contacts_3d"] == 0
    assert multi["boundary_violations"] == 0
    assert multi["all_disarmed_at_end"]

    # The same mission flown by `swarmcover demo`: simulator and both planners on 127.0.0.1.
    (tmp_path / "demo").mkdir()
    demo_mission = mission_variant(tmp_path / "demo", free_udp_base_port(n))
    out = tmp_path / "demo" / "out"
    t0 = time.monotonic()
    result = swarmcover("demo", str(demo_mission), "--out", str(out), "--no-live", "--timeout", "240", timeout_s=330)
    demo_s = time.monotonic() - t0
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] and summary["collisions"] == 0
    demo = score(load_and_resolve(demo_mission), out / "truth.csv")

    cost_diff = abs(multi["cost"] - demo["cost"]) / demo["cost"]
    centroid_m = {
        name: float(
            np.linalg.norm(
                multi["final_enu_m"][multi["swarm_of"] == k].mean(axis=0)
                - demo["final_enu_m"][demo["swarm_of"] == k].mean(axis=0)
            )
        )
        for k, name in enumerate(PLANNER_HOSTS)
    }
    moved_m = np.linalg.norm(multi["final_enu_m"] - demo["final_enu_m"], axis=1)
    figures = {
        "multihost_s": round(multi_s, 1),
        "demo_s": round(demo_s, 1),
        "cost": {"multihost": multi["cost"], "demo": demo["cost"], "relative_difference": cost_diff},
        "cost_vs_offline": {
            "multihost": multi["offline"]["total_final_cost"]["relative_difference"],
            "demo": demo["offline"]["total_final_cost"]["relative_difference"],
        },
        "swarm_centroid_difference_m": centroid_m,
        "final_position_difference_m": {"max": float(moved_m.max()), "mean": float(moved_m.mean())},
        "min_clearance_m": {"multihost": multi["min_clearance_m"], "demo": demo["min_clearance_m"]},
        "converged_after_s": {s: r.get("converged_after_s") for s, r in reports.items()},
        "steps": {s: r.get("steps") for s, r in reports.items()},
        "tracks_seen": {s: r.get("tracks_seen") for s, r in reports.items()},
        "lowest_setpoint_rate_hz": {s: min(r["setpoint_rate_hz"].values()) for s, r in reports.items()},
    }
    print("multihost figures:", json.dumps(figures, indent=2))
    (tmp_path / "figures.json").write_text(json.dumps(figures, indent=2), encoding="utf-8")
    assert cost_diff < COST_TOL_RELATIVE, figures
    assert max(centroid_m.values()) < CENTROID_TOL_M, figures
