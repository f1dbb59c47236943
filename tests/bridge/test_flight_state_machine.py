"""`SwarmFlight`'s vehicle state machine on a fake clock and fake links (no sockets, no simulator).

Each test writes a small mission, builds its `SwarmMission` with `swarm_mission_from_plan`, and
flies it with `run()` against `tests.support.fake_link`: PX4-like vehicles that follow the
streamed velocity in fake time, scripted to go silent or to refuse a command. What the flight
did is read from its public surface: `status()` sampled every 0.1 s of fake time, the report
(outcome, events, per-link final states, refusals), and what the fake vehicles received.

The offboard takeoff puts every vehicle in OFFBOARD (ACTIVE) 1.8 s after the flight's start on
the fake clock (0.5 s watching the links for a second sender of an own system id, PX4's 1 s of
setpoints, plus 3 periods); scripted times below count from the clock's start.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner.errors import SwarmcoverError
from bridge.autopilots.px4 import Px4Autopilot
from bridge.errors import CommandRejectedError, LinkTimeoutError
from bridge.flight.controller import FlightReport, FlightSettings, SwarmFlight, swarm_mission_from_plan
from bridge.flight.startup import SECOND_SENDER_WATCH_S
from bridge.flight.state import OwnVehicle
from bridge.mavlink import codecs
from bridge.mission import load_and_resolve
from tests.support.fake_link import FakeClock, FakeFleet, FakeStopEvent

pytestmark = pytest.mark.timeout(120)

SQUARE = [[0, 0], [60, 0], [60, 60], [0, 60]]
THREE = {"S1-0": (10.0, 10.0), "S1-1": (30.0, 10.0), "S1-2": (50.0, 10.0)}
#: Fake seconds from the clock's start until every vehicle is ACTIVE (see the module docstring).
ACTIVE_AT_S = 1.3 + SECOND_SENDER_WATCH_S
#: Past a scripted instant, one control period (and a physics tick) for the flight to see it.
PERIOD_S = 0.1
#: Safety net: a flight still going this long (fake s) is stopped, and the test fails on its outcome.
FAKE_LIMIT_S = 150.0


def _mission_yaml(
    tmp_path: Path,
    *,
    area: list[list[float]],
    starts: dict[str, tuple[float, float]],
    on_vehicle_lost: str = "hold",
    on_command_refused: str = "hold_all",
) -> Any:
    vehicles = "\n".join(f"      - {{start_enu_m: [{e}, {n}]}}" for e, n in starts.values())
    text = f"""\
name: fake-state-machine
origin: {{lat_deg: 52.4735, lon_deg: 13.4010, alt_amsl_m: 45.0}}
area: {{enu_m: {area}}}
control: {{tau_s: 1.0, rate_hz: 10}}
failsafe: {{on_vehicle_lost: {on_vehicle_lost}, on_command_refused: {on_command_refused}}}
swarms:
  - name: S1
    radius_m: 2.0
    max_speed_m_s: 3.0
    altitude_m: 4.0
    vehicles:
{vehicles}
"""
    path = tmp_path / "mission.yaml"
    path.write_text(text, encoding="utf-8")
    return swarm_mission_from_plan(load_and_resolve(path), "S1")


@dataclass
class Flown:
    """One fake flight: the controller, its fakes, what `status()` showed, how it ended."""

    flight: SwarmFlight
    fleet: FakeFleet
    clock: FakeClock
    samples: list[tuple[float, dict[str, str]]] = field(default_factory=list)
    """(fake s from the start, state of each vehicle), every 0.1 s of fake time."""
    modes: list[tuple[float, dict[str, str]]] = field(default_factory=list)
    """(fake s from the start, mode of each vehicle as the status shows it), at the same instants."""
    error: BaseException | None = None

    @property
    def report(self) -> FlightReport:
        return self.flight.report

    def states(self, name: str) -> list[str]:
        """The vehicle's successive states as sampled (repeats merged)."""
        out: list[str] = []
        for _, states in self.samples:
            state = states.get(name)
            if state is not None and (not out or out[-1] != state):
                out.append(state)
        return out

    def entered(self, name: str, state: str, *, after_s: float = 0.0) -> float:
        """First sample time (s from the start) at which `name` was in `state`, after `after_s`."""
        for t_s, states in self.samples:
            if t_s >= after_s and states.get(name) == state:
                return t_s
        raise AssertionError(f"{name} never {state} after {after_s} s: {self.states(name)}")

    def events(self, text: str) -> list[dict[str, Any]]:
        return [e for e in self.report.events if text in e["text"]]

    def final_states(self) -> dict[str, str]:
        return {v.name: v.state for v in self.flight.status().vehicles}


