"""The typed plan of a mission: what `resolve_mission` makes of it, in the mission's ENU frame.

`MissionPlan` holds the area (a `ConvexArea`, and with no-fly zones or a non-convex area the
free space F), the frame, the density, the planner parameters and every swarm (`SwarmPlan`)
with its vehicles (`VehiclePlan`: start, link, system id, faults); `ZonePlan` is one no-fly
zone. Values only: resolving and its checks live in `bridge.mission.resolve`.
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from numpy.typing import NDArray

from bridge.errors import ConfigError
from bridge.mission.geo import GeodeticPoint, MissionFrame
from bridge.mission.safe_io import short_repr
from bridge.mission.schema import Mission

if TYPE_CHECKING:
    from planner.algorithm import AvoidanceParams, SwarmParams
    from planner.area import ConvexArea
    from planner.density import Density
    from planner.freespace import FreeSpace

__all__ = ["MissionPlan", "SwarmPlan", "VehiclePlan", "ZonePlan", "frozen_array"]


def frozen_array(a: Any) -> NDArray[np.float64]:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class VehiclePlan:
    """One vehicle of a resolved mission."""

    swarm: str
    """Name of the vehicle's swarm."""
    index: int
    """Index of the vehicle inside its swarm."""
    global_index: int
    """Index over the whole mission, swarm by swarm (PX4 SITL's instance number)."""
    start_enu_m: NDArray[np.float64]
    """Where the simulator spawns it, mission ENU metres (2,)."""
    url: str
    """pymavlink connection string."""
    system_id: int
    """MAVLink system id."""
    port: int | None
    """UDP/TCP port of `url` (None for a serial link)."""
    faults: dict[str, Any]
    """Simulator fault knobs set for this vehicle (the mission's defaults, then its own)."""
    icao_address: int = 0
    """ICAO address of its traffic reports (default ``SITL_ICAO_BASE + system_id``)."""


@dataclass(frozen=True)
class ZonePlan:
    """One no-fly zone of a resolved mission, mission ENU metres."""

    source: str
    """Where it came from: ``area.exclusions[k]`` (or the file and its part)."""
    field: str
    """The mission field its errors name (``area.exclusions[k].radius_m``, ``area.file``)."""
    kind: str
    """``polygon`` or ``circle``."""
    vertices_enu_m: NDArray[np.float64] | None
    """A polygon's ring (k, 2), ENU metres; None for a circle."""
    centre_enu_m: NDArray[np.float64] | None = None
    """A circle's centre (2,), ENU metres; None for a polygon."""
    radius_m: float | None = None
    """A circle's radius, metres; None for a polygon."""

    @property
    def ring_enu_m(self) -> NDArray[np.float64]:
        """A polygon's ring (k, 2), ENU metres; ValueError for a circle."""
        if self.vertices_enu_m is None:
            raise ValueError(f"{self.source} is a {self.kind}, it has no ring")
        return self.vertices_enu_m

    @property
    def circle_enu_m(self) -> tuple[NDArray[np.float64], float]:
        """A circle's (centre (2,) ENU metres, radius metres); ValueError for a polygon."""
        if self.centre_enu_m is None or self.radius_m is None:
            raise ValueError(f"{self.source} is a {self.kind}, not a circle")
        return self.centre_enu_m, self.radius_m

    @property
    def polygon(self) -> shapely.Polygon:
        """The zone as the planner sees it (a circle: its circumscribed polygon, which contains it)."""
        if self.kind == "circle":
            from planner.freespace import circle_polygon

            assert self.centre_enu_m is not None and self.radius_m is not None
            return shapely.Polygon(circle_polygon(self.centre_enu_m, self.radius_m))
        return shapely.Polygon(self.vertices_enu_m)

    @property
    def prefix(self) -> str:
        """What an error on `field` says first: the zone's place in a file (nothing for YAML)."""
        return f"{self.source}: " if self.field == "area.file" else ""

    @property
    def area_m2(self) -> float:
        """The zone's area, m^2 (a circle's exact pi r^2)."""
        if self.kind == "circle":
            assert self.radius_m is not None
            return float(np.pi * self.radius_m * self.radius_m)
        return float(self.polygon.area)

    def distance_m(self, point_enu_m: NDArray[np.float64]) -> float:
        """Distance of a point to the zone, metres (0 inside it; a circle's exact distance)."""
        if self.kind == "circle":
            assert self.centre_enu_m is not None and self.radius_m is not None
            return max(0.0, float(np.linalg.norm(np.asarray(point_enu_m) - self.centre_enu_m)) - self.radius_m)
        return float(self.polygon.distance(shapely.Point(point_enu_m)))


@dataclass(frozen=True)
class SwarmPlan:
    """One swarm of a resolved mission."""

    params: SwarmParams
    """The planner's view of the swarm (name, radius, speed, gain, margin)."""
    starts_enu_m: NDArray[np.float64]
    """Start positions (n, 2), mission ENU metres."""
    vehicles: tuple[VehiclePlan, ...]
    altitude_m: float
    """Flight altitude above the origin, metres."""
    start_region_enu_m: NDArray[np.float64] | None
    """Monte Carlo start polygon (k, 2), mission ENU metres, or None."""
    observe: tuple[str, ...]
    """Read-only MAVLink feeds this swarm may watch for traffic."""

    @property
    def name(self) -> str:
        """The swarm's name."""
        return self.params.name

    @property
    def urls(self) -> tuple[str, ...]:
        """Connection strings of the swarm's vehicles."""
        return tuple(v.url for v in self.vehicles)

    @property
    def system_ids(self) -> tuple[int, ...]:
        """MAVLink system ids of the swarm's vehicles."""
        return tuple(v.system_id for v in self.vehicles)

    @property
    def ports(self) -> tuple[int | None, ...]:
        """Ports of the swarm's vehicles' URLs (None for serial links)."""
        return tuple(v.port for v in self.vehicles)


