"""Commanding the own vehicles: setpoints (hover, ground, velocity), checked commands and the
failsafe policies on a refusal, leaving a vehicle out, jobs run on every vehicle at once."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import Any

import numpy as np

from bridge.errors import CommandRejectedError, LinkTimeoutError, SwarmcoverError
from bridge.flight.base import FlightParts
from bridge.flight.constants import (
    HOVER_SETPOINT_LIFE_S,
)
from bridge.flight.state import (
    OwnVehicle,
    VehicleState,
)
from bridge.mavlink import codecs
from bridge.mavlink.codecs import MavLandedState

LOG = logging.getLogger(__name__)


class Commanding(FlightParts):
    """`SwarmFlight`'s commands to its own vehicles (a part of it)."""

    # --- helpers -------------------------------------------------------------------------
    def _hover_setpoint(self, own: OwnVehicle) -> codecs.PositionTargetLocalNed:
        """Zero horizontal velocity, altitude held from the latest telemetry (also the streamer's
        hold past a setpoint's expiry: it runs on the streamer's thread then)."""
        return self._velocity_setpoint(own, np.zeros(2))

    def _stream_hover(self, own: OwnVehicle) -> None:
        """Stream a hover for `HOVER_SETPOINT_LIFE_S`, a fresh altitude hold after it."""
        own.link.set_stream_setpoint(
            self._hover_setpoint(own),
            expires_s=self.clock() + HOVER_SETPOINT_LIFE_S,
            hold=partial(self._hover_setpoint, own),
        )

    def _ground_setpoint(self, own: OwnVehicle) -> codecs.PositionTargetLocalNed:
        """Zero velocity in every axis: an armed vehicle in OFFBOARD on the ground stays there."""
        return codecs.velocity_setpoint(
            np.zeros(3), target_system=own.target.system_id, target_component=own.link.component_id
        )

    def _velocity_setpoint(self, own: OwnVehicle, vel_enu_m_s: np.ndarray) -> codecs.PositionTargetLocalNed:
        alt_m = self._alt_amsl_m(own)
        if alt_m is None:  # no filtered altitude yet (the first setpoints of a warm-up)
            gp = own.link.latest("global")
            alt_m = gp.value.alt_amsl_m if gp is not None else None
        vz = 0.0
        if alt_m is not None:
            vz = codecs.altitude_hold_vz_ned_m_s(
                alt_m,
                self.mission.target_alt_amsl_m,
                gain_per_s=self.settings.alt_gain_per_s,
                max_speed_m_s=self.settings.max_climb_m_s,
            )
        assert own.frame is not None
        vel_enu = np.array([float(vel_enu_m_s[0]), float(vel_enu_m_s[1]), -vz])
        vel_ned = own.frame.mission_enu_vel_to_local_ned(vel_enu)
        return codecs.velocity_setpoint(
            vel_ned, target_system=own.target.system_id, target_component=own.link.component_id
        )

    def _checked(self, own: OwnVehicle, cmd: codecs.CommandLong, what: str, *, by_policy: bool = False) -> bool:
        """Send `cmd` and check its ACK; True when accepted.

        A refusal raises CommandRejectedError, unless `by_policy` and the mission's
        ``on_command_refused`` is "continue": then the vehicle is left out and False returned.
        """
        try:
            own.link.command_checked(
                cmd, timeout_s=self.settings.command_timeout_s, retries=self.settings.command_retries, what=what
            )
        except CommandRejectedError as exc:
            self._event("error", f"{own.target.name} refused {what}: {exc.result}")
            if not by_policy or self.mission.on_command_refused == "hold_all":
                own.state = VehicleState.FAILED if own.state in (VehicleState.READY,) else own.state
                raise
            self._leave_out(own, what)
            return False
        own.events.append(f"{what} accepted")
        return True

    def _leave_out(self, own: OwnVehicle, what: str) -> None:
        """``on_command_refused: continue``: stop commanding `own` (secured first); it stays an obstacle."""
        own.link.set_stream_setpoint(None)
        ext = own.link.latest("ext_state")
        in_air = ext is not None and ext.value.landed_state == MavLandedState.IN_AIR
        hb = own.link.latest("heartbeat")
        try:
            if in_air:
                own.link.command(
                    own.autopilot.set_hold(),
                    timeout_s=self.settings.command_timeout_s,
                    retries=self.settings.command_retries,
                    what="HOLD",
                )
            elif hb is not None and hb.value.armed:
                own.link.command(
                    own.autopilot.disarm(),
                    timeout_s=self.settings.command_timeout_s,
                    retries=self.settings.command_retries,
                    what="disarm",
                )
            if not in_air and own.offboard_on_ground:
                own.link.command(
                    own.autopilot.set_hold(),
                    timeout_s=self.settings.command_timeout_s,
                    retries=self.settings.command_retries,
                    what="HOLD",
                )
        except LinkTimeoutError as exc:
            self._event("error", f"{own.target.name}: could not be secured: {exc}")
        own.state = VehicleState.FAILED
        self.report.refused.append(own.target.name)
        self._event(
            "warning",
            f"{own.target.name} left out of the mission after refusing {what} "
            f"(on_command_refused: continue); the others go on and avoid it",
        )
        if all(o.state == VehicleState.FAILED for o in self._own):
            raise CommandRejectedError(own.target.name, what, "every vehicle of the swarm refused or was left out")

    def _send_hold_unchecked(self, own: OwnVehicle, now_s: float) -> None:
        own.link.send_command_long(own.autopilot.set_hold())
        own.hold_sent_s = now_s

    def _for_each(self, job: Callable[[OwnVehicle], None], *, raise_errors: bool = True) -> dict[str, SwarmcoverError]:
        """Run `job` for every own vehicle in parallel (commands wait for acks); raises the first
        vehicle's error, or with `raise_errors` False returns every failed vehicle's, by name."""
        with ThreadPoolExecutor(max_workers=max(1, len(self._own)), thread_name_prefix="cmd") as pool:
            futures = [(own, pool.submit(job, own)) for own in self._own]
            errors: dict[str, SwarmcoverError] = {}
            for own, fut in futures:
                try:
                    fut.result()
                except SwarmcoverError as exc:
                    errors[own.target.name] = exc
        if errors and raise_errors:
            raise next(iter(errors.values()))
        return errors

    def _submit(self, own: OwnVehicle, job: Callable[[OwnVehicle], None]) -> None:
        """Run `job` for `own` on a thread of its own, unless its previous job still runs."""
        if own.job is not None and not own.job.is_alive():
            own.job = None
        if own.job is None:
            own.job = threading.Thread(target=job, args=(own,), daemon=True, name=f"job-{own.target.name}")
            own.job.start()

    def _sleep(self, seconds: float) -> None:
        if self.stop_event.wait(seconds):
            return

    def _event(self, level: str, text: str) -> None:
        now_s = self.clock() - self._start_s
        self.report.events.append({"t_s": round(now_s, 3), "level": level, "text": text})
        getattr(LOG, "warning" if level == "warning" else "error" if level == "error" else "info")(
            "[%s] %s", self.mission.own, text, extra={"swarm": self.mission.own, "event": level}
        )

    def _log(self, fmt: str, *args: Any) -> None:
        LOG.info("[%s] " + fmt, self.mission.own, *args, extra={"swarm": self.mission.own})
