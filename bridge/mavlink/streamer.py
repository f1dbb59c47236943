"""The setpoint stream of every `bridge.mavlink.link.VehicleLink`.

`SetpointStreamer` is one thread per process that sends, at a steady rate, each link's
current setpoint and, once a second, our own HEARTBEAT, independently of how long planning
or a command wait takes, so a vehicle in OFFBOARD never starves while another is being
commanded.

Streamed setpoints expire: `set_stream_setpoint(setpoint, expires_s=...)`
gives each one a monotonic deadline on the link's clock. Past it the streamer sends a hold in
its place: zero horizontal velocity, and as vertical velocity either the caller's own hold
(`hold=`, a function the streamer calls every expired period, e.g. a fresh altitude-hold
correction) or, without one, the setpoint's own `vz` (the altitude-hold correction it carries).
A slow, hung or crashed planner therefore never has an old velocity replayed: PX4 keeps seeing
setpoints (so its offboard-loss failsafe does not fire) that hold the vehicle where it is.
`LinkStats.setpoints_expired` counts the periods in which a hold was sent instead.

The flight controller `kick()`s the streamer when a step's setpoints are set, so they go out at
once rather than at the streamer's next period (up to a period later, at an arbitrary phase to
the control loop); the timer keeps the stream going when no step comes. Each setpoint may carry
the times it was planned from (`StreamSetpoint.telemetry_s`, `step_s`); its first send records
how long after them it reached the wire (`StreamSlot.latency`, `SetpointLatency`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from bridge.mavlink.codecs import PositionTargetLocalNed
from bridge.procs import BackgroundWorker

if TYPE_CHECKING:
    from bridge.mavlink.link import VehicleLink

Clock = Callable[[], float]

#: Heartbeat period of our own HEARTBEAT (the MAVLink microservice says 1 Hz).
HEARTBEAT_PERIOD_S = 1.0

#: First-send latencies kept per link (the newest; an hour at 10 Hz is 36,000).
LATENCY_SAMPLES_KEPT = 50_000


@dataclass(frozen=True)
class StreamSetpoint:
    """A link's streamed setpoint, its expiry and how to hold past it (the module docstring)."""

    setpoint: PositionTargetLocalNed
    expires_s: float
    """Monotonic time (the link's clock) after which the hold is sent instead; inf: never."""
    hold: Callable[[], PositionTargetLocalNed] | None = None
    """Builds the hold each expired period (its horizontal velocity is zeroed); None: `hold_setpoint(setpoint)`."""
    telemetry_s: float | None = None
    """Receive time (the link's clock) of the newest telemetry sample the setpoint was planned from."""
    step_s: float | None = None
    """Start of the control step that planned it (the link's clock): when its telemetry was read."""


class SetpointLatency:
    """How long after its telemetry, and after its control step began, each new setpoint was
    first sent: the flight loop's telemetry-to-setpoint latency, seconds, newest
    `LATENCY_SAMPLES_KEPT` kept. Written by the streamer's thread, read after it stops."""

    def __init__(self) -> None:
        self.from_telemetry_s: deque[float] = deque(maxlen=LATENCY_SAMPLES_KEPT)
        self.from_step_s: deque[float] = deque(maxlen=LATENCY_SAMPLES_KEPT)

    def record(self, entry: StreamSetpoint, sent_s: float) -> None:
        if entry.telemetry_s is not None:
            self.from_telemetry_s.append(sent_s - entry.telemetry_s)
        if entry.step_s is not None:
            self.from_step_s.append(sent_s - entry.step_s)


def hold_setpoint(setpoint: PositionTargetLocalNed) -> PositionTargetLocalNed:
    """`setpoint` with zero horizontal velocity (north, east); its `vz` and everything else kept."""
    return replace(setpoint, vx=0.0, vy=0.0)


