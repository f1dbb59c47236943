"""The conformance suite's fixtures: every script run once per backend per session, both
backends at once (real PX4 v1.17 SITL and `sitl/`), the results shared by every test.

PX4 is found as tests/px4 finds it (`$SWARMCOVER_PX4_SITL`, else ../shared/px4-sitl): without
it the tests skip saying how to get it, except under CI=true, where they fail. A backend's run
that was starved (scripts that could not finish, or an autopilot clock below
`MIN_REALTIME_FACTOR` of the wall clock: PX4's SIH slows down, `sitl/` skips ticks) is repeated
once, alone.
Every PX4 process and daemon socket the suite started is checked gone at the end.
"""

from __future__ import annotations

import json
import os
import threading

import pytest

from bridge.backends.px4 import HOW_TO_GET_PX4, Px4NotFoundError, find_px4
from tests.conformance.backends import Px4Backend, SitlBackend
from tests.conformance.run import VEHICLES, run_scripts

#: Quantities without which a run counts as starved and is repeated once, alone (a timing taken
#: while the autopilot or the client stalled is left unmeasured: `scripts.MAX_TELEMETRY_STALL_S`).
REQUIRED = {
    "ground_rules_takeoff_steps_loss": (
        "takeoff_delay_s",
        "step_n1_sse_m_s",
        "loss_hold_time_s",
        "loss_land_time_s",
        "land_ground_to_disarm_s",
    ),
    "telemetry_params_adsb_rtl": ("adsb_relayed_count", "loss_default_time_s", "rtl_max_height_m"),
    "mavsdk_offboard_start": ("leg_north_m", "left_offboard_s"),
}


#: Below this ratio of autopilot time to wall time over a whole script, or below the second
#: over its worst window (scripts.REALTIME_WINDOW_S), a run counts as starved.
MIN_REALTIME_FACTOR = 0.95
MIN_WINDOW_REALTIME_FACTOR = 0.85


def _complete(results: dict) -> bool:
    if not all(results.get(script, {}).get(key) is not None for script, keys in REQUIRED.items() for key in keys):
        return False
    factors = [r.get("realtime_factor") for r in results.values() if isinstance(r, dict) and "realtime_factor" in r]
    return all(f is not None and f[0] >= MIN_REALTIME_FACTOR and f[1] >= MIN_WINDOW_REALTIME_FACTOR for f in factors)


def _run_px4(install) -> dict:
    backend = Px4Backend(install, VEHICLES)
    backend.start()
    try:
        return run_scripts(backend)
    finally:
        backend.stop()
        procs = backend.fleet.processes
        assert all(p.poll() is not None for p in procs), "PX4 instances left running"
        assert not backend.sockets_left(), f"PX4 daemon sockets left behind: {backend.sockets_left()}"


def _run_sitl() -> dict:
    backend = SitlBackend(VEHICLES).start()
    try:
        return run_scripts(backend)
    finally:
        backend.stop()


@pytest.fixture(scope="session")
def conformance_results() -> dict[str, dict]:
    """{"px4": results, "sitl": results}: the scripts on both backends, run at once."""
    try:
        install = find_px4(None)
    except Px4NotFoundError as exc:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true but no PX4 SITL: {exc}")
        pytest.skip(f"no PX4 SITL found ({exc.reason.split(';')[0]}); to run the conformance suite, {HOW_TO_GET_PX4}")
    out: dict[str, dict] = {}

    def sitl() -> None:
        out["sitl"] = _run_sitl()

    thread = threading.Thread(target=sitl, name="conformance-sitl")
    thread.start()
    try:
        out["px4"] = _run_px4(install)
    finally:
        thread.join()
    # A starved run is repeated once, alone (less load than both backends at once).
    if not _complete(out["px4"]):
        out["px4"] = _run_px4(install)
    if not _complete(out["sitl"]):
        out["sitl"] = _run_sitl()
    dump = os.environ.get("SWARMCOVER_CONFORMANCE_JSON")
    if dump:  # the figures docs/SITL.md quotes
        with open(dump, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1, default=str)
    return out
