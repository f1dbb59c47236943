"""`--web HOST:PORT` for `fly` and `demo`: the operator's page served from the supervisor
process (`bridge.web`), fed with the statuses the supervisor reads from the swarm processes.

The server holds no link and no command path; the swarms fly in other processes, so neither a
slow browser nor a stuck server can slow a control loop.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from bridge.errors import ConfigError
from bridge.flight.mission import vehicle_name
from bridge.web.address import OPTION, WebAddress, parse_web_address
from bridge.web.board import StateBoard
from bridge.web.scene import Scene, build_scene
from bridge.web.server import WebServer

if TYPE_CHECKING:
    from bridge.mission import MissionPlan

LOG = logging.getLogger(__name__)


def web_address_option(value: str | None, *, swarm: str | None = None) -> WebAddress | None:
    """The `--web` option validated (None when not given); ConfigError naming it otherwise.
    `fly --swarm` flies in this very process, where a web server would share the control loop's
    interpreter: the page is served by the supervisor (`fly` without `--swarm`) instead."""
    if value is None:
        return None
    address = parse_web_address(value)
    if swarm is not None:
        raise ConfigError(
            OPTION,
            f"is served by the supervisor, never beside a control loop: run `fly` without "
            f"--swarm (it flies {swarm} in a process of its own)",
        )
    return address


def scene_from_plan(plan: MissionPlan) -> Scene:
    """The page's scene of a resolved mission (`bridge.mission.MissionPlan`)."""
    fs = plan.free_space
    area = plan.area.vertices_enu_m if fs is None else fs.outer_enu_m
    zones = () if fs is None else fs.holes_enu_m
    swarms = [(s.name, s.params.radius_m, [vehicle_name(v.swarm, v.index) for v in s.vehicles]) for s in plan.swarms]
    return build_scene(plan.name, area, zones, swarms)


class WebView:
    """The board and its server for one flight: `with WebView(address, plan) as web:` then
    `web.update(statuses)` from the supervisor's loop."""

    def __init__(self, address: WebAddress, plan: MissionPlan) -> None:
        self.board = StateBoard(scene_from_plan(plan))
        self.server = WebServer(self.board, address)

    def start(self) -> WebView:
        """Listen (ConfigError naming ``--web`` when the address cannot be bound) and say where."""
        self.server.start()
        address = self.server.address
        _say(
            f"web view: {self.server.url} (read-only: it shows the planners' published state, it cannot "
            f"command anything)"
        )
        if not address.loopback:
            _say(
                f"web view: listening on {address.host}, not only this machine: whoever reaches port "
                f"{self.server.port} sees the mission (area, vehicle positions, cells, events); no login, "
                f"no encryption"
            )
        return self

    def update(self, statuses: Sequence[dict[str, Any]]) -> None:
        """Give the board the swarms' latest statuses (never raises: the page must not stop a flight)."""
        try:
            self.board.update(statuses)
        except Exception:  # logged: the page must never stop a flight
            LOG.exception("web view: status update failed")

    def stop(self) -> None:
        self.server.stop()

    def __enter__(self) -> WebView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
