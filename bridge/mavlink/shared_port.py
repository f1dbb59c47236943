"""One `udpin:` endpoint for several vehicles, told apart by system id (issue 26: field links).

A telemetry radio (SiK multipoint, a mesh radio) or a MAVLink router on the ground station
(mavlink-routerd, MAVProxy with several masters) delivers a whole swarm on one UDP endpoint. A
mission gives such vehicles the same `url`; `SharedUdpPort` binds that endpoint once, and every
`VehicleLink` on it gets its own pymavlink parser and sender (`port_connection`: its own MAVLink 2
signing state, its own peers) over the one socket.

Each datagram is cut into its MAVLink frames by their headers (MAVLink 1 and 2, signed or not,
without decoding a payload) and each frame goes to the link of its system id, in order. A
frame of a system id the mission does not name on this endpoint is counted
(`unknown_by_system`) and never reaches a link, so nothing is ever commanded from it; the first
HEARTBEAT of each such id is said once (a vehicle configured with another id, a second swarm
behind the same router). Bytes that are no frame are counted (`bad_bytes`) and dropped.

One process reader serves the socket (`bridge.mavlink.reader.DATAGRAM_READER`), as for a link
of its own. The port closes with the last link that leaves it.
"""

from __future__ import annotations

import logging
import socket
import threading
from collections import Counter
from typing import TYPE_CHECKING, Any

from bridge.mavlink.reader import DATAGRAM_READER, drain
from bridge.mavlink.udp import check_udp_port_free

if TYPE_CHECKING:
    from bridge.mavlink.link import VehicleLink

__all__ = ["SharedUdpPort", "shared_port", "split_frames"]

LOG = logging.getLogger(__name__)

MAVLINK1_MAGIC = 0xFE
MAVLINK2_MAGIC = 0xFD
MAVLINK2_SIGNED_FLAG = 0x01
MAVLINK2_SIGNATURE_LEN = 13
HEARTBEAT_ID = 0


def split_frames(datagram: bytes) -> list[tuple[int, int, bytes]]:
    """The datagram's MAVLink frames as (system id, message id, frame bytes), in order; a run
    of bytes that starts no frame is returned as system id -1 (damage, or not MAVLink). A frame
    cut short at the datagram's end is returned as it is (its parser counts it)."""
    out: list[tuple[int, int, bytes]] = []
    i, n = 0, len(datagram)
    junk_from = -1
    while i < n:
        magic = datagram[i]
        if magic == MAVLINK2_MAGIC and i + 10 <= n:
            length = datagram[i + 1]
            size = 12 + length + (MAVLINK2_SIGNATURE_LEN if datagram[i + 2] & MAVLINK2_SIGNED_FLAG else 0)
            system_id = datagram[i + 5]
            msg_id = datagram[i + 7] | datagram[i + 8] << 8 | datagram[i + 9] << 16
        elif magic == MAVLINK1_MAGIC and i + 6 <= n:
            length = datagram[i + 1]
            size = 8 + length
            system_id = datagram[i + 3]
            msg_id = datagram[i + 5]
        else:
            if junk_from < 0:
                junk_from = i
            i += 1
            continue
        if junk_from >= 0:
            out.append((-1, -1, datagram[junk_from:i]))
            junk_from = -1
        out.append((system_id, msg_id, datagram[i : i + size]))
        i += size
    if junk_from >= 0:
        out.append((-1, -1, datagram[junk_from:]))
    return out


def _pymavlink_udp_file() -> type[Any]:
    from pymavlink import mavutil

    class _PortFile(mavutil.mavudp):  # type: ignore[misc]
        """A pymavlink `udpin:` connection over a socket it does not own: its `mav` parses and
        signs for one vehicle, its `write` answers that vehicle's own peers (`clients`)."""

        def __init__(self, sock: socket.socket, device: str, *, source_system: int, source_component: int) -> None:
            self.port = sock
            self.udp_server = True
            self.broadcast = False
            self.last_address = None
            self.timeout = 0
            self.clients: set[tuple[str, int]] = set()
            self.clients_last_alive: dict[tuple[str, int], float] = {}
            self.resolved_destination_addr = None
            mavutil.mavfile.__init__(
                self, sock.fileno(), device, source_system=source_system, source_component=source_component, input=True
            )

        def close(self) -> None:
            pass  # the socket is the port's

    return _PortFile


