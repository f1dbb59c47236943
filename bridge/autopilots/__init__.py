"""Per-firmware strategies: how modes are encoded and which commands arm, take off, hold and land.

The flight controller talks to one `Autopilot` per vehicle, chosen from the vehicle's heartbeat
(`autopilot_for`): PX4 (`px4.Px4Autopilot`, MAV_AUTOPILOT_PX4) and ArduPilot's copter
(`ardupilot.ArduPilotAutopilot`, MAV_AUTOPILOT_ARDUPILOTMEGA). A mission may mix them, even
within a swarm: each vehicle gets its own firmware's modes, takeoff and failsafe parameters.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from bridge.mavlink.codecs import CommandLong, Heartbeat

if TYPE_CHECKING:
    from bridge.autopilots.px4 import ParamRequest


class Autopilot(Protocol):
    """What the flight controller needs to know about a firmware."""

    name: str
    #: Setpoints must stream at least this fast or the vehicle leaves offboard.
    min_setpoint_rate_hz: float
    #: How long setpoints must have streamed before an offboard request is accepted.
    offboard_warmup_s: float
    #: The pre-arm bit of SYS_STATUS is reported in health only (absent: checks failing).
    prearm_in_health_only: bool
    #: Arming does not leave the ground on setpoints: the autopilot's takeoff command must follow
    #: (ArduCopter); the planner takes over once the vehicle is up.
    takeoff_after_arming: bool

    def run_prearm_checks(self) -> CommandLong | None:
        """A command that makes the autopilot say now, in STATUSTEXT, why its pre-arm checks fail
        (None: it has none whose answer the bridge reads)."""
        ...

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

    def takeoff(self, *, alt_amsl_m: float, home_alt_amsl_m: float | None = None) -> CommandLong:
        """The command that takes off to an altitude above mean sea level (from a home at
        `home_alt_amsl_m`, for firmwares that count from it)."""
        ...

    def set_offboard(self) -> CommandLong:
        """The command that switches to offboard control."""
        ...

    def set_hold(self) -> CommandLong:
        """The command that switches to position hold."""
        ...

    def failsafe_params(
        self, *, offboard_loss_action: str, offboard_loss_timeout_s: float, control_period_s: float = ...
    ) -> tuple[ParamRequest, ...]:
        """`ParamRequest`s that make the mission's failsafe policy the vehicle's own (a setpoint
        timeout may be sized from the control period)."""
        ...

    def land(self) -> CommandLong:
        """The command that lands in place."""
        ...

    def fence_params(
        self, *, action: str, ceiling_above_home_m: float, radius_m: float = ...
    ) -> tuple[ParamRequest, ...]:
        """`ParamRequest`s that turn the uploaded fence on with the mission's breach action ("hold"
        or "land"), the altitude ceiling (metres above the vehicle's home) and the vehicle's disc
        radius where the firmware keeps a margin from the fence (docs/FENCE.md)."""
        ...


def autopilot_for(heartbeat: Heartbeat) -> Autopilot | None:
    """The strategy for the firmware that sent `heartbeat`, or None when none fits."""
    from bridge.autopilots.ardupilot import ArduPilotAutopilot
    from bridge.autopilots.px4 import Px4Autopilot

    for candidate in (Px4Autopilot(), ArduPilotAutopilot()):
        if candidate.detects(heartbeat):
            return candidate
    return None
