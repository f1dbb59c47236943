"""The mission protocol of the simulated vehicle (FENCE and RALLY lists), over real UDP with
pymavlink's codec as the client, and its state machine driven with a test clock.

Every answer asserted here is the one real PX4 v1.17 SITL gave to the same message (the fence
conformance scenario, tests/conformance/fence_scripts.py, and docs/SITL.md).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from sitl.mission_store import PROTOCOL_TIMEOUT_S, RETRY_TIMEOUT_S, MissionServer, State
from tests.sitl.conftest import HOME, Client

FENCE, RALLY, MISSION = mavlink2.MAV_MISSION_TYPE_FENCE, mavlink2.MAV_MISSION_TYPE_RALLY, 0
POLY_IN = mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
POLY_OUT = mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_IN = mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
RALLY_POINT = mavlink2.MAV_CMD_NAV_RALLY_POINT
GLOBAL_INT, REL_INT = mavlink2.MAV_FRAME_GLOBAL_INT, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
ACCEPTED, ERROR = mavlink2.MAV_MISSION_ACCEPTED, mavlink2.MAV_MISSION_ERROR
NO_SPACE = mavlink2.MAV_MISSION_NO_SPACE
UNSUPPORTED_FRAME, UNSUPPORTED = mavlink2.MAV_MISSION_UNSUPPORTED_FRAME, mavlink2.MAV_MISSION_UNSUPPORTED


def e7(north_m: float, east_m: float) -> tuple[int, int]:
    lat = HOME.lat_deg + math.degrees(north_m / 6_371_000.0)
    lon = HOME.lon_deg + math.degrees(east_m / (6_371_000.0 * math.cos(math.radians(HOME.lat_deg))))
    return round(lat * 1e7), round(lon * 1e7)


def item(
    seq: int,
    command: int,
    p1: float,
    ne: tuple[float, float],
    *,
    frame: int = GLOBAL_INT,
    z: float = 0.0,
    mission_type: int = FENCE,
    target: int = 1,
) -> mavlink2.MAVLink_mission_item_int_message:
    return mavlink2.MAVLink_mission_item_int_message(
        target, 1, seq, frame, command, 0, 1, p1, 0.0, 0.0, 0.0, *e7(*ne), z, mission_type
    )


SQUARE = ((30.0, -30.0), (30.0, 30.0), (-30.0, 30.0), (-30.0, -30.0))
HOLE = ((15.0, -5.0), (15.0, 5.0), (10.0, 5.0), (10.0, -5.0))


def fence_items() -> list[mavlink2.MAVLink_mission_item_int_message]:
    items = [item(i, POLY_IN, 4, ne) for i, ne in enumerate(SQUARE)]
    items += [item(4 + i, POLY_OUT, 4, ne) for i, ne in enumerate(HOLE)]
    items.append(item(8, CIRCLE_IN, 50.0, (0.0, 0.0), frame=REL_INT))
    return items


def rally_items() -> list[mavlink2.MAVLink_mission_item_int_message]:
    return [
        item(i, RALLY_POINT, 0, ne, frame=REL_INT, z=15.0, mission_type=RALLY)
        for i, ne in enumerate(((-20, 0), (0, -20)))
    ]


def upload(c: Client, items: list, mission_type: int) -> int | None:
    """A whole upload answering each MISSION_REQUEST_INT; the final MISSION_ACK's type."""
    c.pump(0.0)
    c.send(mavlink2.MAVLink_mission_count_message(1, 1, len(items), mission_type))
    for _ in range(len(items) + 5):
        reply = c.wait_for("MISSION_REQUEST_INT", 1.0) if items else None
        if reply is None:
            ack = c.wait_for("MISSION_ACK", 1.0)
            return None if ack is None else ack.type
        c.send(items[reply.seq])
        ack = c.wait_for("MISSION_ACK", 0.1)
        if ack is not None:
            return ack.type
    return None


