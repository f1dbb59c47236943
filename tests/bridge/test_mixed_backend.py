"""A mission flown on PX4 and ArduCopter together, without running either: which backend flies
each vehicle (``--autopilot S1=px4,S2=ardupilot``), the two fleets hearing each other's traffic,
one ground-truth CSV under one clock, and the link relay both backends cut (real UDP sockets)."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from bridge.apps.demo import Backend, autopilots_of_vehicles
from bridge.apps.flown import read_ground_truth
from bridge.backends.common import LinkCutRelay, TrafficPeers, TruthRecorder, TruthRow, TruthSample, heard_vehicles
from bridge.errors import ConfigError
from bridge.mission import load_and_resolve
from tests.bridge.test_ardupilot import _fake_build as fake_ardupilot_build
from tests.bridge.test_px4_sitl import _fake_build as fake_px4_build

MISSION = """\
name: mixed
origin: {lat_deg: 52.4735, lon_deg: 13.4010, alt_amsl_m: 45.0}
area: {enu_m: [[0, 0], [60, 0], [60, 60], [0, 60]]}
swarms:
  - name: S1
    radius_m: 2.0
    max_speed_m_s: 3.0
    vehicles:
      - {start_enu_m: [10, 10]}
      - {start_enu_m: [20, 10]}
  - name: S2
    radius_m: 2.0
    max_speed_m_s: 3.0
    vehicles:
      - {start_enu_m: [10, 50]}
      - {start_enu_m: [20, 50]}
