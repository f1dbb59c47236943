"""PX4: custom_mode encoding of main and sub modes, mode commands, arming, the offboard rules.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main_mode << 16 | sub_mode << 24`` (the
`px4_custom_mode` union of PX4's `px4_custom_mode.h`: a reserved byte, then main, then sub),
with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED set in base_mode. MAV_CMD_DO_SET_MODE takes the same
numbers unpacked: param1 base mode flags, param2 main mode, param3 sub mode.

Offboard rules, as measured on PX4 v1.17 (../shared/px4-sitl/README.md) and read in its
`offboardCheck.cpp`: OFFBOARD is available once one setpoint arrived within COM_OF_LOSS_T
(1.0 s), a recency check, not a stream length; once in OFFBOARD, a gap longer than
COM_OF_LOSS_T triggers the offboard-loss failsafe COM_OBL_RC_ACT, whose default (position
mode) falls back to a return without RC. `fly` therefore sets COM_OBL_RC_ACT and
COM_OF_LOSS_T from the mission's failsafe section and reads them back before arming.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from bridge.mavlink.codecs import CommandLong, Heartbeat, MavAutopilot, MavCmd, MavModeFlag, MavParamType

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air (PX4 and ArduPilot).
FORCE_DISARM_MAGIC = 21196.0
#: MAV_CMD_NAV_TAKEOFF param4 (yaw): NaN keeps the current heading.
KEEP_YAW = float("nan")


class Px4MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO (sub modes of AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 main mode and, for AUTO, its sub mode (0 when none)."""

    main: int
    sub: int = 0

    @property
    def name(self) -> str:
        """ "OFFBOARD", "AUTO.LOITER", or numbers for modes we do not know."""
        try:
            main_name = Px4MainMode(self.main).name
        except ValueError:
            return f"MODE({self.main}.{self.sub})"
        if self.main == Px4MainMode.AUTO:
            try:
                return f"AUTO.{Px4AutoSubMode(self.sub).name}"
            except ValueError:
                return f"AUTO.{self.sub}"
        return main_name


OFFBOARD = Px4Mode(Px4MainMode.OFFBOARD)
HOLD = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
TAKEOFF = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)
LAND = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
RTL = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL)
POSCTL = Px4Mode(Px4MainMode.POSCTL)


def encode_custom_mode(mode: Px4Mode) -> int:
    """Px4Mode -> HEARTBEAT.custom_mode (uint32)."""
    if not (0 <= mode.main <= 0xFF and 0 <= mode.sub <= 0xFF):
        raise ValueError(f"PX4 main and sub modes are bytes, got {mode}")
    return (mode.sub << 24) | (mode.main << 16)


def decode_custom_mode(custom_mode: int) -> Px4Mode:
    """HEARTBEAT.custom_mode -> Px4Mode (the low 16 bits are reserved and ignored)."""
    return Px4Mode(main=(custom_mode >> 16) & 0xFF, sub=(custom_mode >> 24) & 0xFF)


def set_mode_command(mode: Px4Mode) -> CommandLong:
    """MAV_CMD_DO_SET_MODE for a PX4 custom mode."""
    return CommandLong.of(MavCmd.DO_SET_MODE, float(MavModeFlag.CUSTOM_MODE_ENABLED), float(mode.main), float(mode.sub))


class Px4OffboardLossAction(IntEnum):
    """COM_OBL_RC_ACT values (PX4's `offboard_loss_failsafe_mode`, commander/failsafe)."""

    POSITION = 0
    ALTITUDE = 1
    STABILIZED = 2
    RETURN = 3
    LAND = 4
    HOLD = 5
    TERMINATE = 6
    DISARM = 7


#: The mission's `failsafe.offboard_loss_action` -> COM_OBL_RC_ACT. PX4's default (0, position
#: mode) needs RC sticks; without RC, PX4's fallback is a return (see ../shared/px4-sitl/README.md).
OFFBOARD_LOSS_ACTIONS = {
    "hold": Px4OffboardLossAction.HOLD,
    "land": Px4OffboardLossAction.LAND,
    "return": Px4OffboardLossAction.RETURN,
}


class Px4GeofenceAction(IntEnum):
    """GF_ACTION values (PX4's `geofence_params.c` / navigator `geofence.h`)."""

    NONE = 0
    WARNING = 1
    HOLD = 2
    RETURN = 3
    TERMINATE = 4
    LAND = 5


#: The mission's `fence.action` -> GF_ACTION.
GEOFENCE_ACTIONS = {"hold": Px4GeofenceAction.HOLD, "land": Px4GeofenceAction.LAND}


@dataclass(frozen=True)
class ParamRequest:
    """A parameter the bridge sets before arming and reads back."""

    name: str
    value: float
    param_type: MavParamType
    tolerance: float = 0.0
    """Largest difference between asked and read-back value that counts as set."""


