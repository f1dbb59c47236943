"""The real-PX4 backend: one PX4 SITL instance (PX4's own SIH physics) per mission vehicle.

`find_px4` locates a PX4 SITL build: ``--px4 PATH`` or ``$SWARMCOVER_PX4_SITL``, naming either
a build folder (what ``make px4_sitl`` leaves in ``build/px4_sitl_default``: ``bin/px4`` and
``etc/``), a tarball of one, or a folder holding such a tarball (``../shared/px4-sitl/``, the
default next to the source tree). A tarball is unpacked once into the user's cache
(``~/.cache/swarmcover/px4-sitl/<digest>``), with tarfile's ``data`` filter.

`Px4Fleet` starts ``bin/px4 -i I -d -w WORK ETC`` for every vehicle, with PX4's SITL
conventions (see ``../shared/px4-sitl/README.md``):

- instance I = the vehicle's index in the mission; PX4 gives it system id I+1 (its rcS sets
  ``MAV_SYS_ID`` after the environment's parameters, so no other id can be asked for);
- home = the vehicle's start at the origin's altitude (``PX4_HOME_LAT/LON/ALT``);
- its offboard link sends to the vehicle's own ``udpin:`` port (``PX4_OFFBOARD_REMOTE_PORT``,
  so vehicles beyond the tenth get their own port too), its GCS link to the watch port;
- parameters from ``PX4_PARAM_<NAME>`` (the mission's prearm knobs; `fly` sets the failsafe
  parameters itself over MAVLink and reads them back);
- every instance in a process group of its own, with PR_SET_PDEATHSIG: it ends with us.

Beside the instances run two helpers that stand in for hardware a real vehicle carries:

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

`stop()` ends every instance (SIGTERM, then SIGKILL) and removes its daemon socket
(``px4-sock-I`` in the temp directory); it runs on exit, Ctrl-C, SIGTERM and errors.
"""

from __future__ import annotations

import logging
import math
import os
import re
import selectors
import shutil
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from bridge.autopilots.px4 import decode_custom_mode
from bridge.backends.common import (
    ARMED_FLAG,
    DEFAULT_ADSB_RANGE_M,
    DEFAULT_ADSB_RATE_HZ,
    E7,
    GROUND_TRUTH_RATE_HZ,
    TRUTH_MAX_AGE_S,
    BuildKind,
    LinkCutRelay,
    TrafficPeers,
    TrafficSettings,
    TruthCsv,
    TruthRow,
    TruthSample,
    adsb_message,
    dist_sq_m2,
    heard_vehicles,
    heartbeats_disarmed,
    locate_build,
)
from bridge.errors import ConfigError, LinkTimeoutError
from bridge.procs import popen_child, stop_child

if TYPE_CHECKING:
    from bridge.mission import MissionPlan

LOG = logging.getLogger(__name__)

#: Environment variable naming the PX4 SITL build or tarball.
PX4_ENV = "SWARMCOVER_PX4_SITL"
#: The source tree's neighbour that holds the project's reference PX4 (tests and CI use it).
SHARED_PX4_DIR = Path(__file__).resolve().parents[3] / "shared" / "px4-sitl"
#: How a user gets PX4 SITL (printed whenever none is found).
HOW_TO_GET_PX4 = (
    "build PX4 SITL (git clone https://github.com/PX4/PX4-Autopilot --recursive; cd PX4-Autopilot; "
    "make px4_sitl_default) and pass --px4 PX4-Autopilot/build/px4_sitl_default, or set "
    f"{PX4_ENV} to that folder or to a px4-*-sitl-*.tar.gz of bin/ and etc/ (the recipe is in "
    "../shared/px4-sitl/README.md)"
)

