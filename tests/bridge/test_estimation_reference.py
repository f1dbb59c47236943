"""`CvFilter` (Python floats) against its numpy form, the reference: the same state, covariance,
measured noise and gate decisions within 1e-9 on long random sequences, for every form the
flight uses (two axes with the velocity-bias state, two without, one axis; with and without a
velocity), with jumps that the gate refuses and that reset the filter.

The reference is the filter as it was written before it moved to floats (numpy's per-array
overhead cost 57 us an update, and every traffic report takes one): the matrices of the module
docstring, literally.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from bridge.flight.constants import TRACK_FILTER
from bridge.flight.estimation import CHI2_999, CvFilter, FilterParams


class ReferenceFilter:
    """The numpy form of `CvFilter.update` (test oracle only)."""

    def __init__(self, params: FilterParams) -> None:
        self.params = params
        self.dim = 3 if params.vel_bias_sigma_m_s > 0.0 else 2
        self.t_s: float | None = None
        self.x = np.zeros((params.axes, self.dim))
        self.P = np.zeros((self.dim, self.dim))
        self.r_pos = params.prior_pos_sigma_m**2
        self.r_vel = params.prior_vel_sigma_m_s**2
        self.in_row = 0
        self.pos_innov: deque[float] = deque()
        self.vel_innov: deque[float] = deque()

    def update(self, t_s: float, pos_m: tuple[float, ...], vel_m_s: tuple[float, ...] | None) -> bool:
        n = self.params.axes
        z_p = np.asarray(pos_m, dtype=float).reshape(n)
        z_v = None if vel_m_s is None else np.asarray(vel_m_s, dtype=float).reshape(n)
        if self.t_s is None:
            self.start(t_s, z_p, z_v)
            return True
        if t_s < self.t_s:
            return False
        x, P = self.predicted(t_s)
        h_pos = [1.0, 0.0, 0.0][: self.dim]
        if z_v is None:
            H, R, z = np.array([h_pos]), np.array([[self.r_pos]]), z_p[:, None]
        else:
            H = np.array([h_pos, [0.0, 1.0, 1.0][: self.dim]])
            R, z = np.diag([self.r_pos, self.r_vel]), np.stack([z_p, z_v], axis=1)
        S = H @ P @ H.T + R
        nu = z - x @ H.T
        if float(np.sum(nu[:, 0] ** 2) / S[0, 0]) > CHI2_999[n]:
            self.in_row += 1
            if self.in_row >= self.params.reset_after:
                self.start(t_s, z_p, z_v, keep_noise=True)
                return True
            return False
        self.in_row = 0
        K = P @ H.T @ np.linalg.inv(S)
        self.x = x + nu @ K.T
        self.P = (np.eye(self.dim) - K @ H) @ P
        self.P = 0.5 * (self.P + self.P.T)
        self.t_s = t_s
        predicted = np.einsum("ij,jk,ik->i", H, P, H)
        self.match(
            self.pos_innov, float(np.mean(nu[:, 0] ** 2)), float(predicted[0]), "r_pos", self.params.min_pos_sigma_m
        )
        if H.shape[0] == 2:
            self.match(
                self.vel_innov,
                float(np.mean(nu[:, 1] ** 2)),
                float(predicted[1]),
                "r_vel",
                self.params.min_vel_sigma_m_s,
            )
        return True

    def match(self, window: deque[float], square: float, predicted: float, name: str, floor: float) -> None:
        window.append(square)
        if len(window) > self.params.noise_window:
            window.popleft()
        if len(window) >= self.params.noise_window // 2:
            mean_sq = float(np.mean(window))
            setattr(self, name, max(mean_sq - predicted, 0.5 * mean_sq, floor**2))

    def start(self, t_s: float, z_p: np.ndarray, z_v: np.ndarray | None, *, keep_noise: bool = False) -> None:
        self.t_s = t_s
        columns = [z_p, z_v if z_v is not None else np.zeros_like(z_p)]
        vel_var = self.r_vel if z_v is not None else 25.0
        if self.dim == 2:
            self.P = np.diag([self.r_pos, vel_var])
        else:
            bias_var = self.params.vel_bias_sigma_m_s**2
            columns.append(np.zeros_like(z_p))
            cross = -bias_var if z_v is not None else 0.0
            self.P = np.array(
                [
                    [self.r_pos, 0.0, 0.0],
                    [0.0, vel_var + (bias_var if z_v is not None else 0.0), cross],
                    [0.0, cross, bias_var],
                ]
            )
        self.x = np.stack(columns, axis=1)
        self.in_row = 0
        if not keep_noise:
            self.pos_innov.clear()
            self.vel_innov.clear()

    def predicted(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        assert self.t_s is not None
        dt = max(0.0, t_s - self.t_s)
        q = self.params.accel_psd_m2_s3
        if self.dim == 2:
            F = np.array([[1.0, dt], [0.0, 1.0]])
            Q = q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        else:
            phi = math.exp(-dt / self.params.vel_bias_tau_s)
            F = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, phi]])
            Q = np.zeros((3, 3))
            Q[:2, :2] = q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
            Q[2, 2] = self.params.vel_bias_sigma_m_s**2 * (1.0 - phi * phi)
        return self.x @ F.T, F @ self.P @ F.T + Q


@pytest.mark.parametrize(
    "params",
    [TRACK_FILTER, FilterParams(), FilterParams(axes=1), FilterParams(axes=1, vel_bias_sigma_m_s=0.2)],
    ids=["traffic", "plain", "altitude", "altitude-bias"],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_float_filter_matches_its_numpy_reference(params: FilterParams, seed: int) -> None:
    rng = np.random.default_rng(seed)
    fast, ref = CvFilter(params), ReferenceFilter(params)
    n = params.axes
    t_s = 100.0
    for k in range(2000):
        t_s += float(rng.choice([0.0, rng.uniform(0.001, 0.1), rng.uniform(0.1, 1.5)]))
        # 40 m away for 3 samples (refused), or for 7 (refused, then a reset and back)
        jump = 40.0 if 150 <= k % 300 < (153 if k % 600 < 300 else 157) else 0.0
        pos = tuple(float(v) for v in rng.normal(0.0, rng.choice([0.05, 1.0]), n) + 0.7 * t_s + jump)
        vel = tuple(float(v) for v in rng.normal(0.7, 0.2, n)) if k % 4 else None
        taken = fast.update(t_s, pos if n > 1 else pos[0], vel if vel is None or n > 1 else vel[0])
        assert taken == ref.update(t_s, pos, vel), k
        scale = 1.0 + float(np.max(np.abs(ref.x)))
        assert np.allclose(fast.x, ref.x, rtol=0.0, atol=1e-9 * scale), k
        assert np.allclose(fast.P, ref.P, rtol=1e-9, atol=1e-12), k
        assert fast.pos_noise_m == pytest.approx(math.sqrt(ref.r_pos), rel=1e-9)
        assert fast.vel_noise_m_s == pytest.approx(math.sqrt(ref.r_vel), rel=1e-9)
        if k % 97 == 0:
            x, P = ref.predicted(t_s + 0.3)
            est = fast.estimate(t_s + 0.3)
            assert np.allclose(est.pos_m, x[:, 0], rtol=0.0, atol=1e-9 * scale)
            assert np.allclose(est.vel_m_s, x[:, 1], rtol=0.0, atol=1e-9 * scale)
            assert est.pos_sigma_m == pytest.approx(math.sqrt(P[0, 0]), rel=1e-9)
    assert fast.resets > 0 and fast.rejected > 0  # the sequences exercised the gate and the reset
