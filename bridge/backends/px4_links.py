"""The links the PX4 backend holds to each instance besides the planner's: PX4 SITL's UDP port
layout, the ground truth and the ADS-B receivers. `bridge.backends.px4.Px4Fleet` starts both.

Two helpers stand in for hardware a real vehicle carries:

- `TruthMonitor` reads each instance's SIH display link (UDP 19410+I: ``HIL_STATE_QUATERNION``
  at 25 Hz from PX4's ground-truth topics, and heartbeats) and writes the ground-truth CSV in
  the built-in simulator's columns, so every report is computed from true positions. It also
  decides readiness: heartbeat, a 3-D GPS fix and a home position, asked for on that link.
- `TrafficSource` is each aircraft's ADS-B receiver: it sends every instance an
  ``ADSB_VEHICLE`` of every other vehicle within range, each with its own ICAO address and the
  position its own autopilot estimates (GLOBAL_POSITION_INT read on the display link: what a
  transponder broadcasts is the aircraft's navigation solution, not the truth), to the instance's payload link (UDP 14280+I). PX4 takes it as a
  transponder report and relays it on every link under its own system id, which is how the
  planners hear the other swarms. Nothing is ever sent to an instance's offboard port: PX4
  answers whoever spoke to that port last, so a second sender would steal the planner's link.
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from bridge.procs import BackgroundWorker
from bridge.autopilots.px4 import decode_custom_mode
from bridge.backends.common import (
    ARMED_FLAG,
    E7,
    GROUND_TRUTH_RATE_HZ,
    TRUTH_MAX_AGE_S,
    TrafficPeers,
    TrafficSettings,
    TruthCsv,
    TruthRow,
    TruthSample,
    adsb_message,
    dist_sq_m2,
    heard_vehicles,
    heartbeats_disarmed,
)
from bridge.errors import ConfigError

if TYPE_CHECKING:
    from bridge.backends.px4 import Px4VehicleSpec

LOG = logging.getLogger(__name__)

#: PX4's SITL port conventions for instance I (etc/init.d-posix/px4-rc.mavlink).
OFFBOARD_LOCAL_BASE = 14580
GCS_LOCAL_BASE = 18570
SIH_DISPLAY_LOCAL_BASE = 19450
SIH_DISPLAY_REMOTE_BASE = 19410
PAYLOAD_LOCAL_BASE = 14280
PAYLOAD_REMOTE_BASE = 14030
GIMBAL_LOCAL_BASE = 13030
GIMBAL_REMOTE_BASE = 13280
#: Rate at which each instance's own navigation solution is read for its transponder, Hz.
ESTIMATE_RATE_HZ = 10.0
#: The ground truth asks each instance for a HEARTBEAT this often (MAV_CMD_REQUEST_MESSAGE; PX4
#: refuses a faster HEARTBEAT stream): its mode and armed state otherwise reach the truth only
#: with PX4's 1 Hz heartbeat, half a second late on average, and a fault campaign timing a mode
#: change on PX4 against `sitl/` (whose truth is exact) measured that latency, not PX4's.
HEARTBEAT_POLL_HZ = 10.0


# --- ground truth -----------------------------------------------------------------------------
@dataclass
class _Watched:
    spec: Px4VehicleSpec
    sock: socket.socket
    parser: mavlink2.MAVLink
    truth: TruthSample | None = None
    estimate: TruthSample | None = None
    """The vehicle's own navigation solution (GLOBAL_POSITION_INT), what its transponder sends."""
    heartbeat: Any = None
    """The instance's latest HEARTBEAT (a pymavlink message), None before the first."""
    gps_fix: int = 0
    home: bool = False
    last_request_s: float = -math.inf
    last_heartbeat_poll_s: float = -math.inf


