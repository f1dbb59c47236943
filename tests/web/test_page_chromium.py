"""The page in headless Chromium without a flight: a mission with a no-fly zone, vehicles at
their starts (one silent), served by the real server on a free port. Checks the geometry the
flight test cannot see from a moving picture: north up, east right, distances and discs to the
scale bar's scale, the zone drawn, the silent vehicle alone marked."""

from __future__ import annotations

import json
import time
from itertools import combinations
from pathlib import Path

import numpy as np
import pytest

from bridge.apps.webview import scene_from_plan
from bridge.mission import load_and_resolve
from bridge.web.address import WebAddress
from bridge.web.board import StateBoard
from bridge.web.server import WebServer
from tests.web.chromium import Chromium, require_chromium
from tests.web.test_demo_web import DOM_PROBE

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "configs" / "paper_example2_geo_disc.yaml"
SILENT = "S2-0"


def _statuses(plan, now_s: float) -> list[dict]:
    out = []
    for s in plan.swarms:
        vehicles = [
            {
                "name": f"{v.swarm}-{v.index}",
                "state": "active",
                "mode": "OFFBOARD",
                "armed": True,
                "link_age_s": 3.0 if f"{v.swarm}-{v.index}" == SILENT else 0.05,
                "pos_enu_m": [float(v.start_enu_m[0]), float(v.start_enu_m[1])],
                "alt_m": 5.0,
                "speed_m_s": 0.0,
                "pos_time_s": now_s,
                "pos_time_boot_s": 10.0,
            }
            for v in s.vehicles
        ]
        out.append(
            {
                "swarm": s.name,
                "phase": "flying",
                "elapsed_s": 10.0,
                "steps": 1,
                "vehicles": vehicles,
                "tracks": 0,
                "stale_tracks": 0,
                "min_clearance_m": None,
                "coverage_cost": 1.0e6,
                "monotonic_s": now_s,
                "converged": False,
                "calm_s": 1.0,
                "converge_hold_s": 5.0,
            }
        )
    return out


def test_page_draws_the_mission_north_up_to_scale_with_its_zone_and_the_silent_vehicle(tmp_path: Path) -> None:
    require_chromium()
    plan = load_and_resolve(MISSION)
    assert plan.zones, "the mission lost its no-fly zone"
    board = StateBoard(scene_from_plan(plan))
    board.update(_statuses(plan, time.monotonic()))
    with WebServer(board, WebAddress("127.0.0.1", 0)) as server, Chromium(tmp_path / "chromium") as browser:
        page = browser.page()
        page.navigate(server.url)
        dom = None
        deadline_s = time.monotonic() + 30.0
        while time.monotonic() < deadline_s:
            board.update(_statuses(plan, time.monotonic()))
            try:
                dom = json.loads(page.evaluate(DOM_PROBE))
            except AssertionError:
                dom = None
            if dom and dom["seq"] and all(v["drawn"] for v in dom["vehicles"]):
                break
            time.sleep(0.25)
        assert dom and all(v["drawn"] for v in dom["vehicles"]), dom
        # The zone is drawn over the area, not hidden under it: what is on screen at its centroid.
        ref = next(v for v in dom["vehicles"])
        ref_enu = next(p.start_enu_m for p in plan.vehicles if f"{p.swarm}-{p.index}" == ref["name"])
        centre = np.asarray(plan.free_space.holes_enu_m[0], dtype=float).mean(axis=0)
        x = ref["px"][0] + (centre[0] - ref_enu[0]) * dom["px_per_m"]
        y = ref["px"][1] - (centre[1] - ref_enu[1]) * dom["px_per_m"]
        on_top = page.evaluate(f"document.elementFromPoint({x}, {y}).getAttribute('class')")
        shot = page.screenshot(tmp_path / "page.png")
    assert on_top == "zone", f"at the zone's centre the page shows {on_top!r}"
    assert dom["zones"] == len(plan.zones)
    px_per_m = dom["px_per_m"]
    drawn = {v["name"]: v for v in dom["vehicles"]}
    starts = {f"{v.swarm}-{v.index}": v.start_enu_m for v in plan.vehicles}
    for a, b in combinations(sorted(starts), 2):
        de, dn = starts[b][0] - starts[a][0], starts[b][1] - starts[a][1]
        dx, dy = drawn[b]["px"][0] - drawn[a]["px"][0], drawn[b]["px"][1] - drawn[a]["px"][1]
        assert dx / px_per_m == pytest.approx(de, abs=0.05 * np.hypot(de, dn) + 0.1)  # east is right
        assert -dy / px_per_m == pytest.approx(dn, abs=0.05 * np.hypot(de, dn) + 0.1)  # north is up
    for s in plan.swarms:
        for v in s.vehicles:
            assert drawn[f"{v.swarm}-{v.index}"]["r_px"] / px_per_m == pytest.approx(s.params.radius_m, rel=0.05)
    assert [n for n, v in drawn.items() if v["stale"]] == [SILENT]
    assert drawn[SILENT]["detail"].startswith("STALE")
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
