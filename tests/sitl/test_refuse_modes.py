"""The `refuse_modes_after_s` fault knob: from its time every mode command is DENIED and the mode
stays; PX4's own transitions (the offboard-loss failsafe) still happen."""

from __future__ import annotations

import dataclasses

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl import px4
from sitl.geodesy import GeodeticPoint
from sitl.manifest import Faults, ManifestError, manifest_for_count, manifest_from_dict, manifest_to_dict
from tests.sitl.conftest import FAST_PARAMS, fly_to_hold, wait_until

OFFBOARD = int(px4.MainMode.OFFBOARD)
AUTO = int(px4.MainMode.AUTO)
LOITER = int(px4.AutoSubMode.LOITER)
POSCTL = int(px4.MainMode.POSCTL)
CUSTOM = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


def _refuse_modes_from(sim, at_s: float, *, system_id: int = 1) -> None:
    """Set the knob at run time, as the fault campaign does (one reference swap of a frozen value)."""
    vehicle = sim.vehicle(system_id)
    faults = dataclasses.replace(vehicle.config.faults, refuse_modes_after_s=at_s)
    vehicle.config = dataclasses.replace(vehicle.config, faults=faults)


def _custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def test_mode_commands_are_denied_after_the_time_and_the_mode_stays(sim_factory) -> None:
    sim, (c,) = sim_factory()
    fly_to_hold(c, sim)
    c.stream_velocity(0.0, 0.0, 0.0, 1.2)
    assert c.set_mode(OFFBOARD).result == mavlink2.MAV_RESULT_ACCEPTED  # before the fault: as usual
    assert sim.truth(1).mode == "OFFBOARD"
    _refuse_modes_from(sim, sim.truth(1).time_s + 0.1)
    c.stream_velocity(0.0, 0.0, 0.0, 0.3)
    # COMMAND_LONG DO_SET_MODE: Hold, Position, and even the current mode are DENIED.
    for main, sub in ((AUTO, LOITER), (POSCTL, 0), (OFFBOARD, 0)):
        c.velocity(0.0, 0.0, 0.0)
        ack = c.set_mode(main, sub)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_DENIED, (main, sub)
        assert sim.truth(1).mode == "OFFBOARD"
    # COMMAND_INT DO_SET_MODE: the same.
    c.velocity(0.0, 0.0, 0.0)
    c.send(
        mavlink2.MAVLink_command_int_message(
            1, 1, 0, mavlink2.MAV_CMD_DO_SET_MODE, 0, 0, CUSTOM, float(AUTO), float(LOITER), 0.0, 0, 0, 0.0
        )
    )
    ack = c.wait_for("COMMAND_ACK", 2.0, lambda m: m.command == mavlink2.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_DENIED
    # The SET_MODE message (no ACK): the mode stays, the refusal is counted.
    before = sim.vehicle(1).events.modes_refused
    c.send(mavlink2.MAVLink_set_mode_message(1, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, _custom_mode(AUTO, LOITER)))
    c.stream_velocity(0.0, 0.0, 0.0, 0.3)
    assert sim.vehicle(1).events.modes_refused == before + 1
    assert sim.truth(1).mode == "OFFBOARD"
    texts = [m.text for _, m in c.received if m.get_type() == "STATUSTEXT"]
    assert any("simulated fault" in t for t in texts), texts


def test_offboard_loss_still_holds_a_vehicle_whose_mode_commands_are_refused(sim_factory) -> None:
    sim, (c,) = sim_factory(params={**FAST_PARAMS, "COM_OBL_RC_ACT": 5})  # Hold (PX4's default: Return)
    fly_to_hold(c, sim)
    c.stream_velocity(0.0, 0.0, 0.0, 1.2)
    assert c.set_mode(OFFBOARD).result == mavlink2.MAV_RESULT_ACCEPTED
    _refuse_modes_from(sim, 0.0)
    c.velocity(0.0, 0.0, 0.0)
    assert c.set_mode(AUTO, LOITER).result == mavlink2.MAV_RESULT_DENIED
    # No more setpoints: PX4's rule (COM_OF_LOSS_T = 1 s, then Hold) is not a mode command.
    last_sp_s = sim.vehicle(1).sp_last_s
    assert wait_until(lambda: sim.truth(1).mode == "AUTO.LOITER", 2.5)
    held_s = sim.truth(1).time_s
    assert held_s - last_sp_s <= 1.0 + 0.1
    assert sim.vehicle(1).events.offboard_failsafes == 1
    # Back in Hold it still refuses OFFBOARD, with a stream, and LAND (a command, not a mode) works.
    c.stream_velocity(0.0, 0.0, 0.0, 1.2)
    assert c.set_mode(OFFBOARD).result == mavlink2.MAV_RESULT_DENIED
    assert sim.truth(1).mode == "AUTO.LOITER"
    assert c.command(mavlink2.MAV_CMD_NAV_LAND).result == mavlink2.MAV_RESULT_ACCEPTED
    assert sim.truth(1).mode == "AUTO.LAND"


def test_before_the_time_mode_commands_are_obeyed(sim_factory) -> None:
    sim, (c,) = sim_factory(faults=Faults(refuse_modes_after_s=1000.0))
    assert c.set_mode(POSCTL).result == mavlink2.MAV_RESULT_ACCEPTED
    assert sim.truth(1).mode == "POSCTL"
    assert sim.vehicle(1).events.modes_refused == 0


def test_the_knob_round_trips_through_the_manifest_and_is_validated() -> None:
    manifest = manifest_for_count(2, GeodeticPoint(47.0, 8.0, 500.0), faults=Faults(refuse_modes_after_s=12.5))
    data = manifest_to_dict(manifest)
    assert data["vehicles"][1]["faults"]["refuse_modes_after_s"] == 12.5
    assert manifest_from_dict(data) == manifest
    data["vehicles"][1]["faults"]["refuse_modes_after_s"] = -1.0
    with pytest.raises(ManifestError) as err:
        manifest_from_dict(data)
    assert err.value.field == "vehicles[1].faults.refuse_modes_after_s"
    data["vehicles"][1]["faults"]["refuse_modes_after_s"] = "soon"
    with pytest.raises(ManifestError) as err:
        manifest_from_dict(data)
    assert err.value.field == "vehicles[1].faults.refuse_modes_after_s"