#: PX4's SITL port conventions for instance I (etc/init.d-posix/px4-rc.mavlink).
OFFBOARD_LOCAL_BASE = 14580
GCS_LOCAL_BASE = 18570
SIH_DISPLAY_LOCAL_BASE = 19450
SIH_DISPLAY_REMOTE_BASE = 19410
PAYLOAD_LOCAL_BASE = 14280
PAYLOAD_REMOTE_BASE = 14030
GIMBAL_LOCAL_BASE = 13030
GIMBAL_REMOTE_BASE = 13280
#: The airframe and simulator PX4 runs: the SIH quadrotor (no Gazebo).
SIH_AUTOSTART = "10040"
SIH_MODEL = "sihsim_quadx"
#: Rate at which each instance's own navigation solution is read for its transponder, Hz.
ESTIMATE_RATE_HZ = 10.0
#: The ground truth asks each instance for a HEARTBEAT this often (MAV_CMD_REQUEST_MESSAGE; PX4
#: refuses a faster HEARTBEAT stream): its mode and armed state otherwise reach the truth only
#: with PX4's 1 Hz heartbeat, half a second late on average, and a fault campaign timing a mode
#: change on PX4 against `sitl/` (whose truth is exact) measured that latency, not PX4's.
HEARTBEAT_POLL_HZ = 10.0
class Px4NotFoundError(ConfigError):
    """No PX4 SITL build where we looked (a usage error: exit 2, nothing started)."""


# --- where PX4 comes from ---------------------------------------------------------------------
@dataclass(frozen=True)
class Px4Install:
    """A runnable PX4 SITL build."""

    root: Path
    """The folder holding ``bin/px4`` and ``etc/``."""
    source: str
    """What it was found from (the path given, the environment variable, or the default)."""
    remote_ports: bool
    """Its startup scripts honour PX4_OFFBOARD_REMOTE_PORT / PX4_GCS_REMOTE_PORT."""

    @property
    def px4_bin(self) -> Path:
        """The px4 executable."""
        return self.root / "bin" / "px4"

    @property
    def etc_dir(self) -> Path:
        """The ROMFS (startup scripts, airframes)."""
        return self.root / "etc"


def find_px4(path: str | Path | None = None, *, env: Mapping[str, str] | None = None,
             cache_dir: Path | None = None) -> Px4Install:
    """The PX4 build named by `path`, else by ``$SWARMCOVER_PX4_SITL``, else ``../shared/px4-sitl``.

    Raises Px4NotFoundError (field ``--px4``) saying where it looked and how to get PX4.
    """
    root, source = locate_build(PX4_BUILD, path, env=env, cache_dir=cache_dir)
    script = root / "etc" / "init.d-posix" / "px4-rc.mavlink"
    remote_ports = script.exists() and "PX4_OFFBOARD_REMOTE_PORT" in script.read_text(errors="replace")
    return Px4Install(root=root, source=source, remote_ports=remote_ports)


def _build_root(folder: Path) -> Path | None:
    for candidate in (folder, folder / "dist", folder / "build" / "px4_sitl_default"):
        if (candidate / "bin" / "px4").is_file() and (candidate / "etc").is_dir():
            return candidate
    return None


PX4_BUILD = BuildKind(option="--px4", env_var=PX4_ENV, shared_dir=SHARED_PX4_DIR, label="PX4 SITL",
                      holds="bin/px4 and etc/", tarball_glob="px4-*.tar.gz", cache_name="px4-sitl",
                      how_to_get=HOW_TO_GET_PX4, root_of=_build_root, error=Px4NotFoundError)


# --- the fleet --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Px4VehicleSpec:
    """One PX4 instance to start."""

    name: str
    instance: int
    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float
    offboard_remote_port: int
    """Where its offboard link sends (the planner's ``udpin:`` port)."""
    icao_address: int
    """The ICAO address the other vehicles' receivers hear it under."""
    params: Mapping[str, float | int] = field(default_factory=dict)
    """PX4 parameters set at boot (``PX4_PARAM_<NAME>``)."""

    @property
    def system_id(self) -> int:
        """PX4 SITL's MAV_SYS_ID of this instance."""
        return self.instance + 1

    @property
    def bound_ports(self) -> tuple[int, ...]:
        """UDP ports this instance binds on 127.0.0.1."""
        i = self.instance
        return (OFFBOARD_LOCAL_BASE + i, GCS_LOCAL_BASE + i, SIH_DISPLAY_LOCAL_BASE + i,
                PAYLOAD_LOCAL_BASE + i, GIMBAL_LOCAL_BASE + i)

    @property
    def display_port(self) -> int:
        """Where its SIH display link sends (our ground-truth socket)."""
        return SIH_DISPLAY_REMOTE_BASE + self.instance


