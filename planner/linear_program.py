"""Half-planes of permitted velocities and the 2-D linear program that picks a velocity.

This is the velocity-selection half of ORCA (van den Berg et al. 2011, Section 5.2) with the
semantics of the RVO2 library's `linearProgram1/2/3`:

- `linearProgram2` is Seidel's incremental algorithm for the point of
  `D(0, max_speed) ∩ half-planes` closest to the preferred velocity (the paper's equation
  for `v_new`). When a half-plane is violated by the current optimum, the new optimum lies on
  its line, which is a 1-D problem (`linearProgram1`).
- When that set is empty (dense scenes), `linearProgram3` keeps the first `n_hard` lines hard
  (RVO2's obstacle lines; here the area boundary) and returns the velocity that minimises the
  largest violation of the others, by a second LP over the lines' bisectors.

A line follows RVO2's `Line` convention: a velocity `v` is permitted iff
`det(direction, v - point) >= 0`, i.e. `v` lies left of the directed line. The violation of a
line by `v` is `det(direction, point - v)` (m/s, positive when violated).

Numerics. The solver works in float64 with two tolerances, both stated here because the
results are promised to them:
- a line counts as violated only past `_REL_TOL * scale` (scale = max(1, max_speed, largest
  |point|)), so rounding noise on a line already made tight does not trigger a spurious
  re-solve or a false "infeasible" at a vertex where three constraints meet;
- lines are parallel below `_PARALLEL_EPS` in `det(d_i, d_j)` (RVO2 uses 1e-5 in float32;
  float64 can intersect far steeper lines exactly, so ours is much smaller).
When the set is feasible the result violates no line by more than `FEASIBILITY_TOL * scale`.

The inner loops use Python floats rather than numpy: the LP is sequential and has a few tens
of lines, where numpy's per-call overhead dominates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from planner.errors import PlannerInputError

# A line is violated past this tolerance, relative to the problem's velocity scale.
_REL_TOL = 1e-10
# Promised bound on the violation of any line by the result of a feasible problem,
# relative to the same scale (an order of magnitude above the internal tolerance).
FEASIBILITY_TOL = 1e-9
# Two unit directions are parallel when |det(d_i, d_j)| is at most this.
_PARALLEL_EPS = 1e-12
# How far a direction may be from unit length before HalfPlanes rejects it.
_UNIT_TOL = 1e-6

# (point_x, point_y, direction_x, direction_y): the LP's internal line record.
_Line = tuple[float, float, float, float]


def _as_array(value: object, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """`value` as a finite float64 array of `shape` (None: any length), else PlannerInputError."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PlannerInputError(f"{name}: not a numeric array ({exc})") from exc
    if array.ndim != len(shape) or any(want is not None and got != want for got, want in zip(array.shape, shape)):
        wanted = "(" + ", ".join("m" if s is None else str(s) for s in shape) + ")"
        raise PlannerInputError(f"{name}: expected shape {wanted}, got {array.shape}")
    if not np.isfinite(array).all():
        raise PlannerInputError(f"{name}: contains NaN or infinite values")
    return array


def _as_scalar(value: object, name: str, *, minimum: float, strict: bool) -> float:
    """`value` as a finite float above `minimum` (strictly if `strict`), else PlannerInputError."""
    try:
        number = float(value)  # type: ignore[arg-type]  # any object is tried: float() raising is the check
    except (TypeError, ValueError) as exc:
        raise PlannerInputError(f"{name}: not a number ({value!r})") from exc
    if not math.isfinite(number):
        raise PlannerInputError(f"{name}: must be finite, got {number!r}")
    if number < minimum or (strict and number == minimum):
        relation = ">" if strict else ">="
        raise PlannerInputError(f"{name}: must be {relation} {minimum}, got {number!r}")
    return number


