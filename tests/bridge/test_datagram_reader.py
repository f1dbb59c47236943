"""One reader thread for every `udpin:` link of a process (`bridge.mavlink.reader`), on real UDP
sockets: every socket served, a failing callback isolated, nothing called after `remove`, and
the thread gone with the last socket; `VehicleLink`s on `udpin:` share it."""

from __future__ import annotations

import socket
import threading
import time

from bridge.mavlink.link import VehicleLink
from bridge.mavlink.reader import DATAGRAM_READER, DatagramReader


def _bound() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(sock: socket.socket, into: list[bytes]):
    def on_readable() -> None:
        while True:
            try:
                into.append(sock.recv(2048))
            except BlockingIOError:
                return

    return on_readable


def _wait(pred, timeout_s: float = 3.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def _reader_threads(name: str) -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == name]


def test_one_thread_serves_every_socket_and_ends_with_the_last() -> None:
    reader = DatagramReader(name="test-rx")
    socks = [_bound() for _ in range(20)]
    got: list[list[bytes]] = [[] for _ in socks]
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for s, g in zip(socks, got):
            reader.add(s, _drain(s, g))
        assert len(_reader_threads("test-rx")) == 1
        for k, s in enumerate(socks):
            for j in range(3):
                sender.sendto(f"{k}:{j}".encode(), s.getsockname())
        assert _wait(lambda: all(len(g) == 3 for g in got)), [len(g) for g in got]
        assert got[7] == [b"7:0", b"7:1", b"7:2"]
        for s in socks:
            reader.remove(s)
        assert reader.sockets() == 0
        assert _wait(lambda: not _reader_threads("test-rx"))
    finally:
        sender.close()
        for s in socks:
            s.close()


def test_a_failing_callback_does_not_stop_the_others_and_remove_is_final() -> None:
    reader = DatagramReader(name="test-rx2")
    bad, good = _bound(), _bound()
    got: list[bytes] = []
    calls_after_remove: list[int] = []
    removed = threading.Event()

    def failing() -> None:
        bad.recv(2048)
        if removed.is_set():
            calls_after_remove.append(1)
        raise RuntimeError("a link's bug")

    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        reader.add(bad, failing)
        reader.add(good, _drain(good, got))
        sender.sendto(b"x", bad.getsockname())
        sender.sendto(b"y", good.getsockname())
        assert _wait(lambda: got == [b"y"])
        reader.remove(bad)
        removed.set()
        sender.sendto(b"x", bad.getsockname())
        sender.sendto(b"z", good.getsockname())
        assert _wait(lambda: got == [b"y", b"z"])
        assert calls_after_remove == []
        reader.remove(good)
    finally:
        sender.close()
        bad.close()
        good.close()


def test_udpin_vehicle_links_share_the_process_reader(free_udp_base_port) -> None:
    base = free_udp_base_port(6)
    links = [VehicleLink(f"v{k}", f"udpin:127.0.0.1:{base + k}", system_id=k + 1) for k in range(6)]
    before = DATAGRAM_READER.sockets()
    try:
        for link in links:
            link.open()
        assert DATAGRAM_READER.sockets() == before + 6
        assert not [t for t in threading.enumerate() if t.name.startswith("mav-rx-v")]
    finally:
        for link in links:
            link.close()
    assert DATAGRAM_READER.sockets() == before


def test_a_link_says_whether_it_is_read(free_udp_base_port) -> None:
    link = VehicleLink("v", f"udpin:127.0.0.1:{free_udp_base_port(1)}", system_id=1)
    assert not link.reading()
    link.open()
    try:
        assert link.reading()
    finally:
        link.close()
    assert not link.reading()
