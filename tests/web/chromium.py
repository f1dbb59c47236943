"""Headless Chromium (Debian's `chromium` package) driven over the DevTools protocol, for the
web view's page tests: `with Chromium(tmp_dir) as browser: page = browser.page(); page.navigate(url)`.

The protocol runs over a websocket (aiohttp's client) on an asyncio loop in a thread of its own;
`CdpPage.call` is synchronous. Chromium and every process it starts are ended at exit.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

#: Names the browser goes by on Debian and elsewhere.
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
#: How CI gets it (Debian 12): see the report of issue 16.
INSTALL_HINT = "apt-get install -y chromium"


def find_chromium() -> str | None:
    """The browser's executable, or None."""
    return next((path for path in map(shutil.which, CHROMIUM_NAMES) if path), None)


def require_chromium() -> str:
    """The browser, or a skip saying how to get it (a failure in CI, where it must be installed)."""
    path = find_chromium()
    if path is None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"chromium is not installed in CI ({INSTALL_HINT})")
        pytest.skip(f"chromium is not installed: the headless-browser test needs it ({INSTALL_HINT})")
    return path


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class CdpPage:
    """One page target over the DevTools protocol (synchronous calls)."""

    def __init__(self, ws_url: str) -> None:
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True, name="cdp")
        self._thread.start()
        self._next_id = 0
        self._pending: dict[int, asyncio.Future[Any]] = {}
        self._run(self._connect(ws_url), 15.0)

    def _run(self, coro: Any, timeout_s: float) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout_s)

    async def _connect(self, ws_url: str) -> None:
        import aiohttp

        self._session = aiohttp.ClientSession()
        self._ws = await self._session.ws_connect(ws_url, max_msg_size=64 * 1024 * 1024)
        self._reader = asyncio.ensure_future(self._read())

    async def _read(self) -> None:
        async for msg in self._ws:
            data = json.loads(msg.data)
            future = self._pending.pop(data.get("id"), None) if "id" in data else None
            if future is not None and not future.done():
                future.set_result(data)

    async def _call(self, method: str, params: dict[str, Any]) -> dict[str, Any]:
        self._next_id += 1
        future: asyncio.Future[Any] = self._loop.create_future()
        self._pending[self._next_id] = future
        await self._ws.send_str(json.dumps({"id": self._next_id, "method": method, "params": params}))
        return await future

    def call(self, method: str, params: dict[str, Any] | None = None, *, timeout_s: float = 15.0) -> dict[str, Any]:
        """A protocol command's result; AssertionError with its error."""
        reply = self._run(self._call(method, params or {}), timeout_s)
        assert "error" not in reply, (method, reply["error"])
        return reply.get("result", {})

    def navigate(self, url: str) -> None:
        self.call("Page.enable")
        self.call("Page.navigate", {"url": url})

    def evaluate(self, expression: str) -> Any:
        """A JavaScript expression's value (JSON-able values come back as Python values)."""
        result = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True})
        assert "exceptionDetails" not in result, result["exceptionDetails"]
        return result["result"].get("value")

    def screenshot(self, path: Path) -> Path:
        """A PNG of the viewport."""
        data = self.call("Page.captureScreenshot", {"format": "png"}, timeout_s=30.0)["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        async def shut() -> None:
            await self._ws.close()
            await self._session.close()

        try:
            self._run(shut(), 5.0)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5.0)


class Chromium:
    """A headless Chromium with a DevTools port, in its own process group."""

    def __init__(self, work_dir: Path, *, width: int = 1400, height: int = 900) -> None:
        self.executable = require_chromium()
        self.work_dir = work_dir
        self.port = _free_tcp_port()
        self.size = (width, height)
        self.process: subprocess.Popen[bytes] | None = None
        self._pages: list[CdpPage] = []

    def __enter__(self) -> Chromium:
        self.work_dir.mkdir(parents=True, exist_ok=True)
        log = (self.work_dir / "chromium.log").open("wb")
        self.process = subprocess.Popen(
            [
                self.executable,
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-extensions",
                "--mute-audio",
                f"--remote-debugging-port={self.port}",
                "--remote-allow-origins=*",
                f"--user-data-dir={self.work_dir / 'profile'}",
                f"--window-size={self.size[0]},{self.size[1]}",
                "about:blank",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        log.close()
        deadline_s = time.monotonic() + 30.0
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/version", timeout=2) as r:
                    json.load(r)
                return self
            except OSError:
                if self.process.poll() is not None or time.monotonic() > deadline_s:
                    self.__exit__()
                    raise AssertionError(
                        f"chromium did not open its DevTools port: "
                        f"{(self.work_dir / 'chromium.log').read_text(errors='replace')[-2000:]}"
                    )
                time.sleep(0.2)

    def page(self) -> CdpPage:
        """The first page target (about:blank at start)."""
        with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/list", timeout=5) as r:
            targets = json.load(r)
        target = next(t for t in targets if t.get("type") == "page")
        page = CdpPage(target["webSocketDebuggerUrl"])
        self._pages.append(page)
        return page

    def __exit__(self, *exc: object) -> None:
        for page in self._pages:
            try:
                page.close()
            except Exception:  # noqa: BLE001 - the browser is ended next anyway
                pass
        proc = self.process
        if proc is None or proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, signal.SIGTERM)  # its own group: the renderers and helpers it started
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
