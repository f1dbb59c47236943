"""A flood of traffic reports is shed before it is decoded, over real UDP to a `VehicleLink`.

A spoofer on 1090 MHz is heard by the vehicle's own ADS-B receiver and relayed by its autopilot
(PX4 re-sends every ADSB_VEHICLE on all its links), so its reports arrive on the planner's link
from the vehicle's own address and system id, batched into datagrams. Decoding 20,000 a second
with pymavlink on the reader thread took the planner's CPU (whole control step p99 110-155 ms
over its 100 ms period, `tests/integration/test_adsb_flood.py`). The link now walks the raw
MAVLink 2 headers and sheds unknown aircraft's reports beyond `TRAFFIC_REPORTS_PER_S`; the
mission's own aircraft's reports and every other message pass, and shed frames are not counted
as lost.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink import codecs
from bridge.mavlink.link import TRAFFIC_BURST, TRAFFIC_REPORTS_PER_S, Stamped, VehicleLink

KNOWN_ICAO = 0xC0FFEE05
FLOOD = 10_000
FRAMES_PER_DATAGRAM = 24


def frames(mav: Any, icaos: list[int]) -> list[bytes]:
    out = []
    for icao in icaos:
        msg = mav.adsb_vehicle_encode(icao, 524_735_000, 134_010_000, 0, 65_000, 9000, 300, 0, b"X", 14, 1, 0x1FF, 0)
        out.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def test_an_adsb_flood_is_shed_before_decoding_and_known_aircraft_always_pass(
    free_udp_base_port: Callable[[int], int],
) -> None:
    port = free_udp_base_port(1)
    link = VehicleLink("v1", f"udpin:127.0.0.1:{port}", system_id=1)
    link.prioritise_traffic(frozenset({KNOWN_ICAO}))
    heard: list[int] = []

    def listener(_link: VehicleLink, stamped: Stamped[codecs.TrafficReport]) -> None:
        heard.append(stamped.value.icao_address)

    link.add_traffic_listener(listener)
    mav: Any = mavlink2.MAVLink(None, 1, 1)
    # Every 24th frame is the known aircraft's, then a heartbeat ends each datagram: the flood
    # must not cost either of them.
    batches = []
    flood = [0x100000 + k for k in range(FLOOD)]
    for start in range(0, FLOOD, FRAMES_PER_DATAGRAM - 2):
        batch = frames(mav, flood[start : start + FRAMES_PER_DATAGRAM - 2] + [KNOWN_ICAO])
        batch.append(mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav))
        mav.seq = (mav.seq + 1) % 256
        batches.append(b"".join(batch))
    link.open()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))
            started_s = time.monotonic()
            for k, datagram in enumerate(batches):
                sock.sendto(datagram, ("127.0.0.1", port))
                if k % 5 == 4:
                    time.sleep(0.002)  # no loss at the socket: every datagram is read
            deadline = time.monotonic() + 10.0
            while link.stats.datagrams_in < len(batches) and time.monotonic() < deadline:
                time.sleep(0.01)
            took_s = time.monotonic() - started_s
    finally:
        link.close()
    assert link.stats.datagrams_in == len(batches)
    unknown = [a for a in heard if a != KNOWN_ICAO]
    budget = TRAFFIC_BURST + TRAFFIC_REPORTS_PER_S * took_s
    assert 0 < len(unknown) <= budget + 1, (len(unknown), budget)
    assert heard.count(KNOWN_ICAO) == len(batches)  # never shed
    assert link.stats.received_by_type is not None
    assert link.stats.received_by_type["HEARTBEAT"] == len(batches)
    assert link.stats.traffic_shed == FLOOD - len(unknown)
    assert link.sequence_lost() == 0  # a shed frame is not a lost one
