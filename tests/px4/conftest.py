"""Real-PX4 tests: PX4 v1.17 SITL (SIH physics) from ../shared/px4-sitl, --px4's folder, or
$SWARMCOVER_PX4_SITL. Where none is found they skip saying how to get it, except under
CI=true, where a missing PX4 fails the run. Every test checks that it left no PX4 running."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest

from bridge.backends.px4 import Px4Install
from tests.support.autopilots import LeftBehind, px4_sockets_left, require_px4


def _px4_pids() -> list[int]:
    out = subprocess.run(["pgrep", "-f", "bin/px4 -i"], capture_output=True, text=True, check=False).stdout
    return [int(x) for x in out.split()]


@pytest.fixture(scope="session")
def px4_install() -> Px4Install:
    """The PX4 SITL build the tests fly, or a skip (a failure under CI=true)."""
    return require_px4()


@pytest.fixture(autouse=True)
def no_px4_left_behind(px4_install: Px4Install) -> Iterator[None]:
    """Refuse to start beside another PX4 (instance numbers and ports would clash), and check that
    the test stopped every instance it ran (only those: created from this build during the test)."""
    if _px4_pids():
        pytest.fail(f"PX4 instances already running before the test: {_px4_pids()}")
    sockets_before = set(px4_sockets_left())
    ours = LeftBehind(px4_install.px4_bin, "PX4").start()
    yield
    left = ours.check()
    sockets = [p for p in px4_sockets_left() if p not in sockets_before]
    assert not left, f"PX4 processes left running (killed): {left}"
    assert not sockets, f"PX4 daemon sockets left behind: {sockets}"
