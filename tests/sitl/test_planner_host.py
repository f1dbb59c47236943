"""A vehicle that sends to a planner on another host: the manifest's `host` and `bind_host`, the CLI's
`--planner-host` / `--bind-host`, and one vehicle heard on another loopback address (Linux routes
all of 127.0.0.0/8 on `lo`: the stand-in for another machine, docs/MULTIHOST.md)."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.cli import build_parser, manifest_from_args
from sitl.link import UdpLink
from sitl.manifest import ManifestError, manifest_for_count, manifest_from_dict, manifest_to_dict
from tests.sitl.conftest import HOME


def _vehicle(system_id: int = 1, port: int = 14540, **extra) -> dict:
    home = {"lat_deg": 47.0, "lon_deg": 8.0, "alt_amsl_m": 400.0}
    return {"name": f"v{system_id}", "system_id": system_id, "port": port, "home": home, **extra}


def test_vehicles_send_to_127_0_0_1_and_bind_it_by_default() -> None:
    m = manifest_from_dict({"vehicles": [_vehicle()]})
    assert m.bind_host == "127.0.0.1" and m.vehicles[0].host == "127.0.0.1"


def test_host_and_bind_host_round_trip_through_json() -> None:
    m = manifest_from_dict(
        {"bind_host": "0.0.0.0", "vehicles": [_vehicle(1, host="192.168.7.20"), _vehicle(2, host="192.168.7.21")]}
    )
    assert [v.host for v in m.vehicles] == ["192.168.7.20", "192.168.7.21"]
    assert manifest_from_dict(manifest_to_dict(m)) == m


def test_the_same_port_on_two_hosts_is_two_planners_and_on_one_host_a_shared_endpoint() -> None:
    m = manifest_from_dict({"vehicles": [_vehicle(1, 14540, host="127.0.0.2"), _vehicle(2, 14540, host="127.0.0.3")]})
    assert len(m.vehicles) == 2
    # Two vehicles sending to one planner endpoint (a radio, a router): told apart by system id.
    shared = manifest_from_dict(
        {"vehicles": [_vehicle(1, 14540, host="127.0.0.2"), _vehicle(2, 14540, host="127.0.0.2")]}
    )
    assert [(v.host, v.port) for v in shared.vehicles] == [("127.0.0.2", 14540)] * 2
    with pytest.raises(ManifestError, match="duplicate system id 1") as info:
        manifest_from_dict({"vehicles": [_vehicle(1, 14540, host="127.0.0.2"), _vehicle(1, 14540, host="127.0.0.2")]})
    assert info.value.field == "vehicles[1].system_id"


@pytest.mark.parametrize(
    ("data", "field", "reason"),
    [
        ({"vehicles": [_vehicle(host="planner.local")]}, "vehicles[0].host", "IPv4 address"),
        ({"vehicles": [_vehicle(host=7)]}, "vehicles[0].host", "IPv4 address"),
        ({"vehicles": [_vehicle(host="0.0.0.0")]}, "vehicles[0].host", "not 0.0.0.0"),
        ({"vehicles": [_vehicle(host="10.0.0.5")]}, "vehicles[0].host", "give bind_host 0.0.0.0"),
        ({"bind_host": "::1", "vehicles": [_vehicle()]}, "bind_host", "IPv4 address"),
    ],
)
def test_a_host_that_cannot_work_is_refused_naming_the_field(data: dict, field: str, reason: str) -> None:
    with pytest.raises(ManifestError) as info:
        manifest_from_dict(data)
    assert info.value.field == field and reason in info.value.reason


def test_cli_planner_host_and_bind_host_reach_every_vehicle(tmp_path) -> None:
    parser = build_parser()
    args = parser.parse_args(
        ["--count", "3", "--home", "47,8,400", "--planner-host", "10.1.2.3", "--bind-host", "0.0.0.0"]
    )
    m = manifest_from_args(args, parser)
    assert m.bind_host == "0.0.0.0" and {v.host for v in m.vehicles} == {"10.1.2.3"}
    # Over a manifest: the two change together (a remote host alone would be refused).
    path = tmp_path / "m.json"
    from sitl.manifest import write_manifest

    write_manifest(manifest_for_count(2, HOME), path)
    args = parser.parse_args(["--manifest", str(path), "--planner-host", "10.1.2.3", "--bind-host", "0.0.0.0"])
    m = manifest_from_args(args, parser)
    assert m.bind_host == "0.0.0.0" and {v.host for v in m.vehicles} == {"10.1.2.3"}


def test_cli_remote_planner_host_without_bind_host_is_a_usage_error(capsys) -> None:
    parser = build_parser()
    args = parser.parse_args(["--count", "1", "--home", "47,8,400", "--planner-host", "10.1.2.3"])
    with pytest.raises(SystemExit) as info:
        manifest_from_args(args, parser)
    assert info.value.code == 2
    assert "--planner-host" in capsys.readouterr().err


def test_a_vehicle_is_heard_on_another_loopback_address_and_hears_the_answer() -> None:
    """The planner bound on 127.0.0.2 (another 'host'), the vehicle on 127.0.0.1."""
    planner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    planner.bind(("127.0.0.2", 0))
    planner.settimeout(2.0)
    link = UdpLink(
        1,
        client_port=planner.getsockname()[1],
        client_host="127.0.0.2",
        bind_port=None,
        gcs_port=None,
        loss_in=0.0,
        loss_out=0.0,
        latency_s=0.0,
        rng=np.random.default_rng(0),
    )
    try:
        hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
        link.send([hb], 0.0)
        data, sender = planner.recvfrom(65535)
        assert sender == ("127.0.0.1", link.bound_port)
        parser = mavlink2.MAVLink(None)
        assert [m.get_type() for m in parser.parse_buffer(data)] == ["HEARTBEAT"]
        gcs = mavlink2.MAVLink(None, 255, 190)
        planner.sendto(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(gcs), sender)
        deadline = time.monotonic() + 2.0
        got: list = []
        while not got and time.monotonic() < deadline:
            got = link.receive(0.0)
            time.sleep(0.01)
        assert got and got[0][1] == planner.getsockname()
    finally:
        link.close()
        planner.close()