def download(c: Client, mission_type: int, *, use_int: bool = True) -> list:
    c.pump(0.0)
    c.send(mavlink2.MAVLink_mission_request_list_message(1, 1, mission_type))
    count = c.wait_for("MISSION_COUNT", 2.0)
    assert count is not None and count.mission_type == mission_type
    out = []
    kind = "MISSION_ITEM_INT" if use_int else "MISSION_ITEM"
    for seq in range(count.count):
        req = mavlink2.MAVLink_mission_request_int_message if use_int else mavlink2.MAVLink_mission_request_message
        c.send(req(1, 1, seq, mission_type))
        got = c.wait_for(kind, 2.0, lambda m, s=seq: m.seq == s)
        assert got is not None, f"no {kind} {seq}"
        out.append(got)
    c.send(mavlink2.MAVLink_mission_ack_message(1, 1, ACCEPTED, mission_type))
    return out


def first_reply(c: Client, timeout_s: float = 1.0) -> str | None:
    end_msgs = c.pump(timeout_s)
    for _, m in end_msgs:
        if m.get_type() == "MISSION_ACK":
            return f"ACK {m.type}"
        if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return f"REQUEST {m.seq}"
    return None


def texts(c: Client) -> list[str]:
    return [m.text for _, m in c.received if m.get_type() == "STATUSTEXT"]


def test_fence_and_rally_upload_then_read_back_item_by_item(sim_factory) -> None:
    sim, (c,) = sim_factory(1)
    fence, rally = fence_items(), rally_items()
    assert upload(c, fence, FENCE) == ACCEPTED
    assert upload(c, rally, RALLY) == ACCEPTED
    back = download(c, FENCE)
    assert [(m.command, m.param1, m.x, m.y, m.z, m.mission_type) for m in back] == [
        (m.command, m.param1, m.x, m.y, m.z, FENCE) for m in fence
    ]
    # PX4 keeps no "relative" flag for a fence point: the circle sent in GLOBAL_RELATIVE_ALT_INT
    # comes back in GLOBAL_INT; a rally point keeps its relative frame.
    assert {m.frame for m in back} == {GLOBAL_INT}
    rback = download(c, RALLY)
    assert [(m.command, m.frame, m.x, m.y, m.z, m.mission_type) for m in rback] == [
        (m.command, REL_INT, m.x, m.y, m.z, RALLY) for m in rally
    ]
    # MISSION_REQUEST (not _INT): PX4 answers MISSION_ITEM, degrees as floats, MAV_FRAME_GLOBAL.
    floats = download(c, FENCE, use_int=False)
    assert all(m.frame == mavlink2.MAV_FRAME_GLOBAL for m in floats)
    assert all(abs(f.x - i.x / 1e7) < 1e-5 and abs(f.y - i.y / 1e7) < 1e-5 for f, i in zip(floats, fence))
    # The other types are untouched.
    assert download(c, MISSION) == []


def test_storage_limits_are_no_space_before_anything_is_kept(sim_factory) -> None:
    sim, (c,) = sim_factory(1)
    assert upload(c, rally_items(), RALLY) == ACCEPTED
    for count, mission_type, want in (
        (65535, FENCE, f"ACK {NO_SPACE}"),
        (65, FENCE, f"ACK {NO_SPACE}"),
        (64, FENCE, "REQUEST 0"),
        (33, RALLY, f"ACK {NO_SPACE}"),
        (32, RALLY, "REQUEST 0"),
        (1, 7, f"ACK {NO_SPACE}"),
    ):
        c.send(mavlink2.MAVLink_mission_count_message(1, 1, count, mission_type))
        assert first_reply(c, 0.5) == want, (count, mission_type)
        if want.startswith("REQUEST"):
            c.send(mavlink2.MAVLink_mission_ack_message(1, 1, mavlink2.MAV_MISSION_OPERATION_CANCELLED, mission_type))
            c.pump(0.2)
    assert len(download(c, RALLY)) == 2


