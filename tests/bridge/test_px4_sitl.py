"""The px4 backend's pieces that need no running PX4: finding a build, the mission -> fleet
mapping and its refusals, the traffic reports, the truth CSV's columns, PX4 parameter codecs."""

from __future__ import annotations

import io
import os
import tarfile
from pathlib import Path

import pytest

from bridge.backends.common import TruthSample, adsb_message
from bridge.backends.px4 import (
    HOW_TO_GET_PX4,
    PX4_ENV,
    Px4NotFoundError,
    Px4VehicleSpec,
    find_px4,
    fleet_from_plan,
)
from bridge.errors import ConfigError
from bridge.mavlink import codecs
from bridge.mission import load_and_resolve

MISSION = """\
name: px4-map
origin: {{lat_deg: 52.4735, lon_deg: 13.4010, alt_amsl_m: 45.0}}
area: {{enu_m: [[0, 0], [60, 0], [60, 60], [0, 60]]}}
swarms:
  - name: S1
    radius_m: 2.0
    max_speed_m_s: 3.0
    vehicles:
      - {{start_enu_m: [10, 10]{extra0}}}
      - {{start_enu_m: [20, 10]{extra1}}}
"""


def _fake_build(root: Path, *, ports_patch: bool = True) -> Path:
    (root / "bin").mkdir(parents=True)
    (root / "bin" / "px4").write_text("#!/bin/sh\n")
    (root / "etc" / "init.d-posix").mkdir(parents=True)
    text = "udp_offboard_port_remote=14540\n"
    if ports_patch:
        text += '[ -n "$PX4_OFFBOARD_REMOTE_PORT" ] && udp_offboard_port_remote=$PX4_OFFBOARD_REMOTE_PORT\n'
    (root / "etc" / "init.d-posix" / "px4-rc.mavlink").write_text(text)
    return root


def _plan(tmp_path: Path, extra0: str = "", extra1: str = "") -> object:
    path = tmp_path / "m.yaml"
    path.write_text(MISSION.format(extra0=extra0, extra1=extra1))
    return load_and_resolve(path)


def test_find_px4_takes_a_build_folder_given_on_the_command_line(tmp_path: Path) -> None:
    build = _fake_build(tmp_path / "build" / "px4_sitl_default")
    install = find_px4(tmp_path, env={})
    assert install.root == build
    assert install.remote_ports
    assert install.source.startswith("--px4")


def test_find_px4_reads_the_environment_variable_when_no_path_is_given(tmp_path: Path) -> None:
    build = _fake_build(tmp_path / "b", ports_patch=False)
    install = find_px4(None, env={PX4_ENV: str(build)})
    assert install.root == build
    assert not install.remote_ports  # upstream scripts: only the default ports


def test_find_px4_unpacks_a_tarball_once_into_the_cache(tmp_path: Path) -> None:
    build = _fake_build(tmp_path / "src" / "dist")
    tarball = tmp_path / "px4-test-sitl.tar.gz"
    with tarfile.open(tarball, "w:gz") as archive:
        archive.add(build, arcname="dist")
    cache = tmp_path / "cache"
    first = find_px4(tarball, env={}, cache_dir=cache)
    assert (first.root / "bin" / "px4").is_file()
    mtime = first.px4_bin.stat().st_mtime_ns
    second = find_px4(tmp_path / "px4-test-sitl.tar.gz", env={}, cache_dir=cache)
    assert second.root == first.root and second.px4_bin.stat().st_mtime_ns == mtime


def test_find_px4_refuses_a_tarball_that_escapes_its_folder(tmp_path: Path) -> None:
    tarball = tmp_path / "px4-evil.tar.gz"
    with tarfile.open(tarball, "w:gz") as archive:
        data = b"owned"
        info = tarfile.TarInfo("../../escaped.txt")
        info.size = len(data)
        archive.addfile(info, io.BytesIO(data))
    with pytest.raises(tarfile.TarError):
        find_px4(tarball, env={}, cache_dir=tmp_path / "cache")
    assert not (tmp_path / "escaped.txt").exists()


def test_missing_px4_is_a_usage_error_that_says_how_to_get_it(tmp_path: Path) -> None:
    with pytest.raises(Px4NotFoundError) as err:
        find_px4(tmp_path / "nowhere", env={})
    assert err.value.field == "--px4"
    assert HOW_TO_GET_PX4 in str(err.value)
    assert isinstance(err.value, ConfigError)  # exit 2


