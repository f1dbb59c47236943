"""Setpoint expiry on real UDP (127.0.0.1) with a scripted peer: what the vehicle receives.

The streamer runs at 20 Hz on the real clock; a setpoint given a 0.5 s life reaches the peer
with its velocity until then and as a hold (zero horizontal velocity, its vertical velocity
kept) afterwards, never as the old velocity, and the stream itself never stops.
"""

from __future__ import annotations

import time

import numpy as np

from bridge.mavlink import codecs
from bridge.mavlink.streamer import SetpointStreamer
from tests.integration.test_fly_link import link_and_vehicle  # noqa: F401 - the fixture


def test_peer_receives_the_velocity_until_expiry_then_a_hold_at_the_stream_rate(link_and_vehicle) -> None:  # noqa: F811
    link, vehicle = link_and_vehicle
    streamer = SetpointStreamer([link], rate_hz=20.0)
    set_s = time.monotonic()
    link.set_stream_setpoint(
        codecs.velocity_setpoint(np.array([1.0, -1.0, 0.25]), target_system=1), expires_s=set_s + 0.5
    )
    streamer.start()
    try:
        time.sleep(1.5)
    finally:
        streamer.stop()
    time.sleep(0.3)  # the last datagrams reach the peer's reader
    setpoints = [m for m in vehicle.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    moving = [m for m in setpoints if (m.vx, m.vy) == (1.0, -1.0)]
    held = [m for m in setpoints if (m.vx, m.vy) == (0.0, 0.0)]
    assert len(moving) + len(held) == len(setpoints)  # nothing else was ever sent
    assert 20 <= len(setpoints) <= 32  # the stream went on at ~20 Hz through the expiry
    assert 6 <= len(moving) <= 12  # ~0.5 s of the velocity
    assert len(held) >= 14 and all(abs(m.vz - 0.25) < 1e-6 for m in held)
    first_hold = setpoints.index(held[0])
    assert all(m in held for m in setpoints[first_hold:])  # once expired, never the old velocity again
    assert link.stats.setpoints_expired == len(held)
    # The hold's time stamps carry on: PX4 sees a live stream, not a replayed frame.
    assert held[-1].time_boot_ms > moving[-1].time_boot_ms


def test_a_kick_sends_the_new_setpoint_at_once_and_the_timer_only_fills_a_missing_step(link_and_vehicle) -> None:  # noqa: F811
    """A new step's setpoints go out when it kicks the streamer, not up to a period later; the
    timer's next send comes 1.5 periods after a kick, so a steady step rate is sent once."""
    link, vehicle = link_and_vehicle
    streamer = SetpointStreamer([link], rate_hz=2.0)  # a 0.5 s period, so the wait is visible

    def velocities() -> list[float]:
        return [m.vx for m in vehicle.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]

    link.set_stream_setpoint(codecs.velocity_setpoint(np.array([1.0, 0.0, 0.0]), target_system=1))
    streamer.start()
    arrivals: list[tuple[float, int]] = []
    try:
        time.sleep(0.15)  # after the first period's send, 0.35 s before the timer's next
        step_s = time.monotonic()
        link.set_stream_setpoint(codecs.velocity_setpoint(np.array([3.0, 0.0, 0.0]), target_system=1), step_s=step_s)
        streamer.kick()
        while time.monotonic() - step_s < 1.0:
            arrivals.append((time.monotonic() - step_s, len(velocities())))
            time.sleep(0.005)
    finally:
        streamer.stop()
    first_new_s = next(t for t, n in arrivals if n >= 2 and velocities()[1] == 3.0)
    assert first_new_s < 0.1  # without the kick: 0.35 s
    assert velocities()[:2] == [1.0, 3.0]
    assert link.stream_latency.from_step_s[0] < 0.1
    assert streamer.kicks >= 1
    # Nothing more until 1.5 periods (0.75 s) after the kick, then the timer sends again.
    assert max(n for t, n in arrivals if t < 0.6) == 2
    assert arrivals[-1][1] >= 3
