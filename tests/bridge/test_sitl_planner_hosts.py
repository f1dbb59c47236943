"""Where the built-in simulator's vehicles send: each `udpin:` URL's own address, or the host
`swarmcover sitl --planner-host` names for its swarm (one host per swarm, docs/MULTIHOST.md)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from bridge.apps.commands.sitl_cmd import parse_planner_hosts
from bridge.backends.builtin import build_manifest
from bridge.errors import ConfigError
from bridge.mission import load_and_resolve
from sitl.manifest import manifest_from_dict
from tests.integration.test_fly_mission_files import mission_variant


def _hosts_mission(tmp_path: Path, hosts: dict[str, str]) -> Path:
    """Example 2 with each swarm's vehicles bound on its own address (`hosts`: swarm -> address)."""
    path = mission_variant(tmp_path, 30100)
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    for swarm in data["swarms"]:
        for vehicle in swarm["vehicles"]:
            if swarm["name"] in hosts:
                vehicle["url"] = vehicle["url"].replace("127.0.0.1", hosts[swarm["name"]])
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _hosts(manifest: dict) -> list[str]:
    return [v["host"] for v in manifest["vehicles"]]


def test_vehicles_send_to_the_address_their_url_binds(tmp_path: Path) -> None:
    plan = load_and_resolve(_hosts_mission(tmp_path, {"S1": "127.0.0.2", "S2": "127.0.0.3"}))
    manifest = build_manifest(plan)
    assert _hosts(manifest) == ["127.0.0.2"] * 4 + ["127.0.0.3"] * 4
    assert manifest["bind_host"] == "127.0.0.1"  # loopback reaches loopback
    assert manifest_from_dict(manifest).vehicles[4].host == "127.0.0.3"  # the simulator takes it


def test_a_wildcard_url_sends_to_this_machine_unless_told_the_planner_host(tmp_path: Path) -> None:
    plan = load_and_resolve(_hosts_mission(tmp_path, {"S1": "0.0.0.0"}))
    assert _hosts(build_manifest(plan)) == ["127.0.0.1"] * 8
    manifest = build_manifest(plan, planner_hosts=parse_planner_hosts("S1=192.168.7.20,S2-3=192.168.7.21", plan))
    assert _hosts(manifest) == ["192.168.7.20"] * 4 + ["127.0.0.1"] * 3 + ["192.168.7.21"]
    # A planner off this machine: the simulator binds every interface, or what it is told.
    assert manifest["bind_host"] == "0.0.0.0"
    assert build_manifest(plan, planner_hosts={"*": "10.0.0.9"}, bind_host="10.0.0.2")["bind_host"] == "10.0.0.2"
    assert _hosts(build_manifest(plan, planner_hosts=parse_planner_hosts("127.0.0.5", plan))) == ["127.0.0.5"] * 8


@pytest.mark.parametrize(
    ("text", "reason"),
    [("S3=127.0.0.2", "no swarm or vehicle"), ("S1=", "expected ADDR"), ("S1=127.0.0.2,oops", "expected ADDR")],
)
def test_a_bad_planner_host_option_names_the_option(tmp_path: Path, text: str, reason: str) -> None:
    plan = load_and_resolve(mission_variant(tmp_path, 30100))
    with pytest.raises(ConfigError) as info:
        parse_planner_hosts(text, plan)
    assert info.value.field == "--planner-host" and reason in info.value.reason


def test_a_planner_host_that_is_no_ipv4_address_is_refused(tmp_path: Path) -> None:
    plan = load_and_resolve(mission_variant(tmp_path, 30100))
    with pytest.raises(ConfigError) as info:
        build_manifest(plan, planner_hosts={"S1": "planner-s1.local"})
    assert info.value.field == "--planner-host" and "IPv4" in info.value.reason


def test_the_shipped_hosts_mission_sends_each_swarm_to_its_own_address() -> None:
    plan = load_and_resolve(Path(__file__).resolve().parents[2] / "configs" / "paper_example2_geo_hosts.yaml")
    manifest = build_manifest(plan)
    assert _hosts(manifest) == ["127.0.0.2"] * 4 + ["127.0.0.3"] * 4
    assert [v["port"] for v in manifest["vehicles"]] == list(range(14540, 14548))
