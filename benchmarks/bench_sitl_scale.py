"""Scale benchmark of the simulator: N vehicles in one `python -m sitl` process.

Starts the simulator as a subprocess (default 50 vehicles, 50 Hz physics, 10 Hz telemetry),
listens on every vehicle's client port from this process, and reports over the measuring window:
  - CPU use of the simulator process (psutil, percent of one core),
  - the achieved physics rate (the simulator's own tick count over wall time, printed at exit),
  - the achieved telemetry rate per vehicle, measured at the receiving sockets
    (LOCAL_POSITION_NED and GLOBAL_POSITION_INT messages per second, min / median / max),
  - ADS-B traffic reports received per vehicle per second, and the total datagram rate.

    python benchmarks/bench_sitl_scale.py [--count 50] [--seconds 20] [--adsb-range-m 500] [--fly]

With --fly every vehicle is armed and takes off (MAV_CMD_NAV_TAKEOFF) during a longer warm-up,
so the window measures vehicles holding in the air (PX4's velocity loop running for each).
"""

from __future__ import annotations

import argparse
import os
import selectors
import signal
import socket
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import psutil
from pymavlink.dialects.v20 import common as mavlink2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bridge.apps.netports import free_udp_port_block  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--count", type=int, default=50)
    p.add_argument("--seconds", type=float, default=20.0, help="measuring window (s)")
    p.add_argument("--warmup-s", type=float, default=3.0)
    p.add_argument("--physics-rate-hz", type=float, default=50.0)
    p.add_argument("--telemetry-rate-hz", type=float, default=10.0)
    p.add_argument("--adsb-range-m", type=float, default=500.0, help="0 turns traffic reports off")
    p.add_argument("--adsb-rate-hz", type=float, default=2.0)
    p.add_argument("--fly", action="store_true", help="arm and take off every vehicle before measuring")
    args = p.parse_args()
    if args.fly:
        args.warmup_s = max(args.warmup_s, 14.0)  # PX4's takeoff: ~4.3 s on the ground, then the climb

    base = free_udp_port_block(args.count)
    socks = []
    sel = selectors.DefaultSelector()
    for i in range(args.count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", base + i))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, i)
        socks.append(s)
    cmd = [
        sys.executable,
        "-m",
        "sitl",
        "--count",
        str(args.count),
        "--home",
        "47.397742,8.545594,488",
        "--base-port",
        str(base),
        "--no-gcs",
        "--physics-rate-hz",
        str(args.physics_rate_hz),
        "--telemetry-rate-hz",
        str(args.telemetry_rate_hz),
        "--adsb-range-m",
        str(args.adsb_range_m),
        "--adsb-rate-hz",
        str(args.adsb_rate_hz),
    ]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    ps = psutil.Process(proc.pid)
    parsers = [mavlink2.MAVLink(None) for _ in range(args.count)]
    counts: list[Counter] = [Counter() for _ in range(args.count)]
    datagrams = 0
    vehicle_addrs: dict[int, tuple[str, int]] = {}
    commanded: set[int] = set()
    out_mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)

    def command_takeoff(i: int) -> None:
        for cmd, params in (
            (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (0.0,) * 6),
            (mavlink2.MAV_CMD_NAV_TAKEOFF, (0.0,) * 3 + (float("nan"),) * 4),
        ):
            msg = mavlink2.MAVLink_command_long_message(i + 1, 1, cmd, 0, *params)
            socks[i].sendto(msg.pack(out_mav), vehicle_addrs[i])

    def receive(until: float, count: bool) -> None:
        nonlocal datagrams
        while time.monotonic() < until:
            for key, _ in sel.select(timeout=0.05):
                i = key.data
                while True:
                    try:
                        data, addr = socks[i].recvfrom(65535)
                    except BlockingIOError:
                        break
                    vehicle_addrs[i] = addr
                    if args.fly and i not in commanded:
                        commanded.add(i)
                        command_takeoff(i)
                    if not count:
                        continue
                    datagrams += 1
                    for msg in parsers[i].parse_buffer(data) or []:
                        counts[i][msg.get_type()] += 1

    try:
        receive(time.monotonic() + args.warmup_s, count=False)
        cpu0 = ps.cpu_times()
        t0 = time.monotonic()
        receive(t0 + args.seconds, count=True)
        window_s = time.monotonic() - t0
        cpu1 = ps.cpu_times()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
        for s in socks:
            s.close()
    cpu_s = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    stopped = [line for line in out.splitlines() if line.startswith("sitl: stopped")]

    def rates(msg_type: str) -> tuple[float, float, float]:
        r = [c[msg_type] / window_s for c in counts]
        return min(r), statistics.median(r), max(r)

    print(f"flying: {'armed, took off, holding in the air' if args.fly else 'no (on the ground, disarmed)'}")
    print(
        f"vehicles: {args.count}, physics {args.physics_rate_hz:g} Hz, telemetry {args.telemetry_rate_hz:g} Hz, "
        f"ADS-B range {args.adsb_range_m:g} m at {args.adsb_rate_hz:g} Hz, window {window_s:.1f} s"
    )
    print(f"simulator CPU: {100.0 * cpu_s / window_s:.1f} % of one core ({psutil.cpu_count()} cores on this machine)")
    print(f"simulator: {stopped[0] if stopped else 'no exit line'}; stderr tail: {err[-300:]!r}")
    for msg_type in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HEARTBEAT", "ADSB_VEHICLE"):
        lo, med, hi = rates(msg_type)
        print(f"  {msg_type:20s} per vehicle: min {lo:6.2f}  median {med:6.2f}  max {hi:6.2f} /s")
    print(f"  datagrams received: {datagrams / window_s:.0f} /s in total")
    return proc.returncode or 0


if __name__ == "__main__":
    sys.exit(main())
