"""Geofence conformance: the fence scenario (`fence_scripts.fence_upload_breach`) on real PX4 v1.17
SITL and on `sitl/` at once, compared quantity by quantity.

Exact where PX4 is deterministic (every MISSION_ACK and reply of the mission protocol, the items
read back, the GF_* parameters, the modes); within PX4's own spread over five runs on this 2-core
machine where it is not (docs/SITL.md): the Hold began 0.09-0.46 s after the vehicle's true
position crossed the exclusion zone's edge at 1.7-1.9 m/s (PX4 checks its estimate, which is off
the truth by tenths of a metre), and the vehicle settled 0.51-1.05 m past the edge.

`CI=true flock /tmp/real-autopilot.lock python -m pytest -q tests/conformance -k fence`
"""

from __future__ import annotations

import json
import os
import threading

import pytest

from bridge.backends.px4 import HOW_TO_GET_PX4, Px4NotFoundError, find_px4
from tests.conformance.backends import Px4Backend, SitlBackend
from tests.conformance.fence_run import run_fence

#: A minute of real PX4 beside the simulator (one module-wide recording): CI runs it after
#: the default suite (`python -m pytest -q -m long`).
pytestmark = pytest.mark.long

#: PX4 v1.17's spread over five runs (max - min): the delay from crossing the edge to the Hold
#: (0.09-0.46 s), where it settled past the edge (0.51-1.05 m), the re-requests of an abandoned
#: upload (17-19) and their period (0.27 s, +-0.02).
BREACH_DELAY_SPREAD_S = 0.37
STOP_SPREAD_M = 0.54
#: `sitl/`'s Hold brakes shorter than PX4's: at its tilt limit, PX4 along a jerk-limited
#: trajectory (open, docs/SITL.md). Measured from where the vehicle was when its heartbeat showed
#: the Hold to the deepest point past the edge, so that the detection delay (tested on its own
#: above) is not counted twice: PX4 1.69-1.76 m over 4 runs (`python -m tests.conformance.fence_run
#: px4 --runs 4`, 2.0 m/s at the edge), sitl 0.80 m. The deepest point itself moved with PX4's
#: delay, 2.50 m in one loaded run and 2.84 m in another, past a bound drawn from the first.
BRAKE_SHORTFALL_MAX_M = 1.1
REREQUEST_SPREAD = 2
REREQUEST_PERIOD_TOL_S = 0.05


@pytest.fixture(scope="module")
def fence_results() -> dict[str, dict]:
    try:
        install = find_px4(None)
    except Px4NotFoundError as exc:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true but no PX4 SITL: {exc}")
        pytest.skip(f"no PX4 SITL found ({exc.reason.split(';')[0]}); {HOW_TO_GET_PX4}")
    out: dict[str, dict] = {}

    def one(name: str, backend) -> None:
        backend.start()
        try:
            out[name] = run_fence(backend)
        finally:
            backend.stop()

    px4 = Px4Backend(install, 1)
    thread = threading.Thread(target=one, args=("sitl", SitlBackend(1)), name="fence-sitl")
    thread.start()
    try:
        one("px4", px4)
    finally:
        thread.join()
    assert all(p.poll() is not None for p in px4.fleet.processes), "PX4 instances left running"
    assert not px4.sockets_left(), f"PX4 daemon sockets left behind: {px4.sockets_left()}"
    dump = os.environ.get("SWARMCOVER_CONFORMANCE_JSON")
    if dump:  # the figures docs/SITL.md quotes
        with open(dump, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1, default=str)
    return out


def _pair(results: dict, key: str):
    for name in ("px4", "sitl"):
        assert "error" not in results[name], f"{name}: {results[name]['error']}"
        assert key in results[name], f"{name} did not measure {key}"
    return results["px4"][key], results["sitl"][key]


EXACT_KEYS = (
    "param_GF_ACTION",
    "param_GF_MAX_HOR_DIST",
    "param_GF_MAX_VER_DIST",
    "param_GF_PREDICT",
    "param_GF_SOURCE",
    "sys_status_geofence_no_fence",
    "sys_status_geofence_fence",
    "sys_status_geofence_breached",
    "count_fence_65535",
    "count_fence_63",
    "count_fence_64",
    "count_fence_65",
    "count_rally_31",
    "count_rally_32",
    "count_rally_33",
    "ack_polygon_2_vertices",
    "ack_inconsistent_vertex_counts",
    "count_after_inconsistent",
    "ack_local_frame",
    "ack_waypoint_in_fence",
    "ack_clear_fence",
    "count_after_clear",
    "reply_item_no_transfer",
    "reply_rally_count_during_fence_upload",
    "count_reply_rally_list_during_fence_upload",
    "ack_clear_during_fence_upload",
    "reply_rally_item_in_fence_upload",
    "acks_after_wrong_seq_item",
    "abandoned_rerequest_seqs",
    "abandoned_acks",
    "count_after_abandoned",
    "ack_fence_upload",
    "ack_rally_upload",
    "fence_readback",
    "rally_readback",
    "fence_readback_float",
    "ack_fence_home_excluded",
    "ack_arm_home_excluded",
    "armed_home_excluded",
    "ack_fence_reupload",
    "param_set_gf_action",
    "ack_offboard",
    "ack_arm",
    "breach_mode",
    "modes_after_breach",
    "ack_offboard_after_breach",
)


@pytest.mark.parametrize("key", EXACT_KEYS)
def test_fence_protocol_and_modes_equal_px4(fence_results, key: str) -> None:
    px4, sitl = _pair(fence_results, key)
    assert sitl == px4, f"{key}: sitl {sitl!r} vs PX4 {px4!r}"


def test_fence_offboard_is_let_back_in_after_the_breach_hold(fence_results) -> None:
    px4, sitl = _pair(fence_results, "modes_after_offboard_request")
    assert px4[-1] == "OFFBOARD" and sitl[-1] == px4[-1], (px4, sitl)


def test_fence_abandoned_upload_is_re_requested_as_often_as_px4(fence_results) -> None:
    px4, sitl = _pair(fence_results, "abandoned_rerequests")
    assert abs(sitl - px4) <= REREQUEST_SPREAD, (px4, sitl)
    px4, sitl = _pair(fence_results, "abandoned_rerequest_period_s")
    assert abs(sitl - px4) <= REREQUEST_PERIOD_TOL_S, (px4, sitl)


def test_fence_breach_hold_begins_as_soon_after_the_edge_as_px4(fence_results) -> None:
    px4, sitl = _pair(fence_results, "breach_after_cross_s")
    assert px4 is not None and sitl is not None
    assert abs(sitl - px4) <= BREACH_DELAY_SPREAD_S, f"sitl {sitl} s vs PX4 {px4} s"


def test_fence_breach_hold_settles_as_far_past_the_edge_as_px4(fence_results) -> None:
    px4, sitl = _pair(fence_results, "stop_past_edge_m")
    assert abs(sitl - px4) <= STOP_SPREAD_M, f"sitl {sitl} m vs PX4 {px4} m"


def test_fence_breach_hold_brakes_short_of_px4s_by_the_documented_gap(fence_results) -> None:
    px4_peak, sitl_peak = _pair(fence_results, "peak_past_edge_m")
    px4_hold, sitl_hold = _pair(fence_results, "breach_past_edge_m")
    px4, sitl = px4_peak - px4_hold, sitl_peak - sitl_hold
    assert px4 - BRAKE_SHORTFALL_MAX_M <= sitl <= px4 + STOP_SPREAD_M, f"braked sitl {sitl:.2f} m vs PX4 {px4:.2f} m"
