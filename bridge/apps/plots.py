"""Figures of the offline commands, drawn with matplotlib's Agg canvas (no display needed).

`plot_trajectories` draws what the paper's Figures 2 and 4 show: the area, each swarm's final
Voronoi cells, every vehicle's trajectory, its start and end, and its disc to scale, one
colour per swarm. `plot_stages` draws the paper's three panels (the start, after 50
iterations, the end) with each swarm's Voronoi cells at that instant.
`plot_monte_carlo_starts` draws the paper's Figure 3: the start regions and every run's starts.

`plot_tracks` is the array-level entry behind them, for trajectories that do not come from
the offline simulator (a flight's ground truth, for example).

Figures are built on `matplotlib.figure.Figure` with an explicit Agg canvas, so nothing here
touches pyplot's global state or the process-wide backend.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon
from numpy.typing import NDArray

from bridge.web.scene import colour_of

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from planner.area import ConvexArea
    from planner.density import Density
    from planner.freespace import FreeSpace
    from planner.sim import SimResult

__all__ = [
    "SwarmTracks",
    "swarm_colour",
    "plot_tracks",
    "plot_trajectories",
    "plot_stages",
    "plot_monte_carlo_starts",
]

DPI = 150


def swarm_colour(index: int) -> str:
    """The colour of swarm `index`: the live web view's (Okabe-Ito, `bridge.web.scene`), so a swarm
    has one colour on the page and in the PNGs an operator compares it with."""
    return colour_of(index)


@dataclass(frozen=True)
class SwarmTracks:
    """One swarm's trajectories, for drawing."""

    name: str
    radius_m: float
    """Vehicle disc radius, metres (drawn to scale)."""
    positions_enu_m: NDArray[np.float64]
    """`(instants, n_vehicles, 2)` positions, mission ENU metres."""
    cells_enu_m: tuple[NDArray[np.float64], ...] = ()
    """The swarm's Voronoi cells to draw, `(k_i, 2)` each (may be empty)."""


def _figure(area: ConvexArea, panels: int) -> tuple[Figure, list[Axes]]:
    e0, n0, e1, n1 = area.bounds
    width, height = max(e1 - e0, 1e-9), max(n1 - n0, 1e-9)
    aspect = height / width
    if panels == 1:
        size = (7.5, float(np.clip(7.0 * aspect, 3.5, 10.0)) + 0.6)
    else:
        # Equal-aspect panels share the width with the legend: about 4 inches each.
        size = (4.6 * panels + 0.5, float(np.clip(4.0 * aspect, 2.5, 8.0)) + 0.9)
    fig = Figure(figsize=size, dpi=DPI, layout="constrained" if panels > 1 else None)
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, panels, k + 1) for k in range(panels)]
    pad = 0.04 * max(width, height)
    for ax in axes:
        ax.set_xlim(e0 - pad, e1 + pad)
        ax.set_ylim(n0 - pad, n1 + pad)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.grid(True, linewidth=0.4, alpha=0.4)
        ax.add_patch(Polygon(area.vertices_enu_m, closed=True, facecolor="0.96", edgecolor="none", zorder=0))
        # The outline goes above the cells, whose outer edges run along it.
        ax.add_patch(
            Polygon(area.vertices_enu_m, closed=True, fill=False, edgecolor="black", linewidth=1.4, zorder=1.5)
        )
    return fig, axes


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=DPI, bbox_inches="tight")
    return path


