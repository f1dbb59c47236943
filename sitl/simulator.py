"""The simulator: many vehicles, one event loop, one UDP socket per vehicle.

`Simulator.run()` is a single-threaded loop over a `selectors` selector: it reads whatever the
vehicles' sockets hold, ticks the physics of every vehicle at the fixed rate, sends each
vehicle's due telemetry and ADS-B traffic, and writes ground truth. `SimulatorHandle` runs it in
a background thread for tests and exposes the true states (`truth(system_id)`).

Determinism: physics runs at exact multiples of `1 / physics_rate_hz` of simulation time, and
all randomness (loss, noise) comes from `numpy.random.Generator`s seeded from `(seed,
system_id)`; only the interleaving of inbound messages with ticks depends on the wall clock.
"""

from __future__ import annotations

import csv
import logging
import selectors
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

import numpy as np

from sitl.adsb import adsb_report, neighbours_within
from sitl.geodesy import GeodeticPoint, LocalFrame
from sitl.link import UdpLink
from sitl.manifest import Manifest
from sitl.vehicle import SimVehicle, TruthSample

LOG = logging.getLogger(__name__)

#: Ticks the loop may run back to back to catch up after a stall, before it skips time.
MAX_CATCH_UP_TICKS = 10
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
_TRUTH_FLUSH_INTERVAL_S = 1.0
SETPOINT_LOG_HEADER = ("time_s", "monotonic_s", "system_id", "msg")
#: Messages the setpoint log records (the offboard setpoint stream PX4 watches).
_SETPOINT_TYPES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"})


