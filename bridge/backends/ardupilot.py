"""The real-ArduPilot backend: one ArduCopter SITL instance (ArduPilot's own physics) per vehicle.

`find_ardupilot` locates an ArduCopter SITL build: ``--ardupilot PATH`` or
``$SWARMCOVER_ARDUPILOT_SITL``, naming a folder holding ``arducopter`` and ``copter.parm``
(ArduPilot's SITL defaults; without them prearm fails on the frame class), a tarball of one, or
a folder holding such a tarball (``../shared/ardupilot-sitl/``, the default next to the source
tree). A tarball is unpacked once into ``~/.cache/swarmcover/ardupilot-sitl/<name>-<digest>``.

`ArduPilotFleet` starts, for every vehicle (see ``../shared/ardupilot-sitl/README.md``)::

    arducopter --model + --speedup 1 --defaults copter.parm --home LAT,LON,ALT,0 -I I --sysid ID
               --serial0 udpclient:127.0.0.1:MONITOR --serial1 udpclient:127.0.0.1:PLANNER

- the planner link is SERIAL1, sending to the vehicle's own ``udpin:`` port: SERIAL1 enforces
  MAVLink 2 signing once a key is set (SERIAL0 never does, by ArduPilot's design);
- SERIAL0 goes to our `ArduPilotMonitor` (`bridge.backends.ardupilot_monitor`; one UDP socket
  per instance), which asks it for SIM_STATE, the simulator's own state
  (`SIM::sim_state_send` in ArduPilot's SITL.cpp: the physics' latitude/longitude as ``lat_int``/``lon_int`` in degE7, altitude AMSL and NED
  velocity), writes it as ground truth in the built-in simulator's CSV columns, judges
  readiness (heartbeat, 3-D GPS fix, home, EKF_STATUS_REPORT using an absolute horizontal
  position and not in constant-position mode, the SYS_STATUS pre-arm bit), mirrors everything
  SERIAL0 says to the GCS watch port (read-only), and is each aircraft's ADS-B receiver:
  ADSB_VEHICLE reports of every other vehicle in range (their own navigation solution,
  GLOBAL_POSITION_INT) go in on SERIAL0 from the aircraft's own system id, component
  MAV_COMP_ID_ADSB (a receiver wired to the autopilot); ArduCopter routes these broadcasts to
  SERIAL1, which is how the planners hear the other swarms (ArduCopter 4.6 with its default
  ADSB_TYPE 0 keeps no traffic list and re-sends nothing itself). Nothing but the planner
  talks to SERIAL1;
- system id = the mission's, instance numbers from `INSTANCE_BASE` up where ArduCopter's own
  ports (TCP 5762+10i and 5763+10i: SERIAL2/3; UDP 5501+10i: RC input) are free, so instances
  of other users on the machine are not disturbed;
- with the mission's ``signing``, the key is installed on every instance once it is ready and
  still disarmed (SETUP_SIGNING on SERIAL0; ArduCopter then signs everything and, on SERIAL1,
  drops unsigned or wrongly signed packets), and the receivers sign their reports with it;
- one working directory each (``eeprom.bin``, ``logs/``, ``terrain/``), removed at `stop()`;
  every process started with PR_SET_PDEATHSIG (`bridge.procs.popen_child`): it ends with us.
"""

from __future__ import annotations

import logging
import math
import shutil
import socket
import subprocess
import tempfile
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from bridge.backends.ardupilot_monitor import ArduPilotMonitor
from bridge.backends.common import (
    DEFAULT_ADSB_RANGE_M,
    DEFAULT_ADSB_RATE_HZ,
    BuildKind,
    LinkCutRelay,
    TrafficPeers,
    TrafficSettings,
    locate_build,
    port_free,
)
from bridge.errors import ConfigError, LinkTimeoutError
from bridge.mavlink.signing import LinkSigning
from bridge.procs import popen_child, stop_child

if TYPE_CHECKING:
    from bridge.mission import MissionPlan

LOG = logging.getLogger(__name__)

