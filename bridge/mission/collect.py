"""What every step of resolving a mission shares: the `Collector` its problems go to, and the
coordinate checks that report into it (lat/lon ranges with the swap hint of each file format,
the distance from the origin) and the closing-vertex rule of rings.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bridge.errors import ConfigError
from bridge.mission import checks
from bridge.mission.geo import MissionFrame

__all__ = ["Collector", "area_file_format", "check_latlon_points", "closing_vertex_dropped", "site_distance_checks"]


class Collector:
    """Gathers (field, reason) pairs so one run reports every problem it can."""

    def __init__(self) -> None:
        self.errors: list[ConfigError] = []
        self.warnings: list[str] = []
        """Things the mission's files hold that are not used or not taken as they stand (said,
        never dropped silently), grouped (one line per kind, not per item)."""
        self.used: list[str] = []
        """What was taken from an area file (its part, vertices, zones), for the same summary."""

    def add(self, field: str, reason: str) -> None:
        self.errors.append(ConfigError(field, reason))

    def __bool__(self) -> bool:
        return bool(self.errors)


def check_latlon_points(
    points: NDArray[np.float64], field: str, errs: Collector, *, file_kind: str | None = None
) -> bool:
    """Range-check [lat, lon] points; True if all are in range.

    Inline points are reported one field each (``area.latlon_deg[2]``); points read from a
    file are reported on ``area.file``, naming the vertex and the file format's order.
    """
    hints = {
        None: "this looks like [lon, lat] order (latlon_deg takes [lat, lon])",
        "geojson": "the file looks like [lat, lon] order (GeoJSON positions are [lon, lat])",
        "plan": "the file looks like [lon, lat] order (.plan points are [lat, lon])",
        "kml": "the file looks like lat,lon order (KML coordinates are lon,lat[,alt])",
    }
    ok = True
    for k, (lat, lon) in enumerate(points):
        problem = checks.latlon_range_problem(float(lat), float(lon), swap_hint=hints[file_kind])
        if problem is not None:
            if file_kind is None:
                errs.add(f"{field}[{k}]", problem)
            else:
                errs.add(field, f"vertex {k}: {problem}")
            ok = False
    return ok


def area_file_format(name: str) -> str:
    """Which coordinate order an area file's format has (for the swap hint): plan, kml or geojson."""
    suffix = Path(name).suffix.lower()
    return {".plan": "plan", ".kml": "kml"}.get(suffix, "geojson")


def closing_vertex_dropped(v: NDArray[np.float64]) -> NDArray[np.float64]:
    if len(v) >= 2 and np.array_equal(v[0], v[-1]):
        return v[:-1]
    return v


def site_distance_checks(
    points: NDArray[np.float64],
    field: str,
    frame: MissionFrame,
    origin_given: bool,
    errs: Collector,
    *,
    per_point: bool = True,
) -> bool:
    ok = True
    o = frame.origin
    for k, (lat, lon) in enumerate(points):
        problem = checks.swap_or_distance_problem(
            (float(lat), float(lon)), (o.lat_deg, o.lon_deg), origin_given=origin_given
        )
        if problem is not None:
            errs.add(f"{field}[{k}]" if per_point else field, problem)
            ok = False
            if not per_point:
                break
    return ok
