"""Standard ORCA against RVO2 itself, through its Python binding `pyrvo`.

Each scene is one `RVOSimulator.do_step()`: every agent sees every other (neighbour distance
far beyond the scene, max neighbours >= n), no obstacles. We build each agent's half-planes
from the current velocities with `orca_halfplanes`, in RVO2's neighbour order (increasing
distance), solve with `solve_velocity`, and compare with the velocity pyrvo's agent has after
the step. Inputs are rounded to float32 first, so both sides start from the same numbers.

Tolerances (RVO2 computes in float32, we in float64), measured on 2,000 random scenes like
these (2-30 agents of radius 0.5 m, tau 0.5-5 s, dt 0.05-0.5 s, max speed 0.5-3 m/s; 32,000
agents) before being fixed here; `-m slow` runs 1,000 more scenes of this file's kind:
- half-planes: LINE_TOL (1e-5) on points (m/s) and unit directions; measured worst 2e-6;
- feasible agents: VELOCITY_TOL (5e-5 m/s) on the new velocity; measured worst 1.8e-5, at a
  vertex of two lines 2.7 degrees apart, where float32 rounding is amplified by 1/sin(angle);
  there ours is the closer of the two to the preferred velocity; the 99th percentile is 5e-7;
- infeasible agents (linearProgram3): the minimax point can be ill-conditioned (a flat optimum
  moves by 1e-4 m/s for a 1e-6 m/s change in the objective), so the worst violation is
  compared instead: ours is never worse than RVO2's by more than VIOLATION_TOL (1e-5 m/s;
  measured 8e-7) and never better by more than FALLBACK_GAIN_TOL (1e-4 m/s; measured 4.3e-5,
  RVO2's float32 error).
RVO2's float32 linearProgram1 computes the chord of the speed disc as `dot^2 + r^2 - |p|^2`,
which cancels catastrophically for the far-away bisector points linearProgram3 builds from
nearly parallel lines; 18 of the 32,000 agents got a velocity above their max speed from
pyrvo. There we only require ours to be within the speed limit and no worse in worst
violation.
"""

from __future__ import annotations

import math

import numpy as np
import pyrvo  # test-only reference (`pip install --no-deps pyrvo`, as .ci/run does)
import pytest

from planner.orca import orca_halfplanes, solve_velocity

LINE_TOL = 1e-5
VELOCITY_TOL = 5e-5
VIOLATION_TOL = 1e-5
FALLBACK_GAIN_TOL = 1e-4


def f32(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def rvo_step(pos, vel, pref, radii, *, tau, dt, max_speed):
    """One pyrvo step: (new velocities (n, 2), each agent's ORCA lines [(points, dirs)])."""
    n = len(pos)
    sim = pyrvo.RVOSimulator(dt, 1.0e4, n, tau, tau, float(radii[0]), max_speed)
    for i in range(n):
        sim.add_agent(tuple(pos[i]), 1.0e4, n, tau, tau, float(radii[i]), max_speed, tuple(vel[i]))
        sim.set_agent_pref_velocity(i, tuple(pref[i]))
    sim.do_step()
    new = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)])
    lines = []
    for i in range(n):
        k = sim.get_agent_num_orca_lines(i)
        raw = [sim.get_agent_orca_line(i, j) for j in range(k)]
        lines.append((np.array([p for _, p in raw]).reshape(-1, 2), np.array([d for d, _ in raw]).reshape(-1, 2)))
    return new, lines


def our_step(pos, vel, pref, radii, *, tau, dt, max_speed):
    """The same step with our planner: (new velocities, per agent (HalfPlanes, LPResult))."""
    n = len(pos)
    out = []
    for i in range(n):
        others = [j for j in range(n) if j != i]
        # RVO2's kd-tree returns neighbours by increasing squared distance (float32).
        others.sort(key=lambda j: float(np.float32(np.sum((pos[j] - pos[i]) ** 2))))
        others = np.array(others, dtype=int).reshape(-1)
        hp = orca_halfplanes(
            pos[i],
            vel[i],
            radii[i],
            pos[others].reshape(-1, 2),
            vel[others].reshape(-1, 2),
            radii[others],
            tau_s=tau,
            dt_s=dt,
        )
        out.append((hp, solve_velocity(hp, pref[i], max_speed)))
    return np.array([res.velocity_enu_m_s for _, res in out]), out