def _fly(
    mission: Any,
    starts: dict[str, tuple[float, float]],
    *,
    duration_s: float | None,
    script: Any = None,
    settings: FlightSettings | None = None,
) -> Flown:
    clock = FakeClock()
    stop = FakeStopEvent(clock)
    fleet = FakeFleet.for_mission(mission, clock, starts_enu_m=starts)
    flight = SwarmFlight(
        mission,
        settings=settings or FlightSettings(),
        duration_s=duration_s,
        stop_event=stop,
        clock=clock,
        link_factory=fleet,
    )
    flown = Flown(flight=flight, fleet=fleet, clock=clock)

    def sample() -> None:
        status = flight.status()
        t_s = round(clock() - clock.start_s, 3)
        flown.samples.append((t_s, {v.name: v.state for v in status.vehicles}))
        flown.modes.append((t_s, {v.name: v.mode for v in status.vehicles}))

    clock.every(PERIOD_S, sample)
    clock.at(clock.start_s + FAKE_LIMIT_S, stop.set)
    if script is not None:
        script(fleet, clock.start_s, stop)
    try:
        flight.run()
    except Exception as exc:  # noqa: BLE001 - the test judges it
        flown.error = exc
    sample()  # how it ended (the end's commands take no fake time)
    assert all(link.closed for link in fleet.links.values())
    return flown


def _silence_s1_1(
    fleet: FakeFleet, t0_s: float, stop: Any = None, *, from_s: float = 5.0, until_s: float = 8.0
) -> None:
    fleet.vehicles[2].silence(t0_s + from_s, t0_s + until_s)


