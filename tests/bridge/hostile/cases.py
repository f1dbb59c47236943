"""The hostile cases of issue 24, each generated into a folder, and a bounded subprocess runner.

A case writes its mission (and any area or key file) into a fresh folder and returns the
mission's path; `run_validate` runs ``swarmcover validate MISSION`` the way an operator
would, in a child process with a time budget and an address-space cap, and reports its exit
code, stderr, wall time and peak memory (the child's own ``ru_maxrss``). `measure.py` runs
every case against a checkout (before and after) for the README's table; the tests in
`tests/bridge/test_hostile_files.py` assert each case's exact error.
"""

from __future__ import annotations

import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from tests.support.config_helpers import paper_mission

#: Time budget of one `validate` run, seconds.
TIME_BUDGET_S = 20.0
#: Address-space cap of the child (RLIMIT_AS), bytes.
MEMORY_CAP_BYTES = 1536 * 1024 * 1024
#: Nesting depth of the deep-nesting cases.
DEEP = 100_000
#: The geographic mission's origin (Montreal).
ORIGIN = {"lat_deg": 45.5, "lon_deg": -73.6, "alt_amsl_m": 30.0}


@dataclass(frozen=True)
class Outcome:
    """What one `validate` run did."""

    code: int | None
    """Exit status; None when the run was killed at the time budget."""
    stderr: str
    seconds: float
    peak_mb: float
    """The child's peak resident memory, MiB."""

    @property
    def summary(self) -> str:
        if self.code is None:
            return f"hang (killed at {TIME_BUDGET_S:.0f} s)"
        lines = [ln for ln in self.stderr.strip().splitlines() if ln.strip()]
        if "Traceback" in self.stderr:
            return f"traceback: {lines[-1][:110] if lines else '?'}"
        if self.code == 0:
            return "accepted (exit 0)"
        errors = [ln for ln in lines if ln.startswith("error: ")]
        head = errors[0] if errors else (lines[0] if lines else "")
        if "problems" in head and len(lines) > lines.index(head) + 1:
            head = lines[lines.index(head) + 1].strip()
        warned = " (with a RuntimeWarning)" if any("RuntimeWarning" in ln for ln in lines) else ""
        head += warned
        return f"exit {self.code}: {head.removeprefix('error: ')[:200]}"


def _limit_memory() -> None:  # pragma: no cover - runs in the child
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP_BYTES, MEMORY_CAP_BYTES))


def run_validate(mission: Path, *, root: Path, timeout_s: float = TIME_BUDGET_S) -> Outcome:
    """``python -m bridge.apps.cli validate MISSION`` from checkout `root`, bounded in time and memory."""
    env = dict(os.environ)
    env.update(
        PYTHONPATH=str(root), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1"
    )
    with tempfile.TemporaryFile() as err:
        start = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "bridge.apps.cli", "validate", str(mission)],
            cwd=root,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
            preexec_fn=_limit_memory,
        )
        code: int | None = None
        usage = None
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                code = os.waitstatus_to_exitcode(status)
                break
            if time.monotonic() - start > timeout_s:
                proc.kill()
                _, _, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.02)
        seconds = time.monotonic() - start
        proc.returncode = code if code is not None else -9  # reaped by wait4 above
        err.seek(0)
        stderr = err.read().decode("utf-8", "replace")
    return Outcome(code=code, stderr=stderr, seconds=seconds, peak_mb=usage.ru_maxrss / 1024.0)


# --- the missions ---------------------------------------------------------------------------


def _dump(data: Any) -> str:
    return str(yaml.safe_dump(data, sort_keys=False))


def _write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def local_text(**replace: Any) -> str:
    m = paper_mission()
    m.update(replace)
    return _dump(m)


def geo_mission(area: dict[str, Any], *, origin: bool = True) -> dict[str, Any]:
    """The paper's two swarms near the origin, in a geographic mission with `area`."""
    m = paper_mission()
    if origin:
        m["origin"] = dict(ORIGIN)
    m["area"] = area
    for s, swarm in enumerate(m["swarms"]):
        swarm.pop("start_region_enu_m")
        swarm["vehicles"] = [{"start_enu_m": [-20.0 + 10 * k, -20.0 + 30 * s]} for k in range(3)]
    return m


def bomb(levels: int = 9, fan: int = 10, leaf: str = "lol") -> str:
    """A flow-style YAML sequence whose expansion has fan ** levels leaves (a billion by default)."""
    items = ["&b0 [" + ", ".join([leaf] * fan) + "]"]
    items += [f"&b{i} [" + ", ".join([f"*b{i - 1}"] * fan) + "]" for i in range(1, levels)]
    return "[" + ", ".join(items) + "]"


