"""The end of a flight: hold, land, the emergency hold after an error, closing the links and
recording their statistics in the report."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bridge.errors import CommandRejectedError, LinkTimeoutError
from bridge.flight.base import FlightParts
from bridge.flight.state import (
    OwnVehicle,
    VehicleState,
)
from bridge.mavlink.codecs import MavLandedState

#: HOLD attempts per vehicle when the operator stops the flight (each `command_timeout_s`).
STOP_HOLD_RETRIES = 2


class Finishing(FlightParts):
    """`SwarmFlight`'s end (a part of it: it uses the flight's own vehicles and links)."""

    # --- finishing -----------------------------------------------------------------------
    def _finish(self, *, land: bool) -> None:
        self._phase = "holding"
        self._hold_all()
        if land:
            self._land_all()
        self._phase = "done"

    def _hold_all(self) -> None:
        """HOLD every own vehicle in the air; its setpoints stream until the HOLD is accepted."""

        # An operator's stop is bounded (`bridge.procs.STOP_BOUND_S`): a vehicle that has not
        # answered a few HOLDs has a dead link, and its autopilot's offboard-loss failsafe acts
        # once its setpoints stop.
        retries = self.settings.command_retries
        if self.stop_event.is_set():
            retries = min(retries, STOP_HOLD_RETRIES)

        def hold(own: OwnVehicle) -> None:
            if own.state in (VehicleState.LANDED, VehicleState.FAILED, VehicleState.CONNECTING, VehicleState.READY):
                return
            try:
                own.link.command_checked(
                    own.autopilot.set_hold(),
                    timeout_s=self.settings.command_timeout_s,
                    retries=retries,
                    what="HOLD",
                )
                own.state = VehicleState.HOLD
            except (CommandRejectedError, LinkTimeoutError) as exc:
                self._event("error", f"{own.target.name}: HOLD failed: {exc}")
            finally:
                own.link.set_stream_setpoint(None)

        self._for_each(hold, raise_errors=False)
        self._event("info", "swarm holding")

    def _land_all(self) -> None:
        self._phase = "landing"
        left_landing: list[str] = []  # vehicles a second stop request left to their autopilot's LAND

        def land(own: OwnVehicle) -> None:
            if own.state != VehicleState.HOLD or self.stop_now_event.is_set():
                return
            own.link.command_checked(
                own.autopilot.land(),
                timeout_s=self.settings.command_timeout_s,
                retries=self.settings.command_retries,
                what="LAND",
            )
            own.state = VehicleState.LANDING

            def landed() -> bool:
                ext = own.link.latest("ext_state")
                return ext is not None and ext.value.landed_state == MavLandedState.ON_GROUND

            own.link.wait_until(
                lambda: landed() or self.stop_now_event.is_set(), what="landing", timeout_s=self.settings.land_timeout_s
            )
            if not landed():  # a second stop request: the autopilot lands it on its own
                self._event("warning", f"{own.target.name}: left landing in its autopilot's LAND mode")
                left_landing.append(own.target.name)
                return
            own.state = VehicleState.LANDED
            hb = own.link.latest("heartbeat")
            if hb is not None and hb.value.armed:
                try:
                    own.link.command_checked(
                        own.autopilot.disarm(),
                        timeout_s=self.settings.command_timeout_s,
                        retries=self.settings.command_retries,
                        what="disarm",
                    )
                except CommandRejectedError:
                    pass  # PX4 auto-disarms after landing; a refusal here is harmless

        self._for_each(land, raise_errors=False)
        if not left_landing:
            self._event("info", "swarm landed")

    def _emergency_hold(self) -> None:
        """After an error: airborne vehicles HOLD, armed vehicles on the ground disarm."""

        def secure(own: OwnVehicle) -> None:
            try:
                if own.state in (VehicleState.ARMED, VehicleState.ARMING):
                    own.link.command(
                        own.autopilot.disarm(), timeout_s=self.settings.command_timeout_s, retries=1, what="disarm"
                    )
                    if own.offboard_on_ground:
                        # Not left in OFFBOARD once its setpoints stop (disarmed on the ground).
                        own.link.command(
                            own.autopilot.set_hold(), timeout_s=self.settings.command_timeout_s, retries=1, what="HOLD"
                        )
                elif own.state not in (
                    VehicleState.CONNECTING,
                    VehicleState.READY,
                    VehicleState.LANDED,
                    VehicleState.HOLD,
                    VehicleState.FAILED,
                ):
                    own.link.command(
                        own.autopilot.set_hold(),
                        timeout_s=self.settings.command_timeout_s,
                        retries=self.settings.command_retries,
                        what="HOLD",
                    )
                    own.state = VehicleState.HOLD
            except LinkTimeoutError as exc:
                self._event("error", f"{own.target.name}: could not be secured: {exc}")
            finally:
                own.link.set_stream_setpoint(None)

        if self._own:
            self._for_each(secure, raise_errors=False)

    def _close(self) -> None:
        if self._streamer is not None:
            self._streamer.stop()
        for own in self._own:
            self._record_link(own)
            own.link.close()
        for observer in self._observers:
            observer.close()
            self.report.observers[observer.name] = {"received": observer.stats.received, "sent": observer.stats.sent}
        if self._tracking_samples:
            errs = np.array(self._tracking_samples)
            self.report.tracking_error_m_s = {
                "median": float(np.median(errs)),
                "p95": float(np.percentile(errs, 95)),
                "max": float(errs.max()),
                "samples": int(errs.size),
            }
        if self._plan_times_s:
            times = np.array(self._plan_times_s) * 1000.0
            self.report.plan_time_mean_ms = float(times.mean())
            self.report.plan_time_max_ms = float(times.max())
            self.report.plan_time_p99_ms = float(np.percentile(times, 99))
        if self._step_times_s:
            times = np.array(self._step_times_s) * 1000.0
            self.report.step_time_mean_ms = float(times.mean())
            self.report.step_time_p99_ms = float(np.percentile(times, 99))
        self.report.setpoint_latency_ms = _latency_summary_ms(self._own)
        for own in self._own:
            if own.last_pos_enu_m is not None:
                self.report.final_positions_enu_m[own.target.name] = [float(x) for x in own.last_pos_enu_m]
        with self._tracks_lock:
            self.report.traffic_gated = self.tracks.reports_gated
            self.report.traffic_rejected = dict(sorted(self._traffic_gate.rejected.items()))
        self._status_stop.set()
        self._publish()

    def _record_link(self, own: OwnVehicle) -> None:
        s = own.link.stats
        self.report.setpoints_expired += s.setpoints_expired
        rate = None
        if s.first_setpoint_s is not None and s.last_setpoint_s is not None and s.setpoints_sent > 1:
            span = s.last_setpoint_s - s.first_setpoint_s
            rate = (s.setpoints_sent - 1) / span if span > 0 else None
        if rate is not None:
            self.report.setpoint_rate_hz[own.target.name] = rate
        self.report.links[own.target.name] = {
            "url": own.target.url,
            "system_id": own.target.system_id,
            "received": s.received,
            "received_by_type": dict(s.received_by_type or {}),
            "sent": s.sent,
            "setpoints_sent": s.setpoints_sent,
            "setpoints_expired": s.setpoints_expired,
            "setpoint_rate_hz": rate,
            "commands_sent": s.commands_sent,
            "command_retries": s.command_retries,
            "commands_rejected": s.commands_rejected,
            "foreign_system_ignored": s.foreign_system,
            "foreign_by_system": {str(k): v for k, v in (s.foreign_by_system or {}).items()},
            "signing_rejected": s.signing_rejected,
            "signing_rejected_by_reason": {
                "unsigned": s.signing_unsigned_rejected,
                "forged": s.signing_forged,
                "replayed": s.signing_replayed,
                "stale": s.signing_stale,
                "future": s.signing_future,
                "streams_full": s.signing_streams_full,
            },
            "parse_errors": s.parse_errors,
            "traffic_shed": s.traffic_shed,
            "foreign_address_ignored": s.foreign_address,
            "bad_data": s.bad_data,
            "handler_errors": s.handler_errors,
            "sequence_lost": own.link.sequence_lost(),
            "sequence_backwards": s.sequence_backwards,
            "shared_endpoint": None
            if own.link.shared is None
            else {
                "url": own.link.shared.url,
                "unknown_by_system": {str(k): n for k, n in sorted(own.link.shared.unknown_by_system.items())},
                "bad_bytes": own.link.shared.bad_bytes,
            },
            "final_state": own.state.value,
            "events": own.events,
        }


def _latency_summary_ms(own_vehicles: Sequence[OwnVehicle]) -> dict[str, dict[str, float]]:
    """`FlightReport.setpoint_latency_ms` from every own link's recorded first sends."""
    pooled = {
        "from_telemetry": [x for o in own_vehicles for x in o.link.stream_latency.from_telemetry_s],
        "from_step": [x for o in own_vehicles for x in o.link.stream_latency.from_step_s],
    }
    summary: dict[str, dict[str, float]] = {}
    for key, samples in pooled.items():
        if samples:
            ms = np.asarray(samples, dtype=float) * 1000.0
            summary[key] = {
                "p50": float(np.percentile(ms, 50)),
                "p99": float(np.percentile(ms, 99)),
                "max": float(ms.max()),
                "n": float(ms.size),
            }
    return summary