class Px4Fleet:
    """Start, watch and stop one PX4 SITL instance per vehicle (see the module docstring)."""

    def __init__(self, install: Px4Install, vehicles: Sequence[Px4VehicleSpec], *, gcs_port: int | None = 14550,
                 truth_csv: Path | None = None, traffic: TrafficSettings | None = TrafficSettings(),
                 log_dir: Path | None = None, ready_timeout_s: float = 90.0) -> None:
        if not vehicles:
            raise ConfigError("swarms", "no vehicle to start")
        self.install = install
        self.vehicles = tuple(vehicles)
        self.gcs_port = gcs_port
        self.truth_csv = truth_csv
        self.traffic_settings = traffic
        self.traffic_peers: list[TrafficPeers] = []
        """Other fleets' vehicles its receivers hear too (a mixed mission; set before `start`)."""
        self.log_dir = log_dir
        self.ready_timeout_s = ready_timeout_s
        self.processes: list[subprocess.Popen[bytes]] = []
        self.monitor: TruthMonitor | None = None
        self.traffic: TrafficSource | None = None
        self._work = Path(tempfile.mkdtemp(prefix="swarmcover-px4-"))
        self._logs: list[Path] = []
        self._started_s: float | None = None

    # --- lifetime ---------------------------------------------------------------------------
    def start(self) -> Px4Fleet:
        """Start every instance and wait until each is ready; on any failure stop them all."""
        self._check_ports()
        self._started_s = time.monotonic()
        try:
            self.monitor = TruthMonitor(self.vehicles, truth_csv=self.truth_csv).start()
            for spec in self.vehicles:
                self._start_instance(spec)
            self._wait_ready()
            heard = len(self.vehicles) + sum(len(p.vehicles) for p in self.traffic_peers)
            if self.traffic_settings is not None and self.traffic_settings.range_m > 0 and heard > 1:
                self.traffic = TrafficSource(self.vehicles, self.monitor, self.traffic_settings,
                                             peers=self.traffic_peers).start()
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        """Stop the traffic, every instance and the monitor; remove daemon sockets and work dirs."""
        if self.traffic is not None:
            self.traffic.stop()
        for proc, spec in zip(self.processes, self.vehicles):
            stop_child(proc, name=f"PX4 instance {spec.instance} ({spec.name})")
        for spec in self.vehicles[:len(self.processes)]:
            _remove_socket(spec.instance)
        if self.monitor is not None:
            self.monitor.stop()
        shutil.rmtree(self._work, ignore_errors=True)

    def __enter__(self) -> Px4Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def pids(self) -> dict[str, int]:
        """Process id of every running instance, by vehicle name."""
        return {s.name: p.pid for s, p in zip(self.vehicles, self.processes) if p.poll() is None}

    def running(self) -> bool:
        """True while every instance lives."""
        return bool(self.processes) and all(p.poll() is None for p in self.processes)

    # --- internals --------------------------------------------------------------------------
    def _check_ports(self) -> None:
        own = {p: s.name for s in self.vehicles for p in s.bound_ports}
        for spec in self.vehicles:
            for port, what in ((spec.offboard_remote_port, "its planner port"), (spec.display_port, "its display port")):
                if port in own:
                    raise ConfigError(f"vehicles ({spec.name})",
                                      f"{what} {port} is one PX4 instance {own[port]} binds; choose url ports "
                                      f"outside PX4's {sorted(own)[0]}-{sorted(own)[-1]}")
            if not self.install.remote_ports and spec.offboard_remote_port != _upstream_offboard_port(spec.instance):
                raise ConfigError(f"vehicles ({spec.name})",
                                  f"this PX4 build ({self.install.root}) cannot send to port "
                                  f"{spec.offboard_remote_port}: its px4-rc.mavlink has no PX4_OFFBOARD_REMOTE_PORT "
                                  f"(apply ../shared/px4-sitl/patches/px4-rc.mavlink-ports.patch) or use "
                                  f"udpin:127.0.0.1:{_upstream_offboard_port(spec.instance)}")
        for spec in self.vehicles:
            sock = socket_path(spec.instance)
            if sock.exists():
                if _socket_alive(sock):
                    raise ConfigError(f"vehicles ({spec.name})",
                                      f"a PX4 instance {spec.instance} is already running on this machine ({sock}); "
                                      f"stop it first")
                sock.unlink(missing_ok=True)  # left by an instance that was killed

    def _start_instance(self, spec: Px4VehicleSpec) -> None:
        work = self._work / f"instance-{spec.instance}"
        work.mkdir(parents=True, exist_ok=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}
        dropped = sorted(k for k in os.environ if k.startswith("PX4_"))
        if dropped and spec.instance == self.vehicles[0].instance:
            LOG.warning("PX4 variables of this shell not passed to the instances: %s", ", ".join(dropped))
        env.update({
            "PX4_SYS_AUTOSTART": SIH_AUTOSTART, "PX4_SIMULATOR": "sihsim", "PX4_SIM_MODEL": SIH_MODEL,
            "HEADLESS": "1",
            "PX4_HOME_LAT": f"{spec.home_lat_deg:.9f}", "PX4_HOME_LON": f"{spec.home_lon_deg:.9f}",
            "PX4_HOME_ALT": f"{spec.home_alt_amsl_m:.3f}",
            "PX4_OFFBOARD_REMOTE_PORT": str(spec.offboard_remote_port),
            "PX4_PARAM_SDLOG_MODE": "-1",  # no ulog files
        })
        if self.gcs_port is not None:
            env["PX4_GCS_REMOTE_PORT"] = str(self.gcs_port)
        for name, value in spec.params.items():
            if not re.fullmatch(r"[A-Z0-9_]{1,16}", name):
                raise ConfigError(f"px4 parameter {name!r}", "PX4 parameter names are 1-16 of A-Z, 0-9, _")
            env[f"PX4_PARAM_{name}"] = str(value)
        log_path = (self.log_dir or self._work) / f"px4-{spec.name}.log"
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._logs.append(log_path)
        with log_path.open("wb") as log:
            proc = popen_child(
                [str(self.install.px4_bin), "-i", str(spec.instance), "-d", "-w", str(work),
                 str(self.install.etc_dir)],
                cwd=work, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True,  # a terminal's Ctrl-C reaches us; we stop PX4 in order
            )
        self.processes.append(proc)

    def _wait_ready(self) -> None:
        assert self.monitor is not None
        deadline_s = time.monotonic() + self.ready_timeout_s
        while True:
            dead = [(s, p.poll()) for s, p in zip(self.vehicles, self.processes) if p.poll() is not None]
            if dead:
                spec, code = dead[0]
                raise LinkTimeoutError(f"PX4 instance {spec.instance} ({spec.name}) exited with status {code}; "
                                       f"see {self._logs[self.vehicles.index(spec)]}", 0.0)
            waiting = self.monitor.not_ready()
            if not waiting:
                LOG.info("PX4: %d instances ready after %.1f s", len(self.vehicles),
                         time.monotonic() - (self._started_s or 0.0))
                return
            if time.monotonic() > deadline_s:
                raise LinkTimeoutError("readiness (heartbeat, 3-D GPS fix, home) of PX4 " + "; ".join(waiting),
                                       self.ready_timeout_s)
            time.sleep(0.2)


