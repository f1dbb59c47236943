"""What the real-autopilot backends share (`bridge.backends.px4`, `bridge.backends.ardupilot`).

Ground truth in the built-in simulator's CSV columns (one reader serves every backend), the
simulated ADS-B receivers' reports, local-tangent offsets for the CSV's informative columns,
port checks before starting instances, and unpacking a SITL tarball once into a cache.
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import selectors
import shutil
import socket
import tarfile
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from bridge.procs import BackgroundWorker

#: ADS-B receivers' defaults on the real autopilots' SITL (a mission's `sitl.adsb_rate_hz` and
#: `adsb_range_m` override them). 2 Hz is what ADS-B Out broadcasts an airborne position at
#: (1090ES, DO-260B); the built-in simulator's default is the same (`bridge.backends.builtin`).
#: At 10 Hz each report costs a planner about 0.5 ms (decoding, gating, its track's filter): 8
#: vehicles' planners spent 30 % of a core each against 16 % at 2 Hz
#: (`benchmarks/bench_fleet_scale.py --swarms 2 --per-swarm 4 --adsb-rate-hz 10` and `2`), which
#: on 2 cores shared with 8 PX4 instances left the planners waiting for the CPU.
DEFAULT_ADSB_RATE_HZ = 2.0
DEFAULT_ADSB_RANGE_M = 2000.0
GROUND_TRUTH_RATE_HZ = 10.0
#: A truth sample older than this is not written (a dead instance leaves a gap, not a ghost).
TRUTH_MAX_AGE_S = 0.5
#: The ground-truth CSV's columns: the built-in simulator's (`sitl/simulator.py`), so one reader
#: serves every backend (a test keeps the two equal; bridge/ does not import sitl/).
TRUTH_CSV_HEADER = (
    "time_s",
    "system_id",
    "lat_deg",
    "lon_deg",
    "alt_amsl_m",
    "north_m",
    "east_m",
    "down_m",
    "vn_m_s",
    "ve_m_s",
    "vd_m_s",
    "mode",
    "armed",
)
#: HEARTBEAT base_mode bit of an armed vehicle.
ARMED_FLAG = 128
#: MAVLink's degE7 scaling of latitudes and longitudes.
E7 = 1e7
#: WGS84 semi-major axis, for the local north/east columns only (informative; every metric is
#: computed from lat/lon/alt through the mission frame).
EARTH_RADIUS_M = 6378137.0


@dataclass
class TruthSample:
    """One instance's latest ground truth (or its own navigation solution)."""

    received_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    vel_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True)
class TruthRow:
    """One vehicle's row of the ground-truth CSV at one instant."""

    system_id: int
    sample: TruthSample
    mode: str
    armed: bool
    home: tuple[float, float, float]
    """(lat_deg, lon_deg, alt_amsl_m) its north/east/down columns count from."""


class VehicleLike(Protocol):
    """What the traffic reports need of a vehicle spec."""

    @property
    def name(self) -> str: ...

    @property
    def icao_address(self) -> int: ...

    @property
    def system_id(self) -> int: ...


