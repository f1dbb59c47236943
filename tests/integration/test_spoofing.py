"""Traffic from where it does not belong, during a real flight over UDP.

`swarmcover demo` flies Example 2 with one vehicle per swarm. Once the simulator's ground truth
shows the vehicles armed, a spoofer (a plain UDP socket on 127.0.0.1 with pymavlink's codec)
sends HEARTBEAT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED and ADSB_VEHICLE at each bridge
link's socket, from system ids the link does not expect: one the mission never names (42) and
the other swarm's vehicle (a mission id, but not this link's), and then with the link's own
vehicle id from the spoofer's address (the vehicle is live at its own). Every one must be
ignored and counted (per system id, or as a foreign address) in the demo's report, the flight must go on unharmed on the simulator's
ground truth, and the bridge must never send anything back to the spoofer.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mission import load_and_resolve
from tests.integration.test_fly_mission_files import last_truth_by_vehicle, mission_variant, read_truth

#: A system id the mission never names.
STRANGER_ID = 42
#: Frames per spoofing round per link: 4 message types x ROUNDS.
ROUNDS = 10


def spoof_frames(system_id: int) -> list[bytes]:
    """One round of hostile telemetry claiming to be `system_id` (armed, 1 degree away)."""
    mav = mavlink2.MAVLink(None, system_id, 1)
    msgs = [
        mav.heartbeat_encode(2, 12, 129 | 8, 6 << 16, 4),
        mav.global_position_int_encode(1000, 534000000, 144000000, 90000, 60000, 500, 0, 0, 0),
        mav.local_position_ned_encode(1000, 500.0, 500.0, -60.0, 5.0, 0.0, 0.0),
        mav.adsb_vehicle_encode(0xC0FFEE00 + 1, 524735000, 134010000, 1, 45000, 0, 0, 0, b"SPOOF", 14, 1, 0x1FF, 0),
    ]
    frames = []
    for msg in msgs:
        frames.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return frames


class Spoofer:
    """Sends spoofed frames at the bridge's ports from one socket, and records any reply."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.sent: dict[int, dict[int, int]] = {}  # port -> system id -> frames
        self.replies = 0
        self._stop = threading.Event()
        self._listener = threading.Thread(target=self._listen, daemon=True)
        self._listener.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            try:
                self.sock.recv(65535)
                self.replies += 1
            except (socket.timeout, OSError):
                continue

    def send_rounds(self, port: int, system_id: int) -> None:
        for _ in range(ROUNDS):
            for frame in spoof_frames(system_id):
                self.sock.sendto(frame, ("127.0.0.1", port))
                self.sent.setdefault(port, {}).setdefault(system_id, 0)
                self.sent[port][system_id] += 1
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self._listener.join(timeout=1)
        self.sock.close()


def test_spoofed_telemetry_from_other_system_ids_is_ignored_counted_and_unanswered(
    tmp_path: Path, free_udp_base_port
) -> None:
    import subprocess
    import sys

    base = free_udp_base_port(2)
    mission = mission_variant(tmp_path, base, altitude_m=3.0)
    data = yaml.safe_load(mission.read_text())
    for swarm in data["swarms"]:
        swarm["vehicles"] = swarm["vehicles"][:1]
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    plan = load_and_resolve(mission)
    ids = {v.port: v.system_id for v in plan.vehicles}
    assert len(ids) == 2
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bridge.apps.cli",
            "demo",
            str(mission),
            "--out",
            str(out),
            "--no-live",
            "--duration",
            "8",
            "--timeout",
            "90",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    spoofer = Spoofer()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            latest = last_truth_by_vehicle(read_truth(out / "truth.csv"))
            if len(latest) == 2 and all(r["armed"] in ("1", "True", "true") for r in latest.values()):
                break
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            time.sleep(0.2)
        else:
            pytest.fail("the vehicles never armed")
        for port, own_id in ids.items():
            other_id = next(i for p, i in ids.items() if p != port)
            spoofer.send_rounds(port, STRANGER_ID)
            spoofer.send_rounds(port, other_id)  # a mission id, on the wrong link
            spoofer.send_rounds(port, own_id)  # the right id, from the wrong address
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        spoofer.close()
    assert proc.returncode == 0, stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    by_port = {int(v.url.rsplit(":", 1)[1]): f"{v.swarm}-{v.index}" for v in plan.vehicles}
    total = 0
    for port, per_id in spoofer.sent.items():
        link = summary["links"][by_port[port]]
        own = per_id.pop(ids[port])
        assert link["foreign_by_system"] == {str(k): n for k, n in per_id.items()}, link["foreign_by_system"]
        assert link["foreign_system_ignored"] == sum(per_id.values())
        assert link["foreign_address_ignored"] == own
        total += sum(per_id.values()) + own
    assert total == 2 * 3 * ROUNDS * 4
    assert spoofer.replies == 0  # the bridge never answered the spoofer's socket
    # The flight went on: planner steps, setpoints at rate, no contact, all landed and disarmed.
    assert summary["whole_recording"]["min_clearance_m"] >= 0.0
    assert summary["whole_recording"]["boundary_violations"] == 0
    assert summary["whole_recording"]["all_disarmed_at_end"] is True
    for report in summary["swarm_reports"].values():
        assert report["exit_status"] == 0 and report["steps"] > 0
