"""The speed margin's response-time fit (`bridge.flight.response.LagEstimate`) on a first-order follower:
it finds the time constant through telemetry noise, and keeps the prior without manoeuvres."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.flight.response import LagEstimate


def _fly(time_constant_s: float, *, noise_m_s: float, steps: int = 3000, seed: int = 0) -> LagEstimate:
    rng = np.random.default_rng(seed)
    est = LagEstimate()
    vel = np.zeros(2)
    dt_s = 0.1
    for k in range(steps):
        # Legs and turns, as a planner commands them.
        cmd = np.array([2.0 * np.sin(k * 0.02), 2.0 * np.cos(k * 0.013)]) if (k // 40) % 2 else np.array([2.0, -1.0])
        vel = vel + (cmd - vel) * min(1.0, dt_s / time_constant_s) if time_constant_s > 0 else cmd.copy()
        est.update("v", k * dt_s, vel + rng.normal(0.0, noise_m_s, 2), cmd)
    return est


@pytest.mark.parametrize("time_constant_s", [0.0, 0.7, 1.2])
def test_fit_finds_the_response_time_through_telemetry_noise(time_constant_s: float) -> None:
    fitted = _fly(time_constant_s, noise_m_s=0.05).time_constant_s(prior_s=-1.0)
    assert fitted == pytest.approx(time_constant_s, abs=0.15 + 0.15 * time_constant_s)


def test_fit_keeps_the_prior_while_nothing_manoeuvres() -> None:
    est = LagEstimate()
    for k in range(200):
        est.update("v", k * 0.1, np.zeros(2), np.zeros(2))
    assert est.time_constant_s(prior_s=0.7) == 0.7
