"""Real-PX4 tests: PX4 v1.17 SITL (SIH physics) from ../shared/px4-sitl, --px4's folder, or
$SWARMCOVER_PX4_SITL. Where none is found they skip saying how to get it, except under
CI=true, where a missing PX4 fails the run. Every test checks that it left no PX4 running."""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bridge.px4_sitl import HOW_TO_GET_PX4, Px4Install, Px4NotFoundError, find_px4


def _px4_pids() -> list[int]:
    out = subprocess.run(["pgrep", "-f", "bin/px4 -i"], capture_output=True, text=True, check=False).stdout
    return [int(x) for x in out.split()]


def _px4_sockets() -> list[Path]:
    return sorted(Path(tempfile.gettempdir()).glob("px4-sock-*"))


@pytest.fixture(scope="session")
def px4_install() -> Px4Install:
    """The PX4 SITL build the tests fly, or a skip (a failure under CI=true)."""
    try:
        return find_px4(None)
    except Px4NotFoundError as exc:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true but no PX4 SITL: {exc}")
        pytest.skip(f"no PX4 SITL found ({exc.reason.split(';')[0]}); to run these tests, {HOW_TO_GET_PX4}")


@pytest.fixture(autouse=True)
def no_px4_left_behind(px4_install: Px4Install) -> Iterator[None]:
    """Refuse to start beside another PX4, and check that the test stopped every instance it ran."""
    if _px4_pids():
        pytest.fail(f"PX4 instances already running before the test: {_px4_pids()}")
    yield
    deadline = time.monotonic() + 10.0
    while _px4_pids() and time.monotonic() < deadline:
        time.sleep(0.2)
    left = _px4_pids()
    sockets = [p for p in _px4_sockets() if p.exists()]
    if left:
        subprocess.run(["pkill", "-KILL", "-f", "bin/px4 -i"], check=False)
    assert not left, f"PX4 processes left running: {left}"
    assert not sockets, f"PX4 daemon sockets left behind: {sockets}"
