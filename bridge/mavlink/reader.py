"""One reader thread and one selector for every `udpin:` link of the process.

A planner of a 25-vehicle swarm opened 25 links, each with its own reader thread blocked in
`select` on one socket: 25 threads taking the GIL in turn for every datagram, and a thread switch
per telemetry message. `DATAGRAM_READER` serves them all instead: each `udpin:` link registers its
socket with a callback that drains it (`bridge.mavlink.link.VehicleLink._on_readable`), and one
thread waits on all of them. The thread starts with the first socket and ends with the last.

A callback that raises is logged and the others go on (a link's own handlers already catch and
count their failures; this is the last line). Each callback runs under the lock `remove` takes,
after checking its socket is still registered, so once `remove` returns the callback is not
running and will not run again: the link may close its socket. The wait itself holds no lock.
Callbacks must not block; they read what is there and return.
"""

from __future__ import annotations

import logging
import selectors
import socket
import threading
from collections.abc import Callable

LOG = logging.getLogger(__name__)

#: How long one wait lasts before the thread looks at its registrations again (s).
POLL_S = 0.05
#: A UDP datagram's largest payload: one `recvfrom` takes any datagram whole.
UDP_MAX_DATAGRAM_BYTES = 65535
#: Datagrams one callback takes per wake before the other sockets get their turn.
DATAGRAMS_PER_WAKE = 64


def drain(sock: socket.socket, on_datagram: Callable[[bytes, tuple[str, int]], None], log: logging.Logger) -> None:
    """Hand every datagram waiting on the non-blocking `sock` to `on_datagram`, one at a time,
    at most `DATAGRAMS_PER_WAKE` (a callback's body: it never blocks)."""
    for _ in range(DATAGRAMS_PER_WAKE):
        try:
            datagram, addr = sock.recvfrom(UDP_MAX_DATAGRAM_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except (OSError, ValueError) as exc:
            # Linux reports an earlier ICMP port-unreachable here: not data.
            log.debug("receive failed: %s", exc)
            return
        on_datagram(datagram, addr)


class DatagramReader:
    """A selector over registered sockets, served by one daemon thread while any is registered."""

    def __init__(self, name: str = "mav-rx") -> None:
        self._name = name
        self._lock = threading.RLock()
        self._selector: selectors.BaseSelector | None = None
        self._generation = 0
        """Bumped whenever the thread is to end; a thread of an older generation returns."""
        self._thread: threading.Thread | None = None

    def add(self, sock: socket.socket, on_readable: Callable[[], None]) -> None:
        """Call `on_readable()` from the reader thread whenever `sock` has data."""
        with self._lock:
            if self._selector is None:
                self._selector = selectors.DefaultSelector()
            self._selector.register(sock, selectors.EVENT_READ, on_readable)
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, args=(self._generation,), name=self._name, daemon=True
                )
                self._thread.start()

    def remove(self, sock: socket.socket) -> None:
        """Stop reading `sock` (its callback has returned and is not called again)."""
        with self._lock:
            if self._selector is None:
                return
            try:
                self._selector.unregister(sock)
            except (KeyError, ValueError):
                return  # never registered, or already closed and gone
            if not self._selector.get_map():
                self._selector.close()
                self._selector = None
                self._generation += 1
                self._thread = None

    def serving(self, sock: socket.socket) -> bool:
        """Whether `sock` is registered and the thread that reads it is alive."""
        with self._lock:
            if self._selector is None or self._thread is None or not self._thread.is_alive():
                return False
            try:
                return self._selector.get_map().get(sock) is not None
            except (KeyError, ValueError):
                return False

    def sockets(self) -> int:
        """How many sockets are registered now."""
        with self._lock:
            return 0 if self._selector is None else len(self._selector.get_map())

    def _run(self, generation: int) -> None:
        while True:
            with self._lock:
                selector = self._selector
                if generation != self._generation or selector is None:
                    return
            # The wait itself holds no lock: add() and remove() never wait for it.
            try:
                events = selector.select(POLL_S)
            except (OSError, ValueError):
                # The last socket went (remove() closed the selector), or a socket was closed
                # without remove(): drop the closed ones and go on.
                with self._lock:
                    if generation != self._generation or self._selector is not selector:
                        return
                    self._drop_closed(selector)
                continue
            for key, _ in events:
                with self._lock:
                    if self._selector is not selector or not self._still_registered(selector, key):
                        continue  # removed meanwhile: its link may be closing its socket
                    try:
                        key.data()
                    except Exception:  # one link's failure must not stop the others' reading
                        LOG.exception("reader: a link's receive callback failed")

    @staticmethod
    def _still_registered(selector: selectors.BaseSelector, key: selectors.SelectorKey) -> bool:
        try:
            current = selector.get_map().get(key.fileobj)
        except (KeyError, ValueError):
            return False
        return current is not None and current.data is key.data

    @staticmethod
    def _drop_closed(selector: selectors.BaseSelector) -> None:
        for key in list(selector.get_map().values()):
            fileobj = key.fileobj
            if isinstance(fileobj, socket.socket) and fileobj.fileno() < 0:
                selector.unregister(fileobj)
                LOG.warning("reader: a socket was closed while registered; dropped")


#: The process's reader for every `udpin:` `VehicleLink`.
DATAGRAM_READER = DatagramReader()
