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
from bridge.web.server import WebServer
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


def test_a_browser_that_stops_reading_is_dropped_and_holds_up_nobody(served) -> None:
    board, server = served
    stuck = socket.create_connection(("127.0.0.1", server.port))
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stuck.sendall(b"GET /api/stream HTTP/1.1\r\nHost: x\r\n\r\n")  # and never reads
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
        # The board never waited for it: waiting would take the send timeout (0.5 s) or forever;
        # what is left is encoding ~100 kB of JSON on a machine maybe busy with other work.
        assert float(np.median(update_s)) < 0.05 and max(update_s) < 0.8 * server.send_timeout_s, update_s
        fresh = sse_events(server.url + "api/stream", 1)
        assert fresh[0]["seq"] == board.snapshot().seq
    finally:
        stuck.close()


def test_an_address_in_use_is_a_config_error_naming_web() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        with pytest.raises(ConfigError) as info:
            WebServer(StateBoard(scene()), WebAddress("127.0.0.1", busy.getsockname()[1])).start()
    assert info.value.field == "--web" and "cannot listen" in str(info.value)