def _upstream_offboard_port(instance: int) -> int:
    return 14540 + instance if instance <= 9 else 14549


def socket_path(instance: int) -> Path:
    """The Unix socket a PX4 instance listens on for its shell (`px4-sock-N`)."""
    return Path(tempfile.gettempdir()) / f"px4-sock-{instance}"


def _socket_alive(path: Path) -> bool:
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(0.5)
    try:
        probe.connect(str(path))
        return True
    except OSError:
        return False
    finally:
        probe.close()


def _remove_socket(instance: int) -> None:
    path = socket_path(instance)
    if path.exists() and not _socket_alive(path):
        path.unlink(missing_ok=True)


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


class TruthMonitor:
    """Ground truth and readiness of every instance, from its SIH display link (a thread)."""

    #: Our system id on the display links (they are not forwarded anywhere).
    SYSTEM_ID = 250

    def __init__(self, vehicles: Sequence[Px4VehicleSpec], *, truth_csv: Path | None) -> None:
        self.vehicles = tuple(vehicles)
        self.truth_csv = truth_csv
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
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
                raise ConfigError(f"vehicles ({spec.name})",
                                  f"UDP port {spec.display_port} (PX4's SIH display link of instance "
                                  f"{spec.instance}) is taken: {exc}") from exc
            sock.setblocking(False)
            parser = mavlink2.MAVLink(None, srcSystem=self.SYSTEM_ID, srcComponent=1)
            parser.robust_parsing = True
            self._watched.append(_Watched(spec=spec, sock=sock, parser=parser))
        self._thread = threading.Thread(target=self._run, daemon=True, name="px4-truth")
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop reading and close the sockets and the CSV."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for w in self._watched:
            w.sock.close()

    def not_ready(self) -> list[str]:
        """Instances still waiting for a heartbeat, a 3-D fix or home, with what is missing."""
        out = []
        with self._lock:
            for w in self._watched:
                missing = [what for what, ok in (("heartbeat", w.heartbeat is not None), ("GPS fix", w.gps_fix >= 3),
                                                 ("home", w.home), ("ground truth", w.truth is not None)) if not ok]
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
            return {w.spec.name: w.truth for w in self._watched
                    if w.truth is not None and now_s - w.truth.received_s <= TRUTH_MAX_AGE_S}

    def latest_estimates(self) -> dict[str, TruthSample]:
        """Each vehicle's latest own navigation solution (GLOBAL_POSITION_INT), by name, if fresh."""
        now_s = time.monotonic()
        with self._lock:
            return {w.spec.name: w.estimate for w in self._watched
                    if w.estimate is not None and now_s - w.estimate.received_s <= TRUTH_MAX_AGE_S}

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
                        w.truth = TruthSample(received_s=now_s, lat_deg=msg.lat / E7, lon_deg=msg.lon / E7,
                                              alt_amsl_m=msg.alt / 1000.0,
                                              vel_ned_m_s=(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0))
                    elif kind == "GLOBAL_POSITION_INT":
                        w.estimate = TruthSample(received_s=now_s, lat_deg=msg.lat / E7, lon_deg=msg.lon / E7,
                                                 alt_amsl_m=msg.alt / 1000.0,
                                                 vel_ned_m_s=(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0))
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
                mavlink2.MAVLink_command_long_message(sid, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                      mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                                      1e6 / ESTIMATE_RATE_HZ, 0, 0, 0, 0, 0),
                mavlink2.MAVLink_command_long_message(sid, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                      mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, 1e6, 0, 0, 0, 0, 0),
                mavlink2.MAVLink_command_long_message(sid, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
                                                      mavlink2.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0),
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
            msg = mavlink2.MAVLink_command_long_message(w.spec.system_id, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
                                                        mavlink2.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)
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
                rows.append(TruthRow(w.spec.system_id, tr, mode, armed,
                                     (w.spec.home_lat_deg, w.spec.home_lon_deg, w.spec.home_alt_amsl_m)))
        return rows


