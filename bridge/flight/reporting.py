"""What a flight shows while it flies: the status the live view and the status file read, the
periodic status record in the log, and the per-step figures of the report."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from bridge.flight.base import CellsAndTargets, FlightParts
from bridge.flight.constants import (
    STATUS_EVENTS,
    STATUS_LOG_PERIOD_S,
    STATUS_PLAN_PERIOD_S,
)
from bridge.flight.state import (
    FlightStatus,
    StatusEvent,
    VehicleStatus,
)

if TYPE_CHECKING:
    from planner.algorithm import StepResult

LOG = logging.getLogger(__name__)


class StatusReporting(FlightParts):
    """`SwarmFlight`'s status (a part of it)."""

    def _note_step(
        self,
        now_s: float,
        *,
        step: StepResult,
        positions: np.ndarray,
        clearance: float | None,
        vehicles: Sequence[str] = (),
    ) -> None:
        """Keep the figures the status shows; the coverage cost, the cells and the targets only a
        few times a second (`STATUS_PLAN_PERIOD_S`)."""
        self._last_clearance = clearance
        if now_s - self._last_cost_s >= STATUS_PLAN_PERIOD_S:
            self._last_cost_s = now_s
            try:
                from planner.freecells import FreeTessellation, coverage_cost_free
                from planner.voronoi import coverage_cost

                tess = step.tessellations[0]
                # In a free space F the cells are cut by it: their cost is over F (coverage_cost
                # takes only convex cells, and raised on these, so the status had no cost).
                if isinstance(tess, FreeTessellation):
                    self._last_cost = coverage_cost_free(tess)
                else:
                    self._last_cost = float(coverage_cost(positions, tess, self.mission.density))
            except Exception:  # the live view must never stop a flight
                self._last_cost = None
            try:
                self._last_cells = _cells_and_targets(vehicles, step)
            except Exception:  # the live view must never stop a flight
                self._last_cells = ((), (), ())

    def _status_loop(self) -> None:
        last_log_s = -math.inf
        while not self._status_stop.wait(0.25):
            self._publish()
            now_s = self.clock()
            if now_s - last_log_s >= STATUS_LOG_PERIOD_S:
                last_log_s = now_s
                try:
                    status = self.status()
                except Exception:  # the status log must never stop a flight
                    continue
                LOG.info(
                    "[%s] %s: %d steps, clearance %s m, cost %s",
                    self.mission.own,
                    status.phase,
                    status.steps,
                    _fmt_opt(status.min_clearance_m),
                    _fmt_opt(status.coverage_cost),
                    extra={"swarm": self.mission.own, "status": dataclasses.asdict(status)},
                )

    def status(self) -> FlightStatus:
        """The swarm now (any thread)."""
        now_s = self.clock()
        vehicles = []
        for own in list(self._own):
            hb = own.link.latest("heartbeat")
            gp = own.link.latest("global")
            vel = own.last_vel_enu_m_s
            sample = own.last_pos_sample  # one read: position and times of the same sample
            pos = None if sample is None else sample.pos_enu_m
            vehicles.append(
                VehicleStatus(
                    name=own.target.name,
                    state=own.state.value,
                    mode=own.firmware.mode_name(hb.value) if hb and own.firmware else "-",
                    armed=bool(hb.value.armed) if hb else False,
                    link_age_s=own.link.link_age_s(),
                    pos_enu_m=None if pos is None else (float(pos[0]), float(pos[1])),
                    alt_m=None if gp is None else gp.value.alt_amsl_m - self.mission.frame.origin.alt_amsl_m,
                    speed_m_s=None if vel is None else float(np.linalg.norm(vel)),
                    pos_time_s=None if sample is None else sample.time_s,
                    pos_time_boot_s=None if sample is None else sample.time_boot_s,
                )
            )
        with self._tracks_lock:
            views = self.tracks.views(now_s)
        cell_vehicles, cells, targets = self._last_cells
        return FlightStatus(
            swarm=self.mission.own,
            phase=self._phase,
            elapsed_s=now_s - self._start_s,
            steps=self.report.steps,
            vehicles=tuple(vehicles),
            tracks=len(views),
            stale_tracks=sum(1 for v in views if v.stale),
            min_clearance_m=self._last_clearance,
            coverage_cost=self._last_cost,
            monotonic_s=now_s,
            converged=self.report.converged,
            calm_s=None if self._calm_since_s is None else max(0.0, now_s - self._calm_since_s),
            converge_hold_s=self.settings.converge_hold_s,
            cell_vehicles=cell_vehicles,
            cells_enu_m=cells,
            targets_enu_m=targets,
            events=tuple(
                StatusEvent(t_s=float(e["t_s"]), level=str(e["level"]), text=str(e["text"]))
                for e in list(self.report.events)[-STATUS_EVENTS:]
            ),
        )

    def _publish(self) -> None:
        if self.on_status is None:
            return
        try:
            self.on_status(self.status())
        except Exception:  # the live view must never stop a flight
            LOG.exception("status callback failed")


#: Cells and targets are shown to the centimetre (the status is JSON, written 4 times a second).
_STATUS_DECIMALS = 2


def _cells_and_targets(vehicles: Sequence[str], step: StepResult) -> CellsAndTargets:
    """The own swarm's cells (`(k_i, 2)` each) and targets (`(n, 2)`) of a planner step as plain
    tuples, in `vehicles` order; empty when the step does not match the vehicles."""
    tess = step.tessellations[0]
    cells = tess.cells
    targets = np.asarray(step.centroids_enu_m[0], dtype=float).reshape(-1, 2)
    if len(cells) != len(vehicles) or targets.shape[0] != len(vehicles):
        return (), (), ()
    as_tuples = tuple(tuple((float(x), float(y)) for x, y in np.round(c, _STATUS_DECIMALS).tolist()) for c in cells)
    target_tuples = tuple((float(x), float(y)) for x, y in np.round(targets, _STATUS_DECIMALS).tolist())
    return tuple(vehicles), as_tuples, target_tuples


def _fmt_opt(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"
