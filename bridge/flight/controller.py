"""The per-swarm flight controller: one planner process flying one swarm's PX4 or ArduPilot vehicles.

`SwarmFlight` is made of parts, one job each: `startup` (steps 1-5 below), the control loop here
(step 6), `traffic` (foreign tracks -> the planner's other swarms and obstacles), `margins`,
`commanding` (setpoints, checked commands, failsafe policies), `finishing` and `reporting`; its
types are in `mission` (what it is told), `state` (what it keeps) and `constants`.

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
sent HOLD and no more setpoints, and becomes an obstacle inflated by what it may fly before its
setpoint-loss failsafe stops it (`TrafficIntake._lost_flight_bound_s`) for the
others; an own vehicle outside the area is flown back by the step (its LP's area edges); when the
own swarm and every fresh foreign track are calm for `converge_hold_s`, the swarm holds.
On the duration, Ctrl-C or SIGTERM (through `stop_event`) every own vehicle goes to HOLD
while its setpoints still stream, and with `land_at_end` lands. A refused command stops the
mission: the other vehicles go to HOLD (or disarm on the ground), then the error is raised.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from bridge.autopilots import Autopilot
from bridge.errors import CommandRejectedError, LandingError, LinkTimeoutError, PreflightError, SwarmcoverError
from bridge.flight.commanding import Commanding
from bridge.flight.constants import (
    AUTOPILOT_MODE_GRACE_S,
    INCONSISTENCY_MARGIN_WINDOW_S,
    MIN_SETPOINT_LIFE_PERIODS,
    NONCOOPERATIVE_HORIZON_RESPONSES,
    TIMESYNC_PERIOD_S,
    TRACK_FILTER,
)
from bridge.flight.finishing import Finishing
from bridge.flight.margins import Margins
from bridge.flight.mission import (  # noqa: F401 - the flight's types stay importable from here
    PLANNER_CHECK_ROUNDS,
    UNUSED_STREAMS,
    FlightSettings,
    SwarmMission,
    VehicleTarget,
    margin_model_from_spec,
    swarm_mission_from_plan,
    vehicle_name,
)
from bridge.flight.reporting import StatusReporting
from bridge.flight.response import LagEstimate, RecentMax
from bridge.flight.startup import StartupSequence
from bridge.flight.state import (  # noqa: F401 - the flight's types stay importable from here
    ALT_FILTER,
    INCONSISTENCY_WINDOW_S,
    OWN_FILTER,
    FlightReport,
    FlightStatus,
    OwnVehicle,
    PositionSample,
    VehicleState,
    VehicleStatus,
)
from bridge.flight.tracking import TrackingParams, TrackTable
from bridge.flight.traffic import TrafficIntake
from bridge.flight.trust import ReciprocityTest, TrafficGate
from bridge.mavlink.link import Stamped, VehicleLink
from planner.algorithm import NonCooperative, SwarmParams, plan_step
from planner.params import DEFAULT_NONCOOPERATIVE_HORIZON_S

LOG = logging.getLogger(__name__)

Clock = Callable[[], float]


# --- the controller ------------------------------------------------------------------------
class SwarmFlight(StartupSequence, TrafficIntake, Margins, Commanding, Finishing, StatusReporting):
    """Fly one swarm (see the module docstring)."""

    def __init__(
        self,
        mission: SwarmMission,
        *,
        settings: FlightSettings | None = None,
        duration_s: float | None = None,
        land_at_end: bool = False,
        stop_event: threading.Event | None = None,
        stop_now_event: threading.Event | None = None,
        clock: Clock = time.monotonic,
        tlog_dir: Path | None = None,
        on_status: Callable[[FlightStatus], None] | None = None,
        autopilot: Autopilot | None = None,
        link_factory: Callable[..., VehicleLink] = VehicleLink,
    ) -> None:
        self.mission = mission
        self.settings = settings or FlightSettings()
        self.duration_s = duration_s
        self.land_at_end = land_at_end
        self.stop_event = stop_event or threading.Event()
        self.stop_now_event = stop_now_event or threading.Event()
        """Set on a second stop request: the landing is not waited for (each vehicle stays in its
        autopilot's HOLD or LAND) and a stop's HOLD is not retried beyond `STOP_HOLD_RETRIES`."""
        self.clock = clock
        self.tlog_dir = tlog_dir
        self.on_status = on_status
        self.autopilot = autopilot
        """A strategy forced on every vehicle, or None: each vehicle's from its heartbeat."""
        self._link_factory = link_factory
        """Builds every link (own and observe), called as `VehicleLink(name, url, system_id=...,
        clock=..., signing=...)` is; tests give one that returns fake links (no sockets)."""
        self.report = FlightReport(swarm=mission.own)
        self.period_s = 1.0 / mission.rate_hz
        # The safety pass checks one control period ahead: in flight that is 1 / rate_hz (the
        # mission's dt_s is the offline simulator's step; they agree at the default 10 Hz).
        self.params = replace(mission.avoidance, dt_s=self.period_s)
        # A velocity setpoint is good for about one ORCA horizon or two control periods, whichever
        # is shorter, and at least until the next step's setpoint can arrive.
        self.setpoint_life_s = max(
            min(self.params.tau_s, 2.0 * self.period_s), MIN_SETPOINT_LIFE_PERIODS * self.period_s
        )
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
        self._track_swarm = {}
        vertices = np.asarray(mission.area.vertices_enu_m, dtype=float)
        centre = vertices.mean(axis=0)
        self._traffic_gate = TrafficGate(
            centre_enu_m=(float(centre[0]), float(centre[1])),
            radius_m=float(np.max(np.hypot(*(vertices - centre).T))),
            flight_alt_m=float(mission.target_alt_amsl_m - mission.frame.origin.alt_amsl_m),
            origin_lat_lon_deg=(mission.frame.origin.lat_deg, mission.frame.origin.lon_deg),
        )
        self._reciprocity = ReciprocityTest()
        self._spoof_warned = set()
        self._own = []
        self._observers = []
        self._streamer = None
        self._phase = "connecting"
        self._start_s = clock()
        self.report.start_monotonic_s = self._start_s
        self._flight_start_s = None
        self._plan_times_s = []
        self._step_times_s = []
        self._calm_since_s = None
        self._last_clearance = None
        self._last_cost = None
        self._last_cost_s = -math.inf
        self._last_cells = ((), (), ())
        """The vehicles, cells and targets of the status (`StatusReporting._note_step`)."""
        self._status_stop = threading.Event()
        self._planner_failures = 0
        self._rejoin_refusal = None
        """A rejoin's refused OFFBOARD under ``on_command_refused: hold_all`` (set by the job thread)."""
        self._recent_age = {}
        self._settle_history = {}
        self._recent_speed = {}
        self._recent_inconsistency = RecentMax(INCONSISTENCY_MARGIN_WINDOW_S)
        """The own vehicles' largest estimator inconsistency over its window (`_inconsistency_margin_m`)."""
        self._lag = LagEstimate()
        self._last_timesync_s = -math.inf
        self._outside_warned = set()
        """Own vehicles already reported outside the area (said once each)."""
        self._tracking_samples = []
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
            for phase in (self._connect, self._configure_telemetry, self._preflight, self._warm_up_planner):
                phase()
                if self.stop_event.is_set():  # nothing armed yet: nothing to hold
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
        except LandingError as exc:
            # Not an emergency hold: each of them is in its autopilot's HOLD or LAND already.
            self.report.outcome = f"landing failed: {exc}"
            raise
        except BaseException:
            self._emergency_hold()
            raise
        finally:
            self._close()
        return self.report

    # --- 6. control loop -----------------------------------------------------------------
    def _control_loop(self) -> None:
        self._phase = "flying"
        next_tick_s = self.clock()
        assert self._flight_start_s is not None
        try:
            while not self.stop_event.is_set():
                now_s = self.clock()
                step_t0 = time.perf_counter()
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
                    raise LinkTimeoutError(
                        f"telemetry of every vehicle of swarm {self.mission.own}", self.settings.stale_after_s
                    )
                if active:
                    try:
                        converged = self._plan_and_command(active, now_s)
                        # The whole step, telemetry read to setpoints on the wire (reported).
                        self._step_times_s.append(time.perf_counter() - step_t0)
                        self._planner_failures = 0
                    except Exception as exc:  # one bad step must not drop the swarm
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

    def _check_overrun(self) -> None:
        """A planner whose recent steps take longer than a setpoint lives (a machine loaded
        after takeoff) leaves its setpoints to expire between steps, the vehicles lurching from
        hover to motion on stale plans; a real PX4 flight of 8 vehicles on 2 loaded cores did so
        (steps of 130-460 ms for a 100 ms period, setpoints living 200 ms) and touched. When the
        median of the last `overrun_window_steps` steps is over the setpoint life, the swarm is
        held and the flight ends, saying so (SwarmcoverError). Slower than the period but within
        the life, the loop runs late yet every vehicle stays commanded: that is reported, not
        stopped (the preflight check already refused a planner slower than the period). The
        planner call is judged, as before; the whole step (`_step_times_s`: telemetry read to
        setpoints on the wire) is reported beside it (`FlightReport.step_time_*_ms`): on 2 cores
        shared with 8 PX4 instances its median reaches the setpoint life while the flight still
        converges without contact, so judging it would stop the reference PX4 flight."""
        window = self.settings.overrun_window_steps
        if window <= 0 or len(self._plan_times_s) < window:
            return
        typical_s = float(np.median(self._plan_times_s[-window:]))
        if typical_s > self.setpoint_life_s:
            text = (
                f"swarm {self.mission.own}: the planner fell behind in flight: its last {window} steps took "
                f"{typical_s * 1e3:.0f} ms (median), longer than a setpoint lives "
                f"({self.setpoint_life_s * 1e3:.0f} ms; control period {self.period_s * 1e3:.0f} ms): "
                "the machine is overloaded; vehicles held"
            )
            self._event("error", text)
            self.report.outcome = f"stopped: {text}"
            raise SwarmcoverError(text)

    def _planner_failed(self, active: list[OwnVehicle], exc: Exception) -> None:
        """A planner step raised: hover this period; give up (holding) after a few in a row."""
        self._planner_failures += 1
        self.report.planner_errors += 1
        LOG.exception("[%s] planner step failed (%d in a row)", self.mission.own, self._planner_failures)
        for own in active:
            self._stream_hover(own)
        if self._planner_failures >= self.settings.max_planner_failures:
            raise SwarmcoverError(
                f"swarm {self.mission.own}: the planner failed {self._planner_failures} "
                f"steps in a row ({type(exc).__name__}: {exc}); vehicles held"
            ) from exc

    def _update_own(self, now_s: float) -> None:
        """Freshness of every own vehicle: stale ones are held, recovered ones rejoin."""
        for own in self._own:
            if own.state == VehicleState.ACTIVE and self._autopilot_took_over(own, now_s):
                continue
            local = own.link.latest("local")
            fresh = local is not None and now_s - local.received_s <= self.settings.stale_after_s
            self._filter_alt(own)
            # (`fresh` implies `local is not None`: said again for the type checker)
            if fresh and local is not None and local.received_s != own.last_sample_s:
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
                    self._event(
                        "warning",
                        f"{own.target.name} stale (no telemetry for "
                        f"{self.settings.stale_after_s:.1f} s): HOLD sent, avoided",
                    )
                else:
                    self._event(
                        "warning",
                        f"{own.target.name} stale (no telemetry for "
                        f"{self.settings.stale_after_s:.1f} s): setpoints stopped, left to "
                        f"its offboard-loss action, avoided",
                    )
            elif own.state == VehicleState.STALE:
                if fresh:
                    own.fresh_since_s = own.fresh_since_s or now_s
                    if now_s - own.fresh_since_s >= self.settings.rejoin_after_s:
                        self._rejoin(own, now_s)
                else:
                    own.fresh_since_s = None
                    if self.mission.on_vehicle_lost == "hold" and (
                        own.hold_sent_s is None or now_s - own.hold_sent_s >= 1.0
                    ):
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

    def _filter_alt(self, own: OwnVehicle) -> None:
        gp = own.link.latest("global")
        if gp is not None and gp.received_s != own.last_alt_sample_s:
            own.last_alt_sample_s = gp.received_s
            if not own.alt_kf.update(gp.received_s, gp.value.alt_amsl_m, -gp.value.vel_ned_m_s[2]):
                self.report.telemetry_gated += 1

    def _alt_amsl_m(self, own: OwnVehicle) -> float | None:
        """The vehicle's altitude (AMSL) as its filter has it now, or None before any report."""
        kf = own.alt_kf
        if not kf.started:
            return None
        return float(kf.estimate(max(self.clock(), kf.t_s or 0.0)).pos_m[0])

    def _filter_own(self, own: OwnVehicle, local: Stamped[Any]) -> tuple[np.ndarray, np.ndarray]:
        """One telemetry sample through the vehicle's Kalman filter; returns
        the sample's own position and velocity (mission ENU)."""
        assert own.frame is not None
        t_s = local.received_s
        pos = own.frame.local_ned_to_mission_enu(np.array(local.value.pos_ned_m))[:2]
        vel = own.frame.local_ned_vel_to_mission_enu(np.array(local.value.vel_ned_m_s))[:2]
        own.last_sample_s = t_s
        own.samples.append((t_s, pos, vel))
        resets = own.kf.resets
        if not own.kf.update(t_s, pos, vel):
            self.report.telemetry_gated += 1
            if own.last_pos_enu_m is not None:
                return pos, vel  # the filter predicts on; its uncertainty (and so the margin) grows
        if own.kf.resets != resets:
            self.report.filter_resets += 1
            self._event(
                "warning",
                f"{own.target.name}: position jumped beyond its noise "
                f"{own.kf.params.reset_after} samples in a row; filter restarted there",
            )
        est = own.kf.estimate(t_s)
        own.last_pos_enu_m = est.pos_m
        own.last_pos_sample = PositionSample(est.pos_m, t_s, local.value.time_boot_s)
        own.last_vel_enu_m_s = est.vel_m_s
        self.report.position_noise_m[own.target.name] = round(own.kf.pos_noise_m, 4)
        return pos, vel

    def _autopilot_took_over(self, own: OwnVehicle, now_s: float) -> bool:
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
        self._event(
            "warning", f"{own.target.name}: the autopilot {what} on its own; no longer commanded, avoided where it is"
        )
        if all(o.state == VehicleState.FAILED for o in self._own):
            raise CommandRejectedError(
                own.target.name,
                "OFFBOARD",
                f"every vehicle of swarm {self.mission.own} was taken over by its autopilot",
            )
        return True

    def _rejoin(self, own: OwnVehicle, now_s: float) -> None:
        hb = own.link.latest("heartbeat")
        if hb is None or not hb.value.armed:
            return  # rebooted or landed: not taken back automatically
        own.state = VehicleState.REJOINING
        self._stream_hover(own)
        own.streaming_since_s = now_s
        self._event("info", f"{own.target.name} fresh again: streaming before OFFBOARD")

    def _finish_rejoin(self, own: OwnVehicle) -> None:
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

    def _plan_and_command(self, active: list[OwnVehicle], now_s: float) -> bool:
        # Uncertainty-aware radius: the oldest own
        # telemetry, or the least certain filter, sets the margin.
        age_s = max(now_s - (o.last_fresh_s if o.last_fresh_s is not None else now_s) for o in active)
        estimates = [o.kf.estimate(max(now_s, o.kf.t_s or now_s)) for o in active]
        sigma_m = max(e.pos_sigma_m for e in estimates)
        self.report.filter_sigma_max_m = max(self.report.filter_sigma_max_m or 0.0, sigma_m)
        own_speed_m_s = max(float(np.linalg.norm(e.vel_m_s)) for e in estimates)
        # Beyond what the positions' own noise makes of a 1-s difference, so a noisy GNSS is left
        # to the filter's margin and only an estimator in error counts.
        inconsistency_m_s = max(o.estimator_error_m_s() for o in active)
        own_params = replace(
            self.mission.own_params,
            safety_margin_m=self._margin_m(self.mission.own, now_s, age_s, speed_m_s=own_speed_m_s, sigma_m=sigma_m)
            + self._inconsistency_margin_m(now_s, inconsistency_m_s),
        )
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
        noncooperative = None
        if any(bool(f.any()) for f in obstacles.noncooperative):
            # Avoided in full over a horizon of several response times (`planner.params.
            # NonCooperative`): we must be out of its way before our velocity loop has turned.
            response_s = self._lag.time_constant_s(prior_s=self.mission.tracking_time_s)
            noncooperative = NonCooperative(
                flags=(np.zeros(len(active), dtype=bool), *obstacles.noncooperative),
                margin_m=(np.zeros(len(active)), *obstacles.margin_m),
                horizon_s=max(DEFAULT_NONCOOPERATIVE_HORIZON_S, NONCOOPERATIVE_HORIZON_RESPONSES * response_s),
            )
        t0 = time.perf_counter()
        stall_at_s = self.settings.stall_step_at_s
        if (
            stall_at_s is not None
            and not self._stalled
            and self._flight_start_s is not None
            and now_s - self._flight_start_s >= stall_at_s
        ):
            # Test hook (FlightSettings.stall_step_at_s): this step hangs like a compiling or
            # swapped-out planner; the setpoints streamed meanwhile must expire into holds.
            self._stalled = True
            self._event("warning", f"test hook: planner step stalled for {self.settings.stall_for_s:.1f} s")
            self.stop_event.wait(self.settings.stall_for_s)
        slow_from_s = self.settings.slow_steps_from_s
        if slow_from_s is not None and self._flight_start_s is not None and now_s - self._flight_start_s >= slow_from_s:
            self.stop_event.wait(self.settings.slow_step_s)  # test hook (FlightSettings.slow_steps_from_s)
        step = plan_step(
            positions,
            velocities,
            swarms,
            self.mission.area,
            density=self.mission.density,
            params=self._step_params(),
            plan_for=[0],
            free_space=self.mission.free_space,
            noncooperative=noncooperative,
        )
        self._plan_times_s.append(time.perf_counter() - t0)
        self._test_reciprocity(now_s, obstacles, step)
        self.report.steps += 1
        vel_cmd = np.asarray(step.velocities_enu_m_s[0], dtype=float)
        if step.infeasible[0] is not None:
            self.report.infeasible_steps += int(np.count_nonzero(step.infeasible[0]))
        if step.safety_limited[0] is not None:
            self.report.safety_limited_steps += int(np.count_nonzero(step.safety_limited[0]))

        # Outside the area (a gust, a bad estimate, a way given to an aircraft avoided in full)
        # or in a no-fly zone: the step's own velocity flies it back. Without a free space the
        # area's edges are hard constraints of its LP that turn into a return velocity for a
        # vehicle already out (`planner.orca.boundary_halfplanes`); with one, F's boundary is
        # an ORCA obstacle, left by the nearest way. Either way the LP's other constraints and
        # the safety pass still hold, where a straight line to the centroid, flown in place of
        # the step's velocity, ignored them (the silent-vehicle fault case: two S2 vehicles
        # flown back into each other).
        region = self.mission.area if self.mission.free_space is None else self.mission.free_space
        inside = np.asarray(region.contains(positions[0], tol_m=self.settings.area_tol_m)).reshape(-1)
        for k, own in enumerate(active):
            if not inside[k] and own.target.name not in self._outside_warned:
                self._outside_warned.add(own.target.name)
                where = (
                    "outside the area" if self.mission.free_space is None else "in a no-fly zone or outside the area"
                )
                self._event("warning", f"{own.target.name} {where}: the planner flies it back")
        # Good from the step's telemetry snapshot (`now_s`, not each report's receive time, which is
        # up to a telemetry period older and would expire healthy steps) for `setpoint_life_s`.
        expires_s = now_s + self.setpoint_life_s
        for k, own in enumerate(active):
            vel = vel_cmd[k]
            own.last_cmd_enu_m_s = np.array(vel, dtype=float)
            own.link.set_stream_setpoint(
                self._velocity_setpoint(own, vel),
                expires_s=expires_s,
                hold=partial(self._hover_setpoint, own),
                telemetry_s=own.last_sample_s,
                step_s=now_s,
            )
        if self._streamer is not None:
            self._streamer.kick()  # on the wire now, not at the streamer's next period

        radii = np.concatenate([np.full(p.shape[0], s.radius_m) for s, p in zip(swarms, positions)])
        clearance = _min_clearance(np.concatenate(positions), radii)
        if clearance is not None:
            prev = self.report.min_clearance_telemetry_m
            self.report.min_clearance_telemetry_m = clearance if prev is None else min(prev, clearance)
        self._note_step(
            now_s, step=step, positions=positions[0], clearance=clearance, vehicles=[o.target.name for o in active]
        )
        return self._converged(now_s)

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
        fraction = (
            self.settings.converge_exit_fraction
            if self._calm_since_s is not None
            else self.settings.converge_radius_fraction
        )
        radius_m = fraction * min(s.radius_m for s in self.mission.swarms)
        with self._tracks_lock:
            views = self.tracks.views(now_s)
        samples = {
            f"own:{o.target.name}": o.last_pos_enu_m
            for o in self._own
            if o.state == VehicleState.ACTIVE and o.last_pos_enu_m is not None
        }
        samples.update({f"track:{v.key}": np.asarray(v.pos_enu_m, dtype=float) for v in views if not v.stale})
        calm = True
        for key, pos in samples.items():
            history = self._settle_history.setdefault(key, deque())
            history.append((now_s, np.array(pos, dtype=float)))
            while history and history[0][0] < now_s - window_s:
                history.popleft()
            if not calm:
                continue  # one vehicle still moving is enough: the others' spreads are not needed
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

    def _at_altitude(self, own: OwnVehicle) -> bool:
        alt_m = self._alt_amsl_m(own)
        return alt_m is not None and abs(alt_m - self.mission.target_alt_amsl_m) <= 2 * self.settings.altitude_tol_m


def _min_clearance(positions_enu_m: np.ndarray, radii_m: np.ndarray) -> float | None:
    """Smallest `distance - r_i - r_j` over pairs, `(n, 2)` and `(n,)`; None for fewer than 2."""
    n = positions_enu_m.shape[0]
    if n < 2:
        return None
    # The whole (n, n) matrix at once, each pair's gap twice and the diagonal left out: no index
    # arrays built every step (100 vehicles: 0.26 ms against 0.34 ms through np.triu_indices).
    delta = positions_enu_m[:, None, :] - positions_enu_m[None, :, :]
    gap = np.sqrt(np.einsum("ijk,ijk->ij", delta, delta)) - radii_m[:, None] - radii_m[None, :]
    np.fill_diagonal(gap, np.inf)
    return float(gap.min())
