"""What `SwarmFlight`'s parts share: the flight's state and the methods one part calls on another.

`SwarmFlight` (`bridge.flight.controller`) is made of parts (`StartupSequence`, `TrafficIntake`,
`Margins`, `Commanding`, `Finishing`, `StatusReporting`), each a class of one job that works on
the flight's state. Every part inherits `FlightParts`, which declares that state once, with its
types, so each part is checked on its own. Declarations only: `SwarmFlight.__init__` sets every
attribute (and documents it), and the methods are defined by the part named beside each stub.
Nothing here exists at run time but the annotations.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import threading
    from collections import deque
    from collections.abc import Callable
    from pathlib import Path
    from typing import Any

    import numpy as np

    from bridge.autopilots import Autopilot
    from bridge.errors import CommandRejectedError, SwarmcoverError
    from bridge.flight.mission import FlightSettings, SwarmMission, VehicleTarget
    from bridge.flight.response import LagEstimate, RecentMax
    from bridge.flight.state import FlightReport, FlightStatus, OwnVehicle
    from bridge.flight.tracking import TrackTable
    from bridge.flight.trust import ReciprocityTest, TrafficGate
    from bridge.mavlink import codecs
    from bridge.mavlink.link import Stamped, VehicleLink
    from bridge.mavlink.streamer import SetpointStreamer
    from planner.algorithm import AvoidanceParams

#: The own swarm's cells and targets as the status shows them (`FlightStatus.cell_vehicles`,
#: `cells_enu_m`, `targets_enu_m`): the vehicles, each one's cell, each one's target.
CellsAndTargets = tuple[
    tuple[str, ...],
    tuple[tuple[tuple[float, float], ...], ...],
    tuple[tuple[float, float], ...],
]


class FlightParts:
    """The state and the cross-part methods of `SwarmFlight` (annotations only; see the module docstring)."""

    # --- what the flight is told (SwarmFlight.__init__) ------------------------------------
    mission: SwarmMission
    settings: FlightSettings
    duration_s: float | None
    land_at_end: bool
    stop_event: threading.Event
    stop_now_event: threading.Event
    clock: Callable[[], float]
    tlog_dir: Path | None
    on_status: Callable[[FlightStatus], None] | None
    autopilot: Autopilot | None
    _link_factory: Callable[..., VehicleLink]

    # --- derived from the mission ----------------------------------------------------------
    report: FlightReport
    period_s: float
    params: AvoidanceParams
    setpoint_life_s: float
    _names_by_icao: dict[int, VehicleTarget]
    _own_names: set[str]

    # --- vehicles and links (startup, commanding, finishing) -------------------------------
    _own: list[OwnVehicle]
    _observers: list[VehicleLink]
    _streamer: SetpointStreamer | None
    _phase: str
    _start_s: float
    _flight_start_s: float | None
    _rejoin_refusal: CommandRejectedError | None

    # --- traffic (traffic) -----------------------------------------------------------------
    tracks: TrackTable
    _tracks_lock: threading.Lock
    _track_swarm: dict[int, str | None]
    _traffic_gate: TrafficGate
    _reciprocity: ReciprocityTest
    _spoof_warned: set[str]

    # --- margins (margins) -----------------------------------------------------------------
    _recent_age: dict[str, RecentMax]
    _recent_speed: dict[str, RecentMax]
    _recent_inconsistency: RecentMax
    _lag: LagEstimate

    # --- the control loop (controller) -----------------------------------------------------
    _stalled: bool
    _plan_times_s: list[float]
    _step_times_s: list[float]
    _planner_failures: int
    _calm_since_s: float | None
    _settle_history: dict[str, deque[tuple[float, np.ndarray]]]
    _last_timesync_s: float
    _outside_warned: set[str]
    _tracking_samples: list[float]

    # --- the status (reporting) ------------------------------------------------------------
    _last_clearance: float | None
    _last_cost: float | None
    _last_cost_s: float
    _last_cells: CellsAndTargets
    _status_stop: threading.Event

    if TYPE_CHECKING:
        # Methods one part calls on another: each is defined (and documented) by the part named.

        # Commanding
        def _stream_hover(self, own: OwnVehicle) -> None: ...
        def _ground_setpoint(self, own: OwnVehicle) -> codecs.PositionTargetLocalNed: ...
        def _checked(self, own: OwnVehicle, cmd: codecs.CommandLong, what: str, *, by_policy: bool = False) -> bool: ...
        def _leave_out(self, own: OwnVehicle, what: str) -> None: ...
        def _for_each(
            self, job: Callable[[OwnVehicle], None], *, raise_errors: bool = True
        ) -> dict[str, SwarmcoverError]: ...
        def _sleep(self, seconds: float) -> None: ...
        def _event(self, level: str, text: str) -> None: ...
        def _log(self, fmt: str, *args: Any) -> None: ...

        # TrafficIntake
        def _on_traffic(self, link: VehicleLink, stamped: Stamped[codecs.TrafficReport]) -> None: ...

        # Margins
        def _latency_s(self) -> float: ...
        def _margin_m(
            self, swarm: str, now_s: float, age_s: float, *, speed_m_s: float = 0.0, sigma_m: float = 0.0
        ) -> float: ...

        # StatusReporting
        def _publish(self) -> None: ...

        # SwarmFlight (controller)
        def _feed_filters(self) -> None: ...
        def _alt_amsl_m(self, own: OwnVehicle) -> float | None: ...
