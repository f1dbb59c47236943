"""ArduPilot (ArduCopter): plain custom_mode numbers, GUIDED for setpoints, GUID_TIMEOUT as the failsafe.

ArduCopter puts its flight mode number straight into HEARTBEAT.custom_mode (the `Mode::Number`
enum of ArduCopter's `mode.h`: GUIDED 4, LAND 9, BRAKE 17, ...) with
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in base_mode, and MAV_CMD_DO_SET_MODE takes the same number
in param2 (param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED). As measured on ArduCopter 4.6.2 SITL
(../shared/ardupilot-sitl/README.md) and read in its source:

- velocity setpoints (SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, type mask 0x0DC7) are
  obeyed in GUIDED only, and ignored without an answer in any other mode
  (`GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned` returns unless
  `flightmode->in_guided_mode()`); GUIDED can be entered on the ground, with no warm-up stream;
- it cannot climb off the ground on velocity setpoints: `ModeGuided::velaccel_control_run`
  keeps the motors at ground idle while `is_disarmed_or_landed()` (not auto-armed, or landed),
  and a setpoint that arrives during a takeoff replaces the takeoff sub-mode, so the copter
  stays on the ground and disarms itself (measured: a climbing setpoint streamed right after an
  accepted MAV_CMD_NAV_TAKEOFF left it on the ground; "Disarming motors" 10 s later). So `fly`
  arms in GUIDED, sends MAV_CMD_NAV_TAKEOFF (param7: metres above home), streams nothing during
  the takeoff, and hands the vehicle to the planner once it is `takeover_alt_m` up;
- when setpoints stop, GUIDED keeps flying the last velocity for GUID_TIMEOUT (3 s default,
  range 0.1-5 s in `Parameters.cpp`), then stops and holds, still in GUIDED. There is no
  mode change like PX4's offboard loss. `fly` sets GUID_TIMEOUT to the smallest value above
  the control period plus the stream's jitter and reads it back;
- hold is BRAKE (17): it stops and holds position and altitude with no pilot input (LOITER
  follows the RC sticks, and SITL's throttle stick rests low); land is mode LAND (9), after
  which ArduCopter disarms itself; RTL is mode 6.
"""

from __future__ import annotations

import math
from enum import IntEnum, IntFlag

from bridge.autopilots.px4 import FORCE_DISARM_MAGIC, ParamRequest
from bridge.mavlink.codecs import CommandLong, Heartbeat, MavAutopilot, MavCmd, MavModeFlag, MavParamType


