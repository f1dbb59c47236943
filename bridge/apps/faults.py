"""The fault campaign: each fault flown through the built-in simulator over UDP.

One `FaultCase` is one mission flown end to end: the built-in simulator runs in this process
(`bridge.backends.builtin.in_process_simulator`, so its true state is read directly), and one real
``swarmcover fly MISSION --swarm NAME --land-at-end`` subprocess per swarm talks to it over UDP
on 127.0.0.1. Faults come from the simulator's own knobs (`docs/SITL.md`): link loss and latency
and position noise from the start; a link cut, a silent transmitter, a reboot or a temporary
dropout scheduled a few seconds after the faulty vehicle entered OFFBOARD (the knob's time is
set then, so the fault always hits the planner-controlled flight whatever the start-up took);
a planner process killed with SIGKILL and restarted; a vehicle whose arming is refused; a
vehicle that refuses mode commands mid-mission (its rejoin's OFFBOARD is DENIED).

A monitor thread samples the simulator's truth at the physics rate (50 Hz) and records:

- the true minimum disc clearance over every pair (mission ENU, horizontal), and contacts;
- each vehicle's mode changes (simulation time);
- the longest time any vehicle spent in OFFBOARD since its last setpoint arrived: PX4's rule
  (COM_OF_LOSS_T) must end it, so "no vehicle left in OFFBOARD without setpoints" is
  ``max_offboard_without_setpoint_s <= COM_OF_LOSS_T + one physics tick``.

From the swarms' reports (their events carry the process's monotonic clock, which is
system-wide on Linux) come the stale-detection time of the faulty vehicle and planner errors.
`run_campaign` flies every case and writes ``DIR/campaign.json`` and ``DIR/campaign.md``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bridge.apps.fault_cases import (
    CaseResult,
    FaultCase,
    fault_cases,
    mission_for_case,
)
from bridge.errors import ConfigError
from bridge.procs import SUPERVISOR_PID_ENV

if TYPE_CHECKING:
    from bridge.backends.builtin import SimulatorHandle, TruthSample
    from bridge.mission import MissionPlan

#: PX4's offboard-loss timeout as the simulator is configured (its default, `docs/SITL.md`).
COM_OF_LOSS_T_S = 1.0
#: Monitor period: the simulator's physics tick (50 Hz).
MONITOR_PERIOD_S = 0.02
#: The stated bounds the campaign checks.
STALE_BOUND_S = 1.0 + 0.3
"""Bridge's `stale_after_s` (1 s) plus up to three control periods."""
HOLD_MARGIN_S = 0.5
"""A vehicle no longer commanded is in HOLD within COM_OF_LOSS_T + this."""
FLIGHT_CAP_S = 150.0
"""A planner process still flying this long after it started is stopped with SIGTERM (it holds
and lands): two swarms covering the same area end with vehicles of both pressed together in
pairs, which may creep above the 5 cm/s convergence speed for a long time under latency. Not
converging is recorded, not a fault."""


