"""Finding the real autopilots the tests fly, and checking that a test left none of its own
running: PX4 v1.17 SITL and ArduCopter 4.6 SITL, from ../shared/, an option's folder or the
environment. Where one is missing the tests skip saying how to get it, except under CI=true,
where a missing autopilot fails the run. Only processes started from the test's own build and
after the test began are counted (and killed if left): another user's autopilot on the machine
is none of the test's business."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import psutil
import pytest

from bridge.backends.ardupilot import HOW_TO_GET_ARDUPILOT, ArduPilotInstall, ArduPilotNotFoundError, find_ardupilot
from bridge.backends.px4 import HOW_TO_GET_PX4, Px4Install, Px4NotFoundError, find_px4, socket_path


def require_px4() -> Px4Install:
    """The PX4 SITL build the tests fly, or a skip (a failure under CI=true)."""
    try:
        return find_px4(None)
    except Px4NotFoundError as exc:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true but no PX4 SITL: {exc}")
        pytest.skip(f"no PX4 SITL found ({exc.reason.split(';')[0]}); to run these tests, {HOW_TO_GET_PX4}")


def require_ardupilot() -> ArduPilotInstall:
    """The ArduCopter SITL build the tests fly, or a skip (a failure under CI=true)."""
    try:
        return find_ardupilot(None)
    except ArduPilotNotFoundError as exc:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true but no ArduCopter SITL: {exc}")
        pytest.skip(
            f"no ArduCopter SITL found ({exc.reason.split(';')[0]}); to run these tests, {HOW_TO_GET_ARDUPILOT}"
        )


def processes_of(binary: Path, *, since_s: float) -> list[psutil.Process]:
    """Running processes of `binary` created after `since_s` (time.time())."""
    out = []
    for proc in psutil.process_iter(["cmdline", "create_time"]):
        try:
            cmd = proc.info["cmdline"] or []
            if cmd and cmd[0] == str(binary) and proc.info["create_time"] >= since_s:
                out.append(proc)
        except (psutil.Error, TypeError):
            continue
    return out


def px4_instances_of(procs: list[psutil.Process]) -> list[int]:
    """The PX4 instance numbers (``-i N``) of PX4 processes."""
    out = []
    for proc in procs:
        try:
            cmd = proc.cmdline()
            out.append(int(cmd[cmd.index("-i") + 1]))
        except (psutil.Error, ValueError, IndexError):
            continue
    return out


class LeftBehind:
    """Processes of `binary` a test started (created after `start()`), checked at `check()`."""

    def __init__(self, binary: Path, label: str) -> None:
        self.binary = binary
        self.label = label
        self.since_s = 0.0

    def start(self) -> LeftBehind:
        self.since_s = time.time() - 1.0
        return self

    def check(self) -> list[int]:
        """Wait up to 10 s for the test's processes to end; kill and return those that did not."""
        deadline = time.monotonic() + 10.0
        while processes_of(self.binary, since_s=self.since_s) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = processes_of(self.binary, since_s=self.since_s)
        for proc in left:
            try:
                proc.kill()  # ours: started by this test from its own build
            except psutil.Error:
                pass
        return [p.pid for p in left]


def px4_sockets_left(instances: list[int] | None = None) -> list[Path]:
    """PX4 daemon sockets (``px4-sock-N`` in the temp directory) of `instances` (default: any)."""
    found = sorted(Path(tempfile.gettempdir()).glob("px4-sock-*"))
    if instances is not None:
        found = [p for p in found if p in {socket_path(i) for i in instances}]
    return [p for p in found if p.exists()]
