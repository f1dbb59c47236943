"""Pure codecs of the MAVLink mission protocol (fence and rally): constants, typed items, decoders.

The mission protocol (https://mavlink.io/en/services/mission.html) moves a list of
MISSION_ITEM_INT between a ground station and an autopilot, one list per MAV_MISSION_TYPE. A
fence is a list of MAV_CMD_NAV_FENCE_* items, rally points a list of MAV_CMD_NAV_RALLY_POINT.
In MISSION_ITEM_INT a global position is carried as integers, degrees x 1e7 (`lat_e7`,
`lon_e7`), so an item read back can be compared exactly with the one sent.

No I/O here: `bridge.mavlink.link` decodes inbound messages with these functions, and
`bridge.mavlink.mission_transfer` runs the protocol on top.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

#: Global positions in MISSION_ITEM_INT: degrees x 1e7.
E7_PER_DEG = 10_000_000


class MavMissionType(IntEnum):
    """MAV_MISSION_TYPE."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class MavMissionResult(IntEnum):
    """MAV_MISSION_RESULT of a MISSION_ACK."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class MissionFrame(IntEnum):
    """MAV_FRAME values a fence or rally item uses."""

    GLOBAL = 0
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6


class MissionCmd(IntEnum):
    """MAV_CMD values of fence and rally items."""

    FENCE_POLYGON_VERTEX_INCLUSION = 5001
    FENCE_POLYGON_VERTEX_EXCLUSION = 5002
    FENCE_CIRCLE_INCLUSION = 5003
    FENCE_CIRCLE_EXCLUSION = 5004
    RALLY_POINT = 5100


#: Frames that mean the same horizontal position (lat/lon): the float and the _INT spelling of one
#: frame. An autopilot may answer with either (the frame's meaning for x/y is the same).
_SAME_FRAME = {
    MissionFrame.GLOBAL: MissionFrame.GLOBAL,
    MissionFrame.GLOBAL_INT: MissionFrame.GLOBAL,
    MissionFrame.GLOBAL_RELATIVE_ALT: MissionFrame.GLOBAL_RELATIVE_ALT,
    MissionFrame.GLOBAL_RELATIVE_ALT_INT: MissionFrame.GLOBAL_RELATIVE_ALT,
}


def result_name(result: int) -> str:
    """ "MAV_MISSION_NO_SPACE", or the number for a result we do not know."""
    try:
        return f"MAV_MISSION_{MavMissionResult(result).name}"
    except ValueError:
        return f"MAV_MISSION_RESULT {result}"


def deg_to_e7(deg: float) -> int:
    """Degrees -> the wire's integer degrees x 1e7 (rounded to the nearest)."""
    return int(round(float(deg) * E7_PER_DEG))


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT's content (its target and sequence are set when it is sent)."""

    command: int
    """MAV_CMD (`MissionCmd`)."""
    frame: int
    """MAV_FRAME (`MissionFrame`)."""
    lat_e7: int
    """Latitude, degrees x 1e7."""
    lon_e7: int
    """Longitude, degrees x 1e7."""
    alt_m: float = 0.0
    """z: altitude in the frame's reference, metres (unused by fence items)."""
    param1: float = 0.0
    """Polygon vertex: the polygon's vertex count; circle: its radius, metres."""
    param2: float = 0.0
    """Polygon vertex: the inclusion group (0)."""
    param3: float = 0.0
    param4: float = 0.0

    def differences(self, other: MissionItem, *, param_tol: float = 1e-3, alt_tol_m: float = 0.01) -> list[str]:
        """What differs between this item (sent) and `other` (read back), one phrase per field:
        command, frame (the float and _INT spellings of one frame are the same), lat/lon exactly
        in 1e-7 degrees, params and altitude within float32 rounding."""
        out: list[str] = []
        if other.command != self.command:
            out.append(f"command {other.command} (sent {self.command})")
        if _frame_kind(other.frame) != _frame_kind(self.frame):
            out.append(f"frame {other.frame} (sent {self.frame})")
        if other.lat_e7 != self.lat_e7:
            out.append(f"lat_e7 {other.lat_e7} (sent {self.lat_e7})")
        if other.lon_e7 != self.lon_e7:
            out.append(f"lon_e7 {other.lon_e7} (sent {self.lon_e7})")
        for name in ("param1", "param2"):
            mine, theirs = getattr(self, name), getattr(other, name)
            if abs(mine - theirs) > param_tol * max(1.0, abs(mine)):
                out.append(f"{name} {theirs:g} (sent {mine:g})")
        if self.command == MissionCmd.RALLY_POINT and abs(self.alt_m - other.alt_m) > alt_tol_m:
            out.append(f"alt_m {other.alt_m:g} (sent {self.alt_m:g})")
        return out