class Px4Autopilot:
    """The PX4 strategy (see `bridge.autopilots.Autopilot`)."""

    name = "PX4"
    min_setpoint_rate_hz = 2.0
    offboard_warmup_s = 1.0
    #: PX4 v1.17 sets MAV_SYS_STATUS_PREARM_CHECK in SYS_STATUS health only, never in present.
    prearm_in_health_only = True
    #: OFFBOARD climbs off the ground on the planner's setpoints.
    takeoff_after_arming = False
    #: PX4's COM_OF_LOSS_T default: how long OFFBOARD survives without setpoints.
    offboard_loss_timeout_s = 1.0

    def run_prearm_checks(self) -> CommandLong | None:
        """None: PX4 v1.17 answers MAV_CMD_RUN_PREARM_CHECKS with MAVLink events, which the
        bridge does not decode (its boot-time "Preflight Fail" STATUSTEXT is all it reads)."""
        return None

    def detects(self, heartbeat: Heartbeat) -> bool:
        """MAV_AUTOPILOT_PX4 in the heartbeat's autopilot field."""
        return heartbeat.autopilot == MavAutopilot.PX4

    def mode(self, heartbeat: Heartbeat) -> Px4Mode | None:
        """The decoded mode, or None when the custom-mode flag is not set."""
        if not heartbeat.base_mode & MavModeFlag.CUSTOM_MODE_ENABLED:
            return None
        return decode_custom_mode(heartbeat.custom_mode)

    def mode_name(self, heartbeat: Heartbeat) -> str:
        """Readable mode name."""
        mode = self.mode(heartbeat)
        return "UNKNOWN" if mode is None else mode.name

    def is_offboard(self, heartbeat: Heartbeat) -> bool:
        """Main mode OFFBOARD."""
        mode = self.mode(heartbeat)
        return mode is not None and mode.main == Px4MainMode.OFFBOARD

    def is_hold(self, heartbeat: Heartbeat) -> bool:
        """AUTO.LOITER, PX4's hold."""
        return self.mode(heartbeat) == HOLD

    def arm(self) -> CommandLong:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1."""
        return CommandLong.of(MavCmd.COMPONENT_ARM_DISARM, 1.0)

    def disarm(self, *, force: bool = False) -> CommandLong:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (param2 = 21196 to force)."""
        return CommandLong.of(MavCmd.COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM_MAGIC if force else 0.0)

    def takeoff(self, *, alt_amsl_m: float, home_alt_amsl_m: float | None = None) -> CommandLong:
        """MAV_CMD_NAV_TAKEOFF: PX4 reads param7 as the altitude AMSL (home's is not needed);
        NaN lat/lon mean "here"."""
        nan = float("nan")
        return CommandLong.of(MavCmd.NAV_TAKEOFF, 0.0, 0.0, 0.0, KEEP_YAW, nan, nan, float(alt_amsl_m))

    def set_offboard(self) -> CommandLong:
        """DO_SET_MODE OFFBOARD."""
        return set_mode_command(OFFBOARD)

    def set_hold(self) -> CommandLong:
        """DO_SET_MODE AUTO.LOITER."""
        return set_mode_command(HOLD)

    def failsafe_params(
        self, *, offboard_loss_action: str, offboard_loss_timeout_s: float, control_period_s: float | None = None
    ) -> tuple[ParamRequest, ...]:
        """The parameters that make the mission's failsafe policy the vehicle's own (PX4's timeout
        is the mission's COM_OF_LOSS_T, whatever the control period)."""
        return (
            ParamRequest("COM_OBL_RC_ACT", float(OFFBOARD_LOSS_ACTIONS[offboard_loss_action]), MavParamType.INT32),
            ParamRequest("COM_OF_LOSS_T", float(offboard_loss_timeout_s), MavParamType.REAL32, tolerance=1e-4),
        )

    def fence_params(
        self, *, action: str, ceiling_above_home_m: float, radius_m: float = 0.0
    ) -> tuple[ParamRequest, ...]:
        """GF_ACTION (2 Hold, 5 Land: the commander's failsafe takes it in any mode, OFFBOARD too),
        GF_MAX_VER_DIST (the ceiling, metres above home; 0 would turn it off), GF_PREDICT 0 and
        GF_SOURCE 0 (the global position estimate, as the planner's own telemetry, not raw GNSS).

        GF_PREDICT 0, a breach when the position crosses the line: with 1, PX4 checks the point
        the vehicle would stop at (velocity and braking distance), which the planner's own
        approach to an edge crosses in normal flight (Example 2 on the built-in simulator, which
        emulates it: two vehicles put in Hold seconds after takeoff), and its Hold then flies on
        to that point anyway (real PX4 v1.17: Hold 12 m before a zone, stopped 0.69 m inside it). PX4 has no margin
        parameter: `radius_m` is not used (docs/FENCE.md: its hold stops the centre at the line)."""
        return (
            ParamRequest("GF_ACTION", float(GEOFENCE_ACTIONS[action]), MavParamType.INT32),
            ParamRequest("GF_MAX_VER_DIST", float(ceiling_above_home_m), MavParamType.REAL32, tolerance=1e-3),
            ParamRequest("GF_PREDICT", 0.0, MavParamType.INT32),
            ParamRequest("GF_SOURCE", 0.0, MavParamType.INT32),
        )

    def land(self) -> CommandLong:
        """MAV_CMD_NAV_LAND at the current position (NaN lat/lon/yaw)."""
        nan = float("nan")
        return CommandLong.of(MavCmd.NAV_LAND, 0.0, 0.0, 0.0, nan, nan, nan, 0.0)
