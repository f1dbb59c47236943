"""Shared by the fence tests on real PX4 and ArduPilot and on the built-in simulator: a one-vehicle
mission with both kinds of no-fly zone, and the preflight run up to (not including) arming."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bridge.flight.controller import SwarmFlight
from bridge.flight.fence import fence_items
from bridge.flight.mission import FlightSettings, SwarmMission, swarm_mission_from_plan
from bridge.mavlink.codecs import MavLandedState, altitude_hold_vz_ned_m_s, velocity_setpoint
from bridge.mavlink.mission_items import E7_PER_DEG, MavMissionType, MissionCmd
from bridge.mavlink.mission_transfer import MissionClient
from bridge.mission import load_and_resolve
from bridge.mission.plan import MissionPlan, ZonePlan

FENCE_MISSION = """\
name: fence-{tag}
origin: {{lat_deg: 52.4735, lon_deg: 13.4010, alt_amsl_m: 45.0}}
area:
  enu_m: [[0, 0], [60, 0], [60, 50], [0, 50]]
  exclusions:
    - {{enu_m: [[35, 28], [46, 28], [46, 40], [35, 40]]}}
    - {{center_enu_m: [18, 36], radius_m: 5.0}}
control: {{dt_s: 0.1, tau_s: 1.0, rate_hz: 10}}
fence: {{action: {action}, ceiling_m: 25.0}}
swarms:
  - name: S1
    radius_m: 2.0
    max_speed_m_s: 3.0
    altitude_m: 10.0
    vehicles:
      - {{start_enu_m: [10, 10], url: "udpin:127.0.0.1:{port}"}}
"""


def write_fence_mission(directory: Path, *, tag: str, action: str = "hold") -> Path:
    """The mission file, its planner link on a free UDP port."""
    from bridge.apps.netports import free_udp_port_block

    path = directory / f"mission-fence-{tag}.yaml"
    path.write_text(FENCE_MISSION.format(tag=tag, action=action, port=free_udp_port_block(1)), encoding="utf-8")
    return path


def preflight_only(plan: MissionPlan, *, mode: str = "required") -> tuple[SwarmFlight, SwarmMission]:
    """A flight of swarm S1 taken through connect, telemetry and preflight (the fence step
    included), nothing armed. The caller closes it (`flight._close()`)."""
    mission = swarm_mission_from_plan(plan, "S1")
    flight = SwarmFlight(mission, settings=FlightSettings(autopilot_fence=mode))
    flight._connect()
    flight._configure_telemetry()
    flight._preflight()
    return flight, mission


def check_fence_on_vehicle(flight: SwarmFlight, mission: SwarmMission) -> list[str]:
    """Download the vehicle's fence and rally lists with a fresh client and compare them with the
    mission's geometry (lat/lon back to ENU: within 2 cm of each vertex), independently of the
    preflight's own comparison. Returns the problems found."""
    own = flight._own[0]
    client = MissionClient(own.link)
    got = client.download(MavMissionType.FENCE)
    problems = []
    wanted = fence_items(mission.fence, mission.frame) if mission.fence is not None else ()
    if len(got) != len(wanted):
        problems.append(f"{len(got)} fence items, {len(wanted)} uploaded")
    for seq, (mine, theirs) in enumerate(zip(wanted, got)):
        if (theirs.command, theirs.lat_e7, theirs.lon_e7) != (mine.command, mine.lat_e7, mine.lon_e7):
            problems.append(f"item {seq}: {theirs} != {mine}")
    assert mission.fence is not None
    ring = np.asarray(mission.fence.inclusion_enu_m)
    inclusion = [i for i in got if i.command == MissionCmd.FENCE_POLYGON_VERTEX_INCLUSION]
    enu = mission.frame.latlon_to_enu(np.array([[i.lat_e7 / E7_PER_DEG, i.lon_e7 / E7_PER_DEG] for i in inclusion]))
    err_m = float(np.max(np.linalg.norm(enu[:, :2] - ring, axis=1)))
    if err_m > 0.02:
        problems.append(f"inclusion vertices {err_m:.3f} m from the mission's")
    rally = client.download(MavMissionType.RALLY)
    if len(rally) != 1 or rally[0].command != MissionCmd.RALLY_POINT:
        problems.append(f"rally list {rally}")
    return problems


def load(path: Path) -> MissionPlan:
    return load_and_resolve(path)


