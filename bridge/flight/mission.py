"""What one swarm's planner process is told: its mission (`SwarmMission`, built from a resolved
plan by `swarm_mission_from_plan`), its vehicles (`VehicleTarget`) and the flight's settings
(`FlightSettings`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from bridge.flight.fence import FencePlan, fence_items, fence_plan_from_mission
from bridge.flight.tracking import MarginModel
from bridge.mavlink.mission_items import MissionItem
from bridge.mission.geo import MissionFrame
from planner.algorithm import AvoidanceParams, SwarmParams
from planner.freespace import FreeSpace

if TYPE_CHECKING:
    from bridge.mavlink.signing import LinkSigning
    from bridge.mission.plan import MissionPlan
    from bridge.mission.schema import SwarmSpec
    from planner.area import ConvexArea
    from planner.density import Density

#: The measured margin covers this many standard deviations of the filters' position uncertainty.
MEASURED_MARGIN_K_SIGMA = 3.0
#: Streams an autopilot sends by default that the bridge does not read (ATTITUDE,
#: ATTITUDE_QUATERNION, SERVO_OUTPUT_RAW, VFR_HUD, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED,
#: POSITION_TARGET_GLOBAL_INT, HIGHRES_IMU, DISTANCE_SENSOR, ALTITUDE, ODOMETRY).
UNUSED_STREAMS = (30, 31, 36, 74, 83, 85, 87, 105, 132, 141, 331)


# --- what a swarm process is told ------------------------------------------------------------
@dataclass(frozen=True)
class VehicleTarget:
    """One mission vehicle and how to reach it."""

    name: str
    swarm: str
    url: str
    system_id: int
    icao_address: int | None = None
    """The ICAO address its traffic reports carry, when known."""


@dataclass(frozen=True)
class SwarmMission:
    """Everything one swarm process needs from the resolved mission."""

    mission_name: str
    frame: MissionFrame
    area: ConvexArea
    """In mission ENU."""
    density: Density
    swarms: tuple[SwarmParams, ...]
    """Every swarm of the mission (for the radii and names of other swarms)."""
    own: str
    """The swarm this process flies."""
    vehicles: tuple[VehicleTarget, ...]
    """Every vehicle of the mission, own and foreign."""
    altitude_m: float
    """Own swarm's flight altitude above the origin, m."""
    avoidance: AvoidanceParams
    rate_hz: float
    """Setpoint and control rate, Hz."""
    observe: tuple[str, ...] = ()
    """Read-only feeds to watch for traffic."""
    on_vehicle_lost: str = "hold"
    """"hold": a lost (stale) vehicle is sent HOLD, repeatedly, and avoided while the others go on;
    "continue": it is only avoided, left to its own offboard-loss action (COM_OBL_RC_ACT, e.g.
    Return or Land), which a HOLD would override."""
    on_command_refused: str = "hold_all"
    """"hold_all": a refusal stops the mission (every vehicle held, or disarmed on the ground);
    "continue": the refusing vehicle is left out (held in the air, disarmed on the ground, avoided
    where it is) and the others go on."""
    offboard_loss_action: str = "hold"
    """The autopilot's own action when setpoints stop ("hold", "land", "return"), set before arming."""
    offboard_loss_timeout_s: float = 1.0
    """Seconds without setpoints before it (PX4's COM_OF_LOSS_T)."""
    takeoff: str = "offboard"
    """"offboard": arm in OFFBOARD and climb under the planner; "autopilot": the autopilot's own
    takeoff (MAV_CMD_NAV_TAKEOFF) to the altitude, then OFFBOARD."""
    tracking_time_s: float = 0.7
    """Velocity response time of the autopilot: every swarm's margin grows by speed x this (0: off)."""
    margins: tuple[MarginModel, ...] = ()
    """Avoidance margin model per swarm, in `swarms` order (empty: each swarm's `safety_margin_m`)."""

    def margin_model(self, swarm: str) -> MarginModel:
        """The margin model of swarm `swarm` (its fixed `safety_margin_m` when none is given)."""
        for params, model in zip(self.swarms, self.margins):
            if params.name == swarm:
                return model
        params = next(s for s in self.swarms if s.name == swarm)
        return MarginModel(base_m=params.safety_margin_m)

    signing: LinkSigning | None = field(default=None, repr=False)
    """The signing of every link, or None (unsigned)."""
    free_space: FreeSpace | None = None
    """The free space F (`area` minus the no-fly zones, or a non-convex area; `area` is then its
    convex hull), or None: the planner flies in F and every setpoint keeps the discs in it."""
    fence: FencePlan | None = None
    """The autopilot fence of the mission (`fence:`), None when none was built (a hand-made mission)."""
    fence_items: tuple[MissionItem, ...] = ()
    """The fence list every own vehicle gets (`bridge.flight.fence.fence_items`)."""

    @property
    def own_vehicles(self) -> tuple[VehicleTarget, ...]:
        """This swarm's vehicles, in mission order."""
        return tuple(v for v in self.vehicles if v.swarm == self.own)

    @property
    def own_params(self) -> SwarmParams:
        """This swarm's planner parameters."""
        return next(s for s in self.swarms if s.name == self.own)

    @property
    def target_alt_amsl_m(self) -> float:
        """The own swarm's altitude, metres above mean sea level."""
        return self.frame.origin.alt_amsl_m + self.altitude_m


