"""A fake clock and a fake MAVLink link backed by a tiny scripted PX4 vehicle: `SwarmFlight` flown
without sockets, in fake time.

`FakeClock` is the flight's monotonic clock; time moves only when something waits on it:
`FakeStopEvent.wait` (the controller's `_sleep` and its control-loop pacing), and `FakeLink`'s
`wait_for` / `wait_until` / unanswered commands, each advancing it by what a real wait would
take. Callbacks scheduled on it (`at`, `every`) run on the thread that moves time past them, at
their own instant: the tests script faults and sample `SwarmFlight.status()` that way.

`FakeFleet` is the `link_factory` given to `SwarmFlight`: it returns the `FakeLink` of each
vehicle, made beforehand (by system id) so the test can script it and look at it afterwards.

`FakeVehicle` is a PX4 multirotor reduced to what the controller reads: it ticks at
`PHYSICS_HZ` on the fake clock (lazily, whenever its link is touched), follows the velocity of
the setpoint its link streams (first-order, `response_s`), or holds, lands, climbs as its mode
says; on the ground it does not slide. It publishes, while its downlink is up, HEARTBEAT (PX4,
its mode and armed flag), SYS_STATUS (healthy, the pre-arm bit in health only as PX4 v1.17),
GPS_RAW_INT (3-D fix), HOME_POSITION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT and
EXTENDED_SYS_STATE, as the codec types of `bridge.mavlink.codecs`, stamped with the tick's
time. It answers commands with a COMMAND_ACK: ACCEPTED, or what PX4 would refuse (OFFBOARD
without setpoints, arming with failing pre-arm checks, a disarm in the air), or what a test
scripted (`refuse`). Its offboard-loss failsafe fires after COM_OF_LOSS_T without setpoints
(COM_OBL_RC_ACT: hold, land or return). `silence` stops its downlink (telemetry, acks) over a
window of fake time; what is sent to it still arrives unless the uplink is cut too.

Simplifications: setpoints arrive whenever the link streams one (the streamer thread's real
timing is not modelled); past its expiry the vehicle gets the streamer's default hold (the
setpoint with zero horizontal velocity, its own vz), not the controller's `hold=` builder;
the vehicle's home is its start on the origin's altitude; no noise, no latency.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bridge.autopilots.px4 import (
    FORCE_DISARM_MAGIC,
    HOLD,
    LAND,
    OFFBOARD,
    RTL,
    TAKEOFF,
    Px4MainMode,
    Px4Mode,
    encode_custom_mode,
)
from bridge.errors import CommandRejectedError, LinkTimeoutError
from bridge.mavlink import codecs
from bridge.mavlink.codecs import (
    CommandAck,
    CommandLong,
    ExtendedSysState,
    GlobalPosition,
    GpsFixType,
    GpsRaw,
    Heartbeat,
    HomePosition,
    LocalPosition,
    MavAutopilot,
    MavCmd,
    MavLandedState,
    MavModeFlag,
    MavResult,
    MavType,
    PositionTargetLocalNed,
    SysStatus,
    SysStatusSensor,
)
from bridge.mavlink.link import LinkStats, Stamped
from bridge.mavlink.streamer import SetpointLatency, StreamSetpoint, StreamSlot, hold_setpoint
from bridge.mission.geo import MissionFrame, VehicleFrame

#: The vehicle model's tick, Hz (the built-in simulator's physics rate).
PHYSICS_HZ = 50
#: How often a fake wait re-checks its condition, s of fake time (the real link's poll).
WAIT_POLL_S = 0.05
#: Telemetry rates, Hz (each a divisor of PHYSICS_HZ): what PX4 sends once the bridge asked.
TELEMETRY_HZ = {"heartbeat": 1, "local": 10, "global": 10, "sys_status": 2, "gps": 2, "ext_state": 2, "home": 1}
#: Sensors a healthy vehicle reports present, enabled and healthy.
SENSORS = int(
    SysStatusSensor.GYRO_3D
    | SysStatusSensor.ACCEL_3D
    | SysStatusSensor.MAG_3D
    | SysStatusSensor.ABSOLUTE_PRESSURE
    | SysStatusSensor.GPS
)
#: COM_OBL_RC_ACT -> the mode the offboard-loss failsafe switches to (PX4's values).
OFFBOARD_LOSS_MODES = {3: RTL, 4: LAND, 5: HOLD}
#: Above home by more than this the vehicle is in the air (EXTENDED_SYS_STATE), m.
IN_AIR_ABOVE_M = 0.2
LAND_SPEED_M_S = 0.7
TAKEOFF_SPEED_M_S = 1.0


# --- the clock ---------------------------------------------------------------------------------
class FakeClock:
    """Monotonic seconds that move only when something sleeps on them (see the module docstring)."""

    def __init__(self, start_s: float = 1000.0) -> None:
        self.start_s = start_s
        self._now_s = start_s
        self._lock = threading.Lock()
        self._timers: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()

    def __call__(self) -> float:
        return self._now_s

    def at(self, t_s: float, callback: Callable[[], None]) -> None:
        """Call `callback()` when time reaches `t_s` (on the thread that moves it there)."""
        with self._lock:
            heapq.heappush(self._timers, (t_s, next(self._seq), callback))

    def every(self, period_s: float, callback: Callable[[], None], *, start_s: float | None = None) -> None:
        """Call `callback()` every `period_s` from `start_s` (default: now) on."""

        def tick(t_s: float) -> None:
            callback()
            self.at(t_s + period_s, lambda: tick(t_s + period_s))

        first_s = self._now_s if start_s is None else start_s
        self.at(first_s, lambda: tick(first_s))

    def sleep(self, seconds: float, *, until: Callable[[], bool] | None = None) -> None:
        """Move time on by `seconds`, running the callbacks due on the way; stop early (at the
        callback's instant) once `until()` holds."""
        with self._lock:
            target_s = self._now_s + max(0.0, seconds)
        while True:
            with self._lock:
                if not self._timers or self._timers[0][0] > target_s:
                    self._now_s = max(self._now_s, target_s)
                    return
                t_s, _, callback = heapq.heappop(self._timers)
                self._now_s = max(self._now_s, t_s)
            callback()  # outside the lock: it may read the clock, links, the flight's status
            if until is not None and until():
                return


class FakeStopEvent(threading.Event):
    """The flight's `stop_event`: its timed waits pass fake time (ending early once set)."""

    def __init__(self, clock: FakeClock) -> None:
        super().__init__()
        self.clock = clock

    def wait(self, timeout: float | None = None) -> bool:
        if self.is_set():
            return True
        if timeout is None:
            return super().wait()
        self.clock.sleep(timeout, until=self.is_set)
        return self.is_set()


# --- the vehicle -------------------------------------------------------------------------------
@dataclass
class Refusal:
    """A scripted answer to a kind of command ("arm", "offboard", "hold", ...)."""

    kind: str
    result: MavResult
    from_s: float
    times: int | None
    """How many commands it refuses (None: every one)."""


@dataclass
class ReceivedCommand:
    """A command the vehicle received, when, and how it answered."""

    t_s: float
    kind: str
    result: MavResult


def command_kind(cmd: CommandLong) -> str:
    """What a COMMAND_LONG asks, in one word: "arm", "disarm", "offboard", "hold", "land", ..."""
    p = cmd.params
    if cmd.command == MavCmd.COMPONENT_ARM_DISARM:
        return "arm" if p[0] >= 0.5 else "disarm"
    if cmd.command == MavCmd.DO_SET_MODE:
        mode = Px4Mode(int(p[1]), int(p[2]) if int(p[1]) == Px4MainMode.AUTO else 0)
        return {OFFBOARD: "offboard", HOLD: "hold", LAND: "mode land", RTL: "return"}.get(mode, f"mode {mode.name}")
    return {
        MavCmd.NAV_TAKEOFF: "takeoff",
        MavCmd.NAV_LAND: "land",
        MavCmd.NAV_RETURN_TO_LAUNCH: "return",
        MavCmd.SET_MESSAGE_INTERVAL: "set_message_interval",
        MavCmd.REQUEST_MESSAGE: "request_message",
        MavCmd.RUN_PREARM_CHECKS: "run_prearm_checks",
    }.get(cmd.command, cmd.command.name)


class FakeVehicle:
    """A scripted PX4 multirotor on a fake clock (see the module docstring)."""

    def __init__(
        self,
        system_id: int,
        *,
        home_enu_m: Iterable[float],
        frame: MissionFrame,
        clock: FakeClock,
        response_s: float = 0.2,
    ) -> None:
        self.system_id = system_id
        self.clock = clock
        self.mission_frame = frame
        east, north = (float(x) for x in home_enu_m)
        lat, lon, alt = (float(x) for x in frame.enu_to_geodetic(np.array([east, north, 0.0])))
        self.home = HomePosition(lat_deg=lat, lon_deg=lon, alt_amsl_m=alt, pos_ned_m=(0.0, 0.0, 0.0))
        self.frame = VehicleFrame.from_home(lat, lon, alt, frame)
        self.response_s = response_s
        self.prearm_ok = True
        self.armed = False
        self.mode: Px4Mode = HOLD
        self.pos_ned_m = np.zeros(3)
        self.vel_ned_m_s = np.zeros(3)
        self.params: dict[str, float] = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0}
        self.commands: list[ReceivedCommand] = []
        self.modes: list[tuple[float, str]] = [(clock(), self.mode.name)]
        """Every mode change (fake time, PX4 mode name), the boot mode first."""
        self.max_alt_m = 0.0
        """Highest it flew above home, m."""
        self.refusals: list[Refusal] = []
        self.silences: list[tuple[float, float]] = []
        self.deaf: list[tuple[float, float]] = []
        self.t0_s = clock()
        self.tick = -1
        self.takeoff_alt_amsl_m: float | None = None
        self._setpoint: PositionTargetLocalNed | None = None
        self._setpoint_rx_s: float | None = None

    # --- scripting ---------------------------------------------------------------------------
    def silence(self, from_s: float, until_s: float, *, deaf: bool = False) -> None:
        """Its downlink (telemetry, heartbeats, acks) stops in [from_s, until_s); with `deaf`,
        what is sent to it is lost too."""
        self.silences.append((from_s, until_s))
        if deaf:
            self.deaf.append((from_s, until_s))

    def refuse(
        self, kind: str, result: MavResult = MavResult.DENIED, *, from_s: float = -math.inf, times: int | None = None
    ) -> None:
        """Answer commands of `kind` (see `command_kind`) with `result` from `from_s` on."""
        self.refusals.append(Refusal(kind, result, from_s, times))

    # --- state -------------------------------------------------------------------------------
    def talks(self, t_s: float) -> bool:
        """Its downlink is up at `t_s`."""
        return not any(a <= t_s < b for a, b in self.silences)

    def hears(self, t_s: float) -> bool:
        return not any(a <= t_s < b for a, b in self.deaf)

    @property
    def alt_m(self) -> float:
        """Above home, m."""
        return -float(self.pos_ned_m[2])

    @property
    def in_air(self) -> bool:
        return self.alt_m > IN_AIR_ABOVE_M

    @property
    def pos_enu_m(self) -> np.ndarray:
        """Where it is in the mission frame, (east, north), m."""
        return self.frame.local_ned_to_mission_enu(self.pos_ned_m)[:2]

    def set_mode(self, mode: Px4Mode, t_s: float) -> None:
        if mode != self.mode:
            self.mode = mode
            self.modes.append((t_s, mode.name))

    def heartbeat(self) -> Heartbeat:
        base = int(MavModeFlag.CUSTOM_MODE_ENABLED) | (int(MavModeFlag.SAFETY_ARMED) if self.armed else 0)
        return Heartbeat(
            system_id=self.system_id,
            component_id=1,
            autopilot=int(MavAutopilot.PX4),
            vehicle_type=int(MavType.QUADROTOR),
            base_mode=base,
            custom_mode=encode_custom_mode(self.mode),
            system_status=4 if self.armed else 3,
        )

    def telemetry(self, key: str, t_s: float) -> Any:
        pos, vel = self.pos_ned_m, self.vel_ned_m_s
        boot_s = t_s - self.t0_s
        if key == "heartbeat":
            return self.heartbeat()
        if key == "local":
            return LocalPosition(
                time_boot_s=boot_s, pos_ned_m=tuple(float(x) for x in pos), vel_ned_m_s=tuple(float(x) for x in vel)
            )
        if key == "global":
            enu = self.frame.local_ned_to_mission_enu(pos)
            lat, lon, alt = (float(x) for x in self.mission_frame.enu_to_geodetic(enu))
            return GlobalPosition(
                time_boot_s=boot_s,
                lat_deg=lat,
                lon_deg=lon,
                alt_amsl_m=alt,
                relative_alt_m=self.alt_m,
                vel_ned_m_s=tuple(float(x) for x in vel),
                heading_deg=None,
            )
        if key == "sys_status":
            health = SENSORS | (int(SysStatusSensor.PREARM_CHECK) if self.prearm_ok else 0)
            return SysStatus(
                sensors_present=SENSORS, sensors_enabled=SENSORS, sensors_health=health, battery_remaining_pct=90
            )
        if key == "gps":
            return GpsRaw(fix_type=GpsFixType.FIX_3D, satellites_visible=14)
        if key == "ext_state":
            return ExtendedSysState(MavLandedState.IN_AIR if self.in_air else MavLandedState.ON_GROUND)
        if key == "home":
            return self.home
        raise KeyError(key)

    # --- physics -----------------------------------------------------------------------------
    def step(self, t_s: float, stream: StreamSetpoint | None) -> None:
        """One physics tick at `t_s`, the link streaming `stream`."""
        dt = 1.0 / PHYSICS_HZ
        if stream is not None and self.hears(t_s):
            self._setpoint = stream.setpoint if t_s <= stream.expires_s else hold_setpoint(stream.setpoint)
            self._setpoint_rx_s = t_s
        loss_s = self.params.get("COM_OF_LOSS_T", 1.0)
        if self.mode == OFFBOARD and (self._setpoint_rx_s is None or t_s - self._setpoint_rx_s > loss_s):
            # PX4's offboard-loss failsafe (COM_OBL_RC_ACT; its default needs RC: a hold here).
            self.set_mode(OFFBOARD_LOSS_MODES.get(int(self.params.get("COM_OBL_RC_ACT", 0)), HOLD), t_s)
        want = np.zeros(3)
        if self.armed:
            if self.mode == OFFBOARD and self._setpoint is not None:
                want = np.array([self._setpoint.vx, self._setpoint.vy, self._setpoint.vz])
            elif self.mode == LAND:
                want = np.array([0.0, 0.0, LAND_SPEED_M_S])
            elif self.mode == TAKEOFF and self.takeoff_alt_amsl_m is not None:
                if self.home.alt_amsl_m + self.alt_m < self.takeoff_alt_amsl_m:
                    want = np.array([0.0, 0.0, -TAKEOFF_SPEED_M_S])
                else:
                    self.set_mode(HOLD, t_s)
        gain = 1.0 if self.response_s <= 0 else 1.0 - math.exp(-dt / self.response_s)
        self.vel_ned_m_s = self.vel_ned_m_s + (want - self.vel_ned_m_s) * gain
        self.pos_ned_m = self.pos_ned_m + self.vel_ned_m_s * dt
        if self.pos_ned_m[2] >= 0.0:  # on the ground: no sinking, no sliding, climbing only when armed
            self.pos_ned_m[2] = 0.0
            self.vel_ned_m_s = np.array([0.0, 0.0, min(0.0, float(self.vel_ned_m_s[2])) if self.armed else 0.0])
            if self.armed and self.mode == LAND:
                self.armed = False  # PX4 disarms once landed
        self.max_alt_m = max(self.max_alt_m, self.alt_m)

    # --- commands ----------------------------------------------------------------------------
    def answer(self, cmd: CommandLong, t_s: float) -> MavResult:
        """Act on `cmd` received at `t_s`; the result its COMMAND_ACK carries."""
        kind = command_kind(cmd)
        result = self._scripted(kind, t_s)
        if result is None:
            result = self._act(kind, cmd, t_s)
        self.commands.append(ReceivedCommand(t_s, kind, result))
        return result

    def _scripted(self, kind: str, t_s: float) -> MavResult | None:
        for refusal in self.refusals:
            if refusal.kind == kind and t_s >= refusal.from_s and (refusal.times is None or refusal.times > 0):
                if refusal.times is not None:
                    refusal.times -= 1
                return refusal.result
        return None

    def _streaming(self, t_s: float) -> bool:
        return self._setpoint_rx_s is not None and t_s - self._setpoint_rx_s <= self.params.get("COM_OF_LOSS_T", 1.0)

    def _act(self, kind: str, cmd: CommandLong, t_s: float) -> MavResult:
        if kind == "arm":
            if not self.prearm_ok or (self.mode == OFFBOARD and not self._streaming(t_s)):
                return MavResult.DENIED
            self.armed = True
        elif kind == "disarm":
            if self.in_air and cmd.params[1] != FORCE_DISARM_MAGIC:
                return MavResult.DENIED
            self.armed = False
        elif kind == "offboard":
            if not self._streaming(t_s):
                return MavResult.DENIED  # PX4: no setpoint within COM_OF_LOSS_T
            self.set_mode(OFFBOARD, t_s)
        elif kind in ("hold", "mode land", "return"):
            self.set_mode({"hold": HOLD, "mode land": LAND, "return": RTL}[kind], t_s)
        elif kind == "land":
            self.set_mode(LAND, t_s)
        elif kind == "takeoff":
            if not self.armed:
                return MavResult.DENIED
            self.takeoff_alt_amsl_m = float(cmd.params[6])
            self.set_mode(TAKEOFF, t_s)
        elif kind in ("set_message_interval", "request_message"):
            pass
        else:
            return MavResult.UNSUPPORTED
        return MavResult.ACCEPTED