def test_invalid_items_end_the_upload_with_px4s_answer_and_keep_the_stored_list(sim_factory) -> None:
    sim, (c,) = sim_factory(1)
    assert upload(c, fence_items(), FENCE) == ACCEPTED
    two = [item(0, POLY_IN, 2, (0, 0)), item(1, POLY_IN, 2, (10, 0))]
    assert upload(c, two, FENCE) == ERROR  # a polygon of fewer than 3 vertices
    local = [item(i, POLY_IN, 3, (0, 0), frame=mavlink2.MAV_FRAME_LOCAL_NED) for i in range(3)]
    assert upload(c, local, FENCE) == UNSUPPORTED_FRAME
    assert upload(c, [item(0, 31000, 0, (0, 0))], FENCE) == UNSUPPORTED  # a command PX4 does not parse
    assert (
        upload(c, [item(0, CIRCLE_IN, 20.0, (0, 0), mission_type=MISSION)], MISSION) == ERROR
    )  # fence item in a mission
    assert [m.command for m in download(c, FENCE)] == [m.command for m in fence_items()]
    # Vertex counts that disagree are PX4's problem at load time, not the protocol's: accepted.
    odd = [item(i, POLY_IN, 4 if i == 0 else 3, ne) for i, ne in enumerate(SQUARE)]
    assert upload(c, odd, FENCE) == ACCEPTED
    assert len(download(c, FENCE)) == 4


def test_refusals_while_a_transfer_runs_and_without_one(sim_factory) -> None:
    sim, (c,) = sim_factory(1)
    fence = fence_items()
    assert upload(c, fence[:4], FENCE) == ACCEPTED
    c.send(item(5, POLY_IN, 4, (0, 0)))
    assert first_reply(c, 0.5) == f"ACK {ERROR}"  # no transfer
    c.send(mavlink2.MAVLink_mission_count_message(1, 1, 3, FENCE))
    assert c.wait_for("MISSION_REQUEST_INT", 1.0, lambda m: m.seq == 0) is not None
    c.send(fence[0])
    assert c.wait_for("MISSION_REQUEST_INT", 1.0, lambda m: m.seq == 1) is not None
    c.send(mavlink2.MAVLink_mission_count_message(1, 1, 2, RALLY))
    assert first_reply(c, 0.5) == f"ACK {ERROR}"  # busy with the fence
    c.send(mavlink2.MAVLink_mission_request_list_message(1, 1, RALLY))
    assert c.wait_for("MISSION_COUNT", 0.5) is None  # ignored, already active
    c.send(mavlink2.MAVLink_mission_clear_all_message(1, 1, RALLY))
    assert c.wait_for("MISSION_ACK", 0.5) is None  # ignored, busy
    c.send(item(1, RALLY_POINT, 0, (0, 0), mission_type=RALLY))
    assert first_reply(c, 0.5) == f"ACK {ERROR}"  # an item of another type
    c.send(fence[2])  # out of sequence: ignored; the re-request asks for 1 again
    replies = [m for _, m in c.pump(0.6) if m.get_type() in ("MISSION_ACK", "MISSION_REQUEST_INT")]
    assert replies and all(m.get_type() == "MISSION_REQUEST_INT" and m.seq == 1 for m in replies)
    assert any("Busy" in t for t in texts(c))
    c.send(fence[1])
    c.send(fence[2])
    assert c.wait_for("MISSION_ACK", 1.0).type == ACCEPTED
    assert len(download(c, FENCE)) == 3


def test_clear_all_and_count_zero_empty_the_list(sim_factory) -> None:
    sim, (c,) = sim_factory(1)
    assert upload(c, fence_items(), FENCE) == ACCEPTED
    assert upload(c, rally_items(), RALLY) == ACCEPTED
    c.send(mavlink2.MAVLink_mission_clear_all_message(1, 1, FENCE))
    ack = c.wait_for("MISSION_ACK", 1.0)
    assert ack.type == ACCEPTED and ack.mission_type == FENCE
    assert download(c, FENCE) == [] and len(download(c, RALLY)) == 2
    assert upload(c, [], RALLY) == ACCEPTED
    assert download(c, RALLY) == []