#: Rounds of timed planner steps before a refusal for a planner too slow for the control period.
PLANNER_CHECK_ROUNDS = 3


@dataclass(frozen=True)
class FlightSettings:
    """Timeouts, tolerances and gains of the flight sequence."""

    heartbeat_timeout_s: float = 20.0
    telemetry_timeout_s: float = 10.0
    command_timeout_s: float = 1.0
    command_retries: int = 8
    """Resends after an unanswered command. At 20 % loss each way an attempt fails with p = 0.36;
    nine attempts fail with p = 1e-4, so a whole mission's ~100 commands get through."""
    stale_after_s: float = 1.0
    """Own telemetry older than this marks a vehicle stale (held, avoided)."""
    rejoin_after_s: float = 2.0
    """A stale vehicle fresh again for this long is taken back into the mission."""
    takeoff_timeout_s: float = 60.0
    altitude_tol_m: float = 0.5
    alt_gain_per_s: float = 1.0
    max_climb_m_s: float = 1.5
    area_tol_m: float = 0.5
    """A vehicle this far outside the area (or inside a no-fly zone) is warned about, once."""
    converge_hold_s: float = 5.0
    """Converged: every vehicle stayed within `converge_radius_fraction` x the smallest radius of
    its mean position for this long."""
    converge_radius_fraction: float = 0.5
    """A GNSS multirotor wanders by tens of cm in its own position hold (PX4 SIH: 5 s spreads
    of 0.3-1 m); half a radius tells settled from moving. Lloyd approaches its centroid
    exponentially (gain 1/s), so a vehicle still converging moves well beyond this in 5 s."""
    converge_exit_fraction: float = 0.75
    """Once calm, a vehicle must wander beyond this fraction of the smallest radius to restart the
    hold (hysteresis against position noise)."""
    land_timeout_s: float = 60.0
    track_stale_after_s: float = 1.5
    track_drop_after_s: float = 15.0
    own_report_match_m: float | None = None
    """Unidentified traffic this close to an own vehicle is taken as that vehicle (default: its radius)."""
    max_planner_failures: int = 10
    """Consecutive failed planner steps (each one hovers) before the swarm holds and stops."""
    overrun_window_steps: int = 20
    """In flight, the median of this many recent planner steps over the setpoint life stops the
    swarm, held (`SwarmFlight._check_overrun`); 0 turns the check off."""
    check_prearm: bool = True
    """Refuse to arm anything when a vehicle's own pre-arm checks fail (SYS_STATUS bit)."""
    message_rates_hz: tuple[tuple[int, float], ...] = ()
    """Extra (message id, rate) requests; the position messages follow `rate_hz`."""
    unused_streams: tuple[int, ...] = UNUSED_STREAMS
    """Message ids the bridge does not read, stopped on its links (SET_MESSAGE_INTERVAL -1)."""
    planner_check_steps: int = 5
    """Steps of the mission's size timed after the planner's warm-up, before arming: when their
    median does not fit in the control period, nothing is armed (PreflightError)."""
    stall_step_at_s: float | None = None
    """Test hook, never set in a mission: the first planner step at least this long after
    OFFBOARD hangs for `stall_for_s` (as a compiling or swapped-out planner would) before it
    plans; the streamed setpoints must expire meanwhile. None: off."""
    stall_for_s: float = 0.0
    """Test hook: how long that step hangs, s (see `stall_step_at_s`)."""
    slow_steps_from_s: float | None = None
    """Test hook, never set in a mission: every planner step from this long after OFFBOARD on
    takes `slow_step_s` longer (a machine loaded after takeoff). None: off."""
    slow_step_s: float = 0.0
    """Test hook: the extra time of each of those steps, s (see `slow_steps_from_s`)."""
    mission_item_timeout_s: float = 1.5
    """The mission protocol's wait for each answer (the spec's default), s."""
    autopilot_fence: str = "off"
    """Upload the mission's fence and rally point to every vehicle and turn the autopilot's fence
    on before arming (`bridge.flight.fence`, docs/FENCE.md): "required" (a vehicle whose fence cannot
    be uploaded and read back is refused), "if_answered" (a vehicle that does not answer the fence
    protocol at all flies, with a loud warning: `fly`'s default while the built-in simulator does
    not speak it) or "off" (the in-process flights on the built-in simulator; `fly
    --no-autopilot-fence`)."""
    takeover_alt_m: float = 2.0
    """Where an autopilot's own takeoff (ArduCopter's, see `_autopilot_takeoffs`) is handed to the
    planner: this high above home (or the swarm altitude, if lower), m."""


