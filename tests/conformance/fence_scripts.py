"""The geofence conformance scenario: one client script run unchanged against real PX4 v1.17 and
`sitl/` (the mission protocol for MAV_MISSION_TYPE_FENCE and _RALLY, its refusals, and a breach
in OFFBOARD with GF_ACTION = 2, Hold).

The fence, in metres from the vehicle's home (north, east): an inclusion polygon (the square
+-80 m), an exclusion polygon (north 20..40, east -10..10: its south edge 20 m north of home)
and an inclusion circle (radius 120 m about home). The vehicle climbs to about 5 m in OFFBOARD
and is then sent north at `APPROACH_M_S` straight at the exclusion zone's south edge.
"""

from __future__ import annotations

import math
import time

import numpy as np

from pymavlink.dialects.v20 import common as mavlink2

from tests.conformance.backends import Truth
from tests.conformance.client import Client, mode_name, param_number
from tests.conformance.scripts import Recorder, TruthFn, _fast_heartbeat, _wait

FENCE, RALLY = mavlink2.MAV_MISSION_TYPE_FENCE, mavlink2.MAV_MISSION_TYPE_RALLY
POLY_IN = mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
POLY_OUT = mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_IN = mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_OUT = mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RALLY_POINT = mavlink2.MAV_CMD_NAV_RALLY_POINT
GLOBAL_INT = mavlink2.MAV_FRAME_GLOBAL_INT
REL_INT = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
#: MAV_SYS_STATUS_GEOFENCE (1 << 20).
GEOFENCE_BIT = mavlink2.MAV_SYS_STATUS_GEOFENCE
EARTH_RADIUS_M = 6_371_000.0
#: The exclusion zone's south edge, north of home (m), and the approach speed (m/s).
EDGE_N_M = 20.0
APPROACH_M_S = 2.0
INCLUSION_SQUARE = ((80.0, -80.0), (80.0, 80.0), (-80.0, 80.0), (-80.0, -80.0))
EXCLUSION_SQUARE = ((40.0, -10.0), (40.0, 10.0), (EDGE_N_M, 10.0), (EDGE_N_M, -10.0))
CIRCLE_RADIUS_M = 120.0
RALLY_NE_M = ((-30.0, 0.0), (0.0, -30.0))
RALLY_HEIGHT_M = 15.0


class Geo:
    """Flat-earth offsets (north, east in m) about a home in degrees (fine within 200 m)."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> None:
        self.lat_deg, self.lon_deg, self.alt_amsl_m = lat_deg, lon_deg, alt_amsl_m

    def e7(self, north_m: float, east_m: float) -> tuple[int, int]:
        lat = self.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return round(lat * 1e7), round(lon * 1e7)


def fence_items(geo: Geo) -> list[tuple[int, int, float, int, int, float]]:
    """(command, frame, param1, x, y, z) of the scenario's fence."""
    items = []
    for n, e in INCLUSION_SQUARE:
        items.append((POLY_IN, GLOBAL_INT, float(len(INCLUSION_SQUARE)), *geo.e7(n, e), 0.0))
    for n, e in EXCLUSION_SQUARE:
        items.append((POLY_OUT, GLOBAL_INT, float(len(EXCLUSION_SQUARE)), *geo.e7(n, e), 0.0))
    items.append((CIRCLE_IN, REL_INT, CIRCLE_RADIUS_M, *geo.e7(0.0, 0.0), 0.0))
    return items


def rally_items(geo: Geo) -> list[tuple[int, int, float, int, int, float]]:
    return [(RALLY_POINT, REL_INT, 0.0, *geo.e7(n, e), RALLY_HEIGHT_M) for n, e in RALLY_NE_M]


# --- the mission protocol, client side ---------------------------------------------------------
def _send_item(client: Client, seq: int, item: tuple, mission_type: int) -> None:
    command, frame, p1, x, y, z = item
    client.conn.mav.mission_item_int_send(
        client.system_id, 1, seq, frame, command, 0, 1, p1, 0.0, 0.0, 0.0, x, y, z, mission_type
    )


def _acks(client: Client, since_s: float) -> list[int]:
    return [int(r.msg.type) for r in client.messages("MISSION_ACK", since_s=since_s)]