# --- the monitor ------------------------------------------------------------------------------
@dataclass
class _Monitor:
    """Samples the simulator's truth at the physics rate (runs on its own thread)."""

    sim: SimulatorHandle
    plan: MissionPlan
    system_ids: list[int]
    radii_m: np.ndarray
    min_clearance_m: float = math.inf
    contacts: int = 0
    max_gap_s: float = 0.0
    transitions: list[tuple[float, int, str, str]] = field(default_factory=list)
    offboard_since_s: dict[int, float] = field(default_factory=dict)
    armed_changes: list[tuple[float, int, bool]] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        last_mode: dict[int, str] = {}
        last_armed: dict[int, bool] = {}
        i, j = np.triu_indices(len(self.system_ids), k=1)
        while not self.stop.wait(MONITOR_PERIOD_S):
            truths = [self.sim.truth(sid) for sid in self.system_ids]
            for sid, t in zip(self.system_ids, truths):
                vehicle = self.sim.vehicle(sid)
                if last_mode.get(sid) != t.mode:
                    self.transitions.append((t.time_s, sid, last_mode.get(sid, "-"), t.mode))
                    if t.mode == "OFFBOARD":
                        self.offboard_since_s.setdefault(sid, t.time_s)
                    last_mode[sid] = t.mode
                if last_armed.get(sid) != t.armed:
                    self.armed_changes.append((t.time_s, sid, t.armed))
                    last_armed[sid] = t.armed
                sp_last = vehicle.sp_last_s
                if t.mode == "OFFBOARD" and sp_last is not None:
                    self.max_gap_s = max(self.max_gap_s, t.time_s - sp_last)
            airborne = [not t.landed for t in truths]
            if len(truths) > 1 and any(airborne):
                lat = np.array([t.lat_deg for t in truths])
                lon = np.array([t.lon_deg for t in truths])
                alt = np.array([t.alt_amsl_m for t in truths])
                frame = self.plan.require_frame("judge the ground truth")
                enu = np.asarray(frame.geodetic_to_enu(lat, lon, alt))[:, :2]
                clearance = np.linalg.norm(enu[i] - enu[j], axis=1) - self.radii_m[i] - self.radii_m[j]
                low = float(clearance.min())
                self.min_clearance_m = min(self.min_clearance_m, low)
                if low < 0.0:
                    self.contacts += 1

    def first_mode_after(self, sid: int, mode: str, after_s: float) -> float | None:
        """Simulation time `sid` first entered `mode` at or after `after_s`."""
        for t, s, _old, new in self.transitions:
            if s == sid and new == mode and t >= after_s:
                return t
        return None


# --- one run ----------------------------------------------------------------------------------
def _fly_command(mission: Path, swarm: str, out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "bridge.apps.cli",
        "fly",
        str(mission),
        "--swarm",
        swarm,
        "--no-live",
        "--land-at-end",
        "--log-level",
        "WARNING",
        "--log-file",
        str(out / f"fly-{swarm}.log"),
        "--report",
        str(out / f"report-{swarm}.json"),
        # Open (issue 26): the inclusion fence is the area itself, and this campaign's pentagon
        # puts vehicles at its edges, where the simulator's PX4 fence held three of S1's in a
        # link-cut run. The campaign tests the other faults; the fence is the fence tests'.
        "--no-autopilot-fence",
    ]


def _start_fly(mission: Path, swarm: str, out: Path, *, tag: str = "") -> subprocess.Popen[bytes]:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env.pop(SUPERVISOR_PID_ENV, None)
    sink = (out / f"fly-{swarm}{tag}.out").open("wb")
    from bridge.procs import popen_child

    # Ends with the campaign (PR_SET_PDEATHSIG), started from the campaign's own thread.
    return popen_child(
        _fly_command(mission, swarm, out),
        stdout=sink,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env=env,
        start_new_session=True,
    )


def _schedule_fault(sim: SimulatorHandle, system_id: int, knobs: tuple[tuple[str, float], ...], at_s: float) -> None:
    """Set the vehicle's timed knobs to simulation time `at_s` (offsets added; `_for_s` kept as is).

    The config is a frozen value swapped in one reference assignment, which the simulator loop
    reads each tick; the knob itself is the simulator's (`sitl.manifest.Faults`).
    """
    vehicle = sim.vehicle(system_id)
    # Timed knobs are float fields of `Faults`; mypy cannot tell them from its flags by name.
    values: dict[str, Any] = {k: (v if k.endswith("_for_s") else at_s + v) for k, v in knobs}
    faults = dataclasses.replace(vehicle.config.faults, **values)
    vehicle.config = dataclasses.replace(vehicle.config, faults=faults)


def case_manifest(plan: MissionPlan, out: Path, *, seed: int) -> dict[str, Any]:
    """The case's simulator manifest, also written to ``out/sitl_manifest.json`` (the record of
    what was flown) through `write_manifest`: owner-only from its first byte, as it carries the
    signing key when the mission signs."""
    from bridge.backends.builtin import build_manifest, write_manifest

    manifest = build_manifest(plan, ground_truth_csv=out / "truth.csv", seed=seed)
    write_manifest(manifest, out / "sitl_manifest.json")
    return manifest