class Simulator:
    """All vehicles of a manifest. Create, `open()` (binds sockets), `run(stop)`, `close()`."""

    def __init__(self, manifest: Manifest, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.manifest = manifest
        self._clock = clock
        self.dt_s = 1.0 / manifest.physics_rate_hz
        self.vehicles: list[SimVehicle] = []
        self.links: list[UdpLink] = []
        self._selector: selectors.BaseSelector | None = None
        self.tick = 0
        self.start_monotonic_s = 0.0
        self.ticks_skipped = 0
        self.wall_start_s = 0.0
        self._world = LocalFrame(manifest.vehicles[0].home)
        self._next_adsb_s: list[float] = []
        self._adsb_rngs: list[np.random.Generator] = []
        self._truth_file: IO[str] | None = None
        self._truth_writer = None
        self._setpoint_file: IO[str] | None = None
        self._setpoint_writer = None
        self._next_truth_s = 0.0
        self._last_flush_s = 0.0
        self._truths: dict[int, TruthSample] = {}
        self._failures_logged: set[tuple[int, str]] = set()
        self.started = threading.Event()

    # --- lifecycle -----------------------------------------------------------------------

    def open(self) -> None:
        """Bind every vehicle's socket (raises OSError if a port is taken) and open the CSV."""
        m = self.manifest
        try:
            for cfg in m.vehicles:
                # Per vehicle, independent of the others: (seed, system_id) -> three streams.
                link_rng, veh_rng, adsb_rng = (
                    np.random.default_rng(s) for s in np.random.SeedSequence([m.seed, cfg.system_id]).spawn(3)
                )
                key = bytes.fromhex(cfg.signing_key_hex) if cfg.signing_key_hex else None
                link = UdpLink(
                    cfg.system_id,
                    client_port=cfg.port,
                    client_host=cfg.host,
                    bind_host=m.bind_host,
                    bind_port=cfg.bind_port,
                    gcs_port=m.gcs_port,
                    loss_in=cfg.faults.loss_in,
                    loss_out=cfg.faults.loss_out,
                    latency_s=cfg.faults.latency_s,
                    rng=link_rng,
                    signing_key=key,
                )
                self.links.append(link)
                vehicle = SimVehicle(cfg, rng=veh_rng, telemetry_rate_hz=m.telemetry_rate_hz)
                self._adsb_rngs.append(adsb_rng)
                self.vehicles.append(vehicle)
        except Exception:
            self.close()
            raise
        self._selector = selectors.DefaultSelector()
        for index, link in enumerate(self.links):
            self._selector.register(link.sock, selectors.EVENT_READ, index)
        # Each vehicle's next ADS-B broadcast (the transmitter's schedule, phases staggered).
        self._next_adsb_s = [(i * 0.0173) % (1.0 / m.adsb.rate_hz) for i in range(len(self.vehicles))]
        if m.ground_truth_csv:
            path = Path(m.ground_truth_csv)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._truth_file = path.open("w", newline="", encoding="utf-8")
            self._truth_writer = csv.writer(self._truth_file)
            self._truth_writer.writerow(TRUTH_CSV_HEADER)
        if m.setpoint_log_csv:
            path = Path(m.setpoint_log_csv)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._setpoint_file = path.open("w", newline="", encoding="utf-8")
            self._setpoint_writer = csv.writer(self._setpoint_file)
            self._setpoint_writer.writerow(SETPOINT_LOG_HEADER)
        self._publish_truth()

    def close(self) -> None:
        if self._selector is not None:
            self._selector.close()
            self._selector = None
        for link in self.links:
            link.close()
        if self._truth_file is not None:
            self._truth_file.close()
            self._truth_file = None
        if self._setpoint_file is not None:
            self._setpoint_file.close()
            self._setpoint_file = None

    # --- the loop ------------------------------------------------------------------------

    def wall_elapsed_s(self) -> float:
        """Wall-clock seconds since run() started."""
        return self._clock() - self.wall_start_s

    def sim_time_s(self) -> float:
        """Simulation time now (s): continuous, for timestamping inbound messages."""
        return self._clock() - self.start_monotonic_s

    def run(self, stop: threading.Event) -> None:
        """Run until `stop` is set."""
        assert self._selector is not None, "open() first"
        self.start_monotonic_s = self._clock()
        self.wall_start_s = self.start_monotonic_s
        self.started.set()
        while not stop.is_set():
            next_tick_s = (self.tick + 1) * self.dt_s
            wake_s = next_tick_s
            for link in self.links:
                due = link.next_due_s()
                if due is not None and due < wake_s:
                    wake_s = due
            timeout = wake_s - self.sim_time_s()
            events = self._selector.select(timeout if timeout > 0.0 else 0.0)
            now_s = self.sim_time_s()
            for key, _ in events:
                self._deliver(key.data, self.links[key.data].receive(now_s), now_s)
            for index, link in enumerate(self.links):
                if link.next_due_s() is not None:
                    self._deliver(index, link.service(now_s), now_s)
            behind = 0
            while self.sim_time_s() >= (self.tick + 1) * self.dt_s:
                if behind >= MAX_CATCH_UP_TICKS:
                    # Stalled too long: skip the lost time rather than run a burst of ticks.
                    lost = int(self.sim_time_s() / self.dt_s) - self.tick
                    self.ticks_skipped += lost
                    self.start_monotonic_s += lost * self.dt_s
                    break
                self._tick()
                behind += 1

    def _deliver(self, index: int, messages: list, now_s: float) -> None:
        vehicle = self.vehicles[index]
        for msg, addr in messages:
            if self._setpoint_writer is not None and msg.get_type() in _SETPOINT_TYPES:
                # Receive side: when this loop read the socket, in simulation time and on the
                # wall clock (simulation time loses the ticks skipped after a stall, so jitter
                # is measured on the wall clock).
                self._setpoint_writer.writerow(
                    (f"{now_s:.6f}", f"{self._clock():.6f}", vehicle.system_id, msg.get_type())
                )
            vehicle.handle(msg, addr, now_s)

    def _tick(self) -> None:
        self.tick += 1
        t = self.tick * self.dt_s
        for vehicle in self.vehicles:
            try:
                vehicle.physics(t, self.dt_s)
            except Exception:
                self._vehicle_failed(vehicle, "physics")
        self._publish_truth()
        adsb_due = self._adsb_due(t)
        for index, (vehicle, link) in enumerate(zip(self.vehicles, self.links)):
            cut = vehicle.link_cut(t)
            link.inbound_enabled = not cut
            link.outbound_enabled = not (cut or vehicle.silent)
            try:
                messages = vehicle.telemetry(t)
                if adsb_due is not None and adsb_due[index] is not None:
                    messages.extend(adsb_due[index])
                if messages:
                    link.send(messages, t)
            except Exception:
                self._vehicle_failed(vehicle, "telemetry")
            link.service(t)
        self._write_truth(t)

    def _vehicle_failed(self, vehicle: SimVehicle, stage: str) -> None:
        # One vehicle's bug must not stop the others: log (once per vehicle and stage), go on.
        vehicle.events.handler_errors += 1
        key = (vehicle.system_id, stage)
        if key not in self._failures_logged:
            self._failures_logged.add(key)
            LOG.exception("vehicle %d: %s failed (logged once)", vehicle.system_id, stage)

    # --- ADS-B ---------------------------------------------------------------------------

    def _adsb_due(self, t: float) -> list | None:
        """The ADSB_VEHICLE messages each vehicle's link relays now (None: nobody broadcast).

        The schedule is the transmitter's, as ADS-B's is: each vehicle broadcasts its position
        every `1 / rate_hz` s (phases staggered), and every receiver within range hears that
        one broadcast in the same tick, with the same content (its position noise is the
        transmitter's, drawn once a broadcast); each receiver may lose it (`loss`, its own
        draw). So the copies one planner gets through several of its vehicles are one report,
        as on real autopilots.
        """
        adsb = self.manifest.adsb
        if adsb.range_m <= 0.0 or len(self.vehicles) < 2:
            return None
        due = [t + 1e-9 >= nxt for nxt in self._next_adsb_s]
        if not any(due):
            return None
        truths = [self._truths[v.system_id] for v in self.vehicles]
        world = np.array([self._world.to_ned(_geo(tr)) for tr in truths])
        near = neighbours_within(world, adsb.range_m)
        period = 1.0 / adsb.rate_hz
        out: list = [None] * len(self.vehicles)
        for j, sender in enumerate(self.vehicles):
            if not due[j]:
                continue
            self._next_adsb_s[j] += period
            if self._next_adsb_s[j] <= t:
                self._next_adsb_s[j] = t + period
            noise = (0.0, 0.0, 0.0)
            if adsb.pos_noise_m > 0.0:
                n = self._adsb_rngs[j].normal(0.0, adsb.pos_noise_m, 3)
                noise = (float(n[0]), float(n[1]), float(n[2]))
            report = adsb_report(
                system_id=sender.system_id,
                name=sender.config.name,
                point=_geo(truths[j]),
                vel_ned_m_s=sender.reported_vel_ned_m_s(),
                frame=sender.frame,
                noise_ned_m=noise,
            )
            for i in np.flatnonzero(near[:, j]):
                if adsb.loss > 0.0 and self._adsb_rngs[i].random() < adsb.loss:
                    continue
                if out[i] is None:
                    out[i] = []
                out[i].append(report)
        return out

    # --- ground truth --------------------------------------------------------------------

    def _publish_truth(self) -> None:
        # Replacing dict values is atomic under the GIL: readers in other threads see a whole
        # frozen TruthSample, old or new.
        for vehicle in self.vehicles:
            self._truths[vehicle.system_id] = vehicle.truth()

    def truth(self, system_id: int) -> TruthSample:
        return self._truths[system_id]

    def _write_truth(self, t: float) -> None:
        if self._truth_writer is None or t + 1e-9 < self._next_truth_s:
            return
        self._next_truth_s += 1.0 / self.manifest.ground_truth_rate_hz
        for tr in self._truths.values():
            n, e, d = tr.pos_ned_m
            vn, ve, vd = tr.vel_ned_m_s
            self._truth_writer.writerow(
                (
                    f"{tr.time_s:.3f}",
                    tr.system_id,
                    f"{tr.lat_deg:.9f}",
                    f"{tr.lon_deg:.9f}",
                    f"{tr.alt_amsl_m:.3f}",
                    f"{n:.3f}",
                    f"{e:.3f}",
                    f"{d:.3f}",
                    f"{vn:.3f}",
                    f"{ve:.3f}",
                    f"{vd:.3f}",
                    tr.mode,
                    int(tr.armed),
                )
            )
        if t - self._last_flush_s >= _TRUTH_FLUSH_INTERVAL_S and self._truth_file is not None:
            self._truth_file.flush()
            self._last_flush_s = t


def _geo(truth: TruthSample) -> GeodeticPoint:
    return GeodeticPoint(truth.lat_deg, truth.lon_deg, truth.alt_amsl_m)


class SimulatorHandle:
    """Run a simulator in a background thread (for tests): `with SimulatorHandle(m) as sim:`."""

    def __init__(self, manifest: Manifest) -> None:
        self.simulator = Simulator(manifest)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> SimulatorHandle:
        self.simulator.open()  # in the caller's thread, so a busy port raises here
        self._thread = threading.Thread(target=self._run, name="sitl", daemon=True)
        self._thread.start()
        if not self.simulator.started.wait(5.0):
            raise RuntimeError("simulator thread did not start")
        return self

    def _run(self) -> None:
        try:
            self.simulator.run(self._stop)
        except BaseException as exc:  # surfaced to the test through .error
            self.error = exc
            LOG.exception("simulator loop died")

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        self.simulator.close()

    def __enter__(self) -> SimulatorHandle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- views for tests -----------------------------------------------------------------

    def truth(self, system_id: int) -> TruthSample:
        """The latest true state of vehicle `system_id`."""
        return self.simulator.truth(system_id)

    def vehicle(self, system_id: int) -> SimVehicle:
        """The vehicle object (read its counters; do not mutate it from another thread)."""
        for v in self.simulator.vehicles:
            if v.system_id == system_id:
                return v
        raise KeyError(system_id)

    def link(self, system_id: int) -> UdpLink:
        for v, link in zip(self.simulator.vehicles, self.simulator.links):
            if v.system_id == system_id:
                return link
        raise KeyError(system_id)

    def bound_port(self, system_id: int) -> int:
        return self.link(system_id).bound_port

    @property
    def start_monotonic_s(self) -> float:
        """time.monotonic() at simulation time 0 (time_boot_ms 0 before any reboot)."""
        return self.simulator.start_monotonic_s
