"""Soak: a flight with every process's memory and CPU sampled.

`benchmarks/soak.py` flies the shipped geographic Example 2 through `swarmcover demo
--duration` and samples the supervisor, the simulator and each planner with psutil. The test
fails on a memory growth trend: a least-squares RSS slope over the second half of the planning
window above `DEFAULT_MAX_SLOPE_MB_MIN` (2 MB/min) in any process. The 2-minute flight runs in
the default suite, so CI catches a leak; the half-hour one is behind `-m soak`.
The fit and the verdict are checked on synthetic series too, so the criterion itself can fail.
"""

from __future__ import annotations

import csv
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def load_soak():
    spec = importlib.util.spec_from_file_location("benchmarks_soak", ROOT / "benchmarks" / "soak.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


soak = load_soak()


def test_slope_fit_sees_a_leak_and_not_allocator_noise() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 60.0, 1.0)
    noisy_flat = 120.0 + rng.normal(0.0, 1.5, t.size)
    leaking = 120.0 + 3.0 * t / 60.0 + rng.normal(0.0, 0.3, t.size)  # 3 MB/min
    # Allocator noise of 1.5 MB stays under the threshold the soak applies (not a multiple of it).
    assert abs(soak.rss_slope_mb_min(t, noisy_flat)) < soak.DEFAULT_MAX_SLOPE_MB_MIN
    # One arena taken mid-way (a 4 MB step) is a trend over the whole run, which is why the soak
    # fits the second half only: after the step the series is flat again.
    stepped = noisy_flat + 4.0 * (t > 30)
    assert soak.rss_slope_mb_min(t, stepped) > soak.DEFAULT_MAX_SLOPE_MB_MIN
    assert abs(soak.rss_slope_mb_min(t[t > 30], stepped[t > 30])) < soak.DEFAULT_MAX_SLOPE_MB_MIN
    assert soak.rss_slope_mb_min(t, leaking) == pytest.approx(3.0, abs=0.3)
    assert soak.rss_slope_mb_min(t[:2], leaking[:2]) is None


def test_verdict_uses_the_second_half_of_the_planning_window() -> None:
    # Early one-off growth (imports, caches) is not a trend; growth that goes on is.
    samples = []
    for k in range(120):
        t = float(k)
        early = 50.0 + min(t, 20.0)  # grows for 20 s, then flat
        leak = 50.0 + 0.1 * t  # 6 MB/min all along
        samples += [soak.Sample(t, 1, "fly-S1", early, 10.0), soak.Sample(t, 2, "fly-S2", leak, 10.0)]
    figs = soak.figures(samples, window_start_s=0.0, window_end_s=119.0)
    assert abs(figs["fly-S1"].slope_mb_min) < 1e-9
    assert figs["fly-S2"].slope_mb_min == pytest.approx(6.0, rel=1e-6)
    assert figs["fly-S2"].cpu_mean_percent == 10.0


def test_roles_are_named_from_command_lines() -> None:
    assert soak.role_of(["python", "-m", "sitl", "--manifest", "m.json"]) == "sitl"
    assert soak.role_of(["python", "-m", "bridge.apps.cli", "fly", "m.yaml", "--swarm", "S2"]) == "fly-S2"
    assert soak.role_of(["python", "-m", "bridge.apps.cli", "demo", "m.yaml"]) == "demo"


def check_soak(out: Path, duration_s: float) -> dict:
    result = soak.run_soak(duration_s=duration_s, out=out)
    assert result["flight"]["exit_status"] == 0, result["console_tail"]
    roles = result["roles"]
    assert {"demo", "sitl", "fly-S1", "fly-S2"} <= set(roles), roles.keys()
    start, end = result["planning_window_s"]
    assert end - start > 0.8 * duration_s - 10.0  # the swarms planned for (nearly) the whole duration
    for role in ("demo", "sitl", "fly-S1", "fly-S2"):  # these live the whole flight: each has a trend
        assert roles[role]["slope_mb_min"] is not None, role
    for role, f in roles.items():  # any other process long enough to have a trend is judged too
        assert f["slope_mb_min"] is None or f["slope_mb_min"] <= soak.DEFAULT_MAX_SLOPE_MB_MIN, (role, f)
    assert result["flight"]["min_clearance_m"] >= 0.0 and result["flight"]["boundary_violations"] == 0
    assert result["flight"]["lowest_setpoint_rate_hz"] > 9.0
    assert result["passed"], result["problems"]
    with (out / "samples.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) > 4 * 0.8 * duration_s  # four processes, about one sample a second each
    return result


@pytest.mark.long
def test_two_minute_soak_has_no_memory_growth_trend(tmp_path: Path) -> None:
    check_soak(tmp_path / "soak", 120.0)


@pytest.mark.soak
@pytest.mark.timeout(2400)
def test_half_hour_soak_has_no_memory_growth_trend(tmp_path: Path) -> None:
    check_soak(tmp_path / "soak", 1800.0)
