"""Fuzzed input files beyond `test_fuzz_missions.py`'s mutations (issue 24, item 5).

`test_fuzz_missions.py` mutates valid missions leaf by leaf; here the files themselves are
hostile: random YAML structures (schema keys and random ones, aliases and merge keys), random
bytes (with BOMs, YAML anchors and deep brackets mixed in) as the mission file, random bytes
and random JSON structures (valid GeoJSON and .plan files with a subtree replaced) as the area
file. Each runs through ``bridge.apps.cli.main(["validate", FILE])`` in-process and must give
exit 0 (a valid plan) or 2 (a clean ConfigError), never another exception, within a deadline
of 10 s per example and a memory budget: the process's peak resident memory may not grow by
more than `MEMORY_BUDGET_MB` over the whole file.

Run counts (max_examples): 300 YAML structures, 300 mission byte strings, 200 area byte
strings, 300 GeoJSON structures and 300 .plan structures: 1,400 validations, about 20 s here (2 shared cores).
"""

from __future__ import annotations

import copy
import json
import resource
import tempfile
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.apps.cli import main
from tests.bridge.hostile.cases import circle_lonlat, geo_mission, plan_file
from tests.bridge.test_fuzz_missions import leaf_paths, set_at
from tests.support.config_helpers import paper_mission

#: Validating 1e308 overflows inside numpy on the way to the error: expected, not a finding.
pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")

#: Largest growth of the test process's peak resident memory over this file, MiB.
MEMORY_BUDGET_MB = 512
#: The process's peak when this file's first test starts (not at collection: in the whole suite
#: the tests before it, and the kernels the session compiles, raise the peak first; a clean-clone
#: run read 521 MiB of such growth, none of it this file's).
_baseline_kb: list[int] = []


@pytest.fixture(scope="module", autouse=True)
def _memory_baseline() -> Any:
    _baseline_kb.append(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    yield
    _baseline_kb.clear()


def fuzz(n: int) -> Any:
    return settings(
        max_examples=n,
        deadline=timedelta(seconds=10),
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
    )


def validate_file(folder: Path, mission: Path, capsys: pytest.CaptureFixture[str]) -> int:
    code = main(["validate", str(mission)])  # must return, never raise
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    assert code in (0, 2), (code, err[-1000:])
    if code == 2:
        assert err.startswith("error: "), err[-1000:]
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - _baseline_kb[0]) / 1024
    assert grown_mb < MEMORY_BUDGET_MB, f"peak memory grew by {grown_mb:.0f} MiB"
    return code


# --- random YAML structures as the mission ------------------------------------------------------

SCHEMA_KEYS = [
    "name", "area", "enu_m", "latlon_deg", "file", "exclusions", "center_enu_m", "radius_m", "swarms",
    "vehicles", "start_enu_m", "start_latlon_deg", "max_speed_m_s", "gain", "density", "raster", "values",
    "origin_enu_m", "cell_size_m", "origin", "lat_deg", "lon_deg", "control", "dt_s", "observe", "signing",
    "key_file", "sitl", "failsafe", "<<",
]  # fmt: skip
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=10),
    st.sampled_from(["uniform", "udpin:127.0.0.1:14540", "S1", "area.geojson", "/dev/zero"]),
)
KEYS = st.one_of(st.sampled_from(SCHEMA_KEYS), st.text(min_size=1, max_size=6))
STRUCTURES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=6), st.dictionaries(KEYS, inner, max_size=6)),
    max_leaves=40,
)


@fuzz(300)
@given(tree=st.dictionaries(KEYS, STRUCTURES, max_size=8), keep_base=st.booleans())
def test_random_yaml_structures_give_a_plan_or_a_config_error(
    capsys: pytest.CaptureFixture[str], tree: dict[str, Any], keep_base: bool
) -> None:
    data: dict[str, Any] = paper_mission() if keep_base else {}
    data.update(tree)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mission.yaml"
        path.write_text(yaml.safe_dump(data, allow_unicode=True), encoding="utf-8")
        validate_file(Path(tmp), path, capsys)


# --- random bytes as the mission -----------------------------------------------------------------

FRAGMENTS = st.sampled_from(
    [
        b"\xef\xbb\xbf", b"&a ", b"*a ", b"*b", b"<<: *a\n", b"[" * 80, b"]" * 80, b"{" * 70, b": ",
        b"\n- ", b"name: x\n", b"name: y\n", b"!!python/object:os.system ", b"\x00", b"\xff\xfe",
        b"area: {enu_m: [[0, 0], [1, 0], [0, 1]]}\n", b"1e999", b"9" * 5000, b"? ", b"---\n",
    ]
)  # fmt: skip