def square_latlon(half_m: float = 40.0) -> list[list[float]]:
    """A square around the origin, [[lat, lon], ...], `half_m` metres from its centre to each side."""
    dlat = half_m / 111_132.0
    dlon = half_m / (111_320.0 * math.cos(math.radians(ORIGIN["lat_deg"])))
    lat0, lon0 = ORIGIN["lat_deg"], ORIGIN["lon_deg"]
    return [
        [lat0 - dlat, lon0 - dlon],
        [lat0 - dlat, lon0 + dlon],
        [lat0 + dlat, lon0 + dlon],
        [lat0 + dlat, lon0 - dlon],
    ]


def geojson_polygon(rings_lonlat: list[list[list[float]]]) -> str:
    return json.dumps(
        {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", "coordinates": rings_lonlat}}
    )


def circle_lonlat(
    n: int, radius_m: float, *, centre_m: tuple[float, float] = (0.0, 0.0), cw: bool = False
) -> list[list[float]]:
    k = range(n - 1, -1, -1) if cw else range(n)
    m_lat = 111_132.0
    m_lon = 111_320.0 * math.cos(math.radians(ORIGIN["lat_deg"]))
    ring = [
        [
            ORIGIN["lon_deg"] + (centre_m[0] + radius_m * math.cos(2 * math.pi * i / n)) / m_lon,
            ORIGIN["lat_deg"] + (centre_m[1] + radius_m * math.sin(2 * math.pi * i / n)) / m_lat,
        ]
        for i in k
    ]
    return ring + [ring[0]]


def plan_file(fence: dict[str, Any], *, version: int = 1) -> str:
    square = square_latlon()
    plan = {
        "fileType": "Plan",
        "version": version,
        "groundStation": "QGroundControl",
        "geoFence": {"version": 2, "circles": [], "polygons": [{"inclusion": True, "polygon": square, "version": 1}]},
        "mission": {"version": 2, "items": [], "plannedHomePosition": [ORIGIN["lat_deg"], ORIGIN["lon_deg"], 30]},
        "rallyPoints": {"version": 2, "points": []},
    }
    plan["geoFence"].update(fence)
    return json.dumps(plan)


Builder = Callable[[Path], Path]


def _mission_with_area_file(folder: Path, name: str, content: str | None, *, link_to: str | None = None) -> Path:
    area = folder / name
    if link_to is not None:
        area.symlink_to(link_to)
    elif content is not None:
        area.write_text(content, encoding="utf-8")
    return _write(
        folder, "mission.yaml", _dump(geo_mission({"file": str(area if link_to or content is not None else name)}))
    )


def _fifo(folder: Path, name: str) -> Path:
    path = folder / name
    os.mkfifo(path)
    return path


def _mission_with_key(folder: Path, key: str) -> Path:
    m = paper_mission()
    m["signing"] = {"key_file": key, "require": True}
    return _write(folder, "mission.yaml", _dump(m))


def case_builders() -> dict[str, Builder]:
    """Every hostile case of issue 24, by name."""
    deep_list = "[" * DEEP + "]" * DEEP
    cases: dict[str, Builder] = {
        "alias bomb under name:": lambda d: _write(d, "mission.yaml", local_text(name="BOMB").replace("BOMB", bomb())),
        "alias bomb under observe:": lambda d: _write(
            d,
            "mission.yaml",
            local_text()
            .replace("  vehicles:", "  observe: BOMB\n  vehicles:", 1)
            .replace("BOMB", bomb(leaf="udpin:0.0.0.0:15000")),
        ),
        "raster values: one row aliased 20,000 times": lambda d: _write(
            d,
            "mission.yaml",
            local_text(density="RASTER").replace(
                "RASTER",
                "{raster: {origin_enu_m: [0, 0], cell_size_m: 1.0, values: [&row ["
                + ", ".join(["1"] * 5000)
                + "], "
                + ", ".join(["*row"] * 19_999)
                + "]}}",
            ),
        ),
        "raster of 400 x 400 cells, no alias": lambda d: _write(
            d,
            "mission.yaml",
            local_text(
                density={"raster": {"origin_enu_m": [0, 0], "cell_size_m": 0.02, "values": [[1.0] * 400] * 400}}
            ),
        ),
        "YAML nested 100,000 deep": lambda d: _write(
            d, "mission.yaml", local_text(area="DEEP").replace("DEEP", "{enu_m: " + deep_list + "}")
        ),
        ".plan nested 100,000 deep": lambda d: _mission_with_area_file(
            d, "area.plan", '{"fileType": "Plan", "geoFence": ' + deep_list + "}"
        ),
        "GeoJSON nested 100,000 deep": lambda d: _mission_with_area_file(
            d, "area.geojson", '{"type": "Polygon", "coordinates": ' + deep_list + "}"
        ),
        "mission file /dev/zero": lambda d: Path("/dev/zero"),
        "mission file /dev/urandom": lambda d: Path("/dev/urandom"),
        "mission file: a symlink to /dev/zero": lambda d: _symlink(d / "mission.yaml", "/dev/zero"),
        "mission file: a FIFO": lambda d: _fifo(d, "mission.yaml"),
        "area file /dev/zero": lambda d: _mission_with_area_file(d, "/dev/zero", None),
        "area file: a symlink to /dev/urandom": lambda d: _mission_with_area_file(
            d, "area.geojson", None, link_to="/dev/urandom"
        ),
        "area file: a FIFO": lambda d: (
            _fifo(d, "area.geojson"),
            _write(d, "mission.yaml", _dump(geo_mission({"file": "area.geojson"}))),
        )[1],
        "signing key /dev/zero": lambda d: _mission_with_key(d, "/dev/zero"),
        "signing key: a symlink to /dev/urandom": lambda d: (
            _symlink(d / "key.hex", "/dev/urandom"),
            _mission_with_key(d, "key.hex"),
        )[1],
        "signing key: a FIFO": lambda d: (_fifo(d, "key.hex"), _mission_with_key(d, "key.hex"))[1],
        "area of 10,000 vertices (ENU, in the mission)": lambda d: _write(
            d,
            "mission.yaml",
            local_text(
                area={
                    "enu_m": [
                        [
                            round(4 + 100 * math.cos(2 * math.pi * i / 10_000), 6),
                            round(4 + 100 * math.sin(2 * math.pi * i / 10_000), 6),
                        ]
                        for i in range(10_000)
                    ]
                }
            ),
        ),
        "area of 10,000 vertices (GeoJSON)": lambda d: _mission_with_area_file(
            d, "area.geojson", geojson_polygon([circle_lonlat(10_000, 60.0)])
        ),
        "area of 200,000 vertices (GeoJSON)": lambda d: _mission_with_area_file(
            d, "area.geojson", geojson_polygon([circle_lonlat(200_000, 60.0)])
        ),
        "GeoJSON of 10,000 holes": lambda d: _mission_with_area_file(
            d,
            "area.geojson",
            geojson_polygon(
                [circle_lonlat(64, 2000.0)]
                + [
                    circle_lonlat(4, 0.3, centre_m=(-1000 + 20.0 * (k % 100), 200 + 8.0 * (k // 100)), cw=True)
                    for k in range(10_000)
                ]
            ),
        ),
        "duplicate key radius_m": lambda d: _write(
            d, "mission.yaml", local_text().replace("  radius_m: 0.2\n", "  radius_m: 0.2\n  radius_m: 500\n", 1)
        ),
        "duplicate key in a GeoJSON area file": lambda d: _mission_with_area_file(
            d,
            "area.geojson",
            geojson_polygon([circle_lonlat(8, 60.0)]).replace(
                '"type": "Feature"', '"type": "Feature", "type": "Feature"'
            ),
        ),
        ".plan exclusion circle of radius 1e12": lambda d: _mission_with_area_file(
            d,
            "area.plan",
            plan_file(
                {
                    "circles": [
                        {
                            "inclusion": False,
                            "version": 1,
                            "circle": {"center": [ORIGIN["lat_deg"], ORIGIN["lon_deg"] + 0.0003], "radius": 1e12},
                        }
                    ]
                }
            ),
        ),
        "ENU vertices of 1e300": lambda d: _write(
            d, "mission.yaml", local_text(area={"enu_m": [[0, 0], [1e300, 0], [1e300, 1e300], [0, 1e300]]})
        ),
        "ENU area 10,000 km wide, geographic origin": lambda d: _write(
            d,
            "mission.yaml",
            _dump(
                {
                    **paper_mission(),
                    "origin": dict(ORIGIN),
                    "area": {"enu_m": [[-5e6, -5e6], [5e6, -5e6], [5e6, 5e6], [-5e6, 5e6]]},
                }
            ),
        ),
        ".plan version 999": lambda d: _mission_with_area_file(d, "area.plan", plan_file({}, version=999)),
    }
    return cases


def _symlink(path: Path, target: str) -> Path:
    path.symlink_to(target)
    return path
