"""Files written by the offline commands: summary.json, trajectory.csv, runs.csv; and the demo's
flight.geojson (`write_geojson`: the area, its no-fly zones and every flown trajectory).

Every file is written to a temporary name in the same directory and renamed into place,
so a reader never sees half a file and an interrupted run leaves the previous one intact.

`trajectory.csv` has one row per instant and vehicle: ``step, time, swarm, vehicle, e, n,
ve, vn`` (ENU metres and m/s, time in seconds from the start). The velocity of row `step`
is the one flown from the previous instant to this one (`planner.sim.SimResult`'s
convention), so ``e[k] = e[k-1] + ve[k] * dt``; row 0 holds the initial velocity (rest).
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from bridge.mission import MissionPlan
    from planner.sim import SimResult

__all__ = [
    "TRAJECTORY_COLUMNS",
    "json_ready",
    "write_json",
    "write_trajectory_csv",
    "write_runs_csv",
    "read_trajectory_csv",
    "write_geojson",
]

TRAJECTORY_COLUMNS = ("step", "time", "swarm", "vehicle", "e", "n", "ve", "vn")


def json_ready(value: Any) -> Any:
    """Plain JSON types: numpy scalars and arrays converted, NaN and infinities as None."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, Path):
        return str(value)
    return value


def _atomic_write(path: Path, write: Any, *, newline: str | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline=newline) as handle:
            write(handle)
        os.chmod(tmp, 0o644)  # mkstemp makes the file private; results are for everyone to read
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_json(path: str | Path, data: Mapping[str, Any]) -> Path:
    """Write `data` as indented JSON (strict: no NaN), returning the path."""
    path = Path(path)
    text = json.dumps(json_ready(data), indent=2, allow_nan=False) + "\n"
    _atomic_write(path, lambda h: h.write(text))
    return path


def _fmt(x: float) -> str:
    # 10 significant digits: below a micrometre over the areas we fly, and round-trips well.
    return f"{x:.10g}"


def write_trajectory_csv(path: str | Path, result: SimResult) -> Path:
    """Write `result`'s trajectory, one row per instant and vehicle (columns `TRAJECTORY_COLUMNS`)."""
    path = Path(path)
    names = [s.name for s in result.swarms]
    swarm_col = [names[int(s)] for s in result.swarm_of]
    vehicle_col = [str(int(v)) for v in result.vehicle_of]
    pos = result.positions_enu_m
    vel = result.velocities_enu_m_s
    dt = float(result.dt_s)

    def write(handle: Any) -> None:
        w = csv.writer(handle, lineterminator="\n")
        w.writerow(TRAJECTORY_COLUMNS)
        for k in range(pos.shape[0]):
            t = _fmt(k * dt)
            for i in range(pos.shape[1]):
                w.writerow(
                    (
                        k,
                        t,
                        swarm_col[i],
                        vehicle_col[i],
                        _fmt(pos[k, i, 0]),
                        _fmt(pos[k, i, 1]),
                        _fmt(vel[k, i, 0]),
                        _fmt(vel[k, i, 1]),
                    )
                )

    _atomic_write(path, write, newline="")
    return path


def read_trajectory_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a trajectory.csv back: a dict of column arrays (for tests and tools)."""
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    out: dict[str, np.ndarray] = {}
    for col in TRAJECTORY_COLUMNS:
        values = [r[col] for r in rows]
        if col == "swarm":
            out[col] = np.array(values, dtype=object)
        elif col in ("step", "vehicle"):
            out[col] = np.array(values, dtype=int)
        else:
            out[col] = np.array(values, dtype=float)
    return out


def _columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    seen: dict[str, None] = {}
    for r in rows:
        for k in r:
            seen.setdefault(k, None)
    return list(seen)


def _cell(value: Any) -> str:
    value = json_ready(value)
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return _fmt(value)
    return str(value)


def write_runs_csv(path: str | Path, rows: Iterable[Mapping[str, Any]]) -> Path:
    """Write Monte Carlo rows (one a run); columns are the union of keys, in first-seen order."""
    path = Path(path)
    rows = list(rows)
    columns = _columns(rows)

    def write(handle: Any) -> None:
        w = csv.writer(handle, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in columns])

    _atomic_write(path, write, newline="")
    return path


def _lonlat_ring(plan: MissionPlan, ring_enu_m: np.ndarray, *, ccw: bool) -> list[list[float]]:
    """A closed GeoJSON ring (lon, lat) of a mission-ENU ring, wound as RFC 7946 asks
    (exterior counter-clockwise, holes clockwise)."""
    ring = np.asarray(ring_enu_m, dtype=float)
    x, y = ring[:, 0], ring[:, 1]
    if (float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) > 0) != ccw:
        ring = ring[::-1]
    geo = plan.require_frame("write GeoJSON").enu_to_geodetic(ring)
    out = [[float(p[1]), float(p[0])] for p in geo]
    return out + [out[0]]


def write_geojson(path: Path, plan: MissionPlan, truth: dict[str, Any], window: slice) -> Path:
    """Area polygon (F: its outer ring with the no-fly zones as holes), each no-fly zone as a
    feature of its own, and one LineString per vehicle (lon, lat, alt AMSL), GeoJSON order."""
    fs = plan.free_space
    if fs is None:
        rings = [_lonlat_ring(plan, plan.area.vertices_enu_m, ccw=True)]
    else:
        rings = [_lonlat_ring(plan, fs.outer_enu_m, ccw=True)] + [
            _lonlat_ring(plan, h, ccw=False) for h in fs.holes_enu_m
        ]
    features = [
        {
            "type": "Feature",
            "properties": {"kind": "area", "mission": plan.name},
            "geometry": {"type": "Polygon", "coordinates": rings},
        }
    ]
    if fs is not None:
        for zone, hole in zip(plan.zones, fs.holes_enu_m):
            props: dict[str, str | float | None] = {"kind": "no_fly_zone", "source": zone.source, "shape": zone.kind}
            if zone.kind == "circle":
                props["radius_m"] = zone.radius_m
            features.append(
                {
                    "type": "Feature",
                    "properties": props,
                    "geometry": {"type": "Polygon", "coordinates": [_lonlat_ring(plan, hole, ccw=True)]},
                }
            )
    lla = truth["latlon_alt"][window]
    for i, v in enumerate(plan.vehicles):
        coords = [[round(float(p[1]), 8), round(float(p[0]), 8), round(float(p[2]), 2)] for p in lla[:, i]]
        features.append(
            {
                "type": "Feature",
                "properties": {"kind": "trajectory", "swarm": v.swarm, "vehicle": v.index, "system_id": v.system_id},
                "geometry": {"type": "LineString", "coordinates": coords},
            }
        )
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}) + "\n", encoding="utf-8")
    return path