# --- (a) a vehicle gone silent is held, avoided, and rejoins once its telemetry is back ----------
@pytest.mark.parametrize("on_vehicle_lost", ["hold", "continue"])
def test_a_silent_vehicle_goes_stale_and_rejoins_when_its_telemetry_returns(
    tmp_path: Path, on_vehicle_lost: str
) -> None:
    mission = _mission_yaml(tmp_path, area=SQUARE, starts=THREE, on_vehicle_lost=on_vehicle_lost)
    flown = _fly(mission, THREE, duration_s=13.0, script=_silence_s1_1)
    assert flown.error is None, flown.error
    assert flown.report.outcome == "duration reached"
    settings = flown.flight.settings

    # The state machine, as status() showed it: stale, rejoining, active again, held at the end.
    states = [s for s in flown.states("S1-1") if s != "warming"]
    assert states[states.index("active") :] == ["active", "stale", "rejoining", "active", "hold"], states
    for other in ("S1-0", "S1-2"):
        assert [s for s in flown.states(other) if s != "warming"][-2:] == ["active", "hold"], flown.states(other)
    # When, by the report's events (fake s from the start, the control step's own time):
    (stale,), (fresh,), (back,) = (flown.events(f"S1-1 {what}") for what in ("stale", "fresh again", "back in"))
    stale_s, rejoining_s, back_s = stale["t_s"], fresh["t_s"], back["t_s"]
    # Its last sample came up to one telemetry period (0.1 s) before the silence: stale once older
    # than stale_after_s; fresh again from the first sample after it, rejoining rejoin_after_s later;
    # back after PX4's warm-up of setpoints (1 s, plus 0.3 s) and an accepted OFFBOARD.
    assert 5.0 - 0.1 + settings.stale_after_s <= stale_s <= 5.0 + settings.stale_after_s + PERIOD_S
    assert 8.0 + settings.rejoin_after_s <= rejoining_s <= 8.0 + settings.rejoin_after_s + PERIOD_S
    # (OFFBOARD is sent from a job thread of its own, so it may be a few periods late on a busy machine.)
    assert rejoining_s + 1.3 <= back_s <= rejoining_s + 1.3 + 1.0
    # status() said so too, from its next sample on.
    assert stale_s <= flown.entered("S1-1", "stale") <= stale_s + 2 * PERIOD_S
    assert rejoining_s <= flown.entered("S1-1", "rejoining", after_s=stale_s) <= rejoining_s + 2 * PERIOD_S
    assert back_s <= flown.entered("S1-1", "active", after_s=rejoining_s) <= back_s + 2 * PERIOD_S
    assert flown.report.links["S1-1"]["final_state"] == "hold"

    # No setpoints while stale: the stream stopped when it went stale, restarted when it rejoined.
    link = flown.fleet.links["S1-1"]
    t0 = flown.clock.start_s
    stale_changes = [c for c in link.stream_changes if t0 + stale_s - 1e-6 <= c.t_s < t0 + rejoining_s - 1e-6]
    assert stale_changes and all(c.vel_ned_m_s is None for c in stale_changes), stale_changes
    assert any(c.vel_ned_m_s is not None for c in link.stream_changes if c.t_s >= t0 + rejoining_s - 1e-6)
    offboard = [c for c in link.commands_of("offboard") if c.t_s > t0 + rejoining_s - 1e-6]
    assert [c.result for c in offboard] == ["ACCEPTED"]

    vehicle = flown.fleet.vehicle("S1-1")
    modes = [m for t, m in vehicle.modes if t > t0 + 5.0]
    assert modes[:2] == ["AUTO.LOITER", "OFFBOARD"], vehicle.modes  # held while stale, OFFBOARD again
    held_s = next(t for t, m in vehicle.modes if t > t0 + 5.0) - t0
    holds = [c for c in link.commands_of("hold") if c.t_s < t0 + rejoining_s]
    if on_vehicle_lost == "hold":
        # HOLD sent, unchecked (its acks cannot come back), and repeated while it stays silent.
        assert len(holds) >= 2 and not any(c.checked for c in holds)
        assert holds[0].t_s - t0 == pytest.approx(stale_s, abs=PERIOD_S)
        assert held_s == pytest.approx(stale_s, abs=PERIOD_S)
        assert flown.events("S1-1 stale") and "HOLD sent" in flown.events("S1-1 stale")[0]["text"]
    else:
        # Left to its own offboard-loss action (COM_OBL_RC_ACT hold, set before arming) once the
        # setpoints stopped for COM_OF_LOSS_T.
        assert holds == []
        assert vehicle.params["COM_OBL_RC_ACT"] == 5.0
        assert held_s == pytest.approx(stale_s + mission.offboard_loss_timeout_s, abs=2 * PERIOD_S)
        assert "setpoints stopped" in flown.events("S1-1 stale")[0]["text"]
    assert len(flown.events("S1-1 fresh again")) == 1 and len(flown.events("S1-1 back in the mission")) == 1
    # The others flew on meanwhile, commanded every period, and were held only at the end.
    for name in ("S1-0", "S1-2"):
        assert [m for _, m in flown.fleet.vehicle(name).modes] == ["AUTO.LOITER", "OFFBOARD", "AUTO.LOITER"]
        during = [c for c in flown.fleet.links[name].stream_changes if t0 + stale_s <= c.t_s < t0 + back_s]
        assert len(during) >= 10 * (back_s - stale_s) - 1 and all(c.vel_ned_m_s for c in during)


# --- (b) a refused command: hold_all stops the mission, continue leaves that vehicle out ---------
def test_a_refused_rejoin_under_hold_all_stops_the_mission_and_holds_everyone(tmp_path: Path) -> None:
    mission = _mission_yaml(tmp_path, area=SQUARE, starts=THREE, on_command_refused="hold_all")

    def script(fleet: FakeFleet, t0_s: float, stop: FakeStopEvent) -> None:
        _silence_s1_1(fleet, t0_s)
        fleet.vehicles[2].refuse("offboard", from_s=t0_s + 8.0)  # its rejoin is DENIED

    flown = _fly(mission, THREE, duration_s=13.0, script=script)
    assert isinstance(flown.error, CommandRejectedError), flown.error
    assert (flown.error.vehicle, flown.error.command, flown.error.result) == ("S1-1", "OFFBOARD (rejoin)", "DENIED")
    assert flown.report.outcome.startswith("stopped:") and "DENIED" in flown.report.outcome
    assert flown.events("S1-1 refused OFFBOARD (rejoin): DENIED")
    refused_s = next(c.t_s for c in flown.fleet.links["S1-1"].commands_of("offboard") if c.result == "DENIED")
    # Stopped at the refusal, long before the duration; every vehicle held in the air.
    assert flown.report.flight_s < refused_s - flown.clock.start_s - ACTIVE_AT_S + 1.0 < 13.0
    assert flown.final_states() == {"S1-0": "hold", "S1-1": "hold", "S1-2": "hold"}
    for name, vehicle in ((n, flown.fleet.vehicle(n)) for n in THREE):
        assert vehicle.mode.name == "AUTO.LOITER" and vehicle.armed and vehicle.in_air, (name, vehicle.modes)
    for name in ("S1-0", "S1-2"):
        assert [c.result for c in flown.fleet.links[name].commands_of("hold")] == ["ACCEPTED"]
        assert flown.states(name)[-2:] == ["active", "hold"]


