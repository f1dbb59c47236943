"""A forged-timestamp flood against a signed link to real ArduCopter 4.6 SITL, in the air.

One ArduCopter instance with the mission key installed (`ArduPilotFleet` with `signing`:
SETUP_SIGNING once it is ready, as `fly` does), signing every frame it sends on SERIAL1 to our
`VehicleLink`, which requires signatures. It takes off in GUIDED to 3 m; then, for
`FLOOD_FOR_S`, a forger on its own UDP socket sends at the link's port frames with ArduCopter's
own system and component ids, a wrong key, timestamp 2^48-1 and every link id in turn (so
whichever link id ArduCopter signs with), each a HEARTBEAT claiming a disarmed LAND or a
GLOBAL_POSITION_INT 5 km away. On the link as it was (pymavlink's check stored the timestamp
before the signature), the first of them cut ArduCopter's telemetry for good.

Must hold: ArduCopter's telemetry never stops (link age under 1 s throughout, position at
its rate), no genuine frame is rejected (every rejection is a forged frame), every forged frame
is counted and none is taken (no forged position or mode ever shows), and our signed commands
still work afterwards.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.autopilots.ardupilot import ArduPilotAutopilot
from bridge.backends.ardupilot import ArduPilotFleet, ArduPilotInstall, ArduPilotVehicleSpec
from bridge.mavlink import codecs
from bridge.mavlink.codecs import MavResult, MessageId
from bridge.mavlink.link import VehicleLink
from bridge.mavlink.signing import LinkSigning, SigningKey

HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 47.397742, 8.545594, 488.0
KEY = bytes.fromhex("a5" * 16 + "17" * 16)
WRONG_KEY = bytes(range(32))
MAX_TIMESTAMP = 2**48 - 1
TAKEOFF_REL_M = 3.0
FLOOD_FOR_S = 10.0
#: Forged frames per second (bursts of FLOOD_BURST every 1/FLOOD_BURSTS_HZ s).
FLOOD_BURST, FLOOD_BURSTS_HZ = 20, 20.0
POSITION_RATE_HZ = 10.0
#: The forged position: about 5 km north of home.
FORGED_LAT_E7 = int((HOME_LAT_DEG + 0.045) * 1e7)
#: Largest link age allowed at any sample during the flood, s.
MAX_LINK_AGE_S = 1.0


def wait_until(predicate: Callable[[], bool], *, what: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.05)


class Forger:
    """Wrongly signed frames stamped 2^48-1, with ArduCopter's ids, at the link's port (a thread)."""

    def __init__(self, port: int, *, system_id: int) -> None:
        self.addr = ("127.0.0.1", port)
        self.sent = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav: Any = mavlink2.MAVLink(None, system_id, 1)
        self.mav.signing.secret_key = WRONG_KEY
        self.mav.signing.sign_outgoing = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="forger", daemon=True)

    def frame(self, k: int) -> bytes:
        self.mav.signing.timestamp = MAX_TIMESTAMP
        self.mav.signing.link_id = k % 256
        if k % 2:
            msg = self.mav.global_position_int_encode(1000, FORGED_LAT_E7, int(HOME_LON_DEG * 1e7), 0, 0, 0, 0, 0, 0)
        else:  # disarmed, LAND (custom mode 9)
            msg = self.mav.heartbeat_encode(2, 3, int(codecs.MavModeFlag.CUSTOM_MODE_ENABLED), 9, 4)
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def start(self) -> Forger:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sock.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            for _ in range(FLOOD_BURST):
                self.sock.sendto(self.frame(self.sent), self.addr)
                self.sent += 1
            self._stop.wait(1.0 / FLOOD_BURSTS_HZ)


@pytest.mark.long
def test_forged_timestamp_flood_never_silences_a_signed_arducopter(
    tmp_path: Path, ardupilot_install: ArduPilotInstall, free_udp_base_port: Callable[[int], int]
) -> None:
    port = free_udp_base_port(1)
    signing = LinkSigning(SigningKey(KEY), require=True)
    spec = ArduPilotVehicleSpec(
        name="A1",
        system_id=1,
        home_lat_deg=HOME_LAT_DEG,
        home_lon_deg=HOME_LON_DEG,
        home_alt_amsl_m=HOME_ALT_M,
        planner_port=port,
        icao_address=0x5C0001,
    )
    ap = ArduPilotAutopilot()
    with ArduPilotFleet(ardupilot_install, [spec], log_dir=tmp_path, signing=signing) as fleet:
        assert fleet.running()
        with VehicleLink("A1", f"udpin:127.0.0.1:{port}", system_id=1, signing=signing) as link:
            link.wait_for("heartbeat", timeout_s=10.0)
            link.command_checked(codecs.set_message_interval(int(MessageId.GLOBAL_POSITION_INT), POSITION_RATE_HZ))
            link.wait_for("global", timeout_s=5.0)
            link.command_checked(ap.set_offboard(), what="GUIDED")
            link.command_checked(ap.arm(), what="arm")
            link.command_checked(
                ap.takeoff(alt_amsl_m=HOME_ALT_M + TAKEOFF_REL_M, home_alt_amsl_m=HOME_ALT_M), what="takeoff"
            )
            wait_until(
                lambda: link.latest("global").value.relative_alt_m > TAKEOFF_REL_M - 0.5,
                what="the takeoff to 3 m",
                timeout_s=20.0,
            )
            assert link.stats.signing_rejected == 0  # ArduCopter's own frames all verify
            positions_before = link.stats.received_by_type["GLOBAL_POSITION_INT"]

            forger = Forger(port, system_id=1).start()
            ages_s: list[float] = []
            lats_deg: list[float] = []
            modes: set[str] = set()
            flood_end_s = time.monotonic() + FLOOD_FOR_S
            try:
                while time.monotonic() < flood_end_s:
                    ages_s.append(link.link_age_s() or 0.0)
                    lats_deg.append(link.latest("global").value.lat_deg)
                    heartbeat = link.latest("heartbeat").value
                    modes.add(ap.mode_name(heartbeat) + (" armed" if heartbeat.armed else " disarmed"))
                    time.sleep(0.05)
            finally:
                forger.stop()
            positions = link.stats.received_by_type["GLOBAL_POSITION_INT"] - positions_before
            print(
                f"flood: {forger.sent} forged frames in {FLOOD_FOR_S:.0f} s, max link age {max(ages_s):.2f} s, "
                f"{positions} genuine positions, forged counted {link.stats.signing_forged}, "
                f"rejected {link.stats.signing_rejected}"
            )
            # ArduCopter was heard throughout, at its rate (the jam cut it within the first second).
            assert max(ages_s) < MAX_LINK_AGE_S, max(ages_s)
            assert positions >= 0.7 * POSITION_RATE_HZ * FLOOD_FOR_S
            # None taken: no forged position, no forged disarmed LAND.
            assert all(abs(lat - HOME_LAT_DEG) < 0.001 for lat in lats_deg), max(lats_deg)
            assert modes == {"GUIDED armed"}, modes
            # Our signed commands and ArduCopter's signed acks still go through (BRAKE: its hold).
            assert link.command_checked(ap.set_hold(), what="BRAKE").result == MavResult.ACCEPTED
            wait_until(lambda: link.stats.signing_forged >= forger.sent, what="every forged frame read", timeout_s=5.0)
            stats = link.stats

    assert forger.sent >= 0.8 * FLOOD_FOR_S * FLOOD_BURST * FLOOD_BURSTS_HZ
    # Every forged frame counted as forged; no genuine frame rejected for any reason.
    assert stats.signing_forged == forger.sent
    assert stats.signing_rejected == forger.sent
    assert stats.signing_replayed == stats.signing_stale == stats.signing_future == stats.signing_streams_full == 0
