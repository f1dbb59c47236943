"""The state of a flight: each own vehicle's (`VehicleState`, `OwnVehicle` with its link, filters
and frame), what the live view shows (`VehicleStatus`, `FlightStatus`) and the report
(`FlightReport`)."""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, NamedTuple

import numpy as np

from planner.errors import SwarmcoverError
from bridge.autopilots import Autopilot
from bridge.flight.constants import VEL_BIAS_SIGMA_M_S, VEL_BIAS_TAU_S
from bridge.flight.estimation import CvFilter, FilterParams
from bridge.flight.mission import VehicleTarget
from bridge.mavlink.link import VehicleLink
from bridge.mission.geo import VehicleFrame

#: The own vehicles' telemetry filter: the prior noise is a GNSS/EKF estimate's, measured within
#: a second or two of 10 Hz telemetry (the window), so the margin at takeoff is not the prior's.
#: The reported velocity is the autopilot's estimate and may be biased (`VEL_BIAS_SIGMA_M_S`).
OWN_FILTER = FilterParams(
    prior_pos_sigma_m=0.5,
    prior_vel_sigma_m_s=0.3,
    noise_window=20,
    vel_bias_sigma_m_s=VEL_BIAS_SIGMA_M_S,
    vel_bias_tau_s=VEL_BIAS_TAU_S,
)
#: Telemetry samples each own vehicle keeps for its estimator's consistency (3 s at 10 Hz), and
#: the window the consistency is judged over, s.
INCONSISTENCY_SAMPLES = 40
INCONSISTENCY_WINDOW_S = 1.0
#: How many sigmas of what the positions' own noise makes of a window's difference an
#: inconsistency must exceed to count (`OwnVehicle.estimator_error_m_s`). The difference is a
#: 2-D magnitude, checked every control step on every vehicle: 4.3 sigma leaves a 1e-4 chance per
#: check (exp(-4.3^2 / 2)) for noise alone; at 3 sigma (1.1 %), a swarm of eight with 1 m of GNSS
#: noise always had one vehicle over it, and its margins took 233 s instead of ~100 s to converge.
INCONSISTENCY_NOISE_SIGMAS = 4.3
#: The own vehicles' altitude filter (the altitude hold and the convergence check fly on it, not
#: on the raw reports, so GNSS noise is not turned into vertical velocity commands).
ALT_FILTER = FilterParams(prior_pos_sigma_m=0.5, prior_vel_sigma_m_s=0.3, noise_window=20, axes=1)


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
    pos_time_s: float | None = None
    """When `pos_enu_m` held: the receive time (this host's monotonic clock, system-wide) of the
    telemetry sample the filter estimate is for, s."""
    pos_time_boot_s: float | None = None
    """The same sample's own timestamp (the autopilot's time since boot), s: ground truth is
    compared at this instant."""


@dataclass(frozen=True)
class StatusEvent:
    """One entry of the flight's event log (`FlightReport.events`), for the live views."""

    t_s: float
    """Since the swarm process started, s."""
    level: str
    text: str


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
    monotonic_s: float | None = None
    """When this status was built (this host's monotonic clock, system-wide), s: a reader in
    another process ages `link_age_s` by the time since."""
    converged: bool = False
    calm_s: float | None = None
    """How long every vehicle has stayed put (None: not calm now), s; converged after `converge_hold_s`."""
    converge_hold_s: float | None = None
    cell_vehicles: tuple[str, ...] = ()
    """The own vehicles the cells and targets below belong to, in their order (the last planned step's)."""
    cells_enu_m: tuple[tuple[tuple[float, float], ...], ...] = ()
    """Each of those vehicles' Voronoi cell, its vertices (mission ENU, m) counter-clockwise;
    refreshed a few times a second, not every step."""
    targets_enu_m: tuple[tuple[float, float], ...] = ()
    """Each of those vehicles' target: its cell's centroid (mission ENU, m)."""
    events: tuple[StatusEvent, ...] = ()
    """The flight's latest events (the last `STATUS_EVENTS`)."""


class PositionSample(NamedTuple):
    """A position estimate and the telemetry sample it is for."""

    pos_enu_m: np.ndarray
    time_s: float
    """Receive time of the sample (monotonic), s."""
    time_boot_s: float
    """The sample's own timestamp (the autopilot's time since boot), s."""


