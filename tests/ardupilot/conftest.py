"""Real-ArduPilot tests: ArduCopter 4.6 SITL (ArduPilot's own physics) from ../shared/ardupilot-sitl,
--ardupilot's folder, or $SWARMCOVER_ARDUPILOT_SITL. Where none is found they skip saying how to
get it, except under CI=true, where a missing ArduPilot fails the run. Every test checks that the
ArduCopter processes it started are gone afterwards (others' instances on the machine are left
alone: only processes started from this test's own build and newer than the test are counted)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from bridge.backends.ardupilot import ArduPilotInstall
from tests.support.autopilots import LeftBehind, require_ardupilot


@pytest.fixture(scope="session")
def ardupilot_install() -> ArduPilotInstall:
    """The ArduCopter SITL build the tests fly, or a skip (a failure under CI=true)."""
    return require_ardupilot()


@pytest.fixture(autouse=True)
def no_arducopter_left_behind(ardupilot_install: ArduPilotInstall) -> Iterator[None]:
    """Check that the test stopped every ArduCopter instance it started."""
    ours = LeftBehind(ardupilot_install.arducopter_bin, "ArduCopter").start()
    yield
    left = ours.check()
    assert not left, f"ArduCopter processes left running (killed): {left}"
