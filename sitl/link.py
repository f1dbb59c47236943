"""One vehicle's MAVLink 2 endpoint: a UDP socket (on 127.0.0.1 unless the manifest binds another
address), the codec, and the link faults.

The only module of `sitl` that touches sockets or pymavlink's codec objects. Outbound messages are
encoded with the vehicle's own sequence counter (so a dropped message leaves a visible gap in
`seq`, as a lossy radio would), each one dropped with probability `loss_out`, then packed several
to a datagram (as PX4 does) and sent to every peer: the offboard client's port, the GCS watch port
and whoever has sent the vehicle something. Inbound datagrams are dropped with probability
`loss_in` and parsed per sender. `latency_s` delays both directions through time-ordered queues.
Garbage bytes are counted, never raised.

With a signing key, every parser of the link judges signed frames by one
`sitl.signing.FirmwareSignatureCheck` (the MAVLink C library's order, table and rules, as the
firmware has them) in place of pymavlink's `MAVLink.check_signature`, whose order lets one forged
frame jam a stream; the link's timestamp that check reads and raises is the encoder's, as the C
library shares `signing->timestamp` between what a channel sends and what it takes. Refusals are
counted by reason (`LinkCounters.signing_*_in`) and in total (`unsigned_rejected_in`).
"""

from __future__ import annotations

import heapq
import logging
import socket
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sitl.signing import FirmwareSignatureCheck, SigningStatus

LOG = logging.getLogger(__name__)

LOCALHOST = "127.0.0.1"
#: Payload budget of one outbound datagram (bytes), below any loopback or Ethernet MTU.
MAX_DATAGRAM_BYTES = 1200
_RECV_BYTES = 65535
#: Senders the link also streams to, besides the configured client and GCS ports.
MAX_LEARNED_PEERS = 8
#: Parsers kept per link; more senders than this recycle the oldest parser.
_MAX_PARSERS = 16

Address = tuple[str, int]
Message = mavlink2.MAVLink_message


@dataclass
class LinkCounters:
    """What a link has seen; read by tests and the benchmark (plain counters, mutable)."""

    msgs_out: int = 0  #: messages encoded (dropped or not)
    msgs_dropped_out: int = 0  #: messages dropped by loss_out
    msgs_blocked_out: int = 0  #: messages not sent because the link is cut or the vehicle silent
    datagrams_out: int = 0  #: datagrams sent (to all peers together count once per peer)
    datagrams_in: int = 0  #: datagrams received from the socket
    datagrams_dropped_in: int = 0  #: dropped by loss_in or a cut link
    msgs_in: int = 0  #: messages parsed and handed to the vehicle
    bad_messages_in: int = 0  #: garbage or damaged messages (bad CRC, bad magic)
    bad_bytes_in: int = 0  #: bytes of those
    unsigned_rejected_in: int = 0  #: messages rejected by MAVLink 2 signing (every reason below)
    signing_unsigned_in: int = 0  #: of those: not signed at all
    signing_forged_in: int = 0  #: signed, but the signature does not verify with the key
    signing_replayed_in: int = 0  #: verified, a known stream's timestamp not newer than its last
    signing_too_many_streams_in: int = 0  #: verified, a new stream while the table is full (16)
    signing_old_timestamp_in: int = 0  #: verified, a new stream over a minute behind the link's clock
    send_errors: int = 0  #: sendto failures (peer gone, buffer full)


#: MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
SIGNING_EPOCH_UNIX_S = 1420070400
SIGNING_TICKS_PER_S = 100_000


