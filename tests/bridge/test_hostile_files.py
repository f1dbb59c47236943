"""Hostile mission, area and key files (issue 24, items 3-5), run as an operator would.

Every case of `tests.bridge.hostile.cases` (generated in tmp_path, never stored) goes through
``swarmcover validate MISSION`` in a child process with a 20 s budget and a 1.5 GiB
address-space cap; each must exit 2 (or 0 where the file is valid), print the exact error
line (field and reason) and no traceback. tests/bridge/hostile/README.md has the before and
after table (time and peak memory).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.bridge.hostile.cases import TIME_BUDGET_S, case_builders, run_validate

ROOT = Path(__file__).resolve().parents[2]
M = "{mission}"  # the mission file's path, filled in per case
D = "{dir}"  # the case's folder

#: Each case's outcome: (exit code, the error line's field, its reason); None for a valid file.
EXPECTED: dict[str, tuple[int, str, str] | None] = {
    "alias bomb under name:": (2, M, "YAML expands to more than 200000 nodes (aliases counted expanded) at line 1"),
    "alias bomb under observe:": (2, M, "YAML expands to more than 200000 nodes (aliases counted expanded) at line 24"),
    "raster values: one row aliased 20,000 times": (
        2,
        M,
        "YAML expands to more than 200000 nodes (aliases counted expanded) at line 14",
    ),
    "raster of 400 x 400 cells, no alias": (2, "density.raster.values", "160000 cells in 400 rows (at most 100000)"),
    "YAML nested 100,000 deep": (2, M, "YAML nested deeper than 64 levels at line 2"),
    ".plan nested 100,000 deep": (2, "area.file", "area.plan: JSON nested 100001 deep (at most 64)"),
    "GeoJSON nested 100,000 deep": (2, "area.file", "area.geojson: JSON nested 100001 deep (at most 64)"),
    "mission file /dev/zero": (2, "/dev/zero", "/dev/zero is a character device, not a regular file"),
    "mission file /dev/urandom": (2, "/dev/urandom", "/dev/urandom is a character device, not a regular file"),
    "mission file: a symlink to /dev/zero": (2, M, f"{M} is a character device, not a regular file"),
    "mission file: a FIFO": (2, M, f"{M} is a FIFO, not a regular file"),
    "area file /dev/zero": (
        2,
        "area.file",
        "unknown area file type '(none)'; use .geojson, .json, .kml, .kmz or .plan",
    ),
    "area file: a symlink to /dev/urandom": (
        2,
        "area.file",
        f"{D}/area.geojson is a character device, not a regular file",
    ),
    "area file: a FIFO": (2, "area.file", f"{D}/area.geojson is a FIFO, not a regular file"),
    "signing key /dev/zero": (2, "signing.key_file", "/dev/zero is a character device, not a regular file"),
    "signing key: a symlink to /dev/urandom": (
        2,
        "signing.key_file",
        f"{D}/key.hex is a character device, not a regular file",
    ),
    "signing key: a FIFO": (2, "signing.key_file", f"{D}/key.hex is a FIFO, not a regular file"),
    "area of 10,000 vertices (ENU, in the mission)": None,
    "area of 10,000 vertices (GeoJSON)": None,
    "area of 200,000 vertices (GeoJSON)": (
        2,
        "area.file",
        "area (area.geojson: geometry) has 200000 vertices (at most 20000)",
    ),
    "GeoJSON of 10,000 holes": (
        2,
        "area.file",
        "area.geojson: geometry.coordinates: 10000 holes (no-fly zones; at most 500 in an area)",
    ),
    "duplicate key radius_m": (2, M, "duplicate key 'radius_m' at line 22"),
    "duplicate key in a GeoJSON area file": (2, "area.file", "area.geojson: JSON: duplicate key 'type'"),
    ".plan exclusion circle of radius 1e12": (
        2,
        "area.file",
        "area.plan: geoFence.circles[0]: the exclusion covers the whole area (6.41e+03 m^2): no free space is "
        "left to cover",
    ),
    "ENU vertices of 1e300": (
        2,
        "area.enu_m[1]",
        "(1e+300, 0) m lies 1e+297 km from the origin, beyond 1000 km from the origin",
    ),
    "ENU area 10,000 km wide, geographic origin": (
        2,
        "area.enu_m[0]",
        "(-5e+06, -5e+06) m lies 7071 km from the origin, beyond 50 km from the geographic origin "
        "(the mission frame is a local tangent plane)",
    ),
    ".plan version 999": (
        2,
        "area.file",
        "area.plan: version is 999; this reader knows QGroundControl plan version 1 (what QGroundControl "
        "writes), not this one",
    ),
}


def test_every_case_has_an_expected_outcome() -> None:
    assert set(EXPECTED) == set(case_builders())


@pytest.mark.parametrize("name", list(case_builders()))
def test_hostile_file_is_refused_cleanly_within_budget(name: str, tmp_path: Path) -> None:
    mission = case_builders()[name](tmp_path)
    outcome = run_validate(mission, root=ROOT)
    assert outcome.code is not None, f"{name}: no answer within {TIME_BUDGET_S} s"
    assert "Traceback" not in outcome.stderr, outcome.stderr[-2000:]
    expected = EXPECTED[name]
    if expected is None:
        assert outcome.code == 0, outcome.stderr[-2000:]
        return
    code, field, reason = expected
    line = f"{field}: {reason}".replace(M, str(mission)).replace(D, str(tmp_path))
    assert outcome.code == code, outcome.stderr[-2000:]
    assert line in outcome.stderr, f"{line!r} not in:\n{outcome.stderr[-2000:]}"
    assert outcome.seconds < TIME_BUDGET_S
