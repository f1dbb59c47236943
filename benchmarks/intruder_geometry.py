"""The intruder campaign's pure parts: where the intruder waits, which line it flies, and how a
run is scored from the simulator's ground truth.

No sockets, no processes, no clocks: `benchmarks/intruder_pilot.py` flies what these functions
decide and `benchmarks/intruder_campaign.py` runs the processes. Everything is in the mission's
ENU frame, metres and seconds. The area is a shapely polygon of the mission's vertices; the
intruder's line geometry is computed here, independently of the planner (a bounded Voronoi cell
by half-plane clipping, not the planner's tessellation), so a planner change cannot move the
yardstick it is measured with.
"""

from __future__ import annotations

import csv
import math
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import LineString, Point, Polygon

from bridge.apps.flown import VERTICAL_SEPARATION_M

#: The encounter kinds (the issue's list): a random line across the area; straight at the covering
#: vehicle nearest the area's middle; across a covering vehicle's motion through its position;
#: to a covering vehicle's Lloyd target (its cell's centroid), hovering there.
CASES = ("transit", "head_on", "crossing", "hover")
#: How far outside the area the intruder waits and ends its line (m): far enough that its climb and
#: its hold after the line never meet a covering disc (radius 2 m, flying inside the area).
STAND_OFF_M = 12.0
#: Shortest chord of the area a transit line crosses (m): a line clipping a corner is no encounter.
MIN_TRANSIT_CHORD_M = 30.0
#: Height above its home (m) from which a vehicle counts as airborne when scoring: below it a
#: vehicle is taking off or landing under its autopilot, and the planner's avoidance is not what
#: is measured.
AIRBORNE_HEIGHT_M = 3.0
#: Speed (m/s) below which a covering vehicle has no direction of motion for the crossing case.
MOVING_SPEED_M_S = 0.3
#: How long the hover case holds over the target (s), as the brief asks.
HOVER_S = 20.0


def unit(vec: np.ndarray) -> np.ndarray:
    """`vec` (2,) scaled to length 1 (a zero vector stays zero)."""
    n = float(np.linalg.norm(vec))
    return vec / n if n > 1e-12 else np.zeros(2)


def area_polygon(vertices_enu_m: np.ndarray) -> Polygon:
    """The area as a shapely polygon; `vertices_enu_m` is `(n, 2)`."""
    return Polygon([(float(x), float(y)) for x, y in vertices_enu_m])


def exit_distance_m(area: Polygon, origin: np.ndarray, direction: np.ndarray) -> float:
    """How far along the ray from `origin` in unit `direction` its last point inside `area` lies
    (0 when the ray never enters it): where a line leaves the area for good."""
    reach = 4.0 * math.sqrt(area.area) + 4.0 * area.exterior.distance(Point(*origin)) + 100.0
    ray = LineString([tuple(origin), tuple(origin + reach * direction)])
    inside = ray.intersection(area)
    if inside.is_empty:
        return 0.0
    far = max(
        (math.dist(tuple(origin), c) for c in _coords(inside)),
        default=0.0,
    )
    return far


def _coords(geometry: Any) -> list[tuple[float, float]]:
    if hasattr(geometry, "geoms"):
        return [c for g in geometry.geoms for c in g.coords]
    return list(geometry.coords)


def staging_point(area: Polygon, bearing_rad: float, *, stand_off_m: float = STAND_OFF_M) -> np.ndarray:
    """A point `stand_off_m` outside the area on the ray from its centroid at `bearing_rad`
    (measured from east, counter-clockwise): where the intruder waits on the ground and in the air."""
    middle = np.array(area.centroid.coords[0])
    u = np.array([math.cos(bearing_rad), math.sin(bearing_rad)])
    return np.asarray(middle + (exit_distance_m(area, middle, u) + stand_off_m) * u, dtype=float)