def test_fleet_maps_each_vehicle_to_its_instance_home_and_port(tmp_path: Path) -> None:
    plan = _plan(tmp_path)
    install = find_px4(_fake_build(tmp_path / "px4"), env={})
    fleet, relays = fleet_from_plan(plan, install, truth_csv=None, log_dir=None)
    assert relays == []
    specs = fleet.vehicles
    assert [s.instance for s in specs] == [0, 1]
    assert [s.system_id for s in specs] == [1, 2]
    assert [s.offboard_remote_port for s in specs] == [14540, 14541]
    assert [s.icao_address for s in specs] == [0xC0FFEE01, 0xC0FFEE02]
    # Homes are the starts, 10 m apart east, at the origin's altitude.
    assert specs[0].home_alt_amsl_m == pytest.approx(45.0)
    assert specs[1].home_lon_deg > specs[0].home_lon_deg
    assert specs[0].home_lat_deg == pytest.approx(specs[1].home_lat_deg, abs=1e-7)


def test_refused_arm_becomes_a_real_px4_prearm_failure(tmp_path: Path) -> None:
    plan = _plan(tmp_path, extra1=", faults: {refuse_arm: true}")
    fleet, _ = fleet_from_plan(plan, find_px4(_fake_build(tmp_path / "px4"), env={}), truth_csv=None, log_dir=None)
    assert dict(fleet.vehicles[1].params) == {"COM_ARM_ODID": 2}
    assert dict(fleet.vehicles[0].params) == {}


def test_a_link_cut_puts_a_relay_between_px4_and_its_planner(tmp_path: Path) -> None:
    plan = _plan(tmp_path, extra0=", faults: {link_cut_at_s: 30.0}")
    fleet, relays = fleet_from_plan(plan, find_px4(_fake_build(tmp_path / "px4"), env={}), truth_csv=None, log_dir=None)
    try:
        assert len(relays) == 1 and relays[0].planner_port == 14540
        assert fleet.vehicles[0].offboard_remote_port == relays[0].relay_port
        assert not relays[0].cut(relays[0]._t0_s + 29.9) and relays[0].cut(relays[0]._t0_s + 30.0)
    finally:
        for relay in relays:
            relay.stop()


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (", system_id: 7", "swarms[0].vehicles[1].system_id"),
        (", faults: {loss_in: 0.2}", "swarms[0].vehicles[1].faults.loss_in"),
        (", url: 'udpout:10.0.0.2:14541'", "swarms[0].vehicles[1].url"),
    ],
)
def test_what_px4_sitl_cannot_be_is_refused_naming_the_field(tmp_path: Path, extra: str, field: str) -> None:
    plan = _plan(tmp_path, extra1=extra)
    with pytest.raises(ConfigError) as err:
        fleet_from_plan(plan, find_px4(_fake_build(tmp_path / "px4"), env={}), truth_csv=None, log_dir=None)
    assert err.value.field == field


def test_an_unpatched_build_refuses_ports_it_cannot_send_to(tmp_path: Path) -> None:
    plan = _plan(tmp_path, extra1=", url: 'udpin:127.0.0.1:15000'")
    fleet, _ = fleet_from_plan(
        plan, find_px4(_fake_build(tmp_path / "px4", ports_patch=False), env={}), truth_csv=None, log_dir=None
    )
    with pytest.raises(ConfigError, match="PX4_OFFBOARD_REMOTE_PORT"):
        fleet._check_ports()


def test_duplicate_icao_addresses_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(MISSION.format(extra0=", icao_address: 4660", extra1=", icao_address: 4660"))
    with pytest.raises(ConfigError, match=r"icao_address.*duplicate ICAO address 0x1234"):
        load_and_resolve(path)


