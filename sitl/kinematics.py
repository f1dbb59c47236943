"""The pure vehicle model: `step(state, command, dt_s, params) -> state`.

A multicopter is a point in the vehicle's own local NED frame (origin at its home, `down` = 0 on
the ground). What each flight behaviour asks for (velocity, position, takeoff, land, return to
launch) is turned into a velocity setpoint here and limited to the max horizontal / vertical
speeds. Then one of two velocity responses follows it:

- ``"px4"`` (the default): PX4's multicopter velocity loop (`MulticopterPositionControl`'s
  `PositionControl::_velocityControl`: acceleration = P·error + I·∫error − D·acceleration, with
  `MPC_XY_VEL_P/I/D_ACC` and `MPC_Z_VEL_P/I_ACC`, the horizontal acceleration capped by the tilt
  limit `MPC_TILTMAX_AIR`), the attitude loop as a first-order lag of the acceleration, and the
  linear drag of PX4's SIH airframe (`SIH_KDV`, per unit mass), which the integrator has to
  work off: that is why PX4 reaches about 80 % of a velocity step in a second and the rest over
  several. The figures are fitted to PX4 v1.17 SIH step responses (tests/conformance).
- ``"first_order"``: the setpoint through an optional first-order lag (`lag_tau_s`) and an
  optional acceleration limit (0 and None: followed at once), the simulator's original model.

The ground (`down_m >= 0`) is a hard clamp; a vehicle on the ground that is not asked to climb
is `landed`, does not slide and its loop integrators are reset.

No I/O, no clock, no randomness: the same inputs give the same output, so it is tested directly.
Plain floats rather than numpy: 3-vectors are faster in pure Python (50 vehicles at 50 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)

#: Below this horizontal speed the heading is not taken from the velocity (m/s).
HEADING_FROM_VELOCITY_MIN_M_S = 0.3
#: A takeoff or RTL leg counts as reached within this distance (m), like PX4's acceptance radius.
REACHED_TOL_M = 0.15
#: PX4's takeoff climbs on a jerk-limited trajectory that, for its 2.5 m MIS_TAKEOFF_ALT, never
#: reaches MPC_TKO_SPEED: 25-75 % of the climb at 0.54-0.71 m/s and Hold 6.7-7.7 s after the
#: command (PX4 v1.17 SIH). Fitted: a climb setpoint capped at this speed (m/s) ...
TAKEOFF_CLIMB_M_S = 0.7
#: ... and this vertical position gain (1/s) near the target. A single exponential approach
#: (gain 0.45-0.6/s) could not match both the climb rate and the time to Hold. Longer takeoffs
#: were not measured on PX4; sitl climbs them at the same capped rate.
TAKEOFF_VERTICAL_GAIN_1_S = 2.0
#: PX4's RTL turns for home this far (m) below its return altitude (measured 0.9-1.0 m).
RTL_TURN_BELOW_M = 0.9
#: PX4's landing slows near the ground (PX4 v1.17 SIH landings: 0.42-0.60 m/s median between
#: 0.3 m and 2 m over its runs; sitl 0.35 m/s with this gain, 0.30 with the earlier 0.25/s):
#: min(MPC_LAND_SPEED, max(crawl, gain * height)).
LAND_SLOWDOWN_GAIN_1_S = 0.35
LAND_CRAWL_M_S = 0.3
#: Standard gravity (m/s^2), for the tilt limit's horizontal acceleration.
GRAVITY_M_S2 = 9.80665


class Behaviour(IntEnum):
    """What the flight controller is doing; chosen by the PX4 emulation from the mode."""

    IDLE = 0  #: motors off (disarmed): on the ground stay put, in the air fall at max descent speed
    VELOCITY = 1  #: follow `vel_ned_m_s` (offboard velocity setpoint)
    POSITION = 2  #: go to and hold `pos_ned_m`, with `vel_ned_m_s` as feed-forward
    TAKEOFF = 3  #: climb to `alt_m` above home over the xy of `pos_ned_m`
    LAND = 4  #: descend at the land speed over the xy of `pos_ned_m`
    RTL = 5  #: climb to `alt_m` (if lower), fly home, then land


@dataclass(frozen=True)
class KinematicParams:
    """Limits and gains of one vehicle (PX4's MPC_* parameters in spirit)."""

    max_speed_h_m_s: float = 12.0
    """Max horizontal speed (m/s), MPC_XY_VEL_MAX."""
    max_speed_up_m_s: float = 3.0
    """Max climb rate (m/s), MPC_Z_VEL_MAX_UP."""
    max_speed_down_m_s: float = 1.5
    """Max descent rate (m/s), MPC_Z_VEL_MAX_DN."""
    lag_tau_s: float = 0.0
    """First-order velocity lag time constant (s); 0 = the setpoint is reached at once."""
    accel_limit_m_s2: float | None = None
    """Max magnitude of the velocity change per second (m/s^2); None = unlimited."""
    position_gain_1_s: float = 1.0
    """Proportional gain from position error (m) to velocity setpoint (m/s), MPC_XY_P."""
    takeoff_speed_m_s: float = 1.5
    """Climb rate of a takeoff (m/s), MPC_TKO_SPEED."""
    land_speed_m_s: float = 0.7
    """Descent rate of a landing (m/s), MPC_LAND_SPEED."""
    velocity_model: str = "px4"
    """"px4" (PX4's velocity loop, below) or "first_order" (lag_tau_s / accel_limit_m_s2)."""
    vel_p_acc: float = 1.8
    """Horizontal velocity loop P gain (1/s), MPC_XY_VEL_P_ACC."""
    vel_i_acc: float = 0.4
    """Horizontal velocity loop I gain (1/s^2), MPC_XY_VEL_I_ACC."""
    vel_d_acc: float = 0.2
    """Horizontal velocity loop D gain (s, on the measured acceleration), MPC_XY_VEL_D_ACC."""
    z_vel_p_acc: float = 4.0
    """Vertical velocity loop P gain (1/s), MPC_Z_VEL_P_ACC."""
    z_vel_i_acc: float = 2.0
    """Vertical velocity loop I gain (1/s^2), MPC_Z_VEL_I_ACC."""
    tilt_max_rad: float = math.radians(45.0)
    """Max tilt (rad), MPC_TILTMAX_AIR: caps the horizontal acceleration at g·tan(tilt)."""
    acc_up_max_m_s2: float = 4.0
    """Max upward acceleration (m/s^2), MPC_ACC_UP_MAX."""
    acc_down_max_m_s2: float = 3.0
    """Max downward acceleration (m/s^2), MPC_ACC_DOWN_MAX."""
    drag_1_s: float = 1.0
    """Linear drag per unit mass (1/s): PX4 SIH's SIH_KDV / SIH_MASS (1.0 / 1.0 kg)."""
    attitude_tau_s: float = 0.15
    """First-order lag (s) from commanded to achieved acceleration (the attitude loop)."""

    def __post_init__(self) -> None:
        for name in (
            "max_speed_h_m_s",
            "max_speed_up_m_s",
            "max_speed_down_m_s",
            "position_gain_1_s",
            "takeoff_speed_m_s",
            "land_speed_m_s",
        ):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"KinematicParams.{name} must be positive and finite, got {value!r}")
        if not (self.lag_tau_s >= 0.0 and math.isfinite(self.lag_tau_s)):
            raise ValueError(f"KinematicParams.lag_tau_s must be >= 0, got {self.lag_tau_s!r}")
        if self.velocity_model not in ("px4", "first_order"):
            raise ValueError(
                f"KinematicParams.velocity_model must be 'px4' or 'first_order', got {self.velocity_model!r}"
            )
        for name in ("vel_p_acc", "vel_i_acc", "vel_d_acc", "z_vel_p_acc", "z_vel_i_acc", "drag_1_s", "attitude_tau_s"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"KinematicParams.{name} must be >= 0 and finite, got {value!r}")
        if not 0.0 < self.tilt_max_rad < math.pi / 2:
            raise ValueError(f"KinematicParams.tilt_max_rad must be in (0, pi/2), got {self.tilt_max_rad!r}")
        if self.accel_limit_m_s2 is not None and not self.accel_limit_m_s2 > 0.0:
            raise ValueError(
                f"KinematicParams.accel_limit_m_s2 must be positive or None, got {self.accel_limit_m_s2!r}"
            )


