"""Refusals and interruptions, flown through the simulator over UDP on 127.0.0.1.

- a vehicle whose pre-arm checks fail (simulator knob `refuse_arm`): `fly` refuses before
  arming anything, exit 1, the vehicle named;
- the same vehicle when the bridge skips its pre-arm check and asks anyway: the arm is
  refused (COMMAND_ACK denied), the mission stops with CommandRejectedError naming it, and the
  vehicle already armed is disarmed again: nobody is armed afterwards;
- Ctrl-C (SIGINT) to `swarmcover fly MISSION` during flight: every vehicle ends in HOLD
  (AUTO.LOITER), armed and in the air, seen both in the simulator's ground truth and in the
  vehicles' own heartbeats.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.autopilots import px4
from bridge.backends.builtin import SimulatorProcess, build_manifest, write_manifest
from bridge.errors import CommandRejectedError
from bridge.flight.controller import FlightSettings, SwarmFlight, swarm_mission_from_plan
from bridge.mission import load_and_resolve
from tests.integration.test_fly_mission_files import (
    heartbeat_modes,
    mission_variant,
    read_truth,
    swarmcover,
    vehicle_count,
    wait_for_truth,
)

REFUSING = 1  # global index of the vehicle whose pre-arm checks fail: S1's second


def _start_sim(tmp_path: Path, mission: Path) -> tuple[SimulatorProcess, Path]:
    plan = load_and_resolve(mission)
    truth = tmp_path / "truth.csv"
    manifest = write_manifest(build_manifest(plan, ground_truth_csv=truth), tmp_path / "manifest.json")
    return SimulatorProcess(manifest, log_path=tmp_path / "sitl.log").start(), truth


def test_refusing_vehicle_stops_fly_before_anything_is_armed(tmp_path: Path, free_udp_base_port) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(vehicle_count()), faults={REFUSING: {"refuse_arm": True}})
    sim, truth = _start_sim(tmp_path, mission)
    try:
        result = swarmcover("fly", str(mission), "--swarm", "S1", "--no-live", timeout_s=120)
    finally:
        sim.stop()
    assert result.returncode == 1, result.stderr[-2000:]
    assert "S1-1" in result.stderr and "PREARM_CHECK" in result.stderr and "nothing armed" in result.stderr
    assert "Traceback" not in result.stderr
    rows = read_truth(truth)
    assert rows and not any(r["armed"] == "1" for r in rows)


def test_arm_refused_by_ack_stops_the_mission_and_disarms_the_others(tmp_path: Path, free_udp_base_port) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(vehicle_count()), faults={REFUSING: {"refuse_arm": True}})
    sim, truth = _start_sim(tmp_path, mission)
    try:
        plan = load_and_resolve(mission)
        flight = SwarmFlight(swarm_mission_from_plan(plan, "S1"), settings=FlightSettings(check_prearm=False))
        with pytest.raises(CommandRejectedError) as info:
            flight.run()
        assert info.value.vehicle == "S1-1" and info.value.command == "arm"
        assert info.value.result in ("DENIED", "TEMPORARILY_REJECTED", "FAILED")
        # The vehicle armed before the refusal was disarmed again, then switched out of OFFBOARD (a disarmed vehicle may stay in it on PX4 v1.17).
        wait_for_truth(
            truth,
            lambda rows: all(r["armed"] == "0" and r["mode"] != "OFFBOARD" for r in rows.values()),
            timeout_s=10,
            what="every vehicle disarmed and out of OFFBOARD",
        )
    finally:
        sim.stop()
    # S1-0 had been armed before the refusal (its window may be shorter than the truth's
    # 10 Hz sampling, so the link's record says it), the refusing vehicle never was.
    assert "arm accepted" in flight.report.links["S1-0"]["events"]
    rows = read_truth(truth)
    assert not any(r["armed"] == "1" and r["system_id"] == str(REFUSING + 1) for r in rows)


def test_sigint_during_flight_leaves_every_vehicle_in_hold(tmp_path: Path, free_udp_base_port) -> None:
    base = free_udp_base_port(vehicle_count())
    mission = mission_variant(tmp_path, base)
    sim, truth = _start_sim(tmp_path, mission)
    try:
        fly = subprocess.Popen(
            [sys.executable, "-m", "bridge.apps.cli", "fly", str(mission), "--no-live"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            # In OFFBOARD and up (the OFFBOARD takeoff climbs under the planner).
            wait_for_truth(
                truth,
                lambda rows: (
                    len(rows) == 8 and all(r["mode"] == "OFFBOARD" and float(r["down_m"]) < -4.0 for r in rows.values())
                ),
                timeout_s=60,
                what="every vehicle in OFFBOARD above 4 m",
            )
            fly.send_signal(signal.SIGINT)
            output, _ = fly.communicate(timeout=60)
        finally:
            if fly.poll() is None:
                fly.kill()
        assert fly.returncode == 0, output[-2000:]
        assert "stopped by operator" in output
        # Ground truth: in HOLD, armed, in the air, a few seconds later still (no offboard loss).
        latest = wait_for_truth(
            truth,
            lambda rows: all(r["mode"] == "AUTO.LOITER" for r in rows.values()),
            timeout_s=10,
            what="every vehicle in AUTO.LOITER",
        )
        assert all(r["armed"] == "1" and float(r["down_m"]) < -3.0 for r in latest.values())
        # The vehicles' own heartbeats say the same (PX4's custom_mode of AUTO.LOITER).
        modes = heartbeat_modes(list(range(base, base + 8)))
        assert len(modes) == 8
        assert all(px4.decode_custom_mode(mode) == px4.HOLD and armed for mode, armed in modes.values())
    finally:
        sim.stop()


@pytest.mark.slow
def test_supervisor_killed_then_restarted_planners_take_over_airborne_vehicles(
    tmp_path: Path, free_udp_base_port
) -> None:
    base = free_udp_base_port(vehicle_count())
    mission = mission_variant(tmp_path, base)
    sim, truth = _start_sim(tmp_path, mission)
    try:
        fly = subprocess.Popen(
            [sys.executable, "-m", "bridge.apps.cli", "fly", str(mission), "--no-live"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            wait_for_truth(
                truth,
                lambda rows: (
                    len(rows) == 8 and all(r["mode"] == "OFFBOARD" and float(r["down_m"]) < -4.0 for r in rows.values())
                ),
                timeout_s=60,
                what="every vehicle in OFFBOARD above 4 m",
            )
            fly.kill()  # SIGKILL: no chance to forward anything
            fly.wait(timeout=10)
            latest = wait_for_truth(
                truth,
                lambda rows: all(r["mode"] == "AUTO.LOITER" for r in rows.values()),
                timeout_s=20,
                what="every vehicle in AUTO.LOITER after the supervisor died",
            )
            assert all(r["armed"] == "1" for r in latest.values())
        finally:
            if fly.poll() is None:
                fly.kill()
        # A restarted planner takes the airborne vehicles over without re-arming them.
        killed_at_s = max(float(r["time_s"]) for r in read_truth(truth))
        again = swarmcover("fly", str(mission), "--duration", "3", "--no-live", timeout_s=120)
        assert again.returncode == 0, again.stderr[-2000:] + again.stdout[-2000:]
        output = again.stdout + again.stderr
        assert output.count("already airborne: taken over without arming") == 8
        after = [r for r in read_truth(truth) if float(r["time_s"]) > killed_at_s]
        assert any(r["mode"] == "OFFBOARD" for r in after)
        assert all(r["armed"] == "1" for r in after)  # never disarmed, never re-armed
    finally:
        sim.stop()