def test_hostile_count_allocates_nothing_and_a_mission_for_another_system_is_ignored(sim_factory) -> None:
    sim, (c,) = sim_factory(1)
    c.send(mavlink2.MAVLink_mission_count_message(2, 1, 3, FENCE))  # another system
    assert first_reply(c, 0.5) is None
    server = _server()
    server.handle(_msg(mavlink2.MAVLink_mission_count_message(1, 1, 65535, MISSION)), 0.0)
    assert server.state == State.IDLE and server.sent[-1].type == NO_SPACE
    assert server._staging == []


# --- the state machine with a test clock ---------------------------------------------------------


class _Server(MissionServer):
    sent: list
    texts: list


def _server() -> _Server:
    sent: list = []
    said: list = []
    server = _Server(1, 1, send=sent.append, text=lambda sev, t: said.append(t))
    server.sent, server.texts = sent, said
    return server


def _msg(msg, src=(255, 190)):
    msg.pack(mavlink2.MAVLink(None, *src))  # sets the header's source system and component
    return msg


def test_abandoned_upload_is_re_requested_then_times_out_keeping_the_stored_fence() -> None:
    server = _server()
    server.handle(_msg(mavlink2.MAVLink_mission_count_message(1, 1, 1, FENCE)), 0.0)
    server.handle(_msg(item(0, CIRCLE_IN, 30.0, (0, 0))), 0.01)
    assert server.sent[-1].type == ACCEPTED and len(server.items(FENCE)) == 1
    server.handle(_msg(mavlink2.MAVLink_mission_count_message(1, 1, 3, FENCE)), 1.0)
    server.handle(_msg(item(0, POLY_IN, 3, (0, 0))), 1.01)
    t = 1.01
    requests = 0
    while server.state != State.IDLE and t < 20.0:
        t += 0.01
        before = len(server.sent)
        server.tick(t)
        requests += sum(1 for m in server.sent[before:] if m.get_type() == "MISSION_REQUEST_INT" and m.seq == 1)
    # Re-requested every RETRY_TIMEOUT_S, abandoned PROTOCOL_TIMEOUT_S after the last item came.
    assert abs(t - 1.01 - PROTOCOL_TIMEOUT_S) < 0.05
    assert requests == int(PROTOCOL_TIMEOUT_S / (RETRY_TIMEOUT_S + 0.01))
    assert server.texts[-1] == "Operation timeout"
    assert [i.command for i in server.items(FENCE)] == [CIRCLE_IN]  # the stored fence is unchanged
    assert not any(m.get_type() == "MISSION_ACK" for m in server.sent[2:])  # PX4 sends no ACK


def test_a_download_the_client_abandons_times_out_and_a_lost_ack_is_answered_again() -> None:
    server = _server()
    server.handle(_msg(mavlink2.MAVLink_mission_count_message(1, 1, 1, FENCE)), 0.0)
    server.handle(_msg(item(0, CIRCLE_IN, 30.0, (0, 0))), 0.01)
    server.handle(_msg(item(0, CIRCLE_IN, 30.0, (0, 0))), 0.02)  # our ACK was lost: sent again
    assert [m.type for m in server.sent if m.get_type() == "MISSION_ACK"] == [ACCEPTED, ACCEPTED]
    server.handle(_msg(mavlink2.MAVLink_mission_request_list_message(1, 1, RALLY)), 1.0)
    assert server.state == State.SENDLIST
    server.tick(1.0 + PROTOCOL_TIMEOUT_S + 0.01)
    assert server.state == State.IDLE and server.texts[-1] == "Operation timeout"
    # A partner mismatch is refused with PX4's text and no reply.
    server.handle(_msg(mavlink2.MAVLink_mission_request_list_message(1, 1, FENCE)), 10.0)
    n = len(server.sent)
    server.handle(_msg(mavlink2.MAVLink_mission_request_int_message(1, 1, 0, FENCE), src=(9, 9)), 10.1)
    assert len(server.sent) == n and server.texts[-1] == "WPM: REJ. CMD: partner id mismatch"