def transit_line(
    area: Polygon, rng: random.Random, *, stand_off_m: float = STAND_OFF_M
) -> tuple[np.ndarray, np.ndarray]:
    """A random straight line across the area, from `stand_off_m` outside it to `stand_off_m`
    outside on the far side: a direction uniform in angle and an offset uniform across the area's
    width, redrawn until the chord inside is at least MIN_TRANSIT_CHORD_M."""
    middle = np.array(area.centroid.coords[0])
    corners = np.array(area.exterior.coords)
    for _ in range(1000):
        theta = rng.uniform(0.0, 2.0 * math.pi)
        u = np.array([math.cos(theta), math.sin(theta)])
        n = np.array([-u[1], u[0]])
        offsets = (corners - middle) @ n
        c = rng.uniform(float(offsets.min()), float(offsets.max()))
        base = middle + c * n
        far = 2.0 * math.sqrt(area.area) + 100.0
        chord = LineString([tuple(base - far * u), tuple(base + far * u)]).intersection(area)
        if chord.is_empty or chord.length < MIN_TRANSIT_CHORD_M:
            continue
        pts = np.array(_coords(chord))
        s = (pts - base) @ u
        return base + (s.min() - stand_off_m) * u, base + (s.max() + stand_off_m) * u
    raise RuntimeError("no transit line with a long enough chord (is the area that small?)")


def line_through(
    area: Polygon,
    start: np.ndarray,
    aim: np.ndarray,
    *,
    stand_off_m: float = STAND_OFF_M,
    past_aim_m: float | None = None,
) -> np.ndarray:
    """The end of the straight line from `start` through `aim`: `stand_off_m` past where it leaves
    the area (and never short of `aim` plus the stand-off), or, with `past_aim_m`, that far past
    `aim` (a shorter flight that still goes through the encounter and away from it)."""
    u = unit(aim - start)
    to_aim_m = float(np.linalg.norm(aim - start))
    if past_aim_m is not None:
        return np.asarray(start + (to_aim_m + past_aim_m) * u, dtype=float)
    length = max(exit_distance_m(area, start, u), to_aim_m) + stand_off_m
    return np.asarray(start + length * u, dtype=float)


def _pt(vec: np.ndarray) -> tuple[float, float]:
    return (float(vec[0]), float(vec[1]))


def voronoi_centroid(area: Polygon, points_enu_m: np.ndarray, index: int) -> np.ndarray:
    """Centroid of point `index`'s Voronoi cell within `area` (uniform density): the covering
    vehicle's Lloyd target, the place its swarm's law drives it to. `points_enu_m` is `(n, 2)`."""
    cell = area
    big = 10.0 * math.sqrt(area.area) + 1000.0
    p = points_enu_m[index]
    for j, q in enumerate(points_enu_m):
        if j == index or np.allclose(q, p):
            continue
        n = unit(q - p)  # the half-plane nearer p: (x - mid) . n <= 0
        mid = 0.5 * (p + q)
        t = np.array([-n[1], n[0]])
        half = Polygon(
            [tuple(mid + big * t), tuple(mid + big * t - big * n), tuple(mid - big * t - big * n), tuple(mid - big * t)]
        )
        cell = cell.intersection(half)
    return np.array(cell.centroid.coords[0])


@dataclass(frozen=True)
class Traffic:
    """A covering vehicle as the intruder's own ADS-B receiver last heard it (mission ENU)."""

    system_id: int
    pos_enu_m: tuple[float, float, float]
    vel_enu_m_s: tuple[float, float]
    moved_enu_m: tuple[float, float] = (0.0, 0.0)
    """Its displacement since the receiver first heard it (on the ground at its start): the way it
    went to cover, its direction of motion once it has settled."""


@dataclass(frozen=True)
class Leg:
    """One piece of the intruder's flight after the trigger.

    `kind` "line": fly `vel_enu_m_s` until past `end_enu_m` along it. "hover": fly at most
    `speed_m_s` to `end_enu_m` and hold there for `hold_s` (counted from arriving within 1 m).
    """

    kind: str
    end_enu_m: tuple[float, float]
    speed_m_s: float
    vel_enu_m_s: tuple[float, float] = (0.0, 0.0)
    hold_s: float = 0.0


@dataclass(frozen=True)
class Encounter:
    """What the intruder decided at the trigger, for the run's record."""

    legs: tuple[Leg, ...]
    target_system_id: int | None
    """The covering vehicle aimed at (None for a transit)."""
    aim_enu_m: tuple[float, float] | None
    """The point aimed at (the target's position, or its cell centroid for hover)."""
    crossing_angle_deg: float | None
    """Angle between the intruder's line and the target's velocity at the trigger (crossing)."""


def nearest_to_middle(area: Polygon, traffic: Sequence[Traffic]) -> Traffic:
    """The covering vehicle nearest the area's centroid."""
    middle = np.array(area.centroid.coords[0])
    return min(traffic, key=lambda t: float(np.linalg.norm(np.array(t.pos_enu_m[:2]) - middle)))


