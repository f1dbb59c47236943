"""`swarmcover bench`: time the planner stages against shapely and pyrvo.

Prints a table of medians and ratios (the `fast_step` rows also against `plan_step`, the `zones`
row the step with zones against the same vehicles' step without them, the `montecarlo` rows in
runs per minute) and, with `--json FILE`, writes the rows to FILE (a JSON
list, one object per row; keys documented in `bridge.apps.bench.BenchRow` and
`benchmarks/README.md`) and the machine facts, growth exponents and settings to the sidecar
`FILE` with the suffix `.meta.json`; `--markdown FILE` writes the table for the README.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import typer

from bridge.errors import ConfigError

if TYPE_CHECKING:
    from bridge.apps.bench import BenchConfig, BenchReport


def _csv(text: str, allowed: tuple[str, ...], option: str) -> tuple[str, ...]:
    items = tuple(item.strip() for item in text.split(",") if item.strip())
    bad = [item for item in items if item not in allowed]
    if bad or not items:
        raise ConfigError(option, f"expected a comma list of {', '.join(allowed)}, got {text!r}")
    return items


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def print_table(report: BenchReport, *, file: TextIO | None = None) -> None:
    """The report as a rich table (plain text when not on a terminal), then the exponents."""
    from rich.console import Console, JustifyMethod
    from rich.table import Table

    console = Console(file=file or sys.stdout, width=200)
    table = Table(title="swarmcover bench: medians (ours / baseline; ratio < 1: ours faster)")
    columns: tuple[tuple[str, JustifyMethod], ...] = (
        ("stage", "left"),
        ("scene", "left"),
        ("size", "right"),
        ("n", "right"),
        ("ours ms", "right"),
        ("us/veh", "right"),
        ("reps", "right"),
        ("baseline", "left"),
        ("base ms", "right"),
        ("base us/veh", "right"),
        ("ratio", "right"),
        ("do_step ms", "right"),
        ("ratio do_step", "right"),
        ("plan_step ms", "right"),
        ("ratio plan_step", "right"),
        ("runs/min", "right"),
        ("max |diff|", "right"),
        ("target", "left"),
        ("met", "left"),
    )
    for name, justify in columns:
        table.add_column(name, justify=justify)
    for row in report.rows:
        table.add_row(
            row.stage,
            row.scene,
            f"{row.swarms}x{row.vehicles_per_swarm}",
            str(row.vehicles),
            _fmt(row.median_ms, ".3f"),
            _fmt(row.per_vehicle_us, ".2f"),
            str(row.repeats),
            row.baseline or "-",
            _fmt(row.baseline_median_ms, ".3f"),
            _fmt(row.baseline_per_vehicle_us, ".2f"),
            _fmt(row.ratio, ".2f"),
            _fmt(row.baseline_do_step_ms, ".3f"),
            _fmt(row.ratio_do_step, ".2f"),
            _fmt(row.reference_median_ms, ".3f"),
            _fmt(row.ratio_reference, ".3f"),
            _fmt(row.runs_per_minute, ".0f"),
            _fmt(row.max_abs_diff, ".1e"),
            row.target or ("skipped" if (row.note or "").startswith("skipped") else ("note" if row.note else "")),
            "-" if row.target_met is None else ("yes" if row.target_met else "NO"),
        )
    console.print(table)
    for fit in report.exponents:
        console.print(
            f"growth exponent {fit['stage']} {fit['scene']} {fit['swarms']}xN, "
            f"N {fit['n_from']}..{fit['n_to']}: {fit['exponent']:.2f} ({fit['points']} points)"
        )
    for row in report.rows:
        if row.note:
            console.print(f"note {row.stage} {row.scene} {row.swarms}x{row.vehicles_per_swarm}: {row.note}")
    env = report.machine.get("env", {})
    console.print(
        f"machine: {report.machine.get('cpu_model')}, cpu_count {report.machine.get('cpu_count')}, "
        f"load {report.machine.get('load_average_1_5_15')}, numpy {report.machine.get('numpy')}, "
        f"OPENBLAS_CORETYPE {env.get('OPENBLAS_CORETYPE')}"
    )


def write_json(report: BenchReport, config: BenchConfig, path: Path) -> Path:
    """Rows to `path`, the rest to the `.meta.json` sidecar; returns the sidecar's path."""
    from dataclasses import asdict

    path.write_text(json.dumps(report.rows_as_dicts(), indent=1, allow_nan=False) + "\n")
    sidecar = path.with_suffix(".meta.json")
    meta = {
        "command": ["swarmcover", *sys.argv[1:]] if Path(sys.argv[0]).name == "swarmcover" else None,
        "config": asdict(config),
        "machine": report.machine,
        "exponents": list(report.exponents),
    }
    sidecar.write_text(json.dumps(meta, indent=1, allow_nan=False) + "\n")
    return sidecar


def register(app: typer.Typer) -> None:
    """Add `bench` to the CLI."""

    @app.command("bench")
    def bench(
        quick: bool = typer.Option(False, "--quick", help="Small sizes, few repeats (seconds)."),
        json_path: Path | None = typer.Option(None, "--json", help="Write the rows to this JSON file."),
        sizes: str | None = typer.Option(None, "--sizes", help="Comma list of SWARMSxVEHICLES, e.g. 2x4,10x100."),
        stages: str | None = typer.Option(
            None,
            "--stages",
            help="Stages to run (default: all; --quick: all but zones and montecarlo): "
            "tessellation,orca,step,fast_step,zones,montecarlo.",
        ),
        scenes: str = typer.Option("dense,sparse", "--scenes", help="Scenes to run."),
        seed: int = typer.Option(0, "--seed", help="Scene seed."),
        max_call_s: float | None = typer.Option(
            None, "--max-call-s", help="Skip a size whose predicted single call exceeds this (s)."
        ),
        budget_s: float | None = typer.Option(
            None, "--budget-s", help="Time for repeats of one measurement after the minimum (s)."
        ),
        markdown_path: Path | None = typer.Option(
            None, "--markdown", help="Also write the table as GitHub markdown to this file."
        ),
    ) -> None:
        """Time tessellation, ORCA and the whole step against shapely and pyrvo."""
        from dataclasses import replace

        from bridge.apps import bench as harness

        config = harness.BenchConfig.quick() if quick else harness.BenchConfig()
        changes: dict[str, Any] = {
            "scenes": _csv(scenes, harness.SCENE_KINDS, "--scenes"),
            "seed": seed,
        }
        if stages is not None:
            changes["stages"] = _csv(stages, harness.STAGES, "--stages")
        if sizes is not None:
            try:
                changes["sizes"] = harness.parse_sizes(sizes)
            except ValueError as exc:
                raise ConfigError("--sizes", str(exc)) from None
        for option, value in (("--max-call-s", max_call_s), ("--budget-s", budget_s)):
            if value is not None and not value > 0:
                raise ConfigError(option, f"must be positive, got {value}")
        if max_call_s is not None:
            changes["max_call_s"] = max_call_s
        if budget_s is not None:
            changes["budget_s"] = budget_s
        config = replace(config, **changes)

        report = harness.run_bench(config, progress=lambda line: typer.echo(line, err=True))
        print_table(report)
        if json_path is not None:
            sidecar = write_json(report, config, json_path)
            typer.echo(f"wrote {json_path} and {sidecar}")
        if markdown_path is not None:
            markdown_path.write_text(harness.format_markdown(report))
            typer.echo(f"wrote {markdown_path}")
