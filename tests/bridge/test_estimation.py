"""The constant-velocity Kalman filter of observed vehicles, on simulated tracks."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.flight.estimation import CvFilter, FilterParams

RATE_HZ = 10.0


def _track(seconds: float, *, pos_sigma_m: float, vel_sigma_m_s: float, seed: int = 1, turn_at_s: float | None = None):
    """Truth and noisy samples of a vehicle at 2 m/s east, turning north at `turn_at_s`."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / RATE_HZ)
    vel = np.tile([2.0, 0.0], (t.size, 1))
    if turn_at_s is not None:
        vel[t >= turn_at_s] = [0.0, 2.0]
    pos = np.cumsum(vel, axis=0) / RATE_HZ
    return (t, pos, vel, pos + rng.normal(0.0, pos_sigma_m, pos.shape), vel + rng.normal(0.0, vel_sigma_m_s, vel.shape))


def test_filter_measures_the_noise_and_beats_the_raw_position() -> None:
    t, pos, vel, z_p, z_v = _track(40.0, pos_sigma_m=1.0, vel_sigma_m_s=0.1)
    kf = CvFilter()
    errors, nees = [], []
    for k in range(t.size):
        kf.update(t[k], z_p[k], z_v[k])
        if t[k] > 10.0:
            est = kf.estimate(t[k])
            err = est.pos_m - pos[k]
            errors.append(err)
            nees.append(float(err @ err) / (2 * est.pos_sigma_m**2))
    assert kf.rejected <= 3 and kf.resets == 0  # a 99.9 % gate refuses about 1 in 1000 honest samples
    errors = np.array(errors)
    raw_rms = 1.0
    rms = float(np.sqrt(np.mean(errors**2)))
    assert rms < 0.35 * raw_rms, rms  # a 1 m noise is smoothed to a third or less
    assert kf.pos_noise_m == pytest.approx(1.0, rel=0.25)  # measured, not configured
    assert kf.vel_noise_m_s == pytest.approx(0.1, rel=0.5)
    # The uncertainty it reports is honest: normalised error squared near 1 on average.
    assert 0.3 < float(np.mean(nees)) < 3.0, np.mean(nees)


def test_position_only_samples_give_the_velocity_too() -> None:
    t, _, vel, z_p, _ = _track(20.0, pos_sigma_m=0.3, vel_sigma_m_s=0.0)
    kf = CvFilter()
    for k in range(t.size):
        kf.update(t[k], z_p[k])
    assert np.allclose(kf.estimate(t[-1]).vel_m_s, vel[-1], atol=0.5)


def test_a_jump_is_gated_and_a_real_displacement_restarts_the_filter() -> None:
    t, pos, vel, z_p, z_v = _track(20.0, pos_sigma_m=0.2, vel_sigma_m_s=0.05)
    kf = CvFilter()
    for k in range(100):
        kf.update(t[k], z_p[k], z_v[k])
    # One sample 30 m off (a corrupted report): refused, the estimate stays on the truth.
    assert not kf.update(t[100], z_p[100] + [30.0, 0.0], z_v[100])
    assert kf.rejected == 1
    assert np.linalg.norm(kf.estimate(t[100]).pos_m - pos[100]) < 0.5
    assert kf.update(t[101], z_p[101], z_v[101])
    # The vehicle really is 30 m away from now on (an EKF reset): after `reset_after` rejected
    # samples in a row the filter restarts there.
    n = FilterParams().reset_after
    results = [kf.update(t[k], z_p[k] + [30.0, 0.0], z_v[k]) for k in range(102, 102 + n)]
    assert results == [False] * (n - 1) + [True]
    assert kf.resets == 1
    assert np.linalg.norm(kf.estimate(t[101 + n]).pos_m - (pos[101 + n] + [30.0, 0.0])) < 1.0


def test_a_turn_is_followed_not_gated() -> None:
    t, pos, _, z_p, z_v = _track(30.0, pos_sigma_m=0.5, vel_sigma_m_s=0.1, turn_at_s=15.0)
    kf = CvFilter()
    for k in range(t.size):
        kf.update(t[k], z_p[k], z_v[k])
    assert kf.resets == 0 and kf.rejected <= 2
    assert np.linalg.norm(kf.estimate(t[-1]).pos_m - pos[-1]) < 1.0


def test_uncertainty_grows_with_the_age_of_the_last_sample() -> None:
    t, _, _, z_p, z_v = _track(10.0, pos_sigma_m=0.5, vel_sigma_m_s=0.1)
    kf = CvFilter()
    for k in range(t.size):
        kf.update(t[k], z_p[k], z_v[k])
    sigmas = [kf.position_sigma_m(t[-1] + age) for age in (0.0, 0.5, 1.0, 3.0)]
    assert sigmas == sorted(sigmas) and sigmas[-1] > 2 * sigmas[0]


