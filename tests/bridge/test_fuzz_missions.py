"""Fuzzed mission files through `swarmcover validate`, in-process.

Hypothesis mutates the valid local and geographic missions of the validation tests: a leaf or
a whole subtree replaced by a value of the wrong type, NaN, an infinity, a huge number (also
integers beyond any float), a unicode string; a required key deleted; an unknown (unicode) key
added; the area replaced by a non-convex, self-intersecting or degenerate polygon; the whole
file replaced by random text. Each is written as a real YAML file and run through
`bridge.apps.cli.main(["validate", FILE])`. Every invalid one must give exit 2 and a one-line
message that names the mutated field (or an enclosing one), never a traceback. Mutations that
may stay valid (a unicode mission or swarm name) must give 0 or 2, never a traceback.
"""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path
from typing import Any

import pytest
import shapely
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from bridge.apps.cli import main
from tests.bridge.test_validate_cli import geo_mission
from tests.support.config_helpers import paper_mission

Path_ = tuple[str | int, ...]

#: Validating 1e308 overflows inside numpy on the way to the error: expected, not a finding.
pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")

FUZZ = settings(
    deadline=None, max_examples=120, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
#: Keys without which no mission is valid, as paths into the base missions.
REQUIRED = [
    ("name",),
    ("area",),
    ("swarms",),
    ("swarms", 0, "radius_m"),
    ("swarms", 1, "max_speed_m_s"),
    ("swarms", 0, "vehicles"),
    ("swarms", 1, "vehicles", 0, "start_enu_m"),
    ("area", "enu_m"),
    ("area", "latlon_deg"),
]


def base_missions() -> dict[str, dict[str, Any]]:
    return {"local": paper_mission(), "geo": geo_mission()}


def leaf_paths(node: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every path into `node` (dict keys and list indices), inner nodes included."""
    out: list[Path_] = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += leaf_paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += leaf_paths(v, (*prefix, i))
    return out


def get(node: Any, path: Path_) -> Any:
    for p in path:
        node = node[p]
    return node


def set_at(node: Any, path: Path_, value: Any) -> None:
    get(node, path[:-1])[path[-1]] = value


def field_name(path: Path_) -> str:
    """`("swarms", 0, "radius_m")` -> ``swarms[0].radius_m``, as the validator names fields."""
    text = ""
    for p in path:
        text += f"[{p}]" if isinstance(p, int) else (f".{p}" if text else str(p))
    return text


def named_fields(err: str) -> list[str]:
    """The fields an error output names: the text before ': ' on each error line."""
    fields = []
    for line in err.splitlines():
        line = line.strip().removeprefix("error:").strip().lstrip("-* ").strip()
        m = re.match(r"^([^\s:]+(?:\[\d+\])*):\s", line)
        if m:
            fields.append(m.group(1))
    return fields


def names_path(err: str, path: Path_) -> bool:
    """True when the output names `path`, an enclosing field, or a field inside it."""
    fields = named_fields(err)
    for k in range(len(path), max(0, len(path) - 2), -1):  # the field itself or its near parents
        want = field_name(path[:k])
        if f"{want}:" in err or f"{want}." in err or f"{want}[" in err:
            return True
        if any(f.startswith(want) for f in fields):
            return True
    return False


def run_validate(tmp: Path, data: Any, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    path = tmp / "mission.yaml"
    # allow_unicode: the file holds the characters themselves, not YAML escapes.
    path.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True), encoding="utf-8")
    code = main(["validate", str(path)])  # must return, never raise
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, err


def is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
HUGE = st.sampled_from([10**400, -(10**400), 1e308, -1e308, 2**64])
TEXT = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), min_size=1, max_size=12)
#: Unicode keys: any letter, mark, number, symbol or space, but no control or line-break
#: characters (YAML folds those, so the key read back is not the key written).
KEY_TEXT = st.text(
    alphabet=st.characters(codec="utf-8", exclude_categories=("Cs", "Cc", "Zl", "Zp")), min_size=1, max_size=12
)
WRONG_SHAPES = st.one_of(
    st.none(),
    st.booleans(),
    TEXT,
    st.just({}),
    st.just([]),
    st.dictionaries(TEXT, st.integers(), min_size=1, max_size=2),
    st.lists(TEXT, min_size=1, max_size=3),
)


@st.composite
def mutated_mission(draw: st.DrawFn) -> tuple[dict[str, Any], Path_, str]:
    kind_base = draw(st.sampled_from(["local", "geo"]))
    mission = base_missions()[kind_base]
    paths = leaf_paths(mission)
    kind = draw(st.sampled_from(["non_finite", "huge", "wrong_type", "delete", "unknown_key"]))
    if kind in ("non_finite", "huge"):
        path = draw(st.sampled_from([p for p in paths if is_number(get(mission, p))]))
        value = draw(NON_FINITE if kind == "non_finite" else HUGE)
        if kind == "huge":
            # Surely wrong where a size must fit the area, a point must lie in range, or a
            # physical quantity has a ceiling (dt_s, tau_s, rate_hz, max_speed_m_s, gain).
            assume(
                path[-1]
                in ("radius_m", "lat_deg", "lon_deg", "alt_amsl_m", "dt_s", "tau_s", "rate_hz", "max_speed_m_s", "gain")
                or "start_enu_m" in path
                or "latlon_deg" in path
                or "enu_m" in path
                or "start_region_enu_m" in path
            )
        set_at(mission, path, value)
    elif kind == "wrong_type":
        path = draw(st.sampled_from(paths))
        old = get(mission, path)
        value = draw(WRONG_SHAPES)
        assume(type(value) is not type(old) and not (is_number(old) and is_number(value)))
        # null means "the default" for optional sections (origin, density, ...): only where a
        # number or a list element is expected is it surely wrong.
        assume(value is not None or is_number(old) or isinstance(path[-1], int))
        set_at(mission, path, value)
    elif kind == "delete":
        path = draw(st.sampled_from([p for p in REQUIRED if _exists(mission, p)]))
        del get(mission, path[:-1])[path[-1]]
    else:
        dicts = [()] + [p for p in paths if isinstance(get(mission, p), dict)]
        parent = draw(st.sampled_from(dicts))
        key = draw(KEY_TEXT)
        assume(key not in get(mission, parent) and key.strip() == key and key)
        get(mission, parent)[key] = draw(st.one_of(st.integers(), TEXT))
        path = (*parent, key)
    return mission, path, kind


def _exists(node: Any, path: Path_) -> bool:
    try:
        get(node, path)
    except (KeyError, IndexError, TypeError):
        return False
    return True


def test_base_missions_are_valid(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for name, mission in base_missions().items():
        code, err = run_validate(tmp_path, mission, capsys)
        assert code == 0, (name, err)


@FUZZ
@given(case=mutated_mission())
def test_mutated_missions_exit_2_naming_the_field(capsys: pytest.CaptureFixture[str], case) -> None:
    mission, path, kind = case
    with tempfile.TemporaryDirectory() as tmp:
        code, err = run_validate(Path(tmp), mission, capsys)
    assert code == 2, (kind, field_name(path), err)
    if kind in ("delete", "unknown_key", "wrong_type", "non_finite") or "start_enu_m" in path:
        assert names_path(err, path), (kind, field_name(path), err)
    else:
        assert named_fields(err), err  # a huge size may be named where it does not fit


@st.composite
def bad_polygon(draw: st.DrawFn) -> list[list[float]]:
    """A vertex list that is not a simple polygon: crossing, or degenerate (a dented one is a
    valid non-convex area now)."""
    shape = draw(st.sampled_from(["random", "bowtie", "collinear", "two"]))
    coord = st.floats(-50, 50, allow_nan=False)
    if shape == "bowtie":
        a, b = draw(coord), draw(coord)
        return [[a, b], [a + 10, b + 10], [a + 10, b], [a, b + 10]]
    if shape == "collinear":
        a = draw(coord)
        return [[a, a], [a + 1, a + 1], [a + 3, a + 3], [a + 7, a + 7]]
    if shape == "two":
        return [[draw(coord), draw(coord)] for _ in range(draw(st.integers(0, 2)))]
    pts = draw(st.lists(st.tuples(coord, coord), min_size=4, max_size=8, unique=True))
    poly = shapely.Polygon(pts)
    # Keep it only when its edges cross.
    assume(not poly.is_valid)
    return [list(p) for p in pts]


@FUZZ
@given(vertices=bad_polygon())
def test_self_intersecting_and_degenerate_areas_exit_2_naming_the_area(
    capsys: pytest.CaptureFixture[str], vertices: list[list[float]]
) -> None:
    mission = paper_mission()
    mission["area"]["enu_m"] = vertices
    with tempfile.TemporaryDirectory() as tmp:
        code, err = run_validate(Path(tmp), mission, capsys)
    assert code == 2, (vertices, err)
    assert any(f.startswith("area") for f in named_fields(err)), err


@settings(deadline=None, max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.one_of(TEXT, st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
def test_random_text_files_exit_2(capsys: pytest.CaptureFixture[str], text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mission.yaml"
        path.write_text(text, encoding="utf-8")
        code = main(["validate", str(path)])
        out, err = capsys.readouterr()
    assert code == 2 and "Traceback" not in out + err and err.strip(), (text, err)


@settings(deadline=None, max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=TEXT, swarm=TEXT)
def test_unicode_names_never_raise(capsys: pytest.CaptureFixture[str], name: str, swarm: str) -> None:
    mission = paper_mission()
    mission["name"] = name
    mission["swarms"][0]["name"] = swarm
    with tempfile.TemporaryDirectory() as tmp:
        code, err = run_validate(Path(tmp), mission, capsys)
    assert code in (0, 2), err
    if code == 2:
        assert named_fields(err), err
