"""What `SimVehicle`'s parts share: the constants of PX4's behaviour, and the vehicle's state and
the methods one part calls on another, declared with their types.

`SimVehicle` (`sitl.vehicle`: its state, physics and mode rules) is made of parts, each a class
of one job that works on the vehicle's state: `VehicleInbound` (`sitl.vehicle_inbound`: the
dispatch of inbound messages, commands, mode requests, setpoints, parameters) and
`VehicleStreams` (`sitl.vehicle_streams`: the telemetry streams and what they report) and
`VehicleFence` (`sitl.vehicle_fence`: the geofence check and GF_ACTION). Every part
inherits `VehicleParts`, which declares that state once. Declarations only: `SimVehicle.__init__`
and `_boot` set every attribute, and the methods are defined by the class named beside each stub.
Nothing of the class exists at run time but the annotations.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable

    import numpy as np

    from sitl.geodesy import GeodeticPoint, LocalFrame
    from sitl.geofence import Breach, Geofence
    from sitl.kinematics import Command, KinematicParams, Vec3, VehicleState
    from sitl.link import Address, Message
    from sitl.manifest import VehicleConfig
    from sitl.mission_store import MissionServer
    from sitl.px4 import MavResult, Px4Mode
    from sitl.vehicle import VehicleEvents

#: A setpoint stream counts as broken after a gap this long (s), for the events counters only:
#: PX4's offboard check is the age of the last setpoint against COM_OF_LOSS_T (offboardCheck.cpp).
SETPOINT_STREAM_MAX_GAP_S = 0.5
#: PX4's takeoff leaves the ground this long after the command (s): COM_SPOOLUP_TIME (1 s) and
#: the MPC_TKO_RAMP_T ramp (3 s) until the thrust lifts the airframe; measured 4.8-5.4 s.
TAKEOFF_DELAY_S = 4.3
#: PX4's takeoff hands over to Hold while still climbing, its trajectory ahead of the vehicle:
#: this far (m) below the altitude (fitted to Hold 6.7-7.7 s after the command, PX4 v1.17) ...
TAKEOFF_DONE_TOL_M = 0.7
#: ... and Hold settles this far (m) below it (PX4 v1.17: 2.23-2.36 m for MIS_TAKEOFF_ALT 2.5 m).
TAKEOFF_HOLD_SHORT_M = 0.2
#: PX4's land detector says landed this long after touchdown (s); disarm follows COM_DISARM_LAND later.
LAND_DETECT_DELAY_S = 0.4
#: A reboot (command or fault) keeps the vehicle silent this long (s).
REBOOT_DURATION_S = 2.0
#: Battery model: full-to-empty time armed in the air (s), 4S LiPo voltage range (V), currents (A).
BATTERY_ENDURANCE_S = 1800.0
CELL_FULL_V, CELL_EMPTY_V, N_CELLS = 4.2, 3.5, 4
HOVER_CURRENT_A, ARMED_GROUND_CURRENT_A, IDLE_CURRENT_A = 10.0, 1.0, 0.5
#: Armed on the ground the battery drains at this fraction of the in-air rate.
GROUND_DRAIN_FACTOR = 0.1
#: GPS_RAW_INT's h_acc / v_acc never claim better than this (m).
MIN_REPORTED_GPS_ACCURACY_M = 0.3


class VehicleParts:
    """The state and the cross-part methods of `SimVehicle` (annotations only; see the module docstring)."""

    # --- what the vehicle is (SimVehicle.__init__) -----------------------------------------
    config: VehicleConfig
    system_id: int
    frame: LocalFrame
    home: GeodeticPoint
    _rng: np.random.Generator
    kin: KinematicParams
    params: dict[str, float]
    _param_names: list[str]
    events: VehicleEvents
    _warned: set[str]

    # --- the simulated state (SimVehicle.__init__) -----------------------------------------
    state: VehicleState
    time_s: float
    battery_frac: float
    _noise_ned_m: Vec3
    _vel_error_ne_m_s: tuple[float, float]
    _geo_cache: tuple[float, GeodeticPoint] | None

    # --- streams and dispatch tables (SimVehicle.__init__) ---------------------------------
    _builders: dict[int, Callable[[], Message]]
    _default_intervals_s: dict[int, float]
    intervals_s: dict[int, float]
    _next_due_s: dict[int, float]
    _pending: list[Message]
    _reboot_pending: bool
    _handlers: dict[str, Callable[[Message, Address, float], None]]
    _commands: dict[int, Callable[[Message, float], MavResult]]
    missions: MissionServer
    geofence: Geofence
    fence_breach: Breach

    # --- what a reboot resets (SimVehicle._boot) -------------------------------------------
    boot_s: float
    armed: bool
    mode: Px4Mode
    mode_after_disarm: Px4Mode
    hold_ned_m: Vec3
    takeoff_alt_m: float
    rtl_alt_m: float
    setpoint: Command | None
    sp_stream_start_s: float | None
    sp_last_s: float | None
    armed_at_s: float
    took_off_since_arming: bool
    landed_since_s: float | None
    rebooting_until_s: float | None
    takeoff_cmd_s: float | None

    if TYPE_CHECKING:
        # Methods one part calls on another: each is defined (and documented) by the class named.

        # SimVehicle (state, physics, mode rules)
        @property
        def time_boot_ms(self) -> int: ...
        def _geodetic_now(self) -> GeodeticPoint: ...
        def _set_mode(self, mode: Px4Mode, now_s: float) -> None: ...
        def _hold_point(self) -> Vec3: ...
        def _offboard_ready(self, now_s: float) -> bool: ...
        def _statustext(self, severity: int, text: str) -> None: ...
        def reported_vel_ned_m_s(self) -> Vec3: ...
        def _reboot(self, now_s: float) -> None: ...
        def _user_mode(self, mode: Px4Mode) -> None: ...
        def _disarm(self, now_s: float) -> None: ...

        # VehicleFence
        def _fence_refuses_arming(self) -> bool: ...

        # VehicleStreams
        def _autopilot_version(self) -> Message: ...
