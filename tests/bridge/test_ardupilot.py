"""ArduCopter strategy and the ardupilot backend's pieces that need no running ArduPilot: mode
numbers and commands, GUID_TIMEOUT sizing, per-vehicle strategy choice, finding a build, the
mission -> fleet mapping and its refusals."""

from __future__ import annotations

import tarfile
from pathlib import Path

import pytest

from bridge.autopilots import autopilot_for
from bridge.autopilots.ardupilot import (
    GUID_TIMEOUT_MAX_S,
    ArduPilotAutopilot,
    CopterMode,
    guid_timeout_s,
)
from bridge.backends.ardupilot import (
    ARDUPILOT_ENV,
    HOW_TO_GET_ARDUPILOT,
    ArduPilotNotFoundError,
    find_ardupilot,
    fleet_from_plan,
    free_instances,
    instance_ports,
)
from bridge.backends.ardupilot_monitor import truth_mode_name
from bridge.backends.common import port_free
from bridge.errors import ConfigError
from bridge.flight.startup import _choose_autopilot
from bridge.mavlink.codecs import Heartbeat, MavCmd, MavModeFlag
from bridge.mission import load_and_resolve


def _hb(custom_mode: int, *, base_mode: int = 1 | 128, autopilot: int = 3) -> Heartbeat:
    return Heartbeat(1, 1, autopilot, 2, base_mode, custom_mode, 4)


def test_copter_mode_numbers_are_arducopters_mode_h() -> None:
    assert (
        CopterMode.STABILIZE,
        CopterMode.GUIDED,
        CopterMode.LOITER,
        CopterMode.RTL,
        CopterMode.LAND,
        CopterMode.BRAKE,
    ) == (0, 4, 5, 6, 9, 17)


def test_mode_predicates_and_names_read_custom_mode_directly() -> None:
    ap = ArduPilotAutopilot()
    assert ap.is_offboard(_hb(4)) and ap.mode_name(_hb(4)) == "GUIDED"
    assert ap.is_hold(_hb(17)) and not ap.is_offboard(_hb(17))
    assert ap.mode_name(_hb(9)) == "LAND"
    assert ap.mode_name(_hb(99)) == "MODE(99)"
    # Without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED the number means nothing.
    assert ap.mode_name(_hb(4, base_mode=128)) == "UNKNOWN" and not ap.is_offboard(_hb(4, base_mode=128))


def test_commands_are_do_set_mode_with_the_mode_number_in_param2() -> None:
    ap = ArduPilotAutopilot()
    for cmd, mode in ((ap.set_offboard(), 4), (ap.set_hold(), 17), (ap.land(), 9), (ap.return_to_launch(), 6)):
        assert cmd.command == MavCmd.DO_SET_MODE
        assert cmd.params[:2] == (float(MavModeFlag.CUSTOM_MODE_ENABLED), float(mode))
    assert ap.arm().params[0] == 1.0 and ap.disarm(force=True).params[1] == 21196.0


def test_takeoff_altitude_is_relative_to_home() -> None:
    ap = ArduPilotAutopilot()
    cmd = ap.takeoff(alt_amsl_m=65.0, home_alt_amsl_m=45.0)
    assert cmd.command == MavCmd.NAV_TAKEOFF and cmd.params[6] == pytest.approx(20.0)
    with pytest.raises(ValueError):
        ap.takeoff(alt_amsl_m=65.0)


@pytest.mark.parametrize("period_s, expected_s", [(0.1, 0.4), (0.05, 0.3), (0.2, 0.5), (0.25, 0.5), (1.0, 1.3)])
def test_guid_timeout_is_the_smallest_tenth_above_period_plus_jitter(period_s: float, expected_s: float) -> None:
    got = guid_timeout_s(period_s)
    assert got == pytest.approx(expected_s)
    assert got > period_s + 0.2  # strictly above: a healthy stream never runs into it
    assert got - 0.1 <= period_s + 0.2 + 1e-9  # and the smallest such value on its 0.1 s grid


def test_guid_timeout_stays_in_arducopters_range() -> None:
    assert guid_timeout_s(10.0) == GUID_TIMEOUT_MAX_S
    assert guid_timeout_s(0.0, jitter_s=0.0) == pytest.approx(0.1)


def test_failsafe_params_hold_sets_only_guid_timeout_land_adds_the_gcs_failsafe() -> None:
    ap = ArduPilotAutopilot()
    hold = ap.failsafe_params(offboard_loss_action="hold", offboard_loss_timeout_s=1.0, control_period_s=0.1)
    assert [(r.name, r.value) for r in hold] == [("GUID_TIMEOUT", pytest.approx(0.4))]
    land = {r.name: r.value for r in ap.failsafe_params(offboard_loss_action="land", offboard_loss_timeout_s=1.0)}
    assert land["FS_GCS_ENABLE"] == 5.0 and land["FS_GCS_TIMEOUT"] == 2.0  # ArduCopter's minimum


def test_each_vehicle_gets_its_firmwares_strategy_from_its_heartbeat() -> None:
    assert autopilot_for(_hb(4)).name == "ArduPilot"
    assert autopilot_for(_hb(0, autopilot=12)).name == "PX4"
    assert autopilot_for(_hb(0, autopilot=8)) is None
    assert _choose_autopilot(None, _hb(4, autopilot=3)).name == "ArduPilot"
    # A forced strategy is refused for another firmware's heartbeat (preflight names it).
    assert _choose_autopilot(ArduPilotAutopilot(), _hb(0, autopilot=12)) is None