def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=np.float64, copy=True)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class HalfPlanes:
    """A set of half-planes of permitted velocities, in RVO2's `Line` convention.

    Velocity `v` is permitted by line k iff `det(directions[k], v - points[k]) >= 0`
    (left of the directed line). Arrays are copied, made read-only, and the directions are
    renormalised to unit length (they must be unit to 1e-6 on input). Equality is identity
    (eq=False): comparing arrays element-wise is the caller's choice of tolerance.
    """

    points: np.ndarray
    """(m, 2) a point on each line, ENU m/s (velocity space)."""
    directions: np.ndarray
    """(m, 2) unit direction of each line; the permitted side is on its left."""

    def __post_init__(self) -> None:
        points = _as_array(self.points, "points", (None, 2))
        directions = _as_array(self.directions, "directions", (None, 2))
        if len(points) != len(directions):
            raise PlannerInputError(f"points and directions: lengths differ ({len(points)} != {len(directions)})")
        norms = np.hypot(directions[:, 0], directions[:, 1])
        bad = np.flatnonzero(np.abs(norms - 1.0) > _UNIT_TOL)
        if bad.size:
            k = int(bad[0])
            raise PlannerInputError(f"directions: row {k} is not a unit vector (norm {norms[k]!r})")
        object.__setattr__(self, "points", _read_only(points))
        object.__setattr__(self, "directions", _read_only(directions / norms[:, None]))

    @classmethod
    def _trusted(cls, points: np.ndarray, directions: np.ndarray) -> HalfPlanes:
        """Wrap arrays this package built itself: (m, 2) float64, finite, unit directions.

        Skips the validation of `__init__`, which would dominate the cost of a planner
        step with many small LPs; the arrays are still made read-only.
        """
        points = np.ascontiguousarray(points, dtype=np.float64)
        directions = np.ascontiguousarray(directions, dtype=np.float64)
        points.setflags(write=False)
        directions.setflags(write=False)
        self = object.__new__(cls)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "directions", directions)
        return self

    @classmethod
    def empty(cls) -> HalfPlanes:
        """No constraint at all (m = 0)."""
        return cls._trusted(np.zeros((0, 2)), np.zeros((0, 2)))

    @classmethod
    def concatenate(cls, *parts: HalfPlanes) -> HalfPlanes:
        """The lines of `parts` in order (put hard lines first for `solve_velocity`)."""
        if not parts:
            return cls.empty()
        for k, part in enumerate(parts):
            if not isinstance(part, HalfPlanes):
                raise PlannerInputError(f"parts[{k}]: expected HalfPlanes, got {type(part).__name__}")
        # Every part was validated when it was made.
        return cls._trusted(
            np.concatenate([part.points for part in parts]),
            np.concatenate([part.directions for part in parts]),
        )

    def __len__(self) -> int:
        return len(self.points)

    def violations(self, velocity_enu_m_s: object) -> np.ndarray:
        """(m,) how far `velocity_enu_m_s (2,)` lies on the forbidden side of each line, m/s.

        `det(direction, point - v)`: positive when violated, negative (the distance to the
        line) when permitted with room.
        """
        v = _as_array(velocity_enu_m_s, "velocity_enu_m_s", (2,))
        rel = self.points - v
        violation: np.ndarray = self.directions[:, 0] * rel[:, 1] - self.directions[:, 1] * rel[:, 0]
        return violation

    def permits(self, velocity_enu_m_s: object, *, tol_m_s: float = 0.0) -> np.ndarray:
        """(m,) bool: line k permits the velocity (violation at most `tol_m_s`)."""
        return self.violations(velocity_enu_m_s) <= tol_m_s


@dataclass(frozen=True, eq=False)
class LPResult:
    """The velocity chosen by `solve_velocity` and how it was obtained."""

    velocity_enu_m_s: np.ndarray
    """(2,) the new velocity, ENU m/s; never NaN, never faster than max speed beyond rounding."""
    feasible: bool
    """True when disc ∩ half-planes is non-empty (linearProgram2 succeeded): then the velocity
    is the permitted point closest to the preferred one."""
    max_violation_m_s: float
    """Largest violation of any half-plane by the velocity, m/s; 0.0 when feasible. When
    infeasible it is the soft lines' minimised worst violation (hard lines are kept, unless
    the hard lines alone are infeasible, in which case all lines were treated as soft)."""


def _tolerance(lines: Sequence[_Line], radius: float) -> float:
    """The violation tolerance for this problem: _REL_TOL times its velocity scale."""
    scale = max(1.0, radius)
    for px, py, _dx, _dy in lines:
        scale = max(scale, abs(px), abs(py))
    return _REL_TOL * scale