def decide_encounter(
    case: str,
    area: Polygon,
    own_enu_m: np.ndarray,
    traffic: Sequence[Traffic],
    *,
    speed_m_s: float,
    transit_end_enu_m: np.ndarray | None = None,
    past_aim_m: float | None = None,
) -> Encounter:
    """The intruder's legs from where it is (`own_enu_m`, (2,)) and what it hears at the trigger.

    transit: straight to `transit_end_enu_m` (drawn before the flight; it waits at the line's start).
    head_on: straight at the covering vehicle nearest the area's middle and on out of the area.
    crossing: straight at the covering vehicle whose motion is nearest perpendicular to the line
    from the intruder to it; the line goes through its position at the trigger. Its motion is its
    velocity while it moves (MOVING_SPEED_M_S), else, settled, the way it came (`moved_enu_m`).
    The angle is recorded: the intruder does not reposition, so the line is only as perpendicular
    as the four vehicles' directions allow from where it waits. hover: to the Lloyd target (cell centroid) of the vehicle nearest the
    middle, `HOVER_S` there, then on out of the area along the same line. `past_aim_m` ends
    head_on and crossing lines that far past the aim point instead (see `line_through`).
    """
    if case not in CASES:
        raise ValueError(f"unknown case {case!r}; expected one of {CASES}")
    if case == "transit":
        if transit_end_enu_m is None:
            raise ValueError("transit needs its line's end")
        u = unit(transit_end_enu_m - own_enu_m)
        leg = Leg("line", _pt(transit_end_enu_m), speed_m_s, _pt(speed_m_s * u))
        return Encounter((leg,), None, None, None)
    if not traffic:
        raise ValueError(f"{case} needs the covering vehicles' traffic reports")
    angle: float | None = None
    if case == "crossing":

        def motion(t: Traffic) -> np.ndarray:
            moving = math.hypot(*t.vel_enu_m_s) >= MOVING_SPEED_M_S
            return unit(np.array(t.vel_enu_m_s if moving else t.moved_enu_m))

        def cos_to_line(t: Traffic) -> float:
            return abs(float(unit(np.array(t.pos_enu_m[:2]) - own_enu_m) @ motion(t)))

        candidates = [t for t in traffic if float(np.linalg.norm(motion(t))) > 0.0] or list(traffic)
        target = min(candidates, key=cos_to_line)
        if float(np.linalg.norm(motion(target))) > 0.0:
            angle = math.degrees(math.acos(min(1.0, cos_to_line(target))))
    else:
        target = nearest_to_middle(area, traffic)
    if case == "hover":
        points = np.array([t.pos_enu_m[:2] for t in traffic])
        aim = voronoi_centroid(area, points, list(traffic).index(target))
        out = line_through(area, aim, aim + unit(aim - own_enu_m))
        legs = (
            Leg("hover", _pt(aim), speed_m_s, hold_s=HOVER_S),
            Leg("line", _pt(out), speed_m_s, _pt(speed_m_s * unit(aim - own_enu_m))),
        )
        return Encounter(legs, target.system_id, _pt(aim), None)
    aim = np.array(target.pos_enu_m[:2])
    end = line_through(area, own_enu_m, aim, past_aim_m=past_aim_m)
    u = unit(aim - own_enu_m)
    return Encounter((Leg("line", _pt(end), speed_m_s, _pt(speed_m_s * u)),), target.system_id, _pt(aim), angle)


# --- scoring from ground truth ---------------------------------------------------------------


@dataclass(frozen=True)
class TruthTracks:
    """The simulator's ground-truth CSV as arrays, one track per system id (mission ENU).

    `time_s` is `(k,)` simulation seconds (the vehicles' `time_boot_ms` clock); `pos_enu_m[sid]`
    `(k, 3)`; `height_m[sid]` `(k,)` above the vehicle's home; `armed[sid]` `(k,)`. Only instants
    where every vehicle has a row are kept.
    """

    time_s: np.ndarray
    pos_enu_m: Mapping[int, np.ndarray]
    height_m: Mapping[int, np.ndarray]
    armed: Mapping[int, np.ndarray]


