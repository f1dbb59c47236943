"""The fault campaign's cases: what each scenario sets on the simulator and the planners
(`FaultCase`), what one run measured (`CaseResult`), the shipped cases (`fault_cases`) and the
mission each is flown from (`mission_for_case`). `bridge.apps.faults` flies them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from bridge.apps.resources import configs_dir

CONFIGS = configs_dir()
#: Where the paper-scale mission (ENU only) is placed to fly (the simulator needs a home).
PAPER_ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_amsl_m": 488.0}


@dataclass(frozen=True)
class FaultCase:
    """One fault scenario of the campaign."""

    name: str
    description: str
    source: str = "paper_example2_geo.yaml"
    """Shipped mission under `configs/` it starts from."""
    all_faults: tuple[tuple[str, Any], ...] = ()
    """Simulator fault knobs for every vehicle from the start."""
    vehicle_faults: tuple[tuple[int, tuple[tuple[str, Any], ...]], ...] = ()
    """Per global vehicle index, knobs from the start (e.g. ``refuse_arm``)."""
    timed_fault: tuple[tuple[str, float], ...] = ()
    """Knobs set on `fault_vehicle` at run time, as offsets (s) from `fault_delay_s` after it entered OFFBOARD."""
    fault_vehicle: int | None = None
    """Global index of the vehicle the fault hits (timings are measured on it)."""
    fault_delay_s: float = 4.0
    """Seconds after the faulty vehicle (or the killed swarm) entered OFFBOARD."""
    kill_swarm: str | None = None
    """Swarm whose planner process is SIGKILLed `fault_delay_s` into OFFBOARD, then restarted."""
    failsafe: tuple[tuple[str, str], ...] = ()
    auto_margin: tuple[tuple[str, float], ...] = ()
    """`swarms[i].auto_margin` for every swarm (empty: none)."""
    expect_exit: tuple[tuple[str, int], ...] = ()
    """Exit status of a swarm's planner process when not 0 (1: its mission stopped)."""
    quick: bool = False
    """Part of the quick campaign (`--quick`)."""


@dataclass(frozen=True)
class CaseResult:
    """What one run of a case measured (JSON-ready through `dataclasses.asdict`)."""

    case: str
    seed: int
    ok: bool
    problems: tuple[str, ...]
    min_clearance_m: float | None
    """True minimum disc clearance over all pairs while any vehicle was airborne, m."""
    contacts: int
    """Monitor samples with a pair's clearance below 0."""
    stale_detect_s: float | None
    """Fault -> the bridge's stale event for the faulty vehicle, s."""
    hold_after_s: float | None
    """Fault (cut, kill) -> the vehicle(s) in HOLD, s (largest over the vehicles concerned)."""
    max_offboard_without_setpoint_s: float
    offboard_failsafes: int
    """PX4 offboard-loss failsafes the simulator counted (expected only where control was lost)."""
    planner_errors: int
    exit_statuses: dict[str, int | None]
    converged: dict[str, bool]
    lost: tuple[str, ...]
    """Vehicles not landed and disarmed at the end, or left out of the mission."""
    rejoined: tuple[str, ...]
    rearmed_after_takeover: bool | None
    """Kill case: whether any vehicle of the killed swarm was disarmed/re-armed across the restart."""
    margin_max_m: dict[str, float | None]
    wall_s: float


# --- the cases ------------------------------------------------------------------------------
_MODE_REFUSAL = (("refuse_modes_after_s", 0.0), ("link_cut_at_s", 0.0), ("link_cut_for_s", 2.0))
"""From the fault on, every mode command is DENIED; the link's 2 s dropout makes the vehicle stale
(PX4's offboard-loss rule holds it, a failsafe and not a mode command), so when it is fresh again
the bridge must ask for OFFBOARD: the one mode command it sends that matters mid-mission."""