@dataclass(frozen=True)
class MissionPlan:
    """A mission resolved into planner inputs, in the mission's ENU frame (metres)."""

    name: str
    mission: Mission
    """The validated file it came from."""
    base_dir: Path
    """Directory relative file names were resolved against."""
    area: ConvexArea
    """The coverage area, ENU metres."""
    area_source: str
    """Where the area came from (inline key, or the file and polygon)."""
    origin: GeodeticPoint | None
    """Geodetic origin of the ENU frame; None for a purely local (enu_m) mission."""
    origin_given: bool
    """Whether the origin is the file's own (False: derived from the area's centroid)."""
    frame: MissionFrame | None
    """The ENU frame at `origin` (None for a local mission)."""
    density: Density
    swarms: tuple[SwarmPlan, ...]
    avoidance: AvoidanceParams
    dt_s: float
    """Planner step, seconds."""
    rate_hz: float
    """Setpoint rate when flying, Hz."""
    max_steps: int
    """Step limit of offline runs."""
    sitl: dict[str, Any]
    """Simulator knobs set in the mission (plain data; empty if none)."""
    signing_key_hex: str | None = dc_field(default=None, repr=False)
    """MAVLink 2 signing key (64 hex digits) read from `signing.key_file`, or None."""
    signing_required: bool = False
    """Whether unsigned traffic must be refused (`signing.require`)."""
    warnings: tuple[str, ...] = ()
    """What the mission's files hold that is not used, or not taken as it stands (a zone
    clipped to the area, a CRS transformed, a plan's home position), grouped by kind, each
    naming the file (shown by `validate`, `simulate`, `fly` and `demo`)."""
    area_used: tuple[str, ...] = ()
    """What was taken from the area file: the area's part and vertex count, its zones by kind."""
    free_space: FreeSpace | None = None
    """The free space F (the area minus its no-fly zones, or a non-convex area), ENU metres;
    None for a convex area without zones (then `area` is all there is). With F, `area` is the
    convex hull of F's outer ring, where the planner cuts its Voronoi cells."""
    zones: tuple[ZonePlan, ...] = ()
    """Every no-fly zone F leaves out, in the order of `free_space`'s holes."""

    def summary_lines(self) -> tuple[str, ...]:
        """The mission's files in a few grouped lines: what was used, then every warning
        (what was ignored, what was changed); what `validate`, `simulate`, `fly` and `demo` show."""
        return (*self.area_used, *(f"warning: {w}" for w in self.warnings))

    def summary_record(self) -> dict[str, list[str]]:
        """The same summary for a run's report (summary.json): ``{"used": [...], "warnings": [...]}``."""
        return {"used": list(self.area_used), "warnings": list(self.warnings)}

    @property
    def swarm_params(self) -> tuple[SwarmParams, ...]:
        """Every swarm's planner parameters, in mission order."""
        return tuple(s.params for s in self.swarms)

    @property
    def starts_enu_m(self) -> tuple[NDArray[np.float64], ...]:
        """Every swarm's start positions, one (n_s, 2) array each."""
        return tuple(s.starts_enu_m for s in self.swarms)

    @property
    def vehicles(self) -> tuple[VehiclePlan, ...]:
        """Every vehicle, swarm by swarm."""
        return tuple(v for s in self.swarms for v in s.vehicles)

    def refuse_zones_in_flight(self, purpose: str = "fly") -> None:
        """ConfigError when the mission has no-fly zones or a non-convex area, for the flight
        entry points written for convex areas only (the fault campaigns generate their own
        convex missions; this is their catch-all). `fly` and `demo` fly in F."""
        if self.free_space is None:
            return
        file_zone = next((z for z in self.zones if z.field == "area.file"), None)
        if file_zone is not None or (not self.zones and self.mission.area.file is not None):
            field = "area.file"
        elif self.zones:
            field = "area.exclusions"
        else:
            field = "area.enu_m" if self.mission.area.enu_m is not None else "area.latlon_deg"
        what = f"{len(self.zones)} no-fly zone(s)" if self.zones else "a non-convex area"
        raise ConfigError(
            field,
            f"the mission has {what}: {purpose} with no-fly zones or a non-convex area is not "
            "supported (its cases are written for convex areas); `fly`, `demo`, `simulate` and "
            "`montecarlo` handle them",
        )

    def require_frame(self, purpose: str = "fly") -> MissionFrame:
        """The geodetic mission frame; ConfigError naming `origin` for a purely local mission."""
        if self.frame is None:
            raise ConfigError(
                "origin",
                f"a mission in enu_m needs an origin (lat_deg, lon_deg, alt_amsl_m) to {purpose}",
            )
        return self.frame

    def swarm(self, name: str) -> SwarmPlan:
        """The swarm called `name`; ConfigError if there is none."""
        for s in self.swarms:
            if s.name == name:
                return s
        raise ConfigError(
            "--swarm", f"no swarm {short_repr(name)} in the mission (swarms: {', '.join(s.name for s in self.swarms)})"
        )