#: Environment variable naming the ArduCopter SITL build or tarball.
ARDUPILOT_ENV = "SWARMCOVER_ARDUPILOT_SITL"
#: The source tree's neighbour that holds the project's reference ArduCopter (tests and CI use it).
SHARED_ARDUPILOT_DIR = Path(__file__).resolve().parents[3] / "shared" / "ardupilot-sitl"
#: How a user gets ArduCopter SITL (printed whenever none is found).
HOW_TO_GET_ARDUPILOT = (
    "build ArduCopter SITL (git clone --recursive https://github.com/ArduPilot/ardupilot; cd ardupilot; "
    "./waf configure --board sitl && ./waf copter), copy Tools/autotest/default_params/copter.parm beside "
    "build/sitl/bin/arducopter and pass --ardupilot build/sitl/bin, or set "
    f"{ARDUPILOT_ENV} to that folder or to an ardupilot-sitl-copter-*.tar.gz of it "
    "(see ../shared/ardupilot-sitl/README.md)"
)
#: The first instance number tried: ArduCopter's ports of instance i are 5760+10i.. and 5501+10i.
INSTANCE_BASE = 20
#: Highest instance number whose ports stay below 65535.
INSTANCE_MAX = 5900
#: How long each instance has to sign its traffic after SETUP_SIGNING, s.
SIGNING_SETUP_TIMEOUT_S = 10.0


class ArduPilotNotFoundError(ConfigError):
    """No ArduCopter SITL build where we looked (a usage error: exit 2, nothing started)."""


# --- where ArduPilot comes from ---------------------------------------------------------------
@dataclass(frozen=True)
class ArduPilotInstall:
    """A runnable ArduCopter SITL build."""

    root: Path
    """The folder holding ``arducopter`` and ``copter.parm``."""
    source: str
    """What it was found from (the path given, the environment variable, or the default)."""

    @property
    def arducopter_bin(self) -> Path:
        """The SITL executable."""
        return self.root / "arducopter"

    @property
    def defaults_parm(self) -> Path:
        """ArduPilot's SITL default parameters for a quad."""
        return self.root / "copter.parm"


def find_ardupilot(
    path: str | Path | None = None, *, env: Mapping[str, str] | None = None, cache_dir: Path | None = None
) -> ArduPilotInstall:
    """The build named by `path`, else by ``$SWARMCOVER_ARDUPILOT_SITL``, else ``../shared/ardupilot-sitl``.

    Raises ArduPilotNotFoundError (field ``--ardupilot``) saying where it looked and how to get it.
    """
    root, source = locate_build(ARDUPILOT_BUILD, path, env=env, cache_dir=cache_dir)
    return ArduPilotInstall(root=root, source=source)


def _build_root(folder: Path) -> Path | None:
    candidates = [folder, folder / "bin", *sorted(p for p in folder.glob("*") if p.is_dir())] if folder.is_dir() else []
    for candidate in candidates:
        if (candidate / "arducopter").is_file() and (candidate / "copter.parm").is_file():
            return candidate
    return None


ARDUPILOT_BUILD = BuildKind(
    option="--ardupilot",
    env_var=ARDUPILOT_ENV,
    shared_dir=SHARED_ARDUPILOT_DIR,
    label="ArduCopter SITL",
    holds="arducopter and copter.parm",
    tarball_glob="ardupilot-sitl-copter-*.tar.gz",
    cache_name="ardupilot-sitl",
    how_to_get=HOW_TO_GET_ARDUPILOT,
    root_of=_build_root,
    error=ArduPilotNotFoundError,
)


# --- the fleet --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArduPilotVehicleSpec:
    """One ArduCopter instance to start."""

    name: str
    system_id: int
    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float
    planner_port: int
    """Where SERIAL1 sends (the planner's ``udpin:`` port)."""
    icao_address: int
    """The ICAO address the other vehicles' receivers hear it under."""
    extra_parm: tuple[Path, ...] = ()
    """Parameter files loaded after copter.parm (``--defaults a,b``)."""
    refuse_arm: bool = False
    """A real pre-arm check fails (REFUSE_ARM_PARAMS); readiness does not wait for the pre-arm bit."""
    planner_link_port: int | None = None
    """The planner's own port when a link relay sits between (`planner_port` is then the relay's)."""