class TruthMonitor(BackgroundWorker):
    """Ground truth and readiness of every instance, from its SIH display link (a thread)."""

    #: Our system id on the display links (they are not forwarded anywhere).
    SYSTEM_ID = 250

    def __init__(self, vehicles: Sequence[Px4VehicleSpec], *, truth_csv: Path | None) -> None:
        super().__init__()
        self.vehicles = tuple(vehicles)
        self.truth_csv = truth_csv
        self._lock = threading.Lock()
        self._watched: list[_Watched] = []
        self.t0_s = time.monotonic()
        """The monotonic time the CSV's ``time_s`` counts from."""

    def start(self) -> TruthMonitor:
        """Bind every display port and start reading."""
        for spec in self.vehicles:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind(("127.0.0.1", spec.display_port))
            except OSError as exc:
                sock.close()
                self.stop()
                raise ConfigError(
                    f"vehicles ({spec.name})",
                    f"UDP port {spec.display_port} (PX4's SIH display link of instance "
                    f"{spec.instance}) is taken: {exc}",
                ) from exc
            sock.setblocking(False)
            parser = mavlink2.MAVLink(None, srcSystem=self.SYSTEM_ID, srcComponent=1)
            parser.robust_parsing = True
            self._watched.append(_Watched(spec=spec, sock=sock, parser=parser))
        self._start_thread("px4-truth")
        return self

    def stop(self) -> None:
        """Stop reading and close the sockets and the CSV."""
        self._stop_thread()
        for w in self._watched:
            w.sock.close()

    def not_ready(self) -> list[str]:
        """Instances still waiting for a heartbeat, a 3-D fix or home, with what is missing."""
        out = []
        with self._lock:
            for w in self._watched:
                missing = [
                    what
                    for what, ok in (
                        ("heartbeat", w.heartbeat is not None),
                        ("GPS fix", w.gps_fix >= 3),
                        ("home", w.home),
                        ("ground truth", w.truth is not None),
                    )
                    if not ok
                ]
                if missing:
                    out.append(f"{w.spec.name} (instance {w.spec.instance}): no {', '.join(missing)}")
        return out

    def all_disarmed(self) -> bool:
        """True when every instance's latest heartbeat shows it disarmed (the demo records until
        then: PX4's armed state reaches the ground truth only through its heartbeats)."""
        with self._lock:
            return heartbeats_disarmed(w.heartbeat for w in self._watched)

    def latest(self) -> dict[str, TruthSample]:
        """Each vehicle's latest truth sample (by name), for samples younger than TRUTH_MAX_AGE_S."""
        now_s = time.monotonic()
        with self._lock:
            return {
                w.spec.name: w.truth
                for w in self._watched
                if w.truth is not None and now_s - w.truth.received_s <= TRUTH_MAX_AGE_S
            }

    def latest_estimates(self) -> dict[str, TruthSample]:
        """Each vehicle's latest own navigation solution (GLOBAL_POSITION_INT), by name, if fresh."""
        now_s = time.monotonic()
        with self._lock:
            return {
                w.spec.name: w.estimate
                for w in self._watched
                if w.estimate is not None and now_s - w.estimate.received_s <= TRUTH_MAX_AGE_S
            }

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for w in self._watched:
            sel.register(w.sock, selectors.EVENT_READ, w)
        csv_out = TruthCsv(self.truth_csv)
        try:
            csv_out.open()
            next_row_s = time.monotonic()
            while not self._stop.is_set():
                for key, _ in sel.select(timeout=0.02):
                    self._read(key.data)
                now_s = time.monotonic()
                self._request_missing(now_s)
                self._poll_heartbeats(now_s)
                if csv_out.enabled and now_s >= next_row_s:
                    self._write_rows(csv_out, now_s)
                    next_row_s += 1.0 / GROUND_TRUTH_RATE_HZ
                    if now_s - next_row_s > 1.0:
                        next_row_s = now_s  # starved: do not write a burst of identical rows
                    csv_out.maybe_flush(now_s)
        except Exception:  # a truth bug must be seen, but never kill the flight
            LOG.exception("PX4 ground-truth monitor failed")
        finally:
            sel.close()
            csv_out.close()

    def _read(self, w: _Watched) -> None:
        while True:
            try:
                data = w.sock.recv(65535)
            except (BlockingIOError, OSError):
                return
            try:
                messages = w.parser.parse_buffer(data) or []
            except Exception:  # a damaged datagram is dropped
                continue
            now_s = time.monotonic()
            with self._lock:
                for msg in messages:
                    kind = msg.get_type()
                    if kind == "HIL_STATE_QUATERNION":
                        w.truth = TruthSample(
                            received_s=now_s,
                            lat_deg=msg.lat / E7,
                            lon_deg=msg.lon / E7,
                            alt_amsl_m=msg.alt / 1000.0,
                            vel_ned_m_s=(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
                        )
                    elif kind == "GLOBAL_POSITION_INT":
                        w.estimate = TruthSample(
                            received_s=now_s,
                            lat_deg=msg.lat / E7,
                            lon_deg=msg.lon / E7,
                            alt_amsl_m=msg.alt / 1000.0,
                            vel_ned_m_s=(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
                        )
                    elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                        w.heartbeat = msg
                    elif kind == "GPS_RAW_INT":
                        w.gps_fix = int(msg.fix_type)
                    elif kind == "HOME_POSITION":
                        w.home = True

    def _request_missing(self, now_s: float) -> None:
        """Ask each instance for GPS and home on its display link until both arrived."""
        for w in self._watched:
            estimate_fresh = w.estimate is not None and now_s - w.estimate.received_s < 1.0
            if (w.gps_fix >= 3 and w.home and estimate_fresh) or now_s - w.last_request_s < 1.0 or w.heartbeat is None:
                continue
            w.last_request_s = now_s
            sid = w.spec.system_id
            for msg in (
                mavlink2.MAVLink_command_long_message(
                    sid,
                    1,
                    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                    1e6 / ESTIMATE_RATE_HZ,
                    0,
                    0,
                    0,
                    0,
                    0,
                ),
                mavlink2.MAVLink_command_long_message(
                    sid,
                    1,
                    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
                    1e6,
                    0,
                    0,
                    0,
                    0,
                    0,
                ),
                mavlink2.MAVLink_command_long_message(
                    sid, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, mavlink2.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0
                ),
            ):
                try:
                    w.sock.sendto(msg.pack(w.parser), ("127.0.0.1", SIH_DISPLAY_LOCAL_BASE + w.spec.instance))
                except OSError:
                    pass

    def _poll_heartbeats(self, now_s: float) -> None:
        for w in self._watched:
            if w.heartbeat is None or now_s - w.last_heartbeat_poll_s < 1.0 / HEARTBEAT_POLL_HZ:
                continue
            w.last_heartbeat_poll_s = now_s
            msg = mavlink2.MAVLink_command_long_message(
                w.spec.system_id,
                1,
                mavlink2.MAV_CMD_REQUEST_MESSAGE,
                0,
                mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
                0,
                0,
                0,
                0,
                0,
                0,
            )
            try:
                w.sock.sendto(msg.pack(w.parser), ("127.0.0.1", SIH_DISPLAY_LOCAL_BASE + w.spec.instance))
            except OSError:
                pass

    def _write_rows(self, csv_out: TruthCsv, now_s: float) -> None:
        csv_out.rows(now_s - self.t0_s, self.truth_rows(now_s))

    def truth_rows(self, now_s: float) -> list[TruthRow]:
        """Every instance's ground-truth row now (instances without a fresh sample left out)."""
        rows = []
        with self._lock:
            for w in self._watched:
                tr = w.truth
                if tr is None or now_s - tr.received_s > TRUTH_MAX_AGE_S:
                    continue
                mode, armed = "UNKNOWN", False
                if w.heartbeat is not None:
                    mode = decode_custom_mode(int(w.heartbeat.custom_mode)).name
                    armed = bool(w.heartbeat.base_mode & ARMED_FLAG)
                rows.append(
                    TruthRow(
                        w.spec.system_id,
                        tr,
                        mode,
                        armed,
                        (w.spec.home_lat_deg, w.spec.home_lon_deg, w.spec.home_alt_amsl_m),
                    )
                )
        return rows


# --- traffic ----------------------------------------------------------------------------------
class TrafficSource(BackgroundWorker):
    """Each aircraft's ADS-B receiver: reports of the others, sent to its payload link (a thread)."""

    def __init__(
        self,
        vehicles: Sequence[Px4VehicleSpec],
        monitor: TruthMonitor,
        settings: TrafficSettings,
        *,
        system_id: int | None = None,
        peers: Sequence[TrafficPeers] = (),
    ) -> None:
        super().__init__()
        self.vehicles = tuple(vehicles)
        self.monitor = monitor
        self.settings = settings
        self.peers = tuple(peers)
        """Other fleets' vehicles the receivers hear too (a mixed mission)."""
        used = {v.system_id for v in vehicles} | {v.system_id for p in self.peers for v in p.vehicles}
        # The receivers' own id: never one of the vehicles' (PX4 forwards what its payload link hears).
        self.system_id = system_id or next(
            i for i in range(254, 0, -1) if i not in used and i != TruthMonitor.SYSTEM_ID
        )
        self.sent = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.setblocking(False)
        self._packer = mavlink2.MAVLink(None, srcSystem=self.system_id, srcComponent=mavlink2.MAV_COMP_ID_ADSB)

    def start(self) -> TrafficSource:
        """Start sending."""
        self._start_thread("px4-traffic")
        return self

    def stop(self) -> None:
        """Stop sending and close the socket."""
        self._stop_thread()
        self._sock.close()

    def _run(self) -> None:
        period_s = 1.0 / self.settings.rate_hz
        range_sq = self.settings.range_m**2
        next_s = time.monotonic()
        while not self._stop.wait(max(0.0, next_s - time.monotonic())):
            next_s += period_s
            if next_s < time.monotonic() - 1.0:
                next_s = time.monotonic()
            try:
                self._drain()
                # A transponder broadcasts its aircraft's own navigation solution (GNSS/EKF), not
                # the truth: the planners see each other as each sees itself.
                reported = self.monitor.latest_estimates()
                heard = heard_vehicles(self.vehicles, reported, self.peers)
                for receiver in self.vehicles:
                    here = reported.get(receiver.name)
                    if here is None:
                        continue  # its autopilot is silent: nobody relays for it
                    for other, there in heard:
                        if other is receiver or dist_sq_m2(here, there) > range_sq:
                            continue
                        packet = adsb_message(other, there).pack(self._packer)
                        self._sock.sendto(packet, ("127.0.0.1", PAYLOAD_LOCAL_BASE + receiver.instance))
                        self.sent += 1
            except Exception:  # logged, and the receivers go on
                LOG.exception("PX4 traffic source failed one round")

    def _drain(self) -> None:
        # PX4 answers its payload link's last sender (us) with that link's streams: drop them.
        while True:
            try:
                self._sock.recv(65535)
            except (BlockingIOError, OSError):
                return
