"""A flood of spoofed ADS-B addresses during a real flight over UDP (issue 23, "What it must show").

`swarmcover demo` flies Example 2 with one vehicle per swarm in the built-in simulator. A radio
spoofer on 1090 MHz reaches the planner the way any traffic does in the field: through the
vehicle's own ADS-B receiver, whose reports the autopilot re-sends on all its links (PX4 does;
so does `sitl/vehicle_inbound.py` `_on_adsb_vehicle`). So the spoofer here plays S1-0's
receiver: it sends ADSB_VEHICLE frames into that simulator vehicle's own UDP socket (its bound
port from the simulator's startup line in the demo's `sitl.log`), and the simulator relays each
one to S1's planner, the sender's address too (which is how the relays are counted here).

While S1-0 is in OFFBOARD the spoofer transmits `ADDRESSES` distinct ICAO addresses at
`RATE_HZ` each, batched `FRAMES_PER_DATAGRAM` to a datagram, every report plausible: inside or
near the area, at the mission altitude, each address circling at 1.5-6.5 m/s, so every report
passes the cheap gates (malformed, speed, range, altitude) and lands on the new-address bucket,
the track table and the planner's choice of the most urgent tracks. The flight must keep its
control period (planner step and whole step p99 under 100 ms at 10 Hz), expire no setpoint,
keep the discs apart on the simulator's ground truth, and count the flood by reason.

The same with the whole Example 2, every S1 receiver hearing the spoofer (as all receivers in
range would), is marked long and xfail: 4 x 5,000 reports/s into one swarm process already cost
it its control period (its reader threads take the planner's share of the GIL; see the reason).

The figures (sent, relayed, received, refused by reason, step times, CPU over the flood) are
printed and written to out/flood.json: `python -m pytest tests/integration/test_adsb_flood.py
-q -s` (add `-m long` for the whole-swarm case).
"""

from __future__ import annotations

import json
import math
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mission import load_and_resolve
from tests.integration.test_fly_mission_files import last_truth_by_vehicle, mission_variant, read_truth

pytestmark = pytest.mark.timeout(240)

#: Distinct ICAO addresses the spoofer transmits, each at RATE_HZ.
ADDRESSES = 10_000
RATE_HZ = 2.0
#: The spoofer's addresses (24-bit ICAO, far from the simulator's own 0xC0FFEE00 + id).
ICAO_BASE = 0x100000
#: MAVLink frames packed into one UDP datagram (50 bytes each; as PX4 packs its own).
FRAMES_PER_DATAGRAM = 24
#: Distinct rounds pre-encoded: each address circles once per ROUNDS / RATE_HZ seconds.
ROUNDS = 16
#: The receiver's component id on the vehicle (MAV_COMP_ID_ADSB, a pingRX on the autopilot).
ADSB_COMPONENT_ID = 156
#: How far outside the area's bounding box the spoofed circles may lie, m.
OUTSIDE_M = 30.0
#: The demo's flight in OFFBOARD, s, and the control period it must keep, ms.
DURATION_S = 25.0
CONTROL_PERIOD_MS = 100.0

_ADSB_MSG_ID = mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE
_SIGNED = 0x01


