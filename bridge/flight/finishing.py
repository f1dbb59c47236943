"""The end of a flight: hold, land, the emergency hold after an error, closing the links and
recording their statistics in the report."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bridge.errors import CommandRejectedError, LandingError, LinkTimeoutError
from bridge.flight.base import FlightParts
from bridge.flight.state import (
    OwnVehicle,
    VehicleState,
)
from bridge.mavlink.codecs import MavLandedState

#: States of a vehicle that is not in the air (or was never ours to fly): nothing to land.
_ON_THE_GROUND = (VehicleState.LANDED, VehicleState.FAILED, VehicleState.CONNECTING, VehicleState.READY)

#: States of a vehicle whose link is lost: its autopilot's offboard-loss failsafe flies it.
_LINK_LOST = (VehicleState.STALE, VehicleState.REJOINING)

#: Seconds a landed vehicle's heartbeat (1 Hz) has to show the disarm the autopilot accepted.
DISARM_WAIT_S = 5.0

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
            if own.state in _ON_THE_GROUND:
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
        """LAND every held vehicle and wait for its touchdown (then disarm it). Raises
        LandingError naming every airborne vehicle that did not land (its HOLD or LAND refused
        or unanswered, or no touchdown within `land_timeout_s`), after the others have landed:
        the swarm's exit status says so. A second stop request leaves the landings to the
        autopilots (not an error: the operator asked)."""
        self._phase = "landing"
        left_landing: list[str] = []  # vehicles a second stop request left to their autopilot's LAND
        for own in self._own:
            if own.state in _LINK_LOST:  # already reported lost
                self._event("warning", f"{own.target.name}: not landed: its link is lost, left to its autopilot")
        not_held = {
            own.target.name: f"HOLD not confirmed, left in {own.state.value}"
            for own in self._own
            if own.state not in (VehicleState.HOLD, *_LINK_LOST, *_ON_THE_GROUND)
        }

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
            self._disarm_landed(own)

        failed = {name: str(exc) for name, exc in self._for_each(land, raise_errors=False).items()}
        failed.update(not_held)
        for name, why in sorted(failed.items()):
            self._event("error", f"{name}: did not land: {why}")
        if failed and not self.stop_now_event.is_set():
            raise LandingError(failed)
        if not left_landing and not failed:
            self._event("info", "swarm landed")

    def _disarm_landed(self, own: OwnVehicle) -> None:
        """Disarm a vehicle that touched down and wait until its heartbeat shows it disarmed (at
        most DISARM_WAIT_S): the swarm's end is reported once its vehicles are safe on the
        ground, not a heartbeat before. Not disarmed in time is a warning, not a failure: both
        autopilots disarm on their own after landing (PX4's COM_DISARM_LAND, ArduCopter's
        DISARM_DELAY)."""

        def armed() -> bool:
            hb = own.link.latest("heartbeat")
            return hb is None or bool(hb.value.armed)

        if not armed():
            return
        try:
            own.link.command_checked(
                own.autopilot.disarm(),
                timeout_s=self.settings.command_timeout_s,
                retries=self.settings.command_retries,
                what="disarm",
            )
        except (CommandRejectedError, LinkTimeoutError) as exc:
            self._event("warning", f"{own.target.name}: landed; disarm not confirmed ({exc}), left to its autopilot")
            return
        try:
            own.link.wait_until(
                lambda: not armed() or self.stop_now_event.is_set(), what="disarmed", timeout_s=DISARM_WAIT_S
            )
        except LinkTimeoutError:
            self._event("warning", f"{own.target.name}: landed, disarm accepted, still armed after {DISARM_WAIT_S:g} s")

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
            for name, exc in self._for_each(secure, raise_errors=False).items():
                self._event("error", f"{name}: could not be secured: {exc}")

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