# --- the link ----------------------------------------------------------------------------------
@dataclass
class SentCommand:
    """A command the controller sent on the link (arrived or not)."""

    t_s: float
    kind: str
    what: str | None
    checked: bool
    result: str | None = None
    """The ack's result name, "timeout", or None (sent without waiting)."""


@dataclass
class StreamChange:
    """The controller changed the streamed setpoint: None stops the stream."""

    t_s: float
    vel_ned_m_s: tuple[float, float, float] | None
    expires_s: float | None


class FakeLink:
    """What `SwarmFlight` calls on a `bridge.mavlink.link.VehicleLink`, backed by a `FakeVehicle`."""

    def __init__(
        self,
        name: str,
        url: str,
        *,
        system_id: int,
        vehicle: FakeVehicle | None,
        clock: FakeClock,
        component_id: int = 1,
    ) -> None:
        self.name = name
        self.url = url
        self.system_id = system_id
        self.component_id = component_id
        self.vehicle = vehicle
        self.clock = clock
        self.stats = LinkStats()
        self.accept_any_system = False
        self.shared = None  # an endpoint of its own
        self.opened = False
        self.closed = False
        self.sent_commands: list[SentCommand] = []
        self.stream_changes: list[StreamChange] = []
        self._lock = threading.RLock()
        self._latest: dict[str, Stamped[Any]] = {}
        self._last_rx_s: float | None = None
        self._slot = StreamSlot(logging.getLogger(f"fake-link.{name}"))
        self._listeners: list[Callable[..., None]] = []
        self._statustexts: list[Stamped[str]] = []
        self._timesync_sent = 0

    # --- lifecycle ---------------------------------------------------------------------------
    def open(self) -> FakeLink:
        self.opened = True
        return self

    def close(self) -> None:
        self.closed = True

    def prioritise_traffic(self, addresses: frozenset[int]) -> None:
        """As `VehicleLink.prioritise_traffic` (a fake link sheds nothing)."""

    def add_traffic_listener(self, listener: Callable[..., None]) -> None:
        self._listeners.append(listener)

    # --- the vehicle's side, advanced lazily to the clock ------------------------------------
    def _advance(self) -> float:
        """Tick the vehicle up to now (under the lock); returns now."""
        now_s = self.clock()
        v = self.vehicle
        if v is None:
            return now_s
        last = int(math.floor((now_s - v.t0_s) * PHYSICS_HZ + 1e-6))
        for k in range(v.tick + 1, last + 1):
            t_s = v.t0_s + k / PHYSICS_HZ
            v.step(t_s, self._slot.entry)
            v.tick = k
            if v.talks(t_s):
                for key, hz in TELEMETRY_HZ.items():
                    if k % (PHYSICS_HZ // hz) == 0:
                        self._receive(key, v.telemetry(key, t_s), t_s)
        return now_s

    def _receive(self, key: str, value: Any, t_s: float) -> None:
        self._latest[key] = Stamped(value, t_s)
        self._last_rx_s = t_s
        self.stats.received += 1
        assert self.stats.received_by_type is not None
        self.stats.received_by_type[key] += 1
        if key == "heartbeat":
            self.stats.heartbeats_received += 1

    # --- receiving ---------------------------------------------------------------------------
    def latest(self, key: str) -> Stamped[Any] | None:
        with self._lock:
            self._advance()
            return self._latest.get(key)

    def link_age_s(self) -> float | None:
        with self._lock:
            now_s = self._advance()
            return None if self._last_rx_s is None else max(0.0, now_s - self._last_rx_s)

    def sequence_lost(self) -> int:
        return 0

    def second_sender(self) -> str | None:
        return None  # one fake vehicle per link

    def statustexts(self, *, since_s: float | None = None) -> list[str]:
        with self._lock:
            return [s.value for s in self._statustexts if since_s is None or s.received_s >= since_s]

    def wait_until(self, predicate: Callable[[], bool], *, what: str, timeout_s: float) -> None:
        deadline_s = self.clock() + timeout_s
        while not predicate():
            if self.clock() >= deadline_s:
                raise LinkTimeoutError(f"{what} on {self.name}", timeout_s)
            self.clock.sleep(min(WAIT_POLL_S, max(0.0, deadline_s - self.clock())))

    def wait_for(self, key: str, *, timeout_s: float, newer_than_s: float | None = None) -> Stamped[Any]:
        def there() -> bool:
            got = self.latest(key)
            return got is not None and (newer_than_s is None or got.received_s > newer_than_s)

        try:
            self.wait_until(there, what=key, timeout_s=timeout_s)
        except LinkTimeoutError:
            raise LinkTimeoutError(f"{key} from {self.name} ({self.url})", timeout_s) from None
        got = self.latest(key)
        assert got is not None
        return got

    def send_timesync(self) -> None:
        self.stats.timesync_sent += 1

    def latency_s(self, *, window_s: float = 10.0) -> float | None:
        return None  # no TIMESYNC answers: latency unmeasured

    # --- sending -----------------------------------------------------------------------------
    def _deliver(self, now_s: float) -> bool:
        """What is sent now reaches the vehicle."""
        return self.vehicle is not None and self.vehicle.hears(now_s)

    def send_heartbeat(self) -> None:
        self.stats.sent += 1

    def send_setpoint(self, setpoint: PositionTargetLocalNed) -> None:
        now_s = self.clock()
        self.stats.sent += 1
        self.stats.setpoints_sent += 1
        if self.stats.first_setpoint_s is None:
            self.stats.first_setpoint_s = now_s
        self.stats.last_setpoint_s = now_s

    def set_stream_setpoint(
        self,
        setpoint: PositionTargetLocalNed | None,
        *,
        expires_s: float | None = None,
        hold: Callable[[], PositionTargetLocalNed] | None = None,
        telemetry_s: float | None = None,
        step_s: float | None = None,
    ) -> None:
        with self._lock:
            now_s = self._advance()  # the old setpoint flew until now
            self._slot.set(setpoint, expires_s=expires_s, hold=hold, telemetry_s=telemetry_s, step_s=step_s)
            entry = self._slot.entry
            self.stream_changes.append(
                StreamChange(now_s, None, None)
                if entry is None
                else StreamChange(now_s, (entry.setpoint.vx, entry.setpoint.vy, entry.setpoint.vz), entry.expires_s)
            )

    @property
    def stream_setpoint(self) -> PositionTargetLocalNed | None:
        entry = self._slot.entry
        return None if entry is None else entry.setpoint

    @property
    def stream_expires_s(self) -> float | None:
        entry = self._slot.entry
        return None if entry is None else entry.expires_s

    @property
    def stream_latency(self) -> SetpointLatency:
        return self._slot.latency

    def setpoint_for_period(self, now_s: float) -> PositionTargetLocalNed | None:
        """As the real link's (the streamer thread calls it; the same `StreamSlot`); the vehicle
        reads the stream itself."""
        setpoint, expired = self._slot.for_period(now_s)
        if expired:
            self.stats.setpoints_expired += 1
        return setpoint

    def send_command_long(self, cmd: CommandLong, *, confirmation: int = 0) -> None:
        with self._lock:
            now_s = self._advance()
            self.stats.sent += 1
            self.stats.commands_sent += 1
            if self._deliver(now_s):
                assert self.vehicle is not None
                self.vehicle.answer(cmd, now_s)
            self.sent_commands.append(SentCommand(now_s, command_kind(cmd), None, checked=False))

    def command(
        self, cmd: CommandLong, *, timeout_s: float = 1.0, retries: int = 3, what: str | None = None
    ) -> CommandAck:
        """Send `cmd`; the ack when the vehicle's downlink carries it back, else every attempt's
        timeout passes on the fake clock and LinkTimeoutError is raised, as the real link does."""
        label = what or cmd.command.name
        record = SentCommand(self.clock(), command_kind(cmd), what, checked=True)
        self.sent_commands.append(record)
        for attempt in range(retries + 1):
            if attempt:
                self.stats.command_retries += 1
            with self._lock:
                now_s = self._advance()
                self.stats.sent += 1
                self.stats.commands_sent += 1
                result = self.vehicle.answer(cmd, now_s) if self._deliver(now_s) and self.vehicle else None
                if result is not None and self.vehicle is not None and self.vehicle.talks(now_s):
                    record.result = result.name
                    return CommandAck(command=int(cmd.command), result=int(result))
            self.clock.sleep(timeout_s)
        record.result = "timeout"
        raise LinkTimeoutError(f"COMMAND_ACK of {label} from {self.name}", timeout_s * (retries + 1))

    def command_checked(
        self, cmd: CommandLong, *, timeout_s: float = 1.0, retries: int = 3, what: str | None = None
    ) -> CommandAck:
        ack = self.command(cmd, timeout_s=timeout_s, retries=retries, what=what)
        for _ in range(retries):
            if ack.result != MavResult.TEMPORARILY_REJECTED:
                break
            self.stats.command_retries += 1
            self.clock.sleep(0.3)  # the real link's TEMPORARY_REJECTION_WAIT_S
            ack = self.command(cmd, timeout_s=timeout_s, retries=retries, what=what)
        if ack.result != MavResult.ACCEPTED:
            self.stats.commands_rejected += 1
            raise CommandRejectedError(self.name, what or cmd.command.name, ack.result_name)
        return ack

    def param_set(
        self, name: str, value: float, *, param_type: codecs.MavParamType, timeout_s: float = 1.0, retries: int = 3
    ) -> float:
        for attempt in range(retries + 1):
            if attempt:
                self.stats.command_retries += 1
            with self._lock:
                now_s = self._advance()
                self.stats.sent += 1
                v = self.vehicle
                if v is not None and v.hears(now_s):
                    v.params[name] = float(int(value)) if param_type == codecs.MavParamType.INT32 else float(value)
                    if v.talks(now_s):
                        return v.params[name]
            self.clock.sleep(timeout_s)
        raise LinkTimeoutError(f"PARAM_VALUE of {name} from {self.name}", timeout_s * (retries + 1))

    def param_get(self, name: str, *, timeout_s: float = 1.0, retries: int = 3) -> float:
        with self._lock:
            now_s = self._advance()
            v = self.vehicle
            if v is not None and v.talks(now_s) and name in v.params:
                return v.params[name]
        self.clock.sleep(timeout_s * (retries + 1))
        raise LinkTimeoutError(f"PARAM_VALUE of {name} from {self.name}", timeout_s * (retries + 1))

    # --- for the tests -----------------------------------------------------------------------
    def commands_of(self, kind: str) -> list[SentCommand]:
        return [c for c in self.sent_commands if c.kind == kind]


@dataclass
class FakeFleet:
    """`SwarmFlight`'s `link_factory`: one `FakeVehicle` and `FakeLink` per own vehicle, by system id."""

    clock: FakeClock
    vehicles: dict[int, FakeVehicle] = field(default_factory=dict)
    links: dict[str, FakeLink] = field(default_factory=dict)
    """Every link made, by name."""

    @classmethod
    def for_mission(
        cls, mission: Any, clock: FakeClock, *, starts_enu_m: dict[str, Iterable[float]], response_s: float = 0.2
    ) -> FakeFleet:
        """A vehicle for each own vehicle of `mission` (a `SwarmMission`), parked at its start."""
        fleet = cls(clock)
        for target in mission.own_vehicles:
            fleet.vehicles[target.system_id] = FakeVehicle(
                target.system_id,
                home_enu_m=starts_enu_m[target.name],
                frame=mission.frame,
                clock=clock,
                response_s=response_s,
            )
        return fleet

    def __call__(self, name: str, url: str, *, system_id: int, clock: Callable[[], float], **_: Any) -> FakeLink:
        """Called as `VehicleLink(name, url, system_id=..., clock=..., tlog_path=..., signing=...)`."""
        assert clock is self.clock, "the flight must run on the fleet's FakeClock"
        link = FakeLink(name, url, system_id=system_id, vehicle=self.vehicles.get(system_id), clock=self.clock)
        self.links[name] = link
        return link

    def vehicle(self, link_name: str) -> FakeVehicle:
        v = self.links[link_name].vehicle
        assert v is not None
        return v
