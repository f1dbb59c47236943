"""The intruder: one vehicle (the built-in simulator's, real PX4 or real ArduCopter) flown by a
plain pymavlink script that reacts to nobody.

It does what a hobbyist's script would: the firmware's own arming sequence (PX4 and the built-in
simulator: velocity setpoints streamed first, OFFBOARD, arm, then a climb on velocity setpoints;
ArduCopter: GUIDED, arm, MAV_CMD_NAV_TAKEOFF, since a velocity setpoint cancels ArduCopter's
takeoff), a climb to the covering swarm's altitude where it waits, and, once the swarm is
covering, the legs `intruder_geometry.decide_encounter` chose: straight lines at a fixed velocity,
SET_POSITION_TARGET_LOCAL_NED velocity setpoints at 10 Hz, altitude held by a vertical-velocity
correction. It hears the covering vehicles only through its own ADS-B receiver (ADSB_VEHICLE on its
link, as the simulator relays every vehicle's position to the others), uses that once, to aim, and
never again: no avoidance of any kind.

One thread does everything (receive, decide, send) on one pymavlink connection, a small state
machine stepped every 0.1 s, so no two threads share the connection. Times it records are on the
vehicle's own clock (`time_boot_ms` of its LOCAL_POSITION_NED: the built-in simulator's clock, the
one its ground-truth CSV is written on) and on this machine's monotonic clock (`*_mono_s`: the one
a real autopilot backend's ground truth counts from, `Backend.truth_t0_s`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink import mavutil
from shapely.geometry import Polygon

from intruder_geometry import Encounter, Leg, Traffic, decide_encounter

LOG = logging.getLogger("intruder")

ML = mavutil.mavlink
#: Velocity-only SET_POSITION_TARGET_LOCAL_NED (position, acceleration, yaw and yaw rate ignored),
#: what the bridge sends too (0x0DC7).
VELOCITY_ONLY = (
    ML.POSITION_TARGET_TYPEMASK_X_IGNORE
    | ML.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | ML.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | ML.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | ML.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | ML.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | ML.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | ML.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
PX4_OFFBOARD_MAIN = 6
#: ArduCopter's GUIDED custom mode (`mode.h`), where it obeys velocity setpoints.
COPTER_GUIDED = 4
#: The firmwares the pilot knows: PX4's sequence ("px4"; the built-in simulator follows PX4's
#: rules, so it is flown as "px4" too) and ArduCopter's ("ardupilot").
FIRMWARES = ("px4", "ardupilot")
#: ArduCopter sends little on a link nobody asked anything of: the messages the pilot needs, at
#: these intervals (us), asked for with MAV_CMD_SET_MESSAGE_INTERVAL until they arrive.
ARDUPILOT_STREAMS_US = {
    ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 100_000,
    ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 500_000,
}
STREAM_REQUEST_S = 2.0
#: Height (m) below the covering altitude at which ArduCopter's takeoff counts as done and the
#: pilot's own velocity setpoints take over.
TAKEOFF_DONE_M = 0.5
SETPOINT_PERIOD_S = 0.1
#: Setpoints streamed before OFFBOARD is asked for (PX4 wants a recent one; a second of them is
#: what the documented sequence does).
PRE_STREAM_S = 1.0
COMMAND_RETRY_S = 0.5
COMMAND_TRIES = 6
#: Vertical-velocity gain on the altitude error (1/s) and its limits (m/s, up and down): PX4's
#: default climb and descent limits.
ALT_GAIN_1_S = 1.0
CLIMB_MAX_M_S = 3.0
SINK_MAX_M_S = 1.5
#: Horizontal position gain (1/s) for holding a point (waiting, hovering): a plain P law.
HOLD_GAIN_1_S = 0.8
#: Within this height (m) of the swarm's altitude a covering vehicle counts as up (its ADS-B).
UP_TOLERANCE_M = 1.0
#: The swarm is covering once every vehicle has been slower than CALM_SPEED_M_S (its ADS-B
#: velocity) for CALM_HOLD_S: settled on its cell's centroid (the planner's own criterion is 5 cm/s
#: for longer; this is looser, so the intruder does not wait out the last centimetres).
CALM_SPEED_M_S = 0.25
CALM_HOLD_S = 2.0
#: A traffic report older than this (s, wall clock) is not used for aiming.
TRAFFIC_FRESH_S = 1.0


@dataclass(frozen=True)
class PilotConfig:
    """What the intruder knows before the flight."""

    port: int
    """UDP port on 127.0.0.1 its autopilot sends to (where this script listens)."""
    system_id: int
    home_enu_m: tuple[float, float]
    """Its home (spawn point), mission ENU: LOCAL_POSITION_NED is relative to it."""
    altitude_m: float
    """The covering swarm's altitude above the mission origin (= the home's height)."""
    case: str
    speed_m_s: float
    covering_icao: Mapping[int, int]
    """ICAO address -> system id of the covering vehicles (the simulator's 0xC0FFEE00 + id)."""
    area_vertices_enu_m: tuple[tuple[float, float], ...]
    start_delay_s: float
    """Seconds after the swarm is covering (up and calm) before the line starts."""
    calm_timeout_s: float = 90.0
    """Seconds after every covering vehicle is up after which the line starts even if the swarm
    never calmed (recorded as the trigger)."""
    transit_end_enu_m: tuple[float, float] | None = None
    past_aim_m: float | None = None
    """End head_on and crossing lines this far past the aim point (None: out of the area)."""
    trigger_timeout_s: float = 180.0
    """Give up (and hold) if the swarm is not up by then, counted from arming."""
    firmware: str = "px4"
    """Whose arming and takeoff sequence to fly (`FIRMWARES`)."""


@dataclass
class PilotRecord:
    """What the intruder did (filled in as it flies; read after `stop`)."""

    phase: str = "connecting"
    armed_boot_s: float | None = None
    up_boot_s: float | None = None
    swarm_up_boot_s: float | None = None
    covering_boot_s: float | None = None
    trigger: str | None = None
    """What started the line: "calm" (the swarm settled) or "calm timeout"."""
    line_start_boot_s: float | None = None
    line_end_boot_s: float | None = None
    line_start_mono_s: float | None = None
    """The line's start on this machine's monotonic clock (a real backend's truth clock)."""
    line_end_mono_s: float | None = None
    resettled_boot_s: float | None = None
    """When the swarm was calm again after the line (its ADS-B; None: not before the flight ended)."""
    encounter: Encounter | None = None
    traffic_at_start: list[Traffic] = field(default_factory=list)
    error: str | None = None
    acks: dict[str, int] = field(default_factory=dict)


class IntruderPilot:
    """Flies `PilotConfig` in a thread: `start()`, `allow_takeoff()`, later `stop()`.

    `ground_truth` is not used for flying: the pilot knows only its own telemetry and its
    receiver's ADS-B. `geodetic_to_enu` converts those reports to mission ENU.
    """

    def __init__(self, config: PilotConfig, geodetic_to_enu: Callable[..., Any]) -> None:
        self.config = config
        self.record = PilotRecord()
        self._to_enu = geodetic_to_enu
        self._area = Polygon(config.area_vertices_enu_m)
        self._stop = threading.Event()
        self._takeoff = threading.Event()
        self.on_ground = threading.Event()
        """Set once the vehicle's heartbeat says disarmed and its telemetry puts it at home, landed."""
        self.done = threading.Event()
        """Set when its legs are flown (or it gave up): it holds where it is from then on."""
        self.resettled = threading.Event()
        """Set once, after its legs, every covering vehicle is calm again (CALM_HOLD_S)."""
        self._thread: threading.Thread | None = None
        self._conn: Any = None
        self._boot_s: float | None = None
        self._pos_ned_m: tuple[float, float, float] | None = None
        self._armed = False
        self._landed_state: int | None = None
        self._traffic: dict[int, tuple[float, Traffic]] = {}
        self._first_heard: dict[int, tuple[float, float]] = {}
        self._pending: tuple[str, int, tuple[float, ...], int, float] | None = None
        self._streams_asked_s = -math.inf
        self._heartbeat_sent_s = -math.inf
        if config.firmware not in FIRMWARES:
            raise ValueError(f"firmware {config.firmware!r} is not one of {FIRMWARES}")

    # --- the thread -----------------------------------------------------------------------
    def start(self) -> IntruderPilot:
        self._conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{self.config.port}", source_system=246, source_component=191, dialect="common"
        )
        self._thread = threading.Thread(target=self._run, daemon=True, name="intruder")
        self._thread.start()
        return self

    def allow_takeoff(self) -> None:
        """The planner has started: arm and climb."""
        self._takeoff.set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        if self._conn is not None:
            self._conn.close()

    def _run(self) -> None:
        try:
            self._fly()
        except Exception as exc:  # recorded for the run's row; the harness goes on
            LOG.exception("intruder failed")
            self.record.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.done.set()

    # --- MAVLink ----------------------------------------------------------------------------
    def _drain(self) -> None:
        while True:
            msg = self._conn.recv_match(blocking=False)
            if msg is None:
                return
            kind = msg.get_type()
            # Only its own autopilot's heartbeat and position: a real autopilot also forwards what
            # other systems on its other links say (the ground-truth monitor, the receivers).
            own = msg.get_srcSystem() == self.config.system_id
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1 and own:
                self._armed = bool(msg.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)
                self._conn.target_system = msg.get_srcSystem()
                self._conn.target_component = 1
            elif kind == "LOCAL_POSITION_NED" and own:
                self._boot_s = msg.time_boot_ms / 1000.0
                self._pos_ned_m = (msg.x, msg.y, msg.z)
            elif kind == "EXTENDED_SYS_STATE" and own:
                self._landed_state = int(msg.landed_state)
            elif kind == "ADSB_VEHICLE":
                self._on_adsb(msg)
            elif kind == "COMMAND_ACK" and self._pending is not None and msg.command == self._pending[1]:
                self.record.acks[self._pending[0]] = int(msg.result)
                if msg.result == ML.MAV_RESULT_ACCEPTED:
                    self._pending = None

    def _on_adsb(self, msg: Any) -> None:
        sid = self.config.covering_icao.get(int(msg.ICAO_address))
        if sid is None:
            return
        e, n, u = (float(x) for x in self._to_enu(msg.lat / 1e7, msg.lon / 1e7, msg.altitude / 1000.0))
        speed_m_s = msg.hor_velocity / 100.0
        heading_rad = math.radians(msg.heading / 100.0)
        vel = (speed_m_s * math.sin(heading_rad), speed_m_s * math.cos(heading_rad))
        first = self._first_heard.setdefault(sid, (e, n))
        self._traffic[sid] = (time.monotonic(), Traffic(sid, (e, n, u), vel, (e - first[0], n - first[1])))

    def _velocity(self, ve_m_s: float, vn_m_s: float, *, alt_target_m: float) -> None:
        """One velocity setpoint (NED), the vertical part from the altitude error."""
        vd = 0.0
        if self._pos_ned_m is not None:
            err_m = alt_target_m - (-self._pos_ned_m[2])
            vd = -max(-SINK_MAX_M_S, min(CLIMB_MAX_M_S, ALT_GAIN_1_S * err_m))
        self._conn.mav.set_position_target_local_ned_send(
            0,
            self._conn.target_system,
            self._conn.target_component,
            ML.MAV_FRAME_LOCAL_NED,
            VELOCITY_ONLY,
            0,
            0,
            0,
            vn_m_s,
            ve_m_s,
            vd,
            0,
            0,
            0,
            0,
            0,
        )

    def _command(self, name: str, command: int, *params: float) -> None:
        p = tuple(params) + (0.0,) * (7 - len(params))
        self._pending = (name, command, p, 0, 0.0)

    def _pump_command(self) -> None:
        """Send the pending command, again every COMMAND_RETRY_S until it is accepted."""
        if self._pending is None:
            return
        name, command, p, tries, sent_s = self._pending
        now = time.monotonic()
        if now - sent_s < COMMAND_RETRY_S:
            return
        if tries >= COMMAND_TRIES:
            raise RuntimeError(f"{name} not accepted after {tries} tries (last ack {self.record.acks.get(name)})")
        self._conn.mav.command_long_send(self._conn.target_system, self._conn.target_component, command, 0, *p)
        self._pending = (name, command, p, tries + 1, now)

    # --- the flight -------------------------------------------------------------------------
    def _own_enu_m(self) -> np.ndarray:
        assert self._pos_ned_m is not None
        hx, hy = self.config.home_enu_m
        return np.array([hx + self._pos_ned_m[1], hy + self._pos_ned_m[0]])

    def _hold(self, point: np.ndarray, *, speed_cap_m_s: float) -> float:
        """A P-law velocity to `point` capped at `speed_cap_m_s`; returns the distance to it (m)."""
        d = point - self._own_enu_m()
        dist = float(np.linalg.norm(d))
        v = d * min(HOLD_GAIN_1_S, speed_cap_m_s / dist) if dist > 1e-6 else np.zeros(2)
        self._velocity(float(v[0]), float(v[1]), alt_target_m=self.config.altitude_m)
        return dist

    def _fresh_traffic(self) -> list[Traffic]:
        now = time.monotonic()
        return [t for stamp, t in self._traffic.values() if now - stamp <= TRAFFIC_FRESH_S]

    def _swarm_up(self) -> bool:
        fresh = self._fresh_traffic()
        return len(fresh) == len(self.config.covering_icao) and all(
            t.pos_enu_m[2] >= self.config.altitude_m - UP_TOLERANCE_M for t in fresh
        )

    def _swarm_calm(self) -> bool:
        fresh = self._fresh_traffic()
        return len(fresh) == len(self.config.covering_icao) and all(
            math.hypot(*t.vel_enu_m_s) < CALM_SPEED_M_S for t in fresh
        )

    def _tick(self) -> None:
        self._stop.wait(SETPOINT_PERIOD_S)
        if self._stop.is_set():
            raise _Stopped
        self._drain()
        if self.config.firmware == "ardupilot":
            self._ardupilot_link()
        self._pump_command()

    def _ardupilot_link(self) -> None:
        """What a script talking to ArduCopter does besides flying: a 1 Hz GCS heartbeat, and the
        streams it needs asked for until they come (STREAM_REQUEST_S apart)."""
        now = time.monotonic()
        if now - self._heartbeat_sent_s >= 1.0:
            self._conn.mav.heartbeat_send(ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._heartbeat_sent_s = now
        missing = self._pos_ned_m is None or self._landed_state is None
        if missing and self._conn.target_system and now - self._streams_asked_s >= STREAM_REQUEST_S:
            for msg_id, interval_us in ARDUPILOT_STREAMS_US.items():
                self._conn.mav.command_long_send(
                    self._conn.target_system,
                    self._conn.target_component,
                    ML.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    float(msg_id),
                    float(interval_us),
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            self._streams_asked_s = now

    def _arm_and_climb_px4(self, home: np.ndarray) -> None:
        """PX4's sequence: setpoints first, then OFFBOARD, then arm; the climb on setpoints."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < PRE_STREAM_S:
            self._velocity(0.0, 0.0, alt_target_m=0.0)
            self._tick()
        for name, params in (
            ("offboard", (float(ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_OFFBOARD_MAIN))),
            ("arm", (1.0,)),
        ):
            command = ML.MAV_CMD_DO_SET_MODE if name == "offboard" else ML.MAV_CMD_COMPONENT_ARM_DISARM
            self._command(name, command, *params)
            while self._pending is not None:
                self._velocity(0.0, 0.0, alt_target_m=0.0)
                self._tick()
        self.record.armed_boot_s = self._boot_s
        self.record.phase = "climbing"
        assert self._pos_ned_m is not None
        while -self._pos_ned_m[2] < self.config.altitude_m - 0.3:
            self._hold(home, speed_cap_m_s=1.0)
            self._tick()

    def _arm_and_climb_ardupilot(self) -> None:
        """ArduCopter's sequence: GUIDED, arm, MAV_CMD_NAV_TAKEOFF (param7: metres above home),
        nothing streamed until it is up (a setpoint would cancel the takeoff)."""
        for name, command, params in (
            ("guided", ML.MAV_CMD_DO_SET_MODE, (float(ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(COPTER_GUIDED))),
            ("arm", ML.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)),
            ("takeoff", ML.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, self.config.altitude_m)),
        ):
            self._command(name, command, *params)
            while self._pending is not None:
                self._tick()
            if name == "arm":
                self.record.armed_boot_s = self._boot_s
        self.record.phase = "climbing"
        assert self._pos_ned_m is not None
        while -self._pos_ned_m[2] < self.config.altitude_m - TAKEOFF_DONE_M:
            self._tick()

    def _fly(self) -> None:
        cfg = self.config
        rec = self.record
        try:
            # 1. On the ground at home, disarmed: say so, and wait for the planner to start.
            while not (self._pos_ned_m is not None and self._landed_state == ML.MAV_LANDED_STATE_ON_GROUND):
                self._tick()
            if self._armed or math.hypot(self._pos_ned_m[0], self._pos_ned_m[1]) > 0.5:
                raise RuntimeError("the intruder is not disarmed on the ground at its home")
            rec.phase = "on the ground"
            self.on_ground.set()
            while not self._takeoff.is_set():
                self._tick()
            # 2. The firmware's sequence, and the climb over home (outside the area).
            home = np.array(cfg.home_enu_m)
            rec.phase = "arming"
            armed_at = time.monotonic()
            if cfg.firmware == "ardupilot":
                self._arm_and_climb_ardupilot()
            else:
                self._arm_and_climb_px4(home)
            # 3. Wait there until the swarm is covering.
            rec.up_boot_s = self._boot_s
            rec.phase = "waiting for the swarm"
            while not self._swarm_up():
                if time.monotonic() - armed_at > cfg.trigger_timeout_s:
                    raise RuntimeError(f"the covering swarm was not up within {cfg.trigger_timeout_s:.0f} s")
                self._hold(home, speed_cap_m_s=1.0)
                self._tick()
            rec.swarm_up_boot_s = self._boot_s
            # Covering: every vehicle up and calm (the swarm at its Lloyd equilibrium, where a
            # vehicle stays unless it has to avoid), or, if it never calms, `calm_timeout_s` later.
            up_at = time.monotonic()
            calm_since: float | None = None
            while True:
                now = time.monotonic()
                calm_since = (calm_since or now) if self._swarm_calm() else None
                if calm_since is not None and now - calm_since >= CALM_HOLD_S:
                    rec.trigger = "calm"
                    break
                if now - up_at >= cfg.calm_timeout_s:
                    rec.trigger = "calm timeout"
                    break
                self._hold(home, speed_cap_m_s=1.0)
                self._tick()
            rec.covering_boot_s = self._boot_s
            waited_at = time.monotonic()
            while time.monotonic() - waited_at < cfg.start_delay_s:
                self._hold(home, speed_cap_m_s=1.0)
                self._tick()
            # 4. Decide once from what the receiver hears now, then fly it blind.
            rec.traffic_at_start = self._fresh_traffic()
            end = None if cfg.transit_end_enu_m is None else np.array(cfg.transit_end_enu_m)
            rec.encounter = decide_encounter(
                cfg.case,
                self._area,
                self._own_enu_m(),
                rec.traffic_at_start,
                speed_m_s=cfg.speed_m_s,
                transit_end_enu_m=end,
            )
            rec.line_start_boot_s = self._boot_s
            rec.line_start_mono_s = time.monotonic()
            rec.phase = "flying its line"
            for leg in rec.encounter.legs:
                self._fly_leg(leg)
            rec.line_end_boot_s = self._boot_s
            rec.line_end_mono_s = time.monotonic()
            rec.phase = "holding after its line"
            self.done.set()
            # Watch the swarm settle again (the harness ends the flight then): the covering the
            # intruder disturbed, restored or not.
            stay = self._own_enu_m()
            calm_since = None
            while True:
                now = time.monotonic()
                calm_since = (calm_since or now) if self._swarm_calm() else None
                if calm_since is not None and now - calm_since >= CALM_HOLD_S and not self.resettled.is_set():
                    rec.resettled_boot_s = self._boot_s
                    self.resettled.set()
                self._hold(stay, speed_cap_m_s=1.0)
                self._tick()
        except _Stopped:
            return

    def _fly_leg(self, leg: Leg) -> None:
        end = np.array(leg.end_enu_m)
        # Twice the time the leg should take, plus the velocity loop's seconds to get going: a leg
        # that outlasts it means the vehicle is not doing what it is told.
        limit_s = 2.0 * float(np.linalg.norm(end - self._own_enu_m())) / leg.speed_m_s + 20.0 + leg.hold_s
        began = time.monotonic()
        if leg.kind == "line":
            vel = np.array(leg.vel_enu_m_s)
            u = vel / max(float(np.linalg.norm(vel)), 1e-9)
            while float((self._own_enu_m() - end) @ u) < 0.0:
                if time.monotonic() - began > limit_s:
                    raise RuntimeError(f"line not flown within {limit_s:.0f} s")
                self._velocity(float(vel[0]), float(vel[1]), alt_target_m=self.config.altitude_m)
                self._tick()
            return
        arrived_at: float | None = None
        while arrived_at is None or time.monotonic() - arrived_at < leg.hold_s:
            if time.monotonic() - began > limit_s:
                raise RuntimeError(f"hover point not reached and held within {limit_s:.0f} s")
            if self._hold(end, speed_cap_m_s=leg.speed_m_s) < 1.0 and arrived_at is None:
                arrived_at = time.monotonic()
            self._tick()


class _Stopped(Exception):
    """Raised inside the pilot's loop when `stop()` was called."""
