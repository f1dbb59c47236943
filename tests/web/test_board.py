"""The web view's state (`bridge.web.board`) from plain statuses, with a fake clock: no sockets."""

from __future__ import annotations

import json
from typing import Any

import pytest

from bridge.web.board import STALE_LINK_AGE_S, StateBoard, closest_pair
from bridge.web.scene import build_scene

SQUARE = ((0.0, 0.0), (100.0, 0.0), (100.0, 80.0), (0.0, 80.0))


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


def scene() -> Any:
    return build_scene(
        "test", SQUARE, [((40, 40), (50, 40), (50, 50))], [("S1", 1.0, ["S1-0", "S1-1"]), ("S2", 2.0, ["S2-0"])]
    )


def vehicle(
    name: str, pos: tuple[float, float] | None, *, state: str = "active", age_s: float | None = 0.05, armed: bool = True
) -> dict[str, Any]:
    return {
        "name": name,
        "state": state,
        "mode": "OFFBOARD",
        "armed": armed,
        "link_age_s": age_s,
        "pos_enu_m": pos,
        "alt_m": 5.0,
        "speed_m_s": 0.5,
        "pos_time_s": 999.9,
        "pos_time_boot_s": 12.3,
    }


def status(
    swarm: str,
    vehicles: list[dict[str, Any]],
    *,
    built_s: float,
    phase: str = "flying",
    events: tuple[dict[str, Any], ...] = (),
    **extra: Any,
) -> dict[str, Any]:
    return {
        "swarm": swarm,
        "phase": phase,
        "elapsed_s": 10.0,
        "steps": 42,
        "vehicles": vehicles,
        "tracks": 0,
        "stale_tracks": 0,
        "min_clearance_m": 3.0,
        "coverage_cost": 1234.5,
        "monotonic_s": built_s,
        "converged": False,
        "calm_s": None,
        "converge_hold_s": 5.0,
        "events": list(events),
        **extra,
    }


def test_state_lists_every_vehicle_of_the_scene_with_the_api_fields() -> None:
    clock = FakeClock()
    board = StateBoard(scene(), clock=clock)
    cells = [[[0, 0], [50, 0], [50, 80], [0, 80]], [[50, 0], [100, 0], [100, 80], [50, 80]]]
    board.update(
        [
            status(
                "S1",
                [vehicle("S1-0", (10.0, 10.0)), vehicle("S1-1", (60.0, 10.0))],
                built_s=clock.now_s,
                cells_enu_m=cells,
                cell_vehicles=["S1-0", "S1-1"],
                targets_enu_m=[[25, 40], [75, 40]],
            )
        ]
    )
    state = board.snapshot().state
    assert [v["name"] for v in state["vehicles"]] == ["S1-0", "S1-1", "S2-0"]
    for v in state["vehicles"]:
        assert {"swarm", "name", "pos_enu_m", "mode", "armed", "link_age_s"} <= set(v)
    s2 = state["vehicles"][2]
    assert s2["pos_enu_m"] is None and s2["stale"] is True  # S2 has published nothing yet
    s1 = state["swarms"][0]
    assert s1["cells_enu_m"] == cells and s1["cost"] == 1234.5 and s1["converged"] is False
    assert s1["targets_enu_m"] == [[25, 40], [75, 40]]
    assert {"cells_enu_m", "cost", "converged"} <= set(state["swarms"][1])
    assert json.loads(board.snapshot().state_json) == state


def test_min_clearance_is_the_closest_pair_over_every_swarm_disc_to_disc() -> None:
    vehicles = [
        {"name": "a", "pos_enu_m": [0.0, 0.0], "radius_m": 1.0},
        {"name": "b", "pos_enu_m": [10.0, 0.0], "radius_m": 1.0},
        {"name": "c", "pos_enu_m": [0.0, 5.0], "radius_m": 2.0},
        {"name": "d", "pos_enu_m": None, "radius_m": 1.0},
    ]
    clearance, pair = closest_pair(vehicles)
    assert clearance == pytest.approx(5.0 - 1.0 - 2.0) and pair == ["a", "c"]
    assert closest_pair(vehicles[:1]) == (None, None)


