"""Example 2 flown with 1 m GPS noise and no configured margin.

`swarmcover demo` on the shipped geographic Example 2 (5 m altitude, free ports) with every
`safety_margin_m` removed and `pos_noise_m: 1.0` (1 sigma per axis, every reported position)
on every simulated vehicle. Before the filters the swarms never converged within 150 s: the
commands jittered on raw positions. Checked on ground truth: converged, no contact, clearance
over the mission's floor, the noise measured by the filters (not configured) near 1 m, and the
margin the flight derived from it reported.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from bridge.apps.netports import free_udp_port_block
from bridge.mission import load_and_resolve
from planner.algorithm import clearance_floor_m
from tests.integration.test_fly_mission_files import mission_variant, swarmcover, vehicle_count

NOISE_M = 1.0


@pytest.mark.long
def test_example2_with_1m_gps_noise_converges_with_measured_margins(tmp_path: Path) -> None:
    n = vehicle_count()
    mission = mission_variant(tmp_path, free_udp_port_block(n), faults={i: {"pos_noise_m": NOISE_M} for i in range(n)})
    data = yaml.safe_load(mission.read_text(encoding="utf-8"))
    for swarm in data["swarms"]:
        swarm.pop("safety_margin_m", None)
        swarm.pop("auto_margin", None)
    mission.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    plan = load_and_resolve(mission)
    out = tmp_path / "out"
    result = swarmcover("demo", str(mission), "--out", str(out), "--no-live", "--timeout", "300", timeout_s=400)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True, summary["swarm_reports"]
    assert summary["collisions"] == 0 and summary["whole_recording"]["contacts_3d"] == 0
    floor_m = clearance_floor_m(plan.swarm_params, plan.avoidance)
    assert summary["min_clearance_m"] >= floor_m, (summary["min_clearance_m"], floor_m)
    for name, rep in summary["swarm_reports"].items():
        noise = list(rep["position_noise_m"].values())
        # Covariance matching over a 50-sample window (bridge/flight/estimation.py) reads low when the
        # predicted variance it subtracts is a manoeuvring vehicle's and high while one manoeuvres:
        # 0.73-1.30 m seen for 1 m.
        assert len(noise) == 4 and all(0.6 * NOISE_M <= v <= 1.5 * NOISE_M for v in noise), (name, noise)
        # Filtered: the planner's uncertainty is well below the raw noise, and it is in the margin.
        assert 0.0 < rep["filter_sigma_max_m"] < 0.6 * NOISE_M, rep["filter_sigma_max_m"]
        assert rep["margin_max_m"] >= 3.0 * 0.1  # 3 sigma of a settled filter at least
        assert rep["link_latency_s"] is not None and rep["link_latency_s"] < 0.5
    assert "measured position noise up to" in result.stdout
