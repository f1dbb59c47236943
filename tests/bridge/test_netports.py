"""Free port blocks for simulated fleets: outside the kernel's ephemeral range (where any socket
that sends unbound takes its port), free when handed out."""

from __future__ import annotations

import random
import socket

import pytest

from bridge.apps import netports


def test_blocks_lie_outside_the_ephemeral_range_and_are_free() -> None:
    low, high = netports.ephemeral_port_range()
    rng = random.Random(1)
    for count in (1, 8, 40):
        base = netports.free_udp_port_block(count, rng=rng)
        assert base + count - 1 < low or base > high, (base, count, (low, high))
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(count)]
        try:
            for port, s in zip(range(base, base + count), socks):
                s.bind((netports.LOOPBACK, port))  # every port of the block binds
        finally:
            for s in socks:
                s.close()


def test_a_taken_port_is_never_in_a_block(monkeypatch: pytest.MonkeyPatch) -> None:
    base = netports.free_udp_port_block(4, rng=random.Random(2))
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind((netports.LOOPBACK, base + 2))
    try:
        monkeypatch.setattr(netports, "candidate_bases", lambda count: [base, base + 3])
        assert netports.free_udp_port_block(4, rng=random.Random(3)) == base + 3
    finally:
        taken.close()


def test_the_range_file_is_read_and_a_missing_one_falls_back(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "range"
    f.write_text("40000\t50000\n")
    monkeypatch.setattr(netports, "EPHEMERAL_RANGE_FILE", f)
    assert netports.ephemeral_port_range() == (40000, 50000)
    assert max(netports.candidate_bases(8)) + 8 - 1 < 40000
    monkeypatch.setattr(netports, "EPHEMERAL_RANGE_FILE", tmp_path / "absent")
    assert netports.ephemeral_port_range() == netports.DEFAULT_EPHEMERAL_RANGE