def _wait(predicate: Any, timeout_s: float, what: str, step_s: float = 0.05) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(step_s)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def fly_straight_at_zone(
    flight: SwarmFlight, mission: SwarmMission, *, target_enu_m: tuple[float, float], speed_m_s: float = 3.0
) -> dict[str, Any]:
    """The fault hook: with the planner bypassed, arm the one vehicle, climb to the swarm altitude
    and stream a constant velocity straight at `target_enu_m` (inside a no-fly zone), until the
    autopilot leaves the setpoint-following mode (its fence acting) or 40 s pass; then stop
    streaming, let it stop, land it and wait for the disarm. Returns the mode it was put in and
    the time it left OFFBOARD / GUIDED (monotonic)."""
    own = flight._own[0]
    link, ap, frame = own.link, own.autopilot, own.frame
    assert frame is not None
    home_alt_m = float(link.latest("home").value.alt_amsl_m)
    target_alt_m = mission.target_alt_amsl_m

    def setpoint(vel_enu_xy: np.ndarray) -> Any:
        alt_m = float(link.latest("global").value.alt_amsl_m)
        vz = altitude_hold_vz_ned_m_s(alt_m, target_alt_m, gain_per_s=1.0, max_speed_m_s=1.5)
        v_ned = frame.mission_enu_vel_to_local_ned(np.array([vel_enu_xy[0], vel_enu_xy[1], 0.0]))
        return velocity_setpoint(np.array([v_ned[0], v_ned[1], vz]), target_system=link.system_id)

    def stream(vel_enu_xy: np.ndarray) -> None:
        link.set_stream_setpoint(setpoint(vel_enu_xy), expires_s=link.clock() + 0.5)

    def following() -> bool:
        return ap.is_offboard(link.latest("heartbeat").value)

    still = np.zeros(2)
    if ap.takeoff_after_arming:  # ArduCopter: GUIDED, arm, its own takeoff, no setpoints meanwhile
        link.command_checked(ap.set_offboard(), what="GUIDED")
        link.command_checked(ap.arm(), what="arm")
        link.command_checked(ap.takeoff(alt_amsl_m=target_alt_m, home_alt_amsl_m=home_alt_m), what="takeoff")
        _wait(lambda: link.latest("global").value.alt_amsl_m >= target_alt_m - 1.0, 60.0, "the takeoff")
    else:  # PX4: setpoints first, OFFBOARD, arm, climb on setpoints
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            stream(still)
            time.sleep(0.1)
        link.command_checked(ap.set_offboard(), what="OFFBOARD")
        link.command_checked(ap.arm(), what="arm")
        end = time.monotonic() + 60.0
        while link.latest("global").value.alt_amsl_m < target_alt_m - 0.5:
            assert time.monotonic() < end, "the climb took over 60 s"
            stream(still)
            time.sleep(0.1)
    start = own.last_pos_enu_m if own.last_pos_enu_m is not None else np.zeros(2)
    heading = np.asarray(target_enu_m, dtype=float) - np.asarray(start, dtype=float)
    vel = speed_m_s * heading / float(np.linalg.norm(heading))
    left_s: float | None = None
    end = time.monotonic() + 40.0
    while time.monotonic() < end:
        if not following():
            left_s = time.monotonic()
            break
        stream(vel)
        time.sleep(0.1)
    link.set_stream_setpoint(None)
    mode = ap.mode_name(link.latest("heartbeat").value)
    time.sleep(6.0)  # its stop, in whatever mode the fence put it
    mode_after = ap.mode_name(link.latest("heartbeat").value)
    link.command_checked(ap.land(), what="land")
    landing = _land_through_a_fence(link, ap, home_alt_m=home_alt_m, timeout_s=90.0)
    # PX4's geofence puts a vehicle that lands inside an exclusion back into Hold at touchdown
    # (measured: AUTO.LAND -> AUTO.LOITER 0.2 m up, armed for good): disarmed by force on the ground.
    landed_mode = ap.mode_name(link.latest("heartbeat").value)
    time.sleep(3.0)
    if link.latest("heartbeat").value.armed:
        link.command_checked(ap.disarm(force=True), what="disarm")
    _wait(lambda: not link.latest("heartbeat").value.armed, 20.0, "the disarm", step_s=0.2)
    return {
        "mode": mode,
        "mode_after_6_s": mode_after,
        "left_following_s": left_s,
        "landed_mode": landed_mode,
        "landing": landing,
    }


def _land_through_a_fence(link: Any, ap: Any, *, home_alt_m: float, timeout_s: float) -> list[str]:
    """Wait for a vehicle sent to LAND inside an exclusion to be down: disarmed, on the ground by
    its EXTENDED_SYS_STATE, or within 0.3 m of its home's altitude. PX4's geofence may put it back
    in Hold on the way down (measured at touchdown, 0.2 m up; on a loaded CI machine a landing did
    not end in 90 s): a vehicle held in the air is sent to LAND again, at most every 5 s. Returns the
    modes and heights it passed through; a timeout raises with them."""
    trace: list[str] = []
    resent_s = time.monotonic()
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        hb, gp, ext = link.latest("heartbeat").value, link.latest("global").value, link.latest("ext_state")
        height_m = gp.alt_amsl_m - home_alt_m
        mode = ap.mode_name(hb)
        if not trace or not trace[-1].startswith(f"{mode} "):
            trace.append(f"{mode} at {height_m:.1f} m")
        on_ground = ext is not None and ext.value.landed_state == MavLandedState.ON_GROUND
        if not hb.armed or on_ground or height_m < 0.3:
            return trace
        if ap.is_hold(hb) and height_m > 1.0 and time.monotonic() - resent_s > 5.0:
            link.command_checked(ap.land(), what="land again")
            trace.append(f"LAND sent again at {height_m:.1f} m")
            resent_s = time.monotonic()
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for the landing: {' -> '.join(trace)}")


def zone_distances_m(truth: dict[str, Any], zone: ZonePlan, *, after_alt_m: float) -> NDArray[np.float64]:
    """Ground truth: the vehicle centre's distance to `zone` at every instant it was above
    `after_alt_m` over the origin (k,), metres (0 inside)."""
    pos = truth["pos_enu_m"][:, 0, :]
    up = pos[:, 2] > after_alt_m
    return np.array([zone.distance_m(p[:2]) for p in pos[up]])