MISSION = """\
name: ardupilot-map
origin: {{lat_deg: 52.4735, lon_deg: 13.4010, alt_amsl_m: 45.0}}
area: {{enu_m: [[0, 0], [60, 0], [60, 60], [0, 60]]}}
swarms:
  - name: S1
    radius_m: 2.0
    max_speed_m_s: 3.0
    vehicles:
      - {{start_enu_m: [10, 10]{extra0}}}
      - {{start_enu_m: [20, 10], system_id: 7}}
"""


def _fake_build(root: Path) -> Path:
    root.mkdir(parents=True)
    (root / "arducopter").write_text("#!/bin/sh\n")
    (root / "copter.parm").write_text("FRAME_CLASS 1\n")
    return root


def _plan(tmp_path: Path, extra0: str = "") -> object:
    path = tmp_path / "m.yaml"
    path.write_text(MISSION.format(extra0=extra0))
    return load_and_resolve(path)


def test_find_ardupilot_takes_a_folder_the_environment_or_a_tarball(tmp_path: Path) -> None:
    build = _fake_build(tmp_path / "bin")
    assert find_ardupilot(tmp_path, env={}).root == build  # the folder's bin/
    assert find_ardupilot(None, env={ARDUPILOT_ENV: str(build)}).root == build
    tarball = tmp_path / "ardupilot-sitl-copter-9.9.tar.gz"
    with tarfile.open(tarball, "w:gz") as archive:
        archive.add(build, arcname="ardupilot-sitl-copter-9.9")
    shelf = tmp_path / "shelf"
    shelf.mkdir()
    tarball.rename(shelf / tarball.name)
    unpacked = find_ardupilot(shelf, env={}, cache_dir=tmp_path / "cache")
    assert (unpacked.root / "arducopter").is_file() and (unpacked.root / "copter.parm").is_file()


def test_missing_ardupilot_is_a_usage_error_that_says_how_to_get_it(tmp_path: Path) -> None:
    with pytest.raises(ArduPilotNotFoundError) as err:
        find_ardupilot(tmp_path / "nowhere", env={})
    assert err.value.field == "--ardupilot" and HOW_TO_GET_ARDUPILOT in str(err.value)
    assert isinstance(err.value, ConfigError)  # exit 2
    (tmp_path / "empty").mkdir()
    with pytest.raises(ArduPilotNotFoundError):
        find_ardupilot(tmp_path / "empty", env={})


def test_fleet_keeps_the_missions_system_ids_homes_and_planner_ports(tmp_path: Path) -> None:
    plan = _plan(tmp_path)
    fleet, relays = fleet_from_plan(
        plan, find_ardupilot(_fake_build(tmp_path / "ap"), env={}), truth_csv=None, log_dir=None
    )
    assert relays == []
    specs = fleet.vehicles
    assert [s.system_id for s in specs] == [1, 7]  # any id: ArduCopter takes --sysid
    assert [s.planner_port for s in specs] == [14540, 14541]
    assert specs[0].home_alt_amsl_m == pytest.approx(45.0) and specs[1].home_lon_deg > specs[0].home_lon_deg


def test_fleet_refuses_a_remote_url_and_builtin_fault_knobs_naming_the_field(tmp_path: Path) -> None:
    install = find_ardupilot(_fake_build(tmp_path / "ap"), env={})
    with pytest.raises(ConfigError) as err:
        fleet_from_plan(_plan(tmp_path, ", url: 'udpout:10.0.0.2:14550'"), install, truth_csv=None, log_dir=None)
    assert err.value.field == "swarms[0].vehicles[0].url"
    with pytest.raises(ConfigError) as err:
        fleet_from_plan(_plan(tmp_path, ", faults: {loss_in: 0.1}"), install, truth_csv=None, log_dir=None)
    assert err.value.field == "swarms[0].vehicles[0].faults.loss_in"
    assert "refuse_arm" in err.value.reason  # what the backend does offer


def test_refuse_arm_and_a_link_cut_are_real_ardupilot_faults(tmp_path: Path) -> None:
    install = find_ardupilot(_fake_build(tmp_path / "ap"), env={})
    fleet, relays = fleet_from_plan(
        _plan(tmp_path, ", faults: {refuse_arm: true, link_cut_at_s: 30}"), install, truth_csv=None, log_dir=None
    )
    try:
        first, second = fleet.vehicles
        assert first.refuse_arm and not second.refuse_arm
        # ArduCopter's SERIAL1 sends to the relay, which forwards to the planner's own port.
        assert len(relays) == 1 and relays[0].planner_port == 14540 and relays[0].name == "S1-0"
        assert first.planner_port == relays[0].relay_port and first.planner_link_port == 14540
        assert second.planner_port == 14541 and second.planner_link_port is None
    finally:
        for relay in relays:
            relay.stop()


def test_free_instances_skip_numbers_whose_ports_are_taken() -> None:
    import socket

    first = free_instances(1)[0]
    port, kind = instance_ports(first)[0]
    blocker = socket.socket(socket.AF_INET, kind)
    blocker.bind(("127.0.0.1", port))
    try:
        assert not port_free(port, kind=kind)
        assert first not in free_instances(2, start=first)
    finally:
        blocker.close()


def test_truth_mode_names_are_arducopters() -> None:
    assert truth_mode_name(4) == "GUIDED" and truth_mode_name(17) == "BRAKE" and truth_mode_name(123) == "MODE(123)"