def test_traffic_report_decodes_to_where_the_vehicle_is() -> None:
    spec = Px4VehicleSpec(
        name="S2-1",
        instance=5,
        home_lat_deg=52.0,
        home_lon_deg=13.0,
        home_alt_amsl_m=45.0,
        offboard_remote_port=14545,
        icao_address=0xC0FFEE06,
    )
    sample = TruthSample(
        received_s=0.0, lat_deg=52.4736123, lon_deg=13.4012345, alt_amsl_m=65.25, vel_ned_m_s=(1.0, -1.0, -0.5)
    )
    from pymavlink.dialects.v20 import common as mavlink2

    packer = mavlink2.MAVLink(None, srcSystem=200, srcComponent=1)
    msg = packer.parse_char(adsb_message(spec, sample).pack(packer))
    report = codecs.decode_traffic_report(msg)
    assert report.icao_address == 0xC0FFEE06
    assert report.has_position
    assert report.lat_deg == pytest.approx(52.4736123, abs=1e-7)
    assert report.lon_deg == pytest.approx(13.4012345, abs=1e-7)
    assert report.alt_m == pytest.approx(65.25, abs=1e-3)
    vn, ve = report.vel_ne_m_s
    assert vn == pytest.approx(1.0, abs=0.02) and ve == pytest.approx(-1.0, abs=0.02)
    assert msg.callsign == "S21"


def test_truth_csv_columns_are_the_built_in_simulators() -> None:
    from bridge.backends.common import TRUTH_CSV_HEADER
    from sitl.simulator import TRUTH_CSV_HEADER as SITL_HEADER

    assert TRUTH_CSV_HEADER == SITL_HEADER


@pytest.mark.parametrize("value", [0, 5, -1, 2**31 - 1])
def test_int32_params_travel_byte_wise_as_px4_sends_them(value: int) -> None:
    carried = codecs.encode_param_value(value, codecs.MavParamType.INT32)

    class Msg:
        param_id = b"COM_OBL_RC_ACT\x00\x00"
        param_value = carried
        param_type = int(codecs.MavParamType.INT32)

    decoded = codecs.decode_param_value(Msg)
    assert decoded.name == "COM_OBL_RC_ACT"
    assert decoded.value == value


def test_px4_strategy_asks_for_hold_on_offboard_loss() -> None:
    from bridge.autopilots.px4 import Px4Autopilot

    requests = {
        r.name: r.value
        for r in Px4Autopilot().failsafe_params(offboard_loss_action="hold", offboard_loss_timeout_s=1.0)
    }
    assert requests == {"COM_OBL_RC_ACT": 5.0, "COM_OF_LOSS_T": 1.0}
    assert os.environ.get("PX4_PARAM_COM_OBL_RC_ACT") is None  # set over MAVLink, not at boot


def _north_pair_mission(tmp_path: Path, north_a_m: float, north_b_m: float) -> object:
    path = tmp_path / "pair.yaml"
    path.write_text(
        MISSION.format(extra0="", extra1="")
        .replace("[10, 10]", f"[10, {north_a_m}]")
        .replace("[20, 10]", f"[10, {north_b_m}]")
    )
    return load_and_resolve(path)


def test_starts_that_sih_float32_homes_would_overlap_are_refused_naming_the_vehicle(tmp_path: Path) -> None:
    # PX4 SITL starts each vehicle at its home rounded to float32 (SIH_LOC_LAT0 is a float
    # parameter): 3.8e-6 deg of latitude, 0.42 m, per step at 52.47 N. Find two starts 4.05 m
    # apart (radii 2 m: 0.05 m of clearance in the mission) whose float32 latitudes are closer
    # than 4 m, by that rounding alone, and a pair it keeps apart.
    import numpy as np

    lat0, m_per_deg = 52.4735, 111_250.0

    def rounded_gap_m(north_m: float) -> float:
        a = np.float32(lat0 + north_m / m_per_deg)
        b = np.float32(lat0 + (north_m + 4.05) / m_per_deg)
        return (float(b) - float(a)) * m_per_deg

    norths = np.arange(5.0, 50.0, 0.037)
    overlapping = next(n for n in norths if rounded_gap_m(n) < 3.9)
    apart = next(n for n in norths if rounded_gap_m(n) > 4.1)
    install = find_px4(_fake_build(tmp_path / "px4"), env={})
    with pytest.raises(ConfigError) as err:
        fleet_from_plan(
            _north_pair_mission(tmp_path, overlapping, overlapping + 4.05), install, truth_csv=None, log_dir=None
        )
    assert err.value.field == "swarms[0].vehicles[1]"
    assert "float32" in str(err.value) and "S1-0" in str(err.value)
    fleet, _ = fleet_from_plan(
        _north_pair_mission(tmp_path, apart, apart + 4.05), install, truth_csv=None, log_dir=None
    )
    assert len(fleet.vehicles) == 2
