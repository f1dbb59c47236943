"""The per-swarm flight controller: one planner process flying one swarm's PX4 vehicles.

`SwarmFlight.run()` flies this sequence:

1. connect to each own vehicle (`bridge.mavlink.link`), wait for its heartbeat;
2. ask for the telemetry it needs with MAV_CMD_SET_MESSAGE_INTERVAL (and HOME_POSITION once);
3. preflight: every own vehicle present, PX4 in the heartbeat, GPS 3-D fix, required sensors
   healthy, inside the area. Any failure raises `PreflightError` listing all of them, before
   anything is armed;
4. arm, take off to the swarm altitude (MAV_CMD_NAV_TAKEOFF, AMSL), wait for the altitude;
5. stream setpoints (zero horizontal velocity, altitude held) for PX4's warm-up, then OFFBOARD;
6. every control period: freshest telemetry -> mission ENU (each vehicle's `VehicleFrame`
   from its HOME_POSITION) -> `plan_step(..., plan_for=[own swarm])` -> one velocity-only
   SET_POSITION_TARGET_LOCAL_NED per vehicle, streamed at `rate_hz` by the link module.

Between 3 and 4 the planner is warmed up (`planner.warmup`: numba kernels compiled or loaded
from their disk cache) and a few steps of the mission's size are timed; when they do not fit in
the control period nothing is armed (`PreflightError`). Every velocity setpoint of step 6
expires `setpoint_life_s` after the step's time (min(tau_s, 2 control periods), at least 1.5
periods); past it the streamer sends a hold (zero horizontal velocity, a fresh altitude-hold
correction), so a stalled planner step never has its old velocity replayed.

Altitude is held by a vertical velocity correction (`codecs.altitude_hold_vz_ned_m_s`), so
every setpoint is velocity-only with one type_mask.

Other swarms are seen only through the ADSB_VEHICLE reports the own vehicles relay and the
mission's read-only `observe:` feeds; each is tracked (`bridge.flight.tracking`) and given to the
planner in its mission swarm when its ICAO address names a mission vehicle (the built-in
simulator's are `SITL_ICAO_BASE` + system id), or as a stand-alone obstacle otherwise. Reports
about the own vehicles (heard by their siblings) are kept apart: they place an own vehicle whose
link has gone quiet. A foreign vehicle is never commanded: links are opened
only to the own swarm's URLs, and `observe` links never send.

Runtime safety: an own vehicle whose telemetry is older than `stale_after_s` is
sent HOLD and no more setpoints, and becomes an obstacle inflated by max speed x age for the
others; an own vehicle outside the area is flown back toward the area's centroid; when the
own swarm and every fresh foreign track are calm for `converge_hold_s`, the swarm holds.
On the duration, Ctrl-C or SIGTERM (through `stop_event`) every own vehicle goes to HOLD
while its setpoints still stream, and with `land_at_end` lands. A refused command stops the
mission: the other vehicles go to HOLD (or disarm on the ground), then the error is raised.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from enum import Enum
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from bridge.mavlink import codecs
from bridge.autopilots import Autopilot, autopilot_for
from bridge.mavlink.codecs import MavLandedState, MessageId
from bridge.errors import CommandRejectedError, LinkTimeoutError, PreflightError, SwarmcoverError
from bridge.flight.estimation import CvFilter, FilterParams
from bridge.mission.geo import MissionFrame, VehicleFrame
from bridge.mavlink.link import SetpointStreamer, Stamped, VehicleLink
from bridge.flight.tracking import MarginModel, TrackingParams, TrackReport, TrackTable, TrackView
from planner.algorithm import AvoidanceParams, SwarmParams, plan_step
from planner.freespace import FreeSpace
from planner.warmup import timing_scene, warm_up

LOG = logging.getLogger(__name__)

Clock = Callable[[], float]

#: Planner stand-in parameters of an obstacle (a stale vehicle or an unidentified track): its
#: own Lloyd motion is capped at this speed, i.e. the planner assumes it stays put.
OBSTACLE_SPEED_M_S = 1e-4
#: The speed margin follows the largest observed speed over this window, s.
SPEED_MARGIN_WINDOW_S = 1.0
#: The response-time fit uses the telemetry of the last LAG_WINDOW_S, s.
LAG_WINDOW_S = 30.0
#: Span of the central difference that estimates the acceleration, s.
LAG_SPAN_S = 0.4
#: Sum of squared accelerations ((m/s^2)^2) the fit needs before it replaces the prior.
LAG_MIN_EVIDENCE = 20.0
#: Largest response time the fit may report, s.
LAG_MAX_S = 3.0
#: A foreign track reported below this altitude above the origin is on the ground, m.
LANDED_TRACK_ALT_M = 1.0
#: The own vehicles' telemetry filter: the prior noise is a GNSS/EKF estimate's, measured within
#: a second or two of 10 Hz telemetry (the window), so the margin at takeoff is not the prior's.
OWN_FILTER = FilterParams(prior_pos_sigma_m=0.5, prior_vel_sigma_m_s=0.3, noise_window=20)
#: The own vehicles' altitude filter (the altitude hold and the convergence check fly on it, not
#: on the raw reports, so GNSS noise is not turned into vertical velocity commands).
ALT_FILTER = FilterParams(prior_pos_sigma_m=0.5, prior_vel_sigma_m_s=0.3, noise_window=20, axes=1)
#: Traffic reports' filter: a transponder's GNSS position, noise measured over the same window.
TRACK_FILTER = FilterParams(prior_pos_sigma_m=1.0, prior_vel_sigma_m_s=0.5, noise_window=20)
#: The measured margin covers this many standard deviations of the filters' position uncertainty.
MEASURED_MARGIN_K_SIGMA = 3.0
#: Streams an autopilot sends by default that the bridge does not read (ATTITUDE,
#: ATTITUDE_QUATERNION, SERVO_OUTPUT_RAW, VFR_HUD, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED,
#: POSITION_TARGET_GLOBAL_INT, HIGHRES_IMU, DISTANCE_SENSOR, ALTITUDE, ODOMETRY).
UNUSED_STREAMS = (30, 31, 36, 74, 83, 85, 87, 105, 132, 141, 331)
#: Traffic positions remembered (`SwarmFlight._traffic_enu_m`): a few ticks of every aircraft.
TRAFFIC_ENU_MEMO = 256
#: Each own vehicle is asked for a TIMESYNC round trip this often (the link latency), s.
TIMESYNC_PERIOD_S = 1.0
#: Heartbeats (1 Hz) newer than this after a vehicle became active must show it armed in OFFBOARD.
AUTOPILOT_MODE_GRACE_S = 2.5
#: Unsigned datagrams rejected (with signing required) that prove the autopilot does not sign.
UNSIGNED_EVIDENCE = 5
#: Period of the status record in the log (the live view refreshes faster).
STATUS_LOG_PERIOD_S = 5.0
#: The automatic margin uses the largest telemetry age seen over this window, so it does not
#: follow the saw-tooth of report ages step by step (a radius that jitters every period slows
#: convergence; a steady upper bound is just as safe).
MARGIN_AGE_WINDOW_S = 3.0
#: Life of a streamed hover setpoint (before OFFBOARD, while rejoining, after a failed step). A
#: hover has zero horizontal velocity already, so its expiry only bounds how long its altitude
#: correction is replayed before the streamer's fresh altitude hold (the same thing) takes over;
#: long, so `setpoints_expired` counts stalled planner steps and not warm-ups.
HOVER_SETPOINT_LIFE_S = 60.0
#: A velocity setpoint lives at least this many control periods: the next step's setpoint comes
#: one period later plus its planning time, and a shorter life would hold a healthy flight.
MIN_SETPOINT_LIFE_PERIODS = 1.5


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
    area: Any
    """`planner.area.ConvexArea` in mission ENU."""
    density: Any
    """`planner.density.Density`."""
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
    signing: Any = field(default=None, repr=False)
    """`bridge.mavlink.signing.LinkSigning` of every link, or None (unsigned)."""
    free_space: FreeSpace | None = None
    """The free space F (`area` minus the no-fly zones, or a non-convex area; `area` is then its
    convex hull), or None: the planner flies in F and every setpoint keeps the discs in it."""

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
    """A vehicle this far outside the area is flown back."""
    return_speed_fraction: float = 0.5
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
    track_drop_after_s: float = 60.0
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
    takeover_alt_m: float = 2.0
    """Where an autopilot's own takeoff (ArduCopter's, see `_autopilot_takeoffs`) is handed to the
    planner: this high above home (or the swarm altitude, if lower), m."""


class VehicleState(str, Enum):
    """Where one own vehicle is in the sequence."""

    CONNECTING = "connecting"
    READY = "ready"
    ARMING = "arming"
    ARMED = "armed"
    TAKING_OFF = "taking off"
    WARMING = "warming"
    ACTIVE = "active"
    STALE = "stale"
    REJOINING = "rejoining"
    HOLD = "hold"
    LANDING = "landing"
    LANDED = "landed"
    FAILED = "failed"


@dataclass(frozen=True)
class VehicleStatus:
    """One own vehicle at one instant, for the live view and the report."""

    name: str
    state: str
    mode: str
    armed: bool
    link_age_s: float | None
    pos_enu_m: tuple[float, float] | None
    alt_m: float | None
    """Altitude above the mission origin."""
    speed_m_s: float | None


@dataclass(frozen=True)
class FlightStatus:
    """The swarm at one instant."""

    swarm: str
    phase: str
    elapsed_s: float
    steps: int
    vehicles: tuple[VehicleStatus, ...]
    tracks: int
    stale_tracks: int
    min_clearance_m: float | None
    """Smallest disc clearance seen this step among own vehicles and tracks (telemetry, not truth)."""
    coverage_cost: float | None


@dataclass
class _Own:
    """Per-vehicle bookkeeping of the controller (mutable, owned by the control thread)."""

    target: VehicleTarget
    link: VehicleLink
    state: VehicleState = VehicleState.CONNECTING
    frame: VehicleFrame | None = None
    last_pos_enu_m: np.ndarray | None = None
    last_vel_enu_m_s: np.ndarray | None = None
    last_cmd_enu_m_s: np.ndarray | None = None
    """The horizontal velocity last commanded by the planner (mission ENU, m/s)."""
    last_fresh_s: float | None = None
    stale_since_s: float | None = None
    fresh_since_s: float | None = None
    hold_sent_s: float | None = None
    streaming_since_s: float | None = None
    airborne_at_start: bool = False
    active_since_s: float | None = None
    """When it last became ACTIVE (planned and commanded in OFFBOARD)."""
    offboard_on_ground: bool = False
    """Switched to OFFBOARD on the ground (the OFFBOARD takeoff): secured by disarm, then HOLD."""
    autopilot: Any = None
    """Its firmware's strategy (`bridge.autopilots`), chosen from its first heartbeat."""
    events: list[str] = field(default_factory=list)
    job: threading.Thread | None = None
    """A command sequence running for it off the control thread (`SwarmFlight._submit`)."""
    kf: CvFilter = field(default_factory=lambda: CvFilter(OWN_FILTER))
    """Kalman filter of its telemetry (LOCAL_POSITION_NED, mission ENU): what the planner uses."""
    last_sample_s: float | None = None
    """Receive time of the last telemetry sample given to the filter (taken or gated)."""
    alt_kf: CvFilter = field(default_factory=lambda: CvFilter(ALT_FILTER))
    """Kalman filter of its altitude (GLOBAL_POSITION_INT, AMSL): the altitude hold's input."""
    last_alt_sample_s: float | None = None