def signing_timestamp_now() -> int:
    """The current MAVLink 2 signing timestamp (wall clock, as the spec asks)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * SIGNING_TICKS_PER_S)


def _new_parser(
    signing_key: bytes | None, check_signature: Callable[[bytearray, int, int], bool] | None
) -> mavlink2.MAVLink:
    """A robust MAVLink 2 parser; with a key, refusing unsigned frames and judging signed ones
    by `check_signature` (pymavlink's `decode` calls `self.check_signature(msgbuf, system,
    component)` for every signed frame whose CRC checks out: an attribute on the instance takes
    the place of the class's method)."""
    parser = mavlink2.MAVLink(None, 0, 0)
    parser.robust_parsing = True
    if signing_key is not None:
        if check_signature is None or not callable(getattr(type(parser), "check_signature", None)):
            # Refused loudly rather than leaving pymavlink's jammable check silently in place.
            raise TypeError("pymavlink's MAVLink has no check_signature to replace (pymavlink changed?)")
        parser.signing.secret_key = signing_key
        parser.signing.allow_unsigned_callback = lambda _mav, _msgid: False
        parser.check_signature = check_signature
    return parser


#: Which counter each refusal of the firmware's check goes to.
_REFUSAL_COUNTERS = {
    SigningStatus.BAD_SIGNATURE: "signing_forged_in",
    SigningStatus.REPLAY: "signing_replayed_in",
    SigningStatus.TOO_MANY_STREAMS: "signing_too_many_streams_in",
    SigningStatus.OLD_TIMESTAMP: "signing_old_timestamp_in",
}


def _is_signed(frame: bytes | bytearray) -> bool:
    """Whether a MAVLink 2 frame carries a signature block (incompat flag MAVLINK_IFLAG_SIGNED)."""
    return len(frame) > 2 and frame[0] == mavlink2.PROTOCOL_MARKER_V2 and bool(frame[2] & mavlink2.MAVLINK_IFLAG_SIGNED)


def _reset_parser(parser: mavlink2.MAVLink) -> None:
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


class UdpLink:
    """A vehicle's UDP endpoint; single-threaded (the simulator's event loop owns it)."""

    def __init__(
        self,
        system_id: int,
        *,
        client_port: int,
        client_host: str = LOCALHOST,
        bind_host: str = LOCALHOST,
        bind_port: int | None,
        gcs_port: int | None,
        loss_in: float,
        loss_out: float,
        latency_s: float,
        rng: np.random.Generator,
        signing_key: bytes | None = None,
        component_id: int = 1,
    ) -> None:
        self.system_id = system_id
        self.loss_in = loss_in
        self.loss_out = loss_out
        self.latency_s = latency_s
        self._rng = rng
        self._signing_key = signing_key
        self.counters = LinkCounters()
        self.inbound_enabled = True
        self.outbound_enabled = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind((bind_host, bind_port or 0))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.encoder = mavlink2.MAVLink(None, system_id, component_id)
        if signing_key is not None:
            self.encoder.signing.secret_key = signing_key
            self.encoder.signing.sign_outgoing = True
            self.encoder.signing.link_id = 0
            self.encoder.signing.timestamp = signing_timestamp_now()
        self.signature_check = (
            FirmwareSignatureCheck(signing_key, link=self.encoder.signing) if signing_key is not None else None
        )
        self.peers: list[Address] = [(client_host, client_port)]
        if gcs_port is not None and (client_host, client_port) != (LOCALHOST, gcs_port):
            self.peers.append((LOCALHOST, gcs_port))
        self._n_fixed_peers = len(self.peers)
        self._parsers: dict[Address, mavlink2.MAVLink] = {}
        self._outbox: list[tuple[float, int, bytes]] = []  # (due, seq, datagram) heap
        self._inbox: list[tuple[float, int, bytes, Address]] = []  # delayed, heap
        self._inbox_ready: list[tuple[bytes, Address]] = []
        self._queue_seq = 0

    @property
    def bound_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # --- outbound ------------------------------------------------------------------------

    def send(self, messages: Iterable[Message], now_s: float) -> None:
        """Encode, drop (loss_out), pack into datagrams and send or queue (latency)."""
        if not self.outbound_enabled:
            n = sum(1 for _ in messages)
            self.counters.msgs_blocked_out += n
            return
        chunks: list[bytes] = []
        size = 0
        for msg in messages:
            data = msg.pack(self.encoder)
            # pack() stamps the current seq but only MAVLink.send() advances it; we send ourselves.
            self.encoder.seq = (self.encoder.seq + 1) % 256
            self.counters.msgs_out += 1
            if self.loss_out > 0.0 and self._rng.random() < self.loss_out:
                self.counters.msgs_dropped_out += 1
                continue
            if size + len(data) > MAX_DATAGRAM_BYTES and chunks:
                self._emit(b"".join(chunks), now_s)
                chunks, size = [], 0
            chunks.append(data)
            size += len(data)
        if chunks:
            self._emit(b"".join(chunks), now_s)

    def _emit(self, datagram: bytes, now_s: float) -> None:
        if self.latency_s > 0.0:
            self._queue_seq += 1
            heapq.heappush(self._outbox, (now_s + self.latency_s, self._queue_seq, datagram))
        else:
            self._sendto_peers(datagram)

    def _sendto_peers(self, datagram: bytes) -> None:
        for peer in self.peers:
            try:
                self.sock.sendto(datagram, peer)
                self.counters.datagrams_out += 1
            except OSError:
                # ECONNREFUSED from an earlier ICMP, or a full buffer: UDP is lossy anyway.
                self.counters.send_errors += 1

    # --- inbound -------------------------------------------------------------------------

    def receive(self, now_s: float) -> list[tuple[Message, Address]]:
        """Read all waiting datagrams; return the messages that are due now."""
        while True:
            try:
                datagram, addr = self.sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # Linux reports an earlier ICMP port-unreachable here: not data, ignore.
                continue
            self.counters.datagrams_in += 1
            if not self.inbound_enabled or (self.loss_in > 0.0 and self._rng.random() < self.loss_in):
                self.counters.datagrams_dropped_in += 1
                continue
            if self.latency_s > 0.0:
                self._queue_seq += 1
                heapq.heappush(self._inbox, (now_s + self.latency_s, self._queue_seq, datagram, addr))
            else:
                self._inbox_ready.append((datagram, addr))
        return self._drain_inbox(now_s)

    def _drain_inbox(self, now_s: float) -> list[tuple[Message, Address]]:
        ready = self._inbox_ready
        self._inbox_ready = []
        while self._inbox and self._inbox[0][0] <= now_s:
            _, _, datagram, addr = heapq.heappop(self._inbox)
            ready.append((datagram, addr))
        out: list[tuple[Message, Address]] = []
        for datagram, addr in ready:
            out.extend((msg, addr) for msg in self._parse(datagram, addr))
        return out

    def _parse(self, datagram: bytes, addr: Address) -> list[Message]:
        parser = self._parsers.get(addr)
        if parser is None:
            if len(self._parsers) >= _MAX_PARSERS:
                self._parsers.pop(next(iter(self._parsers)))
            parser = self._parsers[addr] = self._new_parser()
        try:
            msgs = parser.parse_buffer(datagram) or []
        except Exception as exc:  # pymavlink raises on some malformed input despite robust mode
            self.counters.bad_messages_in += 1
            self.counters.bad_bytes_in += len(datagram)
            LOG.debug("vehicle %d: unparseable datagram from %s: %s", self.system_id, addr, exc)
            self._parsers[addr] = self._new_parser()
            return []
        leftover = parser.buf_len()
        if leftover:
            # A datagram carries whole messages: a partial one at its end is garbage, and must
            # not swallow the start of the next datagram.
            self.counters.bad_messages_in += 1
            self.counters.bad_bytes_in += leftover
            _reset_parser(parser)
        good: list[Message] = []
        for msg in msgs:
            if isinstance(msg, mavlink2.MAVLink_bad_data):
                reason = getattr(msg, "reason", "")
                if "ignature" in reason or "nsigned" in reason:
                    self.counters.unsigned_rejected_in += 1
                    if not _is_signed(msg.get_msgbuf()):
                        # A signed frame was counted by its reason in _check_signature.
                        self.counters.signing_unsigned_in += 1
                else:
                    self.counters.bad_messages_in += 1
                    self.counters.bad_bytes_in += len(msg.get_msgbuf())
                continue
            good.append(msg)
        self.counters.msgs_in += len(good)
        if good and addr not in self.peers:
            # Answer whoever talks to us (PX4 does the same on its links); bounded, oldest
            # learned peer first out, the configured client and GCS ports stay.
            if len(self.peers) >= self._n_fixed_peers + MAX_LEARNED_PEERS:
                del self.peers[self._n_fixed_peers]
            self.peers.append(addr)
        return good

    def _new_parser(self) -> mavlink2.MAVLink:
        check = self._check_signature if self.signature_check is not None else None
        return _new_parser(self._signing_key, check)

    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        assert self.signature_check is not None
        status = self.signature_check.check(msgbuf, src_system, src_component)
        counter = _REFUSAL_COUNTERS.get(status)
        if counter is not None:
            setattr(self.counters, counter, getattr(self.counters, counter) + 1)
        return status is SigningStatus.OK

    # --- time ----------------------------------------------------------------------------

    def service(self, now_s: float) -> list[tuple[Message, Address]]:
        """Send delayed datagrams that are due; return delayed inbound messages now due."""
        while self._outbox and self._outbox[0][0] <= now_s:
            _, _, datagram = heapq.heappop(self._outbox)
            if self.outbound_enabled:
                self._sendto_peers(datagram)
        if self._inbox and self._inbox[0][0] <= now_s:
            return self._drain_inbox(now_s)
        return []

    def next_due_s(self) -> float | None:
        """Earliest time a queued datagram falls due, or None."""
        times = [q[0][0] for q in (self._outbox, self._inbox) if q]
        return min(times) if times else None