def _linear_program1(
    lines: Sequence[_Line],
    line_no: int,
    radius: float,
    opt: tuple[float, float],
    direction_opt: bool,
    tol: float,
) -> tuple[float, float] | None:
    """The optimum on line `line_no` subject to lines[:line_no] and the disc, or None if empty.

    RVO2's linearProgram1: parametrise the line as `point + t * direction`, cut `t` to the
    chord of the disc, then to each earlier line's permitted side. `direction_opt` maximises
    `opt · v` (used by linearProgram3); otherwise the closest point to `opt` is taken.
    `radius` may be infinite (closest-point mode only).
    """
    px, py, dx, dy = lines[line_no]
    dot = px * dx + py * dy
    # Signed distance from the origin to the line is det(d, p); the chord's half length
    # follows from it directly (RVO2 writes dot^2 + r^2 - |p|^2, which cancels when |p| >> r).
    origin_dist = dx * py - dy * px
    discriminant = radius * radius - origin_dist * origin_dist
    if discriminant < 0.0:
        if abs(origin_dist) - radius > tol:
            return None  # the max-speed disc lies wholly on the forbidden side
        discriminant = 0.0  # tangent to the disc within rounding
    sqrt_disc = math.sqrt(discriminant)
    t_left = -dot - sqrt_disc
    t_right = -dot + sqrt_disc

    for i in range(line_no):
        qx, qy, ex, ey = lines[i]
        denominator = dx * ey - dy * ex  # det(d_lineNo, d_i)
        numerator = ex * (py - qy) - ey * (px - qx)  # det(d_i, p_lineNo - p_i)
        if abs(denominator) <= _PARALLEL_EPS:
            # (Anti-)parallel: line i either permits all of this line or none of it.
            if numerator < -tol:
                return None
            continue
        t = numerator / denominator
        if denominator > 0.0:
            t_right = min(t_right, t)  # line i bounds this line on the right
        else:
            t_left = max(t_left, t)  # line i bounds this line on the left
        if t_left > t_right + tol:
            return None

    if t_left > t_right:
        # Empty by less than the tolerance: a single point (three lines through a vertex).
        t_left = t_right = 0.5 * (t_left + t_right)

    if direction_opt:
        t = t_right if opt[0] * dx + opt[1] * dy > 0.0 else t_left
    else:
        t = dx * (opt[0] - px) + dy * (opt[1] - py)
        t = min(max(t, t_left), t_right)
    return (px + t * dx, py + t * dy)


def _linear_program2(
    lines: Sequence[_Line],
    radius: float,
    opt: tuple[float, float],
    direction_opt: bool,
    tol: float,
) -> tuple[int, tuple[float, float]]:
    """RVO2's linearProgram2: (index of the first line that made it infeasible, or len(lines);
    the optimum so far). On failure the returned velocity is the optimum of the lines before
    that index, which linearProgram3 starts from.
    """
    if direction_opt:
        result = (opt[0] * radius, opt[1] * radius)  # opt is a unit vector here
    else:
        norm = math.hypot(opt[0], opt[1])
        if norm > radius:
            # Preferred velocity outside the disc: its projection on the circle.
            result = (opt[0] * (radius / norm), opt[1] * (radius / norm))
        else:
            result = (opt[0], opt[1])

    for i, (px, py, dx, dy) in enumerate(lines):
        if dx * (py - result[1]) - dy * (px - result[0]) > tol:
            new_result = _linear_program1(lines, i, radius, opt, direction_opt, tol)
            if new_result is None:
                return i, result
            result = new_result
    return len(lines), result


def _linear_program3(
    lines: Sequence[_Line],
    n_hard: int,
    begin_line: int,
    radius: float,
    result: tuple[float, float],
    tol: float,
) -> tuple[float, float]:
    """RVO2's linearProgram3: minimise the largest violation of lines[n_hard:], keeping
    lines[:n_hard] hard, starting from linearProgram2's partial optimum `result`.

    For each line i still violated by more than the current worst violation, the optimum of
    lines[..i] has line i among its worst: move as far as possible along line i's inward
    normal while every earlier soft line j is violated no more than line i (the half-plane
    left of their bisector) and the hard lines hold.
    """
    distance = 0.0
    hard = list(lines[:n_hard])
    for i in range(begin_line, len(lines)):
        px, py, dx, dy = lines[i]
        if dx * (py - result[1]) - dy * (px - result[0]) <= distance + tol:
            continue
        projected = list(hard)
        for j in range(n_hard, i):
            qx, qy, ex, ey = lines[j]
            determinant = dx * ey - dy * ex  # det(d_i, d_j)
            if abs(determinant) <= _PARALLEL_EPS:
                if dx * ex + dy * ey > 0.0:
                    # Same direction: violations of i and j differ by a constant, so
                    # minimising i's also minimises j's (RVO2 skips the pair).
                    continue
                # Opposite directions: equal violation halfway between the lines.
                bx, by = 0.5 * (px + qx), 0.5 * (py + qy)
            else:
                s = (ex * (py - qy) - ey * (px - qx)) / determinant  # det(d_j, p_i - p_j) / det
                bx, by = px + s * dx, py + s * dy
            nx, ny = ex - dx, ey - dy
            norm = math.hypot(nx, ny)
            projected.append((bx, by, nx / norm, ny / norm))
        fail, candidate = _linear_program2(projected, radius, (-dy, dx), True, tol)
        if fail == len(projected):
            result = candidate
        # else: by construction the previous result is feasible for this LP; failure is
        # rounding, and RVO2 keeps the previous result too.
        distance = dx * (py - result[1]) - dy * (px - result[0])
    return result