#: What makes ArduCopter refuse to arm for `faults.refuse_arm`: an arming voltage above the
#: simulated battery's 12.6 V, so `AP_Arming::battery_checks` fails its pre-arm check (the
#: SYS_STATUS pre-arm bit stays clear and ArduCopter says why in a "PreArm: Battery 1 below
#: minimum arming voltage" STATUSTEXT), as a depleted pack in the field.
REFUSE_ARM_PARAMS = {"BATT_ARM_VOLT": 20.0}
#: Fault knobs the ardupilot backend can honour, and how (the rest are the built-in simulator's own).
ARDUPILOT_FAULTS = {
    "refuse_arm": "a real ArduCopter pre-arm check fails (BATT_ARM_VOLT 20 V, above the battery's 12.6 V)",
    "link_cut_at_s": "the planner link's radio (a relay) goes dead at that time after start",
    "link_cut_for_s": "and stays dead this long",
}


def instance_ports(instance: int) -> tuple[tuple[int, int], ...]:
    """(port, socket type) ArduCopter SITL instance `instance` binds on its own."""
    base = 10 * instance
    return ((5762 + base, socket.SOCK_STREAM), (5763 + base, socket.SOCK_STREAM), (5501 + base, socket.SOCK_DGRAM))


def free_instances(count: int, *, start: int = INSTANCE_BASE) -> list[int]:
    """`count` instance numbers from `start` up whose own ports are free now."""
    out: list[int] = []
    instance = start
    while len(out) < count:
        if instance > INSTANCE_MAX:
            raise ConfigError("swarms", f"no {count} free ArduCopter instance numbers (ports 5501+10i, 5762+10i)")
        if all(port_free(p, kind=k) for p, k in instance_ports(instance)):
            out.append(instance)
        instance += 1
    return out