def test_a_vehicle_is_stale_once_its_link_age_aged_to_now_passes_the_limit() -> None:
    clock = FakeClock()
    board = StateBoard(scene(), clock=clock)
    # written 0.8 s ago with a 0.3 s old link: 1.1 s now, past STALE_LINK_AGE_S
    board.update([status("S2", [vehicle("S2-0", (5.0, 5.0), age_s=0.3)], built_s=clock.now_s - 0.8)])
    v = board.snapshot().state["vehicles"][2]
    assert v["link_age_s"] == pytest.approx(1.1) and v["link_age_s"] > STALE_LINK_AGE_S and v["stale"]
    board.update([status("S2", [vehicle("S2-0", (5.0, 5.0), age_s=0.1)], built_s=clock.now_s)])
    assert not board.snapshot().state["vehicles"][2]["stale"]
    board.update([status("S2", [vehicle("S2-0", (5.0, 5.0), state="stale", age_s=0.1)], built_s=clock.now_s)])
    assert board.snapshot().state["vehicles"][2]["stale"]  # the planner says so


def test_a_swarm_that_stops_publishing_shows_its_vehicles_stale() -> None:
    clock = FakeClock()
    board = StateBoard(scene(), clock=clock)
    board.update([status("S2", [vehicle("S2-0", (5.0, 5.0))], built_s=clock.now_s)])
    assert not board.snapshot().state["vehicles"][2]["stale"]
    clock.now_s += 3.0
    board.update([])  # the supervisor reads nothing new
    assert board.snapshot().state["vehicles"][2]["stale"]


def test_event_log_tells_phase_state_arming_silence_and_flight_events_once() -> None:
    clock = FakeClock()
    board = StateBoard(scene(), clock=clock)
    board.update(
        [status("S1", [vehicle("S1-0", (1, 1), state="ready", armed=False)], built_s=clock.now_s, phase="preflight")]
    )
    clock.now_s += 1.0
    refused = {"t_s": 3.0, "level": "error", "text": "S1-1 refused arm: DENIED"}
    board.update(
        [status("S1", [vehicle("S1-0", (1, 1), state="armed")], built_s=clock.now_s, phase="arming", events=(refused,))]
    )
    clock.now_s += 1.0
    board.update(
        [
            status(
                "S1",
                [vehicle("S1-0", (1, 1), state="armed")],
                built_s=clock.now_s - 0.5,
                phase="arming",
                events=(refused,),
            )
        ]
    )
    clock.now_s += 1.0
    board.update(
        [
            status(
                "S1",
                [vehicle("S1-0", (1, 1), state="stale", age_s=1.5)],
                built_s=clock.now_s,
                phase="flying",
                events=(refused,),
            )
        ]
    )
    texts = [e["text"] for e in board.snapshot().state["events"]]
    assert texts[:2] == ["S1: preflight", "S1-0: ready"]
    assert not any("telemetry again" in t for t in texts)  # first heard is not "again"
    for expected in (
        "S1: arming",
        "S1-0: armed",
        "S1-0: armed (OFFBOARD)",
        "S1: flying",
        "S1-0: stale",
        "S1-0: no telemetry for 1.5 s",
    ):
        assert expected in texts, (expected, texts)
    assert texts.count("S1-1 refused arm: DENIED") == 1
    levels = {e["text"]: e["level"] for e in board.snapshot().state["events"]}
    assert levels["S1-1 refused arm: DENIED"] == "error" and levels["S1-0: stale"] == "warning"


def test_cost_history_keeps_one_point_per_period_per_swarm() -> None:
    clock = FakeClock()
    board = StateBoard(scene(), clock=clock)
    for k in range(12):  # 3 s at 4 Hz
        clock.now_s += 0.25
        board.update([status("S1", [vehicle("S1-0", (1, 1))], built_s=clock.now_s, coverage_cost=100.0 - k)])
    history = board.history()["cost"]
    assert len(history["S1"]) == 3 and history["S2"] == []
    assert [c for _, c in history["S1"]] == [100.0, 96.0, 92.0]


def test_wait_returns_the_next_snapshot_or_the_latest_after_the_timeout() -> None:
    board = StateBoard(scene())
    first = board.snapshot()
    assert board.wait(first.seq, timeout_s=0.01).seq == first.seq
    board.update([])
    assert board.wait(first.seq, timeout_s=0.01).seq == first.seq + 1
