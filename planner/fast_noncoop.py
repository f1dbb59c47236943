"""The fast step's non-cooperative vehicles (`planner.params.NonCooperative`), compiled: what
`planner.fast_kernel._step_kernel` does differently toward them, in one module.

`plan_step` (`planner.algorithm`, `planner.step_lps._vehicle_lp`) defines it: a
non-cooperative vehicle flies its given velocity (its ORCA reference, and its result), its disc
is grown by its margin for the LPs, the deadlock resolution and the safety pass, and every other
vehicle's LP holds a line toward it with responsibility 1 over `max(tau_s, horizon_s)`. Here:

- `_noncooperative_setup`: the grown ORCA and contact radii and the pass's labels, called
  only when some vehicle is flagged (the common step allocates nothing, calls nothing here,
  and computes what it computed before);
- `_merge_noncooperative_lines`: vehicle a's lines toward every flagged vehicle, merged into
  the rows `planner.fast_kernel._vehicle_lines` returns (whose grid pass skips them) in the
  same order (centre distance, ties by index), the LP's tolerance raised by them. Every
  flagged vehicle gets a line, near or far: they are few, a far one's line permits the whole
  speed disc and is dropped as the grid's are, and the grid's cell size (the reciprocal
  neighbour distance) need not cover their longer horizon;
- the safety pass's `uncontrolled` vehicles are negative group labels of their own, which
  `planner.fast_safety._safety` reads.

numba's disk cache of the kernel is keyed on `planner/fast_kernel.py`'s source: after an edit
here, touch that file.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from numba import njit

from planner.fast_orca import _orca_line
from planner.linear_program import _REL_TOL

if TYPE_CHECKING:
    from planner._types import FloatArray, IntArray


@njit(cache=True)
def _noncooperative_setup(
    ids: IntArray, k: int, margin: FloatArray, radius: FloatArray, contact: FloatArray, group: IntArray
) -> tuple[FloatArray, FloatArray, IntArray]:
    """For the flagged vehicles `ids[:k]` (k >= 1): (ORCA radii `(n,)`, contact radii `(n,)`,
    the safety pass's group labels `(n,)`), new arrays, each flagged vehicle's radii grown by
    its `margin` (m) and its label a negative one of its own (`planner.fast_safety._safety`'s
    uncontrolled vehicles). The kernel calls it only when some vehicle is flagged."""
    grown_radius = radius.copy()
    grown_contact = contact.copy()
    labels = group.copy()
    for q in range(k):
        a = ids[q]
        grown_radius[a] = radius[a] + margin[a]
        grown_contact[a] = contact[a] + margin[a]
        labels[a] = -1 - q
    return grown_radius, grown_contact, labels


@njit(cache=True)
def _noncooperative_line(
    a: int,
    b: int,
    pos: FloatArray,
    vel_ref: FloatArray,
    radius: FloatArray,
    inv_tau_nc: float,
    inv_dt: float,
) -> tuple[float, float, float, float, float]:
    """Vehicle a's ORCA line toward non-cooperative vehicle b, responsibility 1 over the
    horizon `1 / inv_tau_nc`, and its key (squared centre distance): (px, py, dx, dy, d_sq),
    rp = p_b - p_a and d_sq exactly as `_vehicle_lines`' grid pass computes them."""
    rx = pos[b, 0] - pos[a, 0]
    ry = pos[b, 1] - pos[a, 1]
    vx = vel_ref[a, 0]
    vy = vel_ref[a, 1]
    px, py, dx, dy = _orca_line(
        rx, ry, vx - vel_ref[b, 0], vy - vel_ref[b, 1], radius[a] + radius[b], 1.0, vx, vy, inv_tau_nc, inv_dt
    )
    return px, py, dx, dy, rx * rx + ry * ry


@njit(cache=True)
def _merge_noncooperative_lines(
    a: int,
    ids: IntArray,
    k: int,
    pos: FloatArray,
    vel_ref: FloatArray,
    radius: FloatArray,
    speed: float,
    inv_tau_nc: float,
    inv_dt: float,
    tol: float,
    n_edges: int,
    m: int,
    lines: FloatArray,
    cand_key: FloatArray,
    cand_j: IntArray,
) -> tuple[int, float]:
    """Vehicle a's lines toward the non-cooperative vehicles `ids[:k]` merged into the rows
    `lines[n_edges:m]` that `_vehicle_lines` returned with tolerance `tol`, keeping them sorted
    by (centre distance, index) through their keys in `cand_key` / `cand_j`. Every line raises
    the tolerance (`_REL_TOL` times the largest |point|, as `planner.fast_orca._tolerance`);
    a line permitting the whole max-speed disc (`speed`) under the final one is left out, as
    `_vehicle_lines` leaves its own out. Returns (m, tol)."""
    for q in range(k):
        px, py, _, _, _ = _noncooperative_line(a, ids[q], pos, vel_ref, radius, inv_tau_nc, inv_dt)
        tol = max(tol, _REL_TOL * abs(px), _REL_TOL * abs(py))
    vacuous = -(speed + 2.0 * tol)
    for q in range(k):
        b = ids[q]
        px, py, dx, dy, d_sq = _noncooperative_line(a, b, pos, vel_ref, radius, inv_tau_nc, inv_dt)
        if dx * py - dy * px < vacuous:
            continue
        slot = m
        while slot > n_edges and (
            cand_key[slot - n_edges - 1] > d_sq
            or (cand_key[slot - n_edges - 1] == d_sq and cand_j[slot - n_edges - 1] > b)
        ):
            for col in range(4):
                lines[slot, col] = lines[slot - 1, col]
            cand_key[slot - n_edges] = cand_key[slot - n_edges - 1]
            cand_j[slot - n_edges] = cand_j[slot - n_edges - 1]
            slot -= 1
        lines[slot, 0] = px
        lines[slot, 1] = py
        lines[slot, 2] = dx
        lines[slot, 3] = dy
        cand_key[slot - n_edges] = d_sq
        cand_j[slot - n_edges] = b
        m += 1
    return m, tol
