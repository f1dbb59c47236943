"""The benchmark report as a GitHub markdown table, then the growth exponents and notes (the
README's table)."""

from __future__ import annotations

from bridge.apps.bench.rows import BenchReport, BenchRow


def _md(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _diff(row: BenchRow) -> str:
    text = _md(row.max_abs_diff, ".1e")
    if row.infeasible_vehicles and row.max_abs_diff_feasible is not None:
        text += f" ({row.max_abs_diff_feasible:.1e} on feasible; {row.infeasible_vehicles} infeasible)"
    return text


def format_markdown(report: BenchReport) -> str:
    """The report as a GitHub markdown table, then the growth exponents and notes (README)."""
    lines = [
        "| stage | scene | size | n | ours ms | us/veh | reps | baseline | base ms | base us/veh "
        "| ratio | do_step ms | ratio do_step | plan_step ms | ratio plan_step | runs/min "
        "| max abs diff | target | met |",
        "|---|---|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in report.rows:
        met = "-" if r.target_met is None else ("yes" if r.target_met else "**no**")
        lines.append(
            f"| {r.stage} | {r.scene} | {r.swarms}x{r.vehicles_per_swarm} | {r.vehicles} "
            f"| {_md(r.median_ms, '.3f')} | {_md(r.per_vehicle_us, '.2f')} | {r.repeats} "
            f"| {r.baseline or '-'} | {_md(r.baseline_median_ms, '.3f')} "
            f"| {_md(r.baseline_per_vehicle_us, '.2f')} | {_md(r.ratio, '.2f')} "
            f"| {_md(r.baseline_do_step_ms, '.3f')} | {_md(r.ratio_do_step, '.2f')} "
            f"| {_md(r.reference_median_ms, '.3f')} | {_md(r.ratio_reference, '.3f')} "
            f"| {_md(r.runs_per_minute, '.0f')} | {_diff(r)} | {r.target or ('skipped' if (r.note or '').startswith('skipped') else '')} | {met} |"
        )
    lines.append("")
    for fit in report.exponents:
        lines.append(
            f"- growth exponent, {fit['stage']} {fit['scene']} {fit['swarms']}xN, "
            f"N {fit['n_from']}..{fit['n_to']}: **{fit['exponent']:.2f}** ({fit['points']} points)"
        )
    for r in report.rows:
        if r.note:
            lines.append(f"- {r.stage} {r.scene} {r.swarms}x{r.vehicles_per_swarm}: {r.note}")
    m = report.machine
    lines.append(
        f"- machine: {m.get('cpu_model')}, cpu_count {m.get('cpu_count')}, load average (1, 5, 15 "
        f"min) at start {m.get('load_average_1_5_15')}, at end {m.get('load_average_1_5_15_end')}, Python {m.get('python')}, numpy {m.get('numpy')}, "
        f"shapely {m.get('shapely')} (GEOS {m.get('geos')}), pyrvo {m.get('pyrvo')}, "
        f"OPENBLAS_CORETYPE={m.get('env', {}).get('OPENBLAS_CORETYPE')}, commit {m.get('git_commit')}, "
        f"{m.get('utc')}"
    )
    return "\n".join(lines) + "\n"