def compare_step(pos, vel, pref, radii, *, tau, dt, max_speed) -> dict[str, float]:
    """Assert agreement for one step; return counts of feasible / fallback / rvo-overspeed
    agents and the worst differences seen (velocity m/s, fallback worst-violation m/s)."""
    rvo_new, rvo_lines = rvo_step(pos, vel, pref, radii, tau=tau, dt=dt, max_speed=max_speed)
    _, ours = our_step(pos, vel, pref, radii, tau=tau, dt=dt, max_speed=max_speed)
    counts = {"feasible": 0, "fallback": 0, "rvo_overspeed": 0, "velocity_err": 0.0, "violation_gap": 0.0}
    for i, ((hp, res), (rvo_points, rvo_dirs)) in enumerate(zip(ours, rvo_lines)):
        assert len(hp) == len(rvo_points), f"agent {i}: line count"
        assert np.allclose(hp.points, rvo_points, rtol=0, atol=LINE_TOL), f"agent {i}: line points"
        assert np.allclose(hp.directions, rvo_dirs, rtol=0, atol=LINE_TOL), f"agent {i}: line directions"
        v = res.velocity_enu_m_s
        assert np.all(np.isfinite(v)) and np.hypot(*v) <= max_speed * (1 + 1e-12)
        rvo_v = rvo_new[i]
        rvo_violation = max(0.0, float(np.max(hp.violations(rvo_v)))) if len(hp) else 0.0
        if np.hypot(*rvo_v) > max_speed * (1 + 1e-5):
            counts["rvo_overspeed"] += 1
            assert res.max_violation_m_s <= rvo_violation + VIOLATION_TOL, f"agent {i}"
            continue
        if res.feasible:
            counts["feasible"] += 1
            assert rvo_violation <= VIOLATION_TOL, f"agent {i}: RVO2 found no feasible velocity"
            err = float(np.max(np.abs(v - rvo_v)))
            counts["velocity_err"] = max(counts["velocity_err"], err)
            assert err <= VELOCITY_TOL, f"agent {i}: {v} vs RVO2 {rvo_v}"
        else:
            counts["fallback"] += 1
            gap = res.max_violation_m_s - rvo_violation
            counts["violation_gap"] = max(counts["violation_gap"], abs(gap))
            assert rvo_violation - FALLBACK_GAIN_TOL <= res.max_violation_m_s <= rvo_violation + VIOLATION_TOL, (
                f"agent {i}: worst violation {res.max_violation_m_s} vs RVO2 {rvo_violation}"
            )
    return counts


def random_scene(rng: np.random.Generator, n: int, radius: float, *, extent_m: float, max_speed: float):
    """n agents apart (gap >= 1 mm), random velocities and preferred velocities, in float32."""
    pos: list[np.ndarray] = []
    while len(pos) < n:
        p = rng.uniform(-extent_m, extent_m, 2)
        if all(np.hypot(*(p - q)) > 2 * radius + 1e-3 for q in pos):
            pos.append(p)
    vel = rng.uniform(-1.0, 1.0, (n, 2)) * max_speed
    pref = rng.uniform(-1.5, 1.5, (n, 2)) * max_speed  # some outside the speed disc
    return f32(pos), f32(vel), f32(pref)


