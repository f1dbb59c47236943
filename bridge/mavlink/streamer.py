"""The setpoint stream: one thread per process that sends, at a steady rate, each link's current
setpoint (or its hold, once the setpoint has expired) and our HEARTBEAT at 1 Hz
(`bridge.mavlink.link`'s module docstring has the expiry rule)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from bridge.mavlink.codecs import PositionTargetLocalNed

if TYPE_CHECKING:
    from bridge.mavlink.link import VehicleLink

Clock = Callable[[], float]

#: Heartbeat period of our own HEARTBEAT (the MAVLink microservice says 1 Hz).
HEARTBEAT_PERIOD_S = 1.0


@dataclass(frozen=True)
class StreamSetpoint:
    """A link's streamed setpoint, its expiry and how to hold past it (the module docstring)."""

    setpoint: PositionTargetLocalNed
    expires_s: float
    """Monotonic time (the link's clock) after which the hold is sent instead; inf: never."""
    hold: Callable[[], PositionTargetLocalNed] | None = None
    """Builds the hold each expired period (its horizontal velocity is zeroed); None: `hold_setpoint(setpoint)`."""


def hold_setpoint(setpoint: PositionTargetLocalNed) -> PositionTargetLocalNed:
    """`setpoint` with zero horizontal velocity (north, east); its `vz` and everything else kept."""
    return replace(setpoint, vx=0.0, vy=0.0)


class SetpointStreamer:
    """Send every link's current setpoint at `rate_hz`, and our HEARTBEAT at 1 Hz, on one thread."""

    def __init__(self, links: Iterable[VehicleLink], *, rate_hz: float, clock: Clock = time.monotonic) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.links = tuple(links)
        self.period_s = 1.0 / rate_hz
        self.clock = clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._next_heartbeat_s = -math.inf
        self.ticks = 0
        self.late_ticks = 0

    def start(self) -> SetpointStreamer:
        """Start the thread; returns self."""
        self._thread = threading.Thread(target=self._run, name="mav-setpoints", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread (setpoints already set on links are no longer sent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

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
            if delay_s > 0:
                self._stop.wait(delay_s)


def _with_time(setpoint: PositionTargetLocalNed, time_boot_ms: int) -> PositionTargetLocalNed:
    return replace(setpoint, time_boot_ms=time_boot_ms)