# --- traffic ----------------------------------------------------------------------------------
class TrafficSource:
    """Each aircraft's ADS-B receiver: reports of the others, sent to its payload link (a thread)."""

    def __init__(self, vehicles: Sequence[Px4VehicleSpec], monitor: TruthMonitor, settings: TrafficSettings,
                 *, system_id: int | None = None, peers: Sequence[TrafficPeers] = ()) -> None:
        self.vehicles = tuple(vehicles)
        self.monitor = monitor
        self.settings = settings
        self.peers = tuple(peers)
        """Other fleets' vehicles the receivers hear too (a mixed mission)."""
        used = {v.system_id for v in vehicles} | {v.system_id for p in self.peers for v in p.vehicles}
        # The receivers' own id: never one of the vehicles' (PX4 forwards what its payload link hears).
        self.system_id = system_id or next(i for i in range(254, 0, -1) if i not in used and i != TruthMonitor.SYSTEM_ID)
        self.sent = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.setblocking(False)
        self._packer = mavlink2.MAVLink(None, srcSystem=self.system_id, srcComponent=mavlink2.MAV_COMP_ID_ADSB)

    def start(self) -> TrafficSource:
        """Start sending."""
        self._thread = threading.Thread(target=self._run, daemon=True, name="px4-traffic")
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop sending and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._sock.close()

    def _run(self) -> None:
        period_s = 1.0 / self.settings.rate_hz
        range_sq = self.settings.range_m ** 2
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


# --- a mission's fleet --------------------------------------------------------------------------
#: Fault knobs the px4 backend can honour, and how (the rest are the built-in simulator's own).
PX4_FAULTS = {
    "refuse_arm": "a real PX4 prearm check fails (COM_ARM_ODID=2: no Remote ID module)",
    "link_cut_at_s": "the offboard link's radio (a relay) goes dead at that time after start",
    "link_cut_for_s": "and stays dead this long",
}


