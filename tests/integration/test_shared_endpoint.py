"""A swarm on one endpoint (issue 26: a radio or a router delivers the swarm on one UDP port),
flown on the built-in simulator over real UDP.

Example 2 with each swarm's four vehicles sending to one planner endpoint (the simulator's
vehicles each keep a socket of their own, as the radios of a multipoint network do): `demo`
flies it to convergence without contact, as with one port per vehicle. And a second vehicle
configured with an own vehicle's system id, speaking to the same endpoint, stops the swarm in
preflight with both senders named, nothing armed.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink2

from tests.integration.test_fly_mission_files import mission_variant, swarmcover


def _shared_mission(tmp_path: Path, base_port: int) -> tuple[Path, dict[str, int]]:
    path = mission_variant(tmp_path, base_port)
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    ports = {}
    for k, swarm in enumerate(data["swarms"]):
        ports[swarm["name"]] = base_port + k
        for vehicle in swarm["vehicles"]:
            vehicle["url"] = f"udpin:127.0.0.1:{base_port + k}"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path, ports


@pytest.mark.long  # a whole demo flight
def test_demo_flies_each_swarm_on_one_endpoint_to_convergence(tmp_path: Path, free_udp_base_port) -> None:
    mission, ports = _shared_mission(tmp_path, free_udp_base_port(8))
    out = tmp_path / "out"
    result = swarmcover("demo", str(mission), "--out", str(out), "--no-live", "--timeout", "240", timeout_s=330)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True
    assert summary["collisions"] == 0 and summary["whole_recording"]["min_clearance_m"] >= 0.0
    assert summary["whole_recording"]["all_disarmed_at_end"] is True
    for report in summary["swarm_reports"].values():
        assert report["converged"] and report["exit_status"] == 0
        assert min(report["setpoint_rate_hz"].values()) > 9.0
    links = summary["links"]
    assert len(links) == 8
    for vehicle, link in links.items():
        shared = link["shared_endpoint"]
        assert shared["url"] == f"udpin:127.0.0.1:{ports[vehicle.split('-')[0]]}"
        assert shared["unknown_by_system"] == {} and shared["bad_bytes"] == 0
        assert link["sequence_lost"] == 0 and link["sequence_backwards"] == 0
        assert link["foreign_address_ignored"] == 0


def _twin(port: int, system_id: int, stop: threading.Event) -> None:
    """A second vehicle configured with `system_id`: PX4's heartbeat and a position, at 10 Hz."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=1)
    try:
        while not stop.wait(0.1):
            for msg in (
                mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3),
                mavlink2.MAVLink_global_position_int_message(0, 524700000, 134000000, 45000, 0, 0, 0, 0, 0),
            ):
                sock.sendto(bytes(msg.pack(mav)), ("127.0.0.1", port))
                mav.seq = (mav.seq + 1) % 256
    finally:
        sock.close()


def _armed_by_system(port: int, timeout_s: float = 2.0) -> dict[int, bool]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.05)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    armed: dict[int, bool] = {}
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            try:
                data = sock.recv(65535)
            except (TimeoutError, socket.timeout):
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    armed[msg.get_srcSystem()] = bool(msg.base_mode & 128)
    finally:
        sock.close()
    return armed


def test_two_vehicles_with_one_system_id_on_the_endpoint_are_refused_in_preflight(
    tmp_path: Path, free_udp_base_port
) -> None:
    mission, ports = _shared_mission(tmp_path, free_udp_base_port(8))
    sim = subprocess.Popen(
        [sys.executable, "-m", "bridge.apps.cli", "sitl", str(mission)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    stop = threading.Event()
    twin = threading.Thread(target=_twin, args=(ports["S1"], 2, stop), daemon=True)
    try:
        assert sim.stdout is not None
        for line in sim.stdout:
            if "sitl: ready" in line:
                break
        twin.start()
        result = swarmcover("fly", str(mission), "--swarm", "S1", "--no-live", timeout_s=120)
        assert result.returncode != 0
        text = result.stdout + result.stderr
        assert "preflight failed, nothing armed" in text, text[-3000:]
        assert "system id 2 on udpin:127.0.0.1:" in text and "sent from two places" in text, text[-3000:]
        assert "(taken) and 127.0.0.1:" in text
        stop.set()
        twin.join()
        armed = _armed_by_system(ports["S1"])
        assert set(armed) == {1, 2, 3, 4} and not any(armed.values()), armed
    finally:
        stop.set()
        sim.send_signal(2)
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()
