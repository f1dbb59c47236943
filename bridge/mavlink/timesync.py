"""TIMESYNC round trips of one link: the requests it sent, the answers, the latency they bound.

Pure bookkeeping on the caller's clock (no I/O, no lock: `VehicleLink` calls it under its own).
"""

from __future__ import annotations

from collections import deque

__all__ = ["LATENCY_WINDOW_S", "ROUND_TRIPS_KEPT", "TIMESYNC_TIMEOUT_S", "RoundTrips"]

#: TIMESYNC round trips kept, the largest recent one bounds the latency.
ROUND_TRIPS_KEPT = 64
#: A TIMESYNC request unanswered this long is forgotten, s.
TIMESYNC_TIMEOUT_S = 5.0
#: The latency estimate is the largest half round trip of this window, s.
LATENCY_WINDOW_S = 10.0


class RoundTrips:
    """Our outstanding TIMESYNC requests, by stamp, and the recent round trips they gave."""

    def __init__(self) -> None:
        self._sent_s: dict[int, float] = {}
        self._round_trips: deque[tuple[float, float]] = deque(maxlen=ROUND_TRIPS_KEPT)
        """(answered at s, round trip s), oldest first."""

    def request(self, now_s: float) -> int:
        """The stamp (its ts1: `now_s` in ns, at least 1) of a new request sent at `now_s`;
        requests unanswered for `TIMESYNC_TIMEOUT_S` are forgotten."""
        stamp_ns = max(1, int(now_s * 1e9))
        for stale in [k for k, t in self._sent_s.items() if now_s - t > TIMESYNC_TIMEOUT_S]:
            del self._sent_s[stale]
        self._sent_s[stamp_ns] = now_s
        return stamp_ns

    def answer(self, stamp_ns: int, now_s: float) -> bool:
        """An answer carrying our `stamp_ns` (its ts1) arrived at `now_s`: True when it was ours
        and not answered before, and then one round trip more is kept."""
        sent_s = self._sent_s.pop(stamp_ns, None)
        if sent_s is None:
            return False
        self._round_trips.append((now_s, now_s - sent_s))
        return True

    def latency_s(self, now_s: float, *, window_s: float = LATENCY_WINDOW_S) -> float | None:
        """Half the largest round trip answered in the last `window_s`; None without one."""
        recent = [rtt for t, rtt in self._round_trips if now_s - t <= window_s]
        return None if not recent else 0.5 * max(recent)