def test_a_refused_rejoin_under_continue_leaves_that_vehicle_out_and_the_others_go_on(tmp_path: Path) -> None:
    mission = _mission_yaml(tmp_path, area=SQUARE, starts=THREE, on_command_refused="continue")

    def script(fleet: FakeFleet, t0_s: float, stop: FakeStopEvent) -> None:
        _silence_s1_1(fleet, t0_s)
        fleet.vehicles[2].refuse("offboard", from_s=t0_s + 8.0)

    flown = _fly(mission, THREE, duration_s=13.0, script=script)
    assert flown.error is None, flown.error
    assert flown.report.outcome == "duration reached"
    assert flown.report.refused == ["S1-1"]
    assert flown.events("S1-1 left out of the mission after refusing OFFBOARD (rejoin)")
    t0 = flown.clock.start_s
    refused_s = next(c.t_s for c in flown.fleet.links["S1-1"].commands_of("offboard") if c.result == "DENIED") - t0
    # "warming" is the state while the rejoin's OFFBOARD command is in flight (`_finish_rejoin`):
    # a status sample catches it or not, depending on the threads' timing (as in the test above).
    states = [s for s in flown.states("S1-1") if s != "warming"]
    assert states[-3:] == ["stale", "rejoining", "failed"], flown.states("S1-1")
    assert flown.final_states() == {"S1-0": "hold", "S1-1": "failed", "S1-2": "hold"}
    # Left out: secured with a HOLD (it is in the air), no setpoints after, never OFFBOARD again.
    left = flown.fleet.vehicle("S1-1")
    assert left.mode.name == "AUTO.LOITER" and left.in_air
    secured = [c for c in flown.fleet.links["S1-1"].commands_of("hold") if c.t_s >= t0 + refused_s]
    assert [(c.checked, c.result) for c in secured] == [(True, "ACCEPTED")]
    assert all(c.vel_ned_m_s is None for c in flown.fleet.links["S1-1"].stream_changes if c.t_s > t0 + refused_s)
    # The others went on: planned and commanded every period until the duration, then held.
    for name in ("S1-0", "S1-2"):
        after = [
            c
            for c in flown.fleet.links[name].stream_changes
            if t0 + refused_s < c.t_s < t0 + ACTIVE_AT_S + 13.0 - PERIOD_S
        ]
        assert len(after) >= 10 * (ACTIVE_AT_S + 13.0 - refused_s) - 3 and all(c.vel_ned_m_s for c in after)
        assert [s for s in flown.states(name) if s != "warming"][-2:] == ["active", "hold"]


def test_a_refused_arm_under_hold_all_stops_before_anything_flies(tmp_path: Path) -> None:
    mission = _mission_yaml(tmp_path, area=SQUARE, starts=THREE, on_command_refused="hold_all")
    flown = _fly(mission, THREE, duration_s=10.0, script=lambda fleet, t0, stop: fleet.vehicles[2].refuse("arm"))
    assert isinstance(flown.error, CommandRejectedError), flown.error
    assert (flown.error.vehicle, flown.error.command, flown.error.result) == ("S1-1", "arm", "DENIED")
    assert flown.report.outcome == f"stopped: {flown.error}"
    assert flown.report.steps == 0 and flown.report.flight_s == 0.0
    for name in THREE:
        vehicle = flown.fleet.vehicle(name)
        assert not vehicle.armed and vehicle.max_alt_m == 0.0, (name, vehicle.commands)
    # S1-0 was armed before S1-1 refused: disarmed again, then out of OFFBOARD.
    first = [c.kind for c in flown.fleet.vehicle("S1-0").commands if c.kind in ("offboard", "arm", "disarm", "hold")]
    assert first == ["offboard", "arm", "disarm", "hold"]
    assert "arm" not in [c.kind for c in flown.fleet.vehicle("S1-2").commands]