def _frame_kind(value: int) -> MissionFrame | int:
    """The frame's meaning (`_SAME_FRAME`), or the number of a frame we do not know."""
    try:
        return _SAME_FRAME[MissionFrame(value)]
    except (ValueError, KeyError):
        return value


# --- inbound messages, typed ------------------------------------------------------------------
@dataclass(frozen=True)
class MissionRequest:
    """MISSION_REQUEST_INT (or the deprecated MISSION_REQUEST): the peer asks for item `seq`."""

    seq: int
    mission_type: int
    target_system: int
    target_component: int
    as_int: bool
    """False for the deprecated float MISSION_REQUEST."""


@dataclass(frozen=True)
class MissionCount:
    """MISSION_COUNT: how many items the peer's list holds."""

    count: int
    mission_type: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class MissionItemReceived:
    """MISSION_ITEM_INT from the peer: one item of a download."""

    seq: int
    mission_type: int
    target_system: int
    target_component: int
    item: MissionItem


@dataclass(frozen=True)
class MissionAck:
    """MISSION_ACK: the end of a transfer, or its refusal."""

    result: int
    mission_type: int
    target_system: int
    target_component: int


MissionMessage = MissionRequest | MissionCount | MissionItemReceived | MissionAck


def _mission_type(msg: Any) -> int:
    # MAVLink 1 frames have no mission_type extension: it reads as 0 (MISSION).
    return int(getattr(msg, "mission_type", 0) or 0)


def decode_mission_request(msg: Any) -> MissionRequest:
    """MISSION_REQUEST_INT or MISSION_REQUEST -> MissionRequest."""
    return MissionRequest(
        seq=int(msg.seq),
        mission_type=_mission_type(msg),
        target_system=int(msg.target_system),
        target_component=int(msg.target_component),
        as_int=msg.get_type() == "MISSION_REQUEST_INT",
    )


def decode_mission_count(msg: Any) -> MissionCount:
    """MISSION_COUNT -> MissionCount."""
    return MissionCount(
        count=int(msg.count),
        mission_type=_mission_type(msg),
        target_system=int(msg.target_system),
        target_component=int(msg.target_component),
    )


def decode_mission_item_int(msg: Any) -> MissionItemReceived:
    """MISSION_ITEM_INT -> MissionItemReceived."""
    item = MissionItem(
        command=int(msg.command),
        frame=int(msg.frame),
        lat_e7=int(msg.x),
        lon_e7=int(msg.y),
        alt_m=float(msg.z),
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
    )
    return MissionItemReceived(
        seq=int(msg.seq),
        mission_type=_mission_type(msg),
        target_system=int(msg.target_system),
        target_component=int(msg.target_component),
        item=item,
    )


def decode_mission_ack(msg: Any) -> MissionAck:
    """MISSION_ACK -> MissionAck."""
    return MissionAck(
        result=int(msg.type),
        mission_type=_mission_type(msg),
        target_system=int(msg.target_system),
        target_component=int(msg.target_component),
    )
