"""Ground truth, readiness and traffic of the ArduPilot backend, on every instance's SERIAL0.

`ArduPilotMonitor` holds one UDP socket per instance (SERIAL0 sends to it). It asks for
SIM_STATE, the simulator's own state, and writes it as ground truth in the built-in simulator's
CSV columns; judges readiness (heartbeat, 3-D GPS fix, home, EKF_STATUS_REPORT with an absolute
horizontal position and not in constant-position mode, the SYS_STATUS pre-arm bit); mirrors
everything SERIAL0 says to the GCS watch port (read-only); and is each aircraft's ADS-B
receiver, sending the other vehicles' ADSB_VEHICLE reports from the aircraft's own system id,
component MAV_COMP_ID_ADSB (signed with the mission's key when it has one).
`bridge.backends.ardupilot.ArduPilotFleet` starts it; the details are in that module's docstring.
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

from pymavlink.dialects.v20 import ardupilotmega as apm

from bridge.procs import BackgroundWorker
from bridge.autopilots.ardupilot import CopterMode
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
from bridge.errors import LinkTimeoutError
from bridge.mavlink.signing import LinkSigning, signing_timestamp

if TYPE_CHECKING:
    from bridge.backends.ardupilot import ArduPilotVehicleSpec

LOG = logging.getLogger(__name__)

#: Rate of SIM_STATE (ground truth) and GLOBAL_POSITION_INT (what the transponders broadcast), Hz.
MONITOR_RATE_HZ = 10.0
#: EKF_STATUS_REPORT.flags bits (ardupilotmega EKF_STATUS_FLAGS).
EKF_POS_HORIZ_ABS = 0x10
EKF_CONST_POS_MODE = 0x80
EKF_GPS_GLITCH = 0x8000
#: SYS_STATUS bit of ArduPilot's pre-arm checks (MAV_SYS_STATUS_PREARM_CHECK).
PREARM_CHECK_BIT = 1 << 28
#: MAVLink 2 incompat_flags bit of a signed frame.
MAVLINK2_SIGNED_FLAG = 0x01
#: Signing link id of the ADS-B receivers' reports (replay protection is per link id, system, component).
RECEIVER_LINK_ID = 7


# --- ground truth, readiness and traffic on SERIAL0 ------------------------------------------
@dataclass
class _Watched:
    spec: ArduPilotVehicleSpec
    sock: socket.socket
    parser: apm.MAVLink
    address: tuple[str, int] | None = None
    """Where the instance's SERIAL0 sends from (our replies and traffic go there)."""
    truth: TruthSample | None = None
    estimate: TruthSample | None = None
    """The vehicle's own navigation solution (GLOBAL_POSITION_INT), what its transponder sends."""
    heartbeat: Any = None
    """The instance's latest HEARTBEAT (a pymavlink message), None before the first."""
    gps_fix: int = 0
    home: bool = False
    ekf_flags: int = 0
    prearm_ok: bool = False
    last_request_s: float = -math.inf
    signed: bool = False
    """Its SERIAL0 datagrams carry a MAVLink 2 signature (a key is installed)."""