@dataclass
class FlightReport:
    """What a swarm process did (JSON-ready through `as_dict`)."""

    swarm: str
    outcome: str = "not started"
    converged: bool = False
    converged_after_s: float | None = None
    steps: int = 0
    flight_s: float = 0.0
    plan_time_mean_ms: float | None = None
    plan_time_max_ms: float | None = None
    warmup_s: float | None = None
    """Time to warm the planner before arming (numba compiling, or loading its disk cache), s."""
    warmup_step_ms: list[float] = field(default_factory=list)
    """Steps of the mission's size timed after the warm-up, ms (their median fits the period)."""
    setpoint_life_s: float | None = None
    """How long each velocity setpoint lived before the streamer held instead, s."""
    setpoints_expired: int = 0
    """Streamer periods, over the own vehicles, in which a setpoint had expired and a hold was sent."""
    setpoint_rate_hz: dict[str, float] = field(default_factory=dict)
    links: dict[str, dict[str, Any]] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    final_positions_enu_m: dict[str, list[float]] = field(default_factory=dict)
    min_clearance_telemetry_m: float | None = None
    infeasible_steps: int = 0
    safety_limited_steps: int = 0
    planner_errors: int = 0
    tracks_seen: int = 0
    traffic_reports: dict[str, int] = field(default_factory=dict)
    """ADSB_VEHICLE reports taken in, per link (own vehicles and `observe:` feeds)."""
    start_monotonic_s: float | None = None
    """The process's monotonic clock when events' ``t_s`` was 0 (CLOCK_MONOTONIC is system-wide)."""
    margin_max_m: float | None = None
    """Largest avoidance margin the own swarm was planned with (fixed plus automatic), metres."""
    tracking_margin_max_m: float | None = None
    """Largest speed margin (speed x response time) added to a swarm's radius, metres."""
    response_time_s: float | None = None
    """The own vehicles' velocity response time the speed margin last used (fitted, or the prior), s."""
    tracking_error_m_s: dict[str, float] = field(default_factory=dict)
    """|achieved - commanded| horizontal velocity of the own vehicles in OFFBOARD: median, p95, max."""
    refused: list[str] = field(default_factory=list)
    """Vehicles left out after a refused command (``on_command_refused: continue``)."""
    position_noise_m: dict[str, float] = field(default_factory=dict)
    """Measured noise (1 sigma per axis) of each own vehicle's reported position, metres."""
    filter_sigma_max_m: float | None = None
    """Largest filter position uncertainty (1 sigma) the own swarm's margin used, metres."""
    link_latency_s: float | None = None
    """Largest one-way link latency measured (half a TIMESYNC round trip), s."""
    telemetry_gated: int = 0
    """Own position samples refused by their filter's innovation gate."""
    filter_resets: int = 0
    """Own filters restarted after a jump their noise could not explain (an EKF reset)."""
    traffic_gated: int = 0
    """Traffic reports refused by their track's innovation gate."""
    observers: dict[str, dict[str, int]] = field(default_factory=dict)
    """Per read-only `observe:` feed: messages received and sent (always 0: it never sends)."""

    def as_dict(self) -> dict[str, Any]:
        """Plain types for JSON."""
        return dict(self.__dict__)