def fleet_from_plan(plan: MissionPlan, install: Px4Install, *, truth_csv: Path | None, log_dir: Path | None,
                    gcs_port: int | None = 14550,
                    relayed: frozenset[str] = frozenset(),
                    names: Collection[str] | None = None) -> tuple[Px4Fleet, list[LinkCutRelay]]:
    """The `Px4Fleet` of every vehicle of a resolved mission, and the link relays its faults need.

    Vehicles named in `relayed` (``S1-0``) get a relay too, without a schedule, for a caller to
    cut (`LinkCutRelay.cut_now`). With `names` (``S1-0``), only those vehicles (the PX4 part of
    a mixed mission).

    Raises ConfigError naming the field when the mission asks what PX4 SITL cannot be: a system
    id other than instance + 1, a non-``udpin:127.0.0.1`` url, a built-in-only fault knob.
    """
    frame = plan.frame
    if frame is None:
        raise ConfigError("origin", "PX4 needs a geographic mission: give origin, or the area in latlon_deg or a file")
    swarm_names = [s.name for s in plan.swarms]
    knobs = dict(plan.sitl)
    specs, relays = [], []
    for v in plan.vehicles:
        if names is not None and f"{v.swarm}-{v.index}" not in names:
            continue  # another autopilot's vehicle (a mixed mission)
        base = f"swarms[{swarm_names.index(v.swarm)}].vehicles[{v.index}]"
        instance = int(v.global_index)
        if v.system_id != instance + 1:
            raise ConfigError(f"{base}.system_id", f"PX4 SITL gives instance {instance} system id {instance + 1} "
                                                   f"(its startup script sets MAV_SYS_ID), not {v.system_id}")
        host = v.url.split(":")[1] if v.url.count(":") >= 2 else ""
        if not v.url.startswith("udpin:") or v.port is None or host not in ("127.0.0.1", "localhost", "0.0.0.0"):
            raise ConfigError(f"{base}.url", f"PX4 SITL sends to 127.0.0.1: give udpin:127.0.0.1:PORT, got {v.url!r}")
        params: dict[str, float | int] = {}
        for knob, value in v.faults.items():
            if value is None:
                continue
            if knob not in PX4_FAULTS:
                raise ConfigError(f"{base}.faults.{knob}", "a knob of the built-in simulator only; on real PX4 "
                                                          f"the backend offers {', '.join(sorted(PX4_FAULTS))}")
        if v.faults.get("refuse_arm"):
            params["COM_ARM_ODID"] = 2
        lat, lon, _ = (float(x) for x in frame.enu_to_geodetic([float(v.start_enu_m[0]), float(v.start_enu_m[1]), 0.0]))
        remote_port = int(v.port)
        name = f"{v.swarm}-{v.index}"
        if v.faults.get("link_cut_at_s") is not None or name in relayed:
            cut_at_s = v.faults.get("link_cut_at_s")
            relay = LinkCutRelay(planner_port=int(v.port), autopilot_address=("127.0.0.1", OFFBOARD_LOCAL_BASE + instance),
                                 cut_at_s=math.inf if cut_at_s is None else float(cut_at_s),
                                 cut_for_s=v.faults.get("link_cut_for_s"), name=name)
            relays.append(relay)
            remote_port = relay.relay_port
        specs.append(Px4VehicleSpec(
            name=name, instance=instance, home_lat_deg=lat, home_lon_deg=lon,
            home_alt_amsl_m=float(frame.origin.alt_amsl_m), offboard_remote_port=remote_port,
            icao_address=int(v.icao_address), params=params,
        ))
    traffic = TrafficSettings(range_m=float(knobs.get("adsb_range_m", DEFAULT_ADSB_RANGE_M)),
                              rate_hz=float(knobs.get("adsb_rate_hz", DEFAULT_ADSB_RATE_HZ)))
    for knob in ("adsb_pos_noise_m", "adsb_loss", "physics_rate_hz", "telemetry_rate_hz", "seed", "faults"):
        if knob in knobs and knob != "faults":
            raise ConfigError(f"sitl.{knob}", "a knob of the built-in simulator only (PX4 runs its own physics "
                                              "and telemetry rates)")
    fleet = Px4Fleet(install, specs, gcs_port=knobs.get("gcs_port", gcs_port), truth_csv=truth_csv,
                     traffic=traffic, log_dir=log_dir)
    return fleet, relays
