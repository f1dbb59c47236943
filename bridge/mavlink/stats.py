"""What a `bridge.mavlink.link.VehicleLink` keeps besides its connection: each received value
with its receive time (`Stamped`), the link's counters (`LinkStats`) and when a repeated
failure deserves another log line (`WarningBudget`). Pure data: no clock, no logging."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Stamped(Generic[T]):
    """A value with the monotonic time it was received."""

    value: T
    received_s: float


@dataclass
class LinkStats:
    """Counters of one link (mutable; read a `snapshot()` for reporting)."""

    received: int = 0
    received_by_type: Counter[str] | None = None
    foreign_system: int = 0
    foreign_by_system: Counter[int] | None = None
    """Messages ignored because they came from a system id other than the vehicle's, per id."""
    bad_data: int = 0
    datagrams_in: int = 0
    traffic_shed: int = 0
    """Unknown aircraft's ADSB_VEHICLE frames shed before decoding, over the link's budget
    (`link.TRAFFIC_REPORTS_PER_S`)."""
    foreign_address: int = 0
    sequence_backwards: int = 0
    """Frames older (by MAVLink sequence) than the one before from the same component: a
    second sender with the same system id, or reordering."""
    """Messages with the vehicle's system id from a second UDP address while it was live."""
    signing_rejected: int = 0
    """Inbound messages rejected by MAVLink 2 signing (all of the reasons below)."""
    signing_unsigned_rejected: int = 0
    """... of them unsigned (refused because signing is required)."""
    signing_forged: int = 0
    """Signed frames whose signature does not verify with our key (counted whether or not
    signing is required; they never change the link's signing state)."""
    signing_replayed: int = 0
    """Correctly signed frames not newer than their stream's last: replays."""
    signing_stale: int = 0
    """Correctly signed frames opening a stream more than a minute behind our clock."""
    signing_future: int = 0
    """Correctly signed frames stamped more than a minute ahead of our clock."""
    signing_streams_full: int = 0
    """Correctly signed frames of a new stream refused because the stream table was full."""
    signing_streams_evicted: int = 0
    """Streams dropped from the full table after a minute of silence (see `SignatureVerifier`)."""
    unsigned_in: int = 0
    """Datagrams whose first frame is MAVLink 2 without a signature (from anyone)."""
    handler_errors: int = 0
    """Messages whose handler (or a traffic listener) raised; the loop went on."""
    parse_errors: int = 0
    """Times pymavlink raised while reading (also counted in `bad_data`)."""
    warnings_suppressed: int = 0
    """Handler and parse failures not logged one by one (a summary line says how many)."""
    sent: int = 0
    setpoints_sent: int = 0
    setpoints_expired: int = 0
    """Streamer periods in which the setpoint had expired and a hold was sent in its place."""
    commands_sent: int = 0
    command_retries: int = 0
    commands_rejected: int = 0
    heartbeats_received: int = 0
    sequence_lost: int = 0
    first_setpoint_s: float | None = None
    last_setpoint_s: float | None = None
    timesync_sent: int = 0
    timesync_answered: int = 0

    def __post_init__(self) -> None:
        if self.received_by_type is None:
            self.received_by_type = Counter()
        if self.foreign_by_system is None:
            self.foreign_by_system = Counter()


@dataclass
class TokenBucket:
    """At most `rate_per_s` events a second on average, `burst` at once (pure; the caller's
    clock): the budget a link keeps for unknown aircraft's traffic reports and a flight for new
    track addresses."""

    rate_per_s: float
    burst: float
    _tokens: float | None = None
    _last_s: float | None = None

    def take(self, now_s: float) -> bool:
        """One event at `now_s`: True if the budget has room for it (and spends it)."""
        tokens = self.burst if self._tokens is None else self._tokens
        if self._last_s is not None:
            tokens = min(self.burst, tokens + self.rate_per_s * max(0.0, now_s - self._last_s))
        self._last_s = now_s
        if tokens < 1.0:
            self._tokens = tokens
            return False
        self._tokens = tokens - 1.0
        return True


@dataclass
class WarningBudget:
    """When a repeated failure earns another log line: the first of each kind at once, then at
    most one per `interval_s`, which says how many were not logged since the previous one.

    Why: whoever can send us frames controls how often a malformed one makes a handler or the
    parser fail, and a traceback per frame is a log flood they steer. Kinds are our own names
    (a handler's message type, "parse"), never text from a frame, so the table stays small.
    The caller passes the time and does the logging.
    """

    interval_s: float = 10.0
    _next_s: dict[str, float] = field(default_factory=dict)
    _quiet: Counter[str] = field(default_factory=Counter)

    def note(self, kind: str, now_s: float) -> int | None:
        """One more failure of `kind` at `now_s` (monotonic): None to stay quiet (it is counted),
        else log one line now, reporting the returned number of failures kept quiet before it."""
        due_s = self._next_s.get(kind)
        if due_s is not None and now_s < due_s:
            self._quiet[kind] += 1
            return None
        self._next_s[kind] = now_s + self.interval_s
        return self._quiet.pop(kind, 0)

    def drain(self) -> dict[str, int]:
        """The failures kept quiet and not yet reported, per kind, now forgotten (for a last line)."""
        quiet = {kind: n for kind, n in self._quiet.items() if n}
        self._quiet.clear()
        return quiet
