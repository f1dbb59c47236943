"""Each fault knob, measured at a receiving socket: loss in each direction, latency, position noise,
link cut, silence, reboot."""

from __future__ import annotations

import statistics
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.manifest import Faults
from sitl.vehicle import REBOOT_DURATION_S
from tests.sitl.conftest import wait_until

#: Fast telemetry gives enough samples in a short test (messages per second per stream).
FAST_TELEMETRY_HZ = 50.0


def _seq_span(seqs: list[int]) -> int:
    """Messages the sender encoded from the first to the last received seq (mod 256 counter)."""
    span = 1
    for a, b in zip(seqs, seqs[1:]):
        span += (b - a) % 256
    return span


def test_loss_out_observed_at_the_client_matches_the_setting(sim_factory) -> None:
    sim, (c,) = sim_factory(faults=Faults(loss_out=0.3), telemetry_rate_hz=FAST_TELEMETRY_HZ)
    got = c.pump(2.5)
    seqs = [m.get_seq() for _, m in got]
    sent = _seq_span(seqs)
    observed = 1.0 - len(seqs) / sent
    assert sent > 300
    assert observed == pytest.approx(0.3, abs=0.08), (observed, sent)
    counters = sim.link(1).counters
    assert counters.msgs_dropped_out / counters.msgs_out == pytest.approx(0.3, abs=0.08)


def test_loss_in_observed_by_ping_replies_matches_the_setting(sim_factory) -> None:
    sim, (c,) = sim_factory(faults=Faults(loss_in=0.4))
    n = 300
    for i in range(n):
        c.send(mavlink2.MAVLink_ping_message(i, i, 0, 0))
        if i % 20 == 0:
            c.pump(0.01)
    replies = set()
    got = [m for _, m in c.received] + [m for _, m in c.pump(1.0)]
    for m in got:
        if m.get_type() == "PING" and m.target_system == 255:
            replies.add(m.seq)
    observed = 1.0 - len(replies) / n
    assert observed == pytest.approx(0.4, abs=0.09), observed


def _one_way_delays_s(sim, got) -> list[float]:
    return [
        t_rx - (sim.start_monotonic_s + m.time_boot_ms / 1000.0)
        for t_rx, m in got
        if m.get_type() == "LOCAL_POSITION_NED"
    ]


def test_latency_adds_to_one_way_delay_and_round_trip(sim_factory) -> None:
    latency = 0.2
    sim, (c,) = sim_factory(faults=Faults(latency_s=latency))
    delays = _one_way_delays_s(sim, c.pump(1.5))
    assert len(delays) >= 8
    # Telemetry is stamped at its physics tick, then queued for latency_s: delay >= latency.
    assert statistics.median(delays) == pytest.approx(latency, abs=0.03), delays
    assert min(delays) >= latency - 0.005
    # Round trip of a command: latency in, up to one tick, latency out.
    t0 = time.monotonic()
    ack = c.arm()
    rtt = time.monotonic() - t0
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert 2 * latency <= rtt <= 2 * latency + 0.1, rtt


def test_no_latency_baseline_is_small(sim_factory) -> None:
    sim, (c,) = sim_factory()
    delays = _one_way_delays_s(sim, c.pump(1.0))
    assert statistics.median(delays) < 0.03


