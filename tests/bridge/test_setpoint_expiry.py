"""Streamed setpoints expire: the link's decision per period, on a fake clock.

No sockets: a `VehicleLink` that is never opened still decides what its streamer sends
(`setpoint_for_period`) and counts it; `SetpointStreamer.tick` drives several links at chosen
instants. The same over real UDP is in `tests/integration/test_setpoint_expiry_link.py`.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from bridge.mavlink import codecs
from bridge.mavlink.link import VehicleLink
from bridge.mavlink.streamer import SetpointStreamer, hold_setpoint


class FakeClock:
    """Monotonic seconds the test sets."""

    def __init__(self, now_s: float = 100.0) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


def _setpoint(vn: float, ve: float, vd: float) -> codecs.PositionTargetLocalNed:
    return codecs.velocity_setpoint(np.array([vn, ve, vd]), target_system=1)


def _link(clock: FakeClock, name: str = "v1") -> VehicleLink:
    return VehicleLink(name, "udpin:127.0.0.1:9", system_id=1, clock=clock)  # never opened


def test_setpoint_is_sent_until_its_expiry_then_a_hold_keeping_its_vz() -> None:
    clock = FakeClock()
    link = _link(clock)
    link.set_stream_setpoint(_setpoint(1.0, -2.0, 0.3), expires_s=100.2)
    assert link.stream_expires_s == 100.2
    for now_s in (100.0, 100.1, 100.2):  # up to and including the expiry instant
        sent = link.setpoint_for_period(now_s)
        assert (sent.vx, sent.vy, sent.vz) == (1.0, -2.0, 0.3)
    assert link.stats.setpoints_expired == 0
    for k, now_s in enumerate((100.21, 100.3, 103.0), start=1):
        held = link.setpoint_for_period(now_s)
        assert (held.vx, held.vy, held.vz) == (0.0, 0.0, 0.3)
        assert held.type_mask == codecs.velocity_setpoint(np.zeros(3), target_system=1).type_mask
        assert link.stats.setpoints_expired == k


def test_a_new_setpoint_replaces_an_expired_one_at_once() -> None:
    clock = FakeClock()
    link = _link(clock)
    link.set_stream_setpoint(_setpoint(1.0, 0.0, 0.0), expires_s=100.2)
    assert link.setpoint_for_period(100.5).vx == 0.0
    link.set_stream_setpoint(_setpoint(0.0, 2.0, 0.0), expires_s=100.7)
    assert link.setpoint_for_period(100.6).vy == 2.0
    assert link.stats.setpoints_expired == 1


def test_the_callers_hold_is_called_each_expired_period_and_its_horizontal_velocity_zeroed() -> None:
    clock = FakeClock()
    link = _link(clock)
    calls: list[float] = []

    def fresh_hold() -> codecs.PositionTargetLocalNed:
        calls.append(clock())
        return _setpoint(0.5, 0.5, -0.1 * len(calls))  # a hold that (wrongly) still moves

    link.set_stream_setpoint(_setpoint(3.0, 0.0, 0.4), expires_s=100.1, hold=fresh_hold)
    assert link.setpoint_for_period(100.05).vx == 3.0 and calls == []
    first = link.setpoint_for_period(100.15)
    second = link.setpoint_for_period(100.25)
    assert (first.vx, first.vy, first.vz) == (0.0, 0.0, pytest.approx(-0.1))
    assert (second.vx, second.vy, second.vz) == (0.0, 0.0, pytest.approx(-0.2))
    assert len(calls) == 2


def test_a_failing_hold_falls_back_to_the_setpoints_own_vz_and_is_logged_once(caplog) -> None:
    link = _link(FakeClock())

    def broken() -> codecs.PositionTargetLocalNed:
        raise RuntimeError("no altitude yet")

    link.set_stream_setpoint(_setpoint(1.0, 1.0, 0.2), expires_s=100.0, hold=broken)
    with caplog.at_level(logging.ERROR, logger="bridge.mavlink.link"):
        held = [link.setpoint_for_period(100.0 + 0.1 * k) for k in range(1, 4)]
    assert all((h.vx, h.vy, h.vz) == (0.0, 0.0, 0.2) for h in held)
    assert link.stats.setpoints_expired == 3
    assert sum("hold setpoint builder failed" in r.getMessage() for r in caplog.records) == 1


def test_no_expiry_means_never_and_none_stops_the_stream() -> None:
    link = _link(FakeClock())
    link.set_stream_setpoint(_setpoint(0.0, 0.0, 0.1))
    assert link.stream_expires_s == math.inf
    assert link.setpoint_for_period(1e9).vz == 0.1 and link.stats.setpoints_expired == 0
    link.set_stream_setpoint(None)
    assert link.setpoint_for_period(1e9) is None and link.stream_setpoint is None
    with pytest.raises(ValueError, match="NaN"):
        link.set_stream_setpoint(_setpoint(0.0, 0.0, 0.0), expires_s=math.nan)


def test_streamer_ticks_send_each_link_its_setpoint_or_hold_and_count_expired_periods() -> None:
    clock = FakeClock(0.0)
    fresh, stalled, idle = _link(clock, "fresh"), _link(clock, "stalled"), _link(clock, "idle")
    streamer = SetpointStreamer([fresh, stalled, idle], rate_hz=10.0, clock=clock)
    stalled.set_stream_setpoint(_setpoint(2.0, 0.0, 0.0), expires_s=0.2)  # its planner then stalls
    for k in range(30):  # 3 s at 10 Hz
        now_s = 0.1 * k
        fresh.set_stream_setpoint(_setpoint(1.0, 0.0, 0.0), expires_s=now_s + 0.2)  # replaced every period
        streamer.tick(now_s)
    assert streamer.ticks == 30
    assert fresh.stats.setpoints_sent == 30 and fresh.stats.setpoints_expired == 0
    # Ticks at 0.0, 0.1, 0.2 send the setpoint (0.2 is its expiry), the 27 after it a hold.
    assert stalled.stats.setpoints_sent == 30 and stalled.stats.setpoints_expired == 27
    assert idle.stats.setpoints_sent == 0 and idle.stats.setpoints_expired == 0


def test_hold_setpoint_zeroes_only_the_horizontal_velocity() -> None:
    sp = _setpoint(1.5, -0.5, 0.25)
    held = hold_setpoint(sp)
    assert (held.vx, held.vy, held.vz) == (0.0, 0.0, 0.25)
    assert held.type_mask == sp.type_mask and held.coordinate_frame == sp.coordinate_frame


def test_each_new_setpoint_records_its_latency_once_at_its_first_send() -> None:
    clock = FakeClock(100.0)
    link = _link(clock)
    link.set_stream_setpoint(_setpoint(1.0, 0.0, 0.0), expires_s=100.3, telemetry_s=99.96, step_s=100.0)
    clock.now_s = 100.025  # the streamer's thread sends it 25 ms after the step began
    link.setpoint_for_period(100.02)
    link.setpoint_for_period(100.12)  # the same setpoint again: not a new latency
    assert list(link.stream_latency.from_telemetry_s) == pytest.approx([0.065])
    assert list(link.stream_latency.from_step_s) == pytest.approx([0.025])
    # An expired setpoint's hold is not a planned setpoint: nothing is recorded for it.
    link.set_stream_setpoint(_setpoint(2.0, 0.0, 0.0), expires_s=100.15, telemetry_s=100.06, step_s=100.1)
    clock.now_s = 100.2
    link.setpoint_for_period(100.2)
    assert len(link.stream_latency.from_step_s) == 1
    # Unstamped setpoints (holds, tests) count in neither.
    link.set_stream_setpoint(_setpoint(0.0, 0.0, 0.0), expires_s=101.0)
    link.setpoint_for_period(100.3)
    assert len(link.stream_latency.from_telemetry_s) == 1 and len(link.stream_latency.from_step_s) == 1