"""


@pytest.fixture
def plan(tmp_path: Path) -> object:
    path = tmp_path / "mixed.yaml"
    path.write_text(MISSION)
    return load_and_resolve(path)


def test_one_autopilot_for_all_or_a_mix_by_swarm_and_vehicle(plan: object) -> None:
    assert set(autopilots_of_vehicles(plan, "px4").values()) == {"px4"}
    assert autopilots_of_vehicles(plan, "S1=px4,S2=ardupilot") == {
        "S1-0": "px4",
        "S1-1": "px4",
        "S2-0": "ardupilot",
        "S2-1": "ardupilot",
    }
    # Within a swarm: a vehicle's entry wins over its swarm's.
    assert autopilots_of_vehicles(plan, "S1=px4, S1-1=ardupilot, S2=ardupilot")["S1-1"] == "ardupilot"


@pytest.mark.parametrize(
    ("value", "says"),
    [
        ("S1=px4", "S2-0 has no autopilot"),
        ("S1=px4,S3=ardupilot", "'S3' is neither a swarm"),
        ("S1=builtin,S2=px4", "a mix takes px4 or ardupilot"),
        ("S1=px4,S1=ardupilot,S2=px4", "S1 is given twice"),
        ("S1=px4,S2", "is not NAME=AUTOPILOT"),
        ("inav", "unknown autopilot 'inav'"),
    ],
)
def test_a_wrong_mix_is_a_usage_error_naming_autopilot(plan: object, value: str, says: str) -> None:
    with pytest.raises(ConfigError) as err:
        autopilots_of_vehicles(plan, value)
    assert err.value.field == "--autopilot" and says in err.value.reason


def test_a_mixed_backend_splits_the_fleet_and_cross_feeds_the_traffic(plan: object, tmp_path: Path) -> None:
    backend = Backend(
        plan,
        "S1=px4,S2=ardupilot",
        tmp_path / "out",
        px4_path=str(fake_px4_build(tmp_path / "px4")),
        ardupilot_path=str(fake_ardupilot_build(tmp_path / "ap")),
    )
    px4, ardupilot = backend._fleets["px4"], backend._fleets["ardupilot"]
    assert [v.name for v in px4.vehicles] == ["S1-0", "S1-1"]
    assert [v.instance for v in px4.vehicles] == [0, 1]  # PX4's instance = the mission index (system id - 1)
    assert [(v.name, v.system_id) for v in ardupilot.vehicles] == [("S2-0", 3), ("S2-1", 4)]
    # Each fleet's receivers hear the other's vehicles, and neither writes its own truth CSV.
    assert [p.vehicles for p in px4.traffic_peers] == [ardupilot.vehicles]
    assert [p.vehicles for p in ardupilot.traffic_peers] == [px4.vehicles]
    assert px4.truth_csv is None and ardupilot.truth_csv is None and backend._recorder is not None
    assert "PX4" in backend.label and "ArduCopter" in backend.label


def _sample(lat_deg: float, received_s: float | None = None) -> TruthSample:
    return TruthSample(
        received_s=time.monotonic() if received_s is None else received_s,
        lat_deg=lat_deg,
        lon_deg=13.4010,
        alt_amsl_m=55.0,
        vel_ned_m_s=(0.0, 0.0, 0.0),
    )


def test_receivers_hear_their_own_fleet_and_their_peers() -> None:
    class Spec:
        def __init__(self, name: str, system_id: int) -> None:
            self.name, self.system_id, self.icao_address = name, system_id, 0xC00000 + system_id

    own, peer = [Spec("S1-0", 1), Spec("S1-1", 2)], (Spec("S2-0", 3), Spec("S2-1", 4))
    heard = heard_vehicles(
        own, {"S1-0": _sample(52.47)}, [TrafficPeers(vehicles=peer, estimates=lambda: {"S2-1": _sample(52.48)})]
    )
    # Only vehicles with a fresh report are heard (S1-1 and S2-0 are silent).
    assert [v.name for v, _ in heard] == ["S1-0", "S2-1"]


def test_one_recorder_writes_both_fleets_under_one_clock(plan: object, tmp_path: Path) -> None:
    home = (52.4735, 13.4010, 45.0)
    rows_px4 = [
        TruthRow(1, _sample(52.4736), "OFFBOARD", True, home),
        TruthRow(2, _sample(52.4737), "OFFBOARD", True, home),
    ]
    rows_ap = [TruthRow(3, _sample(52.4738), "GUIDED", True, home), TruthRow(4, _sample(52.4739), "GUIDED", True, home)]
    recorder = TruthRecorder(tmp_path / "truth.csv", [lambda now_s: rows_px4, lambda now_s: rows_ap]).start()
    time.sleep(0.55)
    recorder.stop()
    truth = read_ground_truth(tmp_path / "truth.csv", plan)
    # Every instant holds every vehicle, so the demo's reader keeps them all (about 10 Hz).
    assert 4 <= len(truth["time_s"]) <= 7
    assert list(truth["mode"][-1]) == ["OFFBOARD", "OFFBOARD", "GUIDED", "GUIDED"]


def test_the_link_relay_learns_the_autopilots_address_and_cuts_both_ways() -> None:
    planner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    planner.bind(("127.0.0.1", 0))
    planner.settimeout(2.0)
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", 0))  # ArduCopter's udpclient: a port of the system's choosing
    autopilot.settimeout(2.0)
    relay = LinkCutRelay(planner_port=planner.getsockname()[1], name="S2-0").start()
    try:
        autopilot.sendto(b"heartbeat", ("127.0.0.1", relay.relay_port))
        data, via = planner.recvfrom(100)
        assert data == b"heartbeat"
        planner.sendto(b"setpoint", via)  # the planner answers whoever sent (the relay)
        assert autopilot.recvfrom(100)[0] == b"setpoint"
        relay.cut_now()
        autopilot.sendto(b"lost", ("127.0.0.1", relay.relay_port))
        planner.sendto(b"lost too", via)
        time.sleep(0.3)
        assert relay.dropped == 2
        planner.settimeout(0.2)
        with pytest.raises(TimeoutError):
            planner.recvfrom(100)
    finally:
        relay.stop()
        planner.close()
        autopilot.close()