def upload(client: Client, items: list[tuple], mission_type: int, timeout_s: float = 10.0) -> int | None:
    """A whole upload, answering each MISSION_REQUEST(_INT); the final MISSION_ACK's type."""
    t0 = time.monotonic()
    client.conn.mav.mission_count_send(client.system_id, 1, len(items), mission_type)
    sent: set[int] = set()
    end = t0 + timeout_s
    last_req_s = t0
    while time.monotonic() < end:
        acks = client.messages("MISSION_ACK", since_s=t0)
        if acks:
            return int(acks[-1].msg.type)
        for kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            for r in client.messages(kind, since_s=last_req_s):
                last_req_s = max(last_req_s, r.t_s + 1e-6)
                if r.msg.mission_type == mission_type and r.msg.seq < len(items):
                    _send_item(client, r.msg.seq, items[r.msg.seq], mission_type)
                    sent.add(r.msg.seq)
        time.sleep(0.01)
    return None


def download(client: Client, mission_type: int, *, use_int: bool = True, timeout_s: float = 10.0) -> dict:
    """MISSION_REQUEST_LIST, then each item; {"count", "items": [(msg type, command, frame,
    param1, x, y, z, mission_type)], "ack_sent"}; count None when no MISSION_COUNT came."""
    t0 = time.monotonic()
    client.conn.mav.mission_request_list_send(client.system_id, 1, mission_type)
    r = client.wait_for("MISSION_COUNT", 3.0, lambda m: m.mission_type == mission_type, since_s=t0)
    if r is None:
        return {"count": None, "items": []}
    count = int(r.msg.count)
    items = []
    for seq in range(count):
        got = None
        for _ in range(3):
            sent = time.monotonic()
            if use_int:
                client.conn.mav.mission_request_int_send(client.system_id, 1, seq, mission_type)
            else:
                client.conn.mav.mission_request_send(client.system_id, 1, seq, mission_type)
            for kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
                got = client.wait_for(kind, 1.0, lambda m, s=seq: m.seq == s, since_s=sent)
                if got is not None:
                    break
            if got is not None:
                break
        if got is None:
            return {"count": count, "items": items, "error": f"no item {seq}"}
        m = got.msg
        p1 = round(float(m.param1), 3)
        x, y = (int(m.x), int(m.y)) if m.get_type() == "MISSION_ITEM_INT" else (round(m.x, 6), round(m.y, 6))
        items.append((m.get_type(), int(m.command), int(m.frame), p1, x, y, round(float(m.z), 2), int(m.mission_type)))
    client.conn.mav.mission_ack_send(client.system_id, 1, mavlink2.MAV_MISSION_ACCEPTED, mission_type)
    return {"count": count, "items": items}


def relative(readback: dict, uploaded: list[tuple]) -> dict:
    """A download's items with their positions as offsets from what was uploaded (1e-7 deg; the
    backends' homes differ by a few metres): (message, command, frame, param1, dlat, dlon, z,
    mission_type)."""
    items = []
    for got, sent in zip(readback["items"], uploaded):
        kind, command, frame, p1, x, y, z, mission_type = got
        # MISSION_ITEM carries degrees as float32: 3.8e-6 deg (0.4 m) of resolution at 47 deg.
        grain = 100 if kind == "MISSION_ITEM" else 10
        if kind == "MISSION_ITEM":
            x, y = round(x * 1e7), round(y * 1e7)
        dlat, dlon = round((x - sent[3]) / grain) * grain, round((y - sent[4]) / grain) * grain
        items.append((kind, command, frame, p1, dlat, dlon, z, mission_type))
    return {**readback, "items": items}


def _cancel(client: Client, mission_type: int) -> None:
    client.conn.mav.mission_ack_send(client.system_id, 1, mavlink2.MAV_MISSION_OPERATION_CANCELLED, mission_type)
    time.sleep(0.3)


