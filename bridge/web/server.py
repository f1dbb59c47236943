"""The web view's HTTP server: aiohttp on its own asyncio loop in its own thread.

Routes (all GET; nothing here can reach a vehicle):

- ``/``: the page (``static/index.html``, its script and style beside it, no outside resources);
- ``/api/state``: the latest state (`bridge.web.board.StateBoard`), JSON;
- ``/api/scene``: the area, the no-fly zones and the swarms, JSON;
- ``/api/history``: each swarm's coverage cost over time, JSON;
- ``/api/stream``: server-sent events, one ``state`` event per board update.

Each browser gets the latest snapshot when it is ready for one: one that reads slowly skips
updates, one that stops reading is dropped after `SEND_TIMEOUT_S`; the board never waits for
any of them.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from importlib import resources

from aiohttp import web

from bridge.errors import ConfigError
from bridge.web.address import OPTION, WebAddress
from bridge.web.board import StateBoard

LOG = logging.getLogger(__name__)

#: Files the page is made of, and their content types (nothing else under /static is served).
STATIC_FILES = {"index.html": "text/html", "app.js": "text/javascript", "style.css": "text/css"}
#: How often a stream looks for a newer snapshot, s (the board updates every 0.25 s).
STREAM_POLL_S = 0.05
#: A comment line to keep proxies and the browser's EventSource from timing out, s.
KEEPALIVE_S = 15.0
#: A browser that takes longer than this to take one event is dropped (it reconnects by itself), s.
SEND_TIMEOUT_S = 5.0
#: At most this many streams at once (each is a coroutine and a socket).
MAX_STREAMS = 64
#: Seconds to wait for the server thread to bind (or fail to).
START_TIMEOUT_S = 10.0


def _static(name: str) -> bytes:
    return (resources.files("bridge.web") / "static" / name).read_bytes()


class WebServer:
    """Serve `board` at `address` from a thread of its own: `start()`, then `stop()`.

    `start` raises ConfigError naming ``--web`` when the address cannot be bound (in use, not
    this machine's), before the caller starts anything else.
    """

    def __init__(self, board: StateBoard, address: WebAddress, *, send_timeout_s: float = SEND_TIMEOUT_S) -> None:
        self.board = board
        self.address = address
        self.send_timeout_s = send_timeout_s
        """A browser that takes longer than this to take one event is dropped, s."""
        self.port: int | None = None
        """The port bound (the system's choice when `address.port` is 0)."""
        self.streams = 0
        """Server-sent-event streams open now."""
        self.dropped_streams = 0
        """Streams dropped because the browser stopped taking events."""
        self._files = {name: _static(name) for name in STATIC_FILES}
        self._scene_json = json.dumps(board.scene.as_dict(), separators=(",", ":")).encode()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closing: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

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
            self._ready.set()
            await self._closing.wait()
        finally:
            await runner.cleanup()

    # --- routes --------------------------------------------------------------------------
    def _app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._file)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/scene", self._scene)
        app.router.add_get("/api/history", self._history)
        app.router.add_get("/api/stream", self._stream)
        return app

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

    async def _stream(self, request: web.Request) -> web.StreamResponse:
        if self.streams >= MAX_STREAMS:
            raise web.HTTPServiceUnavailable(text=f"at most {MAX_STREAMS} streams")
        assert self._closing is not None
        response = web.StreamResponse(
            headers={"Content-Type": "text/event-stream", "Cache-Control": "no-store", "X-Accel-Buffering": "no"}
        )
        await response.prepare(request)
        self.streams += 1
        sent_seq = -1
        quiet_s = 0.0
        try:
            while not self._closing.is_set():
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
            pass  # the browser went away, or stopped reading: it reconnects by itself
        finally:
            self.streams -= 1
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
