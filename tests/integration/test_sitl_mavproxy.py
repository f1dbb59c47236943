"""Conformance (c): MAVProxy, run non-interactively on the GCS watch port, sees every vehicle.

Two simulated vehicles stream to one watch port; `mavproxy.py --master=udpin:127.0.0.1:PORT
--non-interactive` must report both ("Detected vehicle 1:1", "Detected vehicle 2:1"), decode
PX4's Hold mode from the heartbeat's custom_mode ("Mode LOITER", MAVProxy's name for
AUTO.LOITER) and see a GPS fix at the home altitude.
"""

from __future__ import annotations

import selectors
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from sitl.geodesy import GeodeticPoint
from sitl.manifest import manifest_for_count
from sitl.simulator import SimulatorHandle

HOME = GeodeticPoint(47.397742, 8.545594, 488.0)
EXPECTED = ("Detected vehicle 1:1", "Detected vehicle 2:1", "Mode LOITER", "GPS lock at 488 meters")


def test_mavproxy_sees_both_vehicles_on_the_watch_port(free_udp_base_port, tmp_path: Path) -> None:
    # On PATH, or beside this interpreter (a venv used without activating it).
    exe = shutil.which("mavproxy.py") or shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("MAVProxy is not installed")
    base = free_udp_base_port(3)
    manifest = replace(manifest_for_count(2, HOME, base_port=base), gcs_port=base + 2)
    with SimulatorHandle(manifest) as sim:
        proc = subprocess.Popen(
            [
                exe,
                f"--master=udpin:127.0.0.1:{base + 2}",
                "--non-interactive",
                f"--state-basedir={tmp_path}",
                "--default-modules=",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            cwd=tmp_path,
        )
        seen: list[str] = []
        try:
            sel = selectors.DefaultSelector()
            sel.register(proc.stdout, selectors.EVENT_READ)
            end = time.monotonic() + 20.0
            while time.monotonic() < end and not all(any(e in line for line in seen) for e in EXPECTED):
                if sel.select(timeout=0.5):
                    line = proc.stdout.readline()
                    if not line:
                        break
                    seen.append(line.strip())
            sel.close()
            # MAVProxy's own heartbeats (1 Hz, to the last vehicle it heard) reach the vehicles.
            end = time.monotonic() + 3.0
            while time.monotonic() < end and _msgs_in(sim) == 0:
                time.sleep(0.1)
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for expected in EXPECTED:
            assert any(expected in line for line in seen), (expected, seen)
        assert _msgs_in(sim) > 0


def _msgs_in(sim: SimulatorHandle) -> int:
    return sim.link(1).counters.msgs_in + sim.link(2).counters.msgs_in
