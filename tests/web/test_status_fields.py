"""What a flight's status carries for the web view (cells, targets, position times, convergence,
events), from `SwarmFlight.status()` on a fake clock and fake links (no sockets)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from shapely.geometry import Point, Polygon

from bridge.apps.liveview import status_dict
from bridge.flight.controller import FlightSettings, SwarmFlight
from tests.bridge.test_flight_state_machine import SQUARE, THREE, _mission_yaml
from tests.support.fake_link import FakeClock, FakeFleet, FakeStopEvent

pytestmark = pytest.mark.timeout(120)


def test_status_has_each_vehicles_cell_containing_it_its_target_and_its_sample_time(tmp_path: Path) -> None:
    mission = _mission_yaml(tmp_path, area=SQUARE, starts=THREE)
    clock = FakeClock()
    stop = FakeStopEvent(clock)
    fleet = FakeFleet.for_mission(mission, clock, starts_enu_m=THREE)
    flight = SwarmFlight(
        mission, settings=FlightSettings(), duration_s=4.0, stop_event=stop, clock=clock, link_factory=fleet
    )
    samples: list[dict[str, Any]] = []
    clock.every(0.25, lambda: samples.append(status_dict(flight.status())))
    clock.at(clock.start_s + 60.0, stop.set)
    flight.run()
    samples = [json.loads(json.dumps(s)) for s in samples]  # as the status file has them
    flying = [s for s in samples if s["cells_enu_m"]]
    assert len(flying) >= 8, "no status carried cells while flying"
    for s in flying:
        assert s["cell_vehicles"] == ["S1-0", "S1-1", "S1-2"] and len(s["targets_enu_m"]) == 3
        assert s["monotonic_s"] is not None and s["converge_hold_s"] > 0
        by_name = {v["name"]: v for v in s["vehicles"]}
        for name, ring, target in zip(s["cell_vehicles"], s["cells_enu_m"], s["targets_enu_m"]):
            cell = Polygon(ring)
            assert cell.is_valid and cell.area > 0
            assert cell.buffer(1e-6).contains(Point(target))  # the centroid of a convex cell is in it
            v = by_name[name]
            # A cell is its generator's: the vehicle sits in it (up to the motion since the step, < 1 m).
            assert cell.buffer(1.0).contains(Point(v["pos_enu_m"]))
            assert v["pos_time_boot_s"] is not None and v["pos_time_s"] <= s["monotonic_s"]
    final = status_dict(flight.status())
    texts = [e["text"] for e in final["events"]]
    assert "all vehicles in OFFBOARD" in texts and any(t.startswith("duration of") for t in texts), texts
    assert isinstance(final["converged"], bool)