def port_connection(sock: socket.socket, device: str, *, source_system: int, source_component: int) -> Any:
    """A pymavlink connection for one vehicle of a shared endpoint (see `_PortFile`)."""
    from pymavlink import mavutil

    mavutil.set_dialect("common")
    return _pymavlink_udp_file()(sock, device, source_system=source_system, source_component=source_component)


class SharedUdpPort:
    """One bound `udpin:` socket, its frames routed to the `VehicleLink` of their system id."""

    def __init__(self, url: str) -> None:
        parts = url.strip().split(":")
        if len(parts) != 3 or parts[0] != "udpin":
            raise ValueError(f"a shared endpoint is a udpin:HOST:PORT url, got {url!r}")
        self.url = url.strip()
        self._host, self._port = parts[1], int(parts[2])
        self._lock = threading.Lock()
        self._links: dict[int, VehicleLink] = {}
        self._sock: socket.socket | None = None
        self.unknown_by_system: Counter[int] = Counter()
        """Frames of system ids no link on this endpoint has (never dispatched)."""
        self.bad_bytes = 0
        self.early_frames = 0
        """Frames of an `expect`ed system id that came before its link attached (dropped)."""
        self._expected: frozenset[int] = frozenset()
        self._said: set[int] = set()

    def expect(self, system_ids: frozenset[int]) -> None:
        """The system ids whose links are about to attach: their frames before that are
        dropped as early, not counted as unknown systems."""
        self._expected = frozenset(system_ids)

    @property
    def socket(self) -> socket.socket:
        if self._sock is None:
            raise RuntimeError(f"{self.url}: not open")
        return self._sock

    def attach(self, link: VehicleLink) -> Any:
        """Route `link.system_id`'s frames to `link`; binds the endpoint for the first link.
        Returns the pymavlink connection the link sends and parses with."""
        with self._lock:
            if link.system_id in self._links:
                raise ValueError(
                    f"{self.url}: system id {link.system_id} is already {self._links[link.system_id].name}'s"
                )
            if self._sock is None:
                check_udp_port_free(self.url)
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((self._host, self._port))
                sock.setblocking(False)
                self._sock = sock
                DATAGRAM_READER.add(sock, self._on_readable)
            self._links[link.system_id] = link
            return port_connection(
                self._sock, self.url, source_system=link.source_system, source_component=link.source_component
            )

    def detach(self, link: VehicleLink) -> None:
        """Stop routing to `link`; the last link to leave closes the endpoint."""
        with self._lock:
            if self._links.get(link.system_id) is link:
                del self._links[link.system_id]
            if self._links or self._sock is None:
                return
            sock, self._sock = self._sock, None
        DATAGRAM_READER.remove(sock)  # its callback has returned for good
        sock.close()

    def serving(self) -> bool:
        sock = self._sock
        return sock is not None and DATAGRAM_READER.serving(sock)

    def _on_readable(self) -> None:
        sock = self._sock
        if sock is not None:
            drain(sock, self._route, LOG)

    def _route(self, datagram: bytes, addr: tuple[str, int]) -> None:
        links = self._links
        for system_id, msg_id, frame in split_frames(datagram):
            link = links.get(system_id)
            if link is not None:
                link._on_datagram(frame, addr)
            elif system_id < 0:
                self.bad_bytes += len(frame)
            elif system_id in self._expected:
                self.early_frames += 1
            else:
                self.unknown_by_system[system_id] += 1
                if msg_id == HEARTBEAT_ID and system_id not in self._said:
                    self._said.add(system_id)
                    LOG.warning(
                        "%s: system id %d sends heartbeats from %s:%d, and the mission names no vehicle %d on "
                        "this link: it is never commanded (a vehicle configured with another system id?)",
                        self.url,
                        system_id,
                        *addr,
                        system_id,
                    )


_PORTS: dict[str, SharedUdpPort] = {}
_PORTS_LOCK = threading.Lock()


def shared_port(url: str) -> SharedUdpPort:
    """The process's one `SharedUdpPort` for `url` (made on first use)."""
    key = url.strip()
    with _PORTS_LOCK:
        port = _PORTS.get(key)
        if port is None:
            port = _PORTS[key] = SharedUdpPort(key)
        return port
