"""`swarmcover faults [--quick] --out DIR`: the fault campaign through the simulator.

Flies each fault case of `bridge.apps.faults` (loss and latency, position noise at paper and field
scale, a link cut, a silent vehicle, a dropout and rejoin, a reboot, a killed planner, a refused
arm under both failsafe policies) and prints the summary table (also `DIR/campaign.md`, with
every figure in `DIR/campaign.json`). Exit 1 when any case broke a stated bound.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from bridge.apps.commands.options import AUTOPILOT_KINDS_HELP, ArduPilotPathOption, Px4PathOption, autopilot_option


def register(app: typer.Typer) -> None:
    """Add `faults` to the CLI."""

    @app.command("faults")
    def faults(
        out: Path = typer.Option(Path("out/faults"), "--out", help="Output directory."),
        quick: bool = typer.Option(False, "--quick", help="Only the quick cases (loss + latency, link cut)."),
        runs: int = typer.Option(1, "--runs", min=1, help="Runs per case (seeds 0..runs-1)."),
        case: Optional[list[str]] = typer.Option(None, "--case", help="Fly only this case (repeatable)."),
        base_port: int = typer.Option(15400, "--base-port", help="First UDP port on 127.0.0.1 for the vehicles."),
        autopilot: Annotated[
            str,
            autopilot_option(
                f"{AUTOPILOT_KINDS_HELP}; on the real ones the cases are link_cut, planner_kill, refused_arm."
            ),
        ] = "builtin",
        px4: Px4PathOption = None,
        ardupilot: ArduPilotPathOption = None,
    ) -> None:
        """Fly the fault campaign (built-in simulator, real PX4 or real ArduCopter) and print its summary table."""
        if autopilot != "builtin":
            _autopilot_campaign(
                out, autopilot=autopilot, cases=tuple(case or ()), px4_path=px4, ardupilot_path=ardupilot
            )
            return
        from bridge.apps.faults import run_campaign, summary_table

        results = run_campaign(out, quick=quick, runs=runs, only=tuple(case or ()), base_port=base_port)
        print(summary_table(results))
        bad = [r for r in results if not r.ok]
        for r in bad:
            print(f"{r.case} (seed {r.seed}): {'; '.join(r.problems)}", file=sys.stderr)
        print(
            f"faults: {len(results) - len(bad)}/{len(results)} runs within every bound; see {out}/campaign.json",
            file=sys.stderr,
        )
        if bad:
            raise typer.Exit(1)


def _autopilot_campaign(
    out: Path, *, autopilot: str, cases: tuple[str, ...], px4_path: str | None, ardupilot_path: str | None
) -> None:
    from bridge.apps.autopilot_faults import AUTOPILOTS, CASES, run_campaign_on, summary_table
    from bridge.errors import ConfigError

    if autopilot not in AUTOPILOTS:
        raise ConfigError("--autopilot", f"faults fly on builtin, px4 or ardupilot, not {autopilot!r}")
    for name in cases:
        if name not in CASES:
            raise ConfigError("--case", f"unknown case {name!r} on {autopilot}; known: {', '.join(CASES)}")
    if autopilot == "px4":
        from bridge.backends.px4 import find_px4

        find_px4(px4_path)  # exit 2 naming --px4 before anything starts
    else:
        from bridge.backends.ardupilot import find_ardupilot

        find_ardupilot(ardupilot_path)  # exit 2 naming --ardupilot before anything starts
    results = run_campaign_on(out, cases=cases, autopilot=autopilot, px4_path=px4_path, ardupilot_path=ardupilot_path)
    table = summary_table(results)
    out.mkdir(parents=True, exist_ok=True)
    (out / "campaign.md").write_text(table + "\n", encoding="utf-8")
    print(table)
    bad = [r for r in results if not r.ok]
    label = "PX4" if autopilot == "px4" else "ArduCopter"
    print(
        f"faults on {label}: {len(results) - len(bad)}/{len(results)} cases within every bound; see {out}",
        file=sys.stderr,
    )
    if bad:
        raise typer.Exit(1)
