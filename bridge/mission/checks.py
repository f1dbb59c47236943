"""Semantic checks of a mission: geometry, coordinates and connections.

Small pure functions, each returning the reasons it finds (empty when all is well), so
`resolve_mission` can report every problem of a file at once, each with its field.

The lat/lon swap heuristic (documented here because operators will meet it):

1. A latitude outside [-90, 90] whose pair would read as valid swapped (|lon| <= 90) is
   reported as "looks like [lon, lat] order".
2. Against an explicit origin: a point that lies farther than `MAX_SITE_RADIUS_M` from the
   origin while its swapped reading lies within it is reported as swapped.
3. Any point farther than `MAX_SITE_RADIUS_M` from the origin is an error in any case:
   the mission frame is a local tangent plane, meant for sites of a few km (tests cover
   20 km), and a far-away vertex is nearly always a typo or a swap.

The same rule holds for points given in ENU metres when the mission has a geographic origin
(`enu_extent_problem`); a purely local mission's points must lie within `MAX_LOCAL_RADIUS_M`
(beyond it a coordinate is a typo, and 1e300 would overflow every squared distance).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from numpy.typing import NDArray

from bridge.mission.safe_io import short_repr

__all__ = [
    "MAX_SITE_RADIUS_M",
    "MAX_LOCAL_RADIUS_M",
    "enu_extent_problem",
    "CONVEXITY_TOL_M",
    "HEX_PACKING_DENSITY",
    "Endpoint",
    "parse_url",
    "polygon_problems",
    "convexity_problems",
    "inradius_m",
    "latlon_range_problem",
    "haversine_m",
    "swap_or_distance_problem",
]

#: Largest distance of any mission point from the origin, metres.
MAX_SITE_RADIUS_M = 50_000.0
#: Largest distance of a point from the origin of a purely local mission (no geography), metres.
MAX_LOCAL_RADIUS_M = 1_000_000.0
#: How far a vertex may lie on the reflex side of its neighbours' chord and still count as
#: convex: 1 mm, the scale of the curvature of straight lat/lon edges over a few km.
CONVEXITY_TOL_M = 1e-3
#: Densest packing of equal discs in the plane, pi / (2 sqrt 3): a necessary bound for fit.
HEX_PACKING_DENSITY = math.pi / (2.0 * math.sqrt(3.0))

_NET_URL = re.compile(r"^(udpin|udpout|udp|udpbcast|tcp|tcpin):([^:\s]+):(\d+)$")
_SERIAL_URL = re.compile(r"^(/dev/[^\s,]+|COM\d+)(,\d+)?$")
#: Schemes whose URL binds a local port (pymavlink's `udp:` listens, as `udpin:`).
_LISTENING = {"udpin", "udp", "tcpin"}


@dataclass(frozen=True)
class Endpoint:
    """A parsed pymavlink connection string."""

    url: str
    kind: Literal["listen", "connect", "serial"]
    host: str | None
    port: int | None


def parse_url(url: str) -> Endpoint | str:
    """Parse a pymavlink connection string; returns an Endpoint, or the reason it is invalid."""
    m = _NET_URL.match(url.strip())
    if m:
        scheme, host, port_text = m.groups()
        port = int(port_text)
        if not 1 <= port <= 65535:
            return f"port {port} is outside 1..65535"
        kind: Literal["listen", "connect"] = "listen" if scheme in _LISTENING else "connect"
        return Endpoint(url=url, kind=kind, host=host, port=port)
    if _SERIAL_URL.match(url.strip()):
        return Endpoint(url=url, kind="serial", host=None, port=None)
    return (
        f"{short_repr(url)} is not a pymavlink connection string "
        "(e.g. udpin:127.0.0.1:14540, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyUSB0,57600)"
    )


def haversine_m(a_latlon_deg: tuple[float, float], b_latlon_deg: tuple[float, float]) -> float:
    """Great-circle distance on a sphere of the WGS84 mean radius, metres (for plausibility checks)."""
    (lat1_deg, lon1_deg), (lat2_deg, lon2_deg) = a_latlon_deg, b_latlon_deg
    p1, p2 = math.radians(lat1_deg), math.radians(lat2_deg)
    dp, dl = p2 - p1, math.radians(lon2_deg - lon1_deg)
    h = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2.0 * 6371008.8 * math.asin(min(1.0, math.sqrt(h)))


def latlon_range_problem(
    lat_deg: float, lon_deg: float, *, swap_hint: str = "this looks like [lon, lat] order (latlon_deg takes [lat, lon])"
) -> str | None:
    """The reason a [lat, lon] pair is out of range (naming a likely swap), or None."""
    if -90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0:
        return None
    if abs(lat_deg) > 90.0 and abs(lat_deg) <= 180.0 and abs(lon_deg) <= 90.0:
        return f"latitude {lat_deg} is outside [-90, 90]; {swap_hint}"
    if abs(lat_deg) > 90.0:
        return f"latitude {lat_deg} is outside [-90, 90]"
    return f"longitude {lon_deg} is outside [-180, 180]"


def swap_or_distance_problem(
    point_latlon_deg: tuple[float, float], origin_latlon_deg: tuple[float, float], *, origin_given: bool
) -> str | None:
    """Heuristics 2 and 3 of the module docstring for one point, or None."""
    lat_deg, lon_deg = point_latlon_deg
    dist = haversine_m(point_latlon_deg, origin_latlon_deg)
    if dist <= MAX_SITE_RADIUS_M:
        return None
    swapped_ok = -90.0 <= lon_deg <= 90.0
    if origin_given and swapped_ok:
        swapped = haversine_m((lon_deg, lat_deg), origin_latlon_deg)
        if swapped <= MAX_SITE_RADIUS_M:
            return (
                f"[{lat_deg}, {lon_deg}] lies {dist / 1000:.0f} km from the origin but "
                f"{swapped / 1000:.1f} km away read as [lon, lat]: latitude and longitude look swapped"
            )
    return (
        f"[{lat_deg}, {lon_deg}] lies {dist / 1000:.0f} km from the origin; every point must be "
        f"within {MAX_SITE_RADIUS_M / 1000:.0f} km (check the coordinates and their [lat, lon] order)"
    )


def enu_extent_problem(points_enu_m: NDArray[np.float64], *, geographic: bool) -> tuple[int, str] | None:
    """(index, reason) of the first ENU point `(k, 2)` too far from the origin, or None.

    Within `MAX_SITE_RADIUS_M` when the mission has a geographic origin (as for lat/lon input),
    within `MAX_LOCAL_RADIUS_M` otherwise.
    """
    p = np.asarray(points_enu_m, dtype=float).reshape(-1, 2)
    limit_m = MAX_SITE_RADIUS_M if geographic else MAX_LOCAL_RADIUS_M
    dist = np.hypot(p[:, 0], p[:, 1])  # no overflow, even for 1e300
    bad = np.flatnonzero(~(dist <= limit_m))
    if not bad.size:
        return None
    k = int(bad[0])
    frame = "the geographic origin (the mission frame is a local tangent plane)" if geographic else "the origin"
    return k, (
        f"({p[k, 0]:.6g}, {p[k, 1]:.6g}) m lies {dist[k] / 1000:.4g} km from the origin, "
        f"beyond {limit_m / 1000:.0f} km from {frame}"
    )


def polygon_problems(vertices_m: NDArray[np.float64], *, what: str = "polygon") -> list[str]:
    """Reasons a planar polygon (k, 2) is unusable: too many or too few vertices, coordinates
    beyond any site, repeats, self-crossing, no area."""
    from planner.area import MAX_AREA_VERTICES

    k = len(vertices_m)
    if k < 3:
        return [f"{what} needs at least 3 vertices, got {k}"]
    if k > MAX_AREA_VERTICES:
        return [f"{what} has {k} vertices (at most {MAX_AREA_VERTICES})"]
    far = enu_extent_problem(vertices_m, geographic=False)
    if far is not None:
        return [f"{what} vertex {far[0]} {far[1]}"]
    problems = []
    scale = max(1.0, float(np.ptp(vertices_m, axis=0).max()))
    for i in range(k):
        if np.linalg.norm(vertices_m[i] - vertices_m[(i + 1) % k]) <= 1e-9 * scale:
            problems.append(f"{what} vertices {i} and {(i + 1) % k} coincide")
    if problems:
        return problems
    centred = vertices_m - vertices_m.mean(axis=0)
    _, sv, _ = np.linalg.svd(centred, full_matrices=False)
    if sv[-1] <= 1e-9 * max(sv[0], 1e-300):
        return [f"{what} has no area (its vertices are collinear)"]
    if not shapely.LinearRing(vertices_m).is_simple:
        return [f"{what} is self-intersecting (its edges cross)"]
    return []


def convexity_problems(vertices_m: NDArray[np.float64], *, tol_m: float = CONVEXITY_TOL_M) -> list[str]:
    """Reasons a simple polygon (k, 2) is not convex (within tol_m), naming the reflex vertices."""
    v = np.asarray(vertices_m, dtype=float)
    k = len(v)
    x, y = v[:, 0], v[:, 1]
    orientation = np.sign(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    reflex = []
    depth = 0.0
    for i in range(k):
        prev, cur, nxt = v[i - 1], v[i], v[(i + 1) % k]
        chord = nxt - prev
        length = float(np.linalg.norm(chord))
        if length == 0.0:
            reflex.append(i)
            continue
        # Distance of the vertex outside its neighbours' chord: a convex vertex bulges outward,
        # i.e. lies right of the chord prev -> next of a CCW polygon (negative cross product).
        d = -orientation * (chord[0] * (cur[1] - prev[1]) - chord[1] * (cur[0] - prev[0])) / length
        if d < -tol_m:
            reflex.append(i)
            depth = max(depth, -d)
    if reflex:
        return [
            f"area is not convex (reflex vertex {', '.join(map(str, reflex))}, up to {depth:.3g} m inside "
            "its neighbours' chord); swarmcover covers convex areas"
        ]
    return []


def inradius_m(vertices_m: NDArray[np.float64]) -> float:
    """Radius of the largest disc inside a convex polygon (k, 2), metres (Chebyshev centre LP)."""
    from scipy.optimize import linprog

    v = np.asarray(vertices_m, dtype=float)
    x, y = v[:, 0], v[:, 1]
    if np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0:
        v = v[::-1]
    edges = np.roll(v, -1, axis=0) - v
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)  # outward for CCW
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.einsum("ij,ij->i", normals, v)
    # maximise r subject to n_i . c + r <= b_i
    a_ub = np.hstack([normals, np.ones((len(v), 1))])
    res = linprog(c=[0.0, 0.0, -1.0], A_ub=a_ub, b_ub=offsets, bounds=[(None, None)] * 2 + [(0, None)])
    return float(res.x[2]) if res.success else 0.0
