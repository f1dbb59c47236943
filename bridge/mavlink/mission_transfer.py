"""The mission protocol's client side, for fence and rally lists: clear, upload, download.

As https://mavlink.io/en/services/mission.html describes it (and PX4's `mavlink_mission.cpp` and
ArduPilot's `MissionItemProtocol` serve it):

- upload: we send MISSION_COUNT(count, mission_type); the autopilot asks for each item with
  MISSION_REQUEST_INT (or the deprecated MISSION_REQUEST) and we answer MISSION_ITEM_INT; it ends
  with the autopilot's MISSION_ACK (ACCEPTED, or the reason it refused). A request may repeat
  (a lost item): any item up to the next one is sent again.
- download: we send MISSION_REQUEST_LIST; the autopilot answers MISSION_COUNT; we ask for each
  item with MISSION_REQUEST_INT, then send MISSION_ACK(ACCEPTED).
- clear: MISSION_CLEAR_ALL(mission_type), answered by MISSION_ACK.

Timeouts and retries are the spec's defaults: 1.5 s for an answer, up to 5 resends of the
message that waits for it, after which the transfer fails (`LinkTimeoutError`; the spec's
"operation cancelled" MISSION_ACK is sent to the peer).

Bounded against a broken or hostile peer: a download whose MISSION_COUNT exceeds `max_items`
(65,535 from a broken peer) is refused with a clear message and a MISSION_ACK NO_SPACE, never
looped on; a message of another mission type, for another target, with a sequence out of place,
or an early ACK is ignored and counted (`TransferStats`). Each wait ends at a deadline fixed when
its message went out, so ignored messages cannot stretch it. Items from another system id never
get here: the link drops them first (`LinkStats.foreign_system`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from bridge.errors import LinkTimeoutError, SwarmcoverError
from bridge.mavlink.link import VehicleLink
from bridge.mavlink.mission_items import (
    MavMissionResult,
    MissionAck,
    MissionCount,
    MissionItem,
    MissionItemReceived,
    MissionMessage,
    MissionRequest,
    MavMissionType,
    result_name,
)

#: The spec's default wait for the next message of a transfer, s.
ITEM_TIMEOUT_S = 1.5
#: The spec's default resends of a message whose answer did not come.
RETRIES = 5
#: Most items a download accepts unless the caller says otherwise: far beyond any fence the
#: bridge uploads, far below the 65,535 a broken peer may announce.
MAX_DOWNLOAD_ITEMS = 1000


class MissionTransferError(SwarmcoverError):
    """A fence or rally transfer the vehicle refused, or one that broke the protocol."""

    def __init__(self, vehicle: str, what: str, reason: str) -> None:
        self.vehicle = vehicle
        self.what = what
        self.reason = reason
        super().__init__(f"{vehicle}: {what}: {reason}")


@dataclass
class TransferStats:
    """What a transfer ignored and how often it resent, by reason."""

    retries: int = 0
    wrong_mission_type: int = 0
    wrong_target: int = 0
    wrong_sequence: int = 0
    unexpected: int = 0
    """Messages of the protocol that do not belong at this point (a COUNT during an upload, ...)."""
    by_reason: dict[str, int] = field(default_factory=dict)

    @property
    def ignored(self) -> int:
        """Every message the transfer ignored."""
        return self.wrong_mission_type + self.wrong_target + self.wrong_sequence + self.unexpected


def type_name(mission_type: int) -> str:
    """ "FENCE", "RALLY", or the number."""
    try:
        return MavMissionType(mission_type).name
    except ValueError:
        return str(mission_type)


class MissionClient:
    """Fence and rally transfers with one vehicle over its `VehicleLink`."""

    def __init__(
        self,
        link: VehicleLink,
        *,
        timeout_s: float = ITEM_TIMEOUT_S,
        retries: int = RETRIES,
        max_items: int = MAX_DOWNLOAD_ITEMS,
    ) -> None:
        self.link = link
        self.timeout_s = timeout_s
        self.retries = retries
        self.max_items = max_items
        self.stats = TransferStats()

    # --- what belongs to this transfer ------------------------------------------------------
    def _ours(self, msg: MissionMessage, mission_type: int) -> bool:
        """Whether `msg` is addressed to us and of the list being moved; counts what is not."""
        if msg.mission_type != mission_type:
            self.stats.wrong_mission_type += 1
            return False
        if msg.target_system not in (0, self.link.source_system) or msg.target_component not in (
            0,
            self.link.source_component,
        ):
            self.stats.wrong_target += 1
            return False
        return True

    def _fail(self, what: str, reason: str) -> MissionTransferError:
        return MissionTransferError(self.link.name, what, reason)

    def _give_up(self, what: str, mission_type: int) -> LinkTimeoutError:
        # The spec: a side that gives up says so, so the peer does not wait for its own timeout.
        self.link.send_mission_ack(int(MavMissionResult.OPERATION_CANCELLED), mission_type)
        return LinkTimeoutError(f"{what} from {self.link.name}", self.timeout_s * (self.retries + 1))

    # --- clear ------------------------------------------------------------------------------
    def clear(self, mission_type: int) -> None:
        """MISSION_CLEAR_ALL of `mission_type`'s list, until its MISSION_ACK; refused: raises."""
        what = f"clearing the {type_name(mission_type)} list"
        with self.link.mission_lock:
            self.link.clear_mission_inbox()
            for attempt in range(self.retries + 1):
                if attempt:
                    self.stats.retries += 1
                self.link.send_mission_clear_all(mission_type)
                deadline_s = self.link.clock() + self.timeout_s
                while (msg := self.link.next_mission_message(deadline_s=deadline_s)) is not None:
                    if not self._ours(msg, mission_type):
                        continue
                    if isinstance(msg, MissionAck):
                        if msg.result != MavMissionResult.ACCEPTED:
                            raise self._fail(what, f"refused ({result_name(msg.result)})")
                        return
                    self.stats.unexpected += 1
            raise LinkTimeoutError(f"MISSION_ACK of {what} from {self.link.name}", self.timeout_s * (self.retries + 1))

    # --- upload -----------------------------------------------------------------------------
    def upload(self, items: Sequence[MissionItem], mission_type: int) -> None:
        """Upload `items` as `mission_type`'s list (replacing it); returns once the vehicle
        acknowledged it. MissionTransferError when it refused, LinkTimeoutError on silence."""
        what = f"uploading {len(items)} {type_name(mission_type)} items"
        count = len(items)
        with self.link.mission_lock:
            self.link.clear_mission_inbox()
            next_seq = 0  # the highest item the vehicle may ask for (the spec: in order)
            silent = 0
            last_sent: tuple[str, int] = ("count", 0)
            self.link.send_mission_count(count, mission_type)
            deadline_s = self.link.clock() + self.timeout_s
            while True:
                msg = self.link.next_mission_message(deadline_s=deadline_s)
                if msg is None:
                    silent += 1
                    if silent > self.retries:
                        raise self._give_up(f"MISSION_REQUEST of {what}", mission_type)
                    self.stats.retries += 1
                    # Resend what the vehicle has not answered: the count, or the last item.
                    if last_sent[0] == "count":
                        self.link.send_mission_count(count, mission_type)
                    else:
                        self.link.send_mission_item(last_sent[1], items[last_sent[1]], mission_type)
                    deadline_s = self.link.clock() + self.timeout_s
                    continue
                if not self._ours(msg, mission_type):
                    continue
                if isinstance(msg, MissionAck):
                    if msg.result != MavMissionResult.ACCEPTED:
                        raise self._fail(what, f"refused ({result_name(msg.result)}) after {next_seq} items")
                    if next_seq < count:
                        # An ACCEPTED before every item went out: not this upload's (a stale
                        # one, or a broken peer). Ignored; the wait for the requests goes on.
                        self.stats.unexpected += 1
                        continue
                    return
                if not isinstance(msg, MissionRequest):
                    self.stats.unexpected += 1
                    continue
                if msg.seq > next_seq or msg.seq >= count:
                    self.stats.wrong_sequence += 1
                    continue
                self.link.send_mission_item(msg.seq, items[msg.seq], mission_type)
                last_sent = ("item", msg.seq)
                if msg.seq == next_seq:
                    next_seq += 1
                silent = 0
                deadline_s = self.link.clock() + self.timeout_s

    # --- download ---------------------------------------------------------------------------
    def download(self, mission_type: int, *, max_items: int | None = None) -> list[MissionItem]:
        """`mission_type`'s list as the vehicle holds it. A MISSION_COUNT above `max_items`
        (default the client's) is refused (MissionTransferError) before any item is asked for."""
        limit = self.max_items if max_items is None else max_items
        what = f"downloading the {type_name(mission_type)} list"
        with self.link.mission_lock:
            self.link.clear_mission_inbox()
            count = self._download_count(mission_type, what=what)
            if count > limit:
                self.link.send_mission_ack(int(MavMissionResult.NO_SPACE), mission_type)
                raise self._fail(
                    what,
                    f"the vehicle announced {count} items, more than the {limit} expected at most; refused, "
                    "nothing asked for",
                )
            items = [self._download_item(seq, mission_type, what=what) for seq in range(count)]
            self.link.send_mission_ack(int(MavMissionResult.ACCEPTED), mission_type)
            return items

    def _download_count(self, mission_type: int, *, what: str) -> int:
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
            self.link.send_mission_request_list(mission_type)
            deadline_s = self.link.clock() + self.timeout_s
            while (msg := self.link.next_mission_message(deadline_s=deadline_s)) is not None:
                if not self._ours(msg, mission_type):
                    continue
                if isinstance(msg, MissionCount):
                    return msg.count
                if isinstance(msg, MissionAck) and msg.result != MavMissionResult.ACCEPTED:
                    raise self._fail(what, f"refused ({result_name(msg.result)})")
                self.stats.unexpected += 1
        raise self._give_up(f"MISSION_COUNT of {what}", mission_type)

    def _download_item(self, seq: int, mission_type: int, *, what: str) -> MissionItem:
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
            self.link.send_mission_request(seq, mission_type)
            deadline_s = self.link.clock() + self.timeout_s
            while (msg := self.link.next_mission_message(deadline_s=deadline_s)) is not None:
                if not self._ours(msg, mission_type):
                    continue
                if isinstance(msg, MissionItemReceived):
                    if msg.seq == seq:
                        return msg.item
                    self.stats.wrong_sequence += 1
                    continue
                if isinstance(msg, MissionAck) and msg.result != MavMissionResult.ACCEPTED:
                    raise self._fail(what, f"refused at item {seq} ({result_name(msg.result)})")
                self.stats.unexpected += 1
        raise self._give_up(f"item {seq} of {what}", mission_type)