class StreamSlot:
    """One link's streamed setpoint: set by the flight's thread, read by the streamer's each period."""

    def __init__(self, log: logging.Logger) -> None:
        self._entry: StreamSetpoint | None = None
        self._sent_entry: StreamSetpoint | None = None
        self._hold_failed = False
        self._log = log
        self.latency = SetpointLatency()

    @property
    def entry(self) -> StreamSetpoint | None:
        """The current setpoint, its expiry and hold; None when not streaming."""
        return self._entry

    def set(
        self,
        setpoint: PositionTargetLocalNed | None,
        *,
        expires_s: float | None = None,
        hold: Callable[[], PositionTargetLocalNed] | None = None,
        telemetry_s: float | None = None,
        step_s: float | None = None,
    ) -> None:
        """Stream `setpoint` (None: stop streaming).

        `expires_s`: monotonic time on the link's clock after which a hold is sent instead
        (the module docstring); None: never, only for a setpoint that is a hold already (zero
        horizontal velocity) and for tests; the flight controller gives every setpoint one.
        `hold`: builds the hold, called on the streamer's thread every expired period (fast,
        thread-safe, no I/O); its horizontal velocity is zeroed whatever it returns. None: the
        setpoint with its horizontal velocity zeroed, its `vz` kept.
        `telemetry_s`, `step_s`: what it was planned from (`StreamSetpoint`), for the latency.
        """
        if setpoint is None:
            self._entry = None
            return
        expiry = math.inf if expires_s is None else float(expires_s)
        if math.isnan(expiry):
            raise ValueError("expires_s must be a time or None, got NaN")
        # One assignment of a frozen value: the streamer thread sees the old entry or the new one.
        self._entry = StreamSetpoint(
            setpoint=setpoint, expires_s=expiry, hold=hold, telemetry_s=telemetry_s, step_s=step_s
        )

    def for_period(self, now_s: float, *, sent_s: float | None = None) -> tuple[PositionTargetLocalNed | None, bool]:
        """What to send this period at `now_s`, and whether it is the hold of an expired setpoint:
        the setpoint until its expiry, then its hold; (None, False) when not streaming.
        A setpoint's first period records its latency to `sent_s` (default `now_s`), the time
        it is sent."""
        entry = self._entry
        if entry is None:
            return None, False
        if now_s <= entry.expires_s:
            if entry is not self._sent_entry:
                self._sent_entry = entry
                self.latency.record(entry, now_s if sent_s is None else sent_s)
            return entry.setpoint, False
        held = None
        if entry.hold is not None:
            try:
                held = entry.hold()
            except Exception:  # a failing hold must not stop the stream
                if not self._hold_failed:
                    self._hold_failed = True
                    self._log.exception("hold setpoint builder failed (noted once): the setpoint's own vz is used")
        return hold_setpoint(held if held is not None else entry.setpoint), True


class SetpointStreamer(BackgroundWorker):
    """Send every link's current setpoint at `rate_hz`, and our HEARTBEAT at 1 Hz, on one thread."""

    def __init__(self, links: Iterable[VehicleLink], *, rate_hz: float, clock: Clock = time.monotonic) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        super().__init__()
        self.links = tuple(links)
        self.period_s = 1.0 / rate_hz
        self.clock = clock
        self._wake = threading.Event()
        self._next_heartbeat_s = -math.inf
        self.ticks = 0
        self.late_ticks = 0
        self.kicks = 0

    def start(self) -> SetpointStreamer:
        """Start the thread; returns self."""
        self._start_thread("mav-setpoints")
        return self

    def stop(self) -> None:
        """Stop the thread (setpoints already set on links are no longer sent)."""
        self._stop.set()  # before the wake, so the woken loop ends instead of ticking
        self._wake.set()
        self._stop_thread()

    def kick(self) -> None:
        """Send every link's setpoint now, not at the next period (new setpoints were just set);
        the timer's next send is then 1.5 periods after this one (`_run`)."""
        self._wake.set()

    def tick(self, now_s: float) -> None:
        """One period at `now_s`: our HEARTBEAT when due, then each link's setpoint (or its hold,
        past the setpoint's expiry). `_run` calls it at the rate; tests may call it directly."""
        if now_s >= self._next_heartbeat_s:
            for link in self.links:
                link.send_heartbeat()
            self._next_heartbeat_s = now_s + HEARTBEAT_PERIOD_S
        for link in self.links:
            setpoint = link.setpoint_for_period(now_s)
            if setpoint is not None:
                boot_ms = int(now_s * 1000.0) & 0xFFFFFFFF
                link.send_setpoint(_with_time(setpoint, boot_ms))
        self.ticks += 1

    def _run(self) -> None:
        next_tick_s = self.clock()
        while not self._stop.is_set():
            self.tick(self.clock())
            next_tick_s += self.period_s
            delay_s = next_tick_s - self.clock()
            if delay_s < -self.period_s:
                # Fell more than a period behind (a busy machine): skip, do not burst.
                self.late_ticks += 1
                next_tick_s = self.clock()
                continue
            if (delay_s > 0 and self._wake.wait(delay_s)) or self._wake.is_set():
                # Kicked: send now. The timer's next send is 1.5 periods on, so steps a period
                # apart (each kicking) are sent once each and the timer only fills a missing step.
                self._wake.clear()
                self.kicks += 1
                next_tick_s = self.clock() + 0.5 * self.period_s


def _with_time(setpoint: PositionTargetLocalNed, time_boot_ms: int) -> PositionTargetLocalNed:
    return replace(setpoint, time_boot_ms=time_boot_ms)
