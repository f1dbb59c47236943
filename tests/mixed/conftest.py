"""Missions flown on real PX4 and real ArduCopter at once: both builds are needed (see
tests/support/autopilots.py for where they are found; outside CI a missing one skips)."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest

from bridge.backends.ardupilot import ArduPilotInstall
from bridge.backends.px4 import Px4Install
from tests.support.autopilots import LeftBehind, px4_sockets_left, require_ardupilot, require_px4


@pytest.fixture(scope="session")
def px4_install() -> Px4Install:
    return require_px4()


@pytest.fixture(scope="session")
def ardupilot_install() -> ArduPilotInstall:
    return require_ardupilot()


@pytest.fixture(autouse=True)
def no_autopilot_left_behind(px4_install: Px4Install, ardupilot_install: ArduPilotInstall) -> Iterator[None]:
    """No PX4 running before (instance numbers would clash); none of ours left after."""
    running = subprocess.run(["pgrep", "-f", "bin/px4 -i"], capture_output=True, text=True, check=False).stdout
    if running.split():
        pytest.fail(f"PX4 instances already running before the test: {running.split()}")
    sockets_before = set(px4_sockets_left())
    px4 = LeftBehind(px4_install.px4_bin, "PX4").start()
    arducopter = LeftBehind(ardupilot_install.arducopter_bin, "ArduCopter").start()
    yield
    left = {"PX4": px4.check(), "ArduCopter": arducopter.check()}
    assert not any(left.values()), f"autopilot processes left running (killed): {left}"
    sockets = [p for p in px4_sockets_left() if p not in sockets_before]
    assert not sockets, f"PX4 daemon sockets left behind: {sockets}"
