"""The velocity-estimate error (`Faults.vel_estimate_error_m_s`): the vehicle's velocity loop flies
its estimate, as PX4's flies its EKF2's, so the truth misses the setpoint by the error while the
reported velocity tracks it. Driven tick by tick on a `SimVehicle` (no sockets)."""

from __future__ import annotations

import numpy as np
import pytest

from sitl import px4
from sitl.geodesy import GeodeticPoint
from sitl.kinematics import Behaviour, Command, VehicleState
from sitl.manifest import Faults, VehicleConfig
from sitl.vehicle import SimVehicle

DT_S = 0.02


def _fly(faults: Faults, duration_s: float, *, seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truth and reported horizontal velocity (and truth position) of a vehicle flying 1 m/s north."""
    config = VehicleConfig(name="v", system_id=1, port=14540, home=GeodeticPoint(52.0, 13.0, 40.0), faults=faults)
    v = SimVehicle(config, rng=np.random.default_rng(seed), telemetry_rate_hz=10.0)
    v.state = VehicleState(pos_ned_m=(0.0, 0.0, -10.0), landed=False)
    v.armed, v.mode = True, px4.OFFBOARD
    v.setpoint = Command(Behaviour.VELOCITY, vel_ned_m_s=(1.0, 0.0, 0.0))
    truth, reported, pos = [], [], []
    for k in range(int(duration_s / DT_S)):
        now_s = k * DT_S
        v.sp_last_s = now_s  # a setpoint stream: no offboard loss
        v.physics(now_s, DT_S)
        truth.append(v.truth().vel_ned_m_s[:2])
        reported.append(v.reported_vel_ned_m_s()[:2])
        pos.append(v.truth().pos_ned_m[:2])
    return np.array(truth), np.array(reported), np.array(pos)


def test_without_the_error_the_reported_velocity_is_the_truth() -> None:
    truth, reported, _ = _fly(Faults(), 10.0)
    assert np.array_equal(truth, reported)


def test_the_truth_misses_the_setpoint_by_the_error_and_the_estimate_tracks_it() -> None:
    sigma_m_s, tau_s = 0.3, 2.0
    truth, reported, pos = _fly(Faults(vel_estimate_error_m_s=sigma_m_s, vel_estimate_tau_s=tau_s), 400.0)
    settled = slice(int(20.0 / DT_S), None)  # past the step's rise
    error = reported[settled] - truth[settled]
    # The estimate is what the loop holds at the setpoint; the truth is off by the error.
    assert np.abs(reported[settled] - (1.0, 0.0)).mean() < 0.1
    assert error.std(axis=0) == pytest.approx([sigma_m_s, sigma_m_s], rel=0.25)
    assert np.abs(error.mean(axis=0)).max() < 0.15
    # First-order Gauss-Markov: correlation exp(-1) one correlation time apart.
    lag = int(tau_s / DT_S)
    e = error[:, 0] - error[:, 0].mean()
    rho = float(np.dot(e[:-lag], e[lag:]) / np.dot(e, e))
    assert rho == pytest.approx(np.exp(-1.0), abs=0.15)
    # The positions move with the truth, not with the estimate: integrate and compare.
    drift_m = np.cumsum(truth[:, 0]) * DT_S
    assert pos[-1, 0] == pytest.approx(drift_m[-1], abs=0.5)


def test_on_the_ground_the_estimate_has_no_error() -> None:
    config = VehicleConfig(
        name="v",
        system_id=1,
        port=14540,
        home=GeodeticPoint(52.0, 13.0, 40.0),
        faults=Faults(vel_estimate_error_m_s=0.5),
    )
    v = SimVehicle(config, rng=np.random.default_rng(0), telemetry_rate_hz=10.0)
    for k in range(200):
        v.physics(k * DT_S, DT_S)
    assert v.truth().landed and v.reported_vel_ned_m_s() == (0.0, 0.0, 0.0)
    assert v.truth().pos_ned_m == (0.0, 0.0, 0.0)  # it does not slide