class ArduPilotFleet:
    """Start, watch and stop one ArduCopter SITL instance per vehicle (see the module docstring)."""

    def __init__(
        self,
        install: ArduPilotInstall,
        vehicles: Sequence[ArduPilotVehicleSpec],
        *,
        gcs_port: int | None = None,
        truth_csv: Path | None = None,
        traffic: TrafficSettings | None = TrafficSettings(),
        log_dir: Path | None = None,
        ready_timeout_s: float = 120.0,
        signing: LinkSigning | None = None,
    ) -> None:
        if not vehicles:
            raise ConfigError("swarms", "no vehicle to start")
        self.install = install
        self.signing = signing
        """The mission's key: installed on every instance (SETUP_SIGNING, while disarmed) once ready."""
        self.vehicles = tuple(vehicles)
        self.gcs_port = gcs_port
        self.truth_csv = truth_csv
        self.traffic_settings = traffic
        self.traffic_peers: list[TrafficPeers] = []
        """Other fleets' vehicles its receivers hear too (a mixed mission; set before `start`)."""
        self.log_dir = log_dir
        self.ready_timeout_s = ready_timeout_s
        self.processes: list[subprocess.Popen[bytes]] = []
        self.instances: list[int] = []
        self.monitor: ArduPilotMonitor | None = None
        self._work = Path(tempfile.mkdtemp(prefix="swarmcover-ardupilot-"))
        self._logs: list[Path] = []
        self._started_s: float | None = None

    def start(self) -> ArduPilotFleet:
        """Start every instance (all at once) and wait until each is ready; on failure stop them all."""
        self._check_ports()
        self._started_s = time.monotonic()
        try:
            self.monitor = ArduPilotMonitor(
                self.vehicles,
                truth_csv=self.truth_csv,
                gcs_port=self.gcs_port,
                traffic=self.traffic_settings,
                signing=self.signing,
                peers=self.traffic_peers,
            ).start()
            self.instances = free_instances(len(self.vehicles))
            for spec, instance in zip(self.vehicles, self.instances):
                self._start_instance(spec, instance, self.monitor.port_of(spec.name))
            self._wait_ready()
            if self.signing is not None:
                self.monitor.install_signing_key(timeout_s=SIGNING_SETUP_TIMEOUT_S)
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        """Stop every instance and the monitor; remove the working directories."""
        for proc, spec in zip(self.processes, self.vehicles):
            stop_child(proc, name=f"ArduCopter {spec.name}")
        if self.monitor is not None:
            self.monitor.stop()
        shutil.rmtree(self._work, ignore_errors=True)

    def __enter__(self) -> ArduPilotFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def pids(self) -> dict[str, int]:
        """Process id of every running instance, by vehicle name."""
        return {s.name: p.pid for s, p in zip(self.vehicles, self.processes) if p.poll() is None}

    def running(self) -> bool:
        """True while every instance lives."""
        return bool(self.processes) and all(p.poll() is None for p in self.processes)

    def _check_ports(self) -> None:
        for spec in self.vehicles:
            port = spec.planner_link_port or spec.planner_port
            if not port_free(port):
                raise ConfigError(f"vehicles ({spec.name})", f"its planner port UDP {port} is taken")

    def _start_instance(self, spec: ArduPilotVehicleSpec, instance: int, monitor_port: int) -> None:
        work = self._work / spec.name
        work.mkdir(parents=True, exist_ok=True)
        extra = list(spec.extra_parm)
        if spec.refuse_arm:
            refuse = work / "refuse-arm.parm"
            refuse.write_text("".join(f"{k} {v}\n" for k, v in REFUSE_ARM_PARAMS.items()), encoding="utf-8")
            extra.append(refuse)
        defaults = ",".join(str(p) for p in (self.install.defaults_parm, *extra))
        log_path = (self.log_dir or self._work) / f"arducopter-{spec.name}.log"
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._logs.append(log_path)
        cmd = [
            str(self.install.arducopter_bin),
            "--model",
            "+",
            "--speedup",
            "1",
            "--defaults",
            defaults,
            "--home",
            f"{spec.home_lat_deg:.9f},{spec.home_lon_deg:.9f},{spec.home_alt_amsl_m:.3f},0",
            f"-I{instance}",
            "--sysid",
            str(spec.system_id),
            "--serial0",
            f"udpclient:127.0.0.1:{monitor_port}",
            "--serial1",
            f"udpclient:127.0.0.1:{spec.planner_port}",
        ]
        with log_path.open("wb") as log:
            proc = popen_child(
                cmd, cwd=work, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )  # a terminal's Ctrl-C reaches us; we stop them in order
        self.processes.append(proc)

    def _wait_ready(self) -> None:
        assert self.monitor is not None
        deadline_s = time.monotonic() + self.ready_timeout_s
        while True:
            dead = [
                (s, p.poll(), log)
                for s, p, log in zip(self.vehicles, self.processes, self._logs)
                if p.poll() is not None
            ]
            if dead:
                spec, code, log = dead[0]
                raise LinkTimeoutError(f"ArduCopter {spec.name} exited with status {code}; see {log}", 0.0)
            waiting = self.monitor.not_ready()
            if not waiting:
                LOG.info(
                    "ArduPilot: %d instances ready after %.1f s",
                    len(self.vehicles),
                    time.monotonic() - (self._started_s or 0.0),
                )
                return
            if time.monotonic() > deadline_s:
                raise LinkTimeoutError(
                    "readiness (heartbeat, GPS, home, EKF position, pre-arm) of ArduCopter " + "; ".join(waiting),
                    self.ready_timeout_s,
                )
            time.sleep(0.2)


