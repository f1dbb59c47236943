"""The manifest format (validation naming the field, JSON round trip) and the CLI as a subprocess."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.cli import main
from sitl.manifest import (
    ManifestError,
    load_manifest,
    manifest_for_count,
    manifest_from_dict,
    manifest_to_dict,
    write_manifest,
)
from tests.sitl.conftest import HOME

ROOT = Path(__file__).resolve().parents[2]


def _vehicle(system_id: int = 1, port: int = 14540, **extra) -> dict:
    return {
        "name": f"v{system_id}",
        "system_id": system_id,
        "port": port,
        "home": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_amsl_m": 400.0},
        **extra,
    }


def test_manifest_round_trips_through_json(tmp_path: Path) -> None:
    m = manifest_for_count(3, HOME, spacing_m=7.0, base_port=20000, params={"COM_OF_LOSS_T": 0.5})
    path = tmp_path / "m.json"
    write_manifest(m, path)
    assert load_manifest(path) == m
    data = json.loads(path.read_text())
    assert [v["port"] for v in data["vehicles"]] == [20000, 20001, 20002]
    assert [v["system_id"] for v in data["vehicles"]] == [1, 2, 3]
    assert data["vehicles"][0]["params"] == {"COM_OF_LOSS_T": 0.5}
    assert manifest_from_dict(manifest_to_dict(m)) == m


def test_minimal_manifest_gets_defaults() -> None:
    m = manifest_from_dict({"vehicles": [_vehicle()]})
    assert m.physics_rate_hz == 50.0 and m.telemetry_rate_hz == 10.0 and m.gcs_port == 14550
    assert m.vehicles[0].faults.loss_in == 0.0 and m.vehicles[0].bind_port is None
    assert manifest_from_dict({"vehicles": [_vehicle()], "gcs_port": None}).gcs_port is None


@pytest.mark.parametrize(
    "data,field",
    [
        ({"vehicles": []}, "vehicles"),
        ({"vehicles": [_vehicle()], "physics_rate": 50}, "physics_rate"),
        ({"vehicles": [_vehicle(), _vehicle(1, 14541)]}, "vehicles[1].system_id"),
        ({"vehicles": [_vehicle(port=70000)]}, "vehicles[0].port"),
        ({"vehicles": [_vehicle(faults={"loss_in": 1.5})]}, "vehicles[0].faults.loss_in"),
        ({"vehicles": [_vehicle(faults={"latency": 0.1})]}, "vehicles[0].faults.latency"),
        ({"vehicles": [_vehicle(faults={"refuse_arm": "yes"})]}, "vehicles[0].faults.refuse_arm"),
        ({"vehicles": [_vehicle(home={"lat_deg": 95.0, "lon_deg": 8.0, "alt_amsl_m": 1.0})]}, "vehicles[0].home"),
        ({"vehicles": [_vehicle(home={"lat_deg": 45.0, "lon_deg": 8.0})]}, "vehicles[0].home.alt_amsl_m"),
        ({"vehicles": [_vehicle(params={"NOPE": 1})]}, "vehicles[0].params.NOPE"),
        ({"vehicles": [_vehicle(signing_key_hex="abc")]}, "vehicles[0].signing_key_hex"),
        ({"vehicles": [_vehicle()], "adsb": {"loss": -0.1}}, "adsb.loss"),
        ({"vehicles": [_vehicle()], "telemetry_rate_hz": 100.0}, "telemetry_rate_hz"),
        ({"vehicles": [_vehicle(system_id=0)]}, "vehicles[0].system_id"),
    ],
)
def test_invalid_manifest_names_the_field(data: dict, field: str) -> None:
    with pytest.raises(ManifestError) as info:
        manifest_from_dict(data)
    assert info.value.field == field


def test_bad_json_file_is_a_manifest_error(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(ManifestError, match="not valid JSON"):
        load_manifest(path)


@pytest.mark.parametrize(
    "argv,option",
    [
        (["--count", "2"], "--home"),
        (["--home", "47,8,400"], "--count"),
        (["--count", "0", "--home", "47,8,400"], "--count"),
        (["--count", "2", "--home", "47,8"], "--home"),
        (["--count", "2", "--home", "47,8,400", "--loss-in", "1.5"], "--loss-in"),
        (["--count", "2", "--home", "47,8,400", "--base-port", "70000"], "--base-port"),
        (["--count", "2", "--home", "47,8,400", "--latency-s", "-1"], "--latency-s"),
        (["--manifest", "/nonexistent/m.json"], "--manifest"),
    ],
)
def test_bad_arguments_exit_2_naming_the_option(argv: list[str], option: str, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert option in capsys.readouterr().err


def test_cli_subprocess_runs_a_manifest_until_sigterm(tmp_path: Path, free_udp_base_port) -> None:
    base = free_udp_base_port(3)
    truth_csv = tmp_path / "truth.csv"
    m = manifest_for_count(2, HOME, base_port=base)
    data = manifest_to_dict(m)
    data["gcs_port"] = base + 2
    data["ground_truth_csv"] = str(truth_csv)
    path = tmp_path / "vehicles.json"
    path.write_text(json.dumps(data))
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", base + 1))
    client.settimeout(5.0)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", "--manifest", str(path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        lines = [proc.stdout.readline() for _ in range(3)]
        assert f"system_id=1 sends_to=udp:127.0.0.1:{base} " in lines[0]
        assert f"system_id=2 sends_to=udp:127.0.0.1:{base + 1} " in lines[1]
        assert "home=47.3977420,8.5455940,488.00" in lines[0]
        assert lines[2].startswith("sitl: ready")
        data, _ = client.recvfrom(65535)
        parser = mavlink2.MAVLink(None)
        msgs = parser.parse_buffer(data)
        assert msgs and all(msg.get_srcSystem() == 2 for msg in msgs)
        time.sleep(1.2)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=5)
    finally:
        client.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "sitl: stopped" in out
    rows = list(csv.DictReader(truth_csv.open()))
    assert rows and set(rows[0]) == {
        "time_s",
        "system_id",
        "lat_deg",
        "lon_deg",
        "alt_amsl_m",
        "north_m",
        "east_m",
        "down_m",
        "vn_m_s",
        "ve_m_s",
        "vd_m_s",
        "mode",
        "armed",
    }
    assert {r["system_id"] for r in rows} == {"1", "2"}
    assert rows[-1]["mode"] == "AUTO.LOITER" and rows[-1]["armed"] == "0"


def test_console_script_reports_bad_arguments() -> None:
    exe = Path(sys.executable).with_name("swarmcover-sitl")
    if not exe.exists():
        pytest.skip("console script not installed (pip install -e .)")
    proc = subprocess.run([str(exe), "--count", "2", "--home", "nope"], capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2
    assert "--home" in proc.stderr
