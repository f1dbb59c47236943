"""MAVLink 2 signing end to end over real UDP on 127.0.0.1.

Three parties: the simulator (in-process, for its ground truth and counters) with the mission
key, the bridge's `VehicleLink` signing with the same key, and an attacker in a separate
process (`python -c ATTACKER`): a plain pymavlink connection on its own UDP socket that sends
at the simulated vehicle's port (or the bridge's) unsigned, wrongly signed and replayed frames.
The simulator's ground truth must show nothing changed and its reject counter must count every
frame; the same frames signed with the right key (a control) do take effect, so the test can
fail. A short `swarmcover demo` with `signing:` flies normally and its logs never hold the key.
"""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from bridge.autopilots.px4 import Px4Autopilot
from bridge.mavlink.codecs import MavResult, velocity_setpoint
from bridge.mavlink.link import VehicleLink
from bridge.mavlink.signing import LinkSigning, SigningKey
from bridge.mavlink.streamer import SetpointStreamer
from sitl.geodesy import GeodeticPoint
from sitl.manifest import manifest_for_count
from sitl.simulator import SimulatorHandle
from tests.integration.test_fly_mission_files import mission_variant, swarmcover

HOME = GeodeticPoint(47.397742, 8.545594, 488.0)
KEY = bytes.fromhex("5c" * 16 + "a3" * 16)
FAST = {"MIS_TAKEOFF_ALT": 2.0, "MPC_TKO_SPEED": 3.0, "COM_DISARM_PRFLT": 60.0}

#: The attacker: argv = port, mode ("unsigned" | "wrong" | "right" | "replay"), what (json list).
#: Sends each frame in its own datagram from its own socket; prints how many frames it sent.
ATTACKER = r"""
import json, sys, time
from pymavlink import mavutil
port, mode, what = int(sys.argv[1]), sys.argv[2], json.loads(sys.argv[3])
key = bytes.fromhex(sys.argv[4])
c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190,
                               dialect="common")
c.auto_mavlink_version(b"\xfd")
if mode in ("wrong", "right", "replay"):
    c.setup_signing(key if mode != "wrong" else bytes(32), sign_outgoing=True, link_id=7)
m = c.mav
frames = []
for item in what:
    kind = item[0]
    if kind == "arm":
        force = 21196.0 if item[1] == 0 else 0.0  # a forced disarm works even in the air
        frames.append(m.command_long_encode(1, 1, 400, 0, float(item[1]), force, 0, 0, 0, 0, 0))
    elif kind == "mode":  # DO_SET_MODE: custom mode enabled, PX4 main / sub mode
        frames.append(m.command_long_encode(1, 1, 176, 0, 1.0, float(item[1]), float(item[2]), 0, 0, 0, 0))
    elif kind == "setpoint":  # velocity-only SET_POSITION_TARGET_LOCAL_NED, 20 of them at 20 Hz
        for k in range(20):
            frames.append(m.set_position_target_local_ned_encode(k * 50, 1, 1, 1, 0b0000_1101_1100_0111,
                                                                 0, 0, 0, item[1], item[2], 0, 0, 0, 0, 0, 0))
    elif kind == "heartbeat":  # telemetry aimed at the bridge, from system id item[1]
        m.srcSystem, m.srcComponent = int(item[1]), 1
        frames.append(m.heartbeat_encode(2, 12, 129, 6 << 16, 4))
    elif kind == "position":
        m.srcSystem, m.srcComponent = int(item[1]), 1
        frames.append(m.global_position_int_encode(1000, 0, 0, 9_000_000, 9_000_000, 0, 0, 0, 0))
sent = 0
for f in frames:
    buf = f.pack(m)
    m.seq = (m.seq + 1) % 256
    c.port.sendto(buf, ("127.0.0.1", port)); sent += 1
    if mode == "replay":  # the very same signed bytes again: replay protection must drop it
        c.port.sendto(buf, ("127.0.0.1", port)); sent += 1
    time.sleep(0.05)
print(json.dumps({"sent": sent}))
"""