@fuzz(300)
@given(parts=st.lists(st.one_of(st.binary(max_size=40), FRAGMENTS), max_size=12))
def test_random_bytes_as_the_mission_give_a_config_error(
    capsys: pytest.CaptureFixture[str], parts: list[bytes]
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mission.yaml"
        path.write_bytes(b"".join(parts))
        code = validate_file(Path(tmp), path, capsys)
    assert code == 2


# --- random bytes and random JSON structures as the area file -----------------------------------


def mission_with_area_file(folder: Path, name: str, content: bytes) -> Path:
    (folder / name).write_bytes(content)
    path = folder / "mission.yaml"
    path.write_text(yaml.safe_dump(geo_mission({"file": name}), sort_keys=False), encoding="utf-8")
    return path


JSON_FRAGMENTS = st.sampled_from(
    [
        b"\xef\xbb\xbf", b'{"type": "Polygon", "coordinates": ', b"[" * 100, b"]" * 100, b"NaN", b"Infinity",
        b'{"a": 1, "a": 2}', b'"fileType": "Plan"', b'{"geoFence": {"polygons": [', b"1e400", b"-0", b",",
        b"9" * 5000, b'"\\ud800"',
    ]
)  # fmt: skip


@fuzz(200)
@given(
    name=st.sampled_from(["area.geojson", "area.plan", "area.json"]),
    parts=st.lists(st.one_of(st.binary(max_size=40), JSON_FRAGMENTS), max_size=12),
)
def test_random_bytes_as_the_area_file_give_a_config_error(
    capsys: pytest.CaptureFixture[str], name: str, parts: list[bytes]
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        mission = mission_with_area_file(Path(tmp), name, b"".join(parts))
        validate_file(Path(tmp), mission, capsys)


JSON_VALUES = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(10**30), 10**30),
        st.floats(allow_nan=False, allow_infinity=False),
        st.floats(-74.0, -73.0),
        st.floats(45.0, 46.0),
        st.text(max_size=8),
        st.sampled_from(["Polygon", "MultiPolygon", "Feature", "FeatureCollection", "Point", "zone", "no-fly"]),
    ),
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=8), inner, max_size=5)),
    max_leaves=30,
)


def geojson_base() -> dict[str, Any]:
    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": "field"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [circle_lonlat(12, 60.0), circle_lonlat(6, 5.0, centre_m=(30.0, 30.0), cw=True)],
                },
            }
        ],
    }


def mutated(base: Any, data: st.DataObject) -> Any:
    doc = copy.deepcopy(base)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = leaf_paths(doc)
        if not paths:
            break
        set_at(doc, data.draw(st.sampled_from(paths)), data.draw(JSON_VALUES))
    return doc


@fuzz(300)
@given(data=st.data())
def test_random_geojson_structures_give_a_plan_or_a_config_error(
    capsys: pytest.CaptureFixture[str], data: st.DataObject
) -> None:
    doc = mutated(geojson_base(), data)
    with tempfile.TemporaryDirectory() as tmp:
        mission = mission_with_area_file(Path(tmp), "area.geojson", json.dumps(doc).encode())
        validate_file(Path(tmp), mission, capsys)


def plan_base() -> dict[str, Any]:
    plan: dict[str, Any] = json.loads(plan_file({}))
    plan["geoFence"]["circles"] = [
        {"inclusion": False, "version": 1, "circle": {"center": [45.5001, -73.5999], "radius": 3.0}}
    ]
    return plan


@fuzz(300)
@given(data=st.data())
def test_random_plan_structures_give_a_plan_or_a_config_error(
    capsys: pytest.CaptureFixture[str], data: st.DataObject
) -> None:
    doc = mutated(plan_base(), data)
    with tempfile.TemporaryDirectory() as tmp:
        mission = mission_with_area_file(Path(tmp), "area.plan", json.dumps(doc).encode())
        validate_file(Path(tmp), mission, capsys)


def test_the_fuzzers_bases_are_valid(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """Each structured fuzzer starts from a file that validates, so its mutations probe the readers."""
    for name, doc in (("area.geojson", geojson_base()), ("area.plan", plan_base())):
        folder = tmp_path / name.replace(".", "_")
        folder.mkdir()
        assert validate_file(folder, mission_with_area_file(folder, name, json.dumps(doc).encode()), capsys) == 0