def test_a_refused_arm_under_continue_leaves_it_on_the_ground_and_the_others_fly(tmp_path: Path) -> None:
    mission = _mission_yaml(tmp_path, area=SQUARE, starts=THREE, on_command_refused="continue")
    flown = _fly(mission, THREE, duration_s=6.0, script=lambda fleet, t0, stop: fleet.vehicles[2].refuse("arm"))
    assert flown.error is None, flown.error
    assert flown.report.outcome == "duration reached" and flown.report.refused == ["S1-1"]
    assert flown.final_states() == {"S1-0": "hold", "S1-1": "failed", "S1-2": "hold"}
    left = flown.fleet.vehicle("S1-1")
    assert not left.armed and left.max_alt_m == 0.0 and left.mode.name == "AUTO.LOITER"
    for name in ("S1-0", "S1-2"):
        vehicle = flown.fleet.vehicle(name)
        assert vehicle.armed and vehicle.in_air and vehicle.max_alt_m > 3.0, (name, vehicle.max_alt_m)
    assert flown.report.steps >= 55  # ~6 s at 10 Hz


# --- (c) convergence -----------------------------------------------------------------------------
def test_vehicles_reaching_their_goals_end_the_flight_converged(tmp_path: Path) -> None:
    # Two vehicles in a 60 x 30 m rectangle, uniform density: Lloyd's fixed point splits it in
    # two squares, the vehicles at their centroids (15, 15) and (45, 15).
    starts = {"S1-0": (10.0, 10.0), "S1-1": (40.0, 20.0)}
    mission = _mission_yaml(tmp_path, area=[[0, 0], [60, 0], [60, 30], [0, 30]], starts=starts)
    flown = _fly(mission, starts, duration_s=None)
    assert flown.error is None, flown.error
    assert flown.report.outcome == "converged" and flown.report.converged
    assert flown.report.converged_after_s is not None
    assert 2.0 < flown.report.converged_after_s < flown.report.flight_s - flown.flight.settings.converge_hold_s + 0.2
    assert len(flown.events("converged after")) == 1
    for name, goal in (("S1-0", (15.0, 15.0)), ("S1-1", (45.0, 15.0))):
        vehicle = flown.fleet.vehicle(name)
        assert np.linalg.norm(vehicle.pos_enu_m - np.array(goal)) < 1.0, (name, vehicle.pos_enu_m)
        assert abs(vehicle.alt_m - mission.altitude_m) < 1.0
        assert np.linalg.norm(flown.report.final_positions_enu_m[name] - np.array(goal)) < 1.0
    assert flown.final_states() == {"S1-0": "hold", "S1-1": "hold"}


# --- (d) stop --------------------------------------------------------------------------------------
def test_setting_the_stop_event_ends_the_flight_with_every_vehicle_in_hold(tmp_path: Path) -> None:
    mission = _mission_yaml(tmp_path, area=SQUARE, starts=THREE)

    def script(fleet: FakeFleet, t0_s: float, stop: FakeStopEvent) -> None:
        # What Ctrl-C or SIGTERM does: set the flight's stop event, here 4 s into the flight.
        fleet.clock.at(t0_s + ACTIVE_AT_S + 4.0, stop.set)

    flown = _fly(mission, THREE, duration_s=None, script=script)
    assert flown.error is None, flown.error
    assert flown.report.outcome == "stopped by operator"
    assert flown.events("stop requested") and flown.events("swarm holding")
    assert flown.report.flight_s == pytest.approx(4.0, abs=2 * PERIOD_S)
    assert flown.final_states() == {"S1-0": "hold", "S1-1": "hold", "S1-2": "hold"}
    for name in THREE:
        vehicle = flown.fleet.vehicle(name)
        assert vehicle.mode.name == "AUTO.LOITER" and vehicle.armed and vehicle.in_air, (name, vehicle.modes)
        assert [c.result for c in flown.fleet.links[name].commands_of("hold")] == ["ACCEPTED"]
        assert flown.fleet.links[name].stream_setpoint is None  # setpoints stopped once held


