"""The flight controller's constants (`bridge.flight.controller` and its parts)."""

from __future__ import annotations

from bridge.flight.estimation import FilterParams

#: The bias the own and traffic filters allow in a reported velocity (`FilterParams.
#: vel_bias_sigma_m_s`, `vel_bias_tau_s`): an autopilot reports its estimator's velocity, and PX4
#: SIH's EKF2 was measured 0.18-0.23 m/s off per axis (1 sigma), 1/e after 2-3.5 s
#: (`python -m tests.conformance.run px4`, docs/SITL.md); a little above, as a bound should be.
VEL_BIAS_SIGMA_M_S = 0.3
VEL_BIAS_TAU_S = 3.0

#: Planner stand-in parameters of an obstacle (a stale vehicle or an unidentified track): its
#: own Lloyd motion is capped at this speed, i.e. the planner assumes it stays put.
OBSTACLE_SPEED_M_S = 1e-4
#: An own vehicle whose setpoints stopped is taken to have stopped this many response times of its
#: velocity loop after its autopilot's setpoint-loss failsafe engaged (a first-order follower
#: covers one time constant times its speed while it slows; PX4's Hold brakes within its
#: acceleration limit): the bound of `TrafficIntake._lost_flight_bound_s`.
LOST_STOP_RESPONSES = 3.0
#: The speed margin follows the largest observed speed over this window, s.
SPEED_MARGIN_WINDOW_S = 1.0
#: ORCA's horizon toward a non-cooperative vehicle in response times of the own vehicles'
#: velocity loop (at least `planner.params.DEFAULT_NONCOOPERATIVE_HORIZON_S`).
NONCOOPERATIVE_HORIZON_RESPONSES = 4.0
#: A foreign track reported below this altitude above the origin is on the ground, m.
LANDED_TRACK_ALT_M = 1.0
#: Traffic reports' filter: a transponder's GNSS position, noise measured over the same window.
TRACK_FILTER = FilterParams(
    prior_pos_sigma_m=1.0,
    prior_vel_sigma_m_s=0.5,
    noise_window=20,
    vel_bias_sigma_m_s=VEL_BIAS_SIGMA_M_S,
    vel_bias_tau_s=VEL_BIAS_TAU_S,
)
#: Each own vehicle is asked for a TIMESYNC round trip this often (the link latency), s.
TIMESYNC_PERIOD_S = 1.0
#: Heartbeats (1 Hz) newer than this after a vehicle became active must show it armed in OFFBOARD.
AUTOPILOT_MODE_GRACE_S = 2.5
#: Unsigned datagrams rejected (with signing required) that prove the autopilot does not sign.
UNSIGNED_EVIDENCE = 5
#: Period of the status record in the log (the live view refreshes faster).
STATUS_LOG_PERIOD_S = 5.0
#: Flight events each status carries (the latest; the live views keep their own log).
STATUS_EVENTS = 20
#: Seconds between two refreshes of the coverage cost, the cells and the targets the status shows.
STATUS_PLAN_PERIOD_S = 0.25
#: The automatic margin uses the largest telemetry age seen over this window, so it does not
#: follow the saw-tooth of report ages step by step (a radius that jitters every period slows
#: convergence; a steady upper bound is just as safe).
MARGIN_AGE_WINDOW_S = 3.0
#: Life of a streamed hover setpoint (before OFFBOARD, while rejoining, after a failed step). A
#: hover has zero horizontal velocity already, so its expiry only bounds how long its altitude
#: correction is replayed before the streamer's fresh altitude hold (the same thing) takes over;
#: long, so `setpoints_expired` counts stalled planner steps and not warm-ups.
HOVER_SETPOINT_LIFE_S = 60.0
#: A velocity setpoint lives at least this many control periods: the next step's setpoint comes
#: one period later plus its planning time, and a shorter life would hold a healthy flight.
MIN_SETPOINT_LIFE_PERIODS = 1.5
#: The area edges' horizon in response times of the own vehicles' velocity loop (fitted): a
#: first-order follower told `n . v <= d / h` approaches an edge as `T d'' + d' + d / h = 0`,
#: which does not overshoot for h >= 4 T (`planner.algorithm.AvoidanceParams.boundary_horizon_s`).
EDGE_HORIZON_PER_RESPONSE = 4.0
#: How long the preflight waits for a vehicle's STATUSTEXT after asking why its pre-arm fails, s.
PREARM_REASON_WAIT_S = 1.5
#: The estimator-inconsistency margin (`Margins._inconsistency_margin_m`): the largest
#: inconsistency over this window, s, ...
INCONSISTENCY_MARGIN_WINDOW_S = 3.0
#: ... times this many response times (the error is flown until the correction has taken), ...
INCONSISTENCY_HORIZON_RESPONSES = 2.0
#: ... counted from this size up, m/s (a GNSS position's noise over one second is a few cm/s).
INCONSISTENCY_FLOOR_M_S = 0.2
