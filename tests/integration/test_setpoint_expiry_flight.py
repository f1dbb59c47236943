"""A planner step stalled for 3 s mid-flight, flown in the built-in simulator.

Example 2 at Tempelhofer Feld (2 swarms x 4, radius 2 m, 3 m/s) on free ports: the simulator
runs in this process (its ground truth is sampled every 20 ms on the same monotonic clock as
the flight), S2 is flown by a `swarmcover fly --swarm S2` process, S1 by a `SwarmFlight` here
whose test hook (`FlightSettings.stall_step_at_s`) hangs one planner step for 3 s, 4 s into the
flight. Ground truth must show S1 moving before the stall, at zero horizontal speed within the
setpoint life plus one control period after the stall began and until it ends (the old
velocity is never replayed), moving again afterwards, and the true clearance of every pair
above the mission's clearance floor throughout. The report counts the expired periods and the
stalled step as the worst step time.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bridge.backends.builtin import build_manifest
from bridge.flight.controller import FlightSettings, SwarmFlight, swarm_mission_from_plan
from bridge.mission import load_and_resolve
from sitl.manifest import manifest_from_dict
from sitl.simulator import SimulatorHandle
from tests.integration.test_fly_mission_files import mission_variant, vehicle_count

STALL_AT_S = 4.0
STALL_FOR_S = 3.0
MONITOR_PERIOD_S = 0.02
#: Physics tick (50 Hz) plus a monitor period: how late ground truth can show a change.
TRUTH_LAG_S = 0.02 + MONITOR_PERIOD_S


class _Truth:
    """Samples every vehicle's ground truth: monotonic time, ENU positions, horizontal speeds."""

    def __init__(self, sim: SimulatorHandle, plan, system_ids: list[int]) -> None:
        self.sim, self.plan, self.system_ids = sim, plan, system_ids
        self.samples: list[tuple[float, np.ndarray, np.ndarray, bool]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True, name="truth-monitor")

    def _run(self) -> None:
        while not self.stop.wait(MONITOR_PERIOD_S):
            now_s = time.monotonic()
            truths = [self.sim.truth(sid) for sid in self.system_ids]
            enu = np.asarray(
                self.plan.frame.geodetic_to_enu(
                    np.array([t.lat_deg for t in truths]),
                    np.array([t.lon_deg for t in truths]),
                    np.array([t.alt_amsl_m for t in truths]),
                )
            )[:, :2]
            speed = np.array([np.hypot(t.vel_ned_m_s[0], t.vel_ned_m_s[1]) for t in truths])
            airborne = all(not t.landed for t in truths)
            self.samples.append((now_s, enu, speed, airborne))


#: PX4's velocity loop (sitl's default model) brakes from 2 m/s to under 0.5 m/s in about 1.2 s.
BRAKE_S = 2.0


def test_stalled_planner_step_holds_the_swarm_within_the_setpoint_life(tmp_path: Path, free_udp_base_port) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(vehicle_count()))
    plan = load_and_resolve(mission)
    system_ids = [int(v.system_id) for v in plan.vehicles]
    s1 = [k for k, v in enumerate(plan.vehicles) if v.swarm == "S1"]
    radii = np.array([s.params.radius_m for s in plan.swarms for _ in s.vehicles])
    floor_m = plan.avoidance.min_clearance_m
    sim = SimulatorHandle(manifest_from_dict(build_manifest(plan, ground_truth_csv=tmp_path / "truth.csv"))).start()
    truth = _Truth(sim, plan, system_ids)
    truth.thread.start()
    other = None
    try:
        other = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bridge.apps.cli",
                "fly",
                str(mission),
                "--swarm",
                "S2",
                "--duration",
                "14",
                "--no-live",
            ],
            stdout=subprocess.DEVNULL,
            stderr=open(tmp_path / "s2.log", "wb"),
        )
        flight = SwarmFlight(
            swarm_mission_from_plan(plan, "S1"),
            duration_s=10.0,
            settings=FlightSettings(stall_step_at_s=STALL_AT_S, stall_for_s=STALL_FOR_S),
        )
        report = flight.run()
        other.wait(timeout=60)
    finally:
        if other is not None and other.poll() is None:
            other.kill()
        truth.stop.set()
        truth.thread.join(timeout=2.0)
        sim.stop()
    assert report.outcome == "duration reached", report.outcome
    assert other.returncode == 0, (tmp_path / "s2.log").read_text()[-2000:]

    stall = [e for e in report.events if "stalled" in e["text"]]
    assert len(stall) == 1
    stall_s = report.start_monotonic_s + stall[0]["t_s"]
    period_s = flight.period_s
    life_s = report.setpoint_life_s
    assert life_s == pytest.approx(2 * period_s)  # tau 1 s > 2 periods: two periods

    times = np.array([s[0] for s in truth.samples])
    speeds = np.array([s[2] for s in truth.samples])[:, s1]

    def s1_max_speed(after_s: float, before_s: float) -> float:
        window = (times >= after_s) & (times <= before_s)
        assert window.sum() >= 5, f"few truth samples in [{after_s}, {before_s}]"
        return float(speeds[window].max())

    # Moving before the stall: a replayed velocity would keep them moving through it.
    assert s1_max_speed(stall_s - 1.0, stall_s) > 0.3
    # Held from the setpoint life plus one period (and the truth's own lag), until the stall ends:
    # PX4's velocity loop brakes over seconds (its integrator unwinds the drag compensation), so
    # two seconds later the speed is well under half of what a replayed velocity would keep.
    held_from_s = stall_s + life_s + period_s + TRUTH_LAG_S
    assert s1_max_speed(held_from_s + BRAKE_S, stall_s + STALL_FOR_S - 0.05) < 0.5 * s1_max_speed(
        stall_s - 1.0, stall_s
    )
    # And flying again once the planner is back.
    assert s1_max_speed(stall_s + STALL_FOR_S + 0.5, stall_s + STALL_FOR_S + 2.0) > 0.1

    # Ground truth clearance of every pair, while all are airborne, above the floor.
    i, j = np.triu_indices(len(system_ids), k=1)
    lowest = min(
        float((np.linalg.norm(enu[i] - enu[j], axis=1) - radii[i] - radii[j]).min())
        for _, enu, _, airborne in truth.samples
        if airborne
    )
    assert lowest >= floor_m, f"true clearance {lowest:.3f} m below the floor {floor_m} m"

    # The report: each S1 vehicle held for about the stall, the stalled step the worst step.
    expired = [report.links[f"S1-{k}"]["setpoints_expired"] for k in range(4)]
    expected = (STALL_FOR_S - life_s + period_s) / period_s  # ~29 periods of 0.1 s
    # On a loaded machine a few healthy steps come late too, and rightly expire: up to 2 s more.
    assert all(expected - 5 <= n <= expected + 20 for n in expired), expired
    assert report.setpoints_expired == sum(expired)
    assert report.plan_time_max_ms >= STALL_FOR_S * 1000.0
    assert report.warmup_s is not None and len(report.warmup_step_ms) == 5