def test_position_noise_std_observed_matches_the_setting(sim_factory) -> None:
    sigma = 0.5
    sim, (c,) = sim_factory(faults=Faults(pos_noise_m=sigma), telemetry_rate_hz=FAST_TELEMETRY_HZ)
    got = c.pump(2.0)
    lpn = [m for _, m in got if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(lpn) > 60
    truth = sim.truth(1).pos_ned_m
    assert truth == (0.0, 0.0, 0.0)  # on the ground: every deviation is noise
    pooled = []
    for axis in ("x", "y", "z"):
        values = [getattr(m, axis) for m in lpn]
        pooled.extend(values)
        # ~100 samples per axis: the std estimate has ~7% relative spread; 30% is > 4 sigma.
        assert statistics.pstdev(values) == pytest.approx(sigma, rel=0.3), axis
        assert abs(statistics.fmean(values)) < 4 * sigma / len(values) ** 0.5
    # All axes together (~300 samples, ~4% spread): within 15%.
    assert statistics.pstdev(pooled) == pytest.approx(sigma, rel=0.15)
    # GLOBAL_POSITION_INT carries the same noisy estimate as LOCAL_POSITION_NED of the same tick.
    by_time = {m.time_boot_ms: m for m in lpn}
    gpis = [m for _, m in got if m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms in by_time]
    assert gpis
    for g in gpis[:10]:
        assert g.relative_alt / 1000.0 == pytest.approx(-by_time[g.time_boot_ms].z, abs=0.002)


def test_link_cut_silences_both_directions_then_restores(sim_factory) -> None:
    sim, (c,) = sim_factory(faults=Faults(link_cut_at_s=0.6, link_cut_for_s=1.0))
    assert c.pump(0.5)
    assert wait_until(lambda: sim.truth(1).time_s > 0.65, 1.0)
    c.pump(0.05)  # flush what was in flight
    assert c.pump(0.3) == []
    assert c.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout_s=0.3) is None
    assert not sim.truth(1).armed  # inbound was cut too
    assert wait_until(lambda: sim.truth(1).time_s > 1.65, 2.0)
    assert c.wait_for("HEARTBEAT", 1.5) is not None
    assert c.arm().result == mavlink2.MAV_RESULT_ACCEPTED


def test_silent_vehicle_sends_nothing_but_still_obeys(sim_factory) -> None:
    sim, (c,) = sim_factory(faults=Faults(silent_at_s=0.8))
    assert c.pump(0.7)
    assert wait_until(lambda: sim.truth(1).time_s > 0.85, 1.0)
    c.pump(0.05)
    c.send(mavlink2.MAVLink_command_long_message(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert c.pump(0.5) == []
    assert wait_until(lambda: sim.truth(1).armed, 0.5)


def test_reboot_goes_quiet_then_comes_back_disarmed_with_a_new_boot_time(sim_factory) -> None:
    sim, (c,) = sim_factory(faults=Faults(reboot_at_s=0.6))
    assert c.arm().result == mavlink2.MAV_RESULT_ACCEPTED
    assert wait_until(lambda: sim.vehicle(1).events.reboots == 1, 1.5)
    assert not sim.truth(1).armed
    c.pump(0.05)
    assert c.pump(REBOOT_DURATION_S - 0.3) == []
    hb = c.wait_for("HEARTBEAT", 1.5)
    assert hb is not None and not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    lpn = c.wait_for("LOCAL_POSITION_NED", 1.0)
    now_s = sim.truth(1).time_s
    # Boot time counts from the reboot (at 0.6 s), not from the simulator's start.
    assert lpn.time_boot_ms / 1000.0 == pytest.approx(now_s - 0.6, abs=0.1)


def _noise_samples(sim_factory, seed: int, n: int = 20) -> list[tuple[float, float, float]]:
    sim, (c,) = sim_factory(faults=Faults(pos_noise_m=1.0), telemetry_rate_hz=FAST_TELEMETRY_HZ, seed=seed)
    got = [m for _, m in c.pump(0.6) if m.get_type() == "LOCAL_POSITION_NED"]
    sim.stop()
    return [(m.x, m.y, m.z) for m in got[:n]]


def test_noise_is_deterministic_for_a_seed(sim_factory) -> None:
    a = _noise_samples(sim_factory, seed=7)
    b = _noise_samples(sim_factory, seed=7)
    other = _noise_samples(sim_factory, seed=8)
    assert len(a) == len(b) == 20
    assert a == b  # the same draws in the same order, whatever the wall-clock scheduling
    assert a != other