def random_scene_case(seed: int):
    """A seeded random scene: (pos, vel, pref, radii, step parameters)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 31))
    radius = float(np.float32(rng.uniform(0.2, 0.8)))
    max_speed = float(np.float32(rng.uniform(0.5, 3.0)))
    tau = float(np.float32(rng.uniform(0.5, 8.0)))
    dt = float(np.float32(rng.uniform(0.05, 0.5)))
    pos, vel, pref = random_scene(rng, n, radius, extent_m=math.sqrt(n) * 2.5, max_speed=max_speed)
    return pos, vel, pref, np.full(n, radius), {"tau": tau, "dt": dt, "max_speed": max_speed}


@pytest.mark.parametrize("seed", range(40))
def test_random_scenes_agree_with_rvo2(seed):
    pos, vel, pref, radii, params = random_scene_case(1000 + seed)
    counts = compare_step(pos, vel, pref, radii, **params)
    assert counts["feasible"] > 0


@pytest.mark.slow
def test_many_random_scenes_agree_with_rvo2():
    # `pytest -m slow -s tests/planner/test_orca_rvo2.py` prints the campaign's figures.
    totals = {"feasible": 0, "fallback": 0, "rvo_overspeed": 0, "velocity_err": 0.0, "violation_gap": 0.0}
    for seed in range(5000, 6000):
        pos, vel, pref, radii, params = random_scene_case(seed)
        for key, value in compare_step(pos, vel, pref, radii, **params).items():
            totals[key] = max(totals[key], value) if isinstance(value, float) else totals[key] + value
    print("\nRVO2 cross-check, 1000 scenes:", totals)
    assert totals["fallback"] > 100


def test_random_scenes_exercise_both_linear_programs():
    # Not a tautology of the above: make sure the seeds really reach linearProgram3.
    totals = {"feasible": 0, "fallback": 0}
    for seed in range(40):
        pos, vel, pref, radii, params = random_scene_case(1000 + seed)
        _, ours = our_step(pos, vel, pref, radii, **params)
        for _, res in ours:
            totals["feasible" if res.feasible else "fallback"] += 1
    assert totals["feasible"] > 100 and totals["fallback"] > 10


def test_mixed_radii_and_overlapping_agents_agree_with_rvo2():
    # RVO2's collision branch: pairs already overlapping use the time step, not tau.
    rng = np.random.default_rng(77)
    n = 12
    pos = f32(rng.uniform(-2.0, 2.0, (n, 2)))
    radii = f32(rng.uniform(0.2, 0.6, n))
    vel = f32(rng.uniform(-1.0, 1.0, (n, 2)))
    pref = f32(rng.uniform(-1.0, 1.0, (n, 2)))
    gaps = np.hypot(*(pos[:, None] - pos[None]).transpose(2, 0, 1)) - (radii[:, None] + radii[None])
    assert np.any(gaps[~np.eye(n, dtype=bool)] < 0)  # the scene does contain overlaps
    compare_step(pos, vel, pref, radii, tau=3.0, dt=0.1, max_speed=1.5)


def test_dense_ring_closing_in_triggers_linear_program3_in_both():
    # Eight agents on a tight ring all heading for the centre agent: no velocity satisfies
    # every half-plane, so both planners fall back to the least-violating velocity.
    n_ring, radius = 8, 0.5
    # Irregular radii and angles: no two neighbours at the same distance, so RVO2's
    # neighbour order is unambiguous.
    rng = np.random.default_rng(5)
    angles = 2 * math.pi * np.arange(n_ring) / n_ring + rng.uniform(-0.1, 0.1, n_ring)
    ring_m = 1.1 + rng.uniform(0.0, 0.2, n_ring)
    unit = np.column_stack([np.cos(angles), np.sin(angles)])
    pos = f32(np.vstack([[0.03, -0.02], ring_m[:, None] * unit]))
    vel = f32(np.vstack([[0.2, 0.1], -0.9 * unit]))
    pref = vel.copy()
    counts = compare_step(pos, vel, pref, np.full(n_ring + 1, radius), tau=5.0, dt=0.25, max_speed=1.0)
    assert counts["fallback"] >= 1


def test_circle_swap_follows_rvo2_step_by_step():
    # RVO2's Circle example, smaller: each step, our planner is given pyrvo's current state
    # and must produce pyrvo's next velocities, through the jam in the middle.
    n, ring_m, radius, tau, dt, max_speed = 16, 6.0, 0.5, 4.0, 0.25, 1.0
    angles = 2 * math.pi * np.arange(n) / n
    start = ring_m * np.column_stack([np.cos(angles), np.sin(angles)])
    goals = -start
    sim = pyrvo.RVOSimulator(dt, 1.0e4, n, tau, tau, radius, max_speed)
    for i in range(n):
        sim.add_agent(tuple(start[i]))
    totals = {"feasible": 0, "fallback": 0, "rvo_overspeed": 0}
    for _ in range(60):
        pos = np.array([sim.get_agent_position(i).to_tuple() for i in range(n)])
        vel = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)])
        to_goal = goals - pos
        dist = np.hypot(to_goal[:, 0], to_goal[:, 1])
        pref = f32(to_goal * (np.minimum(dist, max_speed) / np.maximum(dist, 1e-9))[:, None])
        for i in range(n):
            sim.set_agent_pref_velocity(i, tuple(pref[i]))
        sim.do_step()
        rvo_new = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)])
        ours_new, ours = our_step(pos, vel, pref, np.full(n, radius), tau=tau, dt=dt, max_speed=max_speed)
        for i, (hp, res) in enumerate(ours):
            rvo_violation = max(0.0, float(np.max(hp.violations(rvo_new[i]))))
            if res.feasible:
                totals["feasible"] += 1
                assert np.max(np.abs(ours_new[i] - rvo_new[i])) <= VELOCITY_TOL
            else:
                totals["fallback"] += 1
                assert res.max_violation_m_s <= rvo_violation + VIOLATION_TOL
    # Standard ORCA stays feasible through this jam (measured: 960 of 960 agent-steps);
    # linearProgram3 is compared in the random scenes and the closing ring above.
    assert totals["feasible"] > 0
