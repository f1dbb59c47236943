"""The simulated vehicle's mission protocol server: PX4 v1.17's `MavlinkMissionManager`
(src/modules/mavlink/mavlink_mission.cpp) for MAV_MISSION_TYPE_MISSION, _FENCE and _RALLY.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT (or MISSION_REQUEST, as the client last spoke) per
item -> MISSION_ITEM_INT / MISSION_ITEM -> MISSION_ACK. Download: MISSION_REQUEST_LIST ->
MISSION_COUNT -> MISSION_REQUEST(_INT) per item -> MISSION_ITEM(_INT) -> the client's
MISSION_ACK. MISSION_CLEAR_ALL empties one type (or all). One transfer at a time, as PX4's
state machine (idle, sending a list, getting a list) has one state for every type.

What PX4 does and this does too:
- an item is re-requested every `RETRY_TIMEOUT_S` while an upload waits, and any transfer is
  abandoned ("Operation timeout") after `PROTOCOL_TIMEOUT_S` without a message from the client;
- a count above the type's storage (`MAX_COUNT`) is answered MAV_MISSION_NO_SPACE before
  anything is kept; the items of an upload go to a staging list, and the stored list is replaced
  only when the last item has arrived and passed (PX4 writes to the inactive dataman slot);
- an item in another frame than the global ones (or MAV_FRAME_MISSION for commands without a
  position) is refused MAV_MISSION_UNSUPPORTED_FRAME, a command PX4 does not parse
  MAV_MISSION_UNSUPPORTED, a polygon vertex claiming fewer than 3 vertices MAV_MISSION_ERROR, a
  fence or rally command in a mission MAV_MISSION_ERROR; each ends the upload, the stored list
  unchanged;
- an item out of sequence is ignored (the re-request asks again); a MISSION_COUNT, a
  MISSION_REQUEST_LIST or a MISSION_CLEAR_ALL while a transfer runs is refused (MISSION_ACK
  MAV_MISSION_ERROR, a STATUSTEXT, or silence, each as PX4 answers it).

Stored items keep what PX4 keeps: a fence point its command, frame, position and vertex count
or radius (params 2-4 are dropped; it reads back in MAV_FRAME_GLOBAL(_INT)); a rally point its
position and whether its altitude is relative. `crc32` keeps a CRC-32 of each stored list
(not PX4's own checksum); the MISSION_ACK and MISSION_COUNT of this MAVLink dialect carry no
opaque id.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

from pymavlink.dialects.v20 import common as mavlink2

from sitl.link import Message


class MissionType(IntEnum):
    """MAV_MISSION_TYPE."""

    MISSION = mavlink2.MAV_MISSION_TYPE_MISSION
    FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
    RALLY = mavlink2.MAV_MISSION_TYPE_RALLY
    ALL = mavlink2.MAV_MISSION_TYPE_ALL


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT (the MISSION_ACK types this server sends)."""

    ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
    ERROR = mavlink2.MAV_MISSION_ERROR
    UNSUPPORTED_FRAME = mavlink2.MAV_MISSION_UNSUPPORTED_FRAME
    UNSUPPORTED = mavlink2.MAV_MISSION_UNSUPPORTED
    NO_SPACE = mavlink2.MAV_MISSION_NO_SPACE
    INVALID = mavlink2.MAV_MISSION_INVALID
    INVALID_PARAM1 = mavlink2.MAV_MISSION_INVALID_PARAM1
    OPERATION_CANCELLED = mavlink2.MAV_MISSION_OPERATION_CANCELLED


class Cmd(IntEnum):
    """The fence and rally MAV_CMDs."""

    FENCE_RETURN_POINT = mavlink2.MAV_CMD_NAV_FENCE_RETURN_POINT
    POLYGON_INCLUSION = mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    POLYGON_EXCLUSION = mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    CIRCLE_INCLUSION = mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
    CIRCLE_EXCLUSION = mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    RALLY_POINT = mavlink2.MAV_CMD_NAV_RALLY_POINT


