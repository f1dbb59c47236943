"""The two autopilots the conformance scenarios fly: real PX4 v1.17 SITL and the built-in `sitl/`.

Both give the same thing: vehicles, each with the UDP port it sends to (where a `Client`
listens) and a ground-truth reader independent of what the vehicle reports over MAVLink (PX4's
SIH display link through `bridge.backends.px4_links.TruthMonitor`; the simulator's true state). PX4 is
started with `bridge.backends.px4.Px4Fleet` on instance numbers nobody else on the machine is using
(free ports, no live daemon socket), with no traffic source and no GCS link, so the scenario's
client is the only one talking to it.
"""

from __future__ import annotations

import multiprocessing
import signal
import socket
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from bridge.apps.netports import free_udp_port_block
from bridge.backends.common import ned_from_home_m
from bridge.backends.px4 import Px4Fleet, Px4Install, Px4VehicleSpec, socket_path
from sitl.geodesy import GeodeticPoint
from sitl.manifest import AdsbConfig, manifest_for_count
from sitl.simulator import SimulatorHandle

#: Where every scenario flies (PX4's default SITL home).
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_AMSL_M = 47.397742, 8.545594, 488.0
#: Vehicles of one backend stand this far apart (m, east), so no scenario sees another's vehicle.
SPACING_M = 60.0


@dataclass(frozen=True)
class Truth:
    """Ground truth of one vehicle, in its own local NED frame (origin: its home)."""

    t_s: float
    """When it was read (time.monotonic(), s)."""
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]


#: Truth values per vehicle in the shared array: pos N, E, D, vel N, E, D.
_TRUTH_FIELDS = 6


def _sitl_child(manifest, truth, ready, stop) -> None:  # noqa: ANN001 - multiprocessing objects
    """The simulator in a process of its own (no GIL shared with the clients' threads); its
    truth published into `truth` every 20 ms. Dies with the thread that started it."""
    import ctypes

    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    with SimulatorHandle(manifest) as handle:
        ready.set()
        n = len(manifest.vehicles)
        while not stop.wait(0.02):
            values = []
            for k in range(n):
                t = handle.truth(k + 1)
                values.extend((*t.pos_ned_m, *t.vel_ned_m_s))
            truth[:] = values


class SitlBackend:
    """The built-in simulator, in a child process (see `_sitl_child`)."""

    name = "sitl"

    def __init__(self, count: int) -> None:
        base = free_udp_port_block(count)
        self.ports = [base + i for i in range(count)]
        home = GeodeticPoint(HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_AMSL_M)
        # PX4 emits no traffic of its own: the simulated receivers are off, as on the PX4 side.
        self.manifest = manifest_for_count(
            count, home, spacing_m=SPACING_M, base_port=base, gcs_port=None, adsb=AdsbConfig(range_m=0.0)
        )
        ctx = multiprocessing.get_context("spawn")
        self._truth = ctx.Array("d", count * _TRUTH_FIELDS)
        self._ready, self._stop = ctx.Event(), ctx.Event()
        self._proc = ctx.Process(
            target=_sitl_child,
            args=(self.manifest, self._truth, self._ready, self._stop),
            daemon=True,
            name="conformance-sitl",
        )

    def start(self) -> SitlBackend:
        self._proc.start()
        if not self._ready.wait(30.0):
            self.stop()
            raise RuntimeError("the simulator's process did not start")
        return self

    def stop(self) -> None:
        self._stop.set()
        self._proc.join(timeout=10.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=5.0)

    def system_id(self, index: int) -> int:
        return index + 1

    def truth(self, index: int) -> Truth | None:
        k = index * _TRUTH_FIELDS
        with self._truth.get_lock():
            v = self._truth[k : k + _TRUTH_FIELDS]
        return Truth(time.monotonic(), (v[0], v[1], v[2]), (v[3], v[4], v[5]))


def _instance_free(instance: int) -> bool:
    spec = Px4VehicleSpec("probe", instance, 0.0, 0.0, 0.0, 0, 0)
    if socket_path(instance).exists():
        return False
    for port in (*spec.bound_ports, spec.display_port):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        finally:
            s.close()
    return True


def free_px4_instances(count: int, *, first: int = 20) -> list[int]:
    """`count` PX4 instance numbers whose ports and daemon sockets are free on this machine."""
    out: list[int] = []
    i = first
    while len(out) < count and i < first + 40:
        if _instance_free(i):
            out.append(i)
        i += 1
    if len(out) < count:
        raise RuntimeError(f"no {count} free PX4 instance numbers in {first}..{first + 39}")
    return out


class Px4Backend:
    """Real PX4 v1.17 SITL instances (SIH), through `bridge.backends.px4.Px4Fleet`."""

    name = "px4"

    def __init__(self, install: Px4Install, count: int) -> None:
        base = free_udp_port_block(count)
        self.ports = [base + i for i in range(count)]
        instances = free_px4_instances(count)
        self.specs = []
        for k, (inst, port) in enumerate(zip(instances, self.ports)):
            # Homes laid out like the simulator's: i * SPACING_M east (1e-5 deg of lon ~ 0.75 m here).
            lon = HOME_LON_DEG + k * SPACING_M / (111_320.0 * 0.6763)
            self.specs.append(Px4VehicleSpec(f"c{k}", inst, HOME_LAT_DEG, lon, HOME_ALT_AMSL_M, port, 0xC0FFEE00 + k))
        self.log_dir = Path(tempfile.mkdtemp(prefix="swarmcover-conformance-"))
        self.fleet = Px4Fleet(install, self.specs, gcs_port=None, truth_csv=None, traffic=None, log_dir=self.log_dir)

    def start(self) -> Px4Backend:
        self.fleet.start()
        return self

    def stop(self) -> None:
        self.fleet.stop()

    def system_id(self, index: int) -> int:
        return self.specs[index].system_id

    def sockets_left(self) -> list[Path]:
        return [p for p in (socket_path(s.instance) for s in self.specs) if p.exists()]

    def truth(self, index: int) -> Truth | None:
        spec = self.specs[index]
        assert self.fleet.monitor is not None
        tr = self.fleet.monitor.latest().get(spec.name)
        if tr is None:
            return None
        return Truth(
            tr.received_s,
            ned_from_home_m(tr, (spec.home_lat_deg, spec.home_lon_deg, spec.home_alt_amsl_m)),
            tuple(tr.vel_ned_m_s),
        )