def flood_rounds(
    plan, *, altitude_m: float, system_id: int, addresses: int = ADDRESSES, seed: int = 23
) -> list[list[bytes]]:
    """ROUNDS lists of datagrams; round r puts every address at its circle's r-th point.

    Address k circles a centre drawn in the area's bounding box grown by OUTSIDE_M, radius
    2-8 m, so at 2 Hz its speed is 2 pi rho / (ROUNDS / RATE_HZ), 1.6-6.3 m/s, and its
    reported heading and speed are the circle's tangent (consistent with its positions).
    """
    rng = np.random.default_rng(seed)
    frame = plan.require_frame("spoof ADS-B")
    vertices = np.asarray(plan.area.vertices_enu_m, dtype=float)
    lo, hi = vertices.min(axis=0) - OUTSIDE_M, vertices.max(axis=0) + OUTSIDE_M
    centres = rng.uniform(lo, hi, (addresses, 2))
    rho = rng.uniform(2.0, 8.0, addresses)
    phase0 = rng.uniform(0.0, 2.0 * math.pi, addresses)
    period_s = ROUNDS / RATE_HZ
    speed_m_s = 2.0 * math.pi * rho / period_s
    mav = mavlink2.MAVLink(None, system_id, ADSB_COMPONENT_ID)
    rounds: list[list[bytes]] = []
    for r in range(ROUNDS):
        phase = phase0 + 2.0 * math.pi * r / ROUNDS
        east = centres[:, 0] + rho * np.cos(phase)
        north = centres[:, 1] + rho * np.sin(phase)
        geo = frame.enu_to_geodetic(np.stack([east, north, np.full(addresses, altitude_m)], axis=-1))
        # Counter-clockwise: the velocity is (-sin, cos) x speed in ENU; heading from north, clockwise.
        heading_deg = np.degrees(np.arctan2(-np.sin(phase), np.cos(phase))) % 360.0
        frames = []
        for k in range(addresses):
            msg = mav.adsb_vehicle_encode(
                ICAO_BASE + k,
                int(round(geo[k, 0] * 1e7)),
                int(round(geo[k, 1] * 1e7)),
                mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC,
                int(round(geo[k, 2] * 1000.0)),
                int(round(heading_deg[k] * 100.0)) % 36000,
                int(round(speed_m_s[k] * 100.0)),
                0,
                b"SPF%05d" % k,
                mavlink2.ADSB_EMITTER_TYPE_UAV,
                1,
                0x1FF,  # coordinates, altitude, heading, velocity, callsign, squawk, simulated, ...
                0,
            )
            frames.append(msg.pack(mav))
            mav.seq = (mav.seq + 1) % 256
        rounds.append([b"".join(frames[i : i + FRAMES_PER_DATAGRAM]) for i in range(0, addresses, FRAMES_PER_DATAGRAM)])
    return rounds


def spoofed_relays(datagram: bytes) -> int:
    """ADSB_VEHICLE frames in `datagram` that carry one of the spoofer's addresses (the
    simulator's relays; its own traffic reports carry 0xC0FFEE00 + id)."""
    n, i = 0, 0
    while i + 12 <= len(datagram) and datagram[i] == mavlink2.PROTOCOL_MARKER_V2:
        plen = datagram[i + 1]
        msg_id = datagram[i + 7] | datagram[i + 8] << 8 | datagram[i + 9] << 16
        if msg_id == _ADSB_MSG_ID and plen >= 4:
            (icao,) = struct.unpack_from("<I", datagram, i + 10)
            n += ICAO_BASE <= icao < ICAO_BASE + ADDRESSES
        i += 12 + plen + (13 if datagram[i + 2] & _SIGNED else 0)
    return n


