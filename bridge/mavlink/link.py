"""The one module that owns pymavlink connections: receiving, dispatch, commands, streaming.

`VehicleLink` wraps one pymavlink connection to one vehicle. A reader receives every message
(for `udpin:` links the process's one reader thread, `bridge.mavlink.reader`; otherwise a thread
of the link's own), keeps only those from the vehicle's own system id (others are counted per system id
and ignored) and, on `udpin:`, from the one address the vehicle speaks from, writes it to the optional `.tlog`, and dispatches it through a table from message
type to handler; an unknown type is noted once, a handler that raises is logged and the loop
goes on (rate-limited: the first failure of each kind at once, then one line per
`FAILURE_LOG_INTERVAL_S` with the count, so malformed frames cannot flood the log). The latest typed telemetry (see `bridge.mavlink.codecs`) is kept with its receive time.

On a `udpin:` link the reader takes one datagram at a time (pymavlink alone reads UDP as a
byte stream, so a datagram with a damaged length field would swallow the start of the next
one): a partial frame left at a datagram's end is counted as bad data and dropped. It also
replaces pymavlink's "reply to whoever sent anything" with "reply to whoever sent an accepted
message": a spoofer or a garbage sender does not become a destination of our setpoints.

With a `LinkSigning` (`bridge.mavlink.signing`) every message we send is MAVLink 2 signed and, when
signing is required, unsigned or wrongly signed inbound messages are rejected and counted
(`LinkStats.signing_rejected`, and by reason: `signing_unsigned_rejected`, `signing_forged`,
`signing_replayed`, ...). Inbound signatures are judged by `signing.SignatureVerifier`, which
checks the signature before it touches any timestamp state, so a forged frame cannot jam the link.

`VehicleLink.command` sends a COMMAND_LONG and waits for its COMMAND_ACK with a timeout and
a bounded number of retries (the `confirmation` field counts them, as the protocol asks).

Setpoints are streamed by `bridge.mavlink.streamer` (`SetpointStreamer`), at a steady rate and
with an expiry; the link holds each one in a `StreamSlot`.

Every wait uses the injected monotonic clock for deadlines. `.tlog` timestamps are wall-clock
microseconds, because that is the format (and the only use of wall time here).
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from bridge.errors import CommandRejectedError, LinkTimeoutError
from bridge.mavlink import codecs
from bridge.mavlink import mission_items
from bridge.mavlink import signing as mav_signing
from bridge.mavlink.reader import DATAGRAM_READER, drain
from bridge.mavlink.shared_port import MAVLINK2_SIGNED_FLAG, SharedUdpPort
from bridge.mavlink.codecs import CommandAck, CommandLong, MavAutopilot, MavResult, MavType, PositionTargetLocalNed
from bridge.mavlink.stats import LinkStats as LinkStats
from bridge.mavlink.stats import Stamped as Stamped
from bridge.mavlink.stats import TokenBucket, WarningBudget
from bridge.mavlink.streamer import SetpointLatency, StreamSlot
from bridge.mavlink.timesync import LATENCY_WINDOW_S, RoundTrips
from bridge.mavlink.udp import check_udp_port_free

LOG = logging.getLogger(__name__)

Clock = Callable[[], float]

#: Our own MAVLink identity: a GCS-like system id and MAV_COMP_ID_MISSIONPLANNER.
SOURCE_SYSTEM_ID = 255
SOURCE_COMPONENT_ID = 190
#: How long the reader waits on the socket before checking whether it should stop.
READ_POLL_S = 0.05
#: How many of the vehicle's recent STATUSTEXT lines a link keeps (prearm reasons, warnings).
STATUSTEXT_KEPT = 32
#: Wait before asking again after MAV_RESULT_TEMPORARILY_REJECTED.
TEMPORARY_REJECTION_WAIT_S = 0.3
#: A vehicle silent this long may speak again from another UDP address (reboot, new route).
ADDRESS_HOLD_S = 2.0
#: What pymavlink's robust parser says of a message it rejected for its signature.
_SIGNATURE_REJECT_REASON = "Invalid signature"
#: A repeated handler or parser failure is logged at most once per this long, with its count.
FAILURE_LOG_INTERVAL_S = 10.0
#: How much of an exception's text a log line quotes (it may echo what a frame carried).
FAILURE_TEXT_CHARS = 200
#: Which `LinkStats` counter each refusing signature verdict adds to.
_VERDICT_COUNTERS = {
    mav_signing.SignatureVerdict.FORGED: "signing_forged",
    mav_signing.SignatureVerdict.REPLAYED: "signing_replayed",
    mav_signing.SignatureVerdict.STALE: "signing_stale",
    mav_signing.SignatureVerdict.FUTURE: "signing_future",
    mav_signing.SignatureVerdict.STREAMS_FULL: "signing_streams_full",
}
#: ADSB_VEHICLE's message id, and unknown aircraft's reports a `udpin:` link decodes per second
#: (a token bucket of TRAFFIC_BURST): a receiver hears a few dozen aircraft at 2 Hz, while a
#: spoofer on 1090 MHz (which the autopilot relays) can send 20,000 reports a second, and pymavlink
#: decoding each on the reader thread took the planner's CPU (whole control step p99 over its
#: 100 ms period). The excess is shed from the raw datagram before pymavlink sees it; reports of
#: the mission's own aircraft (`prioritise_traffic`) are never shed.
ADSB_VEHICLE_MSG_ID = 246
TRAFFIC_REPORTS_PER_S = 200.0
TRAFFIC_BURST = 200.0
#: Evidence of two senders of one system id before it is called so (`second_sender`): frames
#: from a second address, or frames older than their predecessor (a share of all received too).
SECOND_SENDER_FRAMES = 5
SECOND_SENDER_SHARE = 0.05
#: Second addresses remembered per link (a flood of addresses is counted, not remembered).
OTHER_SENDERS_KEPT = 16

#: Mission-protocol messages (fence and rally transfers) a link keeps until a transfer takes them: a
#: transfer waits for one at a time, so a few suffice; a flood beyond it drops the oldest.
MISSION_INBOX = 64
#: Received but not needed by the controller: handled by doing nothing, off the "unknown" note.
IGNORED_TYPES = ("ATTITUDE", "BATTERY_STATUS", "ALTITUDE", "VFR_HUD", "PING", "SYSTEM_TIME")


class VehicleLink:
    """One MAVLink connection to one vehicle (see the module docstring)."""

    def __init__(
        self,
        name: str,
        url: str,
        *,
        system_id: int,
        component_id: int = 1,
        clock: Clock = time.monotonic,
        tlog_path: Path | None = None,
        source_system: int = SOURCE_SYSTEM_ID,
        source_component: int = SOURCE_COMPONENT_ID,
        signing: mav_signing.LinkSigning | None = None,
        shared: SharedUdpPort | None = None,
    ) -> None:
        self.name = name
        self.url = url
        self.system_id = system_id
        self.component_id = component_id
        self.clock = clock
        self.tlog_path = tlog_path
        self.source_system = source_system
        self.source_component = source_component
        self.signing = signing
        self.shared = shared
        """The endpoint this link shares with other vehicles (by system id), or None: its own."""
        self.stats = LinkStats()
        self.log = LOG.getChild(name)
        #: A read-only observe feed takes traffic from any system id; a vehicle link does not.
        self.accept_any_system = False

        self._conn: Any = None
        self._tlog: BinaryIO | None = None
        self._send_lock = threading.Lock()
        self._command_lock = threading.Lock()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        """The reader thread of a link that is not `udpin:`."""
        self._server_sock: Any = None
        """A `udpin:` link's socket while the process's reader serves it."""
        self._acks: list[Stamped[CommandAck]] = []
        self._latest: dict[str, Stamped[Any]] = {}
        self._last_rx_s: float | None = None
        self._vehicle_addr: tuple[str, int] | None = None
        self._unknown_types: set[str] = set()
        self._last_seq: dict[int, int] = {}
        self._other_senders: Counter[tuple[str, int]] = Counter()
        """Addresses refused for sending as this vehicle while it was live at its own (bounded)."""
        self._traffic_listeners: list[Callable[[VehicleLink, Stamped[codecs.TrafficReport]], None]] = []
        self._stream = StreamSlot(self.log)
        self._params: dict[str, Stamped[codecs.ParamValue]] = {}
        self._statustexts: deque[Stamped[str]] = deque(maxlen=STATUSTEXT_KEPT)
        self._round_trips = RoundTrips()
        self._mission_inbox: deque[Stamped[mission_items.MissionMessage]] = deque(maxlen=MISSION_INBOX)
        self._mission_lock = threading.Lock()
        """Held by the one mission transfer running on this link (`mission_transfer`)."""
        self._verifier: mav_signing.SignatureVerifier | None = None
        self._traffic_known: frozenset[int] = frozenset()
        self._traffic_budget = TokenBucket(TRAFFIC_REPORTS_PER_S, TRAFFIC_BURST)
        self._failure_budget = WarningBudget(FAILURE_LOG_INTERVAL_S)
        self._dispatch: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "GLOBAL_POSITION_INT": self._store("global", codecs.decode_global_position),
            "LOCAL_POSITION_NED": self._store("local", codecs.decode_local_position),
            "HOME_POSITION": self._store("home", codecs.decode_home_position),
            "GPS_RAW_INT": self._store("gps", codecs.decode_gps_raw),
            "SYS_STATUS": self._store("sys_status", codecs.decode_sys_status),
            "EXTENDED_SYS_STATE": self._store("ext_state", codecs.decode_extended_sys_state),
            "AUTOPILOT_VERSION": self._store("version", codecs.decode_autopilot_version),
            "COMMAND_ACK": self._on_command_ack,
            "ADSB_VEHICLE": self._on_adsb,
            "PARAM_VALUE": self._on_param_value,
            "STATUSTEXT": self._on_statustext,
            "TIMESYNC": self._on_timesync,
            "MISSION_REQUEST_INT": self._mission(mission_items.decode_mission_request),
            "MISSION_REQUEST": self._mission(mission_items.decode_mission_request),
            "MISSION_COUNT": self._mission(mission_items.decode_mission_count),
            "MISSION_ITEM_INT": self._mission(mission_items.decode_mission_item_int),
            "MISSION_ACK": self._mission(mission_items.decode_mission_ack),
            **dict.fromkeys(IGNORED_TYPES, _ignore),
        }

    # --- lifecycle ---------------------------------------------------------------------------
    def open(self) -> VehicleLink:
        """Open the connection and start the reader thread; returns self."""
        from pymavlink import mavutil

        if self.shared is not None:
            self._conn = self.shared.attach(self)  # its frames routed here by system id
        else:
            check_udp_port_free(self.url)
            self._conn = mavutil.mavlink_connection(
                self.url,
                source_system=self.source_system,
                source_component=self.source_component,
                dialect="common",
                robust_parsing=True,
                autoreconnect=False,
            )
        # MAVLink 2 from the start. pymavlink would switch on the first 0xFD byte it reads and
        # then replace `conn.mav`, losing any signing set up on it; do that switch now instead.
        self._conn.auto_mavlink_version(b"\xfd")
        self._conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
        if self.signing is not None:
            self._verifier = mav_signing.configure_connection(
                self._conn,
                self.signing,
                max_streams=mav_signing.MAX_SIGNING_STREAMS_OBSERVE
                if self.accept_any_system
                else mav_signing.MAX_SIGNING_STREAMS,
                on_verdict=self._count_verdict,
            )
            # The fingerprint, never the key: it says which key is in use and nothing more.
            self.log.info(
                "MAVLink 2 signing on (key %s, %s)",
                self.signing.key.fingerprint,
                "unsigned telemetry refused" if self.signing.require else "unsigned accepted",
            )
        if self.tlog_path is not None:
            self.tlog_path.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = self.tlog_path.open("wb")
        if self.shared is not None:
            pass  # the endpoint's reader routes this vehicle's frames to `_on_datagram`
        elif _is_udp_server(self._conn):
            # One thread and one selector for every udpin link of the process (bridge.mavlink.reader).
            self._server_sock = self._conn.port
            DATAGRAM_READER.add(self._server_sock, self._on_readable)
        else:
            self._reader = threading.Thread(target=self._read_loop, name=f"mav-rx-{self.name}", daemon=True)
            self._reader.start()
        return self

    def close(self) -> None:
        """Stop the reader, close the socket and the tlog."""
        self._stop.set()
        if self.shared is not None and self._conn is not None:
            self.shared.detach(self)  # no frame reaches this link after it returns
        if self._server_sock is not None:
            DATAGRAM_READER.remove(self._server_sock)  # its callback has returned for good
            self._server_sock = None
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        with self._send_lock:
            if self._conn is not None:
                try:
                    self._conn.close()
                except OSError:
                    pass
                self._conn = None
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None
        for kind, quiet in self._failure_budget.drain().items():
            self.log.warning("%s failed %d more times since its last log line (not logged one by one)", kind, quiet)

    def reading(self) -> bool:
        """Whether something is reading this link now: the process's reader serving its `udpin:`
        socket, or its own reader thread alive."""
        if self.shared is not None:
            return self._conn is not None and self.shared.serving()
        if self._server_sock is not None:
            return DATAGRAM_READER.serving(self._server_sock)
        return self._reader is not None and self._reader.is_alive()

    def __enter__(self) -> VehicleLink:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- receiving ---------------------------------------------------------------------------
    def add_traffic_listener(self, listener: Callable[[VehicleLink, Stamped[codecs.TrafficReport]], None]) -> None:
        """Call `listener(link, stamped_report)` from the reader thread for every ADSB_VEHICLE."""
        self._traffic_listeners.append(listener)

    def prioritise_traffic(self, addresses: frozenset[int]) -> None:
        """ICAO addresses whose ADSB_VEHICLE reports are never shed (the mission's aircraft)."""
        self._traffic_known = frozenset(addresses)

    def _shed_traffic(self, datagram: bytes) -> list[bytes | tuple[int, int, int]]:
        """`datagram` cut into runs of frames to decode (bytes) and the unknown aircraft's
        ADSB_VEHICLE frames shed beyond the budget (TRAFFIC_REPORTS_PER_S), each as its
        (system id, component id, sequence), in the datagram's order; read from the raw MAVLink 2
        headers: no decode, a few microseconds a frame. Anything it cannot walk (MAVLink 1,
        damage) is one run, left whole for pymavlink to judge."""
        if len(datagram) < 12 or datagram[0] != 0xFD:
            return [datagram]
        now_s = self.clock()
        out: list[bytes | tuple[int, int, int]] = []
        run_from = 0
        at = 0
        n = len(datagram)
        while at < n:
            if datagram[at] != 0xFD or at + 12 > n:
                return [datagram]  # not a clean run of MAVLink 2 frames: pymavlink judges it whole
            length = datagram[at + 1]
            end = at + 12 + length + (13 if datagram[at + 2] & MAVLINK2_SIGNED_FLAG else 0)
            if end > n:
                return [datagram]
            msg_id = datagram[at + 7] | datagram[at + 8] << 8 | datagram[at + 9] << 16
            if msg_id == ADSB_VEHICLE_MSG_ID:
                icao = int.from_bytes((datagram[at + 10 : at + 10 + min(4, length)] + b"\0\0\0\0")[:4], "little")
                if icao not in self._traffic_known and not self._traffic_budget.take(now_s):
                    if at > run_from:
                        out.append(datagram[run_from:at])
                    out.append((datagram[at + 5], datagram[at + 6], datagram[at + 4]))
                    run_from = end
            at = end
        if run_from == 0:
            return [datagram]
        if run_from < n:
            out.append(datagram[run_from:])
        return out

    def _shed(self, system_id: int, component_id: int, seq: int) -> None:
        """A shed frame: counted, and its sequence taken, so that it is not counted as lost."""
        self.stats.traffic_shed += 1
        if system_id == self.system_id:
            self._last_seq[component_id] = seq

    def _read_loop(self) -> None:
        """The reader thread of a link that is not `udpin:` (pymavlink's own framing)."""
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(blocking=True, timeout=READ_POLL_S)
            except (OSError, ValueError) as exc:
                if self._stop.is_set():
                    return
                self.log.warning("receive failed: %s", exc)
                time.sleep(READ_POLL_S)
                continue
            except Exception as exc:  # a corrupt frame must never kill the reader
                self.stats.bad_data += 1
                self.stats.parse_errors += 1
                self._log_failure("pymavlink parsing a frame", exc)
                continue
            if msg is not None:
                self._handle(msg)

    def _on_readable(self) -> None:
        """`udpin:` links, from the process's reader thread: every datagram waiting on the socket,
        one at a time (see the module docstring), at most `reader.DATAGRAMS_PER_WAKE` before the other
        links get their turn."""
        sock = self._server_sock
        if sock is not None:
            drain(sock, self._on_datagram, self.log)

    def _on_datagram(self, datagram: bytes, addr: tuple[str, int]) -> None:
        if self._conn is None:
            return  # a shared endpoint's frame for a link not yet open, or closing
        self.stats.datagrams_in += 1
        if datagram[:1] == b"\xfd" and len(datagram) > 2 and not datagram[2] & MAVLINK2_SIGNED_FLAG:
            self.stats.unsigned_in += 1  # an autopilot that cannot sign shows here (PX4 v1.17)
        accepted = False
        for part in self._shed_traffic(datagram):
            if isinstance(part, tuple):
                self._shed(*part)
                continue
            for msg in self._parse_datagram(part):
                accepted = self._handle(msg, addr) or accepted  # every one, in order
        if accepted:
            self._learn_peer(addr)

    def _parse_datagram(self, datagram: bytes) -> list[Any]:
        mav = self._conn.mav
        try:
            msgs = mav.parse_buffer(datagram) or []
        except Exception as exc:  # pymavlink raises on some input even when robust
            self.stats.bad_data += 1
            self.stats.parse_errors += 1
            self._log_failure("pymavlink parsing a datagram", exc)
            _reset_parser(mav)
            return []
        if mav.buf_len():
            # A datagram carries whole frames: a partial one at its end is damage, and must
            # not be joined to the start of the next datagram.
            self.stats.bad_data += 1
            _reset_parser(mav)
        return msgs

    def _from_vehicle_address(self, addr: tuple[str, int]) -> bool:
        """Pin the vehicle to the UDP address it speaks from; a new one only after it went quiet.

        The vehicle's own messages come from one socket (PX4 binds it); a second sender using
        its system id while the first is live is a spoofer (or a misrouted copy). A vehicle that
        has been silent for `ADDRESS_HOLD_S` may come back from elsewhere (a reboot, a router).
        """
        now_s = self.clock()
        if self._vehicle_addr is not None and addr != self._vehicle_addr:
            if self._last_rx_s is not None and now_s - self._last_rx_s < ADDRESS_HOLD_S:
                return False
            self.log.warning("vehicle now speaks from %s:%d (was %s:%d)", *addr, *self._vehicle_addr)
        self._vehicle_addr = addr
        return True

    def _learn_peer(self, addr: tuple[str, int]) -> None:
        # pymavlink's udpin replies to every address in `clients`; only senders of accepted
        # messages (own system id, signed when required) are added, here instead of in recv.
        conn = self._conn
        with self._send_lock:
            if conn is None:
                return
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()

    def _handle(self, msg: Any, addr: tuple[str, int] | None = None) -> bool:
        """Count, filter and dispatch one message (from UDP address `addr`); True if accepted."""
        msg_type = msg.get_type()
        if msg_type == "BAD_DATA" and _SIGNATURE_REJECT_REASON in str(getattr(msg, "reason", "")):
            self.stats.signing_rejected += 1
            if not _is_signed_frame(bytes(getattr(msg, "data", b""))):
                self.stats.signing_unsigned_rejected += 1
            return False
        if msg_type in ("BAD_DATA", "UNKNOWN"):
            self.stats.bad_data += 1
            return False
        if not self.accept_any_system and msg.get_srcSystem() != self.system_id:
            # Traffic from a system id the mission does not name on this link.
            self.stats.foreign_system += 1
            assert self.stats.foreign_by_system is not None
            self.stats.foreign_by_system[msg.get_srcSystem()] += 1
            return False
        if addr is not None and not self.accept_any_system and not self._from_vehicle_address(addr):
            # The vehicle's id from a second address while the vehicle is alive at its first.
            self.stats.foreign_address += 1
            if addr in self._other_senders or len(self._other_senders) < OTHER_SENDERS_KEPT:
                self._other_senders[addr] += 1
            return False
        now_s = self.clock()
        self._last_rx_s = now_s
        self._count_sequence(msg)
        self.stats.received += 1
        assert self.stats.received_by_type is not None
        self.stats.received_by_type[msg_type] += 1
        self._write_tlog(msg)
        handler = self._dispatch.get(msg_type)
        if handler is None:
            if msg_type not in self._unknown_types:
                self._unknown_types.add(msg_type)
                self.log.debug("no handler for %s (noted once)", msg_type)
            return True
        try:
            handler(msg, now_s)
        except Exception as exc:  # a failing handler is logged (rate-limited) and the loop goes on
            self.stats.handler_errors += 1
            self._log_failure(f"handler for {msg_type}", exc)
        return True

    def _log_failure(self, kind: str, exc: BaseException) -> None:
        """A warning for the first failure of `kind`, then one line per FAILURE_LOG_INTERVAL_S
        carrying how many were kept quiet; the traceback only at debug level."""
        quiet = self._failure_budget.note(kind, self.clock())
        if quiet is None:
            self.stats.warnings_suppressed += 1
            return
        self.log.warning(
            "%s failed: %s: %s (%d more since the last such line; at most one per %.0f s)",
            kind,
            type(exc).__name__,
            str(exc)[:FAILURE_TEXT_CHARS],
            quiet,
            FAILURE_LOG_INTERVAL_S,
        )
        self.log.debug("%s failed", kind, exc_info=exc)

    def _count_verdict(self, verdict: mav_signing.SignatureVerdict) -> None:
        """`SignatureVerifier`'s verdict on one signed frame (reader thread), into LinkStats."""
        counter = _VERDICT_COUNTERS.get(verdict)
        if counter is not None:
            setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        if self._verifier is not None:
            self.stats.signing_streams_evicted = self._verifier.evicted

    def signing_streams(self) -> int:
        """How many signed (link id, system, component) streams the link remembers (0 unsigned)."""
        return 0 if self._verifier is None else self._verifier.stream_count

    def _count_sequence(self, msg: Any) -> None:
        # One 8-bit sequence per sending component; a gap of k means k messages lost
        # (a reordered or repeated frame shows as a gap of ~255 and is not counted).
        key = msg.get_srcComponent()
        seq = msg.get_seq()
        last = self._last_seq.get(key)
        self._last_seq[key] = seq
        if last is not None:
            gap = (seq - last - 1) & 0xFF
            if gap < 128:
                self.stats.sequence_lost += gap
            elif gap != 0xFF:  # older than its predecessor (0xFF: the same frame again)
                self.stats.sequence_backwards += 1

    def second_sender(self) -> str | None:
        """Why this vehicle's system id looks like two vehicles' (two configured alike: a classic
        field mistake), or None: the id heard from a second address while the vehicle is live at
        its first, or its MAVLink sequence numbers interleaving (two senders behind one router
        or radio, which share an address)."""
        where = self.url if self.shared is None else f"{self.url} (shared)"
        refused = sum(self._other_senders.values())
        if refused >= SECOND_SENDER_FRAMES and self._vehicle_addr is not None:
            others = ", ".join(f"{h}:{p} ({n} frames)" for (h, p), n in self._other_senders.most_common(3))
            return (
                f"system id {self.system_id} on {where} is sent from two places: {self._vehicle_addr[0]}:"
                f"{self._vehicle_addr[1]} (taken) and {others}: two vehicles configured with system id "
                f"{self.system_id}, or a spoofer"
            )
        back, got = self.stats.sequence_backwards, self.stats.received
        if back >= SECOND_SENDER_FRAMES and back >= SECOND_SENDER_SHARE * got:
            return (
                f"system id {self.system_id} on {where}: its MAVLink sequence numbers interleave ({back} of {got} "
                f"frames older than the one before): two vehicles configured with system id {self.system_id}"
            )
        return None

    def _store(self, key: str, decode: Callable[[Any], Any]) -> Callable[[Any, float], None]:
        def handler(msg: Any, now_s: float) -> None:
            value = decode(msg)
            with self._cond:
                self._latest[key] = Stamped(value, now_s)
                self._cond.notify_all()

        return handler

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        if msg.get_srcComponent() != self.component_id:
            return  # a camera or gimbal on the same vehicle: not the autopilot
        self.stats.heartbeats_received += 1
        value = codecs.decode_heartbeat(msg)
        with self._cond:
            self._latest["heartbeat"] = Stamped(value, now_s)
            self._cond.notify_all()

    def _on_command_ack(self, msg: Any, now_s: float) -> None:
        with self._cond:
            self._acks.append(Stamped(codecs.decode_command_ack(msg), now_s))
            del self._acks[:-32]  # only recent acks matter
            self._cond.notify_all()

    def _on_adsb(self, msg: Any, now_s: float) -> None:
        report = Stamped(codecs.decode_traffic_report(msg), now_s)
        for listener in self._traffic_listeners:
            listener(self, report)

    def _on_statustext(self, msg: Any, now_s: float) -> None:
        text = msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) else str(msg.text)
        text = text.rstrip("\x00")
        with self._cond:
            self._statustexts.append(Stamped(text, now_s))
        self.log.info("vehicle says: %s", text)

    def _on_param_value(self, msg: Any, now_s: float) -> None:
        value = codecs.decode_param_value(msg)
        with self._cond:
            self._params[value.name] = Stamped(value, now_s)
            self._cond.notify_all()

    def _on_timesync(self, msg: Any, now_s: float) -> None:
        """An answer to our TIMESYNC (tc1 set, ts1 = our stamp) gives one round trip; the
        autopilot's own requests (tc1 = 0) need no answer from an offboard controller."""
        if int(msg.tc1) == 0:
            return
        with self._cond:
            if self._round_trips.answer(int(msg.ts1), now_s):  # else not ours, or answered twice
                self.stats.timesync_answered += 1

    # --- the mission protocol (fence and rally; `bridge.mavlink.mission_transfer` runs it) ----------
    def _mission(self, decode: Callable[[Any], mission_items.MissionMessage]) -> Callable[[Any, float], None]:
        def handler(msg: Any, now_s: float) -> None:
            value = decode(msg)
            with self._cond:
                self._mission_inbox.append(Stamped(value, now_s))
                self._cond.notify_all()

        return handler

    @property
    def mission_lock(self) -> threading.Lock:
        """Held by a mission transfer for its whole exchange: one at a time per link."""
        return self._mission_lock

    def clear_mission_inbox(self) -> None:
        """Forget mission-protocol messages received so far (a transfer starts afresh)."""
        with self._cond:
            self._mission_inbox.clear()

    def next_mission_message(self, *, deadline_s: float) -> mission_items.MissionMessage | None:
        """The oldest mission-protocol message not yet taken, waiting until `deadline_s` (this
        link's clock); None when none came by then."""
        with self._cond:
            while not self._mission_inbox:
                remaining = deadline_s - self.clock()
                if remaining <= 0:
                    return None
                self._cond.wait(min(remaining, READ_POLL_S * 2))
            return self._mission_inbox.popleft().value

    def send_mission_count(self, count: int, mission_type: int) -> None:
        """MISSION_COUNT: the start of an upload of `count` items."""
        self._send(lambda mav: mav.mission_count_encode(self.system_id, self.component_id, count, mission_type))

    def send_mission_item(self, seq: int, item: mission_items.MissionItem, mission_type: int) -> None:
        """MISSION_ITEM_INT number `seq` of an upload."""
        self._send(
            lambda mav: mav.mission_item_int_encode(
                self.system_id,
                self.component_id,
                seq,
                item.frame,
                item.command,
                0,  # current
                0,  # autocontinue
                item.param1,
                item.param2,
                item.param3,
                item.param4,
                item.lat_e7,
                item.lon_e7,
                item.alt_m,
                mission_type,
            )
        )

    def send_mission_request_list(self, mission_type: int) -> None:
        """MISSION_REQUEST_LIST: the start of a download."""
        self._send(lambda mav: mav.mission_request_list_encode(self.system_id, self.component_id, mission_type))

    def send_mission_request(self, seq: int, mission_type: int) -> None:
        """MISSION_REQUEST_INT for item `seq` of a download."""
        self._send(lambda mav: mav.mission_request_int_encode(self.system_id, self.component_id, seq, mission_type))

    def send_mission_ack(self, result: int, mission_type: int) -> None:
        """MISSION_ACK: a download's end (or its refusal)."""
        self._send(lambda mav: mav.mission_ack_encode(self.system_id, self.component_id, result, mission_type))

    def send_mission_clear_all(self, mission_type: int) -> None:
        """MISSION_CLEAR_ALL of one list."""
        self._send(lambda mav: mav.mission_clear_all_encode(self.system_id, self.component_id, mission_type))

    def send_timesync(self) -> None:
        """Ask for one TIMESYNC round trip (PX4 and the built-in simulator answer it)."""
        now_s = self.clock()
        with self._cond:
            stamp_ns = self._round_trips.request(now_s)
        self.stats.timesync_sent += 1
        self._send(lambda mav: mav.timesync_encode(0, stamp_ns))

    def latency_s(self, *, window_s: float = LATENCY_WINDOW_S) -> float | None:
        """One-way link latency: half the largest TIMESYNC round trip of the last `window_s`
        (None before any answer). It includes the autopilot's own scheduling, so it bounds how
        old a message already is when it arrives."""
        now_s = self.clock()
        with self._cond:
            return self._round_trips.latency_s(now_s, window_s=window_s)

    def statustexts(self, *, since_s: float | None = None) -> list[str]:
        """The vehicle's recent STATUSTEXT lines (the last STATUSTEXT_KEPT), oldest first."""
        with self._cond:
            return [s.value for s in self._statustexts if since_s is None or s.received_s >= since_s]

    def param_set(
        self, name: str, value: float, *, param_type: codecs.MavParamType, timeout_s: float = 1.0, retries: int = 3
    ) -> float:
        """PARAM_SET `name` and return the value the vehicle then reports (its PARAM_VALUE).

        Resends on silence up to `retries` times; raises LinkTimeoutError when no PARAM_VALUE of
        `name` came back. The caller compares the returned value with what it asked for.
        """
        encoded = codecs.encode_param_value(value, param_type)
        return self._param_exchange(
            name,
            lambda mav: mav.param_set_encode(
                self.system_id, self.component_id, name.encode("ascii"), encoded, int(param_type)
            ),
            timeout_s=timeout_s,
            retries=retries,
        )

    def param_get(self, name: str, *, timeout_s: float = 1.0, retries: int = 3) -> float:
        """PARAM_REQUEST_READ `name`; returns its value. Raises LinkTimeoutError on silence."""
        return self._param_exchange(
            name,
            lambda mav: mav.param_request_read_encode(self.system_id, self.component_id, name.encode("ascii"), -1),
            timeout_s=timeout_s,
            retries=retries,
        )

    def _param_exchange(self, name: str, build: Callable[[Any], Any], *, timeout_s: float, retries: int) -> float:
        """Send what `build` makes until a PARAM_VALUE of `name` comes back: its value."""
        for attempt in range(retries + 1):
            sent_s = self.clock()
            if attempt:
                self.stats.command_retries += 1
            self._send(build)
            got = self._wait_param(name, sent_s=sent_s, timeout_s=timeout_s)
            if got is not None:
                return got.value
        raise LinkTimeoutError(f"PARAM_VALUE of {name} from {self.name}", timeout_s * (retries + 1))

    def _wait_param(self, name: str, *, sent_s: float, timeout_s: float) -> codecs.ParamValue | None:
        deadline = sent_s + timeout_s
        with self._cond:
            while True:
                got = self._params.get(name)
                if got is not None and got.received_s >= sent_s:
                    return got.value
                remaining = deadline - self.clock()
                if remaining <= 0:
                    return None
                self._cond.wait(min(remaining, READ_POLL_S * 2))

    def latest(self, key: str) -> Stamped[Any] | None:
        """The latest value of `key` ("heartbeat", "global", "local", "home", "gps", "sys_status", "ext_state", "version")."""
        with self._cond:
            return self._latest.get(key)

    def link_age_s(self) -> float | None:
        """Seconds since anything was received from the vehicle, or None if never."""
        last = self._last_rx_s
        return None if last is None else max(0.0, self.clock() - last)

    def sequence_lost(self) -> int:
        """Messages lost on the way in, counted from gaps in the vehicle's MAVLink sequence numbers."""
        return self.stats.sequence_lost

    def wait_for(self, key: str, *, timeout_s: float, newer_than_s: float | None = None) -> Stamped[Any]:
        """Wait until `latest(key)` exists (and was received after `newer_than_s`)."""
        deadline = self.clock() + timeout_s
        with self._cond:
            while True:
                value = self._latest.get(key)
                if value is not None and (newer_than_s is None or value.received_s > newer_than_s):
                    return value
                remaining = deadline - self.clock()
                if remaining <= 0:
                    raise LinkTimeoutError(f"{key} from {self.name} ({self.url})", timeout_s)
                self._cond.wait(min(remaining, READ_POLL_S * 2))

    def wait_until(self, predicate: Callable[[], bool], *, what: str, timeout_s: float) -> None:
        """Wait until `predicate()` holds, re-checked on every received message."""
        deadline = self.clock() + timeout_s
        with self._cond:
            while not predicate():
                remaining = deadline - self.clock()
                if remaining <= 0:
                    raise LinkTimeoutError(f"{what} on {self.name}", timeout_s)
                self._cond.wait(min(remaining, READ_POLL_S * 2))

    # --- sending -----------------------------------------------------------------------------
    def _send(self, build: Callable[[Any], Any]) -> None:
        with self._send_lock:
            if self._conn is None:
                return
            msg = build(self._conn.mav)
            if self.signing is not None:
                # pymavlink adds one tick (10 us) per message; pinned to the wall clock here, so a
                # planner restarted after a long flight is never behind its predecessor's stamps,
                # and past the newest stamp we accepted (pymavlink's own check did that; ours
                # bounds it to a minute ahead), as the signing spec asks. Here, under the send
                # lock, rather than in the reader thread, so no increment is lost to a race.
                signing = self._conn.mav.signing
                newest = 0 if self._verifier is None else self._verifier.newest_accepted_ticks
                signing.timestamp = max(signing.timestamp, mav_signing.signing_timestamp(), newest)
            self._conn.mav.send(msg)
            self.stats.sent += 1
            self._write_tlog(msg)

    def _write_tlog(self, msg: Any) -> None:
        tlog = self._tlog
        if tlog is None:
            return
        # The .tlog format: a big-endian uint64 of wall-clock microseconds, then the raw frame.
        try:
            tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(msg.get_msgbuf()))
        except (ValueError, OSError):
            pass  # closed while shutting down

    def send_heartbeat(self) -> None:
        """Our own HEARTBEAT (as an onboard controller, so PX4 sees a live offboard client)."""
        self._send(
            lambda mav: mav.heartbeat_encode(
                int(MavType.ONBOARD_CONTROLLER),
                int(MavAutopilot.INVALID),
                0,
                0,
                4,  # MAV_STATE_ACTIVE
            )
        )

    def send_setpoint(self, setpoint: PositionTargetLocalNed) -> None:
        """Send one SET_POSITION_TARGET_LOCAL_NED now."""
        self._send(lambda mav: mav.set_position_target_local_ned_encode(*setpoint.as_args()))
        now_s = self.clock()
        self.stats.setpoints_sent += 1
        if self.stats.first_setpoint_s is None:
            self.stats.first_setpoint_s = now_s
        self.stats.last_setpoint_s = now_s

    def set_stream_setpoint(
        self,
        setpoint: PositionTargetLocalNed | None,
        *,
        expires_s: float | None = None,
        hold: Callable[[], PositionTargetLocalNed] | None = None,
        telemetry_s: float | None = None,
        step_s: float | None = None,
    ) -> None:
        """The setpoint the `SetpointStreamer` sends on every period (None: stop streaming);
        `StreamSlot.set` says what `expires_s`, `hold`, `telemetry_s` and `step_s` do."""
        self._stream.set(setpoint, expires_s=expires_s, hold=hold, telemetry_s=telemetry_s, step_s=step_s)

    @property
    def stream_latency(self) -> SetpointLatency:
        """Each new setpoint's delay from its telemetry and its control step to its first send."""
        return self._stream.latency

    @property
    def stream_setpoint(self) -> PositionTargetLocalNed | None:
        """The setpoint currently streamed (before its expiry), if any."""
        entry = self._stream.entry
        return None if entry is None else entry.setpoint

    @property
    def stream_expires_s(self) -> float | None:
        """The current setpoint's expiry (monotonic, this link's clock), None when not streaming."""
        entry = self._stream.entry
        return None if entry is None else entry.expires_s

    def setpoint_for_period(self, now_s: float) -> PositionTargetLocalNed | None:
        """What the streamer sends this period at `now_s`: the setpoint until its expiry, then a
        hold (counted in `LinkStats.setpoints_expired`); None when not streaming.

        Called once per period by `SetpointStreamer.tick`, so every call past the expiry counts.
        """
        setpoint, expired = self._stream.for_period(now_s, sent_s=self.clock())
        if expired:
            self.stats.setpoints_expired += 1
        return setpoint

    def send_command_long(self, cmd: CommandLong, *, confirmation: int = 0) -> None:
        """Send one COMMAND_LONG to the vehicle's autopilot, without waiting."""
        self._send(
            lambda mav: mav.command_long_encode(
                self.system_id, self.component_id, int(cmd.command), confirmation, *cmd.params
            )
        )
        self.stats.commands_sent += 1

    def command(
        self, cmd: CommandLong, *, timeout_s: float = 1.0, retries: int = 3, what: str | None = None
    ) -> CommandAck:
        """Send `cmd`, wait for its COMMAND_ACK; resend up to `retries` times on silence.

        Returns the final ack (IN_PROGRESS acks extend the wait). Raises LinkTimeoutError when
        no ack came after every try. The caller decides what a refusal means; see
        `command_checked`.
        """
        label = what or cmd.command.name
        with self._command_lock:
            for attempt in range(retries + 1):
                sent_s = self.clock()
                if attempt:
                    self.stats.command_retries += 1
                    self.log.info("no ack for %s, retry %d/%d", label, attempt, retries)
                self.send_command_long(cmd, confirmation=min(attempt, 255))
                ack = self._wait_ack(int(cmd.command), sent_s=sent_s, timeout_s=timeout_s)
                if ack is not None:
                    return ack
        raise LinkTimeoutError(f"COMMAND_ACK of {label} from {self.name}", timeout_s * (retries + 1))

    def command_checked(
        self, cmd: CommandLong, *, timeout_s: float = 1.0, retries: int = 3, what: str | None = None
    ) -> CommandAck:
        """`command`, raising CommandRejectedError unless the vehicle accepted it."""
        ack = self.command(cmd, timeout_s=timeout_s, retries=retries, what=what)
        for _ in range(retries):
            if ack.result != MavResult.TEMPORARILY_REJECTED:
                break
            # "Not now" (busy, still initialising): ask again shortly, a bounded number of times.
            self.stats.command_retries += 1
            time.sleep(TEMPORARY_REJECTION_WAIT_S)
            ack = self.command(cmd, timeout_s=timeout_s, retries=retries, what=what)
        if ack.result != MavResult.ACCEPTED:
            self.stats.commands_rejected += 1
            raise CommandRejectedError(self.name, what or cmd.command.name, ack.result_name)
        return ack

    def _wait_ack(self, command_id: int, *, sent_s: float, timeout_s: float) -> CommandAck | None:
        deadline = sent_s + timeout_s
        with self._cond:
            while True:
                for stamped in self._acks:
                    if stamped.value.command == command_id and stamped.received_s >= sent_s:
                        self._acks.remove(stamped)
                        if stamped.value.result == MavResult.IN_PROGRESS:
                            deadline = self.clock() + timeout_s  # still working on it
                            break
                        return stamped.value
                remaining = deadline - self.clock()
                if remaining <= 0:
                    return None
                self._cond.wait(min(remaining, READ_POLL_S * 2))


def _is_udp_server(conn: Any) -> bool:
    """True for a pymavlink `udpin:` connection (a bound socket that answers its senders)."""
    from pymavlink import mavutil

    return isinstance(conn, mavutil.mavudp) and bool(conn.udp_server)


def _is_signed_frame(frame: bytes) -> bool:
    """True for a MAVLink 2 frame whose header says it carries a signature."""
    return len(frame) > 2 and frame[0] == 0xFD and bool(frame[2] & MAVLINK2_SIGNED_FLAG)


def _reset_parser(mav: Any) -> None:
    """Drop whatever partial frame pymavlink's parser holds."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = 8  # HEADER_LEN_V1 + 2: pymavlink's initial expectation
    mav.have_prefix_error = False


def _ignore(msg: Any, now_s: float) -> None:
    """Handler for messages we receive on purpose but do not use."""
