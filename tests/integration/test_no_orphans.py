"""Processes end with their parent: `swarmcover sitl MISSION` stopped with
SIGTERM, SIGINT or SIGKILL leaves no `python -m sitl` child sending heartbeats."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from tests.integration.test_fly_mission_files import mission_variant

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])
def test_sitl_command_leaves_no_simulator_behind(tmp_path: Path, free_udp_base_port, how: signal.Signals) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(8))
    proc = subprocess.Popen(
        [sys.executable, "-m", "bridge.apps.cli", "sitl", str(mission)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    children: list[psutil.Process] = []
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 30.0
        for line in proc.stdout:
            if "sitl: ready" in line or time.monotonic() > deadline:
                break
        children = psutil.Process(proc.pid).children(recursive=True)
        assert any("sitl" in " ".join(c.cmdline()) for c in children), [c.cmdline() for c in children]
        proc.send_signal(how)
        proc.wait(timeout=20)
        gone, alive = psutil.wait_procs(children, timeout=10)
        assert not alive, [c.cmdline() for c in alive]
    finally:
        if proc.poll() is None:
            proc.kill()
        for child in children:
            if child.is_running():
                child.kill()


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])
def test_montecarlo_worker_processes_end_with_it(tmp_path: Path, how: signal.Signals) -> None:
    """`montecarlo --workers 2` starts a process pool; no worker outlives the command."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bridge.apps.cli",
            "montecarlo",
            str(REPO / "configs/paper_montecarlo.yaml"),
            "--runs",
            "400",
            "--workers",
            "2",
            "--out",
            str(tmp_path / "mc"),
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    children: list[psutil.Process] = []
    try:
        deadline = time.monotonic() + 60.0
        while len(children) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
            children = [c for c in psutil.Process(proc.pid).children(recursive=True)]
        assert len(children) >= 2, "the worker pool never started"
        time.sleep(1.0)  # workers busy with runs
        proc.send_signal(how)
        proc.wait(timeout=30)
        gone, alive = psutil.wait_procs(children, timeout=10)
        assert not alive, [c.cmdline() for c in alive]
    finally:
        if proc.poll() is None:
            proc.kill()
        for c in children:
            if c.is_running():
                c.kill()
