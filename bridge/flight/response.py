"""The own vehicles' velocity response, fitted from telemetry (`LagEstimate`: a first-order
follower's time constant by least squares), and a running maximum over a time window
(`RecentMax`); the speed margin and the edges' horizon are made of the two."""

from __future__ import annotations

from collections import deque

import numpy as np

#: The response-time fit uses the telemetry of the last LAG_WINDOW_S, s.
LAG_WINDOW_S = 30.0
#: Span of the central difference that estimates the acceleration, s.
LAG_SPAN_S = 0.4
#: Sum of squared accelerations ((m/s^2)^2) the fit needs before it replaces the prior.
LAG_MIN_EVIDENCE = 20.0
#: Largest response time the fit may report, s.
LAG_MAX_S = 3.0


class LagEstimate:
    """The own vehicles' velocity response time, fitted to telemetry (mutable; control thread).

    A first-order velocity loop follows ``dv/dt = (v_cmd - v) / T``, so T is the least-squares
    ratio of ``(v_cmd - v) . dv/dt`` to ``|dv/dt|^2`` over the recent samples (every own
    vehicle, the last LAG_WINDOW_S). dv/dt is a central difference over LAG_SPAN_S, not one
    telemetry period: the estimate's velocity noise, differenced over 0.1 s, would dominate
    |dv/dt|^2 and bias T low. Until the accelerations seen carry LAG_MIN_EVIDENCE, the caller's
    prior stands. Clamped to [0, LAG_MAX_S].
    """

    def __init__(self) -> None:
        self._history: dict[str, deque[tuple[float, np.ndarray, np.ndarray]]] = {}
        self._terms: deque[tuple[float, float, float]] = deque()
        self._num = 0.0
        self._den = 0.0

    def update(self, key: str, t_s: float, vel_m_s: np.ndarray, cmd_m_s: np.ndarray) -> None:
        """One telemetry sample of vehicle `key`: its velocity at `t_s` and the command it follows."""
        history = self._history.setdefault(key, deque())
        if history and not (0.0 < t_s - history[-1][0] <= 0.5):
            history.clear()  # a gap or a repeat: start the difference again
        history.append((t_s, np.array(vel_m_s, dtype=float), np.array(cmd_m_s, dtype=float)))
        if t_s - history[0][0] < LAG_SPAN_S:
            return
        t0, v0, _ = history.popleft()
        _, v_mid, cmd_mid = history[len(history) // 2]
        accel = (history[-1][1] - v0) / (t_s - t0)
        num = float(np.dot(cmd_mid - v_mid, accel))
        den = float(np.dot(accel, accel))
        self._terms.append((t_s, num, den))
        self._num += num
        self._den += den
        while self._terms and self._terms[0][0] < t_s - LAG_WINDOW_S:
            _, n, d = self._terms.popleft()
            self._num -= n
            self._den -= d

    def time_constant_s(self, *, prior_s: float) -> float:
        """The fitted response time, or `prior_s` while the evidence is thin."""
        if self._den < LAG_MIN_EVIDENCE:
            return prior_s
        return float(min(LAG_MAX_S, max(0.0, self._num / self._den)))


class RecentMax:
    """Largest value seen over the last `window_s` seconds (a monotone deque; mutable)."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._items: deque[tuple[float, float]] = deque()

    def update(self, now_s: float, value: float) -> float:
        """Add `value` at `now_s`; returns the largest value within the window."""
        while self._items and self._items[-1][1] <= value:
            self._items.pop()
        self._items.append((now_s, value))
        while self._items[0][0] < now_s - self.window_s:
            self._items.popleft()
        return self._items[0][1]