# --- the controller ------------------------------------------------------------------------
class SwarmFlight:
    """Fly one swarm (see the module docstring)."""

    def __init__(
        self,
        mission: SwarmMission,
        *,
        settings: FlightSettings | None = None,
        duration_s: float | None = None,
        land_at_end: bool = False,
        stop_event: threading.Event | None = None,
        clock: Clock = time.monotonic,
        tlog_dir: Path | None = None,
        on_status: Callable[[FlightStatus], None] | None = None,
        autopilot: Autopilot | None = None,
    ) -> None:
        self.mission = mission
        self.settings = settings or FlightSettings()
        self.duration_s = duration_s
        self.land_at_end = land_at_end
        self.stop_event = stop_event or threading.Event()
        self.clock = clock
        self.tlog_dir = tlog_dir
        self.on_status = on_status
        self.autopilot: Any = autopilot
        """A strategy forced on every vehicle, or None: each vehicle's from its heartbeat."""
        self.report = FlightReport(swarm=mission.own)
        self.period_s = 1.0 / mission.rate_hz
        # The safety pass checks one control period ahead: in flight that is 1 / rate_hz (the
        # mission's dt_s is the offline simulator's step; they agree at the default 10 Hz).
        self.params = replace(mission.avoidance, dt_s=self.period_s)
        # A velocity setpoint is good for about one ORCA horizon or two control periods, whichever
        # is shorter, and at least until the next step's setpoint can arrive.
        self.setpoint_life_s = max(min(self.params.tau_s, 2.0 * self.period_s),
                                   MIN_SETPOINT_LIFE_PERIODS * self.period_s)
        self.report.setpoint_life_s = self.setpoint_life_s
        self._stalled = False
        """The `stall_step_at_s` test hook has fired."""
        self.tracks = TrackTable(
            TrackingParams(
                stale_after_s=self.settings.track_stale_after_s,
                drop_after_s=self.settings.track_drop_after_s,
                max_speed_m_s=max(s.max_speed_m_s for s in mission.swarms),
            ),
            filter_params=TRACK_FILTER,
        )
        self._tracks_lock = threading.Lock()
        self._enu_memo: OrderedDict[tuple[float, float, float], tuple[float, float, float]] = OrderedDict()
        self._enu_memo_lock = threading.Lock()
        self._own_tracks = TrackTable(self.tracks.params, filter_params=TRACK_FILTER)
        self._track_swarm: dict[int, str | None] = {}
        self._own: list[_Own] = []
        self._observers: list[VehicleLink] = []
        self._streamer: SetpointStreamer | None = None
        self._phase = "connecting"
        self._start_s = clock()
        self.report.start_monotonic_s = self._start_s
        self._flight_start_s: float | None = None
        self._plan_times_s: list[float] = []
        self._calm_since_s: float | None = None
        self._last_clearance: float | None = None
        self._last_cost: float | None = None
        self._last_cost_s = -math.inf
        self._status_stop = threading.Event()
        self._planner_failures = 0
        self._rejoin_refusal: CommandRejectedError | None = None
        """A rejoin's refused OFFBOARD under ``on_command_refused: hold_all`` (set by the job thread)."""
        self._recent_age: dict[str, _RecentMax] = {}
        self._settle_history: dict[str, deque[tuple[float, np.ndarray]]] = {}
        self._recent_speed: dict[str, _RecentMax] = {}
        self._lag = _LagEstimate()
        self._last_timesync_s = -math.inf
        self._outside_warned: set[str] = set()
        """Own vehicles already reported outside the area (said once each)."""
        self._tracking_samples: list[float] = []
        """Every |achieved - commanded| horizontal velocity sample of the own vehicles (reported)."""
        self._names_by_icao = {v.icao_address: v for v in mission.vehicles if v.icao_address is not None}
        self._own_names = {v.name for v in mission.own_vehicles}
        if not mission.own_vehicles:
            raise SwarmcoverError(f"swarm {mission.own!r} has no vehicles")

    # --- public --------------------------------------------------------------------------
    def run(self) -> FlightReport:
        """Fly the whole sequence; returns the report. Raises the errors of `bridge.errors`."""
        threading.Thread(target=self._status_loop, daemon=True, name="status").start()
        try:
            self._connect()
            self._configure_telemetry()
            self._preflight()
            self._warm_up_planner()
            if self.stop_event.is_set():
                self.report.outcome = "stopped before arming"
                return self.report
            if self.mission.takeoff == "offboard":
                self._offboard_takeoff()
                if self._flight_start_s is None:  # stopped before anything was armed
                    for own in self._own:
                        own.link.set_stream_setpoint(None)
                        if own.state == VehicleState.WARMING:
                            own.state = VehicleState.READY
                    return self.report
                self._control_loop()
            else:
                self._arm_and_take_off()
                if self.stop_event.is_set():
                    self.report.outcome = "stopped by operator during takeoff"
                else:
                    self._start_offboard()
                    self._control_loop()
            self._finish(land=self.land_at_end)
        except (CommandRejectedError, LinkTimeoutError) as exc:
            self._event("error", str(exc))
            self.report.outcome = f"stopped: {exc}"
            self._emergency_hold()
            raise
        except PreflightError as exc:
            self.report.outcome = f"preflight failed: {exc}"
            raise
        except BaseException:
            self._emergency_hold()
            raise
        finally:
            self._close()
        return self.report

    # --- 1. connect ----------------------------------------------------------------------
    def _connect(self) -> None:
        self._phase = "connecting"
        for target in self.mission.own_vehicles:
            tlog = None if self.tlog_dir is None else self.tlog_dir / f"{target.name}.tlog"
            link = VehicleLink(target.name, target.url, system_id=target.system_id, clock=self.clock,
                               tlog_path=tlog, signing=self.mission.signing)
            link.add_traffic_listener(self._on_traffic)
            self._own.append(_Own(target=target, link=link))
            link.open()
        for url in self.mission.observe:
            # An observe feed is read-only: it never sends (no streamer, no commands), and
            # its traffic reports are taken from whichever system sends them.
            observer = VehicleLink(f"observe:{url}", url, system_id=-1, clock=self.clock,
                                   signing=self.mission.signing)
            observer.accept_any_system = True
            observer.add_traffic_listener(self._on_traffic)
            self._observers.append(observer.open())
        self._streamer = SetpointStreamer([o.link for o in self._own], rate_hz=self.mission.rate_hz,
                                          clock=self.clock).start()
        missing = []
        deadline_s = self.clock() + self.settings.heartbeat_timeout_s
        require_signed = self.mission.signing is not None and self.mission.signing.require
        for own in self._own:
            remaining = max(0.1, deadline_s - self.clock())

            def answered(link: VehicleLink = own.link) -> bool:
                # An autopilot that cannot sign shows within a few of its heartbeats: stop
                # waiting then, and say so below, rather than time out on silence.
                return link.latest("heartbeat") is not None or (
                    require_signed and link.stats.signing_rejected >= UNSIGNED_EVIDENCE
                    and link.stats.unsigned_in >= UNSIGNED_EVIDENCE)
            try:
                own.link.wait_until(answered, what="heartbeat", timeout_s=remaining)
            except LinkTimeoutError:
                pass
            if own.link.latest("heartbeat") is None and not answered():
                missing.append(f"{own.target.name} ({own.target.url}, system id {own.target.system_id})")
        unsigned = [own for own in self._own if own.link.latest("heartbeat") is None and require_signed
                    and own.link.stats.signing_rejected > 0 and own.link.stats.unsigned_in > 0]
        if unsigned:
            names = ", ".join(o.target.name for o in unsigned)
            raise PreflightError(
                f"preflight failed, nothing armed: {names} answer only unsigned MAVLink "
                f"({sum(o.link.stats.unsigned_in for o in unsigned)} unsigned datagrams rejected). The autopilot "
                f"does not sign (PX4 v1.17 has no MAVLink 2 signing; ArduPilot signs once the key is set on it, with "
                f"SETUP_SIGNING while disarmed), so signing.require: true cannot be honoured "
                f"on it; fly it with signing.require: false (signed out, unsigned in accepted) or without signing")
        if missing:
            raise LinkTimeoutError("heartbeat of " + ", ".join(missing), self.settings.heartbeat_timeout_s)
        # The firmware is known from the first heartbeat: refuse others before asking anything.
        foreign = []
        for own in self._own:
            hb = own.link.latest("heartbeat").value
            own.autopilot = _choose_autopilot(self.autopilot, hb)
            if own.autopilot is None:
                wanted = "PX4 or ArduPilot" if self.autopilot is None else self.autopilot.name
                foreign.append(f"{own.target.name}: autopilot is {_autopilot_name(hb.autopilot)}, not {wanted}")
        if foreign:
            raise PreflightError("preflight failed, nothing armed:\n  " + "\n  ".join(foreign))
        self._log("all %d vehicles answered", len(self._own))

    # --- 2. telemetry rates ----------------------------------------------------------------
    def _configure_telemetry(self) -> None:
        self._phase = "telemetry"
        rate = max(self.mission.rate_hz, 5.0)
        requests = [
            (MessageId.GLOBAL_POSITION_INT, rate),
            (MessageId.LOCAL_POSITION_NED, rate),
            (MessageId.SYS_STATUS, 2.0),
            (MessageId.GPS_RAW_INT, 2.0),
            (MessageId.EXTENDED_SYS_STATE, 2.0),
            *self.settings.message_rates_hz,
        ]

        def configure(own: _Own) -> None:
            for msg_id, hz in requests:
                ack = own.link.command(codecs.set_message_interval(int(msg_id), hz),
                                       timeout_s=self.settings.command_timeout_s,
                                       retries=self.settings.command_retries,
                                       what=f"SET_MESSAGE_INTERVAL({_msg_name(msg_id)})")
                if ack.result != codecs.MavResult.ACCEPTED:
                    # A rate we could not set is not fatal: the preflight below checks that
                    # the telemetry itself arrives.
                    self._event("warning", f"{own.target.name}: rate of {_msg_name(msg_id)} not set "
                                           f"({ack.result_name})")
            for msg_id in self.settings.unused_streams:
                # Not read by the planner: parsing them cost each swarm process of a real PX4
                # flight most of its CPU (PX4's onboard link sends ~400 messages/s per vehicle,
                # ~290 of them ATTITUDE, HIGHRES_IMU, ATTITUDE_QUATERNION, ODOMETRY, ...). Other
                # links (the ground station's) keep theirs; a refusal is harmless.
                ack = own.link.command(codecs.stop_message(int(msg_id)), timeout_s=self.settings.command_timeout_s,
                                       retries=self.settings.command_retries, what=f"SET_MESSAGE_INTERVAL({msg_id}, off)")
                if ack.result != codecs.MavResult.ACCEPTED:
                    LOG.debug("%s: stream %d not stopped (%s)", own.target.name, msg_id, ack.result_name)
            own.link.command(codecs.request_message(int(MessageId.HOME_POSITION)),
                             timeout_s=self.settings.command_timeout_s,
                             retries=self.settings.command_retries, what="REQUEST_MESSAGE(HOME_POSITION)")

        self._for_each(configure)

    # --- 3. preflight ----------------------------------------------------------------------
    def _prearm_reasons(self, own: _Own) -> list[str]:
        """The vehicle's own words for its failing pre-arm checks: those it said already, else
        what it says when asked (ArduPilot's MAV_CMD_RUN_PREARM_CHECKS), waiting up to
        PREARM_REASON_WAIT_S for them. Asking arms nothing."""
        reasons = _arming_reasons(own.link.statustexts())
        cmd = own.autopilot.run_prearm_checks()
        if reasons or cmd is None:
            return reasons
        asked_s = self.clock()
        try:
            own.link.command(cmd, timeout_s=self.settings.command_timeout_s, retries=1, what="RUN_PREARM_CHECKS")
        except LinkTimeoutError:
            return []
        while self.clock() < asked_s + PREARM_REASON_WAIT_S:
            reasons = _arming_reasons(own.link.statustexts(since_s=asked_s))
            if reasons:
                break
            time.sleep(0.05)
        return reasons

    def _preflight(self) -> None:
        self._phase = "preflight"
        problems: list[str] = []
        left_out: list[_Own] = []
        timeout_s = self.settings.telemetry_timeout_s
        for own in self._own:
            name = own.target.name
            hb: codecs.Heartbeat = own.link.latest("heartbeat").value
            try:
                home: codecs.HomePosition = own.link.wait_for("home", timeout_s=timeout_s).value
                gps: codecs.GpsRaw = own.link.wait_for("gps", timeout_s=timeout_s).value
                status: codecs.SysStatus = own.link.wait_for("sys_status", timeout_s=timeout_s).value
                local: codecs.LocalPosition = own.link.wait_for("local", timeout_s=timeout_s).value
            except LinkTimeoutError as exc:
                problems.append(f"{name}: {exc}")
                continue
            if not gps.has_3d_fix:
                problems.append(f"{name}: no 3-D GPS fix ({gps.fix_type.name})")
            required = int(codecs.PREFLIGHT_SENSORS)
            if not self.settings.check_prearm:
                required &= ~int(codecs.SysStatusSensor.PREARM_CHECK)
            bad = status.unhealthy_sensors(required)
            if self.settings.check_prearm and own.autopilot.prearm_in_health_only and not self._prearm_healthy(own):
                # PX4 v1.17 reports the pre-arm bit in SYS_STATUS health only (never in present),
                # and clears it while any arming check fails: absent means failing.
                bad = [b for b in bad if "PREARM" not in b] + ["PREARM_CHECK"]
            prearm_only = bad and all("PREARM" in b for b in bad)
            reasons = self._prearm_reasons(own) if any("PREARM" in b for b in bad) else []
            why = f" ({'; '.join(reasons)})" if reasons else ""
            if prearm_only and self.mission.on_command_refused == "continue":
                # It would refuse to arm: leave it out now (on the ground, never armed).
                left_out.append(own)
                self._event("warning", f"{name}: pre-arm checks failing{why}")
            elif bad:
                problems.append(f"{name}: failing checks: {', '.join(bad)}{why}")
            own.frame = VehicleFrame.from_home(home.lat_deg, home.lon_deg, home.alt_amsl_m, self.mission.frame)
            pos = own.frame.local_ned_to_mission_enu(np.array(local.pos_ned_m))
            own.last_pos_enu_m = pos[:2]
            own.last_fresh_s = own.link.latest("local").received_s
            inside = self.mission.area.contains(pos[None, :2], tol_m=self.settings.area_tol_m)
            if not bool(np.asarray(inside).reshape(-1)[0]):
                problems.append(f"{name}: at ENU ({pos[0]:.1f}, {pos[1]:.1f}) m, outside the area")
            ext = own.link.latest("ext_state")
            in_air = ext is not None and ext.value.landed_state == MavLandedState.IN_AIR
            if hb.armed and in_air:
                own.airborne_at_start = True  # a restarted planner takes it over without re-arming
                self._event("info", f"{name} already airborne: taken over without arming")
            elif hb.armed:
                problems.append(f"{name}: already armed on the ground")
        if not problems:
            problems += self._set_failsafe_params()
        if problems:
            raise PreflightError("preflight failed, nothing armed:\n  " + "\n  ".join(problems))
        for own in self._own:
            own.state = VehicleState.READY
        for own in left_out:
            self._leave_out(own, "arm (pre-arm checks failing)")
        self._log("preflight passed for %d vehicles", len(self._own) - len(left_out))

    def _prearm_healthy(self, own: _Own) -> bool:
        """Wait (up to `telemetry_timeout_s`) for SYS_STATUS to report the pre-arm checks passing."""
        def healthy() -> bool:
            st = own.link.latest("sys_status")
            return st is not None and bool(st.value.sensors_health & codecs.SysStatusSensor.PREARM_CHECK)
        try:
            own.link.wait_until(healthy, what="pre-arm checks", timeout_s=self.settings.telemetry_timeout_s)
        except LinkTimeoutError:
            return False
        return True

    def _set_failsafe_params(self) -> list[str]:
        """Set the autopilot's own failsafe parameters from the mission and read them back."""
        problems: list[str] = []
        set_names: list[str] = []

        def configure(own: _Own) -> None:
            requests = own.autopilot.failsafe_params(offboard_loss_action=self.mission.offboard_loss_action,
                                                     offboard_loss_timeout_s=self.mission.offboard_loss_timeout_s,
                                                     control_period_s=self.period_s)
            for req in requests:
                try:
                    got = own.link.param_set(req.name, req.value, param_type=req.param_type,
                                             timeout_s=self.settings.command_timeout_s,
                                             retries=self.settings.command_retries)
                except LinkTimeoutError as exc:
                    problems.append(f"{own.target.name}: {req.name} could not be set ({exc})")
                    continue
                if abs(got - req.value) > req.tolerance:
                    problems.append(f"{own.target.name}: {req.name} reads back {got:g} after setting {req.value:g}")
                else:
                    own.events.append(f"{req.name} = {got:g}")
                    set_names.append(f"{own.target.name} {req.name}={got:g}")

        self._for_each(configure)
        if not problems:
            self._log("failsafe parameters set and read back: %s", ", ".join(sorted(set_names)))
        return problems

    def _warm_up_planner(self) -> None:
        """Compile (or load) the planner's kernels, then time steps of this mission's size;
        PreflightError, before anything is armed, when they do not fit in the control period."""
        self._phase = "planner warm-up"
        mission = self.mission
        t0 = time.perf_counter()
        warm_up(mission.area, density=mission.density, swarms=mission.swarms, params=self.params)
        self.report.warmup_s = time.perf_counter() - t0
        # Every planner runs every vehicle's LP ("safe" mode): the size is the whole mission's.
        counts = [sum(1 for v in mission.vehicles if v.swarm == s.name) for s in mission.swarms]
        scene = timing_scene(mission.area, counts)
        still = [np.zeros_like(p) for p in scene]
        own = [s.name for s in mission.swarms].index(mission.own)
        # Timed in up to PLANNER_CHECK_ROUNDS rounds a second apart, the best round counting: a
        # start-up load spike (autopilots booting, the other planners compiling) is not the steady
        # state, while a machine too slow in every round still refuses.
        times_s: list[float] = []
        typical_s = float("inf")
        for round_index in range(PLANNER_CHECK_ROUNDS):
            if round_index:
                time.sleep(1.0)
            round_s = []
            for _ in range(max(1, self.settings.planner_check_steps)):
                t1 = time.perf_counter()
                plan_step(scene, still, mission.swarms, mission.area, density=mission.density, params=self.params,
                          plan_for=[own], free_space=mission.free_space)
                round_s.append(time.perf_counter() - t1)
            if float(np.median(round_s)) < typical_s:
                times_s, typical_s = round_s, float(np.median(round_s))
            if typical_s <= self.period_s:
                break
        self.report.warmup_step_ms = [round(t * 1000.0, 3) for t in times_s]
        self._log("planner warmed up in %.2f s; a step of %d vehicles takes %.1f ms (median of %d, worst %.1f ms), "
                  "the control period is %.1f ms", self.report.warmup_s, sum(counts), typical_s * 1e3,
                  len(times_s), max(times_s) * 1e3, self.period_s * 1e3)
        if typical_s > self.period_s:
            raise PreflightError(
                f"preflight failed, nothing armed: the planner cannot keep up on this machine: a step of this "
                f"mission's size ({sum(counts)} vehicles) takes {typical_s * 1e3:.1f} ms (median of {len(times_s)} "
                f"timed steps after warm-up, worst {max(times_s) * 1e3:.1f} ms), longer than the control period of "
                f"{self.period_s * 1e3:.1f} ms (control.rate_hz {mission.rate_hz:g}); lower control.rate_hz or "
                f"free the CPU")

    # --- 4. arm and take off ----------------------------------------------------------------
    def _arm_and_take_off(self) -> None:
        self._phase = "arming"
        on_ground = [o for o in self._own if not o.airborne_at_start and o.state != VehicleState.FAILED]
        for own in on_ground:
            # ArduCopter takes off only in GUIDED: in it before arming (PX4 takes off from any mode).
            if own.autopilot.takeoff_after_arming and not self._checked(own, own.autopilot.set_offboard(), "OFFBOARD",
                                                                        by_policy=True):
                continue
            if self._checked(own, own.autopilot.arm(), "arm", by_policy=True):
                own.state = VehicleState.ARMED
                self._event("info", f"{own.target.name} armed")
        on_ground = [o for o in on_ground if o.state == VehicleState.ARMED]
        self._phase = "takeoff"
        alt = self.mission.target_alt_amsl_m
        for own in on_ground:
            if self._checked(own, own.autopilot.takeoff(alt_amsl_m=alt, home_alt_amsl_m=self._home_alt_amsl_m(own)),
                             "takeoff", by_policy=True):
                own.state = VehicleState.TAKING_OFF
        on_ground = [o for o in on_ground if o.state == VehicleState.TAKING_OFF]
        deadline_s = self.clock() + self.settings.takeoff_timeout_s
        for own in on_ground:
            def reached(own: _Own = own) -> bool:
                if self.stop_event.is_set():
                    return True  # stopped: hold where it is now, do not finish the climb first
                gp = own.link.latest("global")  # re-entrant: the predicate runs under the link's lock
                return gp is not None and gp.value.alt_amsl_m >= alt - self.settings.altitude_tol_m
            own.link.wait_until(reached, what=f"takeoff to {self.mission.altitude_m:.1f} m",
                                timeout_s=max(0.1, deadline_s - self.clock()))
        if not self.stop_event.is_set():
            self._log("all vehicles at %.1f m above the origin", self.mission.altitude_m)

    # --- 4'. take off in OFFBOARD ------------------------------------------------------------
    def _offboard_takeoff(self) -> None:
        """Stream setpoints, switch to OFFBOARD, arm: the climb is flown by the planner.

        The horizontal velocity comes from the planner from the first period on, so avoidance
        acts during the climb too (an autopilot's own takeoff drifts half a metre and more on
        GNSS, ../shared/px4-sitl/README.md, which is contact for vehicles parked a metre apart);
        the vertical velocity is the altitude hold's, climbing at `max_climb_m_s`. Vehicles
        already airborne (a restarted planner) only go back to OFFBOARD.
        """
        self._phase = "offboard"
        now_s = self.clock()
        flying = [o for o in self._own if o.state != VehicleState.FAILED]
        for own in flying:
            if own.airborne_at_start:
                self._stream_hover(own)
            else:
                # On the ground: zero velocity, no climb, until every vehicle of the swarm is
                # armed; a refusal then finds the others still on the ground (and disarms them).
                own.link.set_stream_setpoint(self._ground_setpoint(own), expires_s=now_s + HOVER_SETPOINT_LIFE_S,
                                             hold=partial(self._ground_setpoint, own))
            own.streaming_since_s = now_s
            own.state = VehicleState.WARMING
        warm_until_s = now_s + self._warmup_s(flying) + 3 * self.period_s
        while not self.stop_event.is_set() and self.clock() < warm_until_s:
            self._feed_filters()
            self._sleep(min(self.period_s, max(0.0, warm_until_s - self.clock())))
        if self.stop_event.is_set():
            self.report.outcome = "stopped before arming"
            return
        ready: list[_Own] = []
        for own in flying:
            if not self._checked(own, own.autopilot.set_offboard(), "OFFBOARD", by_policy=True):
                continue
            own.offboard_on_ground = not own.airborne_at_start
            if not own.airborne_at_start:
                self._phase = "arming"
                own.state = VehicleState.ARMING
                if not self._checked(own, own.autopilot.arm(), "arm", by_policy=True):
                    continue
                own.state = VehicleState.ARMED
            ready.append(own)
        ready = self._autopilot_takeoffs(ready)
        for own in ready:
            if not own.airborne_at_start:
                self._event("info", f"{own.target.name} armed in OFFBOARD: climbing to "
                                    f"{self.mission.altitude_m:.1f} m under the planner")
            self._stream_hover(own)
            own.state = VehicleState.ACTIVE
            own.active_since_s = self.clock()
            own.last_fresh_s = self.clock()
        self._flight_start_s = self.clock()
        self._event("info", "all vehicles in OFFBOARD")

    # --- 4''. the autopilot's own takeoff where velocity setpoints cannot leave the ground --------
    def _autopilot_takeoffs(self, ready: list[_Own]) -> list[_Own]:
        """Vehicles whose strategy says `takeoff_after_arming` (ArduCopter: GUIDED does not climb off
        the ground on setpoints, and a setpoint during its takeoff aborts it, back onto the ground) get
        no setpoints, MAV_CMD_NAV_TAKEOFF to the swarm altitude, and are handed to the planner once
        `takeover_alt_m` up; the others stream their hover meanwhile. Returns the vehicles that flew."""
        lifting = [o for o in ready if not o.airborne_at_start and getattr(o.autopilot, "takeoff_after_arming", False)]
        if not lifting:
            return ready
        for own in ready:
            if own not in lifting:
                self._stream_hover(own)
        self._phase = "takeoff"
        alt = self.mission.target_alt_amsl_m
        refused: list[_Own] = []

        def lift(own: _Own) -> None:
            own.link.set_stream_setpoint(None)
            home_alt_m = self._home_alt_amsl_m(own)
            if not self._checked(own, own.autopilot.takeoff(alt_amsl_m=alt, home_alt_amsl_m=home_alt_m),
                                 "takeoff", by_policy=True):
                refused.append(own)
                return
            own.state = VehicleState.TAKING_OFF
            handover_amsl_m = min(alt - self.settings.altitude_tol_m, home_alt_m + self.settings.takeover_alt_m)

            def up() -> bool:
                if self.stop_event.is_set():
                    return True
                gp = own.link.latest("global")
                return gp is not None and gp.value.alt_amsl_m >= handover_amsl_m
            own.link.wait_until(up, what=f"takeoff to {handover_amsl_m - home_alt_m:.1f} m above home",
                                timeout_s=self.settings.takeoff_timeout_s)

        self._for_each(lift)
        self._log("autopilot takeoffs done: %s handed to the planner", ", ".join(o.target.name for o in lifting))
        return [o for o in ready if o not in refused]

    def _home_alt_amsl_m(self, own: _Own) -> float:
        """Its home's altitude AMSL (HOME_POSITION, read at preflight), m."""
        home = own.link.latest("home")
        return self.mission.frame.origin.alt_amsl_m if home is None else float(home.value.alt_amsl_m)

    @staticmethod
    def _warmup_s(owns: list[_Own]) -> float:
        """The longest setpoint stream any of `owns`' autopilots needs before OFFBOARD, s."""
        return max((o.autopilot.offboard_warmup_s for o in owns if o.autopilot is not None), default=0.0)

    # --- 5. offboard ---------------------------------------------------------------------
    def _start_offboard(self) -> None:
        self._phase = "offboard"
        now_s = self.clock()
        flying = [o for o in self._own if o.state != VehicleState.FAILED]
        for own in flying:
            self._stream_hover(own)
            own.streaming_since_s = now_s
            own.state = VehicleState.WARMING
        # PX4 needs setpoints at > 2 Hz for about a second before it accepts OFFBOARD.
        self._sleep(self._warmup_s(flying) + 3 * self.period_s)
        for own in flying:
            if self._checked(own, own.autopilot.set_offboard(), "OFFBOARD", by_policy=True):
                own.state = VehicleState.ACTIVE
                own.active_since_s = self.clock()
                own.last_fresh_s = self.clock()
        self._flight_start_s = self.clock()
        self._event("info", "all vehicles in OFFBOARD")

    # --- 6. control loop -----------------------------------------------------------------
    def _control_loop(self) -> None:
        self._phase = "flying"
        next_tick_s = self.clock()
        assert self._flight_start_s is not None
        try:
            while not self.stop_event.is_set():
                now_s = self.clock()
                if self._rejoin_refusal is not None:
                    raise self._rejoin_refusal  # hold_all: stop the mission from this thread
                if self.duration_s is not None and now_s - self._flight_start_s >= self.duration_s:
                    self._event("info", f"duration of {self.duration_s:.0f} s reached")
                    self.report.outcome = "duration reached"
                    break
                self._update_own(now_s)
                if now_s - self._last_timesync_s >= TIMESYNC_PERIOD_S:
                    self._last_timesync_s = now_s
                    for own in self._own:
                        own.link.send_timesync()
                active = [o for o in self._own if o.state == VehicleState.ACTIVE]
                if not active and not any(o.state == VehicleState.REJOINING for o in self._own):
                    raise LinkTimeoutError(f"telemetry of every vehicle of swarm {self.mission.own}",
                                           self.settings.stale_after_s)
                if active:
                    try:
                        converged = self._plan_and_command(active, now_s)
                        self._planner_failures = 0
                    except Exception as exc:  # noqa: BLE001 - one bad step must not drop the swarm
                        converged = False
                        self._planner_failed(active, exc)
                    self._check_overrun()
                    if converged and self.duration_s is None:
                        self.report.outcome = "converged"
                        break
                next_tick_s += self.period_s
                delay_s = next_tick_s - self.clock()
                if delay_s < -self.period_s:
                    next_tick_s = self.clock()  # fell behind: do not try to catch up in a burst
                elif delay_s > 0:
                    self.stop_event.wait(delay_s)
            else:
                self._event("info", "stop requested")
                self.report.outcome = "stopped by operator"
        finally:
            # Also when the loop stops on an error (a planner fallen behind, a refusal).
            self.report.flight_s = self.clock() - self._flight_start_s

    def _traffic_enu_m(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """A traffic report's position in mission ENU, memoised: every own receiver relays the
        same broadcast of another aircraft, and pyproj's transform of one point was the largest
        cost of a swarm process on real PX4 (13 % of its CPU at 68 reports/s per vehicle)."""
        key = (lat_deg, lon_deg, alt_m)
        with self._enu_memo_lock:
            pos = self._enu_memo.get(key)
        if pos is None:
            e, n, u = (float(x) for x in self.mission.frame.geodetic_to_enu(lat_deg, lon_deg, alt_m))
            pos = (e, n, u)
            with self._enu_memo_lock:
                self._enu_memo[key] = pos
                while len(self._enu_memo) > TRAFFIC_ENU_MEMO:
                    self._enu_memo.popitem(last=False)
        return pos

    def _check_overrun(self) -> None:
        """A planner whose recent steps take longer than a setpoint lives (a machine loaded
        after takeoff) leaves its setpoints to expire between steps, the vehicles lurching from
        hover to motion on stale plans; a real PX4 flight of 8 vehicles on 2 loaded cores did so
        (steps of 130-460 ms for a 100 ms period, setpoints living 200 ms) and touched. When the
        median of the last `overrun_window_steps` steps is over the setpoint life, the swarm is
        held and the flight ends, saying so (SwarmcoverError). Slower than the period but within
        the life, the loop runs late yet every vehicle stays commanded: that is reported, not
        stopped (the preflight check already refused a planner slower than the period)."""
        window = self.settings.overrun_window_steps
        if window <= 0 or len(self._plan_times_s) < window:
            return
        typical_s = float(np.median(self._plan_times_s[-window:]))
        if typical_s > self.setpoint_life_s:
            text = (f"swarm {self.mission.own}: the planner fell behind in flight: its last {window} steps took "
                    f"{typical_s * 1e3:.0f} ms (median), longer than a setpoint lives "
                    f"({self.setpoint_life_s * 1e3:.0f} ms; control period {self.period_s * 1e3:.0f} ms): "
                    "the machine is overloaded; vehicles held")
            self._event("error", text)
            self.report.outcome = f"stopped: {text}"
            raise SwarmcoverError(text)

    def _planner_failed(self, active: list[_Own], exc: Exception) -> None:
        """A planner step raised: hover this period; give up (holding) after a few in a row."""
        self._planner_failures += 1
        self.report.planner_errors += 1
        LOG.exception("[%s] planner step failed (%d in a row)", self.mission.own, self._planner_failures)
        for own in active:
            self._stream_hover(own)
        if self._planner_failures >= self.settings.max_planner_failures:
            raise SwarmcoverError(f"swarm {self.mission.own}: the planner failed {self._planner_failures} "
                                  f"steps in a row ({type(exc).__name__}: {exc}); vehicles held") from exc

    def _update_own(self, now_s: float) -> None:
        """Freshness of every own vehicle: stale ones are held, recovered ones rejoin."""
        for own in self._own:
            if own.state == VehicleState.ACTIVE and self._autopilot_took_over(own, now_s):
                continue
            local = own.link.latest("local")
            fresh = local is not None and now_s - local.received_s <= self.settings.stale_after_s
            self._filter_alt(own)
            if fresh and local.received_s != own.last_sample_s:
                pos, vel = self._filter_own(own, local)
                own.last_fresh_s = local.received_s
                if own.state == VehicleState.ACTIVE and own.last_cmd_enu_m_s is not None:
                    error = float(np.linalg.norm(vel - own.last_cmd_enu_m_s))
                    self._tracking_samples.append(error)  # reported: how well the autopilot follows
                    self._lag.update(own.target.name, local.received_s, vel, own.last_cmd_enu_m_s)
            if own.state == VehicleState.ACTIVE and not fresh:
                own.state = VehicleState.STALE
                own.stale_since_s = now_s
                own.fresh_since_s = None
                own.link.set_stream_setpoint(None)
                if self.mission.on_vehicle_lost == "hold":
                    self._send_hold_unchecked(own, now_s)
                    self._event("warning", f"{own.target.name} stale (no telemetry for "
                                           f"{self.settings.stale_after_s:.1f} s): HOLD sent, avoided")
                else:
                    self._event("warning", f"{own.target.name} stale (no telemetry for "
                                           f"{self.settings.stale_after_s:.1f} s): setpoints stopped, left to "
                                           f"its offboard-loss action, avoided")
            elif own.state == VehicleState.STALE:
                if fresh:
                    own.fresh_since_s = own.fresh_since_s or now_s
                    if now_s - own.fresh_since_s >= self.settings.rejoin_after_s:
                        self._rejoin(own, now_s)
                else:
                    own.fresh_since_s = None
                    if self.mission.on_vehicle_lost == "hold" and (
                            own.hold_sent_s is None or now_s - own.hold_sent_s >= 1.0):
                        self._send_hold_unchecked(own, now_s)  # repeat: the link may come back
            elif own.state == VehicleState.REJOINING:
                assert own.streaming_since_s is not None
                if now_s - own.streaming_since_s >= own.autopilot.offboard_warmup_s + 0.3:
                    self._submit(own, self._finish_rejoin)

    def _feed_filters(self) -> None:
        """Give every own vehicle's filter its newest telemetry sample (before the control loop,
        so the noise is measured by the time the planner flies)."""
        for own in self._own:
            local = own.link.latest("local")
            if own.frame is not None and local is not None and local.received_s != own.last_sample_s:
                self._filter_own(own, local)
            self._filter_alt(own)

    def _filter_alt(self, own: _Own) -> None:
        gp = own.link.latest("global")
        if gp is not None and gp.received_s != own.last_alt_sample_s:
            own.last_alt_sample_s = gp.received_s
            if not own.alt_kf.update(gp.received_s, gp.value.alt_amsl_m, -gp.value.vel_ned_m_s[2]):
                self.report.telemetry_gated += 1

    def _alt_amsl_m(self, own: _Own) -> float | None:
        """The vehicle's altitude (AMSL) as its filter has it now, or None before any report."""
        kf = own.alt_kf
        if not kf.started:
            return None
        return float(kf.estimate(max(self.clock(), kf.t_s or 0.0)).pos_m[0])

    def _filter_own(self, own: _Own, local: Stamped[Any]) -> tuple[np.ndarray, np.ndarray]:
        """One telemetry sample through the vehicle's Kalman filter; returns
        the sample's own position and velocity (mission ENU)."""
        assert own.frame is not None
        t_s = local.received_s
        pos = own.frame.local_ned_to_mission_enu(np.array(local.value.pos_ned_m))[:2]
        vel = own.frame.local_ned_vel_to_mission_enu(np.array(local.value.vel_ned_m_s))[:2]
        own.last_sample_s = t_s
        resets = own.kf.resets
        if not own.kf.update(t_s, pos, vel):
            self.report.telemetry_gated += 1
            if own.last_pos_enu_m is not None:
                return pos, vel  # the filter predicts on; its uncertainty (and so the margin) grows
        if own.kf.resets != resets:
            self.report.filter_resets += 1
            self._event("warning", f"{own.target.name}: position jumped beyond its noise "
                                   f"{own.kf.params.reset_after} samples in a row; filter restarted there")
        est = own.kf.estimate(t_s)
        own.last_pos_enu_m = est.pos_m
        own.last_vel_enu_m_s = est.vel_m_s
        self.report.position_noise_m[own.target.name] = round(own.kf.pos_noise_m, 4)
        return pos, vel

    def _autopilot_took_over(self, own: _Own, now_s: float) -> bool:
        """An active vehicle whose autopilot left OFFBOARD or disarmed on its own (a failsafe,
        a pilot, a crash): stop commanding it, keep avoiding it, say so. True when it did."""
        hb = own.link.latest("heartbeat")
        since_s = own.active_since_s
        if hb is None or since_s is None or hb.received_s < since_s + AUTOPILOT_MODE_GRACE_S:
            return False  # heartbeats come at 1 Hz: give the switch to OFFBOARD time to show
        armed, offboard = bool(hb.value.armed), own.autopilot.is_offboard(hb.value)
        if armed and offboard:
            return False
        own.link.set_stream_setpoint(None)
        own.state = VehicleState.FAILED
        what = "disarmed" if not armed else f"left OFFBOARD for {own.autopilot.mode_name(hb.value)}"
        self._event("warning", f"{own.target.name}: the autopilot {what} on its own; no longer commanded, "
                               f"avoided where it is")
        if all(o.state == VehicleState.FAILED for o in self._own):
            raise CommandRejectedError(own.target.name, "OFFBOARD", f"every vehicle of swarm {self.mission.own} "
                                                                    f"was taken over by its autopilot")
        return True

    def _rejoin(self, own: _Own, now_s: float) -> None:
        hb = own.link.latest("heartbeat")
        if hb is None or not hb.value.armed:
            return  # rebooted or landed: not taken back automatically
        own.state = VehicleState.REJOINING
        self._stream_hover(own)
        own.streaming_since_s = now_s
        self._event("info", f"{own.target.name} fresh again: streaming before OFFBOARD")

    def _finish_rejoin(self, own: _Own) -> None:
        if own.state != VehicleState.REJOINING:
            return
        own.state = VehicleState.WARMING  # not planned until OFFBOARD is confirmed
        try:
            self._checked(own, own.autopilot.set_offboard(), "OFFBOARD (rejoin)")
        except CommandRejectedError as exc:
            own.link.set_stream_setpoint(None)
            own.state = VehicleState.STALE
            own.stale_since_s = self.clock()
            if exc.result == "TEMPORARILY_REJECTED":  # "not now": tried again while it stays fresh
                self._event("warning", f"{own.target.name} could not rejoin: {exc}")
            elif self.mission.on_command_refused == "continue":
                try:
                    self._leave_out(own, "OFFBOARD (rejoin)")  # held (PX4 keeps it so), avoided
                except CommandRejectedError as every:
                    self._rejoin_refusal = every
            else:
                # A refusal is the failsafe policy's to answer: hold_all stops the mission. This
                # is a job thread, so the control loop raises it.
                self._rejoin_refusal = exc
            return
        except LinkTimeoutError as exc:
            own.link.set_stream_setpoint(None)
            own.state = VehicleState.STALE
            own.stale_since_s = self.clock()
            self._event("warning", f"{own.target.name} could not rejoin: {exc}")
            return
        own.state = VehicleState.ACTIVE
        own.active_since_s = self.clock()
        self._event("info", f"{own.target.name} back in the mission")

    def _plan_and_command(self, active: list[_Own], now_s: float) -> bool:
        # Uncertainty-aware radius: the oldest own
        # telemetry, or the least certain filter, sets the margin.
        age_s = max(now_s - (o.last_fresh_s if o.last_fresh_s is not None else now_s) for o in active)
        estimates = [o.kf.estimate(max(now_s, o.kf.t_s or now_s)) for o in active]
        sigma_m = max(e.pos_sigma_m for e in estimates)
        self.report.filter_sigma_max_m = max(self.report.filter_sigma_max_m or 0.0, sigma_m)
        own_speed_m_s = max(float(np.linalg.norm(e.vel_m_s)) for e in estimates)
        own_params = replace(self.mission.own_params, safety_margin_m=self._margin_m(
            self.mission.own, now_s, age_s, speed_m_s=own_speed_m_s, sigma_m=sigma_m))
        prev_margin = self.report.margin_max_m
        self.report.margin_max_m = max(prev_margin or 0.0, own_params.safety_margin_m)
        # Where the vehicles are now, by their filters (predicted past the telemetry's age).
        positions = [np.array([e.pos_m for e in estimates])]
        velocities = [np.array([e.vel_m_s for e in estimates])]
        swarms: list[SwarmParams] = [own_params]
        obstacles = self._obstacles(now_s, active)
        for params, pos, vel in obstacles:
            swarms.append(params)
            positions.append(pos)
            velocities.append(vel)
        t0 = time.perf_counter()
        stall_at_s = self.settings.stall_step_at_s
        if (stall_at_s is not None and not self._stalled and self._flight_start_s is not None
                and now_s - self._flight_start_s >= stall_at_s):
            # Test hook (FlightSettings.stall_step_at_s): this step hangs like a compiling or
            # swapped-out planner; the setpoints streamed meanwhile must expire into holds.
            self._stalled = True
            self._event("warning", f"test hook: planner step stalled for {self.settings.stall_for_s:.1f} s")
            self.stop_event.wait(self.settings.stall_for_s)
        slow_from_s = self.settings.slow_steps_from_s
        if slow_from_s is not None and self._flight_start_s is not None and now_s - self._flight_start_s >= slow_from_s:
            self.stop_event.wait(self.settings.slow_step_s)  # test hook (FlightSettings.slow_steps_from_s)
        step = plan_step(positions, velocities, swarms, self.mission.area, density=self.mission.density,
                         params=self._step_params(), plan_for=[0], free_space=self.mission.free_space)
        self._plan_times_s.append(time.perf_counter() - t0)
        self.report.steps += 1
        vel_cmd = np.asarray(step.velocities_enu_m_s[0], dtype=float)
        if step.infeasible[0] is not None:
            self.report.infeasible_steps += int(np.count_nonzero(step.infeasible[0]))
        if step.safety_limited[0] is not None:
            self.report.safety_limited_steps += int(np.count_nonzero(step.safety_limited[0]))

        area = self.mission.area
        free_space = self.mission.free_space
        inside = np.asarray(area.contains(positions[0], tol_m=self.settings.area_tol_m)).reshape(-1)
        if free_space is not None:
            # In F: outside the (possibly non-convex) outer ring or in a zone is outside. The
            # planner's own velocity then leaves by the nearest way (F's boundary is an ORCA
            # obstacle, never relaxed), where a straight line to the centroid could cross a zone.
            in_free = np.asarray(free_space.contains(positions[0], tol_m=self.settings.area_tol_m)).reshape(-1)
            for k, own in enumerate(active):
                if not in_free[k] and own.target.name not in self._outside_warned:
                    self._outside_warned.add(own.target.name)
                    self._event("warning", f"{own.target.name} in a no-fly zone or outside the area: "
                                           "flying it out by the nearest way")
            inside = np.ones_like(inside)
        # Good from the step's telemetry snapshot (`now_s`, not each report's receive time, which is
        # up to a telemetry period older and would expire healthy steps) for `setpoint_life_s`.
        expires_s = now_s + self.setpoint_life_s
        for k, own in enumerate(active):
            vel = vel_cmd[k]
            if not inside[k]:
                # Outside the area (a gust, a bad estimate): fly straight back toward the centroid.
                back = np.asarray(area.centroid_enu_m, dtype=float) - positions[0][k]
                dist = float(np.linalg.norm(back))
                speed = own_params.max_speed_m_s * self.settings.return_speed_fraction
                vel = back / dist * speed if dist > 0 else np.zeros(2)
                if own.target.name not in self._outside_warned:
                    self._outside_warned.add(own.target.name)
                    self._event("warning", f"{own.target.name} outside the area: flying it back")
            own.last_cmd_enu_m_s = np.array(vel, dtype=float)
            own.link.set_stream_setpoint(self._velocity_setpoint(own, vel), expires_s=expires_s,
                                         hold=partial(self._hover_setpoint, own))

        radii = np.concatenate([np.full(p.shape[0], s.radius_m) for s, p in zip(swarms, positions)])
        clearance = _min_clearance(np.concatenate(positions), radii)
        if clearance is not None:
            prev = self.report.min_clearance_telemetry_m
            self.report.min_clearance_telemetry_m = clearance if prev is None else min(prev, clearance)
        self._note_step(now_s, step=step, positions=positions[0], clearance=clearance)
        return self._converged(now_s)

    def _margin_m(self, swarm: str, now_s: float, age_s: float, *, speed_m_s: float = 0.0,
                  sigma_m: float = 0.0) -> float:
        """Swarm `swarm`'s margin for telemetry `age_s` old or, measured, filters `sigma_m`
        uncertain (the recent largest of either), plus its speed margin for vehicles flying at
        `speed_m_s` (see `_speed_margin_m`)."""
        model = self.mission.margin_model(swarm)
        window = self._recent_age.setdefault(swarm, _RecentMax(MARGIN_AGE_WINDOW_S))
        if model.measured:
            margin = model.margin_m(age_s, sigma_m=window.update(now_s, sigma_m), latency_s=self._latency_s())
        else:
            margin = model.margin_m(window.update(now_s, age_s))
        return margin + self._speed_margin_m(swarm, now_s, speed_m_s)

    def _latency_s(self) -> float:
        """The largest one-way latency measured on the own links (0 before any answer): traffic
        reports of the other swarms come through the same links."""
        measured = [lat for o in self._own if (lat := o.link.latency_s()) is not None]
        if not measured:
            return 0.0
        latency = max(measured)
        self.report.link_latency_s = max(self.report.link_latency_s or 0.0, latency)
        return latency

    def _speed_margin_m(self, swarm: str, now_s: float, speed_m_s: float) -> float:
        """The room a vehicle needs to change its velocity: speed x response time.

        The safety pass assumes each vehicle flies its commanded velocity from the next period on;
        a real autopilot's velocity loop follows a command with a lag (PX4 SIH: ~0.7 s time
        constant, ../shared/px4-sitl/README.md), so a vehicle told to stop still covers about
        ``speed x response time``. The response time is measured on the own vehicles
        (`_LagEstimate`, a least-squares fit of a first-order follower to telemetry), with the
        mission's `tracking_margin_time_s` as the prior until enough manoeuvres were seen. Each swarm's vehicles are grown by that, from the fastest of
        them as observed (own telemetry, or the traffic reports every planner receives alike, so
        independent planners compute the same margins). It vanishes as the swarms settle, so
        stand-offs at rest stay as tight as the fixed margins allow. The speed is the largest over
        the last SPEED_MARGIN_WINDOW_S (the margin grows at once and shrinks smoothly).
        """
        if self.mission.tracking_time_s <= 0.0:
            return 0.0
        t_s = self._lag.time_constant_s(prior_s=self.mission.tracking_time_s)
        self.report.response_time_s = t_s
        window = self._recent_speed.setdefault(swarm, _RecentMax(SPEED_MARGIN_WINDOW_S))
        margin = t_s * window.update(now_s, float(speed_m_s))
        self.report.tracking_margin_max_m = max(self.report.tracking_margin_max_m or 0.0, margin)
        return margin

    def _step_params(self) -> AvoidanceParams:
        """The planner's parameters for this step: the area edges' horizon grown to
        EDGE_HORIZON_PER_RESPONSE response times of the own vehicles (the fit `_margin_m` just
        used), so that a vehicle lagging its setpoint slows down to an edge instead of
        overshooting it (ArduCopter ran 0.25-0.9 m out of the area with the one-period horizon)."""
        t_s = self.report.response_time_s
        if self.mission.tracking_time_s <= 0.0 or not t_s:
            return self.params
        horizon_s = max(self.params.edge_horizon_s, EDGE_HORIZON_PER_RESPONSE * t_s)
        return replace(self.params, boundary_horizon_s=horizon_s)

    def _converged(self, now_s: float) -> bool:
        """Every own vehicle and every fresh foreign track has stayed put for `converge_hold_s`.

        "Put" is a position criterion: over the window, each vehicle's positions stay within
        `converge_radius_fraction` x the smallest radius of their mean. A hovering multirotor
        is never still (PX4's SIH vehicles wobble at ~0.2 m/s in their own position hold, and
        the planner's commands follow that wobble), so instantaneous speeds never fall below a
        fixed threshold; their window mean does, and that is what settling means.
        """
        window_s = self.settings.converge_hold_s
        # Hysteresis: calm is entered below the radius fraction and only left
        # above `converge_exit_fraction`, so one noisy sample does not restart the hold.
        fraction = (self.settings.converge_exit_fraction if self._calm_since_s is not None
                    else self.settings.converge_radius_fraction)
        radius_m = fraction * min(s.radius_m for s in self.mission.swarms)
        with self._tracks_lock:
            views = self.tracks.views(now_s)
        samples = {f"own:{o.target.name}": o.last_pos_enu_m for o in self._own
                   if o.state == VehicleState.ACTIVE and o.last_pos_enu_m is not None}
        samples.update({f"track:{v.key}": np.asarray(v.pos_enu_m, dtype=float) for v in views if not v.stale})
        calm = True
        for key, pos in samples.items():
            history = self._settle_history.setdefault(key, deque())
            history.append((now_s, np.array(pos, dtype=float)))
            while history and history[0][0] < now_s - window_s:
                history.popleft()
            points = np.array([p for _, p in history])
            spread = float(np.linalg.norm(points - points.mean(axis=0), axis=1).max())
            if spread > radius_m:
                calm = False
        for key in [k for k in self._settle_history if k not in samples]:
            del self._settle_history[key]  # stale or gone: holding, it does not delay convergence
        # Vehicles we no longer control (stale) are holding: they do not delay convergence; own
        # vehicles still climbing (an OFFBOARD takeoff) do.
        settling = any(o.state in (VehicleState.REJOINING, VehicleState.WARMING) for o in self._own)
        climbing = any(o.state == VehicleState.ACTIVE and not self._at_altitude(o) for o in self._own)
        if calm and not settling and not climbing:
            self._calm_since_s = self._calm_since_s or now_s
            if now_s - self._calm_since_s >= self.settings.converge_hold_s:
                if not self.report.converged:
                    self.report.converged = True
                    assert self._flight_start_s is not None
                    self.report.converged_after_s = self._calm_since_s - self._flight_start_s
                    self._event("info", f"converged after {self.report.converged_after_s:.1f} s")
                return True
        else:
            self._calm_since_s = None
        return False

    def _at_altitude(self, own: _Own) -> bool:
        alt_m = self._alt_amsl_m(own)
        return alt_m is not None and abs(alt_m - self.mission.target_alt_amsl_m) <= 2 * self.settings.altitude_tol_m

    def _obstacles(self, now_s: float, active: list[_Own]) -> list[tuple[SwarmParams, np.ndarray, np.ndarray]]:
        """Foreign swarms (grouped by mission swarm) and stand-alone obstacles for the planner."""
        with self._tracks_lock:
            views = self.tracks.views(now_s)
            swarm_of = dict(self._track_swarm)
        own_positions = np.array([o.last_pos_enu_m for o in active])
        match_m = self.settings.own_report_match_m or self.mission.own_params.radius_m
        by_swarm: dict[str, list[TrackView]] = {}
        loners: list[TrackView] = []
        for view in views:
            swarm = swarm_of.get(view.key)
            if swarm == self.mission.own:
                continue
            if swarm is None:
                # Unidentified: if it sits on one of our own vehicles it is that vehicle.
                d = np.linalg.norm(own_positions - np.array(view.pos_enu_m), axis=1)
                if d.size and float(d.min()) < match_m:
                    continue
                loners.append(view)
            elif view.stale or (view.alt_m is not None and view.alt_m < LANDED_TRACK_ALT_M):
                # Stale, or on the ground (landed, perhaps disarmed): it will not do its share of
                # the avoidance its swarm's planner would, so it is a static obstacle avoided in full.
                loners.append(view)
            else:
                by_swarm.setdefault(swarm, []).append(view)
        out: list[tuple[SwarmParams, np.ndarray, np.ndarray]] = []
        params_by_name = {s.name: s for s in self.mission.swarms}
        for name in [s.name for s in self.mission.swarms if s.name in by_swarm]:
            group = by_swarm[name]
            # Their margin from the oldest report of the group (positions are dead-reckoned).
            margin = self._margin_m(name, now_s, max(v.age_s for v in group),
                                    speed_m_s=max(math.hypot(*v.vel_enu_m_s) for v in group),
                                    sigma_m=max(v.pos_sigma_m for v in group))
            out.append((replace(params_by_name[name], safety_margin_m=margin), np.array([v.pos_enu_m for v in group]),
                        np.array([v.vel_enu_m_s for v in group])))
        foreign_radius = max((s.radius_m for s in self.mission.swarms if s.name != self.mission.own),
                             default=self.mission.own_params.radius_m)
        for view in loners:
            known = swarm_of.get(view.key)
            radius = params_by_name[known].radius_m if known else foreign_radius
            # Stale: the inflation (max speed x age) covers the age; noise and fixed margin on top.
            noise = self.mission.margin_model(known).noise_m(view.pos_sigma_m) if known else 0.0
            out.append((_obstacle_params(f"track-{view.key:06X}", radius, view.inflation_m + noise),
                        np.array([view.pos_enu_m]), np.zeros((1, 2))))
        with self._tracks_lock:
            own_views = {v.key: v for v in self._own_tracks.views(now_s)}
        for own in self._own:
            if own.state in (VehicleState.STALE, VehicleState.REJOINING, VehicleState.WARMING,
                             VehicleState.FAILED) and own.last_pos_enu_m is not None:
                # An own vehicle we no longer control: where its siblings' receivers last heard
                # it if that is fresher than its own telemetry, inflated by how far it could
                # have flown since (it should be holding, but nobody has confirmed that).
                age_s = now_s - (own.last_fresh_s or now_s)
                pos = own.last_pos_enu_m
                heard = own_views.get(own.target.icao_address) if own.target.icao_address is not None else None
                if heard is not None and heard.age_s < age_s:
                    age_s, pos = heard.age_s, np.array(heard.pos_enu_m)
                inflation = min(self.mission.own_params.max_speed_m_s * age_s, self.tracks.params.max_inflation_m)
                sigma = own.kf.position_sigma_m(own.kf.t_s) if own.kf.started else 0.0
                inflation += self.mission.margin_model(self.mission.own).noise_m(sigma)
                out.append((_obstacle_params(f"own-{own.target.name}", self.mission.own_params.radius_m, inflation),
                            np.array([pos]), np.zeros((1, 2))))
        return out

    # --- traffic -------------------------------------------------------------------------
    def _on_traffic(self, link: VehicleLink, stamped: Stamped[codecs.TrafficReport]) -> None:
        """Called on a reader thread for every ADSB_VEHICLE: update the track table."""
        report = stamped.value
        if not report.has_position:
            return
        # Identity by ICAO address only: callsigns are free text and may collide.
        target = self._names_by_icao.get(report.icao_address)
        swarm = target.swarm if target is not None else None
        own_vehicle = target is not None and target.name in self._own_names
        pos = self._traffic_enu_m(report.lat_deg, report.lon_deg, report.alt_m)
        vn, ve = report.vel_ne_m_s
        track = TrackReport(
            key=report.icao_address,
            pos_enu_m=(float(pos[0]), float(pos[1])),
            vel_enu_m_s=(ve, vn),
            alt_m=float(pos[2]),
            t_s=stamped.received_s - report.tslc_s,
            source=link.name,
        )
        with self._tracks_lock:
            self.report.traffic_reports[link.name] = self.report.traffic_reports.get(link.name, 0) + 1
            if own_vehicle:
                # Our own vehicle heard by a sibling's receiver: not planned from (its own
                # telemetry is fresher), but where it is if its link goes quiet.
                self._own_tracks.update(track)
                return
            if report.icao_address not in self._track_swarm:
                self.report.tracks_seen += 1
                who = f"{target.name} of swarm {swarm}" if target else "unidentified"
                self._log("new track %06X (%s) via %s", report.icao_address, who, link.name)
            self._track_swarm[report.icao_address] = swarm
            self.tracks.update(track)

    # --- finishing -----------------------------------------------------------------------
    def _finish(self, *, land: bool) -> None:
        self._phase = "holding"
        self._hold_all()
        if land:
            self._land_all()
        self._phase = "done"

    def _hold_all(self) -> None:
        """HOLD every own vehicle in the air; its setpoints stream until the HOLD is accepted."""
        def hold(own: _Own) -> None:
            if own.state in (VehicleState.LANDED, VehicleState.FAILED, VehicleState.CONNECTING, VehicleState.READY):
                return
            try:
                own.link.command_checked(own.autopilot.set_hold(), timeout_s=self.settings.command_timeout_s,
                                         retries=self.settings.command_retries, what="HOLD")
                own.state = VehicleState.HOLD
            except (CommandRejectedError, LinkTimeoutError) as exc:
                self._event("error", f"{own.target.name}: HOLD failed: {exc}")
            finally:
                own.link.set_stream_setpoint(None)

        self._for_each(hold, raise_errors=False)
        self._event("info", "swarm holding")

    def _land_all(self) -> None:
        self._phase = "landing"

        def land(own: _Own) -> None:
            if own.state != VehicleState.HOLD:
                return
            own.link.command_checked(own.autopilot.land(), timeout_s=self.settings.command_timeout_s,
                                     retries=self.settings.command_retries, what="LAND")
            own.state = VehicleState.LANDING

            def landed() -> bool:
                ext = own.link.latest("ext_state")
                return ext is not None and ext.value.landed_state == MavLandedState.ON_GROUND
            own.link.wait_until(landed, what="landing", timeout_s=self.settings.land_timeout_s)
            own.state = VehicleState.LANDED
            hb = own.link.latest("heartbeat")
            if hb is not None and hb.value.armed:
                try:
                    own.link.command_checked(own.autopilot.disarm(), timeout_s=self.settings.command_timeout_s,
                                             retries=self.settings.command_retries, what="disarm")
                except CommandRejectedError:
                    pass  # PX4 auto-disarms after landing; a refusal here is harmless

        self._for_each(land, raise_errors=False)
        self._event("info", "swarm landed")

    def _emergency_hold(self) -> None:
        """After an error: airborne vehicles HOLD, armed vehicles on the ground disarm."""
        def secure(own: _Own) -> None:
            try:
                if own.state in (VehicleState.ARMED, VehicleState.ARMING):
                    own.link.command(own.autopilot.disarm(), timeout_s=self.settings.command_timeout_s,
                                     retries=1, what="disarm")
                    if own.offboard_on_ground:
                        # Not left in OFFBOARD once its setpoints stop (disarmed on the ground).
                        own.link.command(own.autopilot.set_hold(), timeout_s=self.settings.command_timeout_s,
                                         retries=1, what="HOLD")
                elif own.state not in (VehicleState.CONNECTING, VehicleState.READY, VehicleState.LANDED,
                                       VehicleState.HOLD, VehicleState.FAILED):
                    own.link.command(own.autopilot.set_hold(), timeout_s=self.settings.command_timeout_s,
                                     retries=self.settings.command_retries, what="HOLD")
                    own.state = VehicleState.HOLD
            except LinkTimeoutError as exc:
                self._event("error", f"{own.target.name}: could not be secured: {exc}")
            finally:
                own.link.set_stream_setpoint(None)

        if self._own:
            self._for_each(secure, raise_errors=False)

    def _close(self) -> None:
        if self._streamer is not None:
            self._streamer.stop()
        for own in self._own:
            self._record_link(own)
            own.link.close()
        for observer in self._observers:
            observer.close()
            self.report.observers[observer.name] = {"received": observer.stats.received, "sent": observer.stats.sent}
        if self._tracking_samples:
            errs = np.array(self._tracking_samples)
            self.report.tracking_error_m_s = {"median": float(np.median(errs)), "p95": float(np.percentile(errs, 95)),
                                              "max": float(errs.max()), "samples": int(errs.size)}
        if self._plan_times_s:
            times = np.array(self._plan_times_s) * 1000.0
            self.report.plan_time_mean_ms = float(times.mean())
            self.report.plan_time_max_ms = float(times.max())
        for own in self._own:
            if own.last_pos_enu_m is not None:
                self.report.final_positions_enu_m[own.target.name] = [float(x) for x in own.last_pos_enu_m]
        with self._tracks_lock:
            self.report.traffic_gated = self.tracks.reports_gated + self._own_tracks.reports_gated
        self._status_stop.set()
        self._publish()

    def _record_link(self, own: _Own) -> None:
        s = own.link.stats
        self.report.setpoints_expired += s.setpoints_expired
        rate = None
        if s.first_setpoint_s is not None and s.last_setpoint_s is not None and s.setpoints_sent > 1:
            span = s.last_setpoint_s - s.first_setpoint_s
            rate = (s.setpoints_sent - 1) / span if span > 0 else None
        if rate is not None:
            self.report.setpoint_rate_hz[own.target.name] = rate
        self.report.links[own.target.name] = {
            "url": own.target.url,
            "system_id": own.target.system_id,
            "received": s.received,
            "received_by_type": dict(s.received_by_type or {}),
            "sent": s.sent,
            "setpoints_sent": s.setpoints_sent,
            "setpoints_expired": s.setpoints_expired,
            "setpoint_rate_hz": rate,
            "commands_sent": s.commands_sent,
            "command_retries": s.command_retries,
            "commands_rejected": s.commands_rejected,
            "foreign_system_ignored": s.foreign_system,
            "foreign_by_system": {str(k): v for k, v in (s.foreign_by_system or {}).items()},
            "signing_rejected": s.signing_rejected,
            "foreign_address_ignored": s.foreign_address,
            "bad_data": s.bad_data,
            "handler_errors": s.handler_errors,
            "sequence_lost": own.link.sequence_lost(),
            "final_state": own.state.value,
            "events": own.events,
        }

    # --- helpers -------------------------------------------------------------------------
    def _hover_setpoint(self, own: _Own) -> codecs.PositionTargetLocalNed:
        """Zero horizontal velocity, altitude held from the latest telemetry (also the streamer's
        hold past a setpoint's expiry: it runs on the streamer's thread then)."""
        return self._velocity_setpoint(own, np.zeros(2))

    def _stream_hover(self, own: _Own) -> None:
        """Stream a hover for `HOVER_SETPOINT_LIFE_S`, a fresh altitude hold after it."""
        own.link.set_stream_setpoint(self._hover_setpoint(own), expires_s=self.clock() + HOVER_SETPOINT_LIFE_S,
                                     hold=partial(self._hover_setpoint, own))

    def _ground_setpoint(self, own: _Own) -> codecs.PositionTargetLocalNed:
        """Zero velocity in every axis: an armed vehicle in OFFBOARD on the ground stays there."""
        return codecs.velocity_setpoint(np.zeros(3), target_system=own.target.system_id,
                                        target_component=own.link.component_id)

    def _velocity_setpoint(self, own: _Own, vel_enu_m_s: np.ndarray) -> codecs.PositionTargetLocalNed:
        alt_m = self._alt_amsl_m(own)
        if alt_m is None:  # no filtered altitude yet (the first setpoints of a warm-up)
            gp = own.link.latest("global")
            alt_m = gp.value.alt_amsl_m if gp is not None else None
        vz = 0.0
        if alt_m is not None:
            vz = codecs.altitude_hold_vz_ned_m_s(
                alt_m, self.mission.target_alt_amsl_m,
                gain_per_s=self.settings.alt_gain_per_s, max_speed_m_s=self.settings.max_climb_m_s,
            )
        assert own.frame is not None
        vel_enu = np.array([float(vel_enu_m_s[0]), float(vel_enu_m_s[1]), -vz])
        vel_ned = own.frame.mission_enu_vel_to_local_ned(vel_enu)
        return codecs.velocity_setpoint(vel_ned, target_system=own.target.system_id,
                                        target_component=own.link.component_id)

    def _checked(self, own: _Own, cmd: codecs.CommandLong, what: str, *, by_policy: bool = False) -> bool:
        """Send `cmd` and check its ACK; True when accepted.

        A refusal raises CommandRejectedError, unless `by_policy` and the mission's
        ``on_command_refused`` is "continue": then the vehicle is left out and False returned.
        """
        try:
            own.link.command_checked(cmd, timeout_s=self.settings.command_timeout_s,
                                     retries=self.settings.command_retries, what=what)
        except CommandRejectedError as exc:
            self._event("error", f"{own.target.name} refused {what}: {exc.result}")
            if not by_policy or self.mission.on_command_refused == "hold_all":
                own.state = VehicleState.FAILED if own.state in (VehicleState.READY,) else own.state
                raise
            self._leave_out(own, what)
            return False
        own.events.append(f"{what} accepted")
        return True

    def _leave_out(self, own: _Own, what: str) -> None:
        """``on_command_refused: continue``: stop commanding `own` (secured first); it stays an obstacle."""
        own.link.set_stream_setpoint(None)
        ext = own.link.latest("ext_state")
        in_air = ext is not None and ext.value.landed_state == MavLandedState.IN_AIR
        hb = own.link.latest("heartbeat")
        try:
            if in_air:
                own.link.command(own.autopilot.set_hold(), timeout_s=self.settings.command_timeout_s,
                                 retries=self.settings.command_retries, what="HOLD")
            elif hb is not None and hb.value.armed:
                own.link.command(own.autopilot.disarm(), timeout_s=self.settings.command_timeout_s,
                                 retries=self.settings.command_retries, what="disarm")
            if not in_air and own.offboard_on_ground:
                own.link.command(own.autopilot.set_hold(), timeout_s=self.settings.command_timeout_s,
                                 retries=self.settings.command_retries, what="HOLD")
        except LinkTimeoutError as exc:
            self._event("error", f"{own.target.name}: could not be secured: {exc}")
        own.state = VehicleState.FAILED
        self.report.refused.append(own.target.name)
        self._event("warning", f"{own.target.name} left out of the mission after refusing {what} "
                               f"(on_command_refused: continue); the others go on and avoid it")
        if all(o.state == VehicleState.FAILED for o in self._own):
            raise CommandRejectedError(own.target.name, what, "every vehicle of the swarm refused or was left out")

    def _send_hold_unchecked(self, own: _Own, now_s: float) -> None:
        own.link.send_command_long(own.autopilot.set_hold())
        own.hold_sent_s = now_s

    def _for_each(self, job: Callable[[_Own], None], *, raise_errors: bool = True) -> None:
        """Run `job` for every own vehicle in parallel (commands wait for acks)."""
        with ThreadPoolExecutor(max_workers=max(1, len(self._own)), thread_name_prefix="cmd") as pool:
            futures = [pool.submit(job, own) for own in self._own]
            errors = []
            for fut in futures:
                try:
                    fut.result()
                except SwarmcoverError as exc:
                    errors.append(exc)
        if errors and raise_errors:
            raise errors[0]

    def _submit(self, own: _Own, job: Callable[[_Own], None]) -> None:
        """Run `job` for `own` on a thread of its own, unless its previous job still runs."""
        if own.job is not None and not own.job.is_alive():
            own.job = None
        if own.job is None:
            own.job = threading.Thread(target=job, args=(own,), daemon=True, name=f"job-{own.target.name}")
            own.job.start()

    def _sleep(self, seconds: float) -> None:
        if self.stop_event.wait(seconds):
            return

    def _event(self, level: str, text: str) -> None:
        now_s = self.clock() - self._start_s
        self.report.events.append({"t_s": round(now_s, 3), "level": level, "text": text})
        getattr(LOG, "warning" if level == "warning" else "error" if level == "error" else "info")(
            "[%s] %s", self.mission.own, text, extra={"swarm": self.mission.own, "event": level}
        )

    def _log(self, fmt: str, *args: Any) -> None:
        LOG.info("[%s] " + fmt, self.mission.own, *args, extra={"swarm": self.mission.own})

    def _note_step(self, now_s: float, *, step: Any, positions: np.ndarray, clearance: float | None) -> None:
        """Keep the figures the status shows; the coverage cost only a few times a second."""
        self._last_clearance = clearance
        if now_s - self._last_cost_s >= 0.25:
            self._last_cost_s = now_s
            try:
                from planner.voronoi import coverage_cost

                self._last_cost = float(coverage_cost(positions, step.tessellations[0], self.mission.density))
            except Exception:  # noqa: BLE001 - the live view must never stop a flight
                self._last_cost = None

    def _status_loop(self) -> None:
        last_log_s = -math.inf
        while not self._status_stop.wait(0.25):
            self._publish()
            now_s = self.clock()
            if now_s - last_log_s >= STATUS_LOG_PERIOD_S:
                last_log_s = now_s
                try:
                    status = self.status()
                except Exception:  # noqa: BLE001
                    continue
                LOG.info("[%s] %s: %d steps, clearance %s m, cost %s", self.mission.own, status.phase,
                         status.steps, _fmt_opt(status.min_clearance_m), _fmt_opt(status.coverage_cost),
                         extra={"swarm": self.mission.own, "status": dataclasses.asdict(status)})

    def status(self) -> FlightStatus:
        """The swarm now (any thread)."""
        now_s = self.clock()
        vehicles = []
        for own in list(self._own):
            hb = own.link.latest("heartbeat")
            gp = own.link.latest("global")
            vel = own.last_vel_enu_m_s
            pos = own.last_pos_enu_m
            vehicles.append(VehicleStatus(
                name=own.target.name,
                state=own.state.value,
                mode=own.autopilot.mode_name(hb.value) if hb and own.autopilot else "-",
                armed=bool(hb.value.armed) if hb else False,
                link_age_s=own.link.link_age_s(),
                pos_enu_m=None if pos is None else (float(pos[0]), float(pos[1])),
                alt_m=None if gp is None else gp.value.alt_amsl_m - self.mission.frame.origin.alt_amsl_m,
                speed_m_s=None if vel is None else float(np.linalg.norm(vel)),
            ))
        with self._tracks_lock:
            views = self.tracks.views(now_s)
        return FlightStatus(
            swarm=self.mission.own,
            phase=self._phase,
            elapsed_s=now_s - self._start_s,
            steps=self.report.steps,
            vehicles=tuple(vehicles),
            tracks=len(views),
            stale_tracks=sum(1 for v in views if v.stale),
            min_clearance_m=self._last_clearance,
            coverage_cost=self._last_cost,
        )

    def _publish(self) -> None:
        if self.on_status is None:
            return
        try:
            self.on_status(self.status())
        except Exception:  # noqa: BLE001 - the live view must never stop a flight
            LOG.exception("status callback failed")


class _LagEstimate:
    """The own vehicles' velocity response time, fitted to telemetry (mutable; control thread).

    A first-order velocity loop follows ``dv/dt = (v_cmd - v) / T``, so T is the least-squares
    ratio of ``(v_cmd - v) . dv/dt`` to ``|dv/dt|^2`` over the recent samples (every own
    vehicle, the last LAG_WINDOW_S). dv/dt is a central difference over LAG_SPAN_S, not one
    telemetry period: the estimate's velocity noise, differenced over 0.1 s, would dominate
    |dv/dt|^2 and bias T low. Until the accelerations seen carry LAG_MIN_EVIDENCE, the caller's
    prior stands. Clamped to [0, LAG_MAX_S].
    """

    def __init__(self) -> None:
        self._history: dict[str, deque[tuple[float, np.ndarray, np.ndarray]]] = {}
        self._terms: deque[tuple[float, float, float]] = deque()
        self._num = 0.0
        self._den = 0.0

    def update(self, key: str, t_s: float, vel_m_s: np.ndarray, cmd_m_s: np.ndarray) -> None:
        """One telemetry sample of vehicle `key`: its velocity at `t_s` and the command it follows."""
        history = self._history.setdefault(key, deque())
        if history and not (0.0 < t_s - history[-1][0] <= 0.5):
            history.clear()  # a gap or a repeat: start the difference again
        history.append((t_s, np.array(vel_m_s, dtype=float), np.array(cmd_m_s, dtype=float)))
        if t_s - history[0][0] < LAG_SPAN_S:
            return
        t0, v0, _ = history.popleft()
        _, v_mid, cmd_mid = history[len(history) // 2]
        accel = (history[-1][1] - v0) / (t_s - t0)
        num = float(np.dot(cmd_mid - v_mid, accel))
        den = float(np.dot(accel, accel))
        self._terms.append((t_s, num, den))
        self._num += num
        self._den += den
        while self._terms and self._terms[0][0] < t_s - LAG_WINDOW_S:
            _, n, d = self._terms.popleft()
            self._num -= n
            self._den -= d

    def time_constant_s(self, *, prior_s: float) -> float:
        """The fitted response time, or `prior_s` while the evidence is thin."""
        if self._den < LAG_MIN_EVIDENCE:
            return prior_s
        return float(min(LAG_MAX_S, max(0.0, self._num / self._den)))


class _RecentMax:
    """Largest value seen over the last `window_s` seconds (a monotone deque; mutable)."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._items: deque[tuple[float, float]] = deque()

    def update(self, now_s: float, value: float) -> float:
        """Add `value` at `now_s`; returns the largest value within the window."""
        while self._items and self._items[-1][1] <= value:
            self._items.pop()
        self._items.append((now_s, value))
        while self._items[0][0] < now_s - self.window_s:
            self._items.popleft()
        return self._items[0][1]


#: The area edges' horizon in response times of the own vehicles' velocity loop (fitted): a
#: first-order follower told `n . v <= d / h` approaches an edge as `T d'' + d' + d / h = 0`,
#: which does not overshoot for h >= 4 T (`planner.algorithm.AvoidanceParams.boundary_horizon_s`).
EDGE_HORIZON_PER_RESPONSE = 4.0
#: How long the preflight waits for a vehicle's STATUSTEXT after asking why its pre-arm fails, s.
PREARM_REASON_WAIT_S = 1.5


def _arming_reasons(texts: list[str]) -> list[str]:
    """The vehicle's own words for a failing pre-arm check (PX4: "Preflight Fail: ...")."""
    keys = ("preflight fail", "arming denied", "prearm", "pre-arm")
    out: list[str] = []
    for text in texts:
        if any(k in text.lower() for k in keys) and text not in out:
            out.append(text)
    return out[-3:]


def _fmt_opt(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


def _obstacle_params(name: str, radius_m: float, inflation_m: float) -> SwarmParams:
    """A one-vehicle stand-in swarm that the planner assumes stays put, its radius inflated."""
    return SwarmParams(name=name, radius_m=radius_m, max_speed_m_s=OBSTACLE_SPEED_M_S, gain=1.0,
                       safety_margin_m=float(max(0.0, inflation_m)))


def _min_clearance(positions_enu_m: np.ndarray, radii_m: np.ndarray) -> float | None:
    """Smallest `distance - r_i - r_j` over pairs, `(n, 2)` and `(n,)`; None for fewer than 2."""
    n = positions_enu_m.shape[0]
    if n < 2:
        return None
    i, j = np.triu_indices(n, k=1)
    d = np.linalg.norm(positions_enu_m[i] - positions_enu_m[j], axis=1)
    return float((d - radii_m[i] - radii_m[j]).min())


def _msg_name(msg_id: int) -> str:
    try:
        return MessageId(int(msg_id)).name
    except ValueError:
        return str(msg_id)


def _choose_autopilot(forced: Any, heartbeat: codecs.Heartbeat) -> Any:
    """The strategy of a vehicle: `forced` if given and it fits the heartbeat, else the registry's."""
    if forced is not None:
        return forced if forced.detects(heartbeat) else None
    return autopilot_for(heartbeat)


def _autopilot_name(autopilot: int) -> str:
    try:
        return f"MAV_AUTOPILOT_{codecs.MavAutopilot(autopilot).name}"
    except ValueError:
        return f"MAV_AUTOPILOT {autopilot}"


#: The built-in simulator's ICAO addresses (`sitl/adsb.py`): 0xC0FFEE00 + system id. Real
#: ICAO addresses have 24 bits, so these 32-bit values can never name a real aircraft.
SITL_ICAO_BASE = 0xC0FFEE00


def vehicle_name(swarm: str, index: int) -> str:
    """How logs, tlogs and reports name a vehicle: ``S1-0`` (file-name safe)."""
    return f"{swarm}-{index}"


def swarm_mission_from_plan(plan: Any, swarm: str) -> SwarmMission:
    """Build the `SwarmMission` of swarm `swarm` from a resolved `bridge.mission` MissionPlan."""
    from bridge.errors import ConfigError
    from bridge.mavlink.signing import link_signing_from_plan

    own = plan.swarm(swarm)  # ConfigError naming --swarm when there is none
    if plan.frame is None:
        raise ConfigError("origin", "flying needs a geographic mission: give origin, or the area in "
                                    "latlon_deg or a file")
    failsafe = plan.mission.failsafe
    vehicles = tuple(
        VehicleTarget(name=vehicle_name(v.swarm, v.index), swarm=v.swarm, url=v.url, system_id=v.system_id,
                      icao_address=v.icao_address)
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
        margins=tuple(margin_model_from_spec(spec, params, measured=plan.mission.control.measured_margin)
                      for spec, params in zip(plan.mission.swarms, plan.swarm_params)),
        signing=link_signing_from_plan(plan),
        free_space=plan.free_space,
    )


def margin_model_from_spec(spec: Any, params: SwarmParams, *, measured: bool = True) -> MarginModel:
    """A swarm's `MarginModel` from its mission entry (`SwarmSpec`) and planner parameters:
    pinned by its `auto_margin`, else measured in flight (`control.measured_margin`), else its
    fixed `safety_margin_m` only."""
    auto = getattr(spec, "auto_margin", None)
    if auto is None:
        if measured:
            return MarginModel(base_m=params.safety_margin_m, k_sigma=MEASURED_MARGIN_K_SIGMA,
                               speed_m_s=params.max_speed_m_s, measured=True)
        return MarginModel(base_m=params.safety_margin_m)
    return MarginModel(base_m=params.safety_margin_m, k_sigma=auto.k_sigma, pos_noise_m=auto.pos_noise_m,
                       latency_s=auto.latency_s, speed_m_s=params.max_speed_m_s,
                       max_auto_m=auto.max_m if auto.max_m is not None else float("inf"))
