"""The radii the planner is given in flight: the configured margin, the measured part (filter
uncertainty, telemetry age, link latency) and the speed margin from the fitted response time,
and the area edges' horizon made of the same fit."""

from __future__ import annotations

import logging
from dataclasses import replace

from bridge.flight.base import FlightParts
from bridge.flight.constants import (
    EDGE_HORIZON_PER_RESPONSE,
    INCONSISTENCY_FLOOR_M_S,
    INCONSISTENCY_HORIZON_RESPONSES,
    MARGIN_AGE_WINDOW_S,
    SPEED_MARGIN_WINDOW_S,
)
from bridge.flight.response import RecentMax
from planner.algorithm import AvoidanceParams

LOG = logging.getLogger(__name__)


class Margins(FlightParts):
    """`SwarmFlight`'s margins (a part of it: it uses the flight's filters, lag fit and report)."""

    def _margin_m(
        self, swarm: str, now_s: float, age_s: float, *, speed_m_s: float = 0.0, sigma_m: float = 0.0
    ) -> float:
        """Swarm `swarm`'s margin for telemetry `age_s` old or, measured, filters `sigma_m`
        uncertain (the recent largest of either), plus its speed margin for vehicles flying at
        `speed_m_s` (see `_speed_margin_m`)."""
        model = self.mission.margin_model(swarm)
        window = self._recent_age.setdefault(swarm, RecentMax(MARGIN_AGE_WINDOW_S))
        if model.measured:
            margin = model.margin_m(age_s, sigma_m=window.update(now_s, sigma_m), latency_s=self._latency_s())
        else:
            margin = model.margin_m(window.update(now_s, age_s))
        return margin + self._speed_margin_m(swarm, now_s, speed_m_s)

    def _latency_s(self) -> float:
        """The largest one-way latency measured on the own links (0 before any answer): traffic
        reports of the other swarms come through the same links."""
        measured = [lat for o in self._own if (lat := o.link.latency_s()) is not None]
        if not measured:
            return 0.0
        latency = max(measured)
        self.report.link_latency_s = max(self.report.link_latency_s or 0.0, latency)
        return latency

    def _speed_margin_m(self, swarm: str, now_s: float, speed_m_s: float) -> float:
        """The room a vehicle needs to change its velocity: speed x response time.

        The safety pass assumes each vehicle flies its commanded velocity from the next period on;
        a real autopilot's velocity loop follows a command with a lag (PX4 SIH: ~0.7 s time
        constant, ../shared/px4-sitl/README.md), so a vehicle told to stop still covers about
        ``speed x response time``. The response time is measured on the own vehicles
        (`LagEstimate`, a least-squares fit of a first-order follower to telemetry), with the
        mission's `tracking_margin_time_s` as the prior until enough manoeuvres were seen. Each swarm's vehicles are grown by that, from the fastest of
        them as observed (own telemetry, or the traffic reports every planner receives alike, so
        independent planners compute the same margins). It vanishes as the swarms settle, so
        stand-offs at rest stay as tight as the fixed margins allow. The speed is the largest over
        the last SPEED_MARGIN_WINDOW_S (the margin grows at once and shrinks smoothly).
        """
        if self.mission.tracking_time_s <= 0.0:
            return 0.0
        t_s = self._lag.time_constant_s(prior_s=self.mission.tracking_time_s)
        self.report.response_time_s = t_s
        window = self._recent_speed.setdefault(swarm, RecentMax(SPEED_MARGIN_WINDOW_S))
        margin = t_s * window.update(now_s, float(speed_m_s))
        self.report.tracking_margin_max_m = max(self.report.tracking_margin_max_m or 0.0, margin)
        return margin

    def _inconsistency_margin_m(self, now_s: float, inconsistency_m_s: float) -> float:
        """The room an own vehicle needs when its autopilot's velocity estimate is off: the largest
        gap between reported velocities and the positions' motion (`OwnVehicle.
        velocity_inconsistency_m_s`) over the last INCONSISTENCY_MARGIN_WINDOW_S, times
        INCONSISTENCY_HORIZON_RESPONSES response times. The autopilot flies its setpoint plus
        that error until the planner, seeing the positions, has corrected it. Consistent
        estimators (the built-in simulator, ArduCopter's EKF3, PX4 most of the time) keep it
        near zero; it is not counted below INCONSISTENCY_FLOOR_M_S (GNSS noise over the window)."""
        if self.mission.tracking_time_s <= 0.0:
            return 0.0
        self.report.velocity_inconsistency_max_m_s = max(
            self.report.velocity_inconsistency_max_m_s or 0.0, inconsistency_m_s
        )
        worst = self._recent_inconsistency.update(now_s, inconsistency_m_s)
        if worst < INCONSISTENCY_FLOOR_M_S:
            return 0.0
        t_s = self._lag.time_constant_s(prior_s=self.mission.tracking_time_s)
        return INCONSISTENCY_HORIZON_RESPONSES * t_s * worst

    def _step_params(self) -> AvoidanceParams:
        """The planner's parameters for this step: the area edges' horizon grown to
        EDGE_HORIZON_PER_RESPONSE response times of the own vehicles (the fit `_margin_m` just
        used), so that a vehicle lagging its setpoint slows down to an edge instead of
        overshooting it (ArduCopter ran 0.25-0.9 m out of the area with the one-period horizon)."""
        t_s = self.report.response_time_s
        if self.mission.tracking_time_s <= 0.0 or not t_s:
            return self.params
        horizon_s = max(self.params.edge_horizon_s, EDGE_HORIZON_PER_RESPONSE * t_s)
        return replace(self.params, boundary_horizon_s=horizon_s)