def fault_cases() -> tuple[FaultCase, ...]:
    """Every case of the campaign, in table order."""
    lossy = (("loss_in", 0.2), ("loss_out", 0.2), ("latency_s", 0.1))
    return (
        FaultCase(
            "loss20_latency100",
            "20% loss both ways + 100 ms latency, every link",
            all_faults=lossy,
            auto_margin=(("k_sigma", 3.0), ("latency_s", 0.1), ("max_m", 1.5)),
            quick=True,
        ),
        FaultCase(
            "noise_paper",
            "position noise 2% of radius (4 mm), paper-scale Example 2",
            source="paper_example2.yaml",
            all_faults=(("pos_noise_m", 0.004),),
            auto_margin=(("k_sigma", 3.0), ("pos_noise_m", 0.004), ("max_m", 0.1)),
        ),
        FaultCase(
            "noise_field",
            "position noise 0.5 m, field-scale Example 2",
            all_faults=(("pos_noise_m", 0.5),),
            auto_margin=(("k_sigma", 3.0), ("pos_noise_m", 0.5), ("max_m", 2.5)),
        ),
        FaultCase(
            "link_cut",
            "S1-0's link cut for good mid-mission",
            fault_vehicle=0,
            timed_fault=(("link_cut_at_s", 0.0),),
            quick=True,
        ),
        FaultCase(
            "silent",
            "S2-1 stops sending altogether mid-mission (still listens)",
            fault_vehicle=5,
            timed_fault=(("silent_at_s", 0.0),),
        ),
        FaultCase(
            "dropout_rejoin",
            "S1-2's link drops for 4 s, then comes back",
            fault_vehicle=2,
            timed_fault=(("link_cut_at_s", 0.0), ("link_cut_for_s", 4.0)),
        ),
        FaultCase(
            "reboot",
            "S2-2's autopilot reboots in the air (back disarmed after 2 s)",
            fault_vehicle=6,
            timed_fault=(("reboot_at_s", 0.0),),
        ),
        FaultCase("planner_kill", "S1's planner process SIGKILLed, then restarted", kill_swarm="S1"),
        FaultCase(
            "refuse_continue",
            "S1-1 refuses to arm, failsafe on_command_refused: continue",
            vehicle_faults=((1, (("refuse_arm", True),)),),
            failsafe=(("on_command_refused", "continue"),),
        ),
        FaultCase(
            "refuse_hold_all",
            "S1-1 refuses to arm, failsafe on_command_refused: hold_all",
            vehicle_faults=((1, (("refuse_arm", True),)),),
            expect_exit=(("S1", 1),),
        ),
        FaultCase(
            "refuse_mode_continue",
            "S1-2 refuses mode commands mid-mission, then its link drops "
            "for 2 s: the rejoin's OFFBOARD is DENIED; on_command_refused: continue",
            fault_vehicle=2,
            timed_fault=_MODE_REFUSAL,
            failsafe=(("on_command_refused", "continue"),),
        ),
        FaultCase(
            "refuse_mode_hold_all",
            "S1-2 refuses mode commands mid-mission, then its link drops "
            "for 2 s: the rejoin's OFFBOARD is DENIED; on_command_refused: hold_all",
            fault_vehicle=2,
            timed_fault=_MODE_REFUSAL,
            expect_exit=(("S1", 1),),
        ),
    )


def mission_for_case(case: FaultCase, directory: Path, base_port: int, *, altitude_m: float = 5.0) -> Path:
    """Write the case's mission YAML (every vehicle on 127.0.0.1:base_port+i) into `directory`."""
    data = yaml.safe_load((CONFIGS / case.source).read_text(encoding="utf-8"))
    data.setdefault("origin", dict(PAPER_ORIGIN))
    i = 0
    per_vehicle = dict(case.vehicle_faults)
    for swarm in data["swarms"]:
        swarm["altitude_m"] = altitude_m
        if case.auto_margin:
            swarm["auto_margin"] = dict(case.auto_margin)
        for vehicle in swarm["vehicles"]:
            vehicle["url"] = f"udpin:127.0.0.1:{base_port + i}"
            knobs = dict(case.all_faults)
            knobs.update(dict(per_vehicle.get(i, ())))
            if knobs:
                vehicle["faults"] = knobs
            i += 1
    if case.failsafe:
        data["failsafe"] = dict(case.failsafe)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "mission.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path
