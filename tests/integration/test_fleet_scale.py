"""The receive-side setpoint log the fleet-scale benchmark measures jitter with, and (slow) the
benchmark itself on a small fleet, end to end over UDP on 127.0.0.1.
"""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.geodesy import GeodeticPoint
from sitl.manifest import manifest_for_count
from sitl.simulator import SETPOINT_LOG_HEADER, SimulatorHandle

ROOT = Path(__file__).resolve().parents[2]
HOME = GeodeticPoint(47.397742, 8.545594, 488.0)
#: PX4 type_mask for a velocity-only setpoint (ignore position, acceleration, yaw rate).
VELOCITY_ONLY_MASK = 0b0000_1101_1100_0111


def _send_setpoints(
    sock: socket.socket, addr: tuple[str, int], *, count: int, period_s: float, target_system: int
) -> float:
    """Send `count` velocity setpoints (and a heartbeat each) to `addr`; returns the time spent."""
    mav = mavlink2.MAVLink(None, 255, 190)
    t0 = time.monotonic()
    for k in range(count):
        hb = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        sp = mav.set_position_target_local_ned_encode(
            k * 100,
            target_system,
            1,
            mavlink2.MAV_FRAME_LOCAL_NED,
            VELOCITY_ONLY_MASK,
            0,
            0,
            0,
            1.0,
            0.0,
            0.0,
            0,
            0,
            0,
            0,
            0,
        )
        sock.sendto(hb.pack(mav) + sp.pack(mav), addr)
        time.sleep(period_s)
    return time.monotonic() - t0


def test_simulator_logs_every_setpoint_it_reads_with_its_read_times(
    tmp_path: Path,
    free_udp_base_port: Callable[[int], int],
) -> None:
    base = free_udp_base_port(2)
    log = tmp_path / "setpoints.csv"
    manifest = replace(manifest_for_count(2, HOME, base_port=base), gcs_port=None, setpoint_log_csv=str(log))
    count, period_s = 12, 0.02
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
        client.bind(("127.0.0.1", base))  # vehicle 1 streams here; we send from the same socket
        with SimulatorHandle(manifest) as sim:
            spent_s = _send_setpoints(
                client, ("127.0.0.1", sim.bound_port(1)), count=count, period_s=period_s, target_system=1
            )
            deadline = time.monotonic() + 5.0
            while sim.vehicle(1).events.setpoints < count and time.monotonic() < deadline:
                time.sleep(0.02)
            assert sim.vehicle(1).events.setpoints == count
    with log.open(newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        assert tuple(next(reader)) == SETPOINT_LOG_HEADER
        rows = list(reader)
    # One row per setpoint, for the vehicle whose socket read it; heartbeats are not logged.
    assert [int(r[2]) for r in rows] == [1] * count
    assert {r[3] for r in rows} == {"SET_POSITION_TARGET_LOCAL_NED"}
    sim_s = [float(r[0]) for r in rows]
    wall_s = [float(r[1]) for r in rows]
    assert sim_s == sorted(sim_s) and wall_s == sorted(wall_s)
    # The read times span the sending: the sender slept between sends, so the first and last
    # reads are at least the sleeps between them apart (a lower bound, not a timing test).
    assert wall_s[-1] - wall_s[0] >= (count - 1) * period_s * 0.999
    assert wall_s[-1] - wall_s[0] <= spent_s + 5.0


def test_setpoint_log_is_off_unless_the_manifest_asks(
    tmp_path: Path,
    free_udp_base_port: Callable[[int], int],
) -> None:
    base = free_udp_base_port(1)
    manifest = replace(manifest_for_count(1, HOME, base_port=base), gcs_port=None)
    assert manifest.setpoint_log_csv is None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
        client.bind(("127.0.0.1", base))
        with SimulatorHandle(manifest) as sim:
            _send_setpoints(client, ("127.0.0.1", sim.bound_port(1)), count=2, period_s=0.01, target_system=1)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_fleet_benchmark_flies_a_small_fleet_and_reports_jitter_and_cpu(tmp_path: Path) -> None:
    """bench_fleet_scale.py end to end on 2 swarms x 3 vehicles for a few seconds."""
    out = tmp_path / "fleet.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "bench_fleet_scale.py"),
            "--swarms",
            "2",
            "--per-swarm",
            "3",
            "--seconds",
            "6",
            "--json",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["vehicles"] == 6 and result["error"] is None
    jitter = result["setpoint_jitter"]
    assert jitter["vehicles"] == 6
    assert all(v["n"] > 0 for v in jitter["per_vehicle"].values())
    assert jitter["pooled_ms"]["p50"] <= jitter["pooled_ms"]["p99"] <= jitter["pooled_ms"]["max"]
    assert set(result["cpu"]) == {"sitl", "fly S1", "fly S2"}
    assert all(c["cpu_mean_pct"] is not None and c["cpu_mean_pct"] > 0 for c in result["cpu"].values())
    assert {r["outcome"] for r in result["swarm_reports"].values()} == {"duration reached"}
    # The flight loop end to end: every new setpoint's delay from its telemetry and its step.
    for rep in result["swarm_reports"].values():
        lat = rep["setpoint_latency_ms"]
        assert lat["from_step"]["n"] > 0 and lat["from_telemetry"]["n"] == lat["from_step"]["n"]
        assert 0.0 < lat["from_step"]["p50"] <= lat["from_step"]["p99"] <= lat["from_step"]["max"]
        assert lat["from_step"]["p50"] <= lat["from_telemetry"]["p50"]
        # The step kicks the streamer: its setpoints leave within the step, not up to a period
        # (100 ms) later at the streamer's phase, which would put the median near 50 ms.
        assert lat["from_step"]["p50"] < 40.0
    assert (
        result["setpoint_latency_pooled_ms"]["from_step_p99"] >= result["setpoint_latency_pooled_ms"]["from_step_p50"]
    )
