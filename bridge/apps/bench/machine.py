"""The machine facts a benchmark's figures depend on: CPU, thread settings, library versions,
load, commit (the only I/O of `bridge.apps.bench`)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from dataclasses import asdict
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import TypedDict

import numpy as np
import shapely

from bridge.apps.bench.ours import step_avoidance_params
from bridge.apps.bench.scenes import (
    DENSE_SPACING_M,
    DT_S,
    GAIN,
    MAX_NEIGHBORS,
    MAX_SPEED_M_S,
    RADIUS_M,
    REACH_M,
    SPARSE_SPACING_M,
    TAU_S,
)


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and commit else None


def _load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


class MachineFacts(TypedDict, total=False):
    """`machine_facts()`: every key but the last two, which `run_bench` adds when the run ends."""

    utc: str
    cpu_count: int | None
    cpu_affinity: int | None
    cpu_model: str | None
    load_average_1_5_15: list[float] | None
    platform: str
    python: str
    numpy: str
    scipy: str | None
    shapely: str
    geos: str
    pyrvo: str | None
    numba: str | None
    env: dict[str, str | None]
    git_commit: str | None
    scene: dict[str, float]
    step_avoidance_params: dict[str, object] | None
    load_average_1_5_15_end: list[float] | None
    finished_utc: str


def machine_facts() -> MachineFacts:
    """What the figures depend on: CPU, thread settings, library versions, load, commit."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    load = _load_average()
    try:
        step_params: dict[str, object] | None = asdict(step_avoidance_params())
    except ImportError:
        step_params = None
    env_keys = (
        "OPENBLAS_CORETYPE",
        "OPENBLAS_NUM_THREADS",
        "OMP_NUM_THREADS",
        "MKL_NUM_THREADS",
        "NUMBA_NUM_THREADS",
    )
    return {
        "utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "cpu_model": _cpu_model(),
        "load_average_1_5_15": load,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "scipy": _version("scipy"),
        "shapely": shapely.__version__,
        "geos": ".".join(str(v) for v in shapely.geos_version),
        "pyrvo": _version("pyrvo"),
        "numba": _version("numba"),
        "env": {key: os.environ.get(key) for key in env_keys},
        "git_commit": _git_commit(),
        "scene": {
            "radius_m": RADIUS_M,
            "max_speed_m_s": MAX_SPEED_M_S,
            "tau_s": TAU_S,
            "dt_s": DT_S,
            "gain": GAIN,
            "neighbor_dist_m": REACH_M,
            "max_neighbors": MAX_NEIGHBORS,
            "dense_spacing_m": DENSE_SPACING_M,
            "sparse_spacing_m": SPARSE_SPACING_M,
        },
        "step_avoidance_params": step_params,
    }
