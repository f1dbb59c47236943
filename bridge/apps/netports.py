"""Finding free UDP ports on the loopback interface, for simulated fleets in tests and benchmarks."""

from __future__ import annotations

import random
import socket
from pathlib import Path

LOOPBACK = "127.0.0.1"
#: Where Linux keeps the range it hands out ephemeral ports from (`bind(0)`, a `sendto` from an
#: unbound socket).
EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
#: Linux's default ephemeral range, used when the file cannot be read.
DEFAULT_EPHEMERAL_RANGE = (32768, 60999)
#: The lowest port a block is taken from: above PX4's (14540-14600, 18570+) and ArduCopter's
#: first instances' (5760+) conventions.
LOWEST_BLOCK_PORT = 20000


def ephemeral_port_range() -> tuple[int, int]:
    """The kernel's ephemeral port range, inclusive."""
    try:
        low, high = (int(x) for x in EPHEMERAL_RANGE_FILE.read_text().split())
        return low, high
    except (OSError, ValueError):
        return DEFAULT_EPHEMERAL_RANGE


def candidate_bases(count: int) -> list[int]:
    """Block starts outside the ephemeral range: below it, else above it."""
    low, high = ephemeral_port_range()
    below = range(LOWEST_BLOCK_PORT, low - count + 1)
    if len(below) > 0:
        return list(below)
    return list(range(high + 1, 65536 - count))


def free_udp_port_block(count: int, *, tries: int = 200, rng: random.Random | None = None) -> int:
    """A base port such that `base .. base+count-1` are all free UDP ports on 127.0.0.1.

    The block lies outside the kernel's ephemeral range: a port picked from inside it can be taken
    by any socket that sends before binding (a CI run lost a planner port that way while the
    autopilots booted, 44 s after the block was chosen). Each candidate block is bound whole and
    released, so the ports were free a moment ago; a caller racing other processes should bind
    them soon after.
    """
    bases = candidate_bases(count)
    if not bases:
        raise RuntimeError(f"no room for {count} UDP ports outside the ephemeral range {ephemeral_port_range()}")
    pick = rng or random.Random()
    for _ in range(tries):
        base = pick.choice(bases)
        held = []
        try:
            for port in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                held.append(s)
                s.bind((LOOPBACK, port))
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
        return base
    raise RuntimeError(f"no block of {count} free UDP ports found on {LOOPBACK}")