class CopterMode(IntEnum):
    """ArduCopter's flight mode numbers (`Mode::Number`, ArduCopter/mode.h)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


#: GUID_TIMEOUT's range (ArduCopter/Parameters.cpp, "@Range: 0.1 5"), s.
GUID_TIMEOUT_MIN_S = 0.1
GUID_TIMEOUT_MAX_S = 5.0
#: Allowance for the streamed setpoints' jitter, s: the streamer is one thread of a planner process
#: on a shared 2-core machine. Measured in the tlogs of `demo --autopilot ardupilot` (8 vehicles):
#: gaps of the 10 Hz stream p99 0.12 s, max 0.137 s, i.e. up to 0.04 s late; 0.2 s leaves room.
SETPOINT_JITTER_S = 0.2
#: FS_GCS_ENABLE values (ArduCopter/Parameters.cpp): what ArduCopter does when the GCS's
#: heartbeats stop (our planner's, system id 255 = SYSID_MYGCS's default).
FS_GCS_RTL = 1
FS_GCS_LAND = 5
#: FS_GCS_TIMEOUT's range, s.
FS_GCS_TIMEOUT_MIN_S = 2.0
FS_GCS_TIMEOUT_MAX_S = 120.0


class FenceAction(IntEnum):
    """FENCE_ACTION values of ArduCopter 4.6 (`AC_Fence.h`, AC_FENCE_ACTION_*)."""

    REPORT_ONLY = 0
    RTL_OR_LAND = 1
    ALWAYS_LAND = 2
    SMART_RTL_OR_RTL_OR_LAND = 3
    BRAKE_OR_LAND = 4
    SMART_RTL_OR_LAND = 5


class FenceType(IntFlag):
    """FENCE_TYPE bits (AC_FENCE_TYPE_*)."""

    ALT_MAX = 1
    CIRCLE = 2
    POLYGON = 4
    ALT_MIN = 8


#: The mission's `fence.action` -> FENCE_ACTION: hold is BRAKE (our hold, as `set_hold`), which
#: ArduCopter enters from GUIDED on a breach; land is LAND.
FENCE_ACTIONS = {"hold": FenceAction.BRAKE_OR_LAND, "land": FenceAction.ALWAYS_LAND}
#: The fence's types: the ceiling and the polygons (inclusion and exclusions, circles too: the
#: POLYGON bit covers every uploaded item); not CIRCLE, the radius around home FENCE_RADIUS.
FENCE_TYPES = FenceType.ALT_MAX | FenceType.POLYGON
#: FENCE_MARGIN's range, m (`AC_Fence.cpp`, "@Range: 1 10"). ArduCopter's avoidance (AC_Avoid,
#: AVOID_ENABLE's fence bit, on by default) slows GUIDED's velocity setpoints so the vehicle stops
#: this far from the fence: `fly` sets it to the vehicle's disc radius plus FENCE_MARGIN_ALLOWANCE_M,
#: so the disc stops outside the zone. Measured on ArduCopter 4.6 SITL, a vehicle flown straight at
#: a zone at 3 m/s in GUIDED stops short of the margin by 0.13-0.18 m (margin 1 m: centre 0.82 m from
#: the zone; 2 m: 1.87 m), never breaching; the allowance covers that and GNSS noise.
FENCE_MARGIN_ALLOWANCE_M = 0.5
FENCE_MARGIN_MIN_M = 1.0
FENCE_MARGIN_MAX_M = 10.0


def guid_timeout_s(control_period_s: float, *, jitter_s: float = SETPOINT_JITTER_S) -> float:
    """The smallest GUID_TIMEOUT, on its 0.1 s grid, above one control period plus the jitter."""
    wanted_s = control_period_s + jitter_s
    ticks = math.floor(wanted_s * 10.0 + 1e-9) + 1  # strictly above
    return float(min(GUID_TIMEOUT_MAX_S, max(GUID_TIMEOUT_MIN_S, ticks / 10.0)))


def set_mode_command(mode: CopterMode) -> CommandLong:
    """MAV_CMD_DO_SET_MODE for an ArduCopter mode number."""
    return CommandLong.of(MavCmd.DO_SET_MODE, float(MavModeFlag.CUSTOM_MODE_ENABLED), float(mode))


class ArduPilotAutopilot:
    """The ArduCopter strategy (see `bridge.autopilots.Autopilot`)."""

    name = "ArduPilot"
    #: GUIDED has no minimum rate: a gap only runs into GUID_TIMEOUT.
    min_setpoint_rate_hz = 0.0
    #: GUIDED is accepted without a setpoint stream before it.
    offboard_warmup_s = 0.0
    #: ArduPilot sets the pre-arm bit in SYS_STATUS present, enabled and health alike.
    prearm_in_health_only = False
    #: Arming does not leave the ground: MAV_CMD_NAV_TAKEOFF must follow in GUIDED.
    takeoff_after_arming = True

    def run_prearm_checks(self) -> CommandLong | None:
        """MAV_CMD_RUN_PREARM_CHECKS: ArduPilot runs its pre-arm checks with their failures shown
        ("PreArm: ..." STATUSTEXT), which it otherwise repeats only every 30 s
        (`AP_Arming_Copter::update`, PREARM_DISPLAY_PERIOD); refused once armed."""
        return CommandLong.of(MavCmd.RUN_PREARM_CHECKS)

    def detects(self, heartbeat: Heartbeat) -> bool:
        """MAV_AUTOPILOT_ARDUPILOTMEGA in the heartbeat's autopilot field."""
        return heartbeat.autopilot == MavAutopilot.ARDUPILOTMEGA

    def mode(self, heartbeat: Heartbeat) -> int | None:
        """The mode number, or None when the custom-mode flag is not set."""
        if not heartbeat.base_mode & MavModeFlag.CUSTOM_MODE_ENABLED:
            return None
        return int(heartbeat.custom_mode)

    def mode_name(self, heartbeat: Heartbeat) -> str:
        """ "GUIDED", "BRAKE", or the number for modes we do not know."""
        mode = self.mode(heartbeat)
        if mode is None:
            return "UNKNOWN"
        try:
            return CopterMode(mode).name
        except ValueError:
            return f"MODE({mode})"

    def is_offboard(self, heartbeat: Heartbeat) -> bool:
        """GUIDED, the mode that follows external setpoints."""
        return self.mode(heartbeat) == CopterMode.GUIDED

    def is_hold(self, heartbeat: Heartbeat) -> bool:
        """BRAKE (our hold) or LOITER."""
        return self.mode(heartbeat) in (CopterMode.BRAKE, CopterMode.LOITER)

    def arm(self) -> CommandLong:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1."""
        return CommandLong.of(MavCmd.COMPONENT_ARM_DISARM, 1.0)

    def disarm(self, *, force: bool = False) -> CommandLong:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (param2 = 21196 to force in the air)."""
        return CommandLong.of(MavCmd.COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM_MAGIC if force else 0.0)

    def takeoff(self, *, alt_amsl_m: float, home_alt_amsl_m: float | None = None) -> CommandLong:
        """MAV_CMD_NAV_TAKEOFF in GUIDED: ArduCopter reads param7 as metres above home."""
        if home_alt_amsl_m is None:
            raise ValueError("ArduCopter's takeoff altitude is relative to home: give home_alt_amsl_m")
        return CommandLong.of(
            MavCmd.NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, max(1.0, float(alt_amsl_m - home_alt_amsl_m))
        )

    def set_offboard(self) -> CommandLong:
        """DO_SET_MODE GUIDED."""
        return set_mode_command(CopterMode.GUIDED)

    def set_hold(self) -> CommandLong:
        """DO_SET_MODE BRAKE."""
        return set_mode_command(CopterMode.BRAKE)

    def land(self) -> CommandLong:
        """DO_SET_MODE LAND (lands in place, then ArduCopter disarms)."""
        return set_mode_command(CopterMode.LAND)

    def fence_params(
        self, *, action: str, ceiling_above_home_m: float, radius_m: float = FENCE_MARGIN_MIN_M
    ) -> tuple[ParamRequest, ...]:
        """FENCE_TYPE (ceiling + polygons), FENCE_ACTION (4 Brake-or-Land for hold, 2 Land),
        FENCE_ALT_MAX (metres above home), FENCE_MARGIN (the disc radius plus FENCE_MARGIN_ALLOWANCE_M, in its range), then
        FENCE_ENABLE 1 last (enabled once everything it acts on is set); all REAL32, as
        `failsafe_params` says."""
        margin_m = min(FENCE_MARGIN_MAX_M, max(FENCE_MARGIN_MIN_M, float(radius_m) + FENCE_MARGIN_ALLOWANCE_M))
        return (
            ParamRequest("FENCE_TYPE", float(FENCE_TYPES), MavParamType.REAL32),
            ParamRequest("FENCE_ACTION", float(FENCE_ACTIONS[action]), MavParamType.REAL32),
            ParamRequest("FENCE_ALT_MAX", float(ceiling_above_home_m), MavParamType.REAL32, tolerance=1e-3),
            ParamRequest("FENCE_MARGIN", margin_m, MavParamType.REAL32, tolerance=1e-4),
            ParamRequest("FENCE_ENABLE", 1.0, MavParamType.REAL32),
        )

    def return_to_launch(self) -> CommandLong:
        """DO_SET_MODE RTL."""
        return set_mode_command(CopterMode.RTL)

    def failsafe_params(
        self, *, offboard_loss_action: str, offboard_loss_timeout_s: float, control_period_s: float = 0.1
    ) -> tuple[ParamRequest, ...]:
        """GUID_TIMEOUT just above the control period plus jitter; for "land"/"return" also
        ArduCopter's GCS failsafe (FS_GCS_ENABLE, FS_GCS_TIMEOUT), since GUIDED itself only stops
        and holds when setpoints end. ArduPilot converts PARAM_SET's float to the parameter's own
        type (no byte-wise integers as on PX4), so every value is sent as REAL32."""
        requests = [ParamRequest("GUID_TIMEOUT", guid_timeout_s(control_period_s), MavParamType.REAL32, tolerance=1e-4)]
        if offboard_loss_action in ("land", "return"):
            timeout_s = min(FS_GCS_TIMEOUT_MAX_S, max(FS_GCS_TIMEOUT_MIN_S, float(offboard_loss_timeout_s)))
            requests += [
                ParamRequest(
                    "FS_GCS_ENABLE",
                    float(FS_GCS_LAND if offboard_loss_action == "land" else FS_GCS_RTL),
                    MavParamType.REAL32,
                ),
                ParamRequest("FS_GCS_TIMEOUT", timeout_s, MavParamType.REAL32, tolerance=1e-4),
            ]
        return tuple(requests)