@dataclass(frozen=True)
class VehicleState:
    """True kinematic state of one vehicle in its own local NED frame (origin: its home)."""

    pos_ned_m: Vec3 = ZERO3
    """Position north, east, down (m) from home; down <= 0 means above the ground."""
    vel_ned_m_s: Vec3 = ZERO3
    """Velocity north, east, down (m/s)."""
    yaw_rad: float = 0.0
    """Heading, clockwise from north (rad), in (-pi, pi]."""
    landed: bool = True
    """On the ground and not climbing."""
    accel_ned_m_s2: Vec3 = ZERO3
    """Acceleration of the last step (m/s^2), for the attitude the telemetry reports."""
    vel_int_ned_m_s2: Vec3 = ZERO3
    """The velocity loop's integrator (m/s^2), "px4" model only."""
    acc_cmd_ned_m_s2: Vec3 = ZERO3
    """The acceleration the attitude loop has reached (m/s^2), "px4" model only."""


@dataclass(frozen=True)
class Command:
    """What to fly now; which fields matter depends on `behaviour`."""

    behaviour: Behaviour = Behaviour.IDLE
    vel_ned_m_s: Vec3 = ZERO3
    """Velocity setpoint (VELOCITY) or feed-forward (POSITION), NED (m/s)."""
    pos_ned_m: Vec3 = ZERO3
    """Position target (POSITION), or the xy to hold while climbing/landing (TAKEOFF/LAND)."""
    alt_m: float = 0.0
    """Target height above home (m) for TAKEOFF and the return altitude for RTL."""
    yaw_rad: float | None = None
    """Heading setpoint (rad); None = keep the heading (or follow the velocity, for RTL)."""


