"""The bridge flying real ArduCopter 4.6 SITL end to end, over UDP on 127.0.0.1.

The shipped geographic Example 2 as `swarmcover demo --autopilot ardupilot` (eight instances,
started in parallel: ArduCopter needs 37-40 s before it can arm), and, signed, a planner step
stalled for 3 s mid-flight, which must hold the vehicles within the setpoint-expiry rule, not
after ArduCopter's GUID_TIMEOUT, while unsigned and wrongly signed commands injected on the
planner links change nothing. The signing case shares the stall test's flight because each
ArduCopter flight costs 40 s of boot before anything else (the CI budget: about 3 minutes for
this folder on a 2-core machine).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.stall import check_stalled_planner_held

REPO = Path(__file__).resolve().parents[2]
SWARMCOVER = [sys.executable, "-m", "bridge.apps.cli"]
EXAMPLE2 = REPO / "configs" / "paper_example2_geo.yaml"


def example2_on_free_ports(directory: Path, *, signing_key: Path | None = None) -> Path:
    """The shipped Example 2 with its planner links on free UDP ports (PX4's defaults, 14540+,
    may belong to another flight on the machine), signed with `signing_key` if given."""
    from bridge.apps.netports import free_udp_port_block

    base = free_udp_port_block(8)
    ports = iter(range(base, base + 8))
    text = re.sub(
        r"\{start_enu_m: \[(\d+), (\d+)\]\}",
        lambda m: f"{{start_enu_m: [{m.group(1)}, {m.group(2)}], url: 'udpin:127.0.0.1:{next(ports)}'}}",
        EXAMPLE2.read_text(encoding="utf-8"),
    )
    if signing_key is not None:
        text = text.replace("\nswarms:", f"\nsigning: {{key_file: {signing_key}, require: true}}\nswarms:", 1)
    path = directory / "paper_example2_geo.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def max_boundary_excess_m(summary: dict, out: Path, mission: Path) -> float:
    """How far (m) any vehicle's true centre went outside the area in the whole recording."""
    from bridge.apps.flown import read_ground_truth
    from bridge.mission import load_and_resolve
    from planner.metrics import boundary_excess_m

    plan = load_and_resolve(mission)
    truth = read_ground_truth(out / "truth.csv", plan)
    excess = boundary_excess_m(truth["pos_enu_m"][..., :2], plan.area.edge_normals, plan.area.edge_offsets)
    return float(excess.max())


