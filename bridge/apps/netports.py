"""Finding free UDP ports on the loopback interface, for simulated fleets in tests and benchmarks."""

from __future__ import annotations

import socket

LOOPBACK = "127.0.0.1"


def free_udp_port_block(count: int, *, tries: int = 200) -> int:
    """A base port such that `base .. base+count-1` are all free UDP ports on 127.0.0.1.

    Each candidate block is bound whole and released, so the ports were free a moment ago; a
    caller racing other processes should bind them soon after.
    """
    for _ in range(tries):
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind((LOOPBACK, 0))
        base = probe.getsockname()[1]
        probe.close()
        if base + count >= 65535:
            continue
        held = []
        try:
            for port in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind((LOOPBACK, port))
                held.append(s)
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
        return base
    raise RuntimeError(f"no block of {count} free UDP ports found on {LOOPBACK}")