def read_truth_tracks(path: Path, geodetic_to_enu: Any) -> TruthTracks:
    """Read the truth CSV; `geodetic_to_enu(lat, lon, alt)` is the mission frame's conversion
    (`MissionFrame.geodetic_to_enu`, vectorised), so the tracks share the planner's frame without
    trusting its telemetry."""
    rows: dict[str, dict[int, dict[str, str]]] = {}
    ids: set[int] = set()
    with path.open(newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            sid = int(row["system_id"])
            ids.add(sid)
            rows.setdefault(row["time_s"], {})[sid] = row
    times = sorted((t for t, r in rows.items() if len(r) == len(ids)), key=float)
    if not times:
        raise ValueError(f"no complete ground-truth instant in {path}")
    order = sorted(ids)
    pos: dict[int, np.ndarray] = {}
    height: dict[int, np.ndarray] = {}
    armed: dict[int, np.ndarray] = {}
    for sid in order:
        lat = np.array([float(rows[t][sid]["lat_deg"]) for t in times])
        lon = np.array([float(rows[t][sid]["lon_deg"]) for t in times])
        alt = np.array([float(rows[t][sid]["alt_amsl_m"]) for t in times])
        pos[sid] = np.asarray(geodetic_to_enu(lat, lon, alt), dtype=float)  # (k, 3)
        height[sid] = -np.array([float(rows[t][sid]["down_m"]) for t in times])
        armed[sid] = np.array([rows[t][sid]["armed"] == "1" for t in times])
    return TruthTracks(np.array([float(t) for t in times]), pos, height, armed)


def resample_tracks(tracks: TruthTracks, rate_hz: float) -> TruthTracks:
    """`tracks` linearly interpolated onto a uniform `rate_hz` grid over their span.

    A real autopilot's ground truth comes at 10 Hz (ArduPilot's SIM_STATE as the backend asks for
    it; the backends' CSV rate): at 6 m/s of closing speed its samples are 0.6 m apart, and the
    least clearance between two samples would be missed. Between samples a multirotor's path is
    a straight line to within a few millimetres (0.5 * 3 m/s^2 * (0.05 s)^2), so interpolating
    scores the truth at the built-in simulator's rate. `armed` is taken from the sample before.
    """
    t = tracks.time_s
    if t.size < 2:
        return tracks
    grid = np.arange(float(t[0]), float(t[-1]) + 1e-9, 1.0 / rate_hz)
    before = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.size - 1)
    pos = {
        sid: np.stack([np.interp(grid, t, p[:, k]) for k in range(p.shape[1])], axis=1)
        for sid, p in tracks.pos_enu_m.items()
    }
    height = {sid: np.interp(grid, t, h) for sid, h in tracks.height_m.items()}
    armed = {sid: a[before] for sid, a in tracks.armed.items()}
    return TruthTracks(grid, pos, height, armed)


def pair_clearance(
    a_enu_m: np.ndarray, b_enu_m: np.ndarray, a_height_m: np.ndarray, b_height_m: np.ndarray, *, radii_m: float
) -> np.ndarray:
    """Disc-to-disc clearance `(k,)` (centre distance minus both radii) at each instant, `inf`
    where it does not count: either vehicle below AIRBORNE_HEIGHT_M, or more than
    `bridge.apps.flown.VERTICAL_SEPARATION_M` apart in height (as `contacts_3d` counts height)."""
    gap = np.linalg.norm(a_enu_m[:, :2] - b_enu_m[:, :2], axis=1) - radii_m
    counts = (
        (a_height_m > AIRBORNE_HEIGHT_M)
        & (b_height_m > AIRBORNE_HEIGHT_M)
        & (np.abs(a_enu_m[:, 2] - b_enu_m[:, 2]) < VERTICAL_SEPARATION_M)
    )
    return np.where(counts, gap, np.inf)


@dataclass(frozen=True)
class Score:
    """One run's figures from ground truth."""

    min_clearance_m: float | None
    """Least intruder-to-covering disc clearance while both airborne and level (None: never)."""
    closest_system_id: int | None
    """The covering vehicle of that least clearance."""
    contact_samples: int
    """Truth samples (over the covering vehicles) with a negative clearance."""
    contact_s: float
    """Time (s) with at least one intruder contact."""
    encounter_miss_m: float | None
    """The intruder's closest horizontal approach, from its line's start on, to where the target
    (or, for transit, the nearest covering vehicle) was at that start: under both radii summed,
    the discs would have met had the covering vehicle not moved away."""
    swarm_min_clearance_m: float | None
    """Least clearance between covering vehicles themselves (the same counting rules)."""
    min_horizontal_clearance_m: float | None = None
    """Least intruder-to-covering disc clearance while both are airborne, at any height difference:
    on a real autopilot each vehicle holds its altitude on its own estimate (PX4's EKF was seen
    4-5 m off the truth), so the level-pair rule may leave an encounter uncounted; this says how
    close the discs came seen from above."""
    height_difference_at_closest_m: float | None = None
    """The true height difference at that horizontal closest approach (m)."""


