"""Offline commands: `validate`, `simulate` and `montecarlo` (no MAVLink, nothing flies).

Each command loads and resolves the mission first (`bridge.mission.load_and_resolve`), so every
schema and semantic problem stops it before anything runs, with exit status 2 and the field
named (the CLI maps `ConfigError` to status 2).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional

import typer

from bridge.errors import ConfigError
from bridge.mission import MissionPlan, checks, load_and_resolve
from bridge.mission.plan import ZonePlan

if TYPE_CHECKING:
    from planner.montecarlo import CampaignSetup

__all__ = ["register", "mission_metadata", "run_simulate", "run_montecarlo"]

MISSION_ARG = typer.Argument(..., help="Mission YAML file.", show_default=False)


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("swarmcover")
    except Exception:  # not installed (running from a source tree)
        return "unknown"


def _zone_shape(zone: ZonePlan) -> dict[str, Any]:
    """A zone's geometry for the summary: a circle's centre and radius, or a polygon's ring."""
    if zone.kind == "circle":
        centre_enu_m, radius_m = zone.circle_enu_m
        return {"center_enu_m": centre_enu_m.tolist(), "radius_m": radius_m}
    return {"vertices_enu_m": zone.ring_enu_m.tolist()}


def mission_metadata(plan: MissionPlan, mission_path: Path) -> dict[str, Any]:
    """What a summary records about the mission it ran."""
    return {
        "name": plan.name,
        "file": str(mission_path),
        "area_source": plan.area_source,
        "area_m2": plan.area.area_m2,
        "area_vertices_enu_m": plan.area.vertices_enu_m.tolist(),
        "origin": (
            None
            if plan.origin is None
            else {
                "lat_deg": plan.origin.lat_deg,
                "lon_deg": plan.origin.lon_deg,
                "alt_amsl_m": plan.origin.alt_amsl_m,
                "given": plan.origin_given,
            }
        ),
        "swarms": {
            s.name: {
                "vehicles": len(s.vehicles),
                "radius_m": s.params.radius_m,
                "max_speed_m_s": s.params.max_speed_m_s,
                "gain": s.params.gain,
                "safety_margin_m": s.params.safety_margin_m,
            }
            for s in plan.swarms
        },
        "swarmcover_version": _version(),
        "mission_files": plan.summary_record(),  # what the area file gave and what it left out
        **(
            {}
            if plan.free_space is None
            else {
                "free_space": {
                    "area_m2": plan.free_space.area_m2,
                    "outer_enu_m": plan.free_space.outer_enu_m.tolist(),
                    "zones": [
                        {"source": z.source, "kind": z.kind, "area_m2": z.area_m2, **_zone_shape(z)} for z in plan.zones
                    ],
                }
            }
        ),
    }


def _out_dir(out: Path) -> Path:
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{out} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", f"cannot create {out}: {exc.strerror or exc}") from None
    return out


def _fmt_m(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4f} m"


# ------------------------------------------------------------------------------ validate
def _validate_report(plan: MissionPlan, path: Path) -> str:
    n_vehicles = sum(len(s.vehicles) for s in plan.swarms)
    if plan.origin is None:
        origin = "none (local ENU mission)"
    else:
        o = plan.origin
        origin = (
            f"{o.lat_deg:.7f}, {o.lon_deg:.7f}, {o.alt_amsl_m:.1f} m AMSL"
            f" ({'given' if plan.origin_given else 'area centroid'})"
        )
    e0, n0, e1, n1 = plan.area.bounds
    hull = ""
    if plan.free_space is not None and checks.convexity_problems(plan.free_space.outer_enu_m):
        hull = "; the convex hull of a non-convex field, flown as its free space (below)"
    lines = [
        f"OK {path}: mission {plan.name!r}",
        f"  swarms: {len(plan.swarms)}, vehicles: {n_vehicles}",
        f"  area: {plan.area.area_m2:.2f} m^2, {plan.area.n_vertices} vertices, "
        f"{e1 - e0:.1f} m x {n1 - n0:.1f} m (from {plan.area_source}{hull})",
        f"  origin: {origin}",
        f"  control: dt {plan.dt_s:g} s, tau {plan.avoidance.tau_s:g} s, avoidance "
        f"{'on (' + plan.avoidance.mode + ')' if plan.avoidance.enabled else 'off'}, {plan.rate_hz:g} Hz",
    ]
    for s in plan.swarms:
        ids = s.system_ids
        lines.append(
            f"  {s.name}: {len(s.vehicles)} vehicles, r {s.params.radius_m:g} m, v_max "
            f"{s.params.max_speed_m_s:g} m/s, gain {s.params.gain:g}, alt {s.altitude_m:g} m, "
            f"system ids {min(ids)}-{max(ids)}, {s.urls[0]}{' ...' if len(s.urls) > 1 else ''}"
        )
    lines.extend(_zone_lines(plan))
    lines.extend(f"  {line}" for line in plan.summary_lines())
    return "\n".join(lines)