def test_reordered_and_non_finite_samples_are_ignored() -> None:
    kf = CvFilter()
    assert kf.update(1.0, (0.0, 0.0), (1.0, 0.0))
    assert kf.update(1.1, (0.1, 0.0), (1.0, 0.0))
    before = kf.estimate(1.1)
    assert not kf.update(1.05, (5.0, 5.0), (0.0, 0.0))
    assert not kf.update(1.2, (float("nan"), 0.0), (1.0, 0.0))
    assert np.array_equal(kf.estimate(1.1).pos_m, before.pos_m)
    with pytest.raises(RuntimeError):
        CvFilter().estimate(0.0)
    with pytest.raises(ValueError):
        FilterParams(accel_psd_m2_s3=0.0)


def _biased_track(seconds: float, *, bias_sigma_m_s: float, tau_s: float, pos_sigma_m: float, seed: int):
    """A vehicle that flies east and back at up to 1 m/s whose reported velocity carries a
    Gauss-Markov bias (PX4 SIH's EKF2: its GNSS-corrected position right, its velocity off by
    tenths)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / RATE_HZ
    t = np.arange(0.0, seconds, dt)
    vel = np.zeros((t.size, 2))
    vel[:, 0] = np.cos(2.0 * np.pi * t / 16.0)
    pos = np.cumsum(vel, axis=0) * dt
    phi = np.exp(-dt / tau_s)
    bias = np.zeros((t.size, 2))
    for k in range(1, t.size):
        bias[k] = phi * bias[k - 1] + rng.normal(0.0, bias_sigma_m_s * np.sqrt(1 - phi * phi), 2)
    return t, pos, vel, pos + rng.normal(0.0, pos_sigma_m, pos.shape), vel + bias


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_biased_reported_velocity_does_not_move_the_position_estimate(seed: int) -> None:
    # sitl/'s PX4-like estimate error (sigma 0.25 m/s, tau 2.5 s) with 5-cm positions. Without
    # the bias state the filter took the positions' innovations for noise and dead-reckoned on
    # the reported velocity: the planner then saw a pair 1 m apart that was in contact.
    t, pos, vel, z_p, z_v = _biased_track(60.0, bias_sigma_m_s=0.25, tau_s=2.5, pos_sigma_m=0.05, seed=seed)
    errors = {}
    for name, params in (
        ("plain", FilterParams(prior_pos_sigma_m=0.5, prior_vel_sigma_m_s=0.3, noise_window=20)),
        (
            "bias",
            FilterParams(
                prior_pos_sigma_m=0.5,
                prior_vel_sigma_m_s=0.3,
                noise_window=20,
                vel_bias_sigma_m_s=0.3,
                vel_bias_tau_s=3.0,
            ),
        ),
    ):
        kf = CvFilter(params)
        pos_err, vel_err = [], []
        for k in range(t.size):
            kf.update(t[k], z_p[k], z_v[k])
            if t[k] > 10.0:
                est = kf.estimate(t[k] + 0.1)  # predicted one control period ahead, as flown
                pos_err.append(np.linalg.norm(est.pos_m - (pos[k] + 0.1 * vel[k])))
                vel_err.append(np.linalg.norm(est.vel_m_s - vel[k]))
        errors[name] = (max(pos_err), float(np.sqrt(np.mean(np.square(vel_err)))), kf.pos_noise_m)
    bias_pos, bias_vel, bias_noise = errors["bias"]
    plain_pos, plain_vel, _ = errors["plain"]
    assert bias_pos < 0.25, errors  # within a few position-noise sigmas of the truth
    assert bias_noise < 0.15, errors  # the positions' noise is measured as what it is
    assert bias_vel < 0.6 * plain_vel, errors  # the velocity the positions show, not the one reported
    assert plain_pos > 2.0 * bias_pos, errors  # the failure the bias state exists for


def test_the_bias_state_costs_little_on_an_unbiased_noisy_track() -> None:
    # 1 m of GNSS noise, an honest velocity: with the bias state the filter leans more on the
    # positions, so it smooths less (0.26 m against 0.12 m here), still to a third of the noise.
    t, pos, vel, z_p, z_v = _track(40.0, pos_sigma_m=1.0, vel_sigma_m_s=0.1, turn_at_s=20.0)
    rms = {}
    for name, sigma in (("plain", 0.0), ("bias", 0.3)):
        kf = CvFilter(FilterParams(vel_bias_sigma_m_s=sigma))
        err = []
        for k in range(t.size):
            kf.update(t[k], z_p[k], z_v[k])
            if t[k] > 10.0:
                err.append(kf.estimate(t[k]).pos_m - pos[k])
        rms[name] = float(np.sqrt(np.mean(np.square(err))))
    assert rms["bias"] < 0.35 and rms["plain"] < rms["bias"], rms