POLYGON_CMDS = frozenset({Cmd.POLYGON_INCLUSION, Cmd.POLYGON_EXCLUSION})
CIRCLE_CMDS = frozenset({Cmd.CIRCLE_INCLUSION, Cmd.CIRCLE_EXCLUSION})
FENCE_AND_RALLY_CMDS = POLYGON_CMDS | CIRCLE_CMDS | {Cmd.RALLY_POINT}

#: The items each type can hold (PX4 v1.17 SITL measured: 64 fence items, 32 rally points; the
#: mission figure is not measured). PX4: DM_KEY_WAYPOINTS_OFFBOARD_0_MAX,
#: DM_KEY_FENCE_POINTS_MAX, DM_KEY_SAFE_POINTS_MAX. A larger MISSION_COUNT is MAV_MISSION_NO_SPACE.
MAX_COUNT: dict[int, int] = {MissionType.MISSION: 500, MissionType.FENCE: 64, MissionType.RALLY: 32}
#: MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT: an item not received this long (s) is requested again
#: (PX4 v1.17 SITL measured: 19 re-requests in the 4.8 s before it gave up, 0.27 s apart).
RETRY_TIMEOUT_S = 0.25
#: MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT: a transfer with no message this long (s) is abandoned.
PROTOCOL_TIMEOUT_S = 5.0
#: MAV_COMP_ID_MISSIONPLANNER: a target component PX4's mission manager answers besides its own.
MISSION_PLANNER_COMPONENT = mavlink2.MAV_COMP_ID_MISSIONPLANNER