def run_case(
    case: FaultCase,
    out: Path,
    *,
    base_port: int,
    seed: int = 0,
    timeout_s: float = 360.0,
    say: Callable[[str], None] | None = None,
) -> CaseResult:
    """Fly `case` once (see the module docstring); writes its files under `out`."""
    from bridge.backends.builtin import in_process_simulator
    from bridge.mission import load_and_resolve

    say = say or (lambda text: None)
    t0 = time.monotonic()
    mission = mission_for_case(case, out, base_port)
    plan = load_and_resolve(mission)
    plan.refuse_zones_in_flight("the fault campaign")
    manifest = case_manifest(plan, out, seed=seed)
    system_ids = [int(v.system_id) for v in plan.vehicles]
    names = {int(v.system_id): f"{v.swarm}-{v.index}" for v in plan.vehicles}
    radii = np.array([s.params.radius_m for s in plan.swarms for _ in s.vehicles])
    swarms = [s.name for s in plan.swarms]
    problems: list[str] = []
    fault_s: float | None = None  # simulation time of the fault
    kill_s: float | None = None
    procs: dict[str, subprocess.Popen[bytes]] = {}
    restarted: subprocess.Popen[bytes] | None = None
    sim = in_process_simulator(manifest).start()
    monitor = _Monitor(sim=sim, plan=plan, system_ids=system_ids, radii_m=radii)
    watcher = threading.Thread(target=monitor.run, name="fault-monitor", daemon=True)
    watcher.start()
    try:
        started: dict[str, float] = {}
        capped: set[str] = set()
        for name in swarms:
            procs[name] = _start_fly(mission, name, out)
            started[name] = time.monotonic()
        deadline = time.monotonic() + timeout_s
        fault_sid = system_ids[case.fault_vehicle] if case.fault_vehicle is not None else None
        kill_swarm = case.kill_swarm
        kill_sids = [int(v.system_id) for v in plan.vehicles if v.swarm == kill_swarm]
        while time.monotonic() < deadline:
            now_sim = sim.truth(system_ids[0]).time_s
            if fault_sid is not None and fault_s is None and fault_sid in monitor.offboard_since_s:
                fault_s = monitor.offboard_since_s[fault_sid] + case.fault_delay_s
                _schedule_fault(sim, fault_sid, case.timed_fault, fault_s)
                say(f"  {case.name}: fault on {names[fault_sid]} scheduled at t={fault_s:.1f} s")
            if (
                kill_swarm is not None
                and kill_sids
                and kill_s is None
                and all(s in monitor.offboard_since_s for s in kill_sids)
            ):
                start = max(monitor.offboard_since_s[s] for s in kill_sids)
                if now_sim >= start + case.fault_delay_s:
                    procs[kill_swarm].send_signal(signal.SIGKILL)
                    procs[kill_swarm].wait(timeout=10)
                    kill_s = now_sim
                    fault_s = kill_s
                    say(f"  {case.name}: {kill_swarm}'s planner SIGKILLed at t={kill_s:.1f} s")
            if kill_swarm is not None and kill_s is not None and restarted is None:
                held = all(monitor.first_mode_after(s, "AUTO.LOITER", kill_s) is not None for s in kill_sids)
                if held or now_sim > kill_s + 10.0:
                    restarted = _start_fly(mission, kill_swarm, out, tag="-restarted")
                    procs[f"{kill_swarm}(restarted)"] = restarted
                    started[f"{kill_swarm}(restarted)"] = time.monotonic()
                    say(f"  {case.name}: {kill_swarm}'s planner restarted at t={now_sim:.1f} s")
            for k, p in procs.items():
                if p.poll() is None and time.monotonic() - started[k] > FLIGHT_CAP_S and k not in capped:
                    capped.add(k)
                    p.send_signal(signal.SIGTERM)
                    say(f"  {case.name}: {k} still flying after {FLIGHT_CAP_S:.0f} s: SIGTERM (hold, land)")
            live = [p for k, p in procs.items() if p.poll() is None]
            if not live and (not kill_sids or restarted is not None):
                break
            time.sleep(0.1)
        else:
            problems.append(f"timeout after {timeout_s:.0f} s")
        # Landed vehicles auto-disarm 2 s after touchdown (COM_DISARM_LAND).
        end = time.monotonic() + 4.0
        while time.monotonic() < end and any(sim.truth(s).armed for s in system_ids):
            time.sleep(0.2)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
        monitor.stop.set()
        watcher.join(timeout=2.0)
        truths = {s: sim.truth(s) for s in system_ids}
        failsafes = sum(sim.vehicle(s).events.offboard_failsafes for s in system_ids)
        rebooted = {s for s in system_ids if sim.vehicle(s).events.reboots}
        sim_start_mono = sim.start_monotonic_s
        sim.stop()
    return _result(
        case,
        seed,
        out,
        plan=plan,
        monitor=monitor,
        truths=truths,
        names=names,
        procs=procs,
        failsafes=failsafes,
        rebooted=rebooted,
        fault_s=fault_s,
        kill_s=kill_s,
        sim_start_mono=sim_start_mono,
        problems=problems,
        wall_s=time.monotonic() - t0,
    )