def _first_reply(client: Client, since_s: float, timeout_s: float = 2.0) -> str | None:
    """'ACK <type>' or 'REQUEST <seq>' (whichever came first), None for silence."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        replies = [(r.t_s, f"ACK {int(r.msg.type)}") for r in client.messages("MISSION_ACK", since_s=since_s)]
        for kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            replies += [(r.t_s, f"REQUEST {r.msg.seq}") for r in client.messages(kind, since_s=since_s)]
        if replies:
            return min(replies)[1]
        time.sleep(0.02)
    return None


def _count_reply(client: Client, count: int, mission_type: int) -> str | None:
    t0 = time.monotonic()
    client.conn.mav.mission_count_send(client.system_id, 1, count, mission_type)
    reply = _first_reply(client, t0)
    if reply is not None and reply.startswith("REQUEST"):
        _cancel(client, mission_type)
    return reply


def _texts(client: Client, since_s: float) -> list[str]:
    return [t.rstrip("\x00").rstrip("\t") for t in client.statustexts(since_s)]


def protocol_cases(client: Client, geo: Geo, out: dict) -> None:
    """The refusal paths, each answered as the autopilot answers it."""
    fence = fence_items(geo)
    # The storage limits: the largest count accepted, the first refused.
    out["count_fence_65535"] = _count_reply(client, 65535, FENCE)
    for n in (63, 64, 65):
        out[f"count_fence_{n}"] = _count_reply(client, n, FENCE)
    for n in (31, 32, 33):
        out[f"count_rally_{n}"] = _count_reply(client, n, RALLY)
    # A polygon of two vertices.
    two = [(POLY_IN, GLOBAL_INT, 2.0, *geo.e7(0, 0), 0.0), (POLY_IN, GLOBAL_INT, 2.0, *geo.e7(10, 0), 0.0)]
    t0 = time.monotonic()
    out["ack_polygon_2_vertices"] = upload(client, two, FENCE)
    out["texts_polygon_2_vertices"] = _texts(client, t0)
    # Vertex counts that disagree (4 then 3 on a polygon of four items).
    bad = [(POLY_IN, GLOBAL_INT, 4.0 if i == 0 else 3.0, *geo.e7(*ne), 0.0) for i, ne in enumerate(INCLUSION_SQUARE)]
    t0 = time.monotonic()
    out["ack_inconsistent_vertex_counts"] = upload(client, bad, FENCE)
    out["count_after_inconsistent"] = download(client, FENCE)["count"]
    # An unsupported frame (LOCAL_NED) and an unsupported command (a waypoint in a fence).
    t0 = time.monotonic()
    out["ack_local_frame"] = upload(client, [(POLY_IN, mavlink2.MAV_FRAME_LOCAL_NED, 3.0, 0, 0, 0.0)] * 3, FENCE)
    out["ack_waypoint_in_fence"] = upload(client, [(mavlink2.MAV_CMD_NAV_WAYPOINT, GLOBAL_INT, 0.0, 0, 0, 0.0)], FENCE)
    # Clear, then a MISSION_ITEM_INT with no transfer running.
    t0 = time.monotonic()
    client.conn.mav.mission_clear_all_send(client.system_id, 1, FENCE)
    r = client.wait_for("MISSION_ACK", 2.0, since_s=t0)
    out["ack_clear_fence"] = None if r is None else int(r.msg.type)
    out["count_after_clear"] = download(client, FENCE)["count"]
    t0 = time.monotonic()
    _send_item(client, 5, fence[0], FENCE)
    out["reply_item_no_transfer"] = _first_reply(client, t0, 1.0)
    # Busy: a rally MISSION_COUNT, a rally REQUEST_LIST and a CLEAR_ALL after one fence item.
    t0 = time.monotonic()
    client.conn.mav.mission_count_send(client.system_id, 1, 3, FENCE)
    client.wait_for("MISSION_REQUEST_INT", 2.0, lambda m: m.seq == 0, since_s=t0)
    _send_item(client, 0, fence[0], FENCE)
    client.wait_for("MISSION_REQUEST_INT", 2.0, lambda m: m.seq == 1, since_s=t0)
    t1 = time.monotonic()
    client.conn.mav.mission_count_send(client.system_id, 1, 2, RALLY)
    out["reply_rally_count_during_fence_upload"] = _first_reply(client, t1, 1.0)
    t1 = time.monotonic()
    client.conn.mav.mission_request_list_send(client.system_id, 1, RALLY)
    r = client.wait_for("MISSION_COUNT", 1.0, since_s=t1)
    out["count_reply_rally_list_during_fence_upload"] = None if r is None else int(r.msg.count)
    t1 = time.monotonic()
    client.conn.mav.mission_clear_all_send(client.system_id, 1, RALLY)
    r = client.wait_for("MISSION_ACK", 1.0, since_s=t1)
    out["ack_clear_during_fence_upload"] = None if r is None else int(r.msg.type)
    # A rally item inside the fence upload, then the item of an unexpected seq.
    t1 = time.monotonic()
    _send_item(client, 1, rally_items(geo)[0], RALLY)
    out["reply_rally_item_in_fence_upload"] = _first_reply(client, t1, 1.0)
    t1 = time.monotonic()
    _send_item(client, 2, fence[2], FENCE)
    time.sleep(0.3)
    out["acks_after_wrong_seq_item"] = _acks(client, t1)
    out["busy_texts"] = _texts(client, t0)
    # Abandoned: say nothing more; the re-requests and the timeout.
    t1 = time.monotonic()
    time.sleep(6.5)
    reqs = [r for r in client.messages("MISSION_REQUEST_INT", since_s=t1)]
    out["abandoned_rerequests"] = len(reqs)
    out["abandoned_rerequest_seqs"] = sorted({int(r.msg.seq) for r in reqs})
    out["abandoned_rerequest_period_s"] = (
        round((reqs[-1].t_s - reqs[0].t_s) / (len(reqs) - 1), 2) if len(reqs) > 1 else None
    )
    out["abandoned_last_request_after_s"] = round(reqs[-1].t_s - t1, 1) if reqs else None
    out["abandoned_texts"] = _texts(client, t1)
    out["abandoned_acks"] = _acks(client, t1)
    out["count_after_abandoned"] = download(client, FENCE)["count"]


def _sys_status_geofence(client: Client) -> tuple[bool, bool, bool] | None:
    r = client.wait_for("SYS_STATUS", 3.0)
    if r is None:
        return None
    m = r.msg
    return (
        bool(m.onboard_control_sensors_present & GEOFENCE_BIT),
        bool(m.onboard_control_sensors_enabled & GEOFENCE_BIT),
        bool(m.onboard_control_sensors_health & GEOFENCE_BIT),
    )


def _home(client: Client) -> Geo:
    r = client.wait_for("GLOBAL_POSITION_INT", 10.0, since_s=time.monotonic() - 2.0)
    assert r is not None, "no GLOBAL_POSITION_INT"
    m = r.msg
    return Geo(m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0)


def fence_upload_breach(client: Client, truth: TruthFn) -> dict:
    """The protocol cases, the fence and rally round trip, the pre-arm refusal and the breach."""
    out: dict = {}
    client.wait_heartbeat()
    # Ready for takeoff: PX4 needs its home and a fix (the conformance scripts wait the same way).
    _wait(lambda: client.wait_for("HOME_POSITION", 0.5, since_s=-math.inf) is not None, 30.0)
    client.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, float(mavlink2.MAVLINK_MSG_ID_HOME_POSITION))
    time.sleep(1.0)
    out["ack_fast_heartbeat"] = _fast_heartbeat(client)
    geo = _home(client)
    for name in ("GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "GF_PREDICT", "GF_SOURCE"):
        m = client.param_read(name)
        out[f"param_{name}"] = None if m is None else (param_number(m), int(m.param_type))
    out["sys_status_geofence_no_fence"] = _sys_status_geofence(client)
    protocol_cases(client, geo, out)

    # The round trip.
    fence, rally = fence_items(geo), rally_items(geo)
    out["ack_fence_upload"] = upload(client, fence, FENCE)
    out["ack_rally_upload"] = upload(client, rally, RALLY)
    out["fence_readback"] = relative(download(client, FENCE), fence)
    out["rally_readback"] = relative(download(client, RALLY), rally)
    out["fence_readback_float"] = relative(download(client, FENCE, use_int=False), fence)
    time.sleep(1.5)
    out["sys_status_geofence_fence"] = _sys_status_geofence(client)

    # Home inside an exclusion circle: PX4 discards such an area when it loads the fence.
    out["ack_fence_home_excluded"] = upload(client, [(CIRCLE_OUT, GLOBAL_INT, 15.0, *geo.e7(0, 0), 0.0)], FENCE)
    time.sleep(1.5)
    t1 = time.monotonic()
    out["ack_arm_home_excluded"] = client.arm(True)
    time.sleep(1.0)
    out["armed_home_excluded"] = client.armed()
    out["texts_arm_home_excluded"] = _texts(client, t1)
    out["sys_status_geofence_home_excluded"] = _sys_status_geofence(client)
    if client.armed():
        client.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
        time.sleep(1.0)
    out["ack_fence_reupload"] = upload(client, fence, FENCE)
    time.sleep(1.5)
    out.update(breach_flight(client, truth))
    return out


def _north_m(truth: TruthFn) -> float:
    t = truth()
    return float("nan") if t is None else t.pos_ned_m[0]


def breach_flight(client: Client, truth: TruthFn) -> dict:
    """GF_ACTION 2 (Hold); climb in OFFBOARD, then north at APPROACH_M_S at the exclusion zone."""
    out: dict = {}
    out["param_set_gf_action"] = client.param_set("GF_ACTION", 2, mavlink2.MAV_PARAM_TYPE_INT32) is not None
    client.stream_velocity((0.0, 0.0, 0.0))
    time.sleep(0.5)
    out["ack_offboard"] = client.set_mode(6)
    out["ack_arm"] = client.arm(True)
    client.stream_velocity((0.0, 0.0, -1.5))
    _wait(lambda: (t := truth()) is not None and -t.pos_ned_m[2] >= 5.0, 15.0)
    client.stream_velocity((0.0, 0.0, 0.0))
    time.sleep(2.0)
    start: Truth | None = truth()
    out["start_north_m"] = None if start is None else round(start.pos_ned_m[0], 2)
    t0 = time.monotonic()
    client.poll_heartbeats(True)
    rec = Recorder(truth)
    client.stream_velocity((APPROACH_M_S, 0.0, 0.0))
    # The mode change, and where the vehicle was (ground truth) when the edge was crossed.
    r = client.wait_for(
        "HEARTBEAT",
        25.0,
        lambda m: m.get_srcComponent() == 1 and mode_name(m.custom_mode) != "OFFBOARD",
        since_s=t0,
    )
    out["breach_mode"] = None if r is None else mode_name(r.msg.custom_mode)
    time.sleep(6.0)
    rec.stop()
    t, pos, vel = rec.arrays(t0)
    if r is not None and len(t):
        north = pos[:, 0]
        crossed = north >= EDGE_N_M
        out["speed_at_edge_m_s"] = round(float(vel[crossed.argmax(), 0]), 2) if crossed.any() else None
        t_cross = float(t[crossed.argmax()]) if crossed.any() else None
        out["breach_after_cross_s"] = None if t_cross is None else round(r.t_s - t_cross, 2)
        out["breach_past_edge_m"] = round(float(np.interp(r.t_s, t, north)) - EDGE_N_M, 2)
        after = t >= r.t_s
        out["peak_past_edge_m"] = round(float(north[after].max()) - EDGE_N_M, 2) if after.any() else None
    out["stop_north_m"] = round(_north_m(truth), 2)
    out["stop_past_edge_m"] = round(out["stop_north_m"] - EDGE_N_M, 2)
    out["modes_after_breach"] = client.modes_seen(t0, time.monotonic())
    out["texts_breach"] = _texts(client, t0)
    out["sys_status_geofence_breached"] = _sys_status_geofence(client)
    # Offboard again, still streaming north (inside the zone).
    t1 = time.monotonic()
    out["ack_offboard_after_breach"] = client.set_mode(6)
    time.sleep(3.0)
    out["modes_after_offboard_request"] = client.modes_seen(t1, time.monotonic())
    out["texts_offboard_after_breach"] = _texts(client, t1)
    client.poll_heartbeats(False)
    client.stream_velocity(None)
    client.set_mode(4, 6)  # AUTO.LAND
    return out


FENCE_SCRIPTS = (fence_upload_breach,)