@pytest.mark.long
def test_demo_example2_on_eight_real_arducopter_instances(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    mission = example2_on_free_ports(tmp_path)
    proc = subprocess.run(
        [
            *SWARMCOVER,
            "demo",
            str(mission),
            "--autopilot",
            "ardupilot",
            "--out",
            str(out),
            "--no-live",
            "--timeout",
            "300",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=420,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["autopilot"] == "ardupilot"
    assert summary["converged"], summary["swarm_reports"]
    assert summary["collisions"] == 0
    # ArduCopter lags its setpoints (WPNAV_ACCEL, PSC_JERK_XY): with the paper's one-period edge
    # horizon a vehicle sent at full speed toward an edge overshot it by 0.25-0.9 m. `fly` grows
    # the edges' horizon to four fitted response times, so it slows down to the edge instead
    # (2.07 m inside at the closest, measured).
    assert summary["boundary_violations"] == 0
    assert summary["whole_recording"]["boundary_violations"] == 0
    assert max_boundary_excess_m(summary, out, mission) <= 0.0
    whole = summary["whole_recording"]
    assert whole["min_clearance_m"] > 0.0, whole
    assert whole["contacts_3d"] == 0, whole
    assert whole["all_disarmed_at_end"], whole["final_modes"]
    for name, rep in summary["swarm_reports"].items():
        # Each planner heard the other swarm's four vehicles (ADS-B routed by ArduCopter).
        assert rep["tracks_seen"] >= 4, (name, rep["tracks_seen"], rep["traffic_reports"])
        assert any("GUID_TIMEOUT" in e for link in summary["links"].values() for e in link["events"])
    assert sum(1 for k in summary["cpu"] if k.startswith("arducopter")) == 8
    assert (out / "flight.png").stat().st_size > 10_000


#: The stall: how far into the flight (takeoff included) and how long.
AP_STALL_AT_S, AP_STALL_FOR_S = 9.0, 3.0
#: ArduCopter brakes from ~3 m/s with its own deceleration limits (WPNAV/PSC_ACC_XY, ~2.5 m/s^2
#: in GUIDED velocity control): measured 1.9 s from 3 m/s to under 0.3 m/s.
AP_BRAKE_S = 2.0
#: Hover wander of a held ArduCopter vehicle, true speed (its EKF velocity is within a few cm/s
#: of SITL's truth).
AP_HOVER_WANDER_M_S = 0.3


#: Attack window, s after S1 starts flying under the planner (before the stall).
ATTACK_FROM_S, ATTACK_FOR_S = 1.0, 4.0
#: Another key than the mission's, for the wrongly signed packets.
WRONG_KEY = bytes(range(32))


class PlannerLinkAttacker:
    """Someone else on the planner links: unsigned and wrongly signed LAND, forced DISARM and a
    3 m/s setpoint, written into each S1 link's own UDP socket (ArduCopter's SERIAL1 is a UDP
    client connected to the planner's port, so that socket is the only way in; a radio attacker
    shares the channel the same way). A thread; `sent` counts the packets."""

    def __init__(self, flight: object) -> None:
        import threading

        self.flight = flight
        self.sent = 0
        self.window_s: tuple[float, float] | None = None
        self._thread = threading.Thread(target=self._run, daemon=True, name="attacker")

    def start(self) -> PlannerLinkAttacker:
        self._thread.start()
        return self

    def join(self) -> None:
        self._thread.join(timeout=30.0)

    def _packets(self, system_id: int) -> list[bytes]:
        from pymavlink.dialects.v20 import common as mavlink2

        out = []
        for wrong in (False, True):
            mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)  # the planner's own ids
            if wrong:
                mav.signing.secret_key = WRONG_KEY
                mav.signing.sign_outgoing = True
                mav.signing.link_id = 0
                mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
            msgs = [
                mavlink2.MAVLink_command_long_message(system_id, 1, 176, 0, 1, 9, 0, 0, 0, 0, 0),  # LAND
                mavlink2.MAVLink_command_long_message(system_id, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),  # DISARM!
                mavlink2.MAVLink_set_position_target_local_ned_message(
                    0, system_id, 1, 1, 0x0DC7, 0, 0, 0, 0.0, 3.0, 0.0, 0, 0, 0, 0, 0
                ),
            ]
            out += [m.pack(mav) for m in msgs]
        return out

    def _run(self) -> None:
        flight = self.flight
        deadline_s = time.monotonic() + 120.0
        while flight._phase != "flying" and time.monotonic() < deadline_s:  # type: ignore[attr-defined]
            time.sleep(0.05)
        time.sleep(ATTACK_FROM_S)
        start_s = time.monotonic()
        while time.monotonic() < start_s + ATTACK_FOR_S:
            for own in flight._own:  # type: ignore[attr-defined]
                for packet in self._packets(own.target.system_id):
                    own.link._conn.write(packet)
                    self.sent += 1
            time.sleep(0.25)
        self.window_s = (start_s, time.monotonic())


@pytest.mark.long
def test_stalled_planner_step_holds_real_arducopter_vehicles(tmp_path: Path, ardupilot_install: object) -> None:
    """Signed: a planner step hung for 3 s mid-flight: the streamed setpoints expire into holds, so
    the vehicles stop within life + brake time, not after GUID_TIMEOUT of flying the last velocity
    on; and unsigned or wrongly signed LAND, DISARM and setpoints from someone else on the planner
    links change nothing on real ArduCopter (which obeys them unsigned when no key is set)."""
    from bridge.apps.demo import Backend
    from bridge.apps.flown import read_ground_truth
    from bridge.flight.controller import FlightSettings, SwarmFlight, swarm_mission_from_plan
    from bridge.mission import load_and_resolve
    from bridge.procs import popen_child

    key = tmp_path / "key.hex"
    key.write_text("5a" * 32 + "\n")
    key.chmod(0o600)
    mission = example2_on_free_ports(tmp_path, signing_key=key)
    plan = load_and_resolve(mission)
    backend = Backend(plan, "ardupilot", tmp_path).start()
    other = None
    attacker = None
    try:
        truth_t0_s = backend.truth_t0_s
        other = popen_child(
            [*SWARMCOVER, "fly", str(mission), "--swarm", "S2", "--duration", "18", "--no-live"],
            stdout=subprocess.DEVNULL,
            stderr=(tmp_path / "s2.log").open("wb"),
        )
        flight = SwarmFlight(
            swarm_mission_from_plan(plan, "S1"),
            duration_s=14.0,
            settings=FlightSettings(stall_step_at_s=AP_STALL_AT_S, stall_for_s=AP_STALL_FOR_S),
        )
        attacker = PlannerLinkAttacker(flight).start()
        report = flight.run()
        attacker.join()
        other.wait(timeout=90)
    finally:
        if other is not None and other.poll() is None:
            other.kill()
        backend.stop()
    assert report.outcome == "duration reached", report.outcome
    # Signed end to end: every link refuses unsigned telemetry, and S1 still heard S2 (signed
    # receiver reports routed by ArduCopter).
    assert report.tracks_seen >= 4, report.traffic_reports
    assert all(link["signing_rejected"] == 0 for link in report.links.values()), report.links
    assert "5a" * 32 not in (tmp_path / "s2.log").read_text(errors="replace")
    assert any("GUID_TIMEOUT" in e for link in report.links.values() for e in link["events"]), report.links
    truth = read_ground_truth(tmp_path / "truth.csv", plan)
    t = truth["time_s"]
    s1 = [k for k, v in enumerate(plan.vehicles) if v.swarm == "S1"]
    # The attack changed nothing: S1 stayed armed in GUIDED through it and a second after.
    assert attacker.window_s is not None and attacker.sent > 0
    a_s, b_s = (x - truth_t0_s for x in attacker.window_s)
    during = (t >= a_s) & (t <= b_s + 1.0)
    assert during.sum() >= 30
    assert (truth["mode"][during][:, s1] == "GUIDED").all(), set(truth["mode"][during][:, s1].ravel())
    assert truth["armed"][during][:, s1].all()
    print(f"attacker: {attacker.sent} unsigned or wrongly signed packets in {b_s - a_s:.1f} s, no effect")
    check_stalled_planner_held(
        report,
        plan,
        truth,
        truth_t0_s=truth_t0_s,
        period_s=flight.period_s,
        stall_for_s=AP_STALL_FOR_S,
        brake_s=AP_BRAKE_S,
        hover_wander_m_s=AP_HOVER_WANDER_M_S,
        resumes=False,
    )


@pytest.mark.parametrize("field", ["--ardupilot"])
def test_missing_ardupilot_build_is_exit_2_naming_the_option(tmp_path: Path, field: str) -> None:
    proc = subprocess.run(
        [
            *SWARMCOVER,
            "demo",
            "--autopilot",
            "ardupilot",
            field,
            str(tmp_path / "nowhere"),
            "--out",
            str(tmp_path / "o"),
            "--no-live",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--ardupilot" in proc.stdout + proc.stderr
