"""The page's state, built from the swarm processes' latest statuses (plain dicts, as
`bridge.flight.state.FlightStatus` is written to its status file).

`StateBoard.update` is called by the supervisor a few times a second; it turns the statuses
into `/api/state`'s JSON once (not once per browser), keeps each swarm's coverage cost over
time and an event log of what changed (phases, vehicle states, arming, links going silent, the
flights' own events: refused, held, landed). Readers take the latest `Snapshot`, never wait
for an update and never make one wait.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from bridge.web.scene import Scene

#: A vehicle is shown stale when nothing was heard from it for this long (the controller's own
#: `stale_after_s` default), or when its swarm's planner says so.
STALE_LINK_AGE_S = 1.0
#: A swarm whose status is older than this has stopped publishing (its process ended or hangs):
#: its vehicles are shown stale.
STATUS_SILENT_S = 2.0
#: Controller states in which a vehicle is not under the planner because its link is lost.
STALE_STATES = frozenset({"stale"})
#: Controller states told as warnings in the event log.
WARNING_STATES = frozenset({"stale", "hold", "failed"})
#: Cost history: one point per period, the latest `COST_HISTORY_POINTS` (15 min at 1 Hz).
COST_HISTORY_PERIOD_S = 1.0
COST_HISTORY_POINTS = 900
#: Events kept, and sent with each state.
EVENTS_KEPT = 500
EVENTS_IN_STATE = 60

Status = Mapping[str, Any]


@dataclass(frozen=True)
class Snapshot:
    """One update of the board: its number and `/api/state`'s body."""

    seq: int
    state: dict[str, Any]
    state_json: bytes


def _age_s(status: Status, now_s: float) -> float:
    """Seconds since the status was built (0 when it carries no time)."""
    built_s = status.get("monotonic_s")
    return 0.0 if built_s is None else max(0.0, now_s - float(built_s))


def vehicle_entries(scene: Scene, statuses: Mapping[str, Status], now_s: float) -> list[dict[str, Any]]:
    """Every vehicle of the scene, in mission order, as `/api/state` lists it. Link ages are
    aged to `now_s` (a status is up to a quarter second old when read); a vehicle no status has
    reported yet is listed without a position, stale."""
    out: list[dict[str, Any]] = []
    for swarm in scene.swarms:
        status = statuses.get(swarm.name)
        by_name = {v["name"]: v for v in status.get("vehicles", ())} if status else {}
        status_age_s = _age_s(status, now_s) if status else math.inf
        for name in swarm.vehicles:
            v = by_name.get(name)
            if v is None:
                out.append(
                    {
                        "swarm": swarm.name,
                        "name": name,
                        "pos_enu_m": None,
                        "mode": "-",
                        "armed": False,
                        "link_age_s": None,
                        "state": "unknown",
                        "stale": True,
                        "alt_m": None,
                        "speed_m_s": None,
                        "radius_m": swarm.radius_m,
                        "pos_time_s": None,
                        "pos_time_boot_s": None,
                    }
                )
                continue
            age = v.get("link_age_s")
            link_age_s = None if age is None else float(age) + (status_age_s if math.isfinite(status_age_s) else 0.0)
            stale = (
                v.get("state") in STALE_STATES
                or link_age_s is None
                or link_age_s > STALE_LINK_AGE_S
                or status_age_s > STATUS_SILENT_S
            )
            pos = v.get("pos_enu_m")
            out.append(
                {
                    "swarm": swarm.name,
                    "name": name,
                    "pos_enu_m": None if pos is None else [float(pos[0]), float(pos[1])],
                    "mode": v.get("mode", "-"),
                    "armed": bool(v.get("armed")),
                    "link_age_s": link_age_s,
                    "state": v.get("state", "unknown"),
                    "stale": stale,
                    "alt_m": v.get("alt_m"),
                    "speed_m_s": v.get("speed_m_s"),
                    "radius_m": swarm.radius_m,
                    "pos_time_s": v.get("pos_time_s"),
                    "pos_time_boot_s": v.get("pos_time_boot_s"),
                }
            )
    return out