def score_run(
    tracks: TruthTracks,
    *,
    intruder_id: int,
    covering_ids: Sequence[int],
    radius_sum_m: float,
    covering_radius_m: float,
    line_start_s: float | None,
    target_id: int | None,
) -> Score:
    """Score one run (see `Score`). `line_start_s` is on the truth's clock (simulation seconds)."""
    ipos, ih = tracks.pos_enu_m[intruder_id], tracks.height_m[intruder_id]
    gaps = np.stack(
        [pair_clearance(ipos, tracks.pos_enu_m[c], ih, tracks.height_m[c], radii_m=radius_sum_m) for c in covering_ids]
    )  # (n_covering, k)
    least = float(gaps.min())
    closest = covering_ids[int(np.unravel_index(int(np.argmin(gaps)), gaps.shape)[0])] if np.isfinite(least) else None
    touching = gaps < 0.0
    dt_s = float(np.median(np.diff(tracks.time_s))) if tracks.time_s.size > 1 else 0.0
    miss: float | None = None
    if line_start_s is not None:
        k0 = int(np.searchsorted(tracks.time_s, line_start_s))
        if k0 < tracks.time_s.size:
            after = ipos[k0:, :2]
            refs = [target_id] if target_id is not None else list(covering_ids)
            miss = min(float(np.linalg.norm(after - tracks.pos_enu_m[c][k0, :2], axis=1).min()) for c in refs)
    swarm_gaps = [
        float(
            pair_clearance(
                tracks.pos_enu_m[a],
                tracks.pos_enu_m[b],
                tracks.height_m[a],
                tracks.height_m[b],
                radii_m=2.0 * covering_radius_m,
            ).min()
        )
        for i, a in enumerate(covering_ids)
        for b in covering_ids[i + 1 :]
    ]
    swarm_least = min(swarm_gaps, default=math.inf)
    flat_least, flat_dz = _horizontal_closest(tracks, intruder_id, covering_ids, radius_sum_m=radius_sum_m)
    return Score(
        min_clearance_m=least if np.isfinite(least) else None,
        closest_system_id=closest,
        contact_samples=int(np.count_nonzero(touching)),
        contact_s=float(np.count_nonzero(touching.any(axis=0)) * dt_s),
        encounter_miss_m=miss,
        swarm_min_clearance_m=swarm_least if math.isfinite(swarm_least) else None,
        min_horizontal_clearance_m=flat_least,
        height_difference_at_closest_m=flat_dz,
    )


def _horizontal_closest(
    tracks: TruthTracks, intruder_id: int, covering_ids: Sequence[int], *, radius_sum_m: float
) -> tuple[float | None, float | None]:
    """(least disc clearance seen from above while both airborne, true height difference then)."""
    ipos, ih = tracks.pos_enu_m[intruder_id], tracks.height_m[intruder_id]
    best: tuple[float, float] | None = None
    for c in covering_ids:
        cpos, ch = tracks.pos_enu_m[c], tracks.height_m[c]
        gap = np.linalg.norm(ipos[:, :2] - cpos[:, :2], axis=1) - radius_sum_m
        gap = np.where((ih > AIRBORNE_HEIGHT_M) & (ch > AIRBORNE_HEIGHT_M), gap, np.inf)
        k = int(np.argmin(gap))
        if np.isfinite(gap[k]) and (best is None or gap[k] < best[0]):
            best = (float(gap[k]), float(abs(ipos[k, 2] - cpos[k, 2])))
    return (None, None) if best is None else best


def distribution(values: Sequence[float | None]) -> dict[str, float | int | None]:
    """min, 5th percentile and median of the runs' figures that exist, and how many do."""
    have = np.array([v for v in values if v is not None], dtype=float)
    if have.size == 0:
        return {"n": 0, "min": None, "p5": None, "median": None}
    return {
        "n": int(have.size),
        "min": float(have.min()),
        "p5": float(np.percentile(have, 5)),
        "median": float(np.median(have)),
    }
