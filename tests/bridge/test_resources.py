"""The shipped missions are found from the source tree and installed with a wheel."""

from __future__ import annotations

import fnmatch
from pathlib import Path

import tomllib

from bridge.apps.demo import DEFAULT_DEMO_MISSION
from bridge.apps.resources import configs_dir, shipped_config

ROOT = Path(__file__).resolve().parents[2]


def test_the_default_demo_mission_and_its_area_files_are_found() -> None:
    assert DEFAULT_DEMO_MISSION == shipped_config("paper_example2_geo.yaml")
    assert DEFAULT_DEMO_MISSION.is_file()
    assert (configs_dir() / "areas" / "plains_of_abraham.plan").is_file()


def test_every_file_in_configs_is_declared_as_package_data() -> None:
    # A wheel carries only what pyproject.toml declares; a mission or area file left out would
    # make `demo` or `faults` fail on an installed swarmcover and not in the source tree.
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert setuptools["package-dir"]["swarmcover_configs"] == "configs"
    # Each folder below configs/ is a data package of its own (setuptools warns otherwise).
    files = [p.relative_to(ROOT / "configs") for p in (ROOT / "configs").rglob("*") if p.is_file()]
    missing = []
    for f in files:
        package = ".".join(("swarmcover_configs", *f.parent.parts))
        patterns = setuptools["package-data"].get(package, []) if package in setuptools["packages"] else []
        if not any(fnmatch.fnmatch(f.name, pat) for pat in patterns):
            missing.append(f.as_posix())
    assert files and not missing, missing


def test_every_python_package_is_listed_for_the_wheel() -> None:
    # pyproject.toml lists the packages by name (package-dir maps configs/ beside them).
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        p.parent.relative_to(ROOT).as_posix().replace("/", ".")
        for top in ("planner", "bridge", "sitl")
        for p in (ROOT / top).rglob("__init__.py")
    }
    assert found <= listed, sorted(found - listed)