def closest_pair(vehicles: Sequence[Mapping[str, Any]]) -> tuple[float | None, list[str] | None]:
    """The smallest disc clearance `distance - r_i - r_j` over every pair of vehicles with a
    position (all swarms), and the pair; (None, None) with fewer than two. The positions come
    from different processes, each at its own last telemetry sample (within a telemetry period)."""
    placed = [v for v in vehicles if v.get("pos_enu_m") is not None]
    best: tuple[float, list[str]] | None = None
    for i in range(len(placed)):
        a = placed[i]
        for b in placed[i + 1 :]:
            d = math.hypot(a["pos_enu_m"][0] - b["pos_enu_m"][0], a["pos_enu_m"][1] - b["pos_enu_m"][1])
            gap = d - float(a["radius_m"]) - float(b["radius_m"])
            if best is None or gap < best[0]:
                best = (gap, [a["name"], b["name"]])
    return (None, None) if best is None else best


def swarm_entry(scene_swarm: Any, status: Status | None, now_s: float) -> dict[str, Any]:
    """One swarm as `/api/state` lists it."""
    if status is None:
        return {
            "name": scene_swarm.name,
            "colour": scene_swarm.colour,
            "phase": "no status yet",
            "steps": 0,
            "cells_enu_m": [],
            "cell_vehicles": [],
            "targets_enu_m": [],
            "cost": None,
            "converged": False,
            "calm_s": None,
            "converge_hold_s": None,
            "min_clearance_m": None,
            "status_age_s": None,
            "elapsed_s": None,
        }
    return {
        "name": scene_swarm.name,
        "colour": scene_swarm.colour,
        "phase": status.get("phase", "-"),
        "steps": int(status.get("steps", 0)),
        "cells_enu_m": [list(map(list, c)) for c in status.get("cells_enu_m", ())],
        "cell_vehicles": list(status.get("cell_vehicles", ())),
        "targets_enu_m": [list(t) for t in status.get("targets_enu_m", ())],
        "cost": status.get("coverage_cost"),
        "converged": bool(status.get("converged", False)),
        "calm_s": status.get("calm_s"),
        "converge_hold_s": status.get("converge_hold_s"),
        "min_clearance_m": status.get("min_clearance_m"),
        "status_age_s": round(_age_s(status, now_s), 3),
        "elapsed_s": status.get("elapsed_s"),
    }


def changes(previous: Status | None, status: Status, seen_events: set[tuple[float, str]]) -> list[dict[str, Any]]:
    """What changed in one swarm between two of its statuses, as event-log entries (without
    the time): its phase, each vehicle's controller state and arming, and the flight's own new
    events (`seen_events` is updated)."""
    swarm = status.get("swarm", "?")
    out: list[dict[str, Any]] = []
    if previous is None or previous.get("phase") != status.get("phase"):
        out.append({"swarm": swarm, "vehicle": None, "level": "info", "text": f"{swarm}: {status.get('phase')}"})
    before = {v["name"]: v for v in previous.get("vehicles", ())} if previous else {}
    for v in status.get("vehicles", ()):
        old = before.get(v["name"])
        if old is None or old.get("state") != v.get("state"):
            level = "warning" if v.get("state") in WARNING_STATES else "info"
            out.append({"swarm": swarm, "vehicle": v["name"], "level": level, "text": f"{v['name']}: {v.get('state')}"})
        if old is not None and bool(old.get("armed")) != bool(v.get("armed")):
            out.append(
                {
                    "swarm": swarm,
                    "vehicle": v["name"],
                    "level": "info",
                    "text": f"{v['name']}: {'armed' if v.get('armed') else 'disarmed'} ({v.get('mode')})",
                }
            )
    for e in status.get("events", ()):
        key = (float(e.get("t_s", 0.0)), str(e.get("text", "")))
        if key not in seen_events:
            seen_events.add(key)
            out.append({"swarm": swarm, "vehicle": None, "level": str(e.get("level", "info")), "text": key[1]})
    return out


