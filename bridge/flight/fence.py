"""The autopilot's own fence, built from the mission: the backstop under the planner.

The planner keeps every disc inside the area and out of the no-fly zones; the autopilot's fence
stops a vehicle the planner does not (a planner bug, a stalled or killed planner process, a
setpoint from elsewhere). Every vehicle gets the same fence list:

- the area's outer ring (F's outer ring: the non-convex area itself, not the planner's hull) as
  one MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION polygon (param1 = its vertex count);
- each no-fly zone as a MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION polygon or a
  MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION circle (param1 = the radius, the exact circle: the planner's
  circumscribed polygon contains it, so the fence never stops what the planner allows);

in MAV_FRAME_GLOBAL with latitude and longitude in MISSION_ITEM_INT's integer 1e-7 degrees, as
QGroundControl sends them (the _INT frames are deprecated). The altitude ceiling is a parameter
of each firmware (`Autopilot.fence_params`), counted from each vehicle's home. The rally list
holds one point, the vehicle's own home at its swarm's altitude above it: a return to the
nearest rally point must not send one vehicle to another's landing spot, and a rally point left
on the vehicle by an earlier mission (anywhere) is replaced.

Pure: no I/O; `bridge.flight.startup` uploads and reads back what is built here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bridge.errors import ConfigError
from bridge.mavlink.mission_items import MissionCmd, MissionFrame, MissionItem, deg_to_e7
from bridge.mission.geo import MissionFrame as EnuFrame
from bridge.mission.plan import MissionPlan, ZonePlan
from bridge.mission.resolve import fence_ceiling_m

__all__ = ["FencePlan", "fence_plan_from_mission", "fence_items", "rally_items", "NO_FENCE_WARNING"]

#: What the log and the report say when no autopilot fence protects a flight.
NO_FENCE_WARNING = (
    "NO AUTOPILOT FENCE: nothing but the planner keeps the vehicles in the area and out of the no-fly zones"
)


@dataclass(frozen=True)
class FencePlan:
    """What the fence of a mission holds, in the mission's ENU frame."""

    enabled: bool
    """False: `fence.enabled: false`, nothing is uploaded."""
    action: str
    """`fence.action`: "hold" or "land"."""
    ceiling_m: float
    """The altitude ceiling, metres above the mission origin."""
    inclusion_enu_m: NDArray[np.float64]
    """The area's outer ring (k, 2), ENU metres, no closing vertex."""
    zones: tuple[ZonePlan, ...] = ()
    """Every no-fly zone, each an exclusion."""

    def summary(self) -> str:
        """One line for the log: what the fence holds."""
        polys = sum(1 for z in self.zones if z.kind == "polygon")
        circles = sum(1 for z in self.zones if z.kind == "circle")
        return (
            f"inclusion polygon of {len(self.inclusion_enu_m)} vertices, {polys} exclusion polygon(s), "
            f"{circles} exclusion circle(s), ceiling {self.ceiling_m:g} m above the origin, action {self.action}"
        )


def fence_plan_from_mission(plan: MissionPlan) -> FencePlan:
    """The `FencePlan` of a resolved mission: F's outer ring (or the convex area) and its zones."""
    spec = plan.mission.fence
    ring = plan.free_space.outer_enu_m if plan.free_space is not None else plan.area.vertices_enu_m
    return FencePlan(
        enabled=spec.enabled,
        action=spec.action,
        ceiling_m=fence_ceiling_m(plan.mission),
        inclusion_enu_m=_open_ring(np.asarray(ring, dtype=float)),
        zones=plan.zones,
    )


def _open_ring(ring: NDArray[np.float64]) -> NDArray[np.float64]:
    """The ring without a repeated closing vertex."""
    if len(ring) > 1 and np.allclose(ring[0], ring[-1]):
        return ring[:-1]
    return ring


def _vertex_items(ring_enu_m: NDArray[np.float64], command: MissionCmd, frame: EnuFrame) -> list[MissionItem]:
    latlon = frame.enu_to_geodetic(np.column_stack([ring_enu_m, np.zeros(len(ring_enu_m))]))
    k = len(ring_enu_m)
    return [
        MissionItem(
            command=int(command),
            frame=int(MissionFrame.GLOBAL),
            lat_e7=deg_to_e7(lat),
            lon_e7=deg_to_e7(lon),
            param1=float(k),
        )
        for lat, lon in latlon[:, :2]
    ]


def fence_items(fence: FencePlan, frame: EnuFrame) -> tuple[MissionItem, ...]:
    """The fence list every vehicle gets (see the module docstring). A zone of a kind the fence
    cannot carry is refused (ConfigError naming its field), never left out."""
    items = _vertex_items(_open_ring(fence.inclusion_enu_m), MissionCmd.FENCE_POLYGON_VERTEX_INCLUSION, frame)
    if len(fence.inclusion_enu_m) < 3:
        raise ConfigError(
            "area", f"the fence's inclusion polygon has {len(fence.inclusion_enu_m)} vertices (3 at least)"
        )
    for zone in fence.zones:
        if zone.kind == "circle":
            centre, radius_m = zone.circle_enu_m
            lat, lon, _ = frame.enu_to_geodetic(np.array([[centre[0], centre[1], 0.0]]))[0]
            items.append(
                MissionItem(
                    command=int(MissionCmd.FENCE_CIRCLE_EXCLUSION),
                    frame=int(MissionFrame.GLOBAL),
                    lat_e7=deg_to_e7(lat),
                    lon_e7=deg_to_e7(lon),
                    param1=float(radius_m),
                )
            )
        elif zone.kind == "polygon":
            ring = _open_ring(np.asarray(zone.ring_enu_m, dtype=float))
            if len(ring) < 3:
                raise ConfigError(
                    zone.field, f"{zone.prefix}a no-fly polygon of {len(ring)} vertices cannot be a fence"
                )
            items += _vertex_items(ring, MissionCmd.FENCE_POLYGON_VERTEX_EXCLUSION, frame)
        else:
            raise ConfigError(
                zone.field,
                f"{zone.prefix}a no-fly zone of kind {zone.kind!r} has no autopilot fence item (polygons and circles "
                "only); refused rather than flown without it",
            )
    return tuple(items)


def rally_items(*, home_lat_deg: float, home_lon_deg: float, alt_above_home_m: float) -> tuple[MissionItem, ...]:
    """The rally list of one vehicle: its own home, at `alt_above_home_m` rounded to whole metres
    (ArduPilot keeps a rally altitude in whole metres, `RallyLocation.alt`)."""
    return (
        MissionItem(
            command=int(MissionCmd.RALLY_POINT),
            frame=int(MissionFrame.GLOBAL_RELATIVE_ALT),
            lat_e7=deg_to_e7(home_lat_deg),
            lon_e7=deg_to_e7(home_lon_deg),
            alt_m=float(round(alt_above_home_m)),
        ),
    )


def describe_item(seq: int, item: MissionItem) -> str:
    """ "item 3 (FENCE_POLYGON_VERTEX_EXCLUSION)" for error messages."""
    try:
        name = MissionCmd(item.command).name
    except ValueError:
        name = str(item.command)
    return f"item {seq} ({name})"
