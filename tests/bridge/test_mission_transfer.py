"""The mission-protocol client (fence and rally lists) against a real UDP peer on 127.0.0.1: a
small pymavlink autopilot in the test that serves the lists as the spec says, or breaks the
protocol on purpose (silence, a refusal, 65,535 announced items, wrong sequences, wrong mission
types, items for another target or from another system)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink import mavutil

from bridge.apps.netports import free_udp_port_block
from bridge.errors import LinkTimeoutError
from bridge.mavlink.link import VehicleLink
from bridge.mavlink.mission_items import MavMissionResult, MavMissionType, MissionCmd, MissionFrame, MissionItem
from bridge.mavlink.mission_transfer import MissionClient, MissionTransferError

FENCE = int(MavMissionType.FENCE)
RALLY = int(MavMissionType.RALLY)
#: The peer's (the vehicle's) system id; a second sender uses another.
PEER_SYSID = 1
OTHER_SYSID = 7


def _items(n: int) -> list[MissionItem]:
    return [
        MissionItem(
            command=int(MissionCmd.FENCE_POLYGON_VERTEX_INCLUSION),
            frame=int(MissionFrame.GLOBAL),
            lat_e7=524735000 + 1000 * k,
            lon_e7=134010000 + 7 * k,
            param1=float(n),
        )
        for k in range(n)
    ]


class Peer:
    """A vehicle that serves fence and rally lists over UDP (pymavlink), with knobs that break it."""

    def __init__(self, port: int, **knobs: Any) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=PEER_SYSID, source_component=1, dialect="common"
        )
        self.other = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=OTHER_SYSID, source_component=1, dialect="common"
        )
        self.knobs = knobs
        self.lists: dict[int, list[Any]] = {FENCE: [], RALLY: []}
        self.incoming: dict[int, list[Any]] = {}
        self.expected: dict[int, int] = {}
        self.counts_ignored = 0
        self.cleared: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Peer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()
        self.other.close()

    def _run(self) -> None:
        ticks = 0
        while not self._stop.is_set():
            if ticks % 10 == 0:
                self.conn.mav.heartbeat_send(2, 12, 0, 0, 3)
            ticks += 1
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is not None:
                self._on(msg)

    # --- noise a broken or hostile peer adds before each real answer ---------------------------
    def _noise_item(self, seq: int, mission_type: int) -> None:
        m = self.conn.mav
        if not self.knobs.get("noise"):
            return
        args = (0, 5001, 0, 0, 0.0, 0.0, 0.0, 0.0, 1, 2, 0.0, mission_type)
        m.mission_item_int_send(255, 190, seq + 1, *args)  # wrong sequence
        m.mission_item_int_send(255, 190, seq, *args[:-1], FENCE if mission_type == RALLY else RALLY)  # wrong type
        m.mission_item_int_send(42, 190, seq, *args)  # for another ground station
        self.other.mav.mission_item_int_send(255, 190, seq, *args)  # from another system

    def _noise_request(self, mission_type: int) -> None:
        if self.knobs.get("noise"):
            self.conn.mav.mission_request_int_send(255, 190, 60000, mission_type)  # out of range
            self.conn.mav.mission_request_int_send(255, 190, 0, 9)  # another mission type
            self.conn.mav.mission_ack_send(255, 190, 0, 9)  # an ack of another list
            self.other.mav.mission_ack_send(255, 190, 4, mission_type)  # a refusal from another system

    def _on(self, msg: Any) -> None:
        t = msg.get_type()
        m = self.conn.mav
        mission_type = int(getattr(msg, "mission_type", 0))
        if t == "MISSION_CLEAR_ALL":
            if self.knobs.get("silent"):
                return
            self.cleared.append(mission_type)
            self.lists[mission_type] = []
            self._noise_request(mission_type)
            m.mission_ack_send(255, 190, 0, mission_type)
        elif t == "MISSION_COUNT":
            if self.knobs.get("silent"):
                return
            if self.knobs.get("ignore_counts", 0) > self.counts_ignored:
                self.counts_ignored += 1
                return
            if self.knobs.get("refuse"):
                m.mission_ack_send(255, 190, int(MavMissionResult.NO_SPACE), mission_type)
                return
            self.expected[mission_type] = msg.count
            self.incoming[mission_type] = []
            self._noise_request(mission_type)
            if msg.count == 0:
                m.mission_ack_send(255, 190, 0, mission_type)
            else:
                m.mission_request_int_send(255, 190, 0, mission_type)
        elif t == "MISSION_ITEM_INT":
            got = self.incoming.setdefault(mission_type, [])
            if msg.seq != len(got):
                return
            got.append(msg)
            self._noise_request(mission_type)
            if len(got) < self.expected.get(mission_type, 0):
                m.mission_request_int_send(255, 190, len(got), mission_type)
            else:
                self.lists[mission_type] = got
                m.mission_ack_send(255, 190, 0, mission_type)
        elif t == "MISSION_REQUEST_LIST":
            count = self.knobs.get("announce", len(self.lists[mission_type]))
            m.mission_count_send(255, 190, count, mission_type)
        elif t == "MISSION_REQUEST_INT":
            stored = self.lists[mission_type]
            self._noise_item(msg.seq, mission_type)
            if msg.seq < len(stored):
                s = stored[msg.seq]
                lon = s.y + (1 if self.knobs.get("shift_lon") and msg.seq == 2 else 0)
                m.mission_item_int_send(
                    255,
                    190,
                    s.seq,
                    s.frame,
                    s.command,
                    0,
                    0,
                    s.param1,
                    s.param2,
                    s.param3,
                    s.param4,
                    s.x,
                    lon,
                    s.z,
                    mission_type,
                )


@pytest.fixture()
def link_and_peer(request: pytest.FixtureRequest) -> Iterator[tuple[VehicleLink, Peer]]:
    knobs = getattr(request, "param", {})
    port = free_udp_port_block(1)
    link = VehicleLink("v1", f"udpin:127.0.0.1:{port}", system_id=PEER_SYSID).open()
    peer = Peer(port, **knobs).start()
    try:
        link.wait_for("heartbeat", timeout_s=5.0)
        yield link, peer
    finally:
        peer.stop()
        link.close()


def test_upload_then_download_gives_every_item_back_equal(link_and_peer: tuple[VehicleLink, Peer]) -> None:
    link, peer = link_and_peer
    client = MissionClient(link, timeout_s=0.5)
    items = _items(9)
    client.clear(FENCE)
    client.upload(items, FENCE)
    assert [(i.x, i.y) for i in peer.lists[FENCE]] == [(i.lat_e7, i.lon_e7) for i in items]
    got = client.download(FENCE)
    assert [mine.differences(theirs) for mine, theirs in zip(items, got)] == [[]] * 9
    assert got == items
    # The other list is untouched, and an empty one is a list of none.
    assert client.download(RALLY) == []
    assert peer.cleared == [FENCE]


@pytest.mark.parametrize("link_and_peer", [{"noise": True}], indirect=True)
def test_wrong_sequence_type_target_and_system_are_ignored_and_counted(link_and_peer: tuple[VehicleLink, Peer]) -> None:
    link, _ = link_and_peer
    client = MissionClient(link, timeout_s=0.5)
    items = _items(5)
    client.clear(FENCE)
    client.upload(items, FENCE)
    assert client.download(FENCE) == items
    stats = client.stats
    assert stats.wrong_sequence >= 5 and stats.wrong_mission_type >= 5 and stats.wrong_target >= 5, stats
    assert stats.unexpected >= 1  # the ACK of another list during the upload
    assert link.stats.foreign_system >= 5  # never reached the client


@pytest.mark.parametrize("link_and_peer", [{"announce": 65535}], indirect=True)
def test_a_count_of_65535_on_download_is_refused_not_looped_on(link_and_peer: tuple[VehicleLink, Peer]) -> None:
    link, _ = link_and_peer
    client = MissionClient(link, timeout_s=0.5)
    sent_before = link.stats.sent
    with pytest.raises(MissionTransferError, match="announced 65535 items, more than the 9 expected"):
        client.download(FENCE, max_items=9)
    assert link.stats.sent - sent_before == 2  # the request and the NO_SPACE ack: no item asked for


@pytest.mark.parametrize("link_and_peer", [{"refuse": True}], indirect=True)
def test_a_refused_upload_names_the_vehicle_and_the_result(link_and_peer: tuple[VehicleLink, Peer]) -> None:
    link, _ = link_and_peer
    with pytest.raises(MissionTransferError, match=r"v1: uploading 3 FENCE items: refused \(MAV_MISSION_NO_SPACE\)"):
        MissionClient(link, timeout_s=0.5).upload(_items(3), FENCE)


@pytest.mark.parametrize("link_and_peer", [{"ignore_counts": 2}], indirect=True)
def test_a_lost_count_is_resent(link_and_peer: tuple[VehicleLink, Peer]) -> None:
    link, peer = link_and_peer
    client = MissionClient(link, timeout_s=0.3, retries=5)
    client.upload(_items(4), FENCE)
    assert client.stats.retries == 2 and len(peer.lists[FENCE]) == 4


@pytest.mark.parametrize("link_and_peer", [{"silent": True}], indirect=True)
def test_a_silent_peer_ends_in_a_timeout_after_the_bounded_retries(link_and_peer: tuple[VehicleLink, Peer]) -> None:
    link, _ = link_and_peer
    client = MissionClient(link, timeout_s=0.2, retries=2)
    with pytest.raises(LinkTimeoutError, match="MISSION_REQUEST of uploading 2 FENCE items from v1"):
        client.upload(_items(2), FENCE)
    assert client.stats.retries == 2
    with pytest.raises(LinkTimeoutError, match="MISSION_ACK of clearing the RALLY list"):
        client.clear(RALLY)


@pytest.mark.parametrize("link_and_peer", [{"shift_lon": True}], indirect=True)
def test_an_item_read_back_one_e7_off_is_a_difference_naming_the_field(link_and_peer: tuple[VehicleLink, Peer]) -> None:
    link, _ = link_and_peer
    client = MissionClient(link, timeout_s=0.5)
    items = _items(4)
    client.upload(items, FENCE)
    got = client.download(FENCE)
    diffs = [mine.differences(theirs) for mine, theirs in zip(items, got)]
    assert diffs[2] == [f"lon_e7 {items[2].lon_e7 + 1} (sent {items[2].lon_e7})"]
    assert diffs[:2] == [[], []] and diffs[3] == []


def test_frames_float_and_int_spelling_are_the_same_but_others_differ() -> None:
    item = _items(1)[0]
    assert item.differences(MissionItem(**{**item.__dict__, "frame": int(MissionFrame.GLOBAL_INT)})) == []
    assert item.differences(MissionItem(**{**item.__dict__, "frame": int(MissionFrame.GLOBAL_RELATIVE_ALT)})) == [
        "frame 3 (sent 0)"
    ]
    assert item.differences(MissionItem(**{**item.__dict__, "param1": 5.0})) == ["param1 5 (sent 1)"]