@dataclass
class OwnVehicle:
    """Per-vehicle bookkeeping of the controller (mutable, owned by the control thread)."""

    target: VehicleTarget
    link: VehicleLink
    state: VehicleState = VehicleState.CONNECTING
    frame: VehicleFrame | None = None
    last_pos_enu_m: np.ndarray | None = None
    last_pos_sample: PositionSample | None = None
    """`last_pos_enu_m` with its sample's times, assigned as one tuple: the status thread reads
    it while telemetry updates it, and separate fields let a position be paired with the next
    sample's time (one sample's motion off, 0.26 m at 2.6 m/s, seen by the web view's test)."""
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
    firmware: Autopilot | None = None
    """Its firmware's strategy (`bridge.autopilots`), chosen from its first heartbeat; None before."""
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
    samples: deque[tuple[float, np.ndarray, np.ndarray]] = field(
        default_factory=lambda: deque(maxlen=INCONSISTENCY_SAMPLES)
    )
    """Its last telemetry samples as reported (time, position, velocity; mission ENU): their
    positions' own motion against their velocities is the estimator's consistency."""
    _estimator_error: tuple[tuple[int, float], float] | None = field(default=None, repr=False)
    """`estimator_error_m_s` of the samples it was computed from (their count and last time)."""

    def velocity_inconsistency_m_s(self, *, window_s: float = INCONSISTENCY_WINDOW_S) -> float:
        """How far the velocity its autopilot reports is from the motion of the positions it
        reports, over the last `window_s` (m/s; 0 with too few samples). A GNSS-corrected
        position that moves faster than the estimator's velocity says is a velocity estimate in
        error, which the autopilot's velocity loop follows: the vehicle then flies that far off
        its setpoint (PX4 SIH's EKF2 was seen 0.85 m/s off for seconds, and a contact followed)."""
        return float(np.hypot(*self.velocity_error_enu_m_s(window_s=window_s)))

    def velocity_error_enu_m_s(self, *, window_s: float = INCONSISTENCY_WINDOW_S) -> np.ndarray:
        """The reported velocity minus its positions' motion over the last `window_s` (mission
        ENU, m/s; zero with too few samples): the velocity estimate's error, if the positions
        are right."""
        if len(self.samples) < 2:
            return np.zeros(2)
        t_end, p_end, _ = self.samples[-1]
        first = next((k for k, (t, _, _) in enumerate(self.samples) if t >= t_end - window_s), None)
        if first is None or t_end - self.samples[first][0] < 0.5 * window_s:
            return np.zeros(2)
        t0, p0, _ = self.samples[first]
        moved = (p_end - p0) / (t_end - t0)
        reported = np.mean([v for t, _, v in list(self.samples)[first:]], axis=0)
        return np.asarray(reported - moved, dtype=float)[:2]

    @property
    def autopilot(self) -> Autopilot:
        """`firmware`, once its heartbeat chose it: nothing is commanded before (SwarmcoverError)."""
        if self.firmware is None:
            raise SwarmcoverError(f"{self.target.name}: its firmware is not known yet (no heartbeat chose it)")
        return self.firmware

    def estimator_error_m_s(self) -> float:
        """The velocity inconsistency beyond what its positions' noise explains
        (`INCONSISTENCY_NOISE_SIGMAS` of a window's difference): an estimator in error, not GNSS
        noise (m/s; 0 when the noise explains it)."""
        # Every control step asks, for every own vehicle: computed again only after a new sample.
        key = (len(self.samples), self.samples[-1][0] if self.samples else -math.inf)
        if self._estimator_error is not None and self._estimator_error[0] == key:
            return self._estimator_error[1]
        noise_m_s = INCONSISTENCY_NOISE_SIGMAS * math.sqrt(2.0) * self.position_noise_m() / INCONSISTENCY_WINDOW_S
        error = max(0.0, self.velocity_inconsistency_m_s() - noise_m_s)
        self._estimator_error = (key, error)
        return error

    def position_noise_m(self) -> float:
        """The reported positions' own noise (1 sigma per axis, m; 0 with too few samples), from
        how far each is off the straight line through its neighbours. The positions alone: the
        Kalman filter's measured noise (`kf.pos_noise_m`) also grows when the reported velocity
        is the one in error (its predictions then miss the positions), and subtracting that from
        the inconsistency would cancel the very margin the inconsistency calls for (sitl/ with a
        PX4-like velocity-estimate error: 5.9 m "noise" from 0.05 m positions, and a contact)."""
        if len(self.samples) < 3:
            return 0.0
        t = np.array([s[0] for s in self.samples])
        p = np.array([s[1] for s in self.samples])
        span = t[2:] - t[:-2]
        ok = span > 0.0
        if not ok.any():
            return 0.0
        w_before = (t[2:] - t[1:-1])[ok] / span[ok]
        w_after = 1.0 - w_before
        residual = p[1:-1][ok] - (w_before[:, None] * p[:-2][ok] + w_after[:, None] * p[2:][ok])
        # var(residual) = sigma^2 (1 + w_before^2 + w_after^2) per axis for white position noise.
        scaled = residual**2 / (1.0 + w_before**2 + w_after**2)[:, None]
        return float(math.sqrt(float(np.mean(scaled))))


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
    plan_time_p99_ms: float | None = None
    """99th percentile of the planner steps' times, ms."""
    step_time_mean_ms: float | None = None
    """Mean of the whole control steps' times (telemetry read to setpoints set and sent), ms."""
    step_time_p99_ms: float | None = None
    """99th percentile of the whole control steps' times, ms."""
    setpoint_latency_ms: dict[str, dict[str, float]] = field(default_factory=dict)
    """The flight loop end to end, over every own vehicle's new setpoints: ``from_telemetry``, from
    the receive time of the telemetry sample it was planned from to its first send, and
    ``from_step``, from the start of its control step (when that telemetry was read); each
    ``{"p50", "p99", "max", "n"}``, ms. Empty before the first planned setpoint."""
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
    traffic_duplicates: int = 0
    """Of those, copies of a report another link had already relayed (same address and fields,
    within `trust.RELAY_DUPLICATE_WINDOW_S`): dropped before the gate, the transform and the
    filter (`trust.RelayDedup`)."""
    start_monotonic_s: float | None = None
    """The process's monotonic clock when events' ``t_s`` was 0 (CLOCK_MONOTONIC is system-wide)."""
    margin_max_m: float | None = None
    """Largest avoidance margin the own swarm was planned with (fixed plus automatic), metres."""
    tracking_margin_max_m: float | None = None
    velocity_inconsistency_max_m_s: float | None = None
    """Largest gap between an own vehicle's reported velocity and its positions' motion."""
    """Largest speed margin (speed x response time) added to a swarm's radius, metres."""
    response_time_s: float | None = None
    """The own vehicles' velocity response time the speed margin last used (fitted, or the prior), s."""
    tracking_error_m_s: dict[str, float] = field(default_factory=dict)
    """|achieved - commanded| horizontal velocity of the own vehicles in OFFBOARD: median, p95, max."""
    fence: dict[str, Any] = field(default_factory=dict)
    """The autopilot fence as uploaded and read back before arming: ``{"enabled", "action",
    "ceiling_m", "vehicles": {name: {"items", "rally", "params"}}}``, or ``{"enabled": False,
    "warning": ...}`` when none protects the flight."""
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
    traffic_rejected: dict[str, int] = field(default_factory=dict)
    """Traffic reports refused before any track saw them, by reason (`bridge.flight.trust`):
    malformed, speed, range, altitude, no_position, own_address_spoofed (a claim to be an own vehicle where its telemetry says it is not),
    table_full, evicted."""
    traffic_not_planned: int = 0
    """Step-tracks left out of a step beyond the most urgent `trust.MAX_TRACKS_PLANNED`."""
    noncooperative_tracks: dict[str, int] = field(default_factory=dict)
    """Foreign vehicles classified non-cooperative (by name, or address when unidentified), and
    how often; unidentified addresses are non-cooperative from the start and not listed."""
    observers: dict[str, dict[str, int]] = field(default_factory=dict)
    """Per read-only `observe:` feed: messages received and sent (always 0: it never sends)."""

    def as_dict(self) -> dict[str, Any]:
        """Plain types for JSON."""
        return dict(self.__dict__)
