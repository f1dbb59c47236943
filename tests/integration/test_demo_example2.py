"""End to end: the geographic Example 2 flown by two planner processes through the simulator.

`swarmcover demo` on a faster variant of the shipped `configs/paper_example2_geo.yaml` (same
area, swarms and starts; 5 m altitude so takeoff and landing are short; vehicles on free
ports; every vehicle's velocity estimate wandering as PX4's does): the simulator flies every
vehicle over real UDP, and one `fly --swarm` process per swarm plans from its own telemetry and
the ADS-B traffic its vehicles relay. Checked on the simulator's ground truth: no contact, no
boundary violation, both swarms converged, the final coverage cost within `COST_TOL_RELATIVE`
of the offline `simulate` of the same mission (each swarm's mean final position within
`CENTROID_TOL_M`), every vehicle landed and disarmed, and the files an operator gets.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bridge.apps.flown import check_tlog
from bridge.mission import load_and_resolve
from planner.sim import simulate
from tests.integration.test_fly_mission_files import mission_variant, swarmcover, vehicle_count

#: Agreement of flown and offline coverage: the final total coverage cost. With PX4's velocity
#: response (sitl's default since the conformance suite) the swarms settle in other equilibria
#: of Example 2's competing pairs, as real PX4 does (README: 5.79 m max on PX4 v1.17), so the
#: final positions part by 6.6-9.4 m while the cost they reach stays within 0.40-0.43 % of the
#: offline cost (five demo runs of this variant). A planner that covers worse (a wrong gain, a
#: swarm stuck in a stand-off, a density read in the wrong frame) moves the cost by more.
COST_TOL_RELATIVE = 0.02
#: Final positions against offline, swarm by swarm: a swarm's mean final position. Vehicle by
#: vehicle the equilibria part by up to 17 m (a CI run: S2 settled in its 2 x 2 grid turned by
#: about 45 degrees, at 0.35 % of the offline cost); the mean stays put, because at a Lloyd
#: equilibrium the swarm's mass-weighted mean is the area's centroid, (40.1, 34.5), up to the
#: stand-offs of competing pairs. Measured 0.9-2.7 m (three runs); swapped axes put that
#: centroid 7.9 m away, a wrong origin by its offset.
CENTROID_TOL_M = 6.0
#: Every vehicle flies a velocity estimate in error as PX4 SIH's EKF2 does (sitl/'s model fitted to
#: the conformance run: docs/SITL.md): the reported velocities are off by tenths of a m/s for
#: seconds while the positions are right. Before the flight's filters carried that bias, the
#: planner dead-reckoned on the wrong velocities and this flight touched in each of five runs
#: (-0.23 to -0.55 m, always the cross-swarm pair S1-0 / S2-0); with it: 0.998 m
#: minimum, the start spacing, in four runs.
PX4_VELOCITY_ESTIMATE = {"vel_estimate_error_m_s": 0.25, "vel_estimate_tau_s": 2.5}


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, object]:
    from bridge.apps.netports import free_udp_port_block

    tmp = tmp_path_factory.mktemp("demo")
    n = vehicle_count()
    mission = mission_variant(tmp, free_udp_port_block(n), faults={i: dict(PX4_VELOCITY_ESTIMATE) for i in range(n)})
    out = tmp / "out"
    result = swarmcover("demo", str(mission), "--out", str(out), "--no-live", "--timeout", "240", timeout_s=330)
    return mission, out, result


def test_demo_flies_example2_to_convergence_without_contact(demo_run) -> None:
    mission, out, result = demo_run
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True
    assert summary["collisions"] == 0
    assert summary["min_clearance_m"] >= 0.0
    assert summary["boundary_violations"] == 0
    assert summary["whole_recording"]["min_clearance_m"] >= 0.0
    assert summary["whole_recording"]["boundary_violations"] == 0
    assert summary["whole_recording"]["all_disarmed_at_end"] is True
    for report in summary["swarm_reports"].values():
        assert report["converged"] and report["exit_status"] == 0
        assert min(report["setpoint_rate_hz"].values()) > 9.0  # mission rate 10 Hz, PX4 needs > 2 Hz
        # Each step's setpoints leave within the step (it kicks the streamer), not at the
        # streamer's next period, up to 100 ms later, which would put the median near 50 ms.
        assert report["setpoint_latency_ms"]["from_step"]["p50"] < 40.0
    assert "demo report" in result.stdout


def test_demo_final_positions_agree_with_offline_simulate(demo_run) -> None:
    mission, out, result = demo_run
    summary = json.loads((out / "summary.json").read_text())
    agreement = summary["agreement_with_simulate"]
    assert agreement["offline_converged"]
    assert agreement["total_final_cost"]["relative_difference"] < COST_TOL_RELATIVE, agreement
    assert max(agreement["swarm_centroid_error_m"].values()) < CENTROID_TOL_M, agreement
    # Independent of the demo's own comparison: simulate here and compare with flight.csv's end.
    plan = load_and_resolve(mission)
    offline = simulate(
        plan.starts_enu_m,
        plan.swarm_params,
        plan.area,
        density=plan.density,
        params=plan.avoidance,
        max_steps=plan.max_steps,
    )
    flown = {}
    for line in (out / "flight.csv").read_text().splitlines()[1:]:
        step, _, swarm, vehicle, e, n, _, _ = line.split(",")
        flown[(swarm, int(vehicle))] = (float(e), float(n))
    names = [s.name for s in plan.swarms]
    assert len(flown) == len(offline.swarm_of)
    for s, name in enumerate(names):
        flown_mean = np.mean([p for (swarm, _), p in flown.items() if swarm == name], axis=0)
        offline_mean = offline.positions_enu_m[-1][offline.swarm_of == s].mean(axis=0)
        assert np.linalg.norm(flown_mean - offline_mean) < CENTROID_TOL_M, (name, flown_mean, offline_mean)


def test_demo_summary_has_every_simulate_key_and_link_statistics(demo_run) -> None:
    mission, out, result = demo_run
    summary = json.loads((out / "summary.json").read_text())
    plan = load_and_resolve(mission)
    offline = simulate(
        plan.starts_enu_m, plan.swarm_params, plan.area, density=plan.density, params=plan.avoidance, max_steps=5
    )
    assert set(offline.summary()) <= set(summary)
    assert set(summary["links"]) == {f"{v.swarm}-{v.index}" for v in plan.vehicles}
    for stats in summary["links"].values():
        assert stats["received"] > 100 and stats["setpoints_sent"] > 50
        assert stats["received_by_type"].get("ADSB_VEHICLE", 0) > 0


def test_demo_writes_png_geojson_csv_and_tlogs_pymavlink_reads(demo_run) -> None:
    mission, out, result = demo_run
    png = (out / "flight.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    geo = json.loads((out / "flight.geojson").read_text())
    kinds = [f["properties"]["kind"] for f in geo["features"]]
    assert kinds.count("area") == 1 and kinds.count("trajectory") == 8
    lon, lat = geo["features"][0]["geometry"]["coordinates"][0][0]
    assert 13.40 < lon < 13.41 and 52.47 < lat < 52.48  # GeoJSON order: lon, lat (Tempelhofer Feld)
    assert (out / "flight.csv").read_text().startswith("step,time,swarm,vehicle,e,n,ve,vn")
    tlogs = sorted((out / "tlogs").glob("*.tlog"))
    assert len(tlogs) == 8
    assert check_tlog(tlogs[0]) > 500
