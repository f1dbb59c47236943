"""The web view's server over real HTTP on 127.0.0.1 (a free port): the page, the JSON routes,
server-sent events to several browsers, and a browser that stops reading dropped without
holding anything up."""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from bridge.errors import ConfigError
from bridge.web.address import WebAddress
from bridge.web.board import StateBoard
from bridge.web.server import MAX_STREAMS, WebServer
from tests.web.test_board import SQUARE, scene, status, vehicle


def get(url: str, *, timeout_s: float = 5.0) -> tuple[int, str, bytes]:
    with urllib.request.urlopen(url, timeout=timeout_s) as response:
        return response.status, response.headers.get("Content-Type", ""), response.read()


@pytest.fixture
def served() -> Iterator[tuple[StateBoard, WebServer]]:
    board = StateBoard(scene())
    server = WebServer(board, WebAddress("127.0.0.1", 0), send_timeout_s=0.5).start()
    try:
        yield board, server
    finally:
        server.stop()


def feed(board: StateBoard, k: int, *, cells: int = 0) -> None:
    """One status of S1 whose first vehicle moves east with `k`; `cells` extra big cells make it heavy."""
    ring = [[float(i % 100), float(i % 80)] for i in range(200)]
    board.update(
        [
            status(
                "S1",
                [vehicle("S1-0", (1.0 + k, 2.0)), vehicle("S1-1", (50.0, 40.0))],
                built_s=time.monotonic(),
                cells_enu_m=[ring] * cells,
            )
        ]
    )


def sse_events(url: str, count: int, *, timeout_s: float = 5.0) -> list[dict[str, Any]]:
    """The first `count` `state` events of a server-sent-event stream, parsed."""
    out: list[dict[str, Any]] = []
    with urllib.request.urlopen(url, timeout=timeout_s) as response:
        assert response.headers["Content-Type"].startswith("text/event-stream")
        event, data = None, []
        for raw in response:
            line = raw.decode().rstrip("\n")
            if line.startswith("event:"):
                event = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                data.append(line.split(":", 1)[1].strip())
            elif not line and data:
                if event == "state":
                    out.append(json.loads("".join(data)))
                event, data = None, []
                if len(out) >= count:
                    break
    return out


def test_page_and_api_routes_are_served_from_package_data(served) -> None:
    board, server = served
    feed(board, 0)
    base = server.url
    code, ctype, body = get(base)
    assert code == 200 and ctype.startswith("text/html") and b'<svg id="map"' in body
    assert b"http" not in body.replace(b"http://www.w3.org/2000/svg", b"")  # nothing from outside
    code, ctype, js = get(base + "static/app.js")
    assert ctype.startswith("text/javascript") and b"EventSource" in js
    assert get(base + "static/style.css")[1].startswith("text/css")
    scene_data = json.loads(get(base + "api/scene")[2])
    assert scene_data["area_enu_m"] == [list(p) for p in SQUARE] and len(scene_data["swarms"]) == 2
    state = json.loads(get(base + "api/state")[2])
    assert [v["name"] for v in state["vehicles"]] == ["S1-0", "S1-1", "S2-0"]
    assert state["vehicles"][0]["pos_enu_m"] == [1.0, 2.0]
    assert "cost" in json.loads(get(base + "api/history")[2])


def test_nothing_but_the_page_files_and_reads(served) -> None:
    board, server = served
    for path in ("static/../board.py", "static/board.py", "api/command", "nothing"):
        with pytest.raises(urllib.error.HTTPError) as info:
            get(server.url + path)
        assert info.value.code == 404
    request = urllib.request.Request(server.url + "api/state", data=b"{}", method="POST")
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(request, timeout=5)
    assert info.value.code == 405


def test_stream_delivers_each_update_to_five_browsers(served) -> None:
    board, server = served
    feed(board, 0)
    stop = threading.Event()

    def supervisor() -> None:  # the supervisor's 4 Hz feed
        k = 0
        while not stop.wait(0.25):
            k += 1
            feed(board, k)

    feeder = threading.Thread(target=supervisor, daemon=True)
    feeder.start()
    results: list[list[dict[str, Any]]] = [[] for _ in range(5)]

    def browser(i: int) -> None:
        results[i] = sse_events(server.url + "api/stream", 4)

    try:
        browsers = [threading.Thread(target=browser, args=(i,)) for i in range(5)]
        t0 = time.monotonic()
        for b in browsers:
            b.start()
        for b in browsers:
            b.join(timeout=10)
        elapsed_s = time.monotonic() - t0
    finally:
        stop.set()
        feeder.join()
    for events in results:
        assert len(events) == 4
        seqs = [e["seq"] for e in events]
        assert seqs == sorted(set(seqs))  # each update once, in order
        xs = [e["vehicles"][0]["pos_enu_m"][0] for e in events]
        assert xs[-1] > xs[0]  # the vehicle moves between events
    assert elapsed_s < 3.0  # 4 events at 4 Hz each