def vehicle_name(swarm: str, index: int) -> str:
    """How logs, tlogs and reports name a vehicle: ``S1-0`` (file-name safe)."""
    return f"{swarm}-{index}"


def swarm_mission_from_plan(plan: MissionPlan, swarm: str) -> SwarmMission:
    """Build the `SwarmMission` of swarm `swarm` from a resolved `bridge.mission` MissionPlan."""
    from bridge.errors import ConfigError
    from bridge.mavlink.signing import link_signing_from_plan

    own = plan.swarm(swarm)  # ConfigError naming --swarm when there is none
    if plan.frame is None:
        raise ConfigError(
            "origin", "flying needs a geographic mission: give origin, or the area in latlon_deg or a file"
        )
    failsafe = plan.mission.failsafe
    fence = fence_plan_from_mission(plan)
    vehicles = tuple(
        VehicleTarget(
            name=vehicle_name(v.swarm, v.index),
            swarm=v.swarm,
            url=v.url,
            system_id=v.system_id,
            icao_address=v.icao_address,
        )
        for v in plan.vehicles
    )
    return SwarmMission(
        mission_name=plan.name,
        frame=plan.frame,
        area=plan.area,
        density=plan.density,
        swarms=plan.swarm_params,
        own=own.name,
        vehicles=vehicles,
        altitude_m=own.altitude_m,
        avoidance=plan.avoidance,
        rate_hz=plan.rate_hz,
        observe=own.observe,
        on_vehicle_lost=failsafe.on_vehicle_lost,
        on_command_refused=failsafe.on_command_refused,
        offboard_loss_action=failsafe.offboard_loss_action,
        offboard_loss_timeout_s=failsafe.offboard_loss_timeout_s,
        tracking_time_s=plan.mission.control.tracking_margin_time_s,
        takeoff=plan.mission.control.takeoff,
        margins=tuple(
            margin_model_from_spec(spec, params, measured=plan.mission.control.measured_margin)
            for spec, params in zip(plan.mission.swarms, plan.swarm_params)
        ),
        signing=link_signing_from_plan(plan),
        free_space=plan.free_space,
        fence=fence,
        fence_items=fence_items(fence, plan.frame) if fence.enabled else (),
    )


def margin_model_from_spec(spec: SwarmSpec, params: SwarmParams, *, measured: bool = True) -> MarginModel:
    """A swarm's `MarginModel` from its mission entry (`SwarmSpec`) and planner parameters:
    pinned by its `auto_margin`, else measured in flight (`control.measured_margin`), else its
    fixed `safety_margin_m` only."""
    auto = getattr(spec, "auto_margin", None)
    if auto is None:
        if measured:
            return MarginModel(
                base_m=params.safety_margin_m,
                k_sigma=MEASURED_MARGIN_K_SIGMA,
                speed_m_s=params.max_speed_m_s,
                measured=True,
            )
        return MarginModel(base_m=params.safety_margin_m)
    return MarginModel(
        base_m=params.safety_margin_m,
        k_sigma=auto.k_sigma,
        pos_noise_m=auto.pos_noise_m,
        latency_s=auto.latency_s,
        speed_m_s=params.max_speed_m_s,
        max_auto_m=auto.max_m if auto.max_m is not None else float("inf"),
    )
