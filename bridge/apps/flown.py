"""A flight's ground truth as `simulate`'s summary: the truth CSV read into arrays, the window
in which the planners commanded, its figures (clearance, boundary, convergence; contacts that
count height), the agreement with the offline `simulate` of the same mission, and the tlogs
read back. The demo (`bridge.apps.demo`), the fault campaigns, the tests and the benchmarks
score flights with it.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bridge.errors import SwarmcoverError

if TYPE_CHECKING:
    from bridge.mission import MissionPlan
    from planner.sim import SimResult

#: Ground-truth speed below which a vehicle counts as settled (telemetry-driven flight never
#: reaches the offline simulator's 1 mm/s; the controller's own criterion is 5 cm/s).
FLIGHT_SETTLE_SPEED_M_S = 0.05
FLIGHT_SETTLE_WINDOW_STEPS = 10


# --- ground truth -> the simulate summary ---------------------------------------------------
def read_ground_truth(path: Path, plan: MissionPlan) -> dict[str, Any]:
    """The simulator's truth CSV as arrays in the mission frame, vehicles in mission order.

    Returns ``time_s (k,)``, ``pos_enu_m (k, n, 3)``, ``vel_enu_m_s (k, n, 3)``, ``mode (k, n)``,
    ``armed (k, n)``; only instants where every vehicle has a sample are kept.
    """
    order = {v.system_id: i for i, v in enumerate(plan.vehicles)}
    n = len(order)
    rows: dict[str, dict[int, dict[str, str]]] = {}
    with path.open(newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            sid = int(row["system_id"])
            if sid in order:
                rows.setdefault(row["time_s"], {})[order[sid]] = row
    times = sorted((t for t, r in rows.items() if len(r) == n), key=float)
    if not times:
        raise SwarmcoverError(f"no complete ground-truth instant in {path}")
    lat = np.array([[float(rows[t][i]["lat_deg"]) for i in range(n)] for t in times])
    lon = np.array([[float(rows[t][i]["lon_deg"]) for i in range(n)] for t in times])
    alt = np.array([[float(rows[t][i]["alt_amsl_m"]) for i in range(n)] for t in times])
    vel_ned = np.array(
        [[[float(rows[t][i][k]) for k in ("vn_m_s", "ve_m_s", "vd_m_s")] for i in range(n)] for t in times]
    )
    pos = plan.require_frame("read its ground truth").geodetic_to_enu(lat, lon, alt)
    return {
        "time_s": np.array([float(t) for t in times]),
        "pos_enu_m": pos,
        "vel_enu_m_s": np.stack([vel_ned[..., 1], vel_ned[..., 0], -vel_ned[..., 2]], axis=-1),
        "latlon_alt": np.stack([lat, lon, alt], axis=-1),
        "mode": np.array([[rows[t][i]["mode"] for i in range(n)] for t in times], dtype=object),
        "armed": np.array([[rows[t][i]["armed"] == "1" for i in range(n)] for t in times]),
    }


#: Modes in which a vehicle follows the planner's setpoints, as the truth CSVs name them: PX4's
#: OFFBOARD, ArduCopter's GUIDED.
PLANNER_MODES = ("OFFBOARD", "GUIDED")


def offboard_window(truth: dict[str, Any]) -> slice:
    """Instants from the first to the last one with any vehicle in OFFBOARD or GUIDED (the planner's part)."""
    offboard = np.isin(truth["mode"], PLANNER_MODES).any(axis=1)
    idx = np.flatnonzero(offboard)
    if idx.size == 0:
        return slice(0, 0)
    return slice(int(idx[0]), int(idx[-1]) + 1)


def truth_result(plan: MissionPlan, truth: dict[str, Any], window: slice, *, converged: bool) -> SimResult:
    """A `planner.sim.SimResult` built from ground truth, so its `summary()` gives simulate's keys."""
    from planner.freecells import FreeTessellation, coverage_cost_free, tessellate_free_many
    from planner.metrics import settle_step
    from planner.sim import SimResult
    from planner.voronoi import Tessellation, coverage_cost, tessellate

    pos = truth["pos_enu_m"][window][..., :2]
    vel = truth["vel_enu_m_s"][window][..., :2]
    if pos.shape[0] < 2:
        raise SwarmcoverError("the ground truth holds no planner-controlled flight (no OFFBOARD samples)")
    times = truth["time_s"][window]
    dt_s = float(np.median(np.diff(times)))
    counts = [len(s.vehicles) for s in plan.swarms]
    swarm_of = np.repeat(np.arange(len(counts)), counts)
    vehicle_of = np.concatenate([np.arange(c) for c in counts])
    final = pos[-1]
    finals = [final[swarm_of == s] for s in range(len(counts))]
    tess: tuple[Tessellation | FreeTessellation, ...]
    if plan.free_space is None:
        convex_tess = tuple(tessellate(f, plan.area, plan.density) for f in finals)
        cost = np.array([[coverage_cost(finals[s], convex_tess[s], plan.density) for s in range(len(counts))]])
        tess = convex_tess
    else:  # cells and cost over F, as simulate's
        free_tess = tessellate_free_many(finals, plan.area, plan.free_space, plan.density)
        cost = np.array([[coverage_cost_free(t) for t in free_tess]])
        tess = free_tess
    settled = settle_step(vel[1:], speed_threshold_m_s=FLIGHT_SETTLE_SPEED_M_S, window_steps=FLIGHT_SETTLE_WINDOW_STEPS)
    steps = pos.shape[0] - 1
    none = np.zeros((steps, pos.shape[1]), dtype=bool)
    import dataclasses

    return SimResult(
        swarms=plan.swarm_params,
        area=plan.area,
        params=dataclasses.replace(plan.avoidance, dt_s=dt_s),
        swarm_of=swarm_of,
        vehicle_of=vehicle_of,
        positions_enu_m=pos,
        velocities_enu_m_s=vel,
        infeasible=none,
        safety_limited=none,
        safety_stopped=none,
        cost_history=cost,
        final_tessellations=tess,
        converged=converged,
        settle_step=settled if converged else None,
        settle_speed_m_s=FLIGHT_SETTLE_SPEED_M_S,
        settle_window_steps=FLIGHT_SETTLE_WINDOW_STEPS,
        free_space=plan.free_space,
    )


def agreement_with_simulate(plan: MissionPlan, flown: SimResult) -> dict[str, Any]:
    """Offline `simulate` of the same mission, and how far the flown final positions are from it."""
    from planner.sim import simulate

    offline = simulate(
        plan.starts_enu_m,
        plan.swarm_params,
        plan.area,
        density=plan.density,
        params=plan.avoidance,
        max_steps=plan.max_steps,
        free_space=plan.free_space,
    )
    d = np.linalg.norm(flown.positions_enu_m[-1] - offline.positions_enu_m[-1], axis=1)
    # Which equilibrium a swarm settles in depends on its path, so vehicle by vehicle the two can
    # part by metres. A swarm's mean position does not: at a Lloyd equilibrium every vehicle sits
    # on its cell's centroid, so the swarm's mass-weighted mean is the area's (density) centroid.
    names = [s.name for s in plan.swarms]
    centroid_error_m = {
        names[k]: float(
            np.linalg.norm(
                flown.positions_enu_m[-1][flown.swarm_of == k].mean(axis=0)
                - offline.positions_enu_m[-1][offline.swarm_of == k].mean(axis=0)
            )
        )
        for k in range(len(names))
    }
    cost_flown = float(flown.cost_history[-1].sum())
    cost_offline = float(offline.cost_history[-1].sum())
    return {
        "offline_steps": offline.steps,
        "offline_converged": bool(offline.converged),
        "offline_min_clearance_m": offline.summary()["min_clearance_m"],
        "final_position_error_m": {
            "max": float(d.max()),
            "mean": float(d.mean()),
            "per_vehicle": [float(x) for x in d],
        },
        "swarm_centroid_error_m": centroid_error_m,
        "total_final_cost": {
            "flown": cost_flown,
            "offline": cost_offline,
            "relative_difference": abs(cost_flown - cost_offline) / max(abs(cost_offline), 1e-12),
        },
    }


def check_tlog(path: Path) -> int:
    """Messages pymavlink's `mavutil` reads back from a .tlog (the format QGroundControl writes)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    count = 0
    try:
        while log.recv_match(blocking=False) is not None:
            count += 1
    finally:
        log.close()
    return count


#: Two vehicles this far apart vertically cannot touch, whatever their discs do (a multirotor of a
#: few metres' span is well under a metre tall; the margin covers rotor wash and altitude error).
VERTICAL_SEPARATION_M = 3.0


def contacts_3d(pos_enu_m: np.ndarray, radii_m: np.ndarray) -> dict[str, Any]:
    """Ground-truth contacts counting height: discs overlapping with less than VERTICAL_SEPARATION_M
    between the vehicles (the 2-D figures count a vehicle flying over a landed one, or swarms at
    different altitudes, as contacts). `pos_enu_m` is `(k, n, 3)`."""
    n = pos_enu_m.shape[1]
    if n < 2:
        return {"contacts_3d": 0, "min_clearance_3d_m": None}
    i, j = np.triu_indices(n, k=1)
    gap = np.linalg.norm(pos_enu_m[:, i, :2] - pos_enu_m[:, j, :2], axis=2) - radii_m[i] - radii_m[j]
    close = np.abs(pos_enu_m[:, i, 2] - pos_enu_m[:, j, 2]) < VERTICAL_SEPARATION_M
    near_gaps = np.where(close, gap, np.inf)
    least = float(near_gaps.min())
    return {
        "contacts_3d": int(np.count_nonzero(near_gaps < 0.0)),
        "min_clearance_3d_m": None if not np.isfinite(least) else least,
        "vertical_separation_m": VERTICAL_SEPARATION_M,
    }