def _clip_h(vn: float, ve: float, limit: float) -> tuple[float, float]:
    speed = math.hypot(vn, ve)
    if speed > limit:
        scale = limit / speed
        return vn * scale, ve * scale
    return vn, ve


def _clip(value: float, low: float, high: float) -> float:
    return high if value > high else low if value < low else value


def _toward(pos: Vec3, target: Vec3, gain: float) -> Vec3:
    return (gain * (target[0] - pos[0]), gain * (target[1] - pos[1]), gain * (target[2] - pos[2]))


def velocity_setpoint(state: VehicleState, command: Command, params: KinematicParams) -> Vec3:
    """The unlimited velocity setpoint (NED, m/s) that `command` asks for in `state`."""
    pos = state.pos_ned_m
    gain = params.position_gain_1_s
    behaviour = command.behaviour
    if behaviour == Behaviour.IDLE:
        return (0.0, 0.0, params.max_speed_down_m_s if pos[2] < 0.0 else 0.0)
    if behaviour == Behaviour.VELOCITY:
        return command.vel_ned_m_s
    if behaviour == Behaviour.POSITION:
        p = _toward(pos, command.pos_ned_m, gain)
        ff = command.vel_ned_m_s
        return (p[0] + ff[0], p[1] + ff[1], p[2] + ff[2])
    if behaviour == Behaviour.TAKEOFF:
        target = (command.pos_ned_m[0], command.pos_ned_m[1], -command.alt_m)
        vn, ve, _ = _toward(pos, target, gain)
        vd = TAKEOFF_VERTICAL_GAIN_1_S * (target[2] - pos[2])
        climb_m_s = min(params.takeoff_speed_m_s, TAKEOFF_CLIMB_M_S)
        return (vn, ve, _clip(vd, -climb_m_s, climb_m_s))
    if behaviour == Behaviour.LAND:
        vn, ve, _ = _toward(pos, command.pos_ned_m, gain)
        return (vn, ve, _land_speed_m_s(pos, params))
    if behaviour == Behaviour.RTL:
        return _rtl_setpoint(pos, command.alt_m, params)
    raise ValueError(f"unknown behaviour {behaviour!r}")


def _rtl_setpoint(pos: Vec3, return_alt_m: float, params: KinematicParams) -> Vec3:
    """PX4's RTL in three legs: climb to the return altitude, fly home at it, land."""
    gain = params.position_gain_1_s
    dist_h_m = math.hypot(pos[0], pos[1])
    height_m = -pos[2]
    if dist_h_m > REACHED_TOL_M:
        if height_m < return_alt_m - RTL_TURN_BELOW_M:
            # Climb leg, no horizontal motion; approaching the altitude like PX4 (no overshoot).
            return (0.0, 0.0, -min(params.max_speed_up_m_s, gain * (return_alt_m - height_m)))
        return (-gain * pos[0], -gain * pos[1], gain * (-return_alt_m - pos[2]))
    return (-gain * pos[0], -gain * pos[1], _land_speed_m_s(pos, params))


def _land_speed_m_s(pos: Vec3, params: KinematicParams) -> float:
    """Descent rate of a landing at this height (see LAND_SLOWDOWN_GAIN_1_S)."""
    if params.velocity_model != "px4":
        return params.land_speed_m_s
    return min(params.land_speed_m_s, max(LAND_CRAWL_M_S, LAND_SLOWDOWN_GAIN_1_S * -pos[2]))


def limit_velocity(vel_ned_m_s: Vec3, params: KinematicParams) -> Vec3:
    """Clamp to the max horizontal speed (on the norm) and the max climb / descent rates."""
    vn, ve = _clip_h(vel_ned_m_s[0], vel_ned_m_s[1], params.max_speed_h_m_s)
    vd = _clip(vel_ned_m_s[2], -params.max_speed_up_m_s, params.max_speed_down_m_s)
    return (vn, ve, vd)


def _wrap_pi(angle_rad: float) -> float:
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


