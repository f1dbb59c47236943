"""State estimation of observed vehicles: a constant-velocity Kalman filter per vehicle.

Telemetry and traffic reports are noisy (GPS without RTK: 1-2 m), late and sometimes wrong
(an EKF reset, a spoofed or corrupted report). The planner should neither chase the noise nor
jump with a bad sample, and its avoidance margin should cover what is not known. Each vehicle,
own or foreign, gets one `CvFilter`:

- Model: the nearly-constant-velocity (white-noise acceleration) model per axis (two
  horizontal axes, or the altitude alone),
  state ``(p, v)``, process noise ``q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` (Bar-Shalom, Li and
  Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, section 6.2.2).
  Both axes share one covariance (isotropic noise), so a filter is a few 2x2 operations
  (3x3 with the bias below).
- Measurements: position, and velocity where the message carries it (LOCAL_POSITION_NED and
  ADSB_VEHICLE do).
- The reported velocity may be biased (`FilterParams.vel_bias_sigma_m_s` > 0): an autopilot's
  velocity is its own estimator's, and PX4 SIH's EKF2 wanders 0.2 m/s (1 sigma per axis, 1/e
  after 2-3.5 s) from the truth while its GNSS-corrected position stays within centimetres, and
  its velocity loop flies that estimate. The state then carries that error as a first-order
  Gauss-Markov bias ``b`` per axis (Brown and Hwang, *Introduction to Random Signals and Applied
  Kalman Filtering*, 4th ed., 2012, section 2.9), ``z_v = v + b``, observable through the
  positions: the filter's velocity is the one the positions show, not the one reported. Without
  it, a biased velocity made the positions' innovations look like noise, covariance matching
  measured 5.5 m of "noise" from 0.05-m positions, the filter dead-reckoned on the wrong
  velocity, and the planner placed a vehicle 1.3 m from where it was: a contact it did not see.
- Measurement noise is not configured but measured: covariance matching on the innovations
  (Mehra, "Approaches to adaptive filtering", IEEE TAC 17(5), 1972): over a window, the mean
  squared position innovation minus the predicted state variance estimates ``R``; the same
  for velocity. The subtraction is only as good as the process model, and a process noise
  chosen for manoeuvres overstates the predicted variance of a vehicle flying straight, so
  the estimate is kept at no less than half the mean squared innovation (an overstated noise
  only makes the filter smoother and the margin larger). It starts from a conservative prior
  and settles within the window.
- Innovation gating: a sample whose normalised position innovation squared exceeds the
  chi-square gate (99.9 %, one degree of freedom per axis) is rejected and counted (velocity is not
  gated: a commanded stop changes it as fast as the autopilot can); the state keeps
  predicting, its uncertainty grows. After `reset_after` rejections in a row the vehicle really
  is elsewhere (an EKF reset, a teleport in a test) and the filter restarts at the measurement.

`position_sigma_m(t_s)` is the 1-sigma position uncertainty per axis predicted to `t_s`: the
flight adds `k_sigma` of it to the avoidance radius, so the margin grows with noise and with
the age of the last good sample, and shrinks as the filter settles.

The clock is the caller's (seconds, monotonic); no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["CvFilter", "FilterParams", "FilterEstimate"]

#: Chi-square 99.9 % quantiles by degrees of freedom.
CHI2_999 = {1: 10.828, 2: 13.816, 3: 16.266}


@dataclass(frozen=True)
class FilterParams:
    """Tuning of `CvFilter`; the defaults suit multirotors reported at 1-50 Hz."""

    accel_psd_m2_s3: float = 2.0
    """Power spectral density q of the white acceleration, m^2/s^3 (manoeuvres of a few m/s^2)."""
    prior_pos_sigma_m: float = 2.0
    """Position noise assumed until measured (GPS without RTK), m."""
    prior_vel_sigma_m_s: float = 0.5
    """Velocity noise assumed until measured, m/s."""
    min_pos_sigma_m: float = 0.05
    """The measured position noise never goes below this, m (rounding, quantisation)."""
    min_vel_sigma_m_s: float = 0.02
    noise_window: int = 50
    """Innovations in the covariance-matching window."""
    gate_fraction: float = 0.999
    """Probability mass of the innovation gate (only 0.999 is tabulated)."""
    reset_after: int = 5
    """Rejections in a row after which the filter restarts at the measurement."""
    axes: int = 2
    """Independent axes with one shared covariance: 2 (horizontal), 1 (altitude)."""
    vel_bias_sigma_m_s: float = 0.0
    """Stationary 1 sigma (per axis) of the reported velocity's bias, m/s; 0: no bias state."""
    vel_bias_tau_s: float = 3.0
    """Correlation time of that bias, s."""

    def __post_init__(self) -> None:
        positive = (
            self.accel_psd_m2_s3,
            self.prior_pos_sigma_m,
            self.prior_vel_sigma_m_s,
            self.min_pos_sigma_m,
            self.min_vel_sigma_m_s,
            self.vel_bias_tau_s,
        )
        if not all(v > 0.0 and math.isfinite(v) for v in positive):
            raise ValueError("filter noise parameters must be positive and finite")
        if not (self.vel_bias_sigma_m_s >= 0.0 and math.isfinite(self.vel_bias_sigma_m_s)):
            raise ValueError("vel_bias_sigma_m_s must be >= 0 and finite")
        if self.noise_window < 5 or self.reset_after < 1 or self.axes not in CHI2_999:
            raise ValueError("noise_window must be >= 5 and reset_after >= 1")
        if self.gate_fraction != 0.999:
            raise ValueError("only the 99.9 % gate is tabulated")