def solve_velocity(
    halfplanes: HalfPlanes,
    pref_enu_m_s: object,
    max_speed_m_s: float,
    *,
    n_hard: int = 0,
) -> LPResult:
    """The velocity of `D(0, max_speed) ∩ halfplanes` closest to `pref_enu_m_s`.

    The paper's `v_new = argmin ||v - v_pref||` over `ORCA^tau_A` (RVO2's linearProgram2).
    When that set is empty, linearProgram3: the first `n_hard` lines stay hard (put the area
    boundary there) and the largest violation of the remaining lines is minimised; the result
    reports `feasible=False` and that violation.

    halfplanes: m lines, hard ones first. pref_enu_m_s: (2,) preferred velocity, m/s (may lie
    outside the disc). max_speed_m_s: >= 0. n_hard: 0 <= n_hard <= m.

    For a feasible set, the result violates no line by more than
    `FEASIBILITY_TOL * max(1, max_speed, largest |point|)` and its speed never exceeds
    max_speed by more than rounding. Line order changes only the infeasible fallback (RVO2
    orders agent lines by increasing distance; do the same to reproduce it).
    """
    if not isinstance(halfplanes, HalfPlanes):
        raise PlannerInputError(f"halfplanes: expected HalfPlanes, got {type(halfplanes).__name__}")
    pref = _as_array(pref_enu_m_s, "pref_enu_m_s", (2,))
    radius = _as_scalar(max_speed_m_s, "max_speed_m_s", minimum=0.0, strict=False)
    if isinstance(n_hard, bool) or not isinstance(n_hard, (int, np.integer)):
        raise PlannerInputError(f"n_hard: expected an int, got {n_hard!r}")
    if not 0 <= n_hard <= len(halfplanes):
        raise PlannerInputError(f"n_hard: must be within [0, {len(halfplanes)}] (the number of lines), got {n_hard}")
    n_hard = int(n_hard)

    lines: list[_Line] = [tuple(row) for row in np.hstack([halfplanes.points, halfplanes.directions]).tolist()]
    tol = _tolerance(lines, radius)
    opt = (float(pref[0]), float(pref[1]))
    fail, result = _linear_program2(lines, radius, opt, False, tol)
    feasible = fail == len(lines)
    if not feasible:
        # If the hard lines themselves are infeasible (fail inside them), nothing can keep
        # them all: degrade gracefully by treating every line as soft.
        hard = n_hard if fail >= n_hard else 0
        result = _linear_program3(lines, hard, fail, radius, result, tol)

    velocity = np.array(result, dtype=np.float64)
    speed = math.hypot(velocity[0], velocity[1])
    if speed > radius:
        # Only rounding can put it outside; never report a speed above the limit.
        velocity = velocity * (radius / speed) if speed > 0.0 else np.zeros(2)
    velocity.setflags(write=False)
    if feasible or len(halfplanes) == 0:
        max_violation = 0.0
    else:
        max_violation = max(0.0, float(np.max(halfplanes.violations(velocity))))
    return LPResult(velocity_enu_m_s=velocity, feasible=feasible, max_violation_m_s=max_violation)


def closest_permitted_point(halfplanes: HalfPlanes, target_enu: object) -> np.ndarray | None:
    """(2,) the point of the intersection of `halfplanes` (no disc) closest to `target_enu`,
    or None when the intersection is empty.

    The same incremental program with an unbounded disc; the objective is strictly convex,
    so the optimum exists whenever the set is non-empty. Used to project a position onto a
    convex area given by its edges (`boundary_halfplanes`).
    """
    if not isinstance(halfplanes, HalfPlanes):
        raise PlannerInputError(f"halfplanes: expected HalfPlanes, got {type(halfplanes).__name__}")
    target = _as_array(target_enu, "target_enu", (2,))
    lines: list[_Line] = [tuple(row) for row in np.hstack([halfplanes.points, halfplanes.directions]).tolist()]
    scale = max([1.0, abs(float(target[0])), abs(float(target[1]))])
    tol = max(_tolerance(lines, 1.0), _REL_TOL * scale)
    fail, result = _linear_program2(lines, math.inf, (float(target[0]), float(target[1])), False, tol)
    if fail < len(lines):
        return None
    return np.array(result, dtype=np.float64)