def north_east_m(lat0_deg: float, lon0_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """North/east of (lat, lon) from (lat0, lon0), equirectangular (metres; < 1 mm at 1 km)."""
    north_m = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    east_m = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return north_m, east_m


def ned_from_home_m(tr: TruthSample, home: tuple[float, float, float]) -> tuple[float, float, float]:
    """A sample's north/east/down from `home` = (lat_deg, lon_deg, alt_amsl_m)."""
    north_m, east_m = north_east_m(home[0], home[1], tr.lat_deg, tr.lon_deg)
    return north_m, east_m, home[2] - tr.alt_amsl_m


def heartbeats_disarmed(heartbeats: Iterable[Any]) -> bool:
    """True when every vehicle's latest HEARTBEAT (None: none yet) shows it disarmed."""
    return all(hb is not None and not hb.base_mode & ARMED_FLAG for hb in heartbeats)


def dist_sq_m2(a: TruthSample, b: TruthSample) -> float:
    """Squared 3-D distance between two samples, m^2."""
    north_m, east_m = north_east_m(a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg)
    up_m = b.alt_amsl_m - a.alt_amsl_m
    return north_m * north_m + east_m * east_m + up_m * up_m


class TruthCsv:
    """The ground-truth CSV: header first, one row per vehicle and instant, flushed every second."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._handle: IO[str] | None = None
        self._writer: Any = None
        self._last_flush_s = -math.inf

    def open(self) -> TruthCsv:
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._handle = self.path.open("w", newline="", encoding="utf-8")
            self._writer = csv.writer(self._handle)
            self._writer.writerow(TRUTH_CSV_HEADER)
        return self

    @property
    def enabled(self) -> bool:
        return self._writer is not None

    def rows(self, t_s: float, rows: Iterable[TruthRow]) -> None:
        """Every vehicle's sample of one instant (all rows carry the same `t_s`)."""
        for row in rows:
            self.row(t_s, row.system_id, row.sample, home=row.home, mode=row.mode, armed=row.armed)

    def row(
        self, t_s: float, system_id: int, tr: TruthSample, *, home: tuple[float, float, float], mode: str, armed: bool
    ) -> None:
        """One vehicle's sample; `home` = (lat_deg, lon_deg, alt_amsl_m) its north/east/down count from."""
        if self._writer is None:
            return
        north_m, east_m, down_m = ned_from_home_m(tr, home)
        vn, ve, vd = tr.vel_ned_m_s
        self._writer.writerow(
            (
                f"{t_s:.3f}",
                system_id,
                f"{tr.lat_deg:.9f}",
                f"{tr.lon_deg:.9f}",
                f"{tr.alt_amsl_m:.3f}",
                f"{north_m:.3f}",
                f"{east_m:.3f}",
                f"{down_m:.3f}",
                f"{vn:.3f}",
                f"{ve:.3f}",
                f"{vd:.3f}",
                mode,
                int(bool(armed)),
            )
        )

    def maybe_flush(self, now_s: float) -> None:
        if self._handle is not None and now_s - self._last_flush_s >= 1.0:
            self._handle.flush()
            self._last_flush_s = now_s

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
            self._writer = None


class TruthRecorder(BackgroundWorker):
    """One ground-truth CSV for the fleets of a mixed mission (PX4 and ArduCopter instances): a
    thread asks every monitor for its rows (`truth_rows(now_s)`) at GROUND_TRUTH_RATE_HZ and writes
    them under one time, so that every instant holds every vehicle (the CSV reader keeps complete
    instants only; two monitors writing their own rows would never share one)."""

    def __init__(self, path: Path, sources: Sequence[Callable[[float], list[TruthRow]]]) -> None:
        super().__init__()
        self.path = path
        self.sources = tuple(sources)
        self.t0_s = time.monotonic()
        """The monotonic time the CSV's ``time_s`` counts from."""

    def start(self) -> TruthRecorder:
        self._start_thread("truth-recorder")
        return self

    def stop(self) -> None:
        self._stop_thread()

    def _run(self) -> None:
        csv_out = TruthCsv(self.path).open()
        period_s = 1.0 / GROUND_TRUTH_RATE_HZ
        next_s = time.monotonic()
        try:
            while not self._stop.wait(max(0.0, next_s - time.monotonic())):
                now_s = time.monotonic()
                next_s += period_s
                if now_s - next_s > 1.0:
                    next_s = now_s  # starved: do not write a burst of identical rows
                rows = [row for source in self.sources for row in source(now_s)]
                csv_out.rows(now_s - self.t0_s, rows)
                csv_out.maybe_flush(now_s)
        finally:
            csv_out.close()


# --- traffic ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrafficPeers:
    """The vehicles of another fleet that a fleet's ADS-B receivers hear too (a mission mixing
    PX4 and ArduCopter instances): their specs and, when called, their latest own navigation
    solutions by name (the other monitor's `latest_estimates`)."""

    vehicles: tuple[VehicleLike, ...]
    estimates: Callable[[], dict[str, TruthSample]]


def heard_vehicles(
    own: Sequence[VehicleLike], own_estimates: Mapping[str, TruthSample], peers: Iterable[TrafficPeers]
) -> list[tuple[VehicleLike, TruthSample]]:
    """Every vehicle a receiver may hear with its fresh report: a fleet's own and its peers'."""
    heard = [(v, own_estimates[v.name]) for v in own if v.name in own_estimates]
    for peer in peers:
        reported = peer.estimates()
        heard += [(v, reported[v.name]) for v in peer.vehicles if v.name in reported]
    return heard


@dataclass(frozen=True)
class TrafficSettings:
    """The simulated ADS-B receivers."""

    range_m: float = DEFAULT_ADSB_RANGE_M
    rate_hz: float = DEFAULT_ADSB_RATE_HZ


#: Flags of every report: position, altitude, heading, velocity and callsign valid.
ADSB_FLAGS = (
    mavlink2.ADSB_FLAGS_VALID_COORDS
    | mavlink2.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink2.ADSB_FLAGS_VALID_HEADING
    | mavlink2.ADSB_FLAGS_VALID_VELOCITY
    | mavlink2.ADSB_FLAGS_VALID_CALLSIGN
    | mavlink2.ADSB_FLAGS_VERTICAL_VELOCITY_VALID
)


def adsb_message(spec: VehicleLike, tr: TruthSample) -> mavlink2.MAVLink_adsb_vehicle_message:
    """The ADSB_VEHICLE a receiver hears from vehicle `spec` at `tr`."""
    vn, ve, vd = tr.vel_ned_m_s
    heading_cdeg = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000
    callsign = "".join(c for c in spec.name.upper() if c.isascii() and c.isalnum())[:8] or f"SC{spec.system_id:03d}"
    return mavlink2.MAVLink_adsb_vehicle_message(
        spec.icao_address,
        int(round(tr.lat_deg * E7)),
        int(round(tr.lon_deg * E7)),
        mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC,
        int(round(tr.alt_amsl_m * 1000.0)),
        heading_cdeg,
        min(65535, int(round(math.hypot(vn, ve) * 100.0))),
        max(-32768, min(32767, int(round(-vd * 100.0)))),
        callsign.encode("ascii"),
        mavlink2.ADSB_EMITTER_TYPE_UAV,
        0,
        ADSB_FLAGS,
        0,
    )


# --- a radio link that can be cut -------------------------------------------------------------
class LinkCutRelay(BackgroundWorker):
    """A UDP relay between one autopilot's planner link and its planner, cut on schedule.

    Stands in for the radio of a real vehicle: the autopilot sends to `relay_port`; datagrams go
    on to the planner's port and back to the autopilot (at `autopilot_address`, or where its
    datagrams come from when that is None: ArduCopter's SERIAL1 ``udpclient`` sends from a port
    of the system's choosing), except during ``[cut_at_s, cut_at_s + cut_for_s)`` after
    `start()` (both ways dropped: a dead radio, the autopilot's own failsafes act).
    """

    def __init__(
        self,
        *,
        planner_port: int,
        autopilot_address: tuple[str, int] | None = None,
        cut_at_s: float = math.inf,
        cut_for_s: float | None = None,
        name: str = "relay",
    ) -> None:
        super().__init__()
        self.planner_port = planner_port
        self.autopilot_address = autopilot_address
        self.cut_at_s = cut_at_s
        self.cut_for_s = cut_for_s
        self.dropped = 0
        self.name = name
        self._autopilot_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._autopilot_side.bind(("127.0.0.1", 0))
        self._planner_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._planner_side.bind(("127.0.0.1", 0))
        self.relay_port = int(self._autopilot_side.getsockname()[1])
        self._t0_s = time.monotonic()

    def start(self) -> LinkCutRelay:
        """Start relaying; the cut schedule counts from now."""
        self._t0_s = time.monotonic()
        self._start_thread(f"relay-{self.name}")
        return self

    def stop(self) -> None:
        """Stop and close both sockets."""
        self._stop_thread()
        self._autopilot_side.close()
        self._planner_side.close()

    def cut_now(self, *, for_s: float | None = None) -> None:
        """Cut the link from now on (for `for_s` seconds, or for good)."""
        self.cut_at_s = time.monotonic() - self._t0_s
        self.cut_for_s = for_s

    def cut(self, now_s: float) -> bool:
        """True while the link is down (in absolute times: `now - t0 >= at` can round below `at`
        at the very instant of the cut)."""
        start_s = self._t0_s + self.cut_at_s
        return now_s >= start_s and (self.cut_for_s is None or now_s < start_s + self.cut_for_s)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._autopilot_side, selectors.EVENT_READ)
        sel.register(self._planner_side, selectors.EVENT_READ)
        planner = ("127.0.0.1", self.planner_port)
        try:
            while not self._stop.is_set():
                for key, _ in sel.select(timeout=0.05):
                    from_autopilot = key.fileobj is self._autopilot_side
                    sock = self._autopilot_side if from_autopilot else self._planner_side
                    try:
                        data, sender = sock.recvfrom(65535)
                    except OSError:
                        continue
                    if from_autopilot and self.autopilot_address is None:
                        self.autopilot_address = sender
                    if self.cut(time.monotonic()):
                        self.dropped += 1
                        continue
                    try:
                        if from_autopilot:
                            self._planner_side.sendto(data, planner)
                        elif self.autopilot_address is not None:
                            self._autopilot_side.sendto(data, self.autopilot_address)
                    except OSError:
                        pass
        finally:
            sel.close()


