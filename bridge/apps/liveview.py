"""What an operator sees while flying: a rich live table per swarm, or plain progress lines.

The view works on plain status dicts (a `bridge.flight.controller.FlightStatus` through `status_dict`, or
the same read back from a swarm process's status file), so one renderer serves `fly --swarm`
(in-process), `fly` (one child per swarm) and `demo`. The live table is shown only on a TTY;
elsewhere `progress_line` gives one line per swarm for logs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

if TYPE_CHECKING:
    from bridge.flight.state import FlightStatus


def status_dict(status: FlightStatus | dict[str, Any]) -> dict[str, Any]:
    """A FlightStatus (or an already plain dict) as a JSON-ready dict."""
    return status if isinstance(status, dict) else dataclasses.asdict(status)


def write_status_file(path: Path, status: FlightStatus | dict[str, Any]) -> None:
    """Write one swarm's status atomically (readers never see half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(status_dict(status)), encoding="utf-8")
    os.replace(tmp, path)


def read_status_file(path: Path) -> dict[str, Any] | None:
    """A swarm's latest status, or None when not written yet (or mid-replace)."""
    try:
        status: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return status


def _fmt(value: float | None, spec: str, unit: str = "") -> str:
    return "-" if value is None else f"{value:{spec}}{unit}"


def swarm_table(status: Mapping[str, Any]) -> Table:
    """One swarm's table: a row per vehicle, the swarm figures in the title."""
    title = (
        f"[b]{status['swarm']}[/b]  {status['phase']}  t={status['elapsed_s']:.0f} s  steps={status['steps']}  "
        f"clearance={_fmt(status.get('min_clearance_m'), '.2f', ' m')}  "
        f"cost={_fmt(status.get('coverage_cost'), '.4g')}  "
        f"tracks={status.get('tracks', 0)} ({status.get('stale_tracks', 0)} stale)"
    )
    table = Table(title=title, title_justify="left", expand=False)
    for col in ("vehicle", "state", "mode", "armed", "link age", "east m", "north m", "alt m", "speed m/s"):
        table.add_column(col, justify="right" if col not in ("vehicle", "state", "mode") else "left")
    for v in status["vehicles"]:
        age = v.get("link_age_s")
        age_text = Text(_fmt(age, ".1f", " s"), style="red" if age is None or age > 1.0 else "")
        pos = v.get("pos_enu_m")
        table.add_row(
            v["name"],
            v["state"],
            v["mode"],
            "yes" if v["armed"] else "no",
            age_text,
            "-" if pos is None else f"{pos[0]:.1f}",
            "-" if pos is None else f"{pos[1]:.1f}",
            _fmt(v.get("alt_m"), ".1f"),
            _fmt(v.get("speed_m_s"), ".2f"),
        )
    return table


def progress_line(status: Mapping[str, Any]) -> str:
    """One line per swarm for a log or a non-TTY terminal."""
    modes: dict[str, int] = {}
    for v in status["vehicles"]:
        modes[v["mode"]] = modes.get(v["mode"], 0) + 1
    mode_text = ", ".join(f"{n} {m}" for m, n in sorted(modes.items()))
    return (
        f"[{status['swarm']}] {status['phase']:<10} t={status['elapsed_s']:5.0f} s steps={status['steps']:5d} "
        f"clearance={_fmt(status.get('min_clearance_m'), '.2f', ' m')} "
        f"cost={_fmt(status.get('coverage_cost'), '.4g')} ({mode_text})"
    )


class LiveView:
    """A rich `Live` display of several swarms' statuses, refreshed a few times a second."""

    def __init__(self, console: Console | None = None) -> None:
        self.console = console or Console(stderr=True)
        self._statuses: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()
        self._live: Live | None = None

    @property
    def enabled(self) -> bool:
        """Only on a terminal."""
        return self.console.is_terminal

    def __enter__(self) -> LiveView:
        if self.enabled:
            self._live = Live(self._render(), console=self.console, refresh_per_second=4, transient=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.update(self._render())
            self._live.__exit__(None, None, None)
            self._live = None

    def update(self, status: FlightStatus | dict[str, Any]) -> None:
        """Take a swarm's latest status (thread-safe)."""
        data = status_dict(status)
        with self._lock:
            self._statuses[data["swarm"]] = data
            if self._live is not None:
                self._live.update(self._render())

    def _render(self) -> Group:
        with_tables = [swarm_table(s) for _, s in sorted(self._statuses.items())]
        return Group(*with_tables) if with_tables else Group(Text("waiting for the swarms..."))