class StateBoard:
    """The latest state for the web server (see the module docstring). Thread-safe: `update`
    from one thread, `snapshot`/`history`/`wait` from any."""

    def __init__(self, scene: Scene, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.scene = scene
        self.clock = clock
        self._start_s = clock()
        self._lock = threading.Condition()
        self._statuses: dict[str, Status] = {}
        self._seen_events: dict[str, set[tuple[float, str]]] = {}
        self._stale: dict[str, bool] = {}
        self._events: deque[dict[str, Any]] = deque(maxlen=EVENTS_KEPT)
        self._history: dict[str, deque[tuple[float, float]]] = {
            s.name: deque(maxlen=COST_HISTORY_POINTS) for s in scene.swarms
        }
        self._snapshot = self._build(self.clock(), seq=0)

    @property
    def t_s(self) -> float:
        """Seconds since the board was made (the time of `/api/state` and of the event log)."""
        return self.clock() - self._start_s

    def update(self, statuses: Sequence[Status]) -> Snapshot:
        """Take the swarms' latest statuses (the ones not given keep their last) and publish a new snapshot."""
        now_s = self.clock()
        t_s = round(now_s - self._start_s, 3)
        with self._lock:
            for status in statuses:
                name = str(status.get("swarm"))
                for entry in changes(self._statuses.get(name), status, self._seen_events.setdefault(name, set())):
                    self._events.append({"t_s": t_s, **entry})
                self._statuses[name] = status
                cost = status.get("coverage_cost")
                hist = self._history.setdefault(name, deque(maxlen=COST_HISTORY_POINTS))
                if cost is not None and (not hist or t_s - hist[-1][0] >= COST_HISTORY_PERIOD_S):
                    hist.append((t_s, float(cost)))
            snap = self._build(now_s, seq=self._snapshot.seq + 1)
            self._snapshot = snap
            self._lock.notify_all()
        return snap

    def _build(self, now_s: float, *, seq: int) -> Snapshot:
        t_s = round(now_s - self._start_s, 3)
        vehicles = vehicle_entries(self.scene, self._statuses, now_s)
        for v in vehicles:  # a link going silent, or back, as the page shows it (not before it is first heard)
            if v["state"] == "unknown":
                continue
            if self._stale.get(v["name"]) is not None and self._stale[v["name"]] != v["stale"]:
                age = v["link_age_s"]
                text = (
                    f"{v['name']}: no telemetry for {age:.1f} s"
                    if v["stale"] and age is not None
                    else f"{v['name']}: stale"
                    if v["stale"]
                    else f"{v['name']}: telemetry again"
                )
                self._events.append(
                    {
                        "t_s": t_s,
                        "swarm": v["swarm"],
                        "vehicle": v["name"],
                        "level": "warning" if v["stale"] else "info",
                        "text": text,
                    }
                )
            self._stale[v["name"]] = v["stale"]
        clearance, pair = closest_pair(vehicles)
        state = {
            "seq": seq,
            "t_s": t_s,
            "mission": self.scene.mission,
            "vehicles": vehicles,
            "swarms": [swarm_entry(s, self._statuses.get(s.name), now_s) for s in self.scene.swarms],
            "min_clearance_m": clearance,
            "closest_pair": pair,
            "events": list(self._events)[-EVENTS_IN_STATE:],
        }
        return Snapshot(seq=seq, state=state, state_json=json.dumps(state, separators=(",", ":")).encode())

    def snapshot(self) -> Snapshot:
        """The latest snapshot (never waits for an update)."""
        return self._snapshot

    def wait(self, after_seq: int, timeout_s: float) -> Snapshot:
        """The first snapshot newer than `after_seq`, or the latest after `timeout_s`."""
        with self._lock:
            self._lock.wait_for(lambda: self._snapshot.seq > after_seq, timeout=timeout_s)
            return self._snapshot

    def history(self) -> dict[str, Any]:
        """Each swarm's coverage cost over time: ``{"t_s": ..., "cost": {swarm: [[t_s, cost], ...]}}``."""
        with self._lock:
            return {"t_s": round(self.t_s, 3), "cost": {k: [list(p) for p in v] for k, v in self._history.items()}}