_GLOBAL_FRAMES = frozenset({mavlink2.MAV_FRAME_GLOBAL, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT})
_GLOBAL_INT_FRAMES = frozenset({mavlink2.MAV_FRAME_GLOBAL_INT, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_RELATIVE_FRAMES = frozenset({mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
#: The position commands PX4's parser takes (parse_mavlink_mission_item, global frames).
_GLOBAL_CMDS = frozenset(
    {
        mavlink2.MAV_CMD_NAV_WAYPOINT,
        mavlink2.MAV_CMD_NAV_LOITER_UNLIM,
        mavlink2.MAV_CMD_NAV_LOITER_TIME,
        mavlink2.MAV_CMD_NAV_LAND,
        mavlink2.MAV_CMD_NAV_TAKEOFF,
        mavlink2.MAV_CMD_NAV_LOITER_TO_ALT,
        mavlink2.MAV_CMD_DO_SET_ROI_LOCATION,
        mavlink2.MAV_CMD_NAV_VTOL_TAKEOFF,
        mavlink2.MAV_CMD_NAV_VTOL_LAND,
        mavlink2.MAV_CMD_CONDITION_GATE,
        *(int(c) for c in Cmd),
    }
)
#: The commands without a position PX4's parser takes (MAV_FRAME_MISSION).
_MISSION_FRAME_CMDS = frozenset(
    {
        mavlink2.MAV_CMD_DO_JUMP,
        mavlink2.MAV_CMD_DO_CHANGE_SPEED,
        mavlink2.MAV_CMD_DO_SET_HOME,
        mavlink2.MAV_CMD_DO_LAND_START,
        mavlink2.MAV_CMD_DO_TRIGGER_CONTROL,
        mavlink2.MAV_CMD_DO_DIGICAM_CONTROL,
        mavlink2.MAV_CMD_DO_MOUNT_CONFIGURE,
        mavlink2.MAV_CMD_DO_MOUNT_CONTROL,
        mavlink2.MAV_CMD_IMAGE_START_CAPTURE,
        mavlink2.MAV_CMD_IMAGE_STOP_CAPTURE,
        mavlink2.MAV_CMD_VIDEO_START_CAPTURE,
        mavlink2.MAV_CMD_VIDEO_STOP_CAPTURE,
        mavlink2.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
        mavlink2.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,
        mavlink2.MAV_CMD_SET_CAMERA_MODE,
        mavlink2.MAV_CMD_DO_VTOL_TRANSITION,
        mavlink2.MAV_CMD_NAV_DELAY,
        mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        mavlink2.MAV_CMD_DO_SET_ROI_NONE,
        mavlink2.MAV_CMD_CONDITION_DELAY,
        mavlink2.MAV_CMD_CONDITION_DISTANCE,
        mavlink2.MAV_CMD_DO_WINCH,
        mavlink2.MAV_CMD_DO_GRIPPER,
    }
)


class State(IntEnum):
    """MAVLINK_WPM_STATES."""

    IDLE = 0
    SENDLIST = 1
    GETLIST = 2


@dataclass(frozen=True)
class StoredItem:
    """One stored item, as PX4 keeps it."""

    command: int
    frame: int
    """The frame it was uploaded in (a fence point reads back in MAV_FRAME_GLOBAL(_INT))."""
    lat_e7: int
    lon_e7: int
    alt_m: float
    """Altitude as uploaded (AMSL, or above home for the relative frames), m."""
    param1: float = 0.0
    """Vertex count (polygon vertices), radius in m (circles), else the item's param1."""
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    autocontinue: int = 1

    @property
    def altitude_is_relative(self) -> bool:
        return self.frame in _RELATIVE_FRAMES

    @property
    def vertex_count(self) -> int:
        return int(self.param1)

    @property
    def radius_m(self) -> float:
        return self.param1


Send = Callable[[Message], None]
Text = Callable[[int, str], None]

CRITICAL = mavlink2.MAV_SEVERITY_CRITICAL
INFO = mavlink2.MAV_SEVERITY_INFO


class MissionServer:
    """PX4's mission manager for one vehicle: `handle` each inbound mission message, `tick` at
    the loop's rate (the retries and timeouts); replies go out through `send`, PX4's
    STATUSTEXTs through `text`. No sockets, no clock of its own (`now_s` comes in)."""

    def __init__(self, system_id: int, component_id: int, *, send: Send, text: Text) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self._send = send
        self._text = text
        self.stored: dict[int, tuple[StoredItem, ...]] = {t: () for t in MAX_COUNT}
        """The stored lists by MAV_MISSION_TYPE (replaced whole, never edited in place)."""
        self.crc32: dict[int, int] = {t: 0 for t in MAX_COUNT}
        self.generation = 0
        """Counts the changes of the stored lists (a consumer reloads when it moves)."""
        self.state = State.IDLE
        self.mission_type = int(MissionType.MISSION)
        self.int_mode = True
        self._partner: tuple[int, int] = (0, 0)
        self._transfer_seq = 0
        self._transfer_count = 0
        self._staging: list[StoredItem] = []
        self._staging_crc = 0
        self._last_recv_s = 0.0
        self._last_sent_s = 0.0

    # --- dispatch --------------------------------------------------------------------------

    def handle(self, msg: Message, now_s: float) -> None:
        """One inbound mission message (any of the protocol's types)."""
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear_all,
        }.get(msg.get_type())
        if handler is not None and self._for_me(msg):
            handler(msg, now_s)

    def tick(self, now_s: float) -> None:
        """PX4's `send()` check for timed-out operations: re-request while getting a list, give
        up after `PROTOCOL_TIMEOUT_S` without a message from the client."""
        if self.state == State.GETLIST and self._last_sent_s > 0 and now_s - self._last_sent_s > RETRY_TIMEOUT_S:
            self._request(self._transfer_seq, now_s)
        elif self.state != State.IDLE and self._last_recv_s > 0 and now_s - self._last_recv_s > PROTOCOL_TIMEOUT_S:
            self._text(CRITICAL, "Operation timeout")
            self.state = State.IDLE
            self._staging = []
        elif self.state == State.IDLE:
            self._last_sent_s = 0.0
            self._last_recv_s = 0.0

    def reset_transfer(self) -> None:
        """A reboot: whatever transfer ran is gone; the stored lists stay."""
        self.state = State.IDLE
        self._staging = []
        self._last_recv_s = self._last_sent_s = 0.0

    def items(self, mission_type: int) -> tuple[StoredItem, ...]:
        return self.stored.get(mission_type, ())

    def _for_me(self, msg: Message) -> bool:
        # CHECK_SYSID_COMPID_MISSION: the target system must be ours (0 is not taken).
        return msg.target_system == self.system_id and msg.target_component in (
            self.component_id,
            MISSION_PLANNER_COMPONENT,
            mavlink2.MAV_COMP_ID_ALL,
        )

    def _is_partner(self, msg: Message) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self._partner

    def _max_count(self) -> int:
        return MAX_COUNT.get(self.mission_type, 0)

    # --- replies ---------------------------------------------------------------------------

    def _ack(self, target: tuple[int, int], result: int) -> None:
        # PX4 also sends the list's opaque id (MAVLink's newer field); this dialect has none.
        self._send(mavlink2.MAVLink_mission_ack_message(*target, int(result), self.mission_type))

    def _request(self, seq: int, now_s: float) -> None:
        if seq >= self._max_count():
            self._text(CRITICAL, "ERROR: Waypoint index exceeds list capacity")
            return
        self._last_sent_s = now_s
        cls = (
            mavlink2.MAVLink_mission_request_int_message if self.int_mode else mavlink2.MAVLink_mission_request_message
        )
        self._send(cls(*self._partner, seq, self.mission_type))

    def _send_item(self, seq: int, now_s: float) -> None:
        self._last_sent_s = now_s
        self._send(
            item_message(self.stored[self.mission_type][seq], seq, self._partner, self.mission_type, self.int_mode)
        )

    # --- upload ----------------------------------------------------------------------------

    def _on_count(self, msg: Message, now_s: float) -> None:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.state == State.IDLE:
            self._last_recv_s = now_s
            self._partner = sender
            self.mission_type = int(getattr(msg, "mission_type", 0))
            self._staging_crc = 0
            if msg.count > self._max_count():
                self._ack(sender, MissionResult.NO_SPACE)
                return
            if msg.count == 0:
                self._replace(self.mission_type, ())
                self._ack(sender, MissionResult.ACCEPTED)
                return
            self.state = State.GETLIST
            self._transfer_seq = 0
            self._transfer_count = int(msg.count)
            self._staging = []
        elif self.state == State.GETLIST:
            self._last_recv_s = now_s
            if sender != self._partner:
                self._ack(sender, MissionResult.ERROR)
                return
            if self._transfer_seq != 0:
                self._text(CRITICAL, "WPM: REJ. CMD: Busy")
                self._ack(self._partner, MissionResult.ERROR)
                return
            # Seq 0 not received yet: our request was lost; ask again (for the first count's type).
        else:
            self._text(CRITICAL, "WPM: IGN MISSION_COUNT: Busy")
            self._ack(sender, MissionResult.ERROR)
            return
        self._request(self._transfer_seq, now_s)

    def _on_item(self, msg: Message, now_s: float) -> None:
        self.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        if not self._is_partner(msg):
            self._text(CRITICAL, "REJ. MIS ITEM: partner id mismatch")
            return
        if getattr(msg, "mission_type", 0) != self.mission_type:
            self._ack(self._partner, MissionResult.ERROR)
            return
        if self.state == State.IDLE:
            if self._transfer_seq == msg.seq + 1:
                # The last item again: our ACK was lost.
                self._ack(self._partner, MissionResult.ACCEPTED)
            else:
                self._text(CRITICAL, "IGN MISSION_ITEM: No transfer")
                self._ack(self._partner, MissionResult.ERROR)
            return
        if self.state == State.SENDLIST:
            self._text(CRITICAL, "IGN MISSION_ITEM: Busy")
            self._ack(self._partner, MissionResult.ERROR)
            return
        self._last_recv_s = now_s
        if msg.seq != self._transfer_seq:
            return  # out of sequence: ignored, the re-request asks again
        item, result = parse_item(msg, self.int_mode)
        if item is None:
            self._text(CRITICAL, "IGN MISSION_ITEM: Invalid item")
            self._abort(result)
            return
        if not self._feasible(item):
            self._abort(MissionResult.ERROR)
            return
        self._staging.append(item)
        self._staging_crc = item_crc32(item, self._staging_crc)
        self._transfer_seq = msg.seq + 1
        if self._transfer_seq < self._transfer_count:
            self._request(self._transfer_seq, now_s)
            return
        self.state = State.IDLE
        self._replace(self.mission_type, tuple(self._staging), self._staging_crc)
        self._staging = []
        self._ack(self._partner, MissionResult.ACCEPTED)

    def _feasible(self, item: StoredItem) -> bool:
        """PX4's checks of an item by the upload's type."""
        if self.mission_type == MissionType.MISSION:
            return item.command not in FENCE_AND_RALLY_CMDS
        if self.mission_type == MissionType.FENCE and item.command in POLYGON_CMDS:
            return item.vertex_count >= 3
        return True

    def _abort(self, result: int) -> None:
        self._ack(self._partner, result)
        self.state = State.IDLE
        self._staging = []

    def _replace(self, mission_type: int, items: tuple[StoredItem, ...], crc: int = 0) -> None:
        self.stored[mission_type] = items
        self.crc32[mission_type] = crc
        self.generation += 1

    # --- download --------------------------------------------------------------------------

    def _on_request_list(self, msg: Message, now_s: float) -> None:
        if self._transfer_seq == len(self.stored.get(self.mission_type, ())):
            self.state = State.IDLE  # everything was sent, the client's ACK never came
        mission_type = int(getattr(msg, "mission_type", 0))
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        same_download = self.state == State.SENDLIST and mission_type == self.mission_type and sender == self._partner
        if self.state != State.IDLE and not same_download:
            self._text(INFO, "Mission download request ignored, already active")
            return
        self._last_recv_s = now_s
        self.state = State.SENDLIST
        self.mission_type = mission_type
        self._transfer_seq = 0
        self._transfer_count = len(self.stored.get(mission_type, ()))
        self._partner = sender
        self._last_sent_s = now_s
        self._send(mavlink2.MAVLink_mission_count_message(*sender, self._transfer_count, mission_type))

    def _on_request(self, msg: Message, now_s: float) -> None:
        self.int_mode = msg.get_type() == "MISSION_REQUEST_INT"
        if not self._is_partner(msg):
            self._text(CRITICAL, "WPM: REJ. CMD: partner id mismatch")
            return
        if self.state == State.IDLE:
            return  # PX4 ignores it silently (some OSDs' protocol is buggy)
        if self.state == State.GETLIST:
            self._text(CRITICAL, "WPM: REJ. CMD: Busy")
            return
        if getattr(msg, "mission_type", 0) != self.mission_type:
            return
        self._last_recv_s = now_s
        seq = msg.seq
        if seq == self._transfer_seq and self._transfer_seq < self._transfer_count:
            self._transfer_seq += 1
        elif seq != self._transfer_seq - 1:
            self.state = State.IDLE
            self._ack(self._partner, MissionResult.ERROR)
            self._text(CRITICAL, "WPM: REJ. CMD: Req. WP was unexpected")
            return
        if seq < len(self.stored[self.mission_type]):
            self._send_item(seq, now_s)
        else:
            self.state = State.IDLE
            self._ack(self._partner, MissionResult.ERROR)
            self._text(CRITICAL, "WPM: REJ. CMD: Req. WP was unexpected")

    def _on_ack(self, msg: Message, now_s: float) -> None:
        if not self._is_partner(msg):
            self._text(CRITICAL, "REJ. WP CMD: partner id mismatch")
            return
        if self.state == State.SENDLIST and getattr(msg, "mission_type", 0) == self.mission_type:
            self._last_recv_s = now_s
            self.state = State.IDLE
        elif self.state == State.GETLIST:
            if msg.type == MissionResult.UNSUPPORTED:
                self.int_mode = not self.int_mode
                self._request(self._transfer_seq, now_s)
            elif msg.type == MissionResult.OPERATION_CANCELLED:
                self.state = State.IDLE
                self._staging = []

    # --- clear -----------------------------------------------------------------------------

    def _on_clear_all(self, msg: Message, now_s: float) -> None:
        if self.state != State.IDLE:
            self._text(CRITICAL, "WPM: IGN CLEAR CMD: Busy")
            return
        self._last_recv_s = now_s
        self.mission_type = int(getattr(msg, "mission_type", 0))
        cleared = list(MAX_COUNT) if self.mission_type == MissionType.ALL else [self.mission_type]
        for t in cleared:
            if t in self.stored:
                self._replace(t, ())
        # PX4 acknowledges an unknown type too (it logs "not handled" and answers ACCEPTED).
        self._ack((msg.get_srcSystem(), msg.get_srcComponent()), MissionResult.ACCEPTED)


def parse_item(msg: Message, int_mode: bool) -> tuple[StoredItem | None, int]:
    """PX4's `parse_mavlink_mission_item`: the item to store, or None and the MISSION_ACK result."""
    frame = msg.frame
    command = msg.command
    if frame in _GLOBAL_FRAMES or (int_mode and frame in _GLOBAL_INT_FRAMES):
        if command not in _GLOBAL_CMDS:
            return None, MissionResult.UNSUPPORTED
        if int_mode:
            lat_e7, lon_e7 = int(msg.x), int(msg.y)
        else:
            lat_e7, lon_e7 = round(msg.x * 1e7), round(msg.y * 1e7)
        param1 = msg.param1
        if command in POLYGON_CMDS:
            param1 = float(int(msg.param1 + 0.5) & 0xFFFF)  # PX4: (uint16_t)(param1 + 0.5f)
        keep_params = command not in FENCE_AND_RALLY_CMDS
        return (
            StoredItem(
                command=command,
                frame=frame,
                lat_e7=lat_e7,
                lon_e7=lon_e7,
                alt_m=float(msg.z),
                param1=float(param1) if command != Cmd.RALLY_POINT else 0.0,
                param2=msg.param2 if keep_params else 0.0,
                param3=msg.param3 if keep_params else 0.0,
                param4=msg.param4 if keep_params else 0.0,
                autocontinue=msg.autocontinue,
            ),
            MissionResult.ACCEPTED,
        )
    if frame == mavlink2.MAV_FRAME_MISSION:
        if command not in _MISSION_FRAME_CMDS:
            return None, MissionResult.UNSUPPORTED
        x, y = (int(msg.x), int(msg.y)) if int_mode else (round(msg.x), round(msg.y))
        return (
            StoredItem(command, frame, x, y, float(msg.z), msg.param1, msg.param2, msg.param3, msg.param4),
            MissionResult.ACCEPTED,
        )
    return None, MissionResult.UNSUPPORTED_FRAME


def item_message(item: StoredItem, seq: int, target: tuple[int, int], mission_type: int, int_mode: bool) -> Message:
    """PX4's `format_mavlink_mission_item`: a stored item as MISSION_ITEM_INT (or MISSION_ITEM)."""
    if item.frame == mavlink2.MAV_FRAME_MISSION:
        frame = item.frame
    elif mission_type == MissionType.FENCE:
        # A fence point keeps no "relative" flag: it reads back in the absolute frame.
        frame = mavlink2.MAV_FRAME_GLOBAL_INT if int_mode else mavlink2.MAV_FRAME_GLOBAL
    elif item.altitude_is_relative:
        frame = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if int_mode else mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT
    else:
        frame = mavlink2.MAV_FRAME_GLOBAL_INT if int_mode else mavlink2.MAV_FRAME_GLOBAL
    params = (item.param1, item.param2, item.param3, item.param4)
    if int_mode:
        return mavlink2.MAVLink_mission_item_int_message(
            *target,
            seq,
            frame,
            item.command,
            0,
            item.autocontinue,
            *params,
            item.lat_e7,
            item.lon_e7,
            item.alt_m,
            mission_type,
        )
    scale = 1.0 if item.frame == mavlink2.MAV_FRAME_MISSION else 1e-7
    return mavlink2.MAVLink_mission_item_message(
        *target,
        seq,
        frame,
        item.command,
        0,
        item.autocontinue,
        *params,
        item.lat_e7 * scale,
        item.lon_e7 * scale,
        item.alt_m,
        mission_type,
    )


def item_crc32(item: StoredItem, prev: int) -> int:
    """A running CRC-32 of stored items (the lists' opaque id)."""
    raw = struct.pack(
        "<HBiif4fB",
        item.command,
        item.frame,
        item.lat_e7,
        item.lon_e7,
        item.alt_m,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        item.autocontinue & 0xFF,
    )
    return zlib.crc32(raw, prev) & 0xFFFFFFFF