def attack(port: int, mode: str, what: list[list[object]], *, key: bytes = KEY) -> int:
    """Run the attacker process; returns the number of frames it sent."""
    out = subprocess.run(
        [sys.executable, "-c", ATTACKER, str(port), mode, json.dumps(what), key.hex()],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    return int(json.loads(out.stdout.strip().splitlines()[-1])["sent"])


def rejected(sim: SimulatorHandle) -> int:
    return sim.link(1).counters.unsigned_rejected_in


def wait_truth(sim: SimulatorHandle, predicate, *, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        t = sim.truth(1)
        if predicate(t):
            return t
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}: {sim.truth(1)}")


@pytest.fixture
def signed_sim(free_udp_base_port):
    port = free_udp_base_port(1)
    m = manifest_for_count(1, HOME, base_port=port, params=FAST)
    m = replace(m, gcs_port=None, vehicles=(replace(m.vehicles[0], signing_key_hex=KEY.hex()),))
    with SimulatorHandle(m) as sim:
        yield sim, port


HOSTILE = [["arm", 1], ["mode", 6, 0], ["mode", 4, 2], ["setpoint", 3.0, 0.0]]  # arm, OFFBOARD, TAKEOFF, fly north
N_HOSTILE = 1 + 1 + 1 + 20


@pytest.mark.parametrize("mode", ["unsigned", "wrong"])
def test_unsigned_or_wrongly_signed_commands_change_nothing_and_are_counted(signed_sim, mode: str) -> None:
    sim, _ = signed_sim
    before = sim.truth(1)
    assert not before.armed
    sent = attack(sim.bound_port(1), mode, HOSTILE)
    assert sent == N_HOSTILE
    time.sleep(0.3)
    after = sim.truth(1)
    assert rejected(sim) == sent  # every frame rejected and counted, on a lossless loopback
    assert sim.link(1).counters.msgs_in == 0
    assert not after.armed and after.mode == before.mode
    assert np.allclose(after.pos_ned_m, before.pos_ned_m, atol=1e-6)


def test_the_same_commands_signed_with_the_right_key_are_obeyed(signed_sim) -> None:
    # The control: proves the attacker's frames would act if they were signed properly.
    sim, _ = signed_sim
    attack(sim.bound_port(1), "right", [["arm", 1]])
    wait_truth(sim, lambda t: t.armed, timeout_s=2.0, what="armed by a rightly signed command")
    assert rejected(sim) == 0


def test_replayed_signed_frames_are_rejected(signed_sim) -> None:
    sim, _ = signed_sim
    sent = attack(sim.bound_port(1), "replay", [["arm", 1]])
    wait_truth(sim, lambda t: t.armed, timeout_s=2.0, what="armed by the original frame")
    assert sent == 2 and rejected(sim) == 1  # the copy of a signed frame is refused


def test_airborne_vehicle_under_a_signed_bridge_ignores_hostile_disarm_mode_and_setpoints(signed_sim) -> None:
    sim, port = signed_sim
    px4 = Px4Autopilot()
    link = VehicleLink(
        "v1", f"udpin:127.0.0.1:{port}", system_id=1, signing=LinkSigning(SigningKey(KEY), require=True)
    ).open()
    streamer = SetpointStreamer([link], rate_hz=20.0).start()
    try:
        link.wait_for("heartbeat", timeout_s=5.0)
        assert link.command_checked(px4.arm(), timeout_s=1.0).result == MavResult.ACCEPTED
        link.command_checked(px4.takeoff(alt_amsl_m=HOME.alt_amsl_m + 2.0), timeout_s=1.0)
        # PX4 v1.17 climbs about 4 s after the command and hands over to Hold a few decimetres short.
        wait_truth(
            sim,
            lambda t: t.mode == "AUTO.LOITER" and -t.pos_ned_m[2] > 1.5,
            timeout_s=15.0,
            what="takeoff towards 2 m and hold",
        )
        held = sim.truth(1)
        base = rejected(sim)
        sent = attack(
            sim.bound_port(1), "unsigned", [["arm", 0], ["mode", 4, 6], ["mode", 6, 0], ["setpoint", 0.0, 3.0]]
        )
        sent += attack(sim.bound_port(1), "wrong", [["arm", 0], ["mode", 4, 6], ["setpoint", 3.0, 0.0]])
        time.sleep(0.3)
        after = sim.truth(1)
        assert rejected(sim) - base == sent == 3 + 20 + 2 + 20
        assert after.armed and after.mode == "AUTO.LOITER"
        assert np.linalg.norm(np.array(after.pos_ned_m[:2]) - held.pos_ned_m[:2]) < 0.1
        # The signed bridge still commands it: OFFBOARD with its own (signed) setpoint stream.
        link.set_stream_setpoint(velocity_setpoint(np.zeros(3), target_system=1, target_component=1))
        time.sleep(1.2)  # PX4's offboard warm-up
        link.command_checked(px4.set_offboard(), timeout_s=1.0)
        wait_truth(sim, lambda t: t.mode == "OFFBOARD", timeout_s=2.0, what="OFFBOARD from the signed bridge")
        assert link.stats.signing_rejected == 0 and link.stats.received > 0
    finally:
        streamer.stop()
        link.close()


def test_bridge_requiring_signatures_ignores_unsigned_telemetry(signed_sim) -> None:
    sim, port = signed_sim
    link = VehicleLink(
        "v1", f"udpin:127.0.0.1:{port}", system_id=1, signing=LinkSigning(SigningKey(KEY), require=True)
    ).open()
    try:
        link.wait_for("global", timeout_s=5.0)
        # Same system id as the vehicle, so only the signature tells them apart.
        sent = attack(port, "unsigned", [["heartbeat", 1], ["position", 1], ["position", 1]])
        sent += attack(port, "wrong", [["heartbeat", 1], ["position", 1]])
        time.sleep(0.3)
        assert link.stats.signing_rejected == sent == 5
        assert abs(link.latest("global").value.lat_deg - HOME.lat_deg) < 0.01  # not the spoofed 0.9 deg
        hb = link.latest("heartbeat").value
        assert not hb.armed  # the spoofed heartbeat claimed armed OFFBOARD
        assert link._conn.clients == {("127.0.0.1", sim.bound_port(1))}  # the attacker gets nothing back
    finally:
        link.close()


def test_bridge_not_requiring_signatures_takes_unsigned_telemetry(signed_sim) -> None:
    # `require: false`: we still sign, but accept what is not signed (a mixed fleet).
    sim, port = signed_sim
    link = VehicleLink(
        "v1", f"udpin:127.0.0.1:{port}", system_id=1, signing=LinkSigning(SigningKey(KEY), require=False)
    ).open()
    try:
        link.wait_for("global", timeout_s=5.0)
        sent = attack(port, "unsigned", [["position", 1], ["position", 1]])
        time.sleep(0.3)
        # Let through by signing (pymavlink counts the unsigned messages it accepted), then
        # refused all the same: the vehicle's id from another address while the vehicle is live.
        assert link._conn.mav.signing.unsigned_count == sent
        assert link.stats.signing_rejected == 0
        assert link.stats.foreign_address == sent
    finally:
        link.close()


# --- the whole demo, signed ------------------------------------------------------------------
def small_signed_mission(tmp_path: Path, base_port: int, *, key_mode: int = 0o600) -> Path:
    """Example 2 with one vehicle per swarm, low, signed with a base64 (Mission Planner) key."""
    mission = mission_variant(tmp_path, base_port, altitude_m=3.0)
    data = yaml.safe_load(mission.read_text())
    for swarm in data["swarms"]:
        swarm["vehicles"] = swarm["vehicles"][:1]
    data["signing"] = {"key_file": "fleet.key", "require": True}
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    key_path = tmp_path / "fleet.key"
    key_path.write_text(base64.b64encode(KEY).decode() + "\n")
    key_path.chmod(key_mode)
    return mission


def test_signed_demo_flies_and_never_logs_the_key(tmp_path: Path, free_udp_base_port) -> None:
    mission = small_signed_mission(tmp_path, free_udp_base_port(2))
    out = tmp_path / "out"
    result = swarmcover(
        "demo",
        str(mission),
        "--out",
        str(out),
        "--no-live",
        "--duration",
        "8",
        "--timeout",
        "90",
        "--log-level",
        "DEBUG",
        timeout_s=150,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["whole_recording"]["min_clearance_m"] >= 0.0
    for report in summary["swarm_reports"].values():
        assert report["exit_status"] == 0 and report["steps"] > 0
    for name, link in summary["links"].items():
        assert link["received"] > 100 and link["signing_rejected"] == 0, name
        assert min(summary["swarm_reports"][name.split("-")[0]]["setpoint_rate_hz"].values()) > 9.0
    # Every frame in the tlogs is signed (incompatibility flag 0x01 of a MAVLink 2 header).
    for tlog in (out / "tlogs").glob("*.tlog"):
        data = tlog.read_bytes()
        assert data[8] == 0xFD and data[10] & 0x01, tlog
    # The key, in either form, is in no log, no report and no console output.
    secrets = [KEY.hex(), KEY.hex().upper(), base64.b64encode(KEY).decode()]
    texts = {"stdout": result.stdout, "stderr": result.stderr}
    for path in out.rglob("*"):
        if path.is_file() and path.suffix != ".tlog" and path.name != "sitl_manifest.json":
            texts[str(path)] = path.read_text(errors="replace")
    assert len(texts) > 4
    for where, text in texts.items():
        for secret in secrets:
            assert secret not in text, f"key found in {where}"
    manifest = out / "sitl_manifest.json"
    if manifest.exists():  # the simulator's manifest must hold the key: owner-only
        assert os.stat(manifest).st_mode & 0o077 == 0


def test_demo_with_a_world_readable_key_file_exits_2_before_starting(tmp_path: Path, free_udp_base_port) -> None:
    mission = small_signed_mission(tmp_path, free_udp_base_port(2), key_mode=0o644)
    out = tmp_path / "out"
    result = swarmcover("demo", str(mission), "--out", str(out), "--no-live", timeout_s=60)
    assert result.returncode == 2
    assert "signing.key_file" in result.stderr and "chmod 600" in result.stderr
    assert base64.b64encode(KEY).decode() not in result.stdout + result.stderr
    assert not (out / "truth.csv").exists()  # no simulator, no vehicle, nothing armed


def test_link_signing_timestamps_follow_the_wall_clock(signed_sim) -> None:
    # A planner restarted after a long flight starts from the wall clock; its predecessor's
    # stamps must never be ahead of it. Simulated by winding this link's counter back: the
    # next command is still accepted (its stamp is now, past the last one the vehicle saw).
    sim, port = signed_sim
    link = VehicleLink(
        "v1", f"udpin:127.0.0.1:{port}", system_id=1, signing=LinkSigning(SigningKey(KEY), require=True)
    ).open()
    try:
        link.wait_for("heartbeat", timeout_s=5.0)
        assert link.command(Px4Autopilot().set_hold(), timeout_s=1.0, retries=1) is not None
        link._conn.mav.signing.timestamp = 0
        ack = link.command(Px4Autopilot().set_hold(), timeout_s=1.0, retries=1)
        assert ack.result == MavResult.ACCEPTED and rejected(sim) == 0
    finally:
        link.close()
