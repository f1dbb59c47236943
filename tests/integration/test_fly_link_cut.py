"""A vehicle's link cut mid-mission (simulator knob `link_cut_at_s`), flown with `swarmcover demo`.

The bridge must mark the vehicle stale within `stale_after_s` (1 s) plus a control period,
stop commanding it and keep the others clear of it (its last known position, or where its
siblings' ADS-B receivers still hear it, inflated by how far it could have flown); the vehicle
itself falls back to HOLD by PX4's offboard-loss rule (COM_OF_LOSS_T = 1 s). Checked on the
simulator's ground truth: no contact anywhere, the cut vehicle in AUTO.LOITER within
COM_OF_LOSS_T + `HOLD_MARGIN_S` of the cut, and the rest of the mission still converging.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.integration.test_fly_mission_files import mission_variant, read_truth, swarmcover, vehicle_count

CUT_AT_S = 14.0  # simulator time: a few seconds into OFFBOARD with a 5 m takeoff
COM_OF_LOSS_T_S = 1.0
HOLD_MARGIN_S = 0.5
STALE_BOUND_S = 1.0 + 0.3  # stale_after_s + up to three control periods


@pytest.mark.slow
def test_link_cut_vehicle_is_held_and_avoided(tmp_path: Path, free_udp_base_port) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(vehicle_count()), faults={0: {"link_cut_at_s": CUT_AT_S}})
    out = tmp_path / "out"
    result = swarmcover("demo", str(mission), "--out", str(out), "--no-live", "--timeout", "240", timeout_s=330)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["collisions"] == 0 and summary["min_clearance_m"] >= 0.0
    assert summary["whole_recording"]["min_clearance_m"] >= 0.0
    assert summary["boundary_violations"] == 0
    s1 = summary["swarm_reports"]["S1"]
    stale_events = [e for e in s1["events"] if "S1-0 stale" in e["text"]]
    assert stale_events, s1["events"]
    assert summary["swarm_reports"]["S2"]["converged"] and s1["converged"]

    rows = [r for r in read_truth(out / "truth.csv") if r["system_id"] == "1"]
    offboard_before = [r for r in rows if float(r["time_s"]) < CUT_AT_S and r["mode"] == "OFFBOARD"]
    assert offboard_before, "the cut came before the vehicle was in OFFBOARD: move CUT_AT_S"
    held = [float(r["time_s"]) for r in rows if float(r["time_s"]) >= CUT_AT_S and r["mode"] == "AUTO.LOITER"]
    assert held and held[0] - CUT_AT_S <= COM_OF_LOSS_T_S + HOLD_MARGIN_S
    print(
        f"cut vehicle in hold {held[0] - CUT_AT_S:.2f} s after the cut; "
        f"min clearance {summary['min_clearance_m']:.3f} m"
    )