def _draw_swarm(ax: Axes, swarm: SwarmTracks, colour: str, *, upto: int) -> None:
    """Cells, trajectories up to instant `upto`, start discs (dashed) and current discs (filled)."""
    for cell in swarm.cells_enu_m:
        if len(cell) >= 3:
            ax.add_patch(
                Polygon(
                    cell,
                    closed=True,
                    fill=False,
                    edgecolor=colour,
                    linewidth=0.9,
                    linestyle=(0, (4, 3)),
                    alpha=0.8,
                    zorder=1,
                )
            )
    pos = swarm.positions_enu_m[: upto + 1]
    for i in range(pos.shape[1]):
        track = pos[:, i, :]
        ax.plot(track[:, 0], track[:, 1], color=colour, linewidth=1.0, alpha=0.85, zorder=2)
        ax.add_patch(
            Circle(
                track[0], swarm.radius_m, fill=False, edgecolor=colour, linewidth=0.9, linestyle=(0, (2, 1.5)), zorder=3
            )
        )
        ax.add_patch(
            Circle(track[-1], swarm.radius_m, facecolor=colour, edgecolor="black", linewidth=0.6, alpha=0.55, zorder=4)
        )
    ax.plot(
        pos[0, :, 0],
        pos[0, :, 1],
        linestyle="none",
        marker="o",
        markersize=3,
        markerfacecolor="white",
        markeredgecolor=colour,
        zorder=5,
    )
    ax.plot(
        pos[-1, :, 0],
        pos[-1, :, 1],
        linestyle="none",
        marker="x",
        markersize=4,
        color="black",
        markeredgewidth=0.9,
        zorder=6,
    )


def _draw_free_space(ax: Axes, free_space: FreeSpace) -> None:
    """Zones hatched red, the hull outside a non-convex outer ring hatched grey (not in F), F's
    outer ring outlined; above the cells, which are cut from the hull."""
    import shapely

    outside = shapely.Polygon(free_space.hull_area.vertices_enu_m).difference(shapely.Polygon(free_space.outer_enu_m))
    for piece in shapely.get_parts(outside):
        if piece.area > 1e-9:
            ax.add_patch(
                Polygon(
                    np.asarray(piece.exterior.coords),
                    closed=True,
                    facecolor="white",
                    edgecolor="0.45",
                    hatch="//",
                    linewidth=0.0,
                    zorder=1.6,
                )
            )
    for ring in free_space.holes_enu_m:
        ax.add_patch(
            Polygon(
                ring, closed=True, facecolor="mistyrose", edgecolor="firebrick", hatch="xx", linewidth=1.2, zorder=1.6
            )
        )
    ax.add_patch(Polygon(free_space.outer_enu_m, closed=True, fill=False, edgecolor="black", linewidth=1.6, zorder=1.7))


def _legend(
    ax: Axes,
    swarms: Sequence[SwarmTracks],
    *,
    end_label: str = "end (filled disc)",
    cell_label: str = "final Voronoi cell",
    zones: bool = False,
) -> None:
    handles: list[object] = [
        Line2D(
            [],
            [],
            color=swarm_colour(s),
            linewidth=1.6,
            label=f"{sw.name} ({sw.positions_enu_m.shape[1]} x r = {sw.radius_m:g} m)",
        )
        for s, sw in enumerate(swarms)
    ]
    handles += [
        Line2D(
            [],
            [],
            linestyle="none",
            marker="o",
            markerfacecolor="white",
            markeredgecolor="0.3",
            markersize=6,
            label="start (dashed disc)",
        ),
        Line2D([], [], linestyle="none", marker="x", color="black", markersize=6, label=end_label),
        Patch(facecolor="none", edgecolor="0.3", linestyle=(0, (4, 3)), label=cell_label),
    ]
    if zones:
        handles.append(Patch(facecolor="mistyrose", edgecolor="firebrick", hatch="xx", label="no-fly zone"))
    ax.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False, borderaxespad=0.0
    )


