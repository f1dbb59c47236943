"""The end-to-end demo: a mission flown on its backend's vehicles by one planner process per swarm
(`bridge.apps.supervise`).

`run_demo` adds the built-in simulator (`bridge.backends.builtin`) for every vehicle, flies every
swarm to convergence with landing, and writes into the output directory:

- ``summary.json``: the keys of `simulate`'s summary computed from the simulator's ground truth
  (the planner-controlled part of the flight, sampled at 10 Hz), plus per-vehicle link
  statistics, each swarm's flight report, and the agreement with the offline `simulate` of the
  same mission;
- ``flight.csv`` (the ground-truth trajectory in `trajectory.csv`'s columns), ``flight.png``,
  ``flight.geojson`` (area and trajectories), ``truth.csv`` (the simulator's raw ground
  truth), ``tlogs/<vehicle>.tlog`` (what pymavlink's tools and QGroundControl read),
  ``logs/`` (each process's JSON-lines log) and ``sitl.log``.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bridge.apps.flown import (
    agreement_with_simulate,
    check_tlog,
    contacts_3d,
    offboard_window,
    read_ground_truth,
    truth_result,
)
from bridge.apps.resources import shipped_config
from bridge.apps.supervise import SwarmProcessError, supervise_swarms
from bridge.errors import ConfigError, SwarmcoverError

if TYPE_CHECKING:
    from collections.abc import Callable

    from bridge.backends.ardupilot import ArduPilotFleet
    from bridge.backends.ardupilot_monitor import ArduPilotMonitor
    from bridge.backends.builtin import SimulatorProcess
    from bridge.backends.common import LinkCutRelay, TruthRecorder, TruthRow, TruthSample
    from bridge.backends.px4 import Px4Fleet
    from bridge.backends.px4_links import TruthMonitor
    from bridge.mission import MissionPlan
    from bridge.web.address import WebAddress

LOG = logging.getLogger(__name__)

#: The README's main command flies this mission when given none.
DEFAULT_DEMO_MISSION = shipped_config("paper_example2_geo.yaml")
# --- the demo --------------------------------------------------------------------------------
#: The backends `demo`, `sitl` and `faults` fly on.
AUTOPILOTS = ("builtin", "px4", "ardupilot")
#: The real autopilots a mission may mix (``--autopilot S1=px4,S2=ardupilot``).
REAL_AUTOPILOTS = ("px4", "ardupilot")
#: What each real backend is called in messages and in the process table.
_LABELS = {"px4": "real PX4 v1.17 SITL (SIH)", "ardupilot": "real ArduCopter 4.6 SITL"}
_PROCESS_PREFIX = {"px4": "px4", "ardupilot": "arducopter"}


def autopilots_of_vehicles(plan: MissionPlan, autopilot: str) -> dict[str, str]:
    """Which backend flies each vehicle (``S1-0`` -> ``px4``), from ``--autopilot``.

    `autopilot` is one backend for every vehicle (``builtin``, ``px4``, ``ardupilot``), or a
    mix of the real ones by swarm or by vehicle: ``S1=px4,S2=ardupilot`` or
    ``S1=px4,S1-1=ardupilot,S2=ardupilot`` (a vehicle's entry wins over its swarm's). Every
    vehicle must be given one; a ConfigError naming ``--autopilot`` otherwise.
    """
    names = [f"{v.swarm}-{v.index}" for v in plan.vehicles]
    if "=" not in autopilot:
        if autopilot not in AUTOPILOTS:
            raise ConfigError(
                "--autopilot",
                f"unknown autopilot {autopilot!r}; choose one of {', '.join(AUTOPILOTS)}, "
                "or mix the real ones by swarm: S1=px4,S2=ardupilot",
            )
        return dict.fromkeys(names, autopilot)
    swarms = {s.name for s in plan.swarms}
    by_swarm: dict[str, str] = {}
    by_vehicle: dict[str, str] = {}
    for item in autopilot.split(","):
        key, sep, kind = (part.strip() for part in item.partition("="))
        if not sep or not key or not kind:
            raise ConfigError("--autopilot", f"{item!r} is not NAME=AUTOPILOT (e.g. S1=px4,S2=ardupilot)")
        if kind not in REAL_AUTOPILOTS:
            raise ConfigError(
                "--autopilot",
                f"{key}={kind}: a mix takes {' or '.join(REAL_AUTOPILOTS)} (the built-in "
                "simulator cannot hear real autopilots' traffic, nor they its)",
            )
        table = by_swarm if key in swarms else by_vehicle if key in names else None
        if table is None:
            raise ConfigError(
                "--autopilot",
                f"{key!r} is neither a swarm ({', '.join(sorted(swarms))}) nor a vehicle of the mission (e.g. S1-0)",
            )
        if key in table:
            raise ConfigError("--autopilot", f"{key} is given twice")
        table[key] = kind
    out = {}
    for v, name in zip(plan.vehicles, names):
        chosen = by_vehicle.get(name) or by_swarm.get(v.swarm)
        if chosen is None:
            raise ConfigError(
                "--autopilot", f"vehicle {name} has no autopilot: name its swarm {v.swarm} or the vehicle"
            )
        out[name] = chosen
    return out


class Backend:
    """The vehicles a demo flies: the built-in simulator, or real PX4 and/or ArduCopter instances
    (a mixed mission runs both kinds, each hearing the other's traffic, into one ground truth)."""

    def __init__(
        self,
        plan: MissionPlan,
        autopilot: str,
        out: Path,
        *,
        px4_path: str | None = None,
        gcs_port: int | None = None,
        truth_csv: Path | None = None,
        relayed: frozenset[str] = frozenset(),
        ardupilot_path: str | None = None,
    ) -> None:
        kinds = autopilots_of_vehicles(plan, autopilot)
        used = [k for k in AUTOPILOTS if k in kinds.values()]
        self.plan = plan
        self.autopilot = autopilot
        self.kinds = kinds
        """The backend of each vehicle, by name (``S1-0`` -> ``px4``)."""
        self.out = out
        self.truth_csv = truth_csv or out / "truth.csv"
        self._sim: SimulatorProcess | None = None
        self._fleets: dict[str, Px4Fleet | ArduPilotFleet] = {}
        self._relays: list[LinkCutRelay] = []
        self._recorder: TruthRecorder | None = None
        mixed = len(used) > 1
        own_truth = None if mixed else self.truth_csv  # a mix writes one CSV from both (TruthRecorder)
        descriptions = []
        if used == ["builtin"]:
            from bridge.backends.builtin import build_manifest, write_manifest

            manifest = build_manifest(plan, ground_truth_csv=self.truth_csv, gcs_port=gcs_port)
            self._manifest_path = write_manifest(manifest, out / "sitl_manifest.json")
            ports = [v["port"] for v in manifest["vehicles"]]
            self.description = f"the built-in simulator on UDP 127.0.0.1:{min(ports)}-{max(ports)}"
            self.label = "the built-in simulator"
            return
        if "ardupilot" in used:
            from bridge.backends.ardupilot import find_ardupilot
            from bridge.backends.ardupilot import fleet_from_plan as ardupilot_fleet

            ap_install = find_ardupilot(ardupilot_path)  # ConfigError (exit 2) naming --ardupilot
            names = {n for n, k in kinds.items() if k == "ardupilot"}
            self._fleets["ardupilot"], ap_relays = ardupilot_fleet(
                plan,
                ap_install,
                truth_csv=own_truth,
                log_dir=out / "ardupilot",
                gcs_port=gcs_port,
                relayed=relayed & names,
                names=names,
            )
            self._relays += ap_relays
            descriptions.append(
                f"{len(names)} real ArduCopter SITL instances (ArduPilot's physics) from "
                f"{ap_install.root}, planner links (SERIAL1) to UDP 127.0.0.1:"
                f"{self._port_range(names)}"
            )
        if "px4" in used:
            from bridge.backends.px4 import find_px4, fleet_from_plan

            install = find_px4(px4_path)  # ConfigError (exit 2) naming --px4 when there is none
            names = {n for n, k in kinds.items() if k == "px4"}
            self._fleets["px4"], px4_relays = fleet_from_plan(
                plan,
                install,
                truth_csv=own_truth,
                log_dir=out / "px4",
                gcs_port=gcs_port or 14550,
                relayed=relayed & names,
                names=names,
            )
            self._relays += px4_relays
            descriptions.append(
                f"{len(names)} real PX4 SITL instances (SIH physics) from {install.root}, "
                f"offboard links to UDP 127.0.0.1:{self._port_range(names)}"
            )
        self.description = " and ".join(descriptions)
        self.label = " + ".join(_LABELS[k] for k in used)
        if mixed:
            self._cross_feed()

    def _port_range(self, names: set[str]) -> str:
        # A real autopilot's vehicle always has a port (fleet_from_plan refused any other url).
        ports = [v.port for v in self.plan.vehicles if f"{v.swarm}-{v.index}" in names and v.port is not None]
        return f"{min(ports)}-{max(ports)}"

    def _cross_feed(self) -> None:
        """Each fleet's ADS-B receivers hear the other fleet's vehicles too, and one recorder
        writes every vehicle's ground truth under one clock."""
        from bridge.backends.common import TrafficPeers, TruthRecorder

        fleets = list(self._fleets.values())

        def estimates_of(fleet: Px4Fleet | ArduPilotFleet) -> Callable[[], dict[str, TruthSample]]:
            return lambda: fleet.monitor.latest_estimates() if fleet.monitor else {}

        def rows_of(fleet: Px4Fleet | ArduPilotFleet) -> Callable[[float], list[TruthRow]]:
            return lambda now_s: fleet.monitor.truth_rows(now_s) if fleet.monitor is not None else []

        for fleet in fleets:
            for other in fleets:
                if other is not fleet:
                    fleet.traffic_peers.append(TrafficPeers(vehicles=other.vehicles, estimates=estimates_of(other)))

        self._recorder = TruthRecorder(self.truth_csv, [rows_of(f) for f in fleets])

    def start(self) -> Backend:
        """Start the vehicles and wait until every one is ready (stopping them all on failure).

        The fleets of a mix start one after the other, ArduCopter's first (it takes 40 s to be
        ready, PX4 a few): from this thread, since every instance is started with
        PR_SET_PDEATHSIG, which fires when the *thread* that started it ends."""
        if not self._fleets:
            from bridge.backends.builtin import SimulatorProcess

            self._sim = SimulatorProcess(self._manifest_path, log_path=self.out / "sitl.log").start()
            return self
        try:
            for relay in self._relays:
                relay.start()
            if self._recorder is not None:
                self._recorder.start()
            for fleet in self._fleets.values():
                fleet.start()
        except BaseException:
            self.stop()
            raise
        return self

    def _monitors(self) -> list[TruthMonitor | ArduPilotMonitor]:
        return [f.monitor for f in self._fleets.values() if f.monitor is not None]

    def wait_disarmed(self, *, timeout_s: float = 10.0) -> bool:
        """Keep recording until every vehicle's heartbeat (1 Hz) shows it disarmed, at most
        `timeout_s` (ArduCopter disarms a moment after its landing is detected; PX4's disarm shows
        in the ground truth only with its next heartbeat); True when all are."""
        monitors = self._monitors()
        if not monitors:
            return True
        deadline_s = time.monotonic() + timeout_s
        while not all(m.all_disarmed() for m in monitors):
            if time.monotonic() > deadline_s:
                return False
            time.sleep(0.1)
        time.sleep(0.3)  # a few truth rows after it
        return True

    def stop(self) -> None:
        """Stop every vehicle process (and relay, and the mix's recorder)."""
        if self._sim is not None:
            self._sim.stop()
        for fleet in self._fleets.values():
            fleet.stop()
        for relay in self._relays:
            relay.stop()
        if self._recorder is not None:
            self._recorder.stop()

    @property
    def truth_t0_s(self) -> float | None:
        """The monotonic time the ground truth's ``time_s`` counts from (real autopilots only)."""
        if self._recorder is not None:
            return float(self._recorder.t0_s)
        monitors = self._monitors()
        return float(monitors[0].t0_s) if monitors else None

    def relay(self, name: str) -> LinkCutRelay:
        """The link relay of vehicle `name` (``S1-0``); KeyError when it has none."""
        return next(r for r in self._relays if r.name == name)

    def running(self) -> bool:
        """True while every vehicle process lives."""
        if self._fleets:
            return all(f.running() for f in self._fleets.values())
        return self._sim is not None and self._sim.running()

    def pids(self) -> dict[str, int]:
        """Process ids of the vehicle processes, by name."""
        if self._sim is not None and self._sim.process is not None:
            return {"sitl": self._sim.process.pid}
        return {
            f"{_PROCESS_PREFIX[kind]} {k}": v for kind, fleet in self._fleets.items() for k, v in fleet.pids().items()
        }


class CpuSampler:
    """CPU use of this process and every descendant over a run (psutil; a thread)."""

    def __init__(self, period_s: float = 1.0) -> None:
        import psutil

        self._psutil = psutil
        self.period_s = period_s
        self._first: dict[int, tuple[float, float]] = {}
        self._last: dict[int, tuple[float, float]] = {}
        self._labels: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="cpu")

    def start(self) -> CpuSampler:
        self._thread.start()
        return self

    def stop(self) -> dict[str, dict[str, float]]:
        """Stop; returns per process ``{"cpu_percent_of_one_core", "seconds"}`` by its label."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        out: dict[str, dict[str, float]] = {}
        for pid, (t0, c0) in self._first.items():
            t1, c1 = self._last.get(pid, (t0, c0))
            label = self._labels.get(pid, str(pid))
            if t1 - t0 < 1.0:
                continue
            key = label if label not in out else f"{label} ({pid})"
            out[key] = {
                "cpu_percent_of_one_core": round(100.0 * (c1 - c0) / (t1 - t0), 1),
                "seconds": round(t1 - t0, 1),
            }
        return out

    def _run(self) -> None:
        me = self._psutil.Process()
        while True:
            try:
                procs = [me, *me.children(recursive=True)]
            except self._psutil.Error:
                procs = [me]
            now_s = time.monotonic()
            for proc in procs:
                try:
                    times = proc.cpu_times()
                    used = times.user + times.system
                    if proc.pid not in self._first:
                        self._first[proc.pid] = (now_s, used)
                    self._last[proc.pid] = (now_s, used)
                    # Named from its latest command line: a child seen between fork and exec
                    # still carries its parent's. One on its way out has none left (a CI run
                    # lost a PX4 instance's name so): it keeps the name it had.
                    label = _process_label(proc)
                    if label is not None or proc.pid not in self._labels:
                        self._labels[proc.pid] = label if label is not None else str(proc.pid)
                except self._psutil.Error:
                    continue
            if self._stop.wait(self.period_s):
                return


def _process_label(proc: Any) -> str | None:
    """A process's name in the CPU table, from its command line (None when it has none: it
    just ended, or is a zombie)."""
    try:
        cmd = proc.cmdline()
    except Exception:  # a process that just ended
        return None
    if not cmd:
        return None
    if "--swarm" in cmd:
        return f"planner {cmd[cmd.index('--swarm') + 1]}"
    if cmd and cmd[0].endswith("/px4") and "-i" in cmd:
        return f"px4 instance {cmd[cmd.index('-i') + 1]}"
    if cmd and cmd[0].endswith("/arducopter") and "--sysid" in cmd:
        return f"arducopter system {cmd[cmd.index('--sysid') + 1]}"
    if "sitl" in cmd:
        return "built-in simulator"
    return "supervisor" if proc.pid == os.getpid() else " ".join(Path(c).name for c in cmd[:3])


def run_demo(
    mission_path: Path,
    out: Path,
    *,
    duration_s: float | None = None,
    timeout_s: float = 600.0,
    log_level: str = "INFO",
    live: bool = True,
    autopilot: str = "builtin",
    px4_path: str | None = None,
    ardupilot_path: str | None = None,
    web: WebAddress | None = None,
) -> dict[str, Any]:
    """Fly `mission_path` end to end on `autopilot`'s vehicles; returns the summary (also written).

    `web` (a `bridge.web.address.WebAddress`) serves the live web view there while the swarms fly."""
    from bridge.apps.outputs import write_geojson, write_json, write_trajectory_csv
    from bridge.apps.plots import plot_trajectories
    from bridge.mission import load_and_resolve

    t0 = time.monotonic()
    mission_path = Path(mission_path)
    plan = load_and_resolve(mission_path)
    for line in plan.summary_lines():
        _say(f"demo: {line}")
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    backend = Backend(
        plan, autopilot, out, px4_path=px4_path, ardupilot_path=ardupilot_path
    )  # config errors before anything starts
    truth_csv = backend.truth_csv
    _say(
        f"demo: {plan.name}: {len(plan.vehicles)} vehicles in {len(plan.swarms)} swarms "
        f"({', '.join(s.name for s in plan.swarms)}) on {backend.description}"
    )
    web_view = None
    if web is not None:
        from bridge.apps.webview import WebView

        web_view = WebView(web, plan).start()  # a port in use stops here, before any vehicle starts
    cpu = CpuSampler().start()
    try:
        backend.start()
    except BaseException:
        if web_view is not None:
            web_view.stop()
        raise
    failure: SwarmcoverError | None = None
    try:
        _say(f"demo: {backend.label} ready; starting one planner process per swarm")
        try:
            reports = supervise_swarms(
                mission_path,
                [s.name for s in plan.swarms],
                duration_s=duration_s,
                land_at_end=True,
                log_level=log_level,
                log_dir=out / "logs",
                tlog_dir=out / "tlogs",
                report_dir=out,
                live=live,
                timeout_s=timeout_s,
                child_console_level="WARNING",
                on_statuses=None if web_view is None else web_view.update,
            )
        except SwarmcoverError as exc:
            failure = exc
            reports = exc.reports if isinstance(exc, SwarmProcessError) else {}
        backend.wait_disarmed()
    finally:
        backend.stop()
        cpu_use = cpu.stop()
        if web_view is not None:
            web_view.stop()
    _say(f"demo: flights ended after {time.monotonic() - t0:.0f} s; writing the report to {out}")

    truth = read_ground_truth(truth_csv, plan)
    window = offboard_window(truth)
    converged = bool(reports) and all(r.get("converged") for r in reports.values())
    summary: dict[str, Any] = {"mission": {"name": plan.name, "file": str(mission_path)}}
    flown = None
    if window.stop - window.start >= 2:
        flown = truth_result(plan, truth, window, converged=converged)
        summary.update(flown.summary())
        write_trajectory_csv(out / "flight.csv", flown)
        subtitle = (
            f"flown on {backend.label}, {flown.steps * flown.dt_s:.0f} s in OFFBOARD, "
            f"min clearance {summary['min_clearance_m']:.2f} m, collisions {summary['collisions']}, "
            f"{'converged' if converged else 'not converged'}"
        )
        plot_trajectories(
            flown,
            out / "flight.png",
            title=f"{plan.name} (ground truth, metres in the mission frame)",
            subtitle=subtitle,
        )
        write_geojson(out / "flight.geojson", plan, truth, window)
        summary["agreement_with_simulate"] = agreement_with_simulate(plan, flown)
    whole = truth["pos_enu_m"][..., :2]
    radii = np.array([s.params.radius_m for s in plan.swarms for _ in s.vehicles])
    from planner.metrics import boundary_violations, min_clearance_m, zone_clearance_m, zone_violations

    zones = (
        {}
        if plan.free_space is None
        else {
            # Continuous (each straight segment between samples), discs counted, takeoff and landing in.
            "zone_violations": zone_violations(whole, radii, plan.free_space),
            "min_zone_clearance_m": float(zone_clearance_m(whole, radii, plan.free_space).min()),
        }
    )
    summary["whole_recording"] = {
        "duration_s": float(truth["time_s"][-1] - truth["time_s"][0]),
        "min_clearance_m": float(min_clearance_m(whole, radii)) if whole.shape[1] > 1 else None,
        "boundary_violations": boundary_violations(whole, plan.area),
        **zones,
        "all_disarmed_at_end": bool(not truth["armed"][-1].any()),
        "final_modes": {f"{v.swarm}-{v.index}": str(truth["mode"][-1][i]) for i, v in enumerate(plan.vehicles)},
        "final_armed": {f"{v.swarm}-{v.index}": bool(truth["armed"][-1][i]) for i, v in enumerate(plan.vehicles)},
        **contacts_3d(truth["pos_enu_m"], radii),
    }
    links = {}
    for r in reports.values():
        links.update(r.get("links", {}))
    tlogs = {}
    for name in links:
        path = out / "tlogs" / f"{name}.tlog"
        if path.exists():
            tlogs[name] = {"file": str(path.relative_to(out)), "messages_read_back": check_tlog(path)}
    summary["links"] = links
    summary["tlogs"] = tlogs
    summary["swarm_reports"] = {k: {kk: vv for kk, vv in r.items() if kk != "links"} for k, r in reports.items()}
    summary["autopilot"] = autopilot
    summary["mission_files"] = plan.summary_record()  # what the area file gave and what it left out
    summary["cpu"] = cpu_use
    summary["wall_time_s"] = time.monotonic() - t0
    summary["files"] = {
        "flight_csv": "flight.csv",
        "flight_png": "flight.png",
        "geojson": "flight.geojson",
        "truth_csv": "truth.csv",
        "tlogs": "tlogs/",
        "logs": "logs/",
    }
    write_json(out / "summary.json", summary)
    _print_report(summary, out)
    if failure is not None:
        raise failure
    return summary


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _print_report(summary: dict[str, Any], out: Path) -> None:
    lines = ["", "=== swarmcover demo report ==="]
    if "steps" in summary:
        lines.append(
            f"planner-controlled flight: {summary['steps']} ground-truth samples of {summary['dt_s']:.2f} s, "
            f"converged: {'yes' if summary['converged'] else 'no'}"
        )
        lines.append(
            f"ground truth: min clearance {summary['min_clearance_m']:.3f} m, collisions "
            f"{summary['collisions']}, boundary violations {summary['boundary_violations']}"
            + (f", zone violations {summary['zone_violations']}" if "zone_violations" in summary else "")
        )
    whole = summary["whole_recording"]
    lines.append(
        f"whole recording ({whole['duration_s']:.0f} s incl. takeoff and landing): min clearance "
        f"{whole['min_clearance_m']:.3f} m, boundary violations {whole['boundary_violations']}, "
        + (
            f"zone violations {whole['zone_violations']} (closest disc to a zone or the edge "
            f"{whole['min_zone_clearance_m']:.2f} m), "
            if "zone_violations" in whole
            else ""
        )
        + f"all disarmed at the end: {'yes' if whole['all_disarmed_at_end'] else 'no'}"
    )
    if whole.get("min_clearance_3d_m") is not None:
        lines.append(
            f"counting height (vehicles within {whole['vertical_separation_m']:g} m vertically): min clearance "
            f"{whole['min_clearance_3d_m']:.3f} m, contact samples {whole['contacts_3d']}"
        )
    agree = summary.get("agreement_with_simulate")
    if agree:
        err = agree["final_position_error_m"]
        centroid_m = max(agree["swarm_centroid_error_m"].values(), default=0.0)
        lines.append(
            f"agreement with offline simulate: total cost flown {agree['total_final_cost']['flown']:.4g} vs "
            f"offline {agree['total_final_cost']['offline']:.4g}; swarm centroids within "
            f"{centroid_m:.2f} m; final positions within {err['max']:.2f} m (mean {err['mean']:.2f} m)"
        )
    for name, rep in summary.get("swarm_reports", {}).items():
        rates = rep.get("setpoint_rate_hz") or {}
        rate = f"{min(rates.values()):.2f} Hz" if rates else "-"
        lines.append(
            f"swarm {name}: {rep.get('outcome')}, {rep.get('steps', 0)} planner steps, "
            f"plan time mean {rep.get('plan_time_mean_ms') or 0:.1f} ms, lowest setpoint rate {rate}"
        )
        lat = rep.get("setpoint_latency_ms") or {}
        if "from_telemetry" in lat and "from_step" in lat:
            lines.append(
                f"  telemetry to setpoint on the wire: p50 {lat['from_telemetry']['p50']:.0f} ms, p99 "
                f"{lat['from_telemetry']['p99']:.0f} ms (from the step's start: p50 "
                f"{lat['from_step']['p50']:.1f} ms, p99 {lat['from_step']['p99']:.1f} ms)"
            )
        noise = rep.get("position_noise_m") or {}
        if rep.get("margin_max_m") is not None:
            lines.append(
                f"  margins: largest {rep['margin_max_m']:.2f} m (speed x response time up to "
                f"{rep.get('tracking_margin_max_m') or 0:.2f} m); measured position noise up to "
                f"{max(noise.values(), default=0.0):.2f} m, filter sigma up to "
                f"{rep.get('filter_sigma_max_m') or 0:.2f} m, link latency "
                f"{(rep.get('link_latency_s') or 0) * 1000:.0f} ms; samples gated: "
                f"{rep.get('telemetry_gated', 0)} telemetry, {rep.get('traffic_gated', 0)} traffic"
            )
        fence = rep.get("fence") or {}
        if fence.get("vehicles"):
            lines.append(
                f"  autopilot fence: {fence['items']} items on {len(fence['vehicles'])} vehicles, read back equal; "
                f"action {fence['action']}, ceiling {fence['ceiling_m']:g} m above the origin"
            )
        elif fence:
            lines.append(f"  {fence.get('warning') or 'no autopilot fence'}")
        rejected = rep.get("traffic_rejected") or {}
        noncoop = rep.get("noncooperative_tracks") or {}
        if rejected or noncoop:
            lines.append(
                "  traffic not trusted: "
                + (", ".join(f"{n} {why}" for why, n in rejected.items()) or "no report refused")
                + "; non-cooperative: "
                + (", ".join(sorted(noncoop)) or "none")
            )
    links = summary.get("links", {})
    if links:
        lost = sum(v.get("sequence_lost", 0) for v in links.values())
        received = sum(v.get("received", 0) for v in links.values())
        retries = sum(v.get("command_retries", 0) for v in links.values())
        lines.append(
            f"links: {len(links)} vehicles, {received} messages received, {lost} lost by sequence, "
            f"{retries} command retries"
        )
    lines.append(f"files: {out}/summary.json, flight.csv, flight.png, flight.geojson, tlogs/*.tlog")
    print("\n".join(lines), flush=True)
