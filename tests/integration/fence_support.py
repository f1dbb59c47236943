"""Shared by the fence tests on real PX4 and ArduPilot and on the built-in simulator: a one-vehicle
mission with both kinds of no-fly zone, and the preflight run up to (not including) arming."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bridge.flight.controller import SwarmFlight
from bridge.flight.fence import fence_items
from bridge.flight.mission import FlightSettings, SwarmMission, swarm_mission_from_plan
from bridge.mavlink.mission_items import E7_PER_DEG, MavMissionType, MissionCmd
from bridge.mavlink.mission_transfer import MissionClient
from bridge.mission import load_and_resolve
from bridge.mission.plan import MissionPlan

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