def test_a_browser_that_stops_reading_is_dropped_and_holds_up_nobody() -> None:
    # A send timeout well above what a loaded machine can stall a thread for (one update of the
    # full suite's run once took 0.51 s beside a 0.5 s timeout): waiting for the stuck browser
    # would show as an update of the whole timeout, and nothing else can take that long.
    board = StateBoard(scene())
    server = WebServer(board, WebAddress("127.0.0.1", 0), send_timeout_s=2.5).start()
    stuck = socket.create_connection(("127.0.0.1", server.port))
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stuck.sendall(b"GET /api/stream HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % server.port)  # never reads
    try:
        update_s: list[float] = []
        deadline_s = time.monotonic() + 10.0
        k = 0
        while server.dropped_streams == 0 and time.monotonic() < deadline_s:
            k += 1
            t0 = time.perf_counter()
            feed(board, k, cells=20)  # ~100 kB a state: the stuck socket's buffers fill fast
            update_s.append(time.perf_counter() - t0)
            time.sleep(0.02)
        assert server.dropped_streams >= 1, "the stuck browser was never dropped"
        # The board never waited for it: waiting would take the send timeout (2.5 s) or forever;
        # what is left is encoding ~100 kB of JSON on a machine maybe busy with other work.
        assert float(np.median(update_s)) < 0.05 and max(update_s) < 0.8 * server.send_timeout_s, update_s
        fresh = sse_events(server.url + "api/stream", 1)
        assert fresh[0]["seq"] == board.snapshot().seq
    finally:
        stuck.close()
        server.stop()


def test_an_address_in_use_is_a_config_error_naming_web() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        with pytest.raises(ConfigError) as info:
            WebServer(StateBoard(scene()), WebAddress("127.0.0.1", busy.getsockname()[1])).start()
    assert info.value.field == "--web" and "cannot listen" in str(info.value)


# --- Host check (DNS rebinding) and the stream limit -------------------------------------------

#: Every route the server has, and one it has not (its 404 must not answer a forged Host either).
ROUTES = ("/", "/static/app.js", "/static/style.css", "/api/state", "/api/scene", "/api/history", "/api/stream", "/x")


def raw_get(port: int, path: str, host: bytes | None, *, host_ip: str = "127.0.0.1") -> tuple[int, bytes]:
    """One GET over a plain socket with exactly the `Host` given (None: no Host line, HTTP/1.0):
    (status, the answer until the server closes, a stream's first event or 1 s of silence)."""
    head = b"GET %s HTTP/1.1\r\n" % path.encode() if host is not None else b"GET %s HTTP/1.0\r\n" % path.encode()
    if host is not None:
        head += b"Host: " + host + b"\r\n"
    with socket.create_connection((host_ip, port), timeout=5.0) as conn:
        conn.sendall(head + b"Connection: close\r\n\r\n")
        data = b""
        conn.settimeout(1.0)  # an accepted stream never ends: what its first second brings is enough
        try:
            while chunk := conn.recv(65536):
                data += chunk
                if b"\n\n" in data.partition(b"\r\n\r\n")[2]:
                    break  # a stream's first event
        except TimeoutError:
            pass
    status_line = data.split(b"\r\n", 1)[0]
    assert status_line.startswith(b"HTTP/1."), data[:200]
    return int(status_line.split()[1]), data


def test_a_forged_host_is_refused_on_every_route_with_no_state(served) -> None:
    board, server = served
    feed(board, 0)
    port = server.port
    forged = [
        b"rebind.example:%d" % port,  # the DNS-rebinding page's own name
        b"rebind.example",
        b"localhost.rebind.example:%d" % port,
        b"127.0.0.2:%d" % port,  # another loopback address than the bound one
        b"127.0.0.1:%d" % (port + 1 if port < 65535 else port - 1),  # another port
        b"[::1]:%d" % port,  # a loopback name the server was not bound to
        b"",
        b"127.0.0.1:%d:1" % port,
        None,  # no Host at all
    ]
    for path in ROUTES:
        for host in forged:
            code, data = raw_get(port, path, host)
            assert code == 421, (path, host, data[:200])
            assert b"S1-0" not in data and b"vehicles" not in data and b"area_enu_m" not in data, (path, host)
    assert server.refused_hosts == len(ROUTES) * len(forged)
    assert server.streams == 0  # a refused stream never started


def test_the_genuine_hosts_are_answered_on_every_route(served) -> None:
    board, server = served
    feed(board, 0)
    port = server.port
    for host in (b"127.0.0.1:%d" % port, b"localhost:%d" % port, b"LocalHost.:%d" % port):
        for path in ROUTES:
            code, data = raw_get(port, path, host)
            assert code == (404 if path == "/x" else 200), (path, host, data[:200])
        assert b'"S1-0"' in raw_get(port, "/api/state", host)[1]
        assert b"event: state" in raw_get(port, "/api/stream", host)[1]
    assert server.refused_hosts == 0


def test_a_server_bound_to_ipv6_loopback_answers_its_bracketed_literal_and_localhost() -> None:
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_STREAM) as probe:
            probe.bind(("::1", 0))
    except OSError:
        pytest.skip("no IPv6 loopback on this machine")
    board = StateBoard(scene())
    feed(board, 0)
    with WebServer(board, WebAddress("::1", 0)) as server:
        port = server.port
        assert port is not None and server.url == f"http://[::1]:{port}/"
        assert get(server.url + "api/state")[0] == 200  # urllib sends the URL's Host: [::1]:PORT
        for host in (b"[::1]:%d" % port, b"[0:0::1]:%d" % port, b"localhost:%d" % port):
            assert raw_get(port, "/api/state", host, host_ip="::1")[0] == 200, host
        for host in (b"::1:%d" % port, b"[::2]:%d" % port, b"127.0.0.1:%d" % port, b"rebind.example:%d" % port):
            assert raw_get(port, "/api/state", host, host_ip="::1")[0] == 421, host


