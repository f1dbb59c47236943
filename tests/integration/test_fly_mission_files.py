"""Mission files for the flight tests (fast variants on free ports), and the manifest they give.

The helpers here are imported by the other `test_fly_*` / `test_demo*` modules; the tests here
need no sockets: they check the mission -> simulator manifest conversion.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from bridge.backends.builtin import build_manifest
from bridge.errors import ConfigError
from bridge.mission import load_and_resolve

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


def mission_variant(
    tmp_path: Path,
    base_port: int,
    *,
    source: str = "paper_example2_geo.yaml",
    altitude_m: float | None = 5.0,
    faults: dict[int, dict[str, Any]] | None = None,
    name: str = "mission.yaml",
) -> Path:
    """A copy of a shipped mission with every vehicle on 127.0.0.1:base_port+i and a low altitude.

    `faults` maps a global vehicle index to simulator fault knobs. Area files are copied along.
    """
    data = yaml.safe_load((CONFIGS / source).read_text(encoding="utf-8"))
    i = 0
    for swarm in data["swarms"]:
        if altitude_m is not None:
            swarm["altitude_m"] = altitude_m
        for vehicle in swarm["vehicles"]:
            vehicle["url"] = f"udpin:127.0.0.1:{base_port + i}"
            if faults and i in faults:
                vehicle["faults"] = faults[i]
            i += 1
    area_file = data["area"].get("file")
    if area_file:
        target = tmp_path / area_file
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(CONFIGS / area_file, target)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def vehicle_count(source: str = "paper_example2_geo.yaml") -> int:
    """Vehicles in a shipped mission."""
    data = yaml.safe_load((CONFIGS / source).read_text(encoding="utf-8"))
    return sum(len(s["vehicles"]) for s in data["swarms"])


def read_truth(path: Path) -> list[dict[str, str]]:
    """The simulator's ground-truth rows (flushed about once a second)."""
    import csv

    if not path.exists():
        return []
    with path.open(newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def last_truth_by_vehicle(rows: list[dict[str, str]]) -> dict[int, dict[str, str]]:
    """The latest row of each system id."""
    out: dict[int, dict[str, str]] = {}
    for row in rows:
        out[int(row["system_id"])] = row
    return out


def wait_for_truth(path: Path, predicate, *, timeout_s: float, what: str) -> dict[int, dict[str, str]]:
    """Poll the ground truth until `predicate(latest rows by system id)` holds."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        latest = last_truth_by_vehicle(read_truth(path))
        if latest and predicate(latest):
            return latest
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def swarmcover(*args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess[str]:
    """Run the real CLI in a subprocess."""
    return subprocess.run(
        [sys.executable, "-m", "bridge.apps.cli", *args], capture_output=True, text=True, timeout=timeout_s
    )


def heartbeat_modes(ports: list[int], *, timeout_s: float = 5.0) -> dict[int, tuple[int, bool]]:
    """Listen on each vehicle port as the planner did; returns system id -> (custom_mode, armed)."""
    from pymavlink.dialects.v20 import common as mavlink

    socks = []
    out: dict[int, tuple[int, bool]] = {}
    try:
        for port in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("127.0.0.1", port))
            s.settimeout(0.05)
            socks.append(s)
        parsers = [mavlink.MAVLink(None) for _ in socks]
        for p in parsers:
            p.robust_parsing = True
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(out) < len(ports):
            for s, parser in zip(socks, parsers):
                try:
                    data = s.recv(65535)
                except (socket.timeout, BlockingIOError):
                    continue
                for msg in parser.parse_buffer(data) or []:
                    if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                        out[msg.get_srcSystem()] = (int(msg.custom_mode), bool(msg.base_mode & 128))
    finally:
        for s in socks:
            s.close()
    return out


# --- tests (no sockets) --------------------------------------------------------------------
def test_manifest_places_each_vehicle_home_at_its_start_and_port(tmp_path: Path) -> None:
    mission = mission_variant(tmp_path, 30000, faults={1: {"refuse_arm": True}})
    plan = load_and_resolve(mission)
    manifest = build_manifest(plan, ground_truth_csv=tmp_path / "truth.csv")
    assert [v["port"] for v in manifest["vehicles"]] == list(range(30000, 30008))
    assert [v["system_id"] for v in manifest["vehicles"]] == list(range(1, 9))
    assert manifest["vehicles"][1]["faults"] == {"refuse_arm": True}
    # Homes converted back to mission ENU are the starts (independent path: the frame's forward map).
    for v, entry in zip(plan.vehicles, manifest["vehicles"]):
        home = entry["home"]
        enu = plan.frame.geodetic_to_enu(home["lat_deg"], home["lon_deg"], home["alt_amsl_m"])
        assert np.allclose(enu[:2], v.start_enu_m, atol=1e-3)
    json.dumps(manifest)  # JSON-ready


def test_manifest_refuses_a_non_udpin_url(tmp_path: Path) -> None:
    mission = mission_variant(tmp_path, 30000)
    data = yaml.safe_load(mission.read_text())
    data["swarms"][0]["vehicles"][0]["url"] = "tcp:127.0.0.1:5760"
    mission.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"swarms\[0\]\.vehicles\[0\]\.url"):
        build_manifest(load_and_resolve(mission))


def test_fly_unknown_swarm_is_a_config_error_exit_2(tmp_path: Path) -> None:
    mission = mission_variant(tmp_path, 30000)
    result = swarmcover("fly", str(mission), "--swarm", "nope", "--no-live", timeout_s=60)
    assert result.returncode == 2
    assert "--swarm" in result.stderr and "nope" in result.stderr
