"""An aircraft that reacts to nobody, flown head-on through a covering swarm (issue 23).

One run of `benchmarks/intruder_campaign.py` through its own functions: the built-in simulator,
`swarmcover fly` over UDP covering with S1 alone, and the intruder (an extra simulator vehicle
whose ICAO address is no swarm's) flown by a plain pymavlink script at S1's top speed straight at
the covering vehicle nearest the area's middle once the swarm has settled. Judged from the
simulator's ground truth: first that the encounter was real (the intruder's line passed within
both radii of where its target was when the line started, so had the target stayed the discs
would have met), then that the planner kept the discs apart.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def load_campaign():
    spec = importlib.util.spec_from_file_location(
        "benchmarks_intruder_campaign", ROOT / "benchmarks" / "intruder_campaign.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


campaign = load_campaign()


@pytest.mark.long  # 80-90 s: with the long flights CI runs after the default suite
def test_head_on_intruder_at_full_speed_is_met_and_kept_clear(tmp_path: Path) -> None:
    # Low, at once, and a short line past the target: a run of the default suite's length.
    options = campaign.Options(altitude_m=5.0, start_delay_s=0.0, past_aim_m=10.0)
    row = campaign.fly_run(campaign.RunSpec(index=0, case="head_on", speed_fraction=1.0, seed=1), tmp_path, options)
    assert row["intruder_error"] is None, row
    assert row["trigger"] == "calm", row  # the line started on a settled swarm
    assert row["exit_code"] == 0, (tmp_path / "run000" / "fly.log").read_text()[-3000:]
    radius_sum_m = 4.0  # two discs of 2 m
    assert row["encounter_miss_m"] is not None and row["encounter_miss_m"] < radius_sum_m, row
    assert row["min_clearance_m"] is not None, row  # both airborne and level together at some point
    assert row["min_clearance_m"] >= 0.0, row
    assert row["contact_samples"] == 0, row