# --- ports ------------------------------------------------------------------------------------
def port_free(port: int, *, kind: int = socket.SOCK_DGRAM, host: str = "127.0.0.1") -> bool:
    """True when `port` (UDP, or TCP with SOCK_STREAM) can be bound on `host` now."""
    probe = socket.socket(socket.AF_INET, kind)
    try:
        if kind == socket.SOCK_STREAM:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        probe.close()


# --- unpacking a SITL build -------------------------------------------------------------------
def default_cache(kind: str) -> Path:
    """``~/.cache/swarmcover/<kind>``, or a folder under the temp directory when home is read-only."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    cache = Path(base) / "swarmcover" / kind
    try:
        cache.mkdir(parents=True, exist_ok=True)
        if os.access(cache, os.W_OK):
            return cache
    except OSError:
        pass
    # A read-only home (some CI runners): unpack under the temp directory instead.
    return Path(tempfile.gettempdir()) / f"swarmcover-{kind}-{os.getuid()}"


def unpack_once(tarball: Path, cache_dir: Path, root_of: Callable[[Path], Path | None]) -> tuple[Path, Path | None]:
    """Unpack `tarball` once into ``cache_dir/<name>-<digest>`` (tarfile's ``data`` filter) and
    return (that folder, ``root_of`` it: the build inside, or None when it holds none)."""
    digest = hashlib.sha256(tarball.read_bytes()).hexdigest()[:16]
    target = cache_dir / f"{tarball.name.removesuffix('.tar.gz')}-{digest}"
    root = root_of(target)
    if root is not None:
        return target, root
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".unpack-", dir=cache_dir))
    try:
        with tarfile.open(tarball, "r:gz") as archive:
            archive.extractall(tmp, filter="data")  # no absolute paths, links out or devices
        try:
            tmp.rename(target)
        except OSError:
            if root_of(target) is None:  # not a concurrent unpacking that won the race
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target, root_of(target)


# --- locating an autopilot build ----------------------------------------------------------------
@dataclass(frozen=True)
class BuildKind:
    """What `locate_build` needs to know of one autopilot's SITL builds."""

    option: str
    """The CLI option naming a build (``--px4``), the field its errors name."""
    env_var: str
    """The environment variable naming one (``SWARMCOVER_PX4_SITL``)."""
    shared_dir: Path
    """Where it is looked for when neither names one (``../shared/px4-sitl``)."""
    label: str
    """What it is called in messages (``PX4 SITL``)."""
    holds: str
    """What a build folder holds, for messages (``bin/px4 and etc/``)."""
    tarball_glob: str
    """A packed build's file name (``px4-*.tar.gz``)."""
    cache_name: str
    """Its folder under the cache (`default_cache`)."""
    how_to_get: str
    """The sentence every error ends with."""
    root_of: Callable[[Path], Path | None]
    """The build folder in or under a folder, or None."""
    error: Callable[[str, str], Exception]
    """The error raised (field, reason)."""


def locate_build(
    kind: BuildKind, path: str | Path | None, *, env: Mapping[str, str] | None = None, cache_dir: Path | None = None
) -> tuple[Path, str]:
    """The build named by `path`, else by ``$<kind.env_var>``, else in `kind.shared_dir`: a build
    folder or one packed build (unpacked once into the cache). Returns (its root, where it was
    found, e.g. ``--px4: /opt/px4``); raises `kind.error` saying where it looked and how to get one."""
    env = os.environ if env is None else env
    if path is not None:
        given, source = Path(path).expanduser(), kind.option
    elif env.get(kind.env_var):
        given, source = Path(env[kind.env_var]).expanduser(), kind.env_var
    else:
        given, source = kind.shared_dir, "default"
    if not given.exists():
        raise kind.error(kind.option, f"no {kind.label} at {given} ({source}); {kind.how_to_get}")
    root = kind.root_of(given) if given.is_dir() else None
    if root is None:
        found = sorted(given.glob(kind.tarball_glob)) if given.is_dir() else [given]
        if len(found) != 1:
            raise kind.error(
                kind.option,
                f"{given} ({source}) holds neither {kind.holds} nor one {kind.tarball_glob}; {kind.how_to_get}",
            )
        target, root = unpack_once(found[0], cache_dir or default_cache(kind.cache_name), kind.root_of)
        if root is None:
            raise kind.error(kind.option, f"{found[0]} holds no {kind.holds} (unpacked in {target})")
    return root, f"{source}: {given}"
