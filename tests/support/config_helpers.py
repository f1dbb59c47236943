"""Helpers (no tests) for tests that write real mission YAML files to `tmp_path`."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

PENTAGON = [[1, 0], [6, 0], [8, 5], [5, 8], [0, 4]]


def paper_mission() -> dict[str, Any]:
    """The paper's Example 2 as plain data (a fresh copy each call)."""
    return copy.deepcopy(
        {
            "name": "paper-example-2",
            "area": {"enu_m": PENTAGON},
            "density": "uniform",
            "control": {"dt_s": 0.1, "tau_s": 0.1, "avoidance": True},
            "swarms": [
                {
                    "name": "S1",
                    "radius_m": 0.2,
                    "max_speed_m_s": 1.0,
                    "gain": 1.0,
                    "vehicles": [{"start_enu_m": p} for p in ([2, 1], [2, 1.5], [2.5, 1], [2.5, 1.5])],
                    "start_region_enu_m": [[1.5, 0.5], [3.5, 0.5], [3.5, 2.5], [1.5, 2.5]],
                },
                {
                    "name": "S2",
                    "radius_m": 0.2,
                    "max_speed_m_s": 1.0,
                    "gain": 1.0,
                    "vehicles": [{"start_enu_m": p} for p in ([5, 6], [5, 6.5], [5.5, 6], [5.5, 6.5])],
                    "start_region_enu_m": [[4.5, 5.5], [6.0, 5.5], [6.0, 6.5], [4.5, 6.5]],
                },
            ],
        }
    )


def write_yaml(tmp_path: Path, data: Any, name: str = "mission.yaml") -> Path:
    """Dump `data` as YAML into tmp_path/name and return the path."""
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def write_text(tmp_path: Path, text: str, name: str = "mission.yaml") -> Path:
    """Write raw text (for syntax errors, NaN spelled as YAML, and the like)."""
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path
