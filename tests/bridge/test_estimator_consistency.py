"""An own vehicle's estimator consistency (`OwnVehicle.velocity_inconsistency_m_s`): the gap between
the velocity its autopilot reports and the motion of the positions it reports, which the flight
adds to the own swarm's margin (`Margins._inconsistency_margin_m`). PX4 SIH's EKF2 was seen
reporting 0.35 m/s while its GNSS-corrected positions moved at 1.15 m/s; the vehicle flew that
far off its setpoint and touched another."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.flight.state import OwnVehicle


def _vehicle(
    moving_m_s: float, reported_m_s: float, *, seconds: float = 3.0, noise_m: float = 0.0, seed: int = 0
) -> OwnVehicle:
    rng = np.random.default_rng(seed)
    own = OwnVehicle.__new__(OwnVehicle)  # only its telemetry samples matter here
    own.samples = OwnVehicle.__dataclass_fields__["samples"].default_factory()
    for k in range(int(seconds * 10) + 1):
        t = 0.1 * k
        pos = np.array([moving_m_s * t, 2.0]) + rng.normal(0.0, noise_m, 2)
        own.samples.append((t, pos, np.array([reported_m_s, 0.0])))
    return own


def test_a_velocity_estimate_behind_its_positions_is_measured() -> None:
    assert _vehicle(1.15, 0.35).velocity_inconsistency_m_s() == pytest.approx(0.80, abs=1e-9)


def test_a_consistent_estimator_measures_about_nothing_even_with_gnss_noise() -> None:
    assert _vehicle(1.0, 1.0).velocity_inconsistency_m_s() == pytest.approx(0.0, abs=1e-12)
    noisy = max(_vehicle(1.0, 1.0, noise_m=0.05, seed=s).velocity_inconsistency_m_s() for s in range(20))
    assert noisy < 0.2  # INCONSISTENCY_FLOOR_M_S: GNSS noise never makes a margin


def test_too_few_samples_measure_nothing() -> None:
    assert _vehicle(1.15, 0.35, seconds=0.3).velocity_inconsistency_m_s() == 0.0


def test_the_position_noise_comes_from_the_positions_alone() -> None:
    # White noise on the positions is measured whatever the velocity reports say...
    for noise_m in (0.05, 1.0):
        for moving, reported in ((1.0, 1.0), (1.15, 0.35)):
            measured = np.mean(
                [_vehicle(moving, reported, noise_m=noise_m, seed=s).position_noise_m() for s in range(10)]
            )
            assert measured == pytest.approx(noise_m, rel=0.15), (noise_m, moving, reported)
    # ...and an estimate in error is not noise: it leaves the inconsistency beyond the noise floor.
    clean = _vehicle(1.15, 0.35)
    assert clean.position_noise_m() == pytest.approx(0.0, abs=1e-9)
    assert clean.velocity_error_enu_m_s() == pytest.approx([-0.80, 0.0], abs=1e-9)


def test_the_position_noise_needs_three_samples() -> None:
    assert _vehicle(1.0, 1.0, seconds=0.1).position_noise_m() == 0.0


def test_gnss_noise_alone_is_not_an_estimator_error_and_a_biased_estimate_is() -> None:
    # 1 m of white position noise: 200 one-second windows, none counted (at 3 sigma, ~1 % were).
    assert max(_vehicle(1.0, 1.0, noise_m=1.0, seed=s).estimator_error_m_s() for s in range(200)) == 0.0
    # PX4 SIH's EKF2 case: 0.8 m/s off with 5 cm of noise counts nearly whole.
    assert _vehicle(1.15, 0.35, noise_m=0.05).estimator_error_m_s() == pytest.approx(0.8, abs=0.35)