@dataclass
class Flood:
    """The spoofer: paced datagrams into simulator vehicles' sockets (every receiver in range
    hears the same broadcast), the relays counted back; `frames_sent` per receiver."""

    rounds: list[list[bytes]]
    ports: list[int]
    frames_sent: int = 0
    datagrams_sent: int = 0
    rounds_skipped: int = 0
    send_errors: int = 0
    relayed: int = 0
    tx_cpu_s: float = 0.0
    rx_cpu_s: float = 0.0
    started_s: float | None = None
    stopped_s: float | None = None
    sock: socket.socket = field(init=False)
    _stop: threading.Event = field(default_factory=threading.Event)
    _threads: list[threading.Thread] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)

    def start(self) -> None:
        self._threads = [
            threading.Thread(target=self._send, daemon=True, name="flood-tx"),
            threading.Thread(target=self._listen, daemon=True, name="flood-rx"),
        ]
        for t in self._threads:
            t.start()

    def _send(self) -> None:
        per_round = len(self.rounds[0])
        frames_in = [spoofed_relays(d) for d in self.rounds[0]]
        rate = per_round * RATE_HZ  # datagrams per second
        t0 = self.started_s = time.monotonic()
        cpu0 = time.thread_time()
        k = 0
        while not self._stop.is_set():
            due = int((time.monotonic() - t0) * rate)
            if due - k > per_round:
                # More than a round behind: the spoofer cannot keep up; skip (counted), no burst.
                skip = (due - k) // per_round * per_round
                self.rounds_skipped += skip // per_round
                k += skip
            while k < due:
                index = k % per_round
                datagram = self.rounds[(k // per_round) % ROUNDS][index]
                for port in self.ports:
                    try:
                        self.sock.sendto(datagram, ("127.0.0.1", port))
                        self.datagrams_sent += 1
                    except OSError:
                        self.send_errors += 1
                self.frames_sent += frames_in[index]
                k += 1
            time.sleep(0.005)
        self.stopped_s = time.monotonic()
        self.tx_cpu_s = time.thread_time() - cpu0

    def _listen(self) -> None:
        cpu0 = time.thread_time()
        while not self._stop.is_set():
            try:
                self.relayed += spoofed_relays(self.sock.recv(65535))
            except (socket.timeout, OSError):
                continue
        self.rx_cpu_s = time.thread_time() - cpu0

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)

    def close(self) -> None:
        self.stop()
        # What is still queued on the socket was relayed before the flood stopped.
        self.sock.setblocking(False)
        while True:
            try:
                self.relayed += spoofed_relays(self.sock.recv(65535))
            except OSError:
                break
        self.sock.close()

    @property
    def seconds(self) -> float:
        if self.started_s is None:
            return 0.0
        return (self.stopped_s or time.monotonic()) - self.started_s


def bound_port(sitl_log: Path, sends_to_port: int, *, timeout_s: float) -> int:
    """The simulator vehicle's own socket, from its startup line in the demo's sitl.log."""
    pattern = re.compile(rf"sends_to=udp:127\.0\.0\.1:{sends_to_port} bound=udp:127\.0\.0\.1:(\d+)")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if sitl_log.exists():
            found = pattern.search(sitl_log.read_text(errors="replace"))
            if found:
                return int(found.group(1))
        time.sleep(0.2)
    raise AssertionError(f"no simulator vehicle sending to {sends_to_port} in {sitl_log}")


class CpuWindow:
    """CPU seconds of the demo's planner and simulator processes over the flood (psutil): the
    demo's own table averages over the whole run, takeoff and landing included."""

    def __init__(self, demo_pid: int) -> None:
        import psutil

        self._psutil = psutil
        self._procs: dict[str, psutil.Process] = {}
        for child in psutil.Process(demo_pid).children(recursive=True):
            cmd = child.cmdline()
            if "--swarm" in cmd:
                self._procs[f"planner {cmd[cmd.index('--swarm') + 1]}"] = child
            elif "sitl" in cmd:
                self._procs["built-in simulator"] = child
        self._t0 = time.monotonic()
        self._cpu0 = {k: self._used(p) for k, p in self._procs.items()}

    def _used(self, proc) -> float | None:
        try:
            times = proc.cpu_times()
        except self._psutil.Error:  # it ended: the test fails on its exit status, not here
            return None
        return times.user + times.system

    def percent_of_one_core(self) -> dict[str, float | None]:
        span = time.monotonic() - self._t0
        out: dict[str, float | None] = {}
        for k, p in self._procs.items():
            used, used0 = self._used(p), self._cpu0[k]
            out[k] = None if used is None or used0 is None else round(100.0 * (used - used0) / span, 1)
        return out


def wait_mode(
    proc: subprocess.Popen[str], truth_csv: Path, system_id: int, *, offboard: bool, timeout_s: float
) -> None:
    """Until the vehicle's ground-truth mode is (or is no longer) OFFBOARD, or the demo ends."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        row = last_truth_by_vehicle(read_truth(truth_csv)).get(system_id)
        if row is not None and (row["mode"] == "OFFBOARD") == offboard:
            return
        time.sleep(0.2)
    if offboard:
        pytest.fail(f"vehicle {system_id} never reached OFFBOARD")


def fly_through_flood(tmp_path: Path, base_port: int, *, per_swarm: int | None, addresses: int) -> dict[str, Any]:
    """Fly the demo (`per_swarm` vehicles per swarm, None: all) while every S1 receiver hears
    `addresses` spoofed addresses at RATE_HZ; returns the figures (printed, and written to
    out/flood.json) with the demo's summary and S1's report under "_summary" and "_report"."""
    mission = mission_variant(tmp_path, base_port, altitude_m=3.0)
    data = yaml.safe_load(mission.read_text())
    for swarm in data["swarms"]:
        swarm["vehicles"] = swarm["vehicles"][:per_swarm]
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    plan = load_and_resolve(mission)
    heard = [v for v in plan.vehicles if v.swarm == "S1"]
    target = heard[0]
    altitude_m = next(s.altitude_m for s in plan.swarms if s.name == "S1")
    rounds = flood_rounds(plan, altitude_m=altitude_m, system_id=target.system_id, addresses=addresses)
    out = tmp_path / "out"
    command = [
        sys.executable,
        "-m",
        "bridge.apps.cli",
        "demo",
        str(mission),
        "--out",
        str(out),
        "--no-live",
        "--duration",
        f"{DURATION_S:g}",
        "--timeout",
        "120",
    ]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    flood: Flood | None = None
    cpu_flood: dict[str, float | None] = {}
    try:
        flood = Flood(rounds, [bound_port(out / "sitl.log", v.port, timeout_s=30.0) for v in heard])
        wait_mode(proc, out / "truth.csv", target.system_id, offboard=True, timeout_s=90.0)
        cpu = CpuWindow(proc.pid)
        flood.start()
        wait_mode(proc, out / "truth.csv", target.system_id, offboard=False, timeout_s=DURATION_S + 30.0)
        flood.stop()
        cpu_flood = cpu.percent_of_one_core()
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        if flood is not None:
            flood.close()
    assert proc.returncode == 0, stderr[-3000:]
    assert flood is not None
    summary = json.loads((out / "summary.json").read_text())
    names = [f"{v.swarm}-{v.index}" for v in heard]
    report = summary["swarm_reports"]["S1"]
    rejected = report["traffic_rejected"]
    sitl_stop = re.search(r"sitl: stopped after .*", (out / "sitl.log").read_text(errors="replace"))
    figures: dict[str, Any] = {
        "receivers": len(heard),
        "addresses": addresses,
        "flood_s": round(flood.seconds, 1),
        "sent_per_receiver": flood.frames_sent,
        "sent_per_receiver_per_s": round(flood.frames_sent / max(flood.seconds, 1e-9)),
        "datagrams_sent": flood.datagrams_sent,
        "rounds_skipped": flood.rounds_skipped,
        "send_errors": flood.send_errors,
        "relayed": flood.relayed,
        "relayed_per_s": round(flood.relayed / max(flood.seconds, 1e-9)),
        "received_by_bridge": sum(report["traffic_reports"].get(n, 0) for n in names)
        + sum(summary["links"][n].get("traffic_shed", 0) for n in names),
        "shed_before_decoding": sum(summary["links"][n].get("traffic_shed", 0) for n in names),
        "decoded_by_bridge": sum(report["traffic_reports"].get(n, 0) for n in names),
        "adsb_received_by_link": {n: summary["links"][n]["received_by_type"].get("ADSB_VEHICLE") for n in names},
        "traffic_rejected": rejected,
        "traffic_gated": report["traffic_gated"],
        "traffic_not_planned": report["traffic_not_planned"],
        "tracks_seen": report["tracks_seen"],
        "steps": report["steps"],
        "plan_time_mean_ms": report["plan_time_mean_ms"],
        "plan_time_p99_ms": report["plan_time_p99_ms"],
        "step_time_mean_ms": report["step_time_mean_ms"],
        "step_time_p99_ms": report["step_time_p99_ms"],
        "setpoints_expired": report["setpoints_expired"],
        "setpoint_rate_hz": report["setpoint_rate_hz"],
        "setpoint_latency_ms": report["setpoint_latency_ms"],
        "outcome": report["outcome"],
        "converged": report["converged"],
        "min_clearance_m": summary.get("min_clearance_m"),
        "whole_min_clearance_m": summary["whole_recording"]["min_clearance_m"],
        "cpu_during_flood_percent_of_one_core": cpu_flood,
        "spoofer_cpu_percent_of_one_core": {
            "send": round(100.0 * flood.tx_cpu_s / max(flood.seconds, 1e-9), 1),
            "count_relays": round(100.0 * flood.rx_cpu_s / max(flood.seconds, 1e-9), 1),
        },
        "cpu_whole_demo": summary["cpu"],
        "sitl": sitl_stop.group(0) if sitl_stop else None,
        "unflooded_S2": {
            k: summary["swarm_reports"]["S2"][k]
            for k in ("plan_time_mean_ms", "plan_time_p99_ms", "step_time_mean_ms", "step_time_p99_ms")
        },
    }
    print("\nADS-B flood figures:", json.dumps(figures, indent=1))
    (out / "flood.json").write_text(json.dumps(figures, indent=1))
    return {**figures, "_summary": summary, "_report": report}


@pytest.mark.long  # a whole flight (about 45 s)
def test_a_flood_of_spoofed_addresses_during_a_flight_keeps_the_control_period(
    tmp_path: Path, free_udp_base_port
) -> None:
    """One vehicle per swarm; S1-0's receiver hears 10,000 addresses at 2 Hz (20,000 reports/s).

    Measured (2-core machine): before the links shed unknown aircraft's reports before decoding
    them, whole step p99 17 and 22 ms on a quiet machine but 111 and 115 ms (2 and 0 setpoints
    expired) on one loaded to a load average of 4-5. With the shedding, on a machine at load
    average 5: 500,375 reports relayed to the bridge, 494,827 shed before decoding, 5,548 decoded;
    plan step p99 64 ms, whole step p99 78 ms, no setpoint expired."""
    figures = fly_through_flood(tmp_path, free_udp_base_port(2), per_swarm=1, addresses=ADDRESSES)
    summary, report = figures.pop("_summary"), figures.pop("_report")
    rejected = report["traffic_rejected"]
    refused = figures["shed_before_decoding"] + sum(
        rejected.get(why, 0) for why in ("new_track_rate", "table_full", "evicted")
    )
    # The flood happened, at the rate asked, and reached the planner through the vehicle's relay.
    assert figures["sent_per_receiver_per_s"] >= 0.9 * ADDRESSES * RATE_HZ, figures
    assert figures["received_by_bridge"] >= 0.9 * figures["relayed"] > 0, figures
    # Counted: nearly every report is shed by the link's budget before it is decoded, or refused
    # by the new-address bucket or the table (or took the place of a farther track); only the
    # tracks held (64 at 2 Hz) are updates.
    assert refused >= 0.95 * figures["relayed"], figures
    assert report["traffic_not_planned"] > 0, figures
    # The control period kept, nothing expired, the flight went on unharmed.
    assert report["plan_time_p99_ms"] < CONTROL_PERIOD_MS, figures
    assert report["step_time_p99_ms"] < CONTROL_PERIOD_MS, figures
    assert report["setpoints_expired"] == 0, figures
    assert report["exit_status"] == 0 and report["steps"] > 0, figures
    assert report["outcome"] in ("converged", "duration reached") or report["converged"], figures
    assert summary["whole_recording"]["min_clearance_m"] >= 0.0, figures
    assert summary["whole_recording"]["boundary_violations"] == 0, figures
    assert summary["whole_recording"]["all_disarmed_at_end"] is True, figures


@pytest.mark.long
@pytest.mark.xfail(
    reason="on a loaded machine the built-in simulator cannot relay it: 4 x 5,000 reports/s into its vehicles "
    "starve its event loop (both swarms' telemetry stale within 3 s, both planners stop, as they should). "
    "With the links shedding before decoding it passed beside the CI long tests (476,242 of 506,663 shed, "
    "plan step p99 63 ms, whole step p99 80 ms, 0 expired); before that the swarm process itself missed "
    "its period (whole step p99 135-155 ms, 12-26 setpoints expired)",
    strict=False,
)
def test_a_flood_heard_by_every_receiver_of_a_swarm_keeps_the_control_period(
    tmp_path: Path, free_udp_base_port
) -> None:
    """The whole Example 2; every S1 receiver hears the same spoofer (as every receiver in range
    would), 2,500 addresses at 2 Hz each: 20,000 reports/s into S1's process in all, the rate
    the built-in simulator can relay (10,000 addresses at four receivers, 80,000/s, starve its
    physics: 23.6 Hz, telemetry of both swarms stale within 3 s)."""
    figures = fly_through_flood(tmp_path, free_udp_base_port(8), per_swarm=None, addresses=2_500)
    summary, report = figures.pop("_summary"), figures.pop("_report")
    assert figures["received_by_bridge"] >= 0.9 * figures["relayed"] > 0, figures
    assert report["traffic_not_planned"] > 0, figures
    assert summary["whole_recording"]["min_clearance_m"] >= 0.0, figures
    assert report["plan_time_p99_ms"] < CONTROL_PERIOD_MS, figures
    assert report["step_time_p99_ms"] < CONTROL_PERIOD_MS, figures
    assert report["setpoints_expired"] == 0, figures
