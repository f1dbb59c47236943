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

Beside the instances run two helpers that stand in for hardware a real vehicle carries, the
ground truth (`TruthMonitor`) and the ADS-B receivers (`TrafficSource`): `bridge.backends.px4_links`.

`stop()` ends every instance (SIGTERM, then SIGKILL) and removes its daemon socket
(``px4-sock-I`` in the temp directory); it runs on exit, Ctrl-C, SIGTERM and errors.
"""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
import socket
import subprocess
import tempfile
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bridge.backends.common import (
    DEFAULT_ADSB_RANGE_M,
    DEFAULT_ADSB_RATE_HZ,
    BuildKind,
    LinkCutRelay,
    TrafficPeers,
    TrafficSettings,
    locate_build,
)
from bridge.backends.px4_links import (
    GCS_LOCAL_BASE,
    GIMBAL_LOCAL_BASE,
    OFFBOARD_LOCAL_BASE,
    PAYLOAD_LOCAL_BASE,
    SIH_DISPLAY_LOCAL_BASE,
    SIH_DISPLAY_REMOTE_BASE,
    TrafficSource,
    TruthMonitor,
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

#: The airframe and simulator PX4 runs: the SIH quadrotor (no Gazebo).
SIH_AUTOSTART = "10040"
SIH_MODEL = "sihsim_quadx"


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


def find_px4(
    path: str | Path | None = None, *, env: Mapping[str, str] | None = None, cache_dir: Path | None = None
) -> Px4Install:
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


PX4_BUILD = BuildKind(
    option="--px4",
    env_var=PX4_ENV,
    shared_dir=SHARED_PX4_DIR,
    label="PX4 SITL",
    holds="bin/px4 and etc/",
    tarball_glob="px4-*.tar.gz",
    cache_name="px4-sitl",
    how_to_get=HOW_TO_GET_PX4,
    root_of=_build_root,
    error=Px4NotFoundError,
)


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
        return (
            OFFBOARD_LOCAL_BASE + i,
            GCS_LOCAL_BASE + i,
            SIH_DISPLAY_LOCAL_BASE + i,
            PAYLOAD_LOCAL_BASE + i,
            GIMBAL_LOCAL_BASE + i,
        )

    @property
    def display_port(self) -> int:
        """Where its SIH display link sends (our ground-truth socket)."""
        return SIH_DISPLAY_REMOTE_BASE + self.instance


class Px4Fleet:
    """Start, watch and stop one PX4 SITL instance per vehicle (see the module docstring)."""

    def __init__(
        self,
        install: Px4Install,
        vehicles: Sequence[Px4VehicleSpec],
        *,
        gcs_port: int | None = 14550,
        truth_csv: Path | None = None,
        traffic: TrafficSettings | None = TrafficSettings(),
        log_dir: Path | None = None,
        ready_timeout_s: float = 90.0,
    ) -> None:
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
                self.traffic = TrafficSource(
                    self.vehicles, self.monitor, self.traffic_settings, peers=self.traffic_peers
                ).start()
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
        for spec in self.vehicles[: len(self.processes)]:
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
            for port, what in (
                (spec.offboard_remote_port, "its planner port"),
                (spec.display_port, "its display port"),
            ):
                if port in own:
                    raise ConfigError(
                        f"vehicles ({spec.name})",
                        f"{what} {port} is one PX4 instance {own[port]} binds; choose url ports "
                        f"outside PX4's {sorted(own)[0]}-{sorted(own)[-1]}",
                    )
            if not self.install.remote_ports and spec.offboard_remote_port != _upstream_offboard_port(spec.instance):
                raise ConfigError(
                    f"vehicles ({spec.name})",
                    f"this PX4 build ({self.install.root}) cannot send to port "
                    f"{spec.offboard_remote_port}: its px4-rc.mavlink has no PX4_OFFBOARD_REMOTE_PORT "
                    f"(apply ../shared/px4-sitl/patches/px4-rc.mavlink-ports.patch) or use "
                    f"udpin:127.0.0.1:{_upstream_offboard_port(spec.instance)}",
                )
        for spec in self.vehicles:
            sock = socket_path(spec.instance)
            if sock.exists():
                if _socket_alive(sock):
                    raise ConfigError(
                        f"vehicles ({spec.name})",
                        f"a PX4 instance {spec.instance} is already running on this machine ({sock}); stop it first",
                    )
                sock.unlink(missing_ok=True)  # left by an instance that was killed

    def _start_instance(self, spec: Px4VehicleSpec) -> None:
        work = self._work / f"instance-{spec.instance}"
        work.mkdir(parents=True, exist_ok=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}
        dropped = sorted(k for k in os.environ if k.startswith("PX4_"))
        if dropped and spec.instance == self.vehicles[0].instance:
            LOG.warning("PX4 variables of this shell not passed to the instances: %s", ", ".join(dropped))
        env.update(
            {
                "PX4_SYS_AUTOSTART": SIH_AUTOSTART,
                "PX4_SIMULATOR": "sihsim",
                "PX4_SIM_MODEL": SIH_MODEL,
                "HEADLESS": "1",
                "PX4_HOME_LAT": f"{spec.home_lat_deg:.9f}",
                "PX4_HOME_LON": f"{spec.home_lon_deg:.9f}",
                "PX4_HOME_ALT": f"{spec.home_alt_amsl_m:.3f}",
                "PX4_OFFBOARD_REMOTE_PORT": str(spec.offboard_remote_port),
                "PX4_PARAM_SDLOG_MODE": "-1",  # no ulog files
            }
        )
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
                [str(self.install.px4_bin), "-i", str(spec.instance), "-d", "-w", str(work), str(self.install.etc_dir)],
                cwd=work,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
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
                raise LinkTimeoutError(
                    f"PX4 instance {spec.instance} ({spec.name}) exited with status {code}; "
                    f"see {self._logs[self.vehicles.index(spec)]}",
                    0.0,
                )
            waiting = self.monitor.not_ready()
            if not waiting:
                LOG.info(
                    "PX4: %d instances ready after %.1f s",
                    len(self.vehicles),
                    time.monotonic() - (self._started_s or 0.0),
                )
                return
            if time.monotonic() > deadline_s:
                raise LinkTimeoutError(
                    "readiness (heartbeat, 3-D GPS fix, home) of PX4 " + "; ".join(waiting), self.ready_timeout_s
                )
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


# --- a mission's fleet --------------------------------------------------------------------------
#: Fault knobs the px4 backend can honour, and how (the rest are the built-in simulator's own).
PX4_FAULTS = {
    "refuse_arm": "a real PX4 prearm check fails (COM_ARM_ODID=2: no Remote ID module)",
    "link_cut_at_s": "the offboard link's radio (a relay) goes dead at that time after start",
    "link_cut_for_s": "and stays dead this long",
}


def sih_start_enu_m(plan: MissionPlan, spec: Px4VehicleSpec) -> tuple[float, float]:
    """Where PX4 SITL really starts a vehicle, mission ENU metres: `px4-rc.sihsim` sets
    `SIH_LOC_LAT0` / `SIH_LOC_LON0` from `PX4_HOME_LAT` / `PX4_HOME_LON`, and they are float
    parameters, so the home is rounded to float32 (up to 0.21 m north at 52.5 deg N; Example 2's
    PX4 starts were measured off by exactly that, docs/SITL.md)."""
    assert plan.frame is not None
    e, n, _ = plan.frame.geodetic_to_enu(
        float(np.float32(spec.home_lat_deg)), float(np.float32(spec.home_lon_deg)), spec.home_alt_amsl_m
    )
    return float(e), float(n)


def _check_sih_starts(plan: MissionPlan, specs: Sequence[Px4VehicleSpec]) -> None:
    """Refuse a mission whose discs would overlap where PX4 SITL really starts them (the mission's
    own starts are checked in `resolve`; float32 homes move them by up to a few decimetres)."""
    radius_of = {s.name: s.radius_m for s in plan.swarm_params}
    swarm_names = [s.name for s in plan.swarms]
    by_name = {f"{v.swarm}-{v.index}": v for v in plan.vehicles}
    placed = [(spec.name, np.array(sih_start_enu_m(plan, spec)), radius_of[by_name[spec.name].swarm]) for spec in specs]
    for b in range(1, len(placed)):
        name_b, pos_b, r_b = placed[b]
        for a in range(b):
            name_a, pos_a, r_a = placed[a]
            d = float(np.linalg.norm(pos_a - pos_b))
            if d < r_a + r_b:
                v = by_name[name_b]
                raise ConfigError(
                    f"swarms[{swarm_names.index(v.swarm)}].vehicles[{v.index}]",
                    f"on PX4 SITL {name_b}'s disc would overlap {name_a}'s at the start: SIH keeps each "
                    f"home in float32 (SIH_LOC_LAT0/LON0), which puts their centres {d:.3f} m apart "
                    f"against a radii sum of {r_a + r_b:.3f} m; space the starts a few decimetres more",
                )


def fleet_from_plan(
    plan: MissionPlan,
    install: Px4Install,
    *,
    truth_csv: Path | None,
    log_dir: Path | None,
    gcs_port: int | None = 14550,
    relayed: frozenset[str] = frozenset(),
    names: Collection[str] | None = None,
) -> tuple[Px4Fleet, list[LinkCutRelay]]:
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
            raise ConfigError(
                f"{base}.system_id",
                f"PX4 SITL gives instance {instance} system id {instance + 1} "
                f"(its startup script sets MAV_SYS_ID), not {v.system_id}",
            )
        host = v.url.split(":")[1] if v.url.count(":") >= 2 else ""
        if not v.url.startswith("udpin:") or v.port is None or host not in ("127.0.0.1", "localhost", "0.0.0.0"):
            raise ConfigError(f"{base}.url", f"PX4 SITL sends to 127.0.0.1: give udpin:127.0.0.1:PORT, got {v.url!r}")
        params: dict[str, float | int] = {}
        for knob, value in v.faults.items():
            if value is None:
                continue
            if knob not in PX4_FAULTS:
                raise ConfigError(
                    f"{base}.faults.{knob}",
                    "a knob of the built-in simulator only; on real PX4 "
                    f"the backend offers {', '.join(sorted(PX4_FAULTS))}",
                )
        if v.faults.get("refuse_arm"):
            params["COM_ARM_ODID"] = 2
        lat, lon, _ = (float(x) for x in frame.enu_to_geodetic([float(v.start_enu_m[0]), float(v.start_enu_m[1]), 0.0]))
        remote_port = int(v.port)
        name = f"{v.swarm}-{v.index}"
        if v.faults.get("link_cut_at_s") is not None or name in relayed:
            cut_at_s = v.faults.get("link_cut_at_s")
            relay = LinkCutRelay(
                planner_port=int(v.port),
                autopilot_address=("127.0.0.1", OFFBOARD_LOCAL_BASE + instance),
                cut_at_s=math.inf if cut_at_s is None else float(cut_at_s),
                cut_for_s=v.faults.get("link_cut_for_s"),
                name=name,
            )
            relays.append(relay)
            remote_port = relay.relay_port
        specs.append(
            Px4VehicleSpec(
                name=name,
                instance=instance,
                home_lat_deg=lat,
                home_lon_deg=lon,
                home_alt_amsl_m=float(frame.origin.alt_amsl_m),
                offboard_remote_port=remote_port,
                icao_address=int(v.icao_address),
                params=params,
            )
        )
    _check_sih_starts(plan, specs)
    traffic = TrafficSettings(
        range_m=float(knobs.get("adsb_range_m", DEFAULT_ADSB_RANGE_M)),
        rate_hz=float(knobs.get("adsb_rate_hz", DEFAULT_ADSB_RATE_HZ)),
    )
    for knob in ("adsb_pos_noise_m", "adsb_loss", "physics_rate_hz", "telemetry_rate_hz", "seed", "faults"):
        if knob in knobs and knob != "faults":
            raise ConfigError(
                f"sitl.{knob}", "a knob of the built-in simulator only (PX4 runs its own physics and telemetry rates)"
            )
    fleet = Px4Fleet(
        install, specs, gcs_port=knobs.get("gcs_port", gcs_port), truth_csv=truth_csv, traffic=traffic, log_dir=log_dir
    )
    return fleet, relays