# --- the fake itself -------------------------------------------------------------------------------
def test_the_fake_vehicle_flies_the_streamed_velocity_on_the_fake_clock_and_can_go_silent(tmp_path: Path) -> None:
    mission = _mission_yaml(tmp_path, area=SQUARE, starts=THREE)
    clock = FakeClock()
    fleet = FakeFleet.for_mission(mission, clock, starts_enu_m=THREE)
    link = fleet("S1-0", "udpin:127.0.0.1:14540", system_id=1, clock=clock)
    px4 = Px4Autopilot()
    t0 = clock.start_s
    assert link.latest("heartbeat").received_s == t0 and link.latest("gps").value.has_3d_fix
    assert link.latest("sys_status").value.unhealthy_sensors() == []
    with pytest.raises(CommandRejectedError):  # OFFBOARD needs setpoints first, as on PX4
        link.command_checked(px4.set_offboard())
    up_east = codecs.velocity_setpoint(np.array([0.0, 1.0, -1.0]), target_system=1)  # NED: east 1 m/s, climb 1 m/s
    link.set_stream_setpoint(up_east, expires_s=t0 + 100.0)
    clock.sleep(0.5)
    link.command_checked(px4.set_offboard())
    link.command_checked(px4.arm())
    hb = link.latest("heartbeat")
    clock.sleep(1.0)
    assert px4.is_offboard(link.latest("heartbeat").value) and link.latest("heartbeat").value.armed
    assert link.latest("heartbeat").received_s == hb.received_s + 1.0  # 1 Hz
    clock.sleep(2.0)  # 3 s of flight since arming (the 0.2 s velocity response: ~0.2 m behind)
    local = link.latest("local")
    assert local.received_s == pytest.approx(t0 + 3.5)
    assert local.value.pos_ned_m[1] == pytest.approx(2.8, abs=0.05)
    assert -local.value.pos_ned_m[2] == pytest.approx(2.8, abs=0.05)
    assert fleet.vehicle("S1-0").pos_enu_m == pytest.approx([10.0 + 2.8, 10.0], abs=0.05)
    assert link.latest("ext_state").value.landed_state == codecs.MavLandedState.IN_AIR
    # Silent: nothing new arrives and acks are lost (a checked command times out in fake time),
    # while what is sent still arrives: the HOLD is obeyed.
    fleet.vehicle("S1-0").silence(clock(), clock() + 3.0)
    last = link.latest("local").received_s
    before_s = clock()
    with pytest.raises(LinkTimeoutError):
        link.command_checked(px4.set_hold(), timeout_s=0.5, retries=1)
    assert clock() == pytest.approx(before_s + 1.0)
    assert link.latest("local").received_s == last and fleet.vehicle("S1-0").mode.name == "AUTO.LOITER"
    clock.sleep(2.5)
    assert link.latest("local").received_s > last and link.link_age_s() < 0.1  # back


def test_the_status_before_every_heartbeat_chose_a_firmware_shows_no_mode(tmp_path: Path) -> None:
    """S1-2 answers 2 s late: meanwhile S1-0 has a heartbeat but no firmware chosen yet (the
    choice waits for every vehicle's), and the status, read from any thread, says mode "-"."""
    mission = _mission_yaml(tmp_path, area=SQUARE, starts=THREE)

    def script(fleet: FakeFleet, t0_s: float, stop: Any) -> None:
        fleet.vehicles[3].silence(t0_s, t0_s + 2.0)

    flown = _fly(mission, THREE, duration_s=3.0, script=script)
    assert flown.error is None, flown.error
    early = [modes for t_s, modes in flown.modes if 0.5 <= t_s <= 1.5]
    assert early and all(m["S1-0"] == "-" and m["S1-2"] == "-" for m in early)
    assert flown.fleet.links["S1-0"].latest("heartbeat") is not None
    assert flown.report.outcome == "duration reached"
    assert flown.modes[-1][1]["S1-0"] != "-"
    with pytest.raises(SwarmcoverError, match="S1-0: its firmware is not known yet"):
        _ = OwnVehicle(target=flown.flight.mission.vehicles[0], link=flown.fleet.links["S1-0"]).autopilot
