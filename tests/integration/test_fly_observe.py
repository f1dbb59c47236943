"""An `observe:` feed: a read-only MAVLink link a swarm's planner watches for traffic.

Here the feed is the simulator's GCS watch stream (every vehicle streams there, ADS-B included).
`fly --swarm S1` must take traffic reports from it as well as from its own vehicles, and never
send anything on it. The stream reaches the bridge through a relay owned by the test, so what
the bridge sends back on the feed is counted on the wire, not only by the bridge's own counters.
"""

from __future__ import annotations

import json
import select
import socket
import threading
import time
from pathlib import Path

import yaml
from pymavlink import mavutil

from bridge.backends.builtin import SimulatorProcess, build_manifest, write_manifest
from bridge.mission import load_and_resolve
from tests.integration.test_fly_mission_files import mission_variant, swarmcover, vehicle_count

LOOPBACK = "127.0.0.1"


class FeedRelay:
    """Forwards what arrives on `listen_port` to `LOOPBACK:target_port` from a socket of its own,
    and counts the datagrams that come back to that socket: whatever the feed's listener sends.
    """

    def __init__(self, listen_port: int, target_port: int) -> None:
        self.target = (LOOPBACK, target_port)
        self.forwarded = 0
        self.returned = 0
        self.returned_from: set[tuple[str, int]] = set()
        self._inbound = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._inbound.bind((LOOPBACK, listen_port))
        self._outbound = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._outbound.bind((LOOPBACK, 0))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="feed-relay", daemon=True)

    def __enter__(self) -> FeedRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._inbound.close()
        self._outbound.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._inbound, self._outbound], [], [], 0.1)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue  # ICMP port-unreachable from a send before the listener was up
                if sock is self._inbound:
                    try:
                        self._outbound.sendto(data, self.target)
                        self.forwarded += 1
                    except OSError:
                        pass
                else:
                    self.returned += 1
                    self.returned_from.add(addr)


def test_feed_relay_counts_what_the_listener_sends(free_udp_base_port) -> None:
    # The wire check below can fail: a listener on the feed that answers is counted.
    base = free_udp_base_port(2)
    listener = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:{base + 1}", source_system=255)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with FeedRelay(base, base + 1) as relay:
            heartbeat = listener.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(listener.mav)
            sender.sendto(heartbeat, (LOOPBACK, base))
            assert listener.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0) is not None
            listener.mav.heartbeat_send(6, 8, 0, 0, 0)  # to the relay: the last address heard
            for _ in range(50):
                if relay.returned:
                    break
                time.sleep(0.05)
        assert relay.forwarded == 1 and relay.returned == 1, (relay.forwarded, relay.returned)
        assert relay.returned_from == {(LOOPBACK, base + 1)}
    finally:
        sender.close()
        listener.close()


def test_fly_takes_traffic_from_an_observe_feed(tmp_path: Path, free_udp_base_port) -> None:
    base = free_udp_base_port(vehicle_count() + 2)
    watch_port = base + vehicle_count()  # the simulator's GCS stream goes to the relay here
    feed_port = watch_port + 1  # and the relay forwards it to the bridge's observe feed here
    mission = mission_variant(tmp_path, base)
    data = yaml.safe_load(mission.read_text())
    data["sitl"] = {"gcs_port": watch_port}
    data["swarms"][0]["observe"] = [f"udpin:{LOOPBACK}:{feed_port}"]
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    plan = load_and_resolve(mission)
    manifest = build_manifest(plan, ground_truth_csv=tmp_path / "truth.csv")
    assert manifest["gcs_port"] == watch_port
    with FeedRelay(watch_port, feed_port) as relay:
        sim = SimulatorProcess(write_manifest(manifest, tmp_path / "manifest.json")).start()
        try:
            report_path = tmp_path / "report.json"
            result = swarmcover(
                "fly",
                str(mission),
                "--swarm",
                "S1",
                "--duration",
                "1",
                "--no-live",
                "--report",
                str(report_path),
                timeout_s=120,
            )
        finally:
            sim.stop()
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads(report_path.read_text())
    feed = f"observe:udpin:{LOOPBACK}:{feed_port}"
    assert report["traffic_reports"].get(feed, 0) > 0, report["traffic_reports"]
    assert all(report["traffic_reports"].get(f"S1-{i}", 0) > 0 for i in range(4))
    # Read-only: it received the watch stream and sent nothing at all (no heartbeat, no
    # setpoint, no command, no stream request), by the bridge's own count and on the wire.
    assert relay.forwarded > 0
    assert report["observers"][feed]["received"] > 0, report["observers"]
    assert report["observers"][feed]["sent"] == 0, report["observers"]
    assert relay.returned == 0, (relay.returned, relay.returned_from)
