"""Malformed frames cannot flood the log: rate-limited warnings with counts, over real UDP.

10,000 ADSB_VEHICLE frames (built by pymavlink, one datagram each, to a `VehicleLink` on
127.0.0.1) whose traffic listener refuses their 655 m/s speed by raising, as a consumer that
checks its input does. Before, each one logged a full traceback (10,000 ERROR records); now the
first is a warning (its traceback at debug level), the rest are counted, and one line per
`FAILURE_LOG_INTERVAL_S` (and one at close) says how many were kept quiet. A test with an
injected clock checks the interval itself, and `WarningBudget` is checked alone.
"""

from __future__ import annotations

import logging
import re
import socket
import time
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink import codecs
from bridge.mavlink.link import FAILURE_LOG_INTERVAL_S, Stamped, VehicleLink
from bridge.mavlink.stats import WarningBudget

LOGGER = "bridge.mavlink.link"
N_FRAMES = 10_000
BURST_FRAMES = 200
#: ADSB_VEHICLE's hor_velocity at its maximum: 655.35 m/s.
MAX_HOR_VELOCITY_CM_S = 65535


def refuse_implausible(_link: VehicleLink, stamped: Stamped[codecs.TrafficReport]) -> None:
    if stamped.value.hor_speed_m_s > 300.0:
        raise ValueError(f"implausible traffic speed {stamped.value.hor_speed_m_s:.1f} m/s")


def adsb_frames(count: int) -> list[bytes]:
    mav: Any = mavlink2.MAVLink(None, 1, 1)
    frames = []
    for k in range(count):
        msg = mav.adsb_vehicle_encode(
            0xABC000 + k, 473_977_420, 85_455_940, 0, 500_000, 0, MAX_HOR_VELOCITY_CM_S, 0, b"SPOOF", 0, 1, 0x1FF, 0
        )
        frames.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return frames


def wait_until(predicate: Callable[[], bool], *, what: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def send_paced(link: VehicleLink, port: int, frames: list[bytes]) -> None:
    """Send each frame in its own datagram, a burst at a time, until the link has read them all."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        for start in range(0, len(frames), BURST_FRAMES):
            burst = frames[start : start + BURST_FRAMES]
            target = link.stats.received + len(burst)
            for buf in burst:
                sock.sendto(buf, ("127.0.0.1", port))
            wait_until(lambda: link.stats.received >= target, what=f"{target} messages read")


def failure_lines(records: list[logging.LogRecord]) -> list[logging.LogRecord]:
    return [r for r in records if r.name.startswith(LOGGER) and "handler for ADSB_VEHICLE" in r.getMessage()]


def counted(record: logging.LogRecord) -> int:
    """How many failures one line stands for: itself plus those it says were kept quiet."""
    text = record.getMessage()
    if m := re.search(r"failed \d+ more times since its last log line", text):
        return int(text.split("failed ")[1].split()[0])  # the closing summary: only the quiet ones
    m = re.search(r"\((\d+) more since the last such line", text)
    assert m, text
    return 1 + int(m.group(1))


def test_10000_malformed_frames_give_a_bounded_number_of_log_records(
    free_udp_base_port: Callable[[int], int], caplog: pytest.LogCaptureFixture
) -> None:
    port = free_udp_base_port(1)
    frames = adsb_frames(N_FRAMES)
    link = VehicleLink("v1", f"udpin:127.0.0.1:{port}", system_id=1)
    link.add_traffic_listener(refuse_implausible)
    # Known aircraft, so the link's traffic budget sheds none of them before decoding: this test
    # is about what a failing consumer logs (the budget has its own test, test_traffic_shedding).
    link.prioritise_traffic(frozenset(range(0xABC000, 0xABC000 + N_FRAMES)))
    with caplog.at_level(logging.DEBUG, logger=LOGGER):
        link.open()
        try:
            started_s = time.monotonic()
            send_paced(link, port, frames)
            took_s = time.monotonic() - started_s
        finally:
            link.close()
    assert link.stats.handler_errors == N_FRAMES
    lines = failure_lines(caplog.records)
    warnings = [r for r in lines if r.levelno == logging.WARNING]
    # One warning per interval the flood lasted, one at close, a debug traceback per warning.
    intervals = 1 + int(took_s // FAILURE_LOG_INTERVAL_S)
    assert 2 <= len(warnings) <= intervals + 1, [r.getMessage() for r in warnings]
    assert len(lines) <= 2 * (intervals + 1)
    assert all(r.exc_info is None for r in warnings)  # no traceback at warning level
    tracebacks = [r for r in lines if r.exc_info is not None]
    assert tracebacks and all(r.levelno == logging.DEBUG for r in tracebacks)
    # The lines account for every failure, and the link's counters agree.
    assert sum(counted(r) for r in warnings) == N_FRAMES
    assert link.stats.warnings_suppressed == N_FRAMES - (len(warnings) - 1)
    assert "655.4 m/s" in warnings[0].getMessage()


def test_one_line_per_interval_with_the_count_kept_quiet(
    free_udp_base_port: Callable[[int], int], caplog: pytest.LogCaptureFixture
) -> None:
    # An injected clock moved by hand: 3 frames, then the interval passes, then 2 more.
    now_s = [1000.0]
    port = free_udp_base_port(1)
    link = VehicleLink("v1", f"udpin:127.0.0.1:{port}", system_id=1, clock=lambda: now_s[0])
    link.add_traffic_listener(refuse_implausible)
    frames = adsb_frames(5)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        link.open()
        try:
            send_paced(link, port, frames[:3])
            now_s[0] += FAILURE_LOG_INTERVAL_S
            send_paced(link, port, frames[3:])
        finally:
            link.close()
    texts = [r.getMessage() for r in failure_lines(caplog.records)]
    assert len(texts) == 3, texts
    assert "(0 more since the last such line" in texts[0]
    assert "(2 more since the last such line" in texts[1]  # frames 2 and 3, then frame 4 logged
    assert "failed 1 more times since its last log line" in texts[2]  # frame 5, at close
    assert link.stats.handler_errors == 5 and link.stats.warnings_suppressed == 3


def test_warning_budget_per_kind() -> None:
    budget = WarningBudget(interval_s=10.0)
    assert budget.note("a", 0.0) == 0
    assert [budget.note("a", t) for t in (1.0, 2.0, 9.9)] == [None, None, None]
    assert budget.note("b", 5.0) == 0  # another kind has its own budget
    assert budget.note("a", 10.0) == 3
    assert budget.note("a", 11.0) is None
    assert budget.drain() == {"a": 1} and budget.drain() == {}
