"""The stalled-planner check every real-autopilot backend shares: a planner step hangs (the
`FlightSettings.stall_step_at_s` hook) and the setpoints streamed meanwhile must expire into
holds, judged on the autopilot's own ground truth."""

from __future__ import annotations

from typing import Any

import numpy as np


def check_stalled_planner_held(
    report: Any,
    plan: Any,
    truth: dict[str, Any],
    *,
    truth_t0_s: float,
    period_s: float,
    stall_for_s: float,
    brake_s: float,
    hover_wander_m_s: float,
    resumes: bool,
) -> None:
    """S1 flew before the stall; from `brake_s` after its last setpoint expired until the stall
    ends its true horizontal speed stays under `hover_wander_m_s` (held); with `resumes`, it
    flies again after; every airborne pair keeps the clearance floor; the expiries were counted."""
    from planner.algorithm import clearance_floor_m

    stall = [e for e in report.events if "stalled" in e["text"]]
    assert len(stall) == 1
    stall_s = report.start_monotonic_s + stall[0]["t_s"] - truth_t0_s  # on the truth CSV's clock
    t = truth["time_s"]
    s1 = [k for k, v in enumerate(plan.vehicles) if v.swarm == "S1"]
    speed = np.hypot(truth["vel_enu_m_s"][:, s1, 0], truth["vel_enu_m_s"][:, s1, 1]).max(axis=1)

    def max_speed(a_s: float, b_s: float) -> float:
        window = (t >= a_s) & (t <= b_s)
        assert window.sum() >= 5, f"few truth samples in [{a_s:.1f}, {b_s:.1f}]"
        return float(speed[window].max())

    life_s = report.setpoint_life_s
    profile = " ".join(
        f"{tk - stall_s:+.1f}:{v:.2f}"
        for tk, v in zip(t, speed)
        if -1.0 <= tk - stall_s <= stall_for_s + 1.0 and int(round(tk * 10)) % 2 == 0
    )
    print("S1 true speed around the stall (s from it: m/s):", profile)
    assert max_speed(stall_s - 1.0, stall_s) > 1.0, profile  # flying before the stall
    held_from_s = stall_s + life_s + period_s + brake_s
    assert held_from_s < stall_s + stall_for_s - 0.5  # the check below means something
    assert max_speed(held_from_s, stall_s + stall_for_s - 0.1) < hover_wander_m_s, profile
    if resumes:
        assert max_speed(stall_s + stall_for_s + 0.5, stall_s + stall_for_s + 3.0) > 0.5, profile  # and on again
    # True clearance of every pair while all are airborne, over the floor.
    pos = truth["pos_enu_m"]
    airborne = (pos[:, :, 2] > 1.0).all(axis=1)
    radii = np.array([s.params.radius_m for s in plan.swarms for _ in s.vehicles])
    i, j = np.triu_indices(pos.shape[1], k=1)
    gaps = np.linalg.norm(pos[airborne][:, i, :2] - pos[airborne][:, j, :2], axis=2) - radii[i] - radii[j]
    assert float(gaps.min()) >= clearance_floor_m(plan.swarm_params, plan.avoidance)
    assert report.setpoints_expired >= 2 * (stall_for_s - life_s) / period_s - 4