def plot_tracks(
    area: ConvexArea,
    path: str | Path,
    *,
    swarms: Sequence[SwarmTracks],
    title: str | None = None,
    subtitle: str | None = None,
    free_space: FreeSpace | None = None,
) -> Path:
    """Draw the area, cells, trajectories, start and end discs of every swarm into a PNG; with
    `free_space`, its zones hatched and its (possibly non-convex) outer ring."""
    fig, (ax,) = _figure(area, 1)
    if free_space is not None:
        _draw_free_space(ax, free_space)
    for s, swarm in enumerate(swarms):
        _draw_swarm(ax, swarm, swarm_colour(s), upto=swarm.positions_enu_m.shape[0] - 1)
    _legend(ax, swarms, zones=free_space is not None and bool(free_space.holes_enu_m))
    if title:
        ax.set_title(title if not subtitle else f"{title}\n{subtitle}", fontsize=10)
    return _save(fig, path)


def _result_tracks(result: SimResult, cells: Sequence[Sequence[NDArray[np.float64]]]) -> list[SwarmTracks]:
    return [
        SwarmTracks(
            name=swarm.name,
            radius_m=swarm.radius_m,
            positions_enu_m=result.positions_enu_m[:, result.swarm_of == s, :],
            cells_enu_m=tuple(cells[s]),
        )
        for s, swarm in enumerate(result.swarms)
    ]


def plot_trajectories(
    result: SimResult,
    path: str | Path,
    *,
    title: str | None = None,
    subtitle: str | None = None,
) -> Path:
    """Draw a simulated run (area, final Voronoi cells, trajectories, starts, ends, discs) into a PNG."""
    cells = [t.cells for t in result.final_tessellations]
    return plot_tracks(
        result.area,
        path,
        swarms=_result_tracks(result, cells),
        title=title,
        subtitle=subtitle,
        free_space=result.free_space,
    )


def plot_stages(
    result: SimResult,
    path: str | Path,
    *,
    density: Density,
    middle_step: int = 50,
    title: str | None = None,
) -> Path:
    """The paper's three panels: the start, after `middle_step` iterations, and the end.

    Each panel shows the trajectories flown so far and every swarm's Voronoi cells at that instant.
    """
    from planner.voronoi import tessellate

    last = result.steps
    instants = [0, min(middle_step, last), last]
    labels = ["start", f"after {instants[1]} steps", f"end ({last} steps)"]
    fig, axes = _figure(result.area, 3)
    for panel, (ax, k, label) in enumerate(zip(axes, instants, labels)):
        if result.free_space is not None:
            _draw_free_space(ax, result.free_space)
        cells = [
            tessellate(result.positions_enu_m[k, result.swarm_of == s, :], result.area, density).cells
            for s in range(len(result.swarms))
        ]
        for s, swarm in enumerate(_result_tracks(result, cells)):
            _draw_swarm(ax, swarm, swarm_colour(s), upto=k)
        ax.set_title(f"({'abc'[panel]}) {label}", fontsize=9)
    _legend(
        axes[-1],
        _result_tracks(result, [() for _ in result.swarms]),
        end_label="position (filled disc)",
        cell_label="Voronoi cell at that instant",
    )
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_monte_carlo_starts(
    area: ConvexArea,
    path: str | Path,
    *,
    regions_enu_m: Sequence[NDArray[np.float64]],
    starts_per_run: Sequence[Sequence[NDArray[np.float64]]],
    names: Sequence[str],
    title: str | None = None,
) -> Path:
    """Draw the start regions and every run's starts (one (n_s, 2) array per swarm per run)."""
    fig, (ax,) = _figure(area, 1)
    handles: list[object] = []
    for s, name in enumerate(names):
        colour = swarm_colour(s)
        ax.add_patch(
            Polygon(
                regions_enu_m[s], closed=True, facecolor=colour, alpha=0.12, edgecolor=colour, linewidth=1.2, zorder=1
            )
        )
        pts = [run[s] for run in starts_per_run if len(run) > s]
        if pts:
            allp = np.concatenate(pts)
            ax.plot(
                allp[:, 0], allp[:, 1], linestyle="none", marker=".", markersize=2.5, color=colour, alpha=0.6, zorder=2
            )
        handles.append(Patch(facecolor=colour, alpha=0.35, edgecolor=colour, label=f"{name} start region"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    return _save(fig, path)