def _result(
    case: FaultCase,
    seed: int,
    out: Path,
    *,
    plan: MissionPlan,
    monitor: _Monitor,
    truths: dict[int, TruthSample],
    names: dict[int, str],
    procs: dict[str, subprocess.Popen[bytes]],
    failsafes: int,
    rebooted: set[int],
    fault_s: float | None,
    kill_s: float | None,
    sim_start_mono: float,
    problems: list[str],
    wall_s: float,
) -> CaseResult:
    """Read the reports, derive the figures, and check them against the stated bounds."""
    reports: dict[str, dict[str, Any]] = {}
    for swarm in {v.swarm for v in plan.vehicles}:
        path = out / f"report-{swarm}.json"
        try:
            reports[swarm] = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            problems.append(f"no report from {swarm}")
    exits = {k: p.returncode for k, p in procs.items()}
    stopping = dict(case.expect_exit)
    expected_exit = {k: (-signal.SIGKILL if k == case.kill_swarm else stopping.get(k, 0)) for k in exits}
    for k, code in exits.items():
        if code != expected_exit[k]:
            problems.append(f"{k} exited with {code}, expected {expected_exit[k]}")
    crashes = 0
    for log in out.glob("fly-*.out"):
        if "Traceback" in log.read_text(encoding="utf-8", errors="replace"):
            crashes += 1
            problems.append(f"traceback in {log.name}")
    planner_errors = sum(int(r.get("planner_errors", 0)) for r in reports.values()) + crashes

    stale_s = hold_s = None
    fault_sid = int(plan.vehicles[case.fault_vehicle].system_id) if case.fault_vehicle is not None else None
    if fault_s is not None and fault_sid is not None:
        name = names[fault_sid]
        report = reports.get(name.split("-")[0], {})
        start_mono = report.get("start_monotonic_s")
        fault_mono = sim_start_mono + fault_s
        for event in report.get("events", []):
            if f"{name} stale" in event["text"] and start_mono is not None:
                t = start_mono + event["t_s"] - fault_mono
                if t >= -0.05:
                    stale_s = t
                    break
        if stale_s is None:
            problems.append(f"{name} never marked stale")
        elif stale_s > STALE_BOUND_S:
            problems.append(f"{name} stale after {stale_s:.2f} s > {STALE_BOUND_S} s")
        if "link_cut_at_s" in dict(case.timed_fault) or "silent_at_s" in dict(case.timed_fault):
            held = monitor.first_mode_after(fault_sid, "AUTO.LOITER", fault_s)
            hold_s = None if held is None else held - fault_s
    if kill_s is not None:
        times = [
            monitor.first_mode_after(int(v.system_id), "AUTO.LOITER", kill_s)
            for v in plan.vehicles
            if v.swarm == case.kill_swarm
        ]
        held_s = [t for t in times if t is not None]
        hold_s = max(held_s) - kill_s if len(held_s) == len(times) else None
    if hold_s is None and (
        kill_s is not None or "link_cut_at_s" in dict(case.timed_fault) or "silent_at_s" in dict(case.timed_fault)
    ):
        problems.append("the vehicle(s) no longer commanded never went to HOLD")
    elif hold_s is not None and hold_s > COM_OF_LOSS_T_S + HOLD_MARGIN_S:
        problems.append(f"in HOLD {hold_s:.2f} s after the fault > COM_OF_LOSS_T + {HOLD_MARGIN_S} s")

    rearmed = None
    if kill_s is not None and case.kill_swarm is not None:  # kill_s is set only when a swarm was killed
        kill_swarm = case.kill_swarm
        killed = {int(v.system_id) for v in plan.vehicles if v.swarm == kill_swarm}
        changes = [(t, s, a) for t, s, a in monitor.armed_changes if s in killed and t > kill_s]
        # The only arming change allowed after the kill is the disarm after the final landing.
        rearmed = any(a for _t, _s, a in changes)
        landed_disarm = all(truths[s].landed for s in killed)
        if rearmed or (changes and not landed_disarm):
            problems.append("a vehicle of the killed swarm was disarmed or re-armed across the restart")
        restarted_out = out / f"fly-{kill_swarm}-restarted.out"
        text = restarted_out.read_text(encoding="utf-8", errors="replace") if restarted_out.exists() else ""
        taken = text.count("already airborne")
        if taken < len(killed):
            # The message is logged at INFO; the report's events have it too.
            events = reports.get(kill_swarm, {}).get("events", [])
            taken = sum(1 for e in events if "already airborne" in e["text"])
        if taken != len(killed):
            problems.append(f"restarted planner took over {taken} of {len(killed)} airborne vehicles")

    refused = [n for r in reports.values() for n in r.get("refused", [])]
    lost = sorted({names[s] for s, t in truths.items() if t.armed or not t.landed or s in rebooted} | set(refused))
    rejoined = sorted(
        {
            e["text"].split(" ")[0]
            for r in reports.values()
            for e in r.get("events", [])
            if "back in the mission" in e["text"]
        }
    )
    converged = {k: bool(r.get("converged")) for k, r in reports.items() if k not in stopping}
    if monitor.contacts:
        problems.append(f"{monitor.contacts} samples with true contact (min clearance {monitor.min_clearance_m:.3f} m)")
    if monitor.max_gap_s > COM_OF_LOSS_T_S + 2 * MONITOR_PERIOD_S:
        problems.append(f"a vehicle stayed in OFFBOARD {monitor.max_gap_s:.2f} s without a setpoint")
    final_offboard = [names[s] for s, t in truths.items() if t.mode == "OFFBOARD"]
    if final_offboard:
        problems.append(f"left in OFFBOARD at the end: {', '.join(final_offboard)}")
    if planner_errors:
        problems.append(f"{planner_errors} planner errors or crashes")
    if case.name == "dropout_rejoin" and fault_sid is not None and names[fault_sid] not in rejoined:
        problems.append(f"{names[fault_sid]} was not taken back after its link came back")
    if "refuse_modes_after_s" in dict(case.timed_fault) and fault_sid is not None:
        _check_mode_refusal(case, names[fault_sid], reports=reports, rejoined=rejoined, problems=problems)
    arm_refused = any(dict(knobs).get("refuse_arm") for _i, knobs in case.vehicle_faults)
    for swarm in stopping if arm_refused else ():
        armed_ever = sorted({names[s] for _t, s, a in monitor.armed_changes if a and names[s].startswith(f"{swarm}-")})
        if armed_ever:
            problems.append(f"swarm {swarm} should have stopped before arming, but armed {', '.join(armed_ever)}")
    result = CaseResult(
        case=case.name,
        seed=seed,
        ok=not problems,
        problems=tuple(problems),
        min_clearance_m=None if math.isinf(monitor.min_clearance_m) else monitor.min_clearance_m,
        contacts=monitor.contacts,
        stale_detect_s=stale_s,
        hold_after_s=hold_s,
        max_offboard_without_setpoint_s=monitor.max_gap_s,
        offboard_failsafes=failsafes,
        planner_errors=planner_errors,
        exit_statuses=exits,
        converged=converged,
        lost=tuple(lost),
        rejoined=tuple(rejoined),
        rearmed_after_takeover=rearmed,
        margin_max_m={k: r.get("margin_max_m") for k, r in reports.items()},
        wall_s=wall_s,
    )
    (out / "result.json").write_text(json.dumps(dataclasses.asdict(result), indent=2) + "\n", encoding="utf-8")
    return result