def _zone_lines(plan: MissionPlan) -> list[str]:
    """What `validate` says of the free space: its area and every zone it respects."""
    fs = plan.free_space
    if fs is None:
        return []
    outer = "non-convex" if checks.convexity_problems(fs.outer_enu_m) else "convex"
    lines = [
        f"  free space: {fs.area_m2:.2f} m^2, outer ring {outer} ({len(fs.outer_enu_m)} vertices), "
        f"{len(plan.zones)} no-fly zone(s) respected"
    ]
    starts = [(f"{v.swarm}-{v.index}", v.start_enu_m) for v in plan.vehicles]
    for z in plan.zones:
        name, dist = min(((n, z.distance_m(p)) for n, p in starts), key=lambda t: t[1])
        lines.append(f"  zone {z.source}: {z.kind}, {z.area_m2:.2f} m^2, {dist:.2f} m from the nearest start ({name})")
    return lines


# ------------------------------------------------------------------------------ simulate
def run_simulate(
    mission: Path, out: Path, *, no_avoidance: bool = False, max_steps: int | None = None
) -> dict[str, Any]:
    """Simulate a mission offline and write summary.json, trajectory.csv, trajectories.png."""
    from bridge.apps.outputs import write_json, write_trajectory_csv
    from bridge.apps.plots import plot_stages, plot_trajectories
    from planner.sim import simulate

    plan = load_and_resolve(mission)
    if max_steps is not None and max_steps < 0:
        raise ConfigError("--max-steps", f"must be >= 0, got {max_steps}")
    for line in plan.summary_lines():
        typer.echo(f"simulate: {line}", err=True)
    out = _out_dir(out)
    params = plan.avoidance if not no_avoidance else dataclasses.replace(plan.avoidance, enabled=False)
    steps = plan.max_steps if max_steps is None else max_steps
    result = simulate(
        plan.starts_enu_m,
        plan.swarm_params,
        plan.area,
        density=plan.density,
        params=params,
        max_steps=steps,
        free_space=plan.free_space,
    )
    summary = result.summary()
    if plan.free_space is not None:
        from planner.metrics import zone_clearance_m

        radii = [sw.radius_m for sw, starts in zip(plan.swarm_params, plan.starts_enu_m) for _ in starts]
        summary["min_zone_clearance_m"] = float(zone_clearance_m(result.positions_enu_m, radii, plan.free_space).min())
    if plan.frame is not None:
        # Where a flight of the same mission should end, for comparison with `demo`/`fly`.
        for swarm_summary in summary["swarms"].values():
            final = swarm_summary["final_positions_enu_m"]
            swarm_summary["final_positions_latlon_deg"] = plan.frame.enu_to_geodetic(final)[:, :2].tolist()
    summary["max_steps"] = steps
    summary["mission"] = mission_metadata(plan, mission)
    summary["files"] = {
        "trajectory_csv": "trajectory.csv",
        "trajectories_png": "trajectories.png",
        "stages_png": "stages.png",
    }
    write_trajectory_csv(out / "trajectory.csv", result)
    clearance = summary.get("min_clearance_m")
    subtitle = (
        f"{summary['steps']} steps of {plan.dt_s:g} s, "
        f"{'converged' if summary['converged'] else 'not converged'}, "
        f"min clearance {_fmt_m(clearance)}, collisions {summary['collisions']}, "
        f"avoidance {'on (' + params.mode + ')' if params.enabled else 'off'}"
    )
    if plan.free_space is not None:
        subtitle += (
            f"\n{len(plan.zones)} no-fly zone(s): zone violations {summary['zone_violations']}, "
            f"min zone clearance {_fmt_m(summary['min_zone_clearance_m'])}"
        )
    if plan.origin is not None:
        o = plan.origin
        subtitle += (
            f"\nmission ENU frame about {o.lat_deg:.6f}, {o.lon_deg:.6f}, {o.alt_amsl_m:g} m AMSL ({plan.area_source})"
        )
    plot_trajectories(result, out / "trajectories.png", title=plan.name, subtitle=subtitle)
    plot_stages(result, out / "stages.png", density=plan.density, title=f"{plan.name}: {subtitle}")
    write_json(out / "summary.json", summary)
    return summary


