"""Control-loop timing with browsers on the web view (issue 16): the same `demo` flown with
and without `--web`, the web runs with N streaming clients (each reads `/api/stream` as a
browser's EventSource does) and optionally N Chromium tabs on the page.

    python benchmarks/web_load.py --out out/web_load [--clients 5] [--tabs 0] [--pairs 1]

For each run it prints each swarm's lowest setpoint rate and its planner step's mean, p99 and
max (from the swarm reports of `summary.json`). The vehicles fly on free ports (a 5 m variant
of the shipped Example 2, `--duration 20`), so it runs beside other work.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bridge.apps.netports import free_udp_port_block  # noqa: E402
from tests.integration.test_fly_mission_files import mission_variant, vehicle_count  # noqa: E402


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stream_client(url: str, stop: threading.Event, counts: list[int], k: int) -> None:
    while not stop.is_set():
        try:
            with urllib.request.urlopen(url + "api/stream", timeout=5) as r:
                for raw in r:
                    if raw.startswith(b"data:"):
                        counts[k] += 1
                    if stop.is_set():
                        return
        except OSError:
            time.sleep(0.2)


def _tabs(url: str, tabs: int, work: Path, stop: threading.Event) -> None:
    from tests.web.chromium import Chromium

    with Chromium(work / "chromium") as browser:
        first = browser.page()
        first.navigate(url)
        for _ in range(tabs - 1):  # more tabs through DevTools' HTTP endpoint
            request = urllib.request.Request(f"http://127.0.0.1:{browser.port}/json/new?{url}", method="PUT")
            urllib.request.urlopen(request, timeout=10).read()
        stop.wait()


def fly(out: Path, *, web: bool, clients: int, tabs: int) -> dict[str, Any]:
    work = out.parent / f"{out.name}-work"
    work.mkdir(parents=True, exist_ok=True)
    mission = mission_variant(work, free_udp_port_block(vehicle_count()))
    cmd = [
        sys.executable,
        "-m",
        "bridge.apps.cli",
        "demo",
        str(mission),
        "--out",
        str(out),
        "--no-live",
        "--timeout",
        "200",
        "--duration",
        "20",
    ]
    url = None
    if web:
        port = _free_tcp_port()
        url = f"http://127.0.0.1:{port}/"
        cmd += ["--web", f"127.0.0.1:{port}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    stop = threading.Event()
    counts = [0] * clients
    threads = []
    if url is not None:
        deadline_s = time.monotonic() + 60
        while time.monotonic() < deadline_s:
            try:
                urllib.request.urlopen(url + "api/state", timeout=1).read()
                break
            except OSError:
                time.sleep(0.2)
        threads = [
            threading.Thread(target=_stream_client, args=(url, stop, counts, k), daemon=True) for k in range(clients)
        ]
        if tabs:
            threads.append(threading.Thread(target=_tabs, args=(url, tabs, work, stop), daemon=True))
        for t in threads:
            t.start()
    rc = proc.wait(timeout=300)
    stop.set()
    for t in threads:
        t.join(timeout=20)
    summary = json.loads((out / "summary.json").read_text())
    row: dict[str, Any] = {
        "web": web,
        "clients": clients if web else 0,
        "tabs": tabs if web else 0,
        "exit": rc,
        "events_per_client": counts,
        "swarms": {},
    }
    for name, rep in summary["swarm_reports"].items():
        rates = rep.get("setpoint_rate_hz") or {}
        row["swarms"][name] = {
            "setpoint_rate_min_hz": min(rates.values()) if rates else None,
            "plan_mean_ms": rep.get("plan_time_mean_ms"),
            "plan_p99_ms": rep.get("plan_time_p99_ms"),
            "plan_max_ms": rep.get("plan_time_max_ms"),
            "steps": rep.get("steps"),
        }
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/web_load"))
    parser.add_argument("--clients", type=int, default=5)
    parser.add_argument("--tabs", type=int, default=0)
    parser.add_argument("--pairs", type=int, default=1)
    args = parser.parse_args()
    rows = []
    for k in range(args.pairs):
        for web in (False, True):
            row = fly(args.out / f"{k}-{'web' if web else 'none'}", web=web, clients=args.clients, tabs=args.tabs)
            rows.append(row)
            print(json.dumps(row), flush=True)
    (args.out / "web_load.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