def _check_mode_refusal(
    case: FaultCase, name: str, *, reports: dict[str, dict[str, Any]], rejoined: list[str], problems: list[str]
) -> None:
    """The refused rejoin is reported (vehicle, command, result) and answered as the policy says."""
    swarm = name.split("-")[0]
    report = reports.get(swarm, {})
    texts = [e["text"] for e in report.get("events", [])]
    if f"{name} refused OFFBOARD (rejoin): DENIED" not in texts:
        problems.append(f"no report of {name}'s refused OFFBOARD (rejoin): DENIED")
    if name in rejoined:
        problems.append(f"{name} was taken back although it refused OFFBOARD")
    if dict(case.failsafe).get("on_command_refused", "hold_all") == "continue":
        if name not in report.get("refused", []):
            problems.append(f"{name} not listed as refused (left out) in {swarm}'s report")
        if str(report.get("outcome", "")).startswith("stopped:"):  # the error path, not the flight cap
            problems.append(f"{swarm} did not go on after the refusal: {report.get('outcome')!r}")
    elif "refused OFFBOARD (rejoin)" not in str(report.get("outcome", "")):
        problems.append(f"{swarm} did not stop on the refusal (hold_all): {report.get('outcome')!r}")


# --- the campaign -----------------------------------------------------------------------------
def run_campaign(
    out: Path,
    *,
    quick: bool = False,
    runs: int = 1,
    only: tuple[str, ...] = (),
    base_port: int = 15400,
    say: Callable[[str], None] | None = None,
) -> list[CaseResult]:
    """Fly every case (`quick`: the quick ones) `runs` times; writes campaign.json and campaign.md."""
    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    cases = [c for c in fault_cases() if (not quick or c.quick) and (not only or c.name in only)]
    unknown = set(only) - {c.name for c in fault_cases()}
    if unknown:
        raise ConfigError(
            "--case",
            f"unknown fault case(s) {', '.join(sorted(unknown))}; known: {', '.join(c.name for c in fault_cases())}",
        )
    out.mkdir(parents=True, exist_ok=True)
    results: list[CaseResult] = []
    for case in cases:
        for run in range(runs):
            say(f"faults: {case.name} run {run + 1}/{runs}: {case.description}")
            result = run_case(case, out / f"{case.name}-{run}", base_port=base_port, seed=run, say=say)
            say(
                f"  -> {'ok' if result.ok else 'PROBLEMS: ' + '; '.join(result.problems)} "
                f"(min clearance {_fmt(result.min_clearance_m, '.3f')} m, {result.wall_s:.0f} s)"
            )
            results.append(result)
    (out / "campaign.json").write_text(
        json.dumps([dataclasses.asdict(r) for r in results], indent=2) + "\n", encoding="utf-8"
    )
    (out / "campaign.md").write_text(summary_table(results, cases) + "\n", encoding="utf-8")
    return results


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def summary_table(results: list[CaseResult], cases: list[FaultCase] | None = None) -> str:
    """The campaign's Markdown table: one row per case, aggregated over its runs."""
    descriptions = {c.name: c.description for c in (cases or fault_cases())}
    lines = [
        "| fault | runs | ok | true min clearance (m) | contacts | stale detection (s) | time to hold (s) "
        "| max OFFBOARD w/o setpoint (s) | PX4 offboard failsafes | planner errors | swarms converged "
        "| lost / left out |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in dict.fromkeys(r.case for r in results):
        rows = [r for r in results if r.case == name]
        clear = [r.min_clearance_m for r in rows if r.min_clearance_m is not None]
        stale = [r.stale_detect_s for r in rows if r.stale_detect_s is not None]
        hold = [r.hold_after_s for r in rows if r.hold_after_s is not None]
        lost = sorted({v for r in rows for v in r.lost})
        conv = f"{sum(sum(r.converged.values()) for r in rows)}/{sum(len(r.converged) for r in rows)}"
        lines.append(
            f"| {name}: {descriptions.get(name, '')} | {len(rows)} | {sum(r.ok for r in rows)}/{len(rows)} "
            f"| {_fmt(min(clear) if clear else None, '.3f')} | {sum(r.contacts for r in rows)} "
            f"| {_fmt(max(stale) if stale else None, '.2f')} | {_fmt(max(hold) if hold else None, '.2f')} "
            f"| {max(r.max_offboard_without_setpoint_s for r in rows):.2f} | {sum(r.offboard_failsafes for r in rows)} "
            f"| {sum(r.planner_errors for r in rows)} | {conv} | {', '.join(lost) or 'none'} |"
        )
    return "\n".join(lines)