# ------------------------------------------------------------------------------ montecarlo
def _campaign_setup(plan: MissionPlan, *, max_steps: int, baseline: bool) -> CampaignSetup:
    from planner.montecarlo import CampaignSetup

    missing = [i for i, s in enumerate(plan.swarms) if s.start_region_enu_m is None]
    if missing:
        raise ConfigError(
            f"swarms[{missing[0]}].start_region_enu_m",
            "montecarlo draws starts in each swarm's start region; this swarm has none",
        )
    return CampaignSetup(
        swarms=plan.swarm_params,
        vehicle_counts=tuple(len(s.vehicles) for s in plan.swarms),
        start_regions_enu_m=tuple(r for r in (s.start_region_enu_m for s in plan.swarms) if r is not None),
        area=plan.area,
        density=plan.density,
        params=plan.avoidance,
        max_steps=max_steps,
        baseline=baseline,
        free_space=plan.free_space,
    )


def run_montecarlo(
    mission: Path,
    out: Path,
    *,
    runs: int,
    seed: int,
    workers: int = 1,
    scheduler: str | None = None,
    connect_timeout_s: float = 10.0,
    max_steps: int | None = None,
    baseline: bool = True,
    starts_figure: bool = True,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Run a Monte Carlo campaign of a mission; write summary.json and runs.csv (and starts.png).

    The runs execute serially (`workers` 1), on `workers` local processes, or on the Dask
    cluster at `scheduler` (``tcp://HOST:PORT``), with the same rows whatever the executor
    (`bridge.apps.campaign`). A malformed address stops the command with a `ConfigError` (exit 2);
    a scheduler that does not answer, or has no worker, within `connect_timeout_s` each with a
    `LinkTimeoutError` (exit 1); both before any run starts. `progress`: a bar on stderr
    (None: on a terminal only).
    """
    from bridge.apps.campaign import connect_scheduler, parse_scheduler_address, progress_bar, run_rows
    from bridge.apps.outputs import write_json, write_runs_csv
    from planner.montecarlo import starts_for_run, summarise_runs

    plan = load_and_resolve(mission)
    if runs < 1:
        raise ConfigError("--runs", f"must be >= 1, got {runs}")
    if seed < 0:
        raise ConfigError("--seed", f"must be >= 0, got {seed}")
    if workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {workers}")
    if max_steps is not None and max_steps < 0:
        raise ConfigError("--max-steps", f"must be >= 0, got {max_steps}")
    address = None
    if scheduler is not None:
        if workers != 1:
            raise ConfigError("--workers", "give --workers (local processes) or --scheduler (Dask), not both")
        if not connect_timeout_s > 0:
            raise ConfigError("--connect-timeout", f"must be > 0 s, got {connect_timeout_s}")
        address = parse_scheduler_address(scheduler)
    out = _out_dir(out)
    setup = _campaign_setup(plan, max_steps=plan.max_steps if max_steps is None else max_steps, baseline=baseline)
    try:
        # Draw run 0's starts before anything long: a region too small fails here, fast.
        starts_for_run(0, seed, setup)
    except ValueError as exc:
        raise ConfigError("start_region_enu_m", str(exc)) from None
    client = None if address is None else connect_scheduler(address, timeout_s=connect_timeout_s)
    update, close_bar = progress_bar(runs, enabled=progress)
    try:
        rows = run_rows(setup, runs=runs, seed=seed, workers=workers, client=client, progress=update)
    finally:
        close_bar()
        if client is not None:
            client.close()
    summary = summarise_runs(rows)
    summary["seed"] = seed
    summary["max_steps"] = setup.max_steps
    summary["mission"] = mission_metadata(plan, mission)
    summary["files"] = {"runs_csv": "runs.csv"}
    write_runs_csv(out / "runs.csv", rows)
    if starts_figure:
        from bridge.apps.plots import plot_monte_carlo_starts

        starts = [starts_for_run(r, seed, setup) for r in range(runs)]
        plot_monte_carlo_starts(
            plan.area,
            out / "starts.png",
            regions_enu_m=setup.start_regions_enu_m,
            starts_per_run=starts,
            names=[s.name for s in plan.swarms],
            title=f"{plan.name}: starts of {runs} runs (seed {seed})",
        )
        summary["files"]["starts_png"] = "starts.png"
    write_json(out / "summary.json", summary)
    return summary


# ------------------------------------------------------------------------------ registration
def register(app: typer.Typer) -> None:
    """Register `validate`, `simulate` and `montecarlo` on the swarmcover app."""

    @app.command("validate")
    def validate(mission: Path = MISSION_ARG) -> None:
        """Check a mission file (schema, geometry, coordinates, connections); exit 2 on errors."""
        plan = load_and_resolve(mission)
        typer.echo(_validate_report(plan, mission))

    @app.command("simulate")
    def simulate_cmd(
        mission: Path = MISSION_ARG,
        out: Path = typer.Option(..., "--out", help="Output directory (created if needed).", show_default=False),
        no_avoidance: bool = typer.Option(False, "--no-avoidance", help="Plain Lloyd coverage, no ORCA."),
        max_steps: Optional[int] = typer.Option(None, "--max-steps", help="Step limit (default: control.max_steps)."),
    ) -> None:
        """Simulate a mission offline: summary.json, trajectory.csv and trajectories.png in OUT."""
        summary = run_simulate(mission, out, no_avoidance=no_avoidance, max_steps=max_steps)
        typer.echo(
            f"{summary['mission']['name']}: {summary['steps']} steps, "
            f"{'converged' if summary['converged'] else 'not converged'}, "
            f"min clearance {_fmt_m(summary['min_clearance_m'])} (sampled "
            f"{_fmt_m(summary['min_clearance_sampled_m'])}), collisions {summary['collisions']}, "
            f"boundary violations {summary['boundary_violations']}, "
            f"infeasible steps {summary['infeasible_steps']} -> {out}"
        )

    @app.command("montecarlo")
    def montecarlo_cmd(
        mission: Path = MISSION_ARG,
        runs: int = typer.Option(100, "--runs", help="Number of runs."),
        seed: int = typer.Option(0, "--seed", help="Campaign seed (same seed, same runs)."),
        out: Path = typer.Option(..., "--out", help="Output directory (created if needed).", show_default=False),
        workers: int = typer.Option(1, "--workers", help="Local worker processes."),
        scheduler: Optional[str] = typer.Option(
            None,
            "--scheduler",
            metavar="tcp://HOST:PORT",
            help="Run on this Dask distributed scheduler's workers instead (same results as serial).",
        ),
        connect_timeout: float = typer.Option(
            10.0, "--connect-timeout", help="Seconds to wait for the scheduler, then for a worker (exit 1 after)."
        ),
        max_steps: Optional[int] = typer.Option(
            None, "--max-steps", help="Step limit per run (default: control.max_steps)."
        ),
        baseline: bool = typer.Option(
            True,
            "--baseline/--no-baseline",
            help="Also fly each run's starts without avoidance, for the cost increase.",
        ),
    ) -> None:
        """Monte Carlo campaign: random starts in each swarm's start region; summary.json and runs.csv in OUT."""
        summary = run_montecarlo(
            mission,
            out,
            runs=runs,
            seed=seed,
            workers=workers,
            scheduler=scheduler,
            connect_timeout_s=connect_timeout,
            max_steps=max_steps,
            baseline=baseline,
        )
        inc = summary.get("mean_cost_increase")
        typer.echo(
            f"{summary['mission']['name']}: {summary['runs']} runs (seed {seed}), "
            f"{summary['runs_with_collision']} with a collision, min clearance "
            f"{_fmt_m(summary['min_clearance_m'])}, {summary['converged_runs']} converged, "
            f"mean steps {summary['mean_steps']:.1f}"
            + (f", mean cost increase {inc:+.2%}" if inc is not None else "")
            + f" -> {out}"
        )
