"""The per-vehicle oracle (`planner.reference.plan_step_reference`) with non-cooperative vehicles
(`planner.params.NonCooperative`) against `plan_step`'s two paths, to 1e-9.

The scenes are small (the oracle tessellates every swarm again for every pair) and crowded
enough that the non-cooperative lines bind: vehicles 1-3 m apart at up to 3 m/s, horizons up to
4 s (below `tau_s` too, where `max(tau_s, horizon_s)` decides), margins up to 1.5 m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import step_dispatch
from planner.algorithm import AvoidanceParams, NonCooperative, StepResult, SwarmParams, plan_step
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.errors import PlannerInputError
from planner.freespace import FreeSpace
from planner.reference import plan_step_reference

SQUARE = ConvexArea.from_vertices([(0, 0), (16, 0), (16, 16), (0, 16)])
#: The square with a no-fly zone (clockwise hole) off its middle.
FIELD = FreeSpace.from_vertices([(0, 0), (16, 0), (16, 16), (0, 16)], holes=[[(11, 11), (11, 14), (14, 14), (14, 11)]])
DENSITY = UniformDensity()


@dataclass(frozen=True)
class _Case:
    positions: list[np.ndarray]
    velocities: list[np.ndarray]
    swarms: list[SwarmParams]
    params: AvoidanceParams
    plan_for: list[int]
    noncooperative: NonCooperative


def _case(seed: int, *, free_space: bool) -> _Case:
    """2-3 swarms of 1-4 vehicles (at most 9), a random non-empty plan_for, random flags in the
    swarms not planned (at least one flag where there is such a swarm), margins and horizon."""
    rng = np.random.default_rng(seed)
    counts = [int(c) for c in rng.integers(1, 5, size=int(rng.integers(2, 4)))]
    pts: list[np.ndarray] = []
    while len(pts) < sum(counts):
        p = rng.uniform(3.0, 13.0, 2)
        clear_of_zone = FIELD.boundary_distance_m(p) > 1.2 if free_space else True
        if clear_of_zone and all(np.linalg.norm(p - q) >= 1.3 for q in pts):
            pts.append(p)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    positions = [np.array(pts[bounds[s] : bounds[s + 1]]) for s in range(len(counts))]
    velocities = [rng.uniform(-3.0, 3.0, (c, 2)) for c in counts]
    swarms = [
        SwarmParams(
            name=f"S{k}",
            radius_m=float(rng.uniform(0.2, 0.5)),
            max_speed_m_s=float(rng.uniform(1.0, 2.5)),
            gain=float(rng.uniform(0.5, 2.0)),
            safety_margin_m=float(rng.choice([0.0, 0.05])),
        )
        for k in range(len(counts))
    ]
    params = AvoidanceParams(
        tau_s=float(rng.choice([0.1, 0.5, 1.0])),
        reference=str(rng.choice(["preferred", "current"])),
        mode=str(rng.choice(["paper", "safe", "safe"])),
        foreign_responsibility=float(rng.choice([0.5, 0.75, 1.0])),
        estimated_gain=None if rng.random() < 0.5 else 1.2,
        boundary=bool(rng.random() < 0.8),
    )
    # Every swarm planned (nobody may be flagged) now and then; mostly some swarm is not.
    n_planned = len(counts) if rng.random() < 0.15 else int(rng.integers(1, len(counts)))
    plan_for = sorted(int(s) for s in rng.choice(len(counts), size=n_planned, replace=False))
    flags = tuple(np.zeros(c, dtype=bool) if s in plan_for else rng.random(c) < 0.6 for s, c in enumerate(counts))
    free = [s for s in range(len(counts)) if s not in plan_for]
    if free and not any(f.any() for f in flags):
        flags[free[0]][0] = True
    noncooperative = NonCooperative(
        flags=flags,
        margin_m=tuple(rng.uniform(0.0, 1.5, c) * (rng.random(c) < 0.8) for c in counts),
        horizon_s=float(rng.choice([0.05, 0.1, 1.0, 3.0, float(rng.uniform(0.1, 4.0))])),
    )
    return _Case(positions, velocities, swarms, params, plan_for, noncooperative)


def _step(case: _Case, *, free_space: bool, path: str) -> StepResult:
    kw = dict(
        density=DENSITY,
        params=case.params,
        plan_for=case.plan_for,
        free_space=FIELD if free_space else None,
        noncooperative=case.noncooperative,
    )
    if path == "oracle":
        return plan_step_reference(case.positions, case.velocities, case.swarms, SQUARE, **kw)  # type: ignore[arg-type]
    with step_dispatch.uncompiled():  # plan_step's own paths (a scene nobody is flagged in compiles)
        return plan_step(case.positions, case.velocities, case.swarms, SQUARE, fast=path == "fast", **kw)  # type: ignore[arg-type]


def _assert_same_planned(a: StepResult, b: StepResult, *, free_space: bool) -> None:
    """The planned swarms' entries: velocities to 1e-9, flags exactly (the oracle computes
    nothing else)."""
    assert a.planned == b.planned
    for s, planned in enumerate(a.planned):
        np.testing.assert_allclose(a.preferred_enu_m_s[s], b.preferred_enu_m_s[s], atol=1e-12, rtol=0)
        if not planned:
            continue
        for name in ("velocities_enu_m_s", "lp_velocities_enu_m_s", "max_violation_m_s"):
            np.testing.assert_allclose(getattr(a, name)[s], getattr(b, name)[s], atol=1e-9, rtol=0, err_msg=name)
        names = ["infeasible", "safety_limited", "safety_stopped", "sidestepped", "held"]
        for name in names + (["zone_limited"] if free_space else []):
            np.testing.assert_array_equal(getattr(a, name)[s], getattr(b, name)[s], err_msg=name)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["fast", "reference"]))
def test_plan_step_equals_the_oracle_with_noncooperative_vehicles(seed: int, path: str) -> None:
    case = _case(seed, free_space=False)
    _assert_same_planned(
        _step(case, free_space=False, path=path), _step(case, free_space=False, path="oracle"), free_space=False
    )


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["fast", "reference"]))
def test_plan_step_equals_the_oracle_with_noncooperative_vehicles_in_a_free_space(seed: int, path: str) -> None:
    case = _case(seed, free_space=True)
    _assert_same_planned(
        _step(case, free_space=True, path=path), _step(case, free_space=True, path="oracle"), free_space=True
    )


def test_oracle_gives_way_in_full_to_a_head_on_intruder() -> None:
    """One vehicle hovering at its centroid (the square's middle), an intruder 4 m west flying
    east at 2 m/s: taken for a cooperating vehicle (its Lloyd velocity as its reference) the
    vehicle stays put; flagged, the vehicle leaves the intruder's line over the 3 s horizon, as
    plan_step's paths do."""
    own = SwarmParams("own", 0.5, 2.0, 1.0)
    other = SwarmParams("other", 0.5, 2.0, 1.0)
    pos = [np.array([[8.0, 8.0]]), np.array([[4.0, 8.0]])]
    vel = [np.zeros((1, 2)), np.array([[2.0, 0.0]])]
    nc = NonCooperative(flags=(np.zeros(1, bool), np.ones(1, bool)), margin_m=(np.zeros(1), np.array([0.3])))
    kw = dict(density=DENSITY, params=AvoidanceParams(), plan_for=[0])
    plain = plan_step_reference(pos, vel, [own, other], SQUARE, **kw)  # type: ignore[arg-type]
    flagged = plan_step_reference(pos, vel, [own, other], SQUARE, noncooperative=nc, **kw)  # type: ignore[arg-type]
    assert np.linalg.norm(plain.velocities_enu_m_s[0]) < 1e-9
    assert abs(float(np.asarray(flagged.velocities_enu_m_s[0])[0, 1])) > 0.5
    for fast in (True, False):
        step = plan_step(pos, vel, [own, other], SQUARE, noncooperative=nc, fast=fast, **kw)  # type: ignore[arg-type]
        _assert_same_planned(step, flagged, free_space=False)


def test_no_flag_set_is_bit_for_bit_the_plain_oracle() -> None:
    case = _case(5, free_space=False)
    counts = [len(p) for p in case.positions]
    kw = dict(density=DENSITY, params=AvoidanceParams(), plan_for=case.plan_for)
    plain = plan_step_reference(case.positions, case.velocities, case.swarms, SQUARE, **kw)  # type: ignore[arg-type]
    none = plan_step_reference(
        case.positions,
        case.velocities,
        case.swarms,
        SQUARE,
        noncooperative=NonCooperative.none_of(counts),
        **kw,  # type: ignore[arg-type]
    )
    for s in case.plan_for:
        np.testing.assert_array_equal(plain.velocities_enu_m_s[s], none.velocities_enu_m_s[s])
        np.testing.assert_array_equal(plain.lp_velocities_enu_m_s[s], none.lp_velocities_enu_m_s[s])


def test_the_oracle_refuses_noncooperative_vehicles_in_a_planned_swarm() -> None:
    case = _case(1, free_space=False)
    counts = [len(p) for p in case.positions]
    flags = tuple(np.ones(c, dtype=bool) for c in counts)
    nc = NonCooperative(flags=flags, margin_m=tuple(np.zeros(c) for c in counts))
    with pytest.raises(PlannerInputError, match="is planned here"):
        plan_step_reference(
            case.positions,
            case.velocities,
            case.swarms,
            SQUARE,
            density=DENSITY,
            params=AvoidanceParams(),
            plan_for=case.plan_for,
            noncooperative=nc,
        )