def _open_stream(port: int) -> socket.socket:
    """A browser that asks for the stream and then stops reading (small receive buffer)."""
    conn = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    conn.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    conn.connect(("127.0.0.1", port))
    conn.sendall(b"GET /api/stream HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % port)
    return conn


def _closed_by_server(conn: socket.socket, *, timeout_s: float) -> bool:
    """True when the server ended `conn` (EOF or reset) within `timeout_s`; reads what it holds."""
    conn.settimeout(0.2)
    deadline_s = time.monotonic() + timeout_s
    while time.monotonic() < deadline_s:
        try:
            if not conn.recv(1 << 20):
                return True
        except ConnectionResetError:
            return True
        except TimeoutError:
            pass  # nothing more buffered and still open: look again until the deadline
    return False


def _still_open(conn: socket.socket) -> bool:
    """True unless the server has ended `conn`: a look at its receive queue, nothing read (the
    server aborts an evicted stream, a reset that discards what was queued)."""
    conn.setblocking(False)
    try:
        return bool(conn.recv(1, socket.MSG_PEEK))
    except BlockingIOError:
        return True  # nothing queued, no end either
    except ConnectionResetError:
        return False


def test_at_the_stream_limit_a_new_client_gets_its_state_and_the_oldest_stream_is_closed() -> None:
    board = StateBoard(scene())
    feed(board, 0)
    # A send timeout longer than the test: nobody is dropped for being slow, only evicted.
    server = WebServer(board, WebAddress("127.0.0.1", 0), send_timeout_s=60.0).start()
    slow: list[socket.socket] = []
    try:
        assert server.port is not None and server.max_streams == MAX_STREAMS
        for i in range(MAX_STREAMS):  # one after the other, so the server sees them in this order
            slow.append(_open_stream(server.port))
            deadline_s = time.monotonic() + 5.0
            while server.streams < i + 1 and time.monotonic() < deadline_s:
                time.sleep(0.005)
            assert server.streams == i + 1
        for k in range(1, 6):  # heavy states: every slow reader's buffers fill, its writes wait
            feed(board, k, cells=20)
            time.sleep(0.1)
        assert server.streams == MAX_STREAMS and server.evicted_streams == 0
        t0 = time.monotonic()
        state = json.loads(get(server.url + "api/state")[2])
        fresh = sse_events(server.url + "api/stream", 1)
        wait_s = time.monotonic() - t0
        assert state["seq"] == board.snapshot().seq and fresh[0]["seq"] == board.snapshot().seq
        assert wait_s < 2.0, wait_s  # let in at once, not after a slow reader's send timeout
        assert server.evicted_streams == 1 and server.dropped_streams == 0
        assert _closed_by_server(slow[0], timeout_s=5.0), "the oldest stream was not closed"
        assert [i for i, conn in enumerate(slow) if not _still_open(conn)] == [0]  # the newer ones kept
    finally:
        for conn in slow:
            conn.close()
        server.stop()
