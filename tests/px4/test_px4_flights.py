"""The bridge flying real PX4 v1.17 (SITL, SIH physics) end to end, over UDP on 127.0.0.1.

The shipped geographic Example 2 demo on eight PX4 instances, a fault case (a cut radio link:
PX4's own offboard-loss action as `fly` configured it, and the others avoiding the vehicle), a
real PX4 prearm failure, signing refused on an autopilot that cannot sign, and the instances
ending with their parent.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tests.px4.conftest import _px4_pids
from tests.support.stall import check_stalled_planner_held

REPO = Path(__file__).resolve().parents[2]
SWARMCOVER = [sys.executable, "-m", "bridge.apps.cli"]
#: The preflight refusal of a planner that cannot keep up (bridge/flight/startup.py).
PLANNER_TOO_SLOW = "the planner cannot keep up on this machine"


@pytest.mark.long  # a whole demo flight on eight PX4 instances (about 90 s)
def test_demo_example2_on_eight_real_px4_instances(tmp_path: Path) -> None:
    out = tmp_path / "demo"

    def fly() -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*SWARMCOVER, "demo", "--autopilot", "px4", "--out", str(out), "--no-live", "--timeout", "420"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=600,
        )

    proc = fly()
    if proc.returncode != 0 and PLANNER_TOO_SLOW in proc.stderr + proc.stdout:
        # The planner's preflight refused, rightly, on a machine starved at that moment (a CI
        # run timed its steps at 109 ms, 20 times the usual, beside eight booting PX4s): the
        # refusal is tested elsewhere (tests/integration/test_warmup_preflight.py); fly again.
        proc = fly()
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["autopilot"] == "px4"
    assert summary["converged"], summary["swarm_reports"]
    assert summary["collisions"] == 0
    assert summary["boundary_violations"] == 0
    whole = summary["whole_recording"]
    assert whole["min_clearance_m"] > 0.0, whole
    # Which vehicle, and what its swarm said at its end, when one is still armed.
    ends = {n: [e["text"] for e in r.get("events", [])][-6:] for n, r in summary["swarm_reports"].items()}
    assert whole["all_disarmed_at_end"], (whole["final_modes"], whole.get("final_armed"), ends)
    for name, rep in summary["swarm_reports"].items():
        assert min(rep["setpoint_rate_hz"].values()) > 9.0, (name, rep["setpoint_rate_hz"])
    # Every PX4 instance and both planners were measured, and the PNG and tlogs exist.
    assert sum(1 for k in summary["cpu"] if k.startswith("px4 instance")) == 8
    assert (out / "flight.png").stat().st_size > 10_000
    assert all(t["messages_read_back"] > 0 for t in summary["tlogs"].values())


@pytest.mark.long
def test_cut_link_px4_holds_on_its_own_and_the_others_avoid_it(tmp_path: Path) -> None:
    from bridge.apps.autopilot_faults import run_case

    result = run_case("link_cut", tmp_path / "link_cut")
    assert result.ok, (result.problems, result.figures, result.modes)
    # PX4 left OFFBOARD for hold within COM_OF_LOSS_T (1 s) plus its failsafe's reaction.
    assert result.figures["S1-0 mode after"] == "AUTO.LOITER"
    assert 0.5 <= result.figures["S1-0 left OFFBOARD after_s"] <= 2.5
    assert result.contacts == 0 and result.min_clearance_m is not None and result.min_clearance_m > 0.0


@pytest.mark.long  # a fault case with its flights (about 30 s)
def test_a_real_px4_prearm_failure_stops_its_swarm_before_arming(tmp_path: Path) -> None:
    from bridge.apps.autopilot_faults import run_case

    result = run_case("refused_arm", tmp_path / "refused_arm")
    assert result.ok, (result.problems, result.figures, result.modes)
    assert result.exit_codes["S1"] == 1


def test_signing_required_on_px4_stops_before_arming_and_says_why(tmp_path: Path) -> None:
    from bridge.apps.autopilot_faults import write_case_mission
    from bridge.apps.demo import Backend
    from bridge.apps.flown import read_ground_truth
    from bridge.mission import load_and_resolve

    key = tmp_path / "key.hex"
    key.write_text("ab" * 32 + "\n")
    key.chmod(0o600)
    mission = write_case_mission("signed", tmp_path)
    text = mission.read_text().replace("swarms:", f"signing: {{key_file: {key}, require: true}}\nswarms:", 1)
    mission.write_text(text)
    plan = load_and_resolve(mission)
    backend = Backend(plan, "px4", tmp_path).start()
    try:
        t0 = time.monotonic()
        proc = subprocess.run(
            [*SWARMCOVER, "fly", str(mission), "--swarm", "S1", "--no-live"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )
        took_s = time.monotonic() - t0
    finally:
        backend.stop()
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    text = proc.stdout + proc.stderr
    assert "does not sign" in text and "nothing armed" in text, text[-2000:]
    assert took_s < 15.0  # it says so at once, it does not wait for a heartbeat timeout
    truth = read_ground_truth(tmp_path / "truth.csv", plan)
    assert not truth["armed"].any()


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_px4_instances_end_with_their_parent(tmp_path: Path, how: signal.Signals) -> None:
    from bridge.apps.autopilot_faults import write_case_mission

    mission = write_case_mission("orphans", tmp_path)
    proc = subprocess.Popen(
        [*SWARMCOVER, "sitl", str(mission), "--autopilot", "px4"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 90.0
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if "sitl: ready" in line or time.monotonic() > deadline:
                break
        assert any("sitl: ready" in line for line in lines), "".join(lines)
        assert len(_px4_pids()) == 4
        proc.send_signal(how)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 10.0
        while _px4_pids() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _px4_pids() == []
    finally:
        if proc.poll() is None:
            proc.kill()
    if how == signal.SIGKILL:
        # A parent killed outright cannot remove PX4's daemon sockets; the instances are gone
        # (checked above), and the next start removes the stale sockets (`Px4Fleet._check_ports`).
        for i in range(4):
            (Path(tempfile.gettempdir()) / f"px4-sock-{i}").unlink(missing_ok=True)


#: The stall: how far into the flight (OFFBOARD takeoff included) and how long.
PX4_STALL_AT_S, PX4_STALL_FOR_S = 5.0, 3.0
#: PX4 brakes with its own acceleration and jerk limits (MPC_ACC_HOR 3 m/s^2, MPC_JERK_MAX 8):
#: from 3 m/s it needs about 1.5 s to come to a hover, measured ~1.2 s.
PX4_BRAKE_S = 1.5
#: A zero-velocity hold is flown on PX4's EKF velocity, which differs from ground truth by up to
#: 0.5 m/s (../shared/px4-sitl/README.md): held vehicles drift at 0.36-0.46 m/s true (measured
#: in two runs), against 2.2 m/s before the stall that a replayed setpoint would have kept.
PX4_HOVER_WANDER_M_S = 0.6


@pytest.mark.long  # a flight on real PX4 (about 25 s)
def test_stalled_planner_step_holds_real_px4_vehicles(tmp_path: Path) -> None:
    """The setpoint expiry on real PX4: a planner step hung for 3 s mid-flight. The streamed setpoints
    expire into holds, so PX4 brakes to a hover instead of flying on at the last velocity."""

    from bridge.apps.autopilot_faults import write_case_mission
    from bridge.apps.demo import Backend
    from bridge.apps.flown import read_ground_truth
    from bridge.flight.controller import FlightSettings, SwarmFlight, swarm_mission_from_plan
    from bridge.mission import load_and_resolve
    from bridge.procs import popen_child

    mission = write_case_mission("stall", tmp_path)
    plan = load_and_resolve(mission)
    backend = Backend(plan, "px4", tmp_path).start()
    other = None
    try:
        truth_t0_s = backend.truth_t0_s
        other = popen_child(
            [*SWARMCOVER, "fly", str(mission), "--swarm", "S2", "--duration", "16", "--no-live"],
            stdout=subprocess.DEVNULL,
            stderr=(tmp_path / "s2.log").open("wb"),
        )
        flight = SwarmFlight(
            swarm_mission_from_plan(plan, "S1"),
            duration_s=12.0,
            settings=FlightSettings(stall_step_at_s=PX4_STALL_AT_S, stall_for_s=PX4_STALL_FOR_S),
        )
        report = flight.run()
        other.wait(timeout=90)
    finally:
        if other is not None and other.poll() is None:
            other.kill()
        backend.stop()
    assert report.outcome == "duration reached", report.outcome
    truth = read_ground_truth(tmp_path / "truth.csv", plan)
    check_stalled_planner_held(
        report,
        plan,
        truth,
        truth_t0_s=truth_t0_s,
        period_s=flight.period_s,
        stall_for_s=PX4_STALL_FOR_S,
        brake_s=PX4_BRAKE_S,
        hover_wander_m_s=PX4_HOVER_WANDER_M_S,
        resumes=True,
    )