@dataclass(frozen=True)
class FilterEstimate:
    """The filter's state predicted to one instant."""

    pos_m: NDArray[np.float64]
    """Position (axes,), in the caller's frame, metres."""
    vel_m_s: NDArray[np.float64]
    pos_sigma_m: float
    """1-sigma position uncertainty per axis, metres."""


@dataclass
class CvFilter:
    """Constant-velocity Kalman filter of one vehicle's horizontal motion (see the module doc)."""

    params: FilterParams = field(default_factory=FilterParams)
    t_s: float | None = None
    """Time of the last accepted sample (None before the first)."""
    x: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    """State, one row per axis: (position, velocity[, reported velocity's bias])."""
    P: NDArray[np.float64] = field(default_factory=lambda: np.zeros((2, 2)))
    """Covariance of the state, shared by both axes."""
    accepted: int = 0
    rejected: int = 0
    resets: int = 0
    _rejected_in_row: int = 0
    _pos_innov: deque[float] = field(default_factory=deque)
    _vel_innov: deque[float] = field(default_factory=deque)
    _r_pos: float = 0.0
    _r_vel: float = 0.0
    _dim: int = field(init=False, default=2)
    """State size per axis: 2, or 3 with the reported velocity's bias."""

    def __post_init__(self) -> None:
        self._dim = 3 if self.params.vel_bias_sigma_m_s > 0.0 else 2
        self.x = np.zeros((self.params.axes, self._dim))
        self.P = np.zeros((self._dim, self._dim))
        self._r_pos = self.params.prior_pos_sigma_m**2
        self._r_vel = self.params.prior_vel_sigma_m_s**2

    # --- measurements ------------------------------------------------------------------------
    @property
    def started(self) -> bool:
        return self.t_s is not None

    @property
    def pos_noise_m(self) -> float:
        """Measured position noise (1 sigma per axis), metres."""
        return math.sqrt(self._r_pos)

    @property
    def vel_noise_m_s(self) -> float:
        return math.sqrt(self._r_vel)

    def update(
        self,
        t_s: float,
        pos_m: NDArray[np.float64] | tuple[float, ...] | float,
        vel_m_s: NDArray[np.float64] | tuple[float, ...] | float | None = None,
    ) -> bool:
        """Take one sample measured at `t_s`; False when the gate rejected it (or it is older
        than the last accepted sample)."""
        n = self.params.axes
        z_p = np.asarray(pos_m, dtype=float).reshape(n)
        z_v = None if vel_m_s is None else np.asarray(vel_m_s, dtype=float).reshape(n)
        if not np.all(np.isfinite(z_p)) or (z_v is not None and not np.all(np.isfinite(z_v))):
            self.rejected += 1
            return False
        if self.t_s is None:
            self._start(t_s, z_p, z_v)
            return True
        if t_s < self.t_s:
            return False  # reordered by the link: the filter has moved past it
        x, P = self._predicted(t_s)
        h_pos = [1.0, 0.0, 0.0][: self._dim]
        if z_v is None:
            H = np.array([h_pos])
            R = np.array([[self._r_pos]])
            z = z_p[:, None]
        else:
            H = np.array([h_pos, [0.0, 1.0, 1.0][: self._dim]])  # z_v = v (+ b)
            R = np.diag([self._r_pos, self._r_vel])
            z = np.stack([z_p, z_v], axis=1)
        S = H @ P @ H.T + R
        S_inv = np.linalg.inv(S)
        nu = z - x @ H.T  # (axes, measured)
        # The gate looks at the position only: a velocity may change as fast as the vehicle is
        # commanded (a stop), a position may not jump.
        nis = float(np.sum(nu[:, 0] ** 2) / S[0, 0])
        if nis > CHI2_999[n]:
            self.rejected += 1
            self._rejected_in_row += 1
            if self._rejected_in_row >= self.params.reset_after:
                self.resets += 1
                self._start(t_s, z_p, z_v, keep_noise=True)
                return True
            return False
        self._rejected_in_row = 0
        K = P @ H.T @ S_inv
        self.x = x + nu @ K.T
        self.P = (np.eye(self._dim) - K @ H) @ P
        self.P = 0.5 * (self.P + self.P.T)
        self.t_s = t_s
        self.accepted += 1
        self._match_noise(nu, P, H)
        return True

    def _start(
        self, t_s: float, z_p: NDArray[np.float64], z_v: NDArray[np.float64] | None, *, keep_noise: bool = False
    ) -> None:
        self.t_s = t_s
        columns = [z_p, z_v if z_v is not None else np.zeros_like(z_p)]
        vel_var = self._r_vel if z_v is not None else 25.0  # unknown velocity: +-5 m/s
        if self._dim == 2:
            self.P = np.diag([self._r_pos, vel_var])
        else:
            # v = z_v - b with b unknown (its stationary variance): v and b anti-correlated.
            bias_var = self.params.vel_bias_sigma_m_s**2
            columns.append(np.zeros_like(z_p))
            cross = -bias_var if z_v is not None else 0.0
            self.P = np.array(
                [
                    [self._r_pos, 0.0, 0.0],
                    [0.0, vel_var + (bias_var if z_v is not None else 0.0), cross],
                    [0.0, cross, bias_var],
                ]
            )
        self.x = np.stack(columns, axis=1)
        self._rejected_in_row = 0
        self.accepted += 1
        if not keep_noise:
            self._pos_innov.clear()
            self._vel_innov.clear()

    def _match_noise(self, nu: NDArray[np.float64], P_prior: NDArray[np.float64], H: NDArray[np.float64]) -> None:
        """Covariance matching: R ~ E[nu nu^T] - H P^- H^T, per measured quantity."""
        window = self.params.noise_window
        predicted = np.einsum("ij,jk,ik->i", H, P_prior, H)  # diag(H P^- H^T)
        self._pos_innov.append(float(np.mean(nu[:, 0] ** 2)))
        if len(self._pos_innov) > window:
            self._pos_innov.popleft()
        if len(self._pos_innov) >= window // 2:
            self._r_pos = _matched(self._pos_innov, float(predicted[0]), self.params.min_pos_sigma_m)
        if H.shape[0] == 2:
            self._vel_innov.append(float(np.mean(nu[:, 1] ** 2)))
            if len(self._vel_innov) > window:
                self._vel_innov.popleft()
            if len(self._vel_innov) >= window // 2:
                self._r_vel = _matched(self._vel_innov, float(predicted[1]), self.params.min_vel_sigma_m_s)

    # --- prediction ----------------------------------------------------------------------------
    def _predicted(self, t_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        assert self.t_s is not None
        dt = max(0.0, t_s - self.t_s)
        q = self.params.accel_psd_m2_s3
        if self._dim == 2:
            F = np.array([[1.0, dt], [0.0, 1.0]])
            Q = q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        else:
            phi = math.exp(-dt / self.params.vel_bias_tau_s)
            F = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, phi]])
            Q = np.zeros((3, 3))
            Q[:2, :2] = q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
            Q[2, 2] = self.params.vel_bias_sigma_m_s**2 * (1.0 - phi * phi)
        return self.x @ F.T, F @ self.P @ F.T + Q

    def estimate(self, t_s: float) -> FilterEstimate:
        """The state predicted to `t_s` (no earlier than the last sample); needs a first sample."""
        if self.t_s is None:
            raise RuntimeError("the filter has no sample yet")
        x, P = self._predicted(t_s)
        return FilterEstimate(
            pos_m=x[:, 0].copy(), vel_m_s=x[:, 1].copy(), pos_sigma_m=math.sqrt(max(0.0, float(P[0, 0])))
        )

    def position_sigma_m(self, t_s: float) -> float:
        """1-sigma position uncertainty per axis predicted to `t_s`, metres."""
        return self.estimate(t_s).pos_sigma_m


def _matched(squares: deque[float], predicted_var: float, floor_sigma: float) -> float:
    """Covariance matching with the bias guard described in the module docstring."""
    mean_sq = float(np.mean(squares))
    return max(mean_sq - predicted_var, 0.5 * mean_sq, floor_sigma**2)
