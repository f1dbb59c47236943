"""Per-firmware strategies: how modes are encoded and which commands arm, take off, hold and land.

The flight controller talks to an `Autopilot`; PX4 is the one implemented (`px4.Px4Autopilot`).
An ArduPilot strategy would implement the same protocol with its own mode numbers.
"""

from __future__ import annotations

from typing import Protocol

from bridge.codecs import CommandLong, Heartbeat


class Autopilot(Protocol):
    """What the flight controller needs to know about a firmware."""

    name: str
    #: Setpoints must stream at least this fast or the vehicle leaves offboard.
    min_setpoint_rate_hz: float
    #: How long setpoints must have streamed before an offboard request is accepted.
    offboard_warmup_s: float
    #: The pre-arm bit of SYS_STATUS is reported in health only (absent: checks failing).
    prearm_in_health_only: bool

    def detects(self, heartbeat: Heartbeat) -> bool:
        """True when the heartbeat comes from this firmware."""
        ...

    def mode_name(self, heartbeat: Heartbeat) -> str:
        """A readable mode name ("OFFBOARD", "AUTO.LOITER")."""
        ...

    def is_offboard(self, heartbeat: Heartbeat) -> bool:
        """True in the mode that follows external setpoints."""
        ...

    def is_hold(self, heartbeat: Heartbeat) -> bool:
        """True in the position-hold mode."""
        ...

    def arm(self) -> CommandLong:
        """The command that arms."""
        ...

    def disarm(self, *, force: bool = False) -> CommandLong:
        """The command that disarms (forced: even in the air)."""
        ...

    def takeoff(self, *, alt_amsl_m: float) -> CommandLong:
        """The command that takes off to an altitude above mean sea level."""
        ...

    def set_offboard(self) -> CommandLong:
        """The command that switches to offboard control."""
        ...

    def set_hold(self) -> CommandLong:
        """The command that switches to position hold."""
        ...

    def failsafe_params(self, *, offboard_loss_action: str, offboard_loss_timeout_s: float) -> tuple:
        """`ParamRequest`s that make the mission's failsafe policy the vehicle's own."""
        ...

    def land(self) -> CommandLong:
        """The command that lands in place."""
        ...


def autopilot_for(heartbeat: Heartbeat) -> Autopilot | None:
    """The strategy for the firmware that sent `heartbeat`, or None when none fits."""
    from bridge.autopilots.px4 import Px4Autopilot

    for candidate in (Px4Autopilot(),):
        if candidate.detects(heartbeat):
            return candidate
    return None