class ArduPilotMonitor(BackgroundWorker):
    """Every instance's SERIAL0: ground truth (SIM_STATE), readiness, the GCS mirror and the
    ADS-B receivers (one thread)."""

    #: Our system id on SERIAL0 (the receivers' ADS-B reports come from it too).
    SYSTEM_ID = 250

    def __init__(
        self,
        vehicles: Sequence[ArduPilotVehicleSpec],
        *,
        truth_csv: Path | None,
        gcs_port: int | None = None,
        traffic: TrafficSettings | None = TrafficSettings(),
        signing: LinkSigning | None = None,
        peers: Sequence[TrafficPeers] = (),
    ) -> None:
        super().__init__()
        self.vehicles = tuple(vehicles)
        self.signing = signing
        self.truth_csv = truth_csv
        self.gcs_port = gcs_port
        self.peers = tuple(peers)
        """Other fleets' vehicles the receivers hear too (a mixed mission)."""
        heard = len(vehicles) + sum(len(p.vehicles) for p in self.peers)
        self.traffic = traffic if traffic is not None and traffic.range_m > 0 and heard > 1 else None
        self.traffic_sent = 0
        self._lock = threading.Lock()
        self._watched: list[_Watched] = []
        self._mirror = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Each aircraft's receiver is a component of that aircraft (MAV_COMP_ID_ADSB under its
        # system id), as an ADS-B receiver wired to a real autopilot is: ArduCopter routes its
        # broadcast ADSB_VEHICLE from SERIAL0 to SERIAL1, where the planner takes it from its own
        # vehicle's system id. (ArduCopter 4.6 with ADSB_TYPE 0 keeps no traffic list of its own
        # and re-sends nothing; a report from another system id would be routed too, but the
        # planner's link refuses foreign system ids.)
        self._packers = {
            v.system_id: apm.MAVLink(None, srcSystem=v.system_id, srcComponent=apm.MAV_COMP_ID_ADSB)
            for v in self.vehicles
        }
        if signing is not None:
            # A receiver wired into a signed vehicle signs with its key: ArduCopter routes a
            # packet as it came, and the planner's link refuses unsigned ones.
            for packer in self._packers.values():
                packer.signing.secret_key = signing.key.secret
                packer.signing.link_id = RECEIVER_LINK_ID
                packer.signing.timestamp = signing_timestamp()
                packer.signing.sign_outgoing = True
        self.t0_s = time.monotonic()
        """The monotonic time the CSV's ``time_s`` counts from."""

    def start(self) -> ArduPilotMonitor:
        """Bind one socket per instance and start reading."""
        for spec in self.vehicles:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
            parser = apm.MAVLink(None, srcSystem=self.SYSTEM_ID, srcComponent=1)
            parser.robust_parsing = True
            self._watched.append(_Watched(spec=spec, sock=sock, parser=parser))
        self._start_thread("ardupilot-monitor")
        return self

    def stop(self) -> None:
        """Stop reading and close the sockets and the CSV."""
        self._stop_thread()
        for w in self._watched:
            w.sock.close()
        self._mirror.close()

    def install_signing_key(self, *, timeout_s: float) -> None:
        """SETUP_SIGNING on every instance's SERIAL0 (they are disarmed: ArduCopter accepts it then,
        stores the key in its eeprom.bin and signs everything from then on, on every link), repeated
        each second until each one's datagrams come signed; LinkTimeoutError naming those that do not.
        The key travels only in this datagram to the instance; it is never logged."""
        assert self.signing is not None
        secret = list(self.signing.key.secret)
        deadline_s = time.monotonic() + timeout_s
        while True:
            with self._lock:
                waiting = [w for w in self._watched if not w.signed]
            if not waiting:
                LOG.info(
                    "ArduPilot: signing key %s installed on %d instances",
                    self.signing.key.fingerprint,
                    len(self._watched),
                )
                return
            if time.monotonic() > deadline_s:
                raise LinkTimeoutError(
                    "signed traffic after SETUP_SIGNING from ArduCopter " + ", ".join(w.spec.name for w in waiting),
                    timeout_s,
                )
            for w in waiting:
                if w.address is None:
                    continue
                msg = apm.MAVLink_setup_signing_message(w.spec.system_id, 1, secret, signing_timestamp())
                try:
                    w.sock.sendto(msg.pack(w.parser), w.address)
                except OSError:
                    pass
            time.sleep(1.0)

    def all_disarmed(self) -> bool:
        """True when every instance's latest heartbeat shows it disarmed."""
        with self._lock:
            return heartbeats_disarmed(w.heartbeat for w in self._watched)

    def port_of(self, name: str) -> int:
        """The UDP port vehicle `name`'s SERIAL0 must send to."""
        port: int = next(w.sock.getsockname()[1] for w in self._watched if w.spec.name == name)
        return port

    def not_ready(self) -> list[str]:
        """Instances not ready to arm yet, with what is missing."""
        out = []
        with self._lock:
            for w in self._watched:
                ekf_ok = bool(w.ekf_flags & EKF_POS_HORIZ_ABS) and not w.ekf_flags & (
                    EKF_CONST_POS_MODE | EKF_GPS_GLITCH
                )
                missing = [
                    what
                    for what, ok in (
                        ("heartbeat", w.heartbeat is not None),
                        ("GPS fix", w.gps_fix >= 3),
                        ("home", w.home),
                        ("EKF position", ekf_ok),
                        ("pre-arm checks", w.prearm_ok or w.spec.refuse_arm),
                        ("ground truth", w.truth is not None),
                    )
                    if not ok
                ]
                if missing:
                    out.append(f"{w.spec.name}: no {', '.join(missing)}")
        return out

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
        """Each vehicle's latest own navigation solution, by name, if fresh."""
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
            next_row_s = next_traffic_s = time.monotonic()
            while not self._stop.is_set():
                for key, _ in sel.select(timeout=0.02):
                    self._read(key.data)
                now_s = time.monotonic()
                self._request_streams(now_s)
                if csv_out.enabled and now_s >= next_row_s:
                    self._write_rows(csv_out, now_s)
                    next_row_s += 1.0 / GROUND_TRUTH_RATE_HZ
                    if now_s - next_row_s > 1.0:
                        next_row_s = now_s  # starved: do not write a burst of identical rows
                    csv_out.maybe_flush(now_s)
                if self.traffic is not None and now_s >= next_traffic_s:
                    self._send_traffic()
                    next_traffic_s += 1.0 / self.traffic.rate_hz
                    if now_s - next_traffic_s > 1.0:
                        next_traffic_s = now_s
        except Exception:  # a truth bug must be seen, but never kill the flight
            LOG.exception("ArduPilot monitor failed")
        finally:
            sel.close()
            csv_out.close()

    def _read(self, w: _Watched) -> None:
        while True:
            try:
                data, addr = w.sock.recvfrom(65535)
            except (BlockingIOError, OSError):
                return
            w.address = addr
            if len(data) > 2 and data[0] == 0xFD and data[2] & MAVLINK2_SIGNED_FLAG:
                w.signed = True
            if self.gcs_port is not None:
                try:
                    self._mirror.sendto(data, ("127.0.0.1", self.gcs_port))
                except OSError:
                    pass
            try:
                messages = w.parser.parse_buffer(data) or []
            except Exception:  # a damaged datagram is dropped
                continue
            now_s = time.monotonic()
            with self._lock:
                for msg in messages:
                    self._take(w, msg, now_s)

    @staticmethod
    def _take(w: _Watched, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "SIM_STATE":
            # lat/lon floats carry degE7 in float32 (7 digits: ~1 m); lat_int/lon_int are exact.
            w.truth = TruthSample(
                received_s=now_s,
                lat_deg=msg.lat_int / E7,
                lon_deg=msg.lon_int / E7,
                alt_amsl_m=float(msg.alt),
                vel_ned_m_s=(float(msg.vn), float(msg.ve), float(msg.vd)),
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
        elif kind == "EKF_STATUS_REPORT":
            w.ekf_flags = int(msg.flags)
        elif kind == "SYS_STATUS":
            w.prearm_ok = bool(msg.onboard_control_sensors_health & PREARM_CHECK_BIT)

    def _request_streams(self, now_s: float) -> None:
        """Ask each instance's SERIAL0 for its streams until they flow (its rates start at zero)."""
        for w in self._watched:
            if w.address is None or now_s - w.last_request_s < 2.0:
                continue
            truth_fresh = w.truth is not None and now_s - w.truth.received_s < 1.0
            estimate_fresh = w.estimate is not None and now_s - w.estimate.received_s < 1.0
            if truth_fresh and estimate_fresh and not self._not_ready_one(w):
                continue
            w.last_request_s = now_s
            sid = w.spec.system_id
            requests = [
                (apm.MAVLINK_MSG_ID_SIM_STATE, MONITOR_RATE_HZ),
                (apm.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MONITOR_RATE_HZ),
                (apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 2.0),
                (apm.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
                (apm.MAVLINK_MSG_ID_GPS_RAW_INT, 1.0),
            ]
            messages = [
                apm.MAVLink_command_long_message(
                    sid, 1, apm.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0
                )
                for msg_id, hz in requests
            ]
            if not w.home:
                messages.append(
                    apm.MAVLink_command_long_message(
                        sid, 1, apm.MAV_CMD_REQUEST_MESSAGE, 0, apm.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0
                    )
                )
            for msg in messages:
                try:
                    w.sock.sendto(msg.pack(w.parser), w.address)
                except OSError:
                    pass

    @staticmethod
    def _not_ready_one(w: _Watched) -> bool:
        prearm_ok = w.prearm_ok or w.spec.refuse_arm  # that one's pre-arm fails on purpose
        return not (w.home and w.gps_fix >= 3 and prearm_ok and w.ekf_flags & EKF_POS_HORIZ_ABS)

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
                    mode = truth_mode_name(int(w.heartbeat.custom_mode))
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

    def _send_traffic(self) -> None:
        """One round of every receiver hearing every other vehicle within range."""
        assert self.traffic is not None
        range_sq = self.traffic.range_m**2
        with self._lock:
            now_s = time.monotonic()
            reported = {
                w.spec.name: w.estimate
                for w in self._watched
                if w.estimate is not None and now_s - w.estimate.received_s <= TRUTH_MAX_AGE_S
            }
            targets = [(w, w.address) for w in self._watched if w.address is not None]
        heard = heard_vehicles(self.vehicles, reported, self.peers)
        for receiver, address in targets:
            here = reported.get(receiver.spec.name)
            if here is None:
                continue  # its autopilot is silent: nobody relays for it
            for other, there in heard:
                if other.name == receiver.spec.name or dist_sq_m2(here, there) > range_sq:
                    continue
                try:
                    packer = self._packers[receiver.spec.system_id]
                    if self.signing is not None:
                        # Keep to the wall clock: a signed stream whose timestamps fall a minute
                        # behind the receiver's is refused as a replay (pymavlink's rule).
                        packer.signing.timestamp = max(packer.signing.timestamp, signing_timestamp())
                    packet = adsb_message(other, there).pack(packer)
                    receiver.sock.sendto(packet, address)
                    self.traffic_sent += 1
                except OSError:
                    pass


def truth_mode_name(custom_mode: int) -> str:
    """The truth CSV's mode column: ArduCopter's mode name ("GUIDED", "BRAKE", "LAND")."""
    try:
        return CopterMode(custom_mode).name
    except ValueError:
        return f"MODE({custom_mode})"
