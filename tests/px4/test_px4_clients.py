"""Third-party clients on the real PX4 instances the backend starts: MAVProxy on the watch port
sees every vehicle; MAVSDK's own offboard example flow (one setpoint, `Offboard.start()`,
velocity legs, stop, land) flies one of them."""

from __future__ import annotations

import os
import selectors
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bridge.apps.autopilot_faults import write_case_mission
from bridge.apps.demo import Backend
from bridge.apps.flown import read_ground_truth
from bridge.mission import load_and_resolve

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action, ActionError  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

#: The PX4 GCS link sends to the watch port (PX4_GCS_REMOTE_PORT), where MAVProxy listens.
WATCH_PORT = 14550


def _wait(predicate, timeout_s: float, what: str) -> float:
    t0 = time.monotonic()
    while time.monotonic() < t0 + timeout_s:
        if predicate():
            return time.monotonic() - t0
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


@pytest.fixture()
def px4_pair(tmp_path: Path):
    mission = write_case_mission("clients", tmp_path)
    plan = load_and_resolve(mission)
    backend = Backend(plan, "px4", tmp_path, gcs_port=WATCH_PORT).start()
    try:
        yield plan, backend, tmp_path
    finally:
        backend.stop()


def test_mavproxy_sees_every_px4_vehicle_on_the_watch_port(px4_pair) -> None:
    # On PATH, or beside this interpreter (a venv used without activating it).
    exe = shutil.which("mavproxy.py") or shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("MAVProxy is not installed")
    plan, _, tmp_path = px4_pair
    expected = [f"Detected vehicle {v.system_id}:1" for v in plan.vehicles]
    # MAVProxy unbuffered, and its pipe read raw: lines a buffered readline() leaves behind are
    # ones the selector never announces (likely how a CI run missed "Detected vehicle 2:1").
    proc = subprocess.Popen(
        [
            exe,
            f"--master=udpin:127.0.0.1:{WATCH_PORT}",
            "--non-interactive",
            f"--state-basedir={tmp_path}",
            "--default-modules=",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        cwd=tmp_path,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    output = b""

    def seen() -> list[str]:
        return [line.strip() for line in output.decode(errors="replace").splitlines()]

    try:
        assert proc.stdout is not None
        fd = proc.stdout.fileno()
        sel = selectors.DefaultSelector()
        sel.register(fd, selectors.EVENT_READ)
        end = time.monotonic() + 30.0
        while time.monotonic() < end and not all(any(e in line for line in seen()) for e in expected):
            if sel.select(timeout=0.5):
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                output += chunk
        sel.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    lines = seen()
    for line in expected:
        assert any(line in s for s in lines), (line, lines[-20:])


def test_mavsdk_offboard_example_flow_flies_a_px4_instance(px4_pair) -> None:
    plan, backend, tmp_path = px4_pair
    vehicle = plan.vehicles[0]
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        drone.add_any_connection(f"udpin://127.0.0.1:{vehicle.port}")
        system = drone.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
        _wait(tel.health_all_ok, 30.0, "health all ok")
        # PX4's own arming checks can still refuse for a moment after MAVSDK reports health ok
        # (seen once in CI, on a loaded machine): retried as an operator would, three times.
        for attempt in range(3):
            try:
                action.arm()
                break
            except ActionError:
                if attempt == 2:
                    raise
                time.sleep(2.0)
        _wait(tel.armed, 5.0, "armed")
        # MAVSDK's offboard example: one setpoint, then start (PX4 checks recency, not a stream).
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0, 0.0))
        offboard.start()
        _wait(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5.0, "OFFBOARD")
        _wait(lambda: tel.position().relative_altitude_m > 4.0, 20.0, "climb to 4 m in OFFBOARD")
        offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        time.sleep(4.0)
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        time.sleep(2.0)
        offboard.stop()
        _wait(lambda: tel.flight_mode() != FlightMode.OFFBOARD, 5.0, "leaving OFFBOARD")
        action.land()
        _wait(lambda: not tel.in_air(), 40.0, "landed")
        _wait(lambda: not tel.armed(), 10.0, "auto-disarm")
    finally:
        drone.destroy()
    time.sleep(1.5)  # the monitor flushes its CSV once a second
    truth = read_ground_truth(backend.truth_csv, plan)
    north = truth["pos_enu_m"][:, 0, 1]
    # 1 m/s north for 4 s on PX4's velocity loop: clearly north, short of a perfect 4 m.
    assert 1.5 < float(north.max() - north[0]) < 6.0
    assert not truth["armed"][-1, 0]
