"""What a `bridge.mavlink.link.VehicleLink` keeps besides its connection: each received value
with its receive time (`Stamped`) and the link's counters (`LinkStats`). Pure data."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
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
    foreign_address: int = 0
    """Messages with the vehicle's system id from a second UDP address while it was live."""
    signing_rejected: int = 0
    """Inbound messages rejected by MAVLink 2 signing (unsigned, wrong key, or replayed)."""
    unsigned_in: int = 0
    """Datagrams whose first frame is MAVLink 2 without a signature (from anyone)."""
    handler_errors: int = 0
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
