"""The missions shipped in `configs/`, wherever swarmcover is installed.

In the source tree (an editable install) they are `configs/` beside the packages; a wheel
installs the same folder as the data package `swarmcover_configs` (pyproject.toml). Area files
named by a mission (`area.file`) are resolved relative to the mission, so they travel with it.
"""

from __future__ import annotations

from importlib.util import find_spec
from pathlib import Path

_SOURCE_TREE_CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def configs_dir() -> Path:
    """The folder of the shipped missions."""
    if _SOURCE_TREE_CONFIGS.is_dir():
        return _SOURCE_TREE_CONFIGS
    # A data folder without __init__.py: a namespace package, located by its search path.
    spec = find_spec("swarmcover_configs")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the shipped missions (configs/, package swarmcover_configs) are not installed")
    return Path(next(iter(spec.submodule_search_locations)))


def shipped_config(name: str) -> Path:
    """One shipped mission (or area file below `configs/`) by its relative name."""
    return configs_dir() / name
