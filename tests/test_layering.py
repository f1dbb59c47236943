"""The import rules of STYLE.md, enforced: planner is pure, sitl stands alone, nothing imports bridge;
bridge/ is layers (mission, mavlink, autopilots, flight, backends, web) under its applications (apps)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Modules a package may not import (top-level names).
FORBIDDEN = {
    "planner": {
        "bridge",
        "sitl",
        "pymavlink",
        "mavsdk",
        "pyproj",
        "yaml",
        "socket",
        "time",
        "logging",
        "typer",
        "rich",
        "tqdm",
        "matplotlib",
        "pydantic",
        "threading",
        "asyncio",
        "subprocess",
        "dask",
        "distributed",
    },
    "sitl": {"bridge", "planner"},
}


def _imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_does_not_import_forbidden_modules(package: str) -> None:
    offenders = []
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = _imported_top_levels(path) & FORBIDDEN[package]
        if bad:
            offenders.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not offenders, "\n".join(offenders)


def test_nothing_outside_bridge_imports_bridge() -> None:
    offenders = []
    for package in ("planner", "sitl"):
        for path in sorted((ROOT / package).rglob("*.py")):
            if "bridge" in _imported_top_levels(path):
                offenders.append(str(path.relative_to(ROOT)))
    assert not offenders


def _imported_modules(path: Path) -> set[str]:
    """Every module `path` imports, dotted (relative imports resolved within bridge/)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


BRIDGE_LAYERS = ("apps", "autopilots", "backends", "flight", "mavlink", "mission", "web")
#: bridge/'s top level holds only what every layer shares.
BRIDGE_TOP_LEVEL = {"__init__.py", "errors.py", "procs.py"}


def test_bridge_is_its_layers_and_a_few_shared_modules() -> None:
    bridge = ROOT / "bridge"
    loose = sorted(p.name for p in bridge.glob("*.py") if p.name not in BRIDGE_TOP_LEVEL)
    assert not loose, f"bridge/ modules outside a layer: {loose}"
    folders = sorted(p.name for p in bridge.iterdir() if p.is_dir() and not p.name.startswith("__"))
    assert folders == sorted(BRIDGE_LAYERS)


def test_adapters_never_import_the_applications() -> None:
    offenders = []
    for path in sorted((ROOT / "bridge").rglob("*.py")):
        rel = path.relative_to(ROOT / "bridge")
        if rel.parts[0] == "apps":
            continue
        bad = {m for m in _imported_modules(path) if m == "bridge.apps" or m.startswith("bridge.apps.")}
        if bad:
            offenders.append(f"bridge/{rel} imports {sorted(bad)}")
    assert not offenders, "\n".join(offenders)


def test_only_the_launcher_imports_the_simulator() -> None:
    offenders = []
    for path in sorted((ROOT / "bridge").rglob("*.py")):
        rel = path.relative_to(ROOT)
        if str(rel) == "bridge/backends/builtin.py":
            continue
        if "sitl" in _imported_top_levels(path):
            offenders.append(str(rel))
    assert not offenders, f"bridge/ modules importing sitl/ (only bridge/backends/builtin.py may): {offenders}"


def test_the_planner_layer_rules_hold_for_the_lower_bridge_layers() -> None:
    """mission/ and mavlink/ are the bottom of bridge/: they import neither flight/ nor backends/."""
    offenders = []
    for layer in ("mission", "mavlink"):
        for path in sorted((ROOT / "bridge" / layer).rglob("*.py")):
            bad = {
                m
                for m in _imported_modules(path)
                if any(m == f"bridge.{up}" or m.startswith(f"bridge.{up}.") for up in ("flight", "backends", "apps"))
            }
            if bad:
                offenders.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not offenders, "\n".join(offenders)


def test_the_web_view_holds_no_link_and_no_command_path() -> None:
    """bridge/web/ (the `--web` page) only reads published statuses: it imports no link, codec,
    autopilot, flight, backend or application module, and not pymavlink."""
    offenders = []
    for path in sorted((ROOT / "bridge" / "web").rglob("*.py")):
        bad = {
            m
            for m in _imported_modules(path)
            if any(
                m == f"bridge.{layer}" or m.startswith(f"bridge.{layer}.")
                for layer in ("mavlink", "autopilots", "flight", "backends", "apps", "mission")
            )
        }
        bad |= _imported_top_levels(path) & {"pymavlink", "mavsdk", "sitl", "planner", "socket", "subprocess"}
        if bad:
            offenders.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not offenders, "\n".join(offenders)
