"""The web view's HTTP server: aiohttp on its own asyncio loop in its own thread.

Routes (all GET; nothing here can reach a vehicle):

- ``/``: the page (``static/index.html``, its script and style beside it, no outside resources);
- ``/api/state``: the latest state (`bridge.web.board.StateBoard`), JSON;
- ``/api/scene``: the area, the no-fly zones and the swarms, JSON;
- ``/api/history``: each swarm's coverage cost over time, JSON;
- ``/api/stream``: server-sent events, one ``state`` event per board update.

Each browser gets the latest snapshot when it is ready for one: one that reads slowly skips
updates, one that stops reading is dropped after `SEND_TIMEOUT_S`; the board never waits for
any of them. At `MAX_STREAMS` open streams a new one closes the oldest: whoever holds the
streams (a tab left open, a script) cannot lock the operator who arrives now out of the page,
and a dropped browser's EventSource reconnects by itself.

Every route, the stream and the 404s included, first checks the ``Host`` header against the
names the server was bound with (`bridge.web.hosts.HostCheck`) and answers 421 Misdirected
Request, with no state, to any other: a DNS-rebinding page can reach the port but not read it.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from importlib import resources

from aiohttp import hdrs, web

from bridge.errors import ConfigError
from bridge.web.address import OPTION, WebAddress
from bridge.web.board import StateBoard
from bridge.web.hosts import HostCheck

LOG = logging.getLogger(__name__)

#: Files the page is made of, and their content types (nothing else under /static is served).
STATIC_FILES = {"index.html": "text/html", "app.js": "text/javascript", "style.css": "text/css"}
#: How often a stream looks for a newer snapshot, s (the board updates every 0.25 s).
STREAM_POLL_S = 0.05
#: A comment line to keep proxies and the browser's EventSource from timing out, s.
KEEPALIVE_S = 15.0
#: A browser that takes longer than this to take one event is dropped (it reconnects by itself), s.
SEND_TIMEOUT_S = 5.0
#: At most this many streams at once (each is a coroutine and a socket); a new one closes the oldest.
MAX_STREAMS = 64
#: HTTP status for a request whose ``Host`` names another server (RFC 9110 15.5.20).
MISDIRECTED = 421
#: Seconds to wait for the server thread to bind (or fail to).
START_TIMEOUT_S = 10.0


def _static(name: str) -> bytes:
    return (resources.files("bridge.web") / "static" / name).read_bytes()


@dataclass
class _Stream:
    """One open event stream, so that a newer one can close it."""

    request: web.Request
    evicted: bool = field(default=False)
    """Closed to let a newer stream in: its loop ends at its next look."""

    def evict(self) -> None:
        """End the stream now: abort (not close) its socket, so a reader that stopped reading,
        whose buffers are full, lets go at once instead of after the send timeout."""
        self.evicted = True
        transport = self.request.transport
        if transport is not None:
            transport.abort()


class WebServer:
    """Serve `board` at `address` from a thread of its own: `start()`, then `stop()`.

    `start` raises ConfigError naming ``--web`` when the address cannot be bound (in use, not
    this machine's), before the caller starts anything else.
    """

    def __init__(
        self,
        board: StateBoard,
        address: WebAddress,
        *,
        send_timeout_s: float = SEND_TIMEOUT_S,
        max_streams: int = MAX_STREAMS,
    ) -> None:
        self.board = board
        self.address = address
        self.send_timeout_s = send_timeout_s
        """A browser that takes longer than this to take one event is dropped, s."""
        self.max_streams = max_streams
        """At most this many streams at once; a new one closes the oldest."""
        self.port: int | None = None
        """The port bound (the system's choice when `address.port` is 0)."""
        self.dropped_streams = 0
        """Streams dropped because the browser stopped taking events."""
        self.evicted_streams = 0
        """Streams closed, oldest first, to let a new one in at `max_streams`."""
        self.refused_hosts = 0
        """Requests answered 421 because their ``Host`` named another server."""
        self._streams: OrderedDict[int, _Stream] = OrderedDict()  # oldest first
        self._next_stream = 0
        self._hosts: HostCheck | None = None
        self._files = {name: _static(name) for name in STATIC_FILES}
        self._scene_json = json.dumps(board.scene.as_dict(), separators=(",", ":")).encode()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closing: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    @property
    def streams(self) -> int:
        """Server-sent-event streams open now."""
        return len(self._streams)

    @property
    def url(self) -> str:
        """The page's address."""
        return WebAddress(self.address.host, self.port or self.address.port).url

    # --- lifecycle -----------------------------------------------------------------------
    def start(self) -> WebServer:
        self._thread = threading.Thread(target=self._run, daemon=True, name="web")
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            raise ConfigError(
                OPTION,
                f"the web server did not start on {self.address.host}:{self.address.port} "
                f"within {START_TIMEOUT_S:.0f} s",
            )
        if self._error is not None:
            raise ConfigError(OPTION, f"cannot listen on {self.address.host}:{self.address.port}: {self._error}")
        return self

    def stop(self) -> None:
        """Close every stream and the listening socket; returns when the thread has ended."""
        loop, closing = self._loop, self._closing
        if loop is not None and closing is not None and loop.is_running():
            loop.call_soon_threadsafe(closing.set)
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def __enter__(self) -> WebServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:  # reported to start(), or logged after it
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                LOG.exception("web server stopped")
        finally:
            loop.close()

    async def _serve(self) -> None:
        self._closing = asyncio.Event()
        runner = web.AppRunner(self._app(), access_log=None, handle_signals=False, shutdown_timeout=1.0)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.address.host, self.address.port, reuse_address=True)
            await site.start()
            bound = runner.addresses
            self.port = int(bound[0][1]) if bound else self.address.port
            self._hosts = HostCheck.bound(self.address.host, self.port)
            self._ready.set()
            await self._closing.wait()
        finally:
            await runner.cleanup()

    # --- routes --------------------------------------------------------------------------
    def _app(self) -> web.Application:
        app = web.Application(middlewares=[self._check_host])
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._file)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/scene", self._scene)
        app.router.add_get("/api/history", self._history)
        app.router.add_get("/api/stream", self._stream)
        return app

    @web.middleware
    async def _check_host(
        self, request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
    ) -> web.StreamResponse:
        """Every request, before its route (or its 404): 421 unless ``Host`` names this server."""
        sockname = request.transport.get_extra_info("sockname") if request.transport is not None else None
        local_ip = str(sockname[0]) if sockname else None
        if self._hosts is None or not self._hosts.accepts(request.headers.get(hdrs.HOST), local_ip):
            self.refused_hosts += 1
            if self.refused_hosts == 1:  # once: a page retrying must not flood the log
                LOG.warning(
                    "web view: refused a request for Host %r (not this server's name); "
                    "further refusals are counted, not logged",
                    request.headers.get(hdrs.HOST),
                )
            return web.Response(
                status=MISDIRECTED,
                text="misdirected request: the Host header names another server\n",
                headers={"Cache-Control": "no-store", "Connection": "close"},
            )
        return await handler(request)

    @staticmethod
    def _bytes(body: bytes, content_type: str) -> web.Response:
        return web.Response(
            body=body,
            content_type=content_type,
            charset="utf-8",
            headers={"Cache-Control": "no-store", "X-Content-Type-Options": "nosniff"},
        )

    async def _index(self, request: web.Request) -> web.Response:
        return self._bytes(self._files["index.html"], STATIC_FILES["index.html"])

    async def _file(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC_FILES:
            raise web.HTTPNotFound()
        return self._bytes(self._files[name], STATIC_FILES[name])

    async def _state(self, request: web.Request) -> web.Response:
        return self._bytes(self.board.snapshot().state_json, "application/json")

    async def _scene(self, request: web.Request) -> web.Response:
        return self._bytes(self._scene_json, "application/json")

    async def _history(self, request: web.Request) -> web.Response:
        return self._bytes(json.dumps(self.board.history(), separators=(",", ":")).encode(), "application/json")

    def _admit(self, request: web.Request) -> tuple[int, _Stream]:
        """Register a new stream, closing the oldest ones while `max_streams` are open."""
        while len(self._streams) >= self.max_streams:
            _, oldest = self._streams.popitem(last=False)
            oldest.evict()
            self.evicted_streams += 1
        key, stream = self._next_stream, _Stream(request)
        self._next_stream += 1
        self._streams[key] = stream
        return key, stream

    async def _stream(self, request: web.Request) -> web.StreamResponse:
        assert self._closing is not None
        key, stream = self._admit(request)
        response = web.StreamResponse(
            headers={"Content-Type": "text/event-stream", "Cache-Control": "no-store", "X-Accel-Buffering": "no"}
        )
        sent_seq = -1
        quiet_s = 0.0
        try:
            await response.prepare(request)
            while not self._closing.is_set() and not stream.evicted:
                snap = self.board.snapshot()
                if snap.seq != sent_seq:
                    sent_seq = snap.seq
                    quiet_s = 0.0
                    await self._send(response, b"event: state\nid: %d\ndata: %s\n\n" % (snap.seq, snap.state_json))
                elif quiet_s >= KEEPALIVE_S:
                    quiet_s = 0.0
                    await self._send(response, b": keepalive\n\n")
                await asyncio.sleep(STREAM_POLL_S)
                quiet_s += STREAM_POLL_S
        except (ConnectionError, asyncio.TimeoutError):
            pass  # the browser went away, stopped reading or was evicted: it reconnects by itself
        finally:
            self._streams.pop(key, None)  # gone already when evicted
        return response

    async def _send(self, response: web.StreamResponse, data: bytes) -> None:
        try:
            await asyncio.wait_for(response.write(data), self.send_timeout_s)
        except asyncio.TimeoutError:
            self.dropped_streams += 1
            raise


def serve(board: StateBoard, address: WebAddress) -> WebServer:
    """Start a WebServer for `board` (ConfigError naming ``--web`` when it cannot listen)."""
    return WebServer(board, address).start()


__all__ = ["WebServer", "serve", "STATIC_FILES"]
