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
    _x: list[list[float]] = field(init=False, repr=False, default_factory=list)
    """The state as Python floats (see `x`): one update costs no array at all."""
    _p: list[list[float]] = field(init=False, repr=False, default_factory=list)
    """The covariance as Python floats (see `P`)."""

    def __post_init__(self) -> None:
        self._dim = 3 if self.params.vel_bias_sigma_m_s > 0.0 else 2
        self._x = [[0.0] * self._dim for _ in range(self.params.axes)]
        self._p = [[0.0] * self._dim for _ in range(self._dim)]
        self._r_pos = self.params.prior_pos_sigma_m**2
        self._r_vel = self.params.prior_vel_sigma_m_s**2

    # --- measurements ------------------------------------------------------------------------
    @property
    def x(self) -> NDArray[np.float64]:
        """State, one row per axis: (position, velocity[, reported velocity's bias]), (axes, dim)."""
        return np.array(self._x)

    @property
    def P(self) -> NDArray[np.float64]:
        """Covariance of the state, shared by the axes, (dim, dim)."""
        return np.array(self._p)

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
        z_p = _floats(pos_m, n)
        z_v = None if vel_m_s is None else _floats(vel_m_s, n)
        if not all(map(math.isfinite, z_p)) or (z_v is not None and not all(map(math.isfinite, z_v))):
            self.rejected += 1
            return False
        if self.t_s is None:
            self._start(t_s, np.array(z_p), None if z_v is None else np.array(z_v))
            return True
        if t_s < self.t_s:
            return False  # reordered by the link: the filter has moved past it
        # In Python floats: a filter is a few 3x3 operations (see the module docstring), where
        # numpy's per-array overhead cost 57 us an update and each traffic report takes one.
        xs, (p00, p01, p02, p11, p12, p22) = self._predicted(t_s)
        # The gate looks at the position only: a velocity may change as fast as the vehicle is
        # commanded (a stop), a position may not jump.
        s00 = p00 + self._r_pos
        nu_pos = [z - x[0] for z, x in zip(z_p, xs)]
        if sum([v * v for v in nu_pos]) / s00 > CHI2_999[n]:
            self.rejected += 1
            self._rejected_in_row += 1
            if self._rejected_in_row >= self.params.reset_after:
                self.resets += 1
                self._start(t_s, np.array(z_p), None if z_v is None else np.array(z_v), keep_noise=True)
                return True
            return False
        self._rejected_in_row = 0
        hp0 = (p00, p01, p02)  # H P: the position's row
        if z_v is None:
            # K = P H^T / S (one measurement per axis)
            gains = [(h / s00, 0.0) for h in hp0]
            hp1 = (0.0, 0.0, 0.0)
            nu_vel = [0.0] * n
        else:
            # The velocity's row: z_v = v (+ b), so H P's second row is P's rows 1 (+ 2).
            hp1 = (p01 + p02, p11 + p12, p12 + p22)
            s01 = p01 + p02
            s11 = hp1[1] + hp1[2] + self._r_vel
            det = s00 * s11 - s01 * s01  # S is positive definite
            i00, i01, i11 = s11 / det, -s01 / det, s00 / det
            gains = [(h0 * i00 + h1 * i01, h0 * i01 + h1 * i11) for h0, h1 in zip(hp0, hp1)]  # P H^T S^-1
            nu_vel = [z - (x[1] + x[2]) for z, x in zip(z_v, xs)]
        dim = self._dim
        self._x = [
            [x[r] + k0 * e0 + k1 * e1 for r, (k0, k1) in enumerate(gains[:dim])]
            for x, e0, e1 in zip(xs, nu_pos, nu_vel)
        ]
        # (I - K H) P, its upper triangle mirrored (it is symmetric)
        pp = [[0.0] * dim for _ in range(dim)]
        prior = ((p00, p01, p02), (p01, p11, p12), (p02, p12, p22))
        for r in range(dim):
            k0, k1 = gains[r]
            for c in range(r, dim):
                pp[r][c] = pp[c][r] = prior[r][c] - (k0 * hp0[c] + k1 * hp1[c])
        self._p = pp
        self.t_s = t_s
        self.accepted += 1
        self._match_noise(nu_pos, nu_vel if z_v is not None else None, p00, hp1[1] + hp1[2])
        return True

    def _start(
        self, t_s: float, z_p: NDArray[np.float64], z_v: NDArray[np.float64] | None, *, keep_noise: bool = False
    ) -> None:
        self.t_s = t_s
        columns = [z_p, z_v if z_v is not None else np.zeros_like(z_p)]
        vel_var = self._r_vel if z_v is not None else 25.0  # unknown velocity: +-5 m/s
        if self._dim == 2:
            P = np.diag([self._r_pos, vel_var])
        else:
            # v = z_v - b with b unknown (its stationary variance): v and b anti-correlated.
            bias_var = self.params.vel_bias_sigma_m_s**2
            columns.append(np.zeros_like(z_p))
            cross = -bias_var if z_v is not None else 0.0
            P = np.array(
                [
                    [self._r_pos, 0.0, 0.0],
                    [0.0, vel_var + (bias_var if z_v is not None else 0.0), cross],
                    [0.0, cross, bias_var],
                ]
            )
        self._x = np.stack(columns, axis=1).tolist()
        self._p = P.tolist()
        self._rejected_in_row = 0
        self.accepted += 1
        if not keep_noise:
            self._pos_innov.clear()
            self._vel_innov.clear()

    def _match_noise(self, nu_pos: list[float], nu_vel: list[float] | None, hph_pos: float, hph_vel: float) -> None:
        """Covariance matching: R ~ E[nu nu^T] - H P^- H^T (`hph_*`, the predicted measurement's
        variance), per measured quantity; `nu_*` the innovations, one per axis."""
        window = self.params.noise_window
        self._pos_innov.append(sum([v * v for v in nu_pos]) / len(nu_pos))
        if len(self._pos_innov) > window:
            self._pos_innov.popleft()
        if len(self._pos_innov) >= window // 2:
            self._r_pos = _matched(self._pos_innov, hph_pos, self.params.min_pos_sigma_m)
        if nu_vel is not None:
            self._vel_innov.append(sum([v * v for v in nu_vel]) / len(nu_vel))
            if len(self._vel_innov) > window:
                self._vel_innov.popleft()
            if len(self._vel_innov) >= window // 2:
                self._r_vel = _matched(self._vel_innov, hph_vel, self.params.min_vel_sigma_m_s)

    # --- prediction ----------------------------------------------------------------------------
    def _predicted(self, t_s: float) -> tuple[list[list[float]], tuple[float, float, float, float, float, float]]:
        """The state predicted to `t_s`: one ``[p, v, b]`` per axis (b = 0 without the bias
        state) and the shared covariance's upper triangle ``(p00, p01, p02, p11, p12, p22)``
        (zeros in row 2 without it, which leaves the two-state filter exactly as it is)."""
        assert self.t_s is not None
        dt = max(0.0, t_s - self.t_s)
        q = self.params.accel_psd_m2_s3
        P = self._p
        if self._dim == 2:
            phi = 1.0
            q22 = 0.0
            (p00, p01), (_, p11) = P
            p02 = p12 = p22 = 0.0
            xs = [[p + dt * v, v, 0.0] for p, v in self._x]
        else:
            phi = math.exp(-dt / self.params.vel_bias_tau_s)
            q22 = self.params.vel_bias_sigma_m_s**2 * (1.0 - phi * phi)
            (p00, p01, p02), (_, p11, p12), (_, _, p22) = P
            xs = [[p + dt * v, v, phi * b] for p, v, b in self._x]
        # F P F^T + Q with F = [[1, dt, 0], [0, 1, 0], [0, 0, phi]] and the white-acceleration Q.
        return xs, (
            p00 + dt * p01 + dt * (p01 + dt * p11) + q * dt**3 / 3.0,
            p01 + dt * p11 + q * dt**2 / 2.0,
            phi * (p02 + dt * p12),
            p11 + q * dt,
            phi * p12,
            phi * phi * p22 + q22,
        )

    def estimate(self, t_s: float) -> FilterEstimate:
        """The state predicted to `t_s` (no earlier than the last sample); needs a first sample."""
        if self.t_s is None:
            raise RuntimeError("the filter has no sample yet")
        xs, cov = self._predicted(t_s)
        return FilterEstimate(
            pos_m=np.array([x[0] for x in xs]),
            vel_m_s=np.array([x[1] for x in xs]),
            pos_sigma_m=math.sqrt(max(0.0, cov[0])),
        )

    def position_sigma_m(self, t_s: float) -> float:
        """1-sigma position uncertainty per axis predicted to `t_s`, metres."""
        return self.estimate(t_s).pos_sigma_m


def _floats(values: NDArray[np.float64] | tuple[float, ...] | float, n: int) -> list[float]:
    """A sample's `n` axes as Python floats (a scalar for one axis, a sequence or an array)."""
    if isinstance(values, (int, float)):
        out = [float(values)]
    elif isinstance(values, tuple):
        out = [float(v) for v in values]  # the traffic intake's (east, north): no array at all
    else:
        out = [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]
    if len(out) != n:
        raise ValueError(f"expected {n} axes, got {len(out)}")
    return out


def _matched(squares: deque[float], predicted_var: float, floor_sigma: float) -> float:
    """Covariance matching with the bias guard described in the module docstring."""
    mean_sq = sum(squares) / len(squares)
    return max(mean_sq - predicted_var, 0.5 * mean_sq, floor_sigma**2)