def _px4_velocity_loop(state: VehicleState, target: Vec3, dt_s: float, p: KinematicParams) -> tuple[Vec3, Vec3, Vec3]:
    """One step of PX4's velocity PID on a drag plant: (velocity, integrator, achieved accel command)."""
    v = state.vel_ned_m_s
    integ = state.vel_int_ned_m_s2
    a_prev = state.accel_ned_m_s2
    en, ee, ed = target[0] - v[0], target[1] - v[1], target[2] - v[2]
    # Horizontal: P + I - D (on the acceleration), capped at the tilt limit's acceleration; the
    # integrator is clamped to the same cap (PX4's anti-windup keeps it within the thrust limits).
    a_max_h = GRAVITY_M_S2 * math.tan(p.tilt_max_rad)
    i_n = integ[0] + p.vel_i_acc * en * dt_s
    i_e = integ[1] + p.vel_i_acc * ee * dt_s
    i_n, i_e = _clip_h(i_n, i_e, a_max_h)
    u_n = p.vel_p_acc * en + i_n - p.vel_d_acc * a_prev[0]
    u_e = p.vel_p_acc * ee + i_e - p.vel_d_acc * a_prev[1]
    u_n, u_e = _clip_h(u_n, u_e, a_max_h)
    i_d = _clip(integ[2] + p.z_vel_i_acc * ed * dt_s, -p.acc_up_max_m_s2, p.acc_down_max_m_s2)
    u_d = _clip(p.z_vel_p_acc * ed + i_d, -p.acc_up_max_m_s2, p.acc_down_max_m_s2)
    # The attitude loop: the achieved acceleration command lags the commanded one.
    f = 1.0 if p.attitude_tau_s <= 0.0 else min(1.0, dt_s / p.attitude_tau_s)
    c = state.acc_cmd_ned_m_s2
    c = (c[0] + f * (u_n - c[0]), c[1] + f * (u_e - c[1]), c[2] + f * (u_d - c[2]))
    k = p.drag_1_s
    v1 = (v[0] + (c[0] - k * v[0]) * dt_s, v[1] + (c[1] - k * v[1]) * dt_s, v[2] + (c[2] - k * v[2]) * dt_s)
    return v1, (i_n, i_e, i_d), c


def step(state: VehicleState, command: Command, dt_s: float, params: KinematicParams) -> VehicleState:
    """Advance `state` by `dt_s` seconds under `command`; pure and deterministic."""
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be positive, got {dt_s!r}")
    target = limit_velocity(velocity_setpoint(state, command, params), params)
    v0 = state.vel_ned_m_s
    integ, acc_cmd = ZERO3, ZERO3
    if params.velocity_model == "px4":
        if command.behaviour == Behaviour.IDLE:
            v1 = target  # motors off: no loop (on the ground: still; in the air: falling)
        else:
            v1, integ, acc_cmd = _px4_velocity_loop(state, target, dt_s, params)
    elif params.lag_tau_s > 0.0:
        # Exact discretisation of dv/dt = (target - v) / tau over one step.
        alpha = 1.0 - math.exp(-dt_s / params.lag_tau_s)
        v1 = tuple(v + alpha * (t - v) for v, t in zip(v0, target))
    else:
        v1 = target
    if params.accel_limit_m_s2 is not None and params.velocity_model == "first_order":
        dv = (v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2])
        dv_norm = math.sqrt(dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2])
        dv_max = params.accel_limit_m_s2 * dt_s
        if dv_norm > dv_max:
            scale = dv_max / dv_norm
            v1 = (v0[0] + dv[0] * scale, v0[1] + dv[1] * scale, v0[2] + dv[2] * scale)
    vn, ve, vd = v1
    pn = state.pos_ned_m[0] + vn * dt_s
    pe = state.pos_ned_m[1] + ve * dt_s
    pd = state.pos_ned_m[2] + vd * dt_s
    landed = False
    if pd >= 0.0:
        # Ground clamp: the ground stops descent; a vehicle not asked to climb sits still on it.
        pd = 0.0
        if vd >= 0.0:
            vd = 0.0
            if target[2] >= 0.0:
                landed = True
                vn = ve = 0.0
                integ, acc_cmd = ZERO3, ZERO3
    if landed and state.landed:
        pn, pe = state.pos_ned_m[0], state.pos_ned_m[1]
    yaw = state.yaw_rad
    if command.yaw_rad is not None:
        yaw = _wrap_pi(command.yaw_rad)
    elif command.behaviour == Behaviour.RTL and math.hypot(vn, ve) > HEADING_FROM_VELOCITY_MIN_M_S:
        yaw = math.atan2(ve, vn)
    accel = ((vn - v0[0]) / dt_s, (ve - v0[1]) / dt_s, (vd - v0[2]) / dt_s)
    return VehicleState(
        pos_ned_m=(pn, pe, pd),
        vel_ned_m_s=(vn, ve, vd),
        yaw_rad=yaw,
        landed=landed,
        accel_ned_m_s2=accel,
        vel_int_ned_m_s2=integ,
        acc_cmd_ned_m_s2=acc_cmd,
    )


def height_m(state: VehicleState) -> float:
    """Height above home (m)."""
    return -state.pos_ned_m[2]
