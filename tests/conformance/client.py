"""The conformance suite's one MAVLink client (pymavlink), the same for both backends.

A `Client` listens where the vehicle sends (`udpin:127.0.0.1:PORT`), keeps every message it
receives with its arrival time (a reader thread), answers commands with their COMMAND_ACK, and
streams velocity setpoints from a thread of its own at `SETPOINT_RATE_HZ`, as an offboard planner
does. Nothing here knows which autopilot is on the other end.
"""

from __future__ import annotations

import bisect
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

#: Our system id (a companion computer's, as MAVSDK and the bridge use a GCS-like one).
CLIENT_SYSTEM_ID = 245
#: Velocity-only SET_POSITION_TARGET_LOCAL_NED, yaw and yaw rate ignored (the bridge's mask).
VELOCITY_ONLY_MASK = 0x0DC7
SETPOINT_RATE_HZ = 20.0
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED


@dataclass(frozen=True)
class Received:
    """One inbound message and when it arrived (time.monotonic(), s)."""

    t_s: float
    msg: object


def mode_name(custom_mode: int) -> str:
    """PX4's display name of HEARTBEAT.custom_mode ('OFFBOARD', 'AUTO.LOITER', ...)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    mains = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
    subs = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET", 9: "PRECLAND"}
    name = mains.get(main, f"MAIN{main}")
    return f"AUTO.{subs.get(sub, sub)}" if main == 4 else name


class Client:
    """A pymavlink client of one vehicle (see the module docstring)."""

    def __init__(self, port: int, system_id: int) -> None:
        self.port = port
        self.system_id = system_id
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=CLIENT_SYSTEM_ID,
            source_component=mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER,
            dialect="common",
        )
        self.conn.mav.robust_parsing = True
        self._lock = threading.Lock()
        self._by_type: dict[str, list[Received]] = {}
        self._times_by_type: dict[str, list[float]] = {}
        self._stop = threading.Event()
        self._sp_vel_ned_m_s: tuple[float, float, float] | None = None
        self._poll_heartbeat = False
        self.last_setpoint_s: float | None = None
        self._reader = threading.Thread(target=self._read, daemon=True, name=f"conf-read-{port}")
        self._streamer = threading.Thread(target=self._stream, daemon=True, name=f"conf-sp-{port}")
        self._reader.start()
        self._streamer.start()

    def close(self) -> None:
        self._stop.set()
        self._reader.join(timeout=2.0)
        self._streamer.join(timeout=2.0)
        self.conn.close()

    # --- inbound ------------------------------------------------------------------------------
    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, struct.error, ValueError):
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            kind = msg.get_type()
            now_s = time.monotonic()
            with self._lock:
                self._by_type.setdefault(kind, []).append(Received(now_s, msg))
                self._times_by_type.setdefault(kind, []).append(now_s)

    def messages(self, kind: str, *, since_s: float = -math.inf, from_vehicle: bool = True) -> list[Received]:
        """Every received message of `kind` that arrived after `since_s`."""
        with self._lock:
            times = self._times_by_type.get(kind, [])
            start = 0 if since_s == -math.inf else bisect.bisect_left(times, since_s)
            log = self._by_type.get(kind, [])[start:]
        return [r for r in log if not from_vehicle or r.msg.get_srcSystem() == self.system_id]

    def wait_for(
        self,
        kind: str,
        timeout_s: float,
        predicate: Callable[[object], bool] = lambda m: True,
        *,
        since_s: float | None = None,
        from_vehicle: bool = True,
    ) -> Received | None:
        since = time.monotonic() if since_s is None else since_s
        end = time.monotonic() + timeout_s
        while True:
            for r in self.messages(kind, since_s=since, from_vehicle=from_vehicle):
                if predicate(r.msg):
                    return r
            if time.monotonic() > end:
                return None
            time.sleep(0.02)

    def mode(self) -> str | None:
        hbs = self.messages("HEARTBEAT", since_s=time.monotonic() - 3.0)
        hbs = [h for h in hbs if h.msg.get_srcComponent() == 1]
        return mode_name(hbs[-1].msg.custom_mode) if hbs else None

    def armed(self) -> bool | None:
        hbs = [h for h in self.messages("HEARTBEAT", since_s=time.monotonic() - 3.0) if h.msg.get_srcComponent() == 1]
        return bool(hbs[-1].msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED) if hbs else None

    def wait_heartbeat(self, timeout_s: float = 30.0) -> None:
        if self.wait_for("HEARTBEAT", timeout_s, lambda m: m.get_srcComponent() == 1, since_s=-math.inf) is None:
            raise AssertionError(f"no heartbeat from system {self.system_id} on port {self.port}")

    def statustexts(self, since_s: float) -> list[str]:
        return [r.msg.text for r in self.messages("STATUSTEXT", since_s=since_s)]

    # --- commands -----------------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout_s: float = 3.0, retries: int = 3) -> int | None:
        """COMMAND_LONG until its COMMAND_ACK arrives; the result, or None after the retries."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            sent_s = time.monotonic()
            self.conn.mav.command_long_send(self.system_id, 1, command, attempt, *p)
            ack = self.wait_for("COMMAND_ACK", timeout_s / retries, lambda m: m.command == command, since_s=sent_s)
            if ack is not None:
                return int(ack.msg.result)
        return None

    def set_mode(self, main: int, sub: int = 0) -> int | None:
        return self.command(
            mavlink2.MAV_CMD_DO_SET_MODE, float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)
        )

    def arm(self, arm: bool = True) -> int | None:
        return self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def wait_mode(self, name: str, timeout_s: float) -> float | None:
        """Seconds until the heartbeat shows mode `name` (None on timeout)."""
        t0 = time.monotonic()
        r = self.wait_for(
            "HEARTBEAT",
            timeout_s,
            lambda m: m.get_srcComponent() == 1 and mode_name(m.custom_mode) == name,
            since_s=t0 - 0.01,
        )
        return None if r is None else r.t_s - t0

    # --- setpoints ----------------------------------------------------------------------------
    def send_velocity(self, vn: float, ve: float, vd: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0,
            self.system_id,
            1,
            mavlink2.MAV_FRAME_LOCAL_NED,
            VELOCITY_ONLY_MASK,
            0.0,
            0.0,
            0.0,
            vn,
            ve,
            vd,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        self.last_setpoint_s = time.monotonic()

    def stream_velocity(self, vel_ned_m_s: tuple[float, float, float] | None) -> None:
        """Stream this velocity setpoint from now on (None: stop streaming)."""
        with self._lock:
            self._sp_vel_ned_m_s = vel_ned_m_s
        if vel_ned_m_s is not None:
            self.send_velocity(*vel_ned_m_s)

    def _stream(self) -> None:
        period = 1.0 / SETPOINT_RATE_HZ
        tick = 0
        while not self._stop.wait(period):
            tick += 1
            with self._lock:
                vel = self._sp_vel_ned_m_s
                poll = self._poll_heartbeat
            if vel is not None:
                self.send_velocity(*vel)
            if poll and tick % 2 == 0:
                # PX4 refuses a faster HEARTBEAT stream (MAV_RESULT_FAILED) but answers
                # MAV_CMD_REQUEST_MESSAGE: 10 Hz heartbeats while a mode change is timed.
                self.conn.mav.command_long_send(
                    self.system_id,
                    1,
                    mavlink2.MAV_CMD_REQUEST_MESSAGE,
                    0,
                    float(mavlink2.MAVLINK_MSG_ID_HEARTBEAT),
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )

    def poll_heartbeats(self, on: bool) -> None:
        """Ask for a HEARTBEAT every 0.1 s (on) or stop asking."""
        with self._lock:
            self._poll_heartbeat = on

    def modes_seen(self, t0_s: float, t1_s: float) -> list[str]:
        """Distinct modes in heartbeat order between t0_s and t1_s."""
        out: list[str] = []
        for r in self.messages("HEARTBEAT", since_s=t0_s):
            if r.t_s <= t1_s and r.msg.get_srcComponent() == 1:
                name = mode_name(r.msg.custom_mode)
                if not out or out[-1] != name:
                    out.append(name)
        return out

    # --- parameters ---------------------------------------------------------------------------
    def param_read(self, name: str, timeout_s: float = 2.0) -> object | None:
        for _ in range(2):
            sent = time.monotonic()
            self.conn.mav.param_request_read_send(self.system_id, 1, name.encode("ascii"), -1)
            r = self.wait_for("PARAM_VALUE", timeout_s / 2, lambda m: _pname(m.param_id) == name, since_s=sent)
            if r is not None:
                return r.msg
        return None

    def param_set(self, name: str, value: float, param_type: int, timeout_s: float = 2.0) -> object | None:
        wire = value
        if param_type == mavlink2.MAV_PARAM_TYPE_INT32:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]

        def echoes(m: object) -> bool:
            # The echo of this set, not a late PARAM_VALUE of the value before (PX4 also sends a
            # changed parameter again on its own): the value must be the one set.
            return _pname(m.param_id) == name and math.isclose(param_number(m), value, rel_tol=1e-6, abs_tol=1e-6)

        for _ in range(3):
            sent = time.monotonic()
            self.conn.mav.param_set_send(self.system_id, 1, name.encode("ascii"), wire, param_type)
            r = self.wait_for("PARAM_VALUE", timeout_s / 3, echoes, since_s=sent)
            if r is not None:
                return r.msg
        return None


def param_number(msg: object) -> float:
    """A PARAM_VALUE's value, INT32 decoded from PX4's byte-wise encoding."""
    if msg.param_type == mavlink2.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return float(msg.param_value)


def _pname(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.rstrip("\x00")