# --- a mission's fleet --------------------------------------------------------------------------
def fleet_from_plan(
    plan: MissionPlan,
    install: ArduPilotInstall,
    *,
    truth_csv: Path | None,
    log_dir: Path | None,
    gcs_port: int | None = None,
    relayed: frozenset[str] = frozenset(),
    names: Collection[str] | None = None,
) -> tuple[ArduPilotFleet, list[LinkCutRelay]]:
    """The `ArduPilotFleet` of every vehicle of a resolved mission, and the link relays its
    faults need (vehicles named in `relayed`, ``S1-0``, get one without a schedule, for a caller
    to cut with `LinkCutRelay.cut_now`).

    With `names` (``S1-0``), only those vehicles (the ArduCopter part of a mixed mission).

    Raises ConfigError naming the field when the mission asks what ArduCopter SITL cannot be: a
    non-``udpin:127.0.0.1`` url, a fault knob of the built-in simulator only.
    """
    frame = plan.frame
    if frame is None:
        raise ConfigError(
            "origin", "ArduPilot needs a geographic mission: give origin, or the area in latlon_deg or a file"
        )
    swarm_names = [s.name for s in plan.swarms]
    knobs = dict(plan.sitl)
    specs: list[ArduPilotVehicleSpec] = []
    relays: list[LinkCutRelay] = []
    for v in plan.vehicles:
        if names is not None and f"{v.swarm}-{v.index}" not in names:
            continue  # another autopilot's vehicle (a mixed mission)
        base = f"swarms[{swarm_names.index(v.swarm)}].vehicles[{v.index}]"
        host = v.url.split(":")[1] if v.url.count(":") >= 2 else ""
        if not v.url.startswith("udpin:") or v.port is None or host not in ("127.0.0.1", "localhost", "0.0.0.0"):
            raise ConfigError(
                f"{base}.url", f"ArduCopter SITL sends to 127.0.0.1: give udpin:127.0.0.1:PORT, got {v.url!r}"
            )
        for knob, value in v.faults.items():
            if value is not None and knob not in ARDUPILOT_FAULTS:
                raise ConfigError(
                    f"{base}.faults.{knob}",
                    "a knob of the built-in simulator only; on real ArduCopter "
                    f"the backend offers {', '.join(sorted(ARDUPILOT_FAULTS))}",
                )
        lat, lon, _ = (float(x) for x in frame.enu_to_geodetic([float(v.start_enu_m[0]), float(v.start_enu_m[1]), 0.0]))
        name = f"{v.swarm}-{v.index}"
        planner_port, link_port = int(v.port), None
        if v.faults.get("link_cut_at_s") is not None or name in relayed:
            cut_at_s = v.faults.get("link_cut_at_s")
            relay = LinkCutRelay(
                planner_port=int(v.port),
                cut_at_s=math.inf if cut_at_s is None else float(cut_at_s),
                cut_for_s=v.faults.get("link_cut_for_s"),
                name=name,
            )
            relays.append(relay)
            planner_port, link_port = relay.relay_port, int(v.port)
        specs.append(
            ArduPilotVehicleSpec(
                name=name,
                system_id=int(v.system_id),
                home_lat_deg=lat,
                home_lon_deg=lon,
                home_alt_amsl_m=float(frame.origin.alt_amsl_m),
                planner_port=planner_port,
                icao_address=int(v.icao_address),
                refuse_arm=bool(v.faults.get("refuse_arm")),
                planner_link_port=link_port,
            )
        )
    for knob in ("adsb_pos_noise_m", "adsb_loss", "physics_rate_hz", "telemetry_rate_hz", "seed"):
        if knob in knobs:
            raise ConfigError(
                f"sitl.{knob}",
                "a knob of the built-in simulator only (ArduCopter runs its own physics and telemetry rates)",
            )
    traffic = TrafficSettings(
        range_m=float(knobs.get("adsb_range_m", DEFAULT_ADSB_RANGE_M)),
        rate_hz=float(knobs.get("adsb_rate_hz", DEFAULT_ADSB_RATE_HZ)),
    )
    from bridge.mavlink.signing import link_signing_from_plan

    fleet = ArduPilotFleet(
        install,
        specs,
        gcs_port=knobs.get("gcs_port", gcs_port),
        truth_csv=truth_csv,
        traffic=traffic,
        log_dir=log_dir,
        signing=link_signing_from_plan(plan),
    )
    return fleet, relays
