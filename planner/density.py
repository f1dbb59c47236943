"""Coverage densities phi(q) and their moments over convex polygons (local ENU metres).

A density gives, for a convex polygon P `(k, 2)`, the three moments the coverage law needs:

    mass  M  = int_P phi(q) dq                       (the cell's mass, paper eq. for M_V)
    first S1 = int_P (q - a) phi(q) dq   `(2,)`     (centre of mass CM = a + S1 / M)
    polar S2 = int_P |q - a|^2 phi(q) dq             (coverage cost of a vehicle at a)

taken about a point `a` (`about_enu_m`, the origin by default, which gives the contract's
`int q phi` and `int |q|^2 phi`). Taking them about the generator itself keeps full precision far
from the ENU origin and makes the cost `|x|^2 M - 2 x.S1 + S2` exact (it is S2 about x).

`Density` is the protocol (only `moments(polygon)` is required). The three densities here also have
`moments_batch(vertices, indptr, about)` for many polygons at once (the optional protocol
`BatchDensity`), which `planner.voronoi` uses when a density has it, and `value_at(points)` for
plots and tests.

- `UniformDensity`: closed-form shoelace formulas, exact.
- `GaussianMixtureDensity`: closed form too. Each component is whitened (z = L^-1 (q - mu)), its mass
  over the polygon is a sum of Owen's T functions over the triangles (mean, edge) and the first and
  second moments follow from the divergence theorem as line integrals of the normal density along the
  edges (normal CDF and pdf). When the polygon sits so far in a component's tail that the triangle
  sum cancels (mass below 1e-8 of the terms), that component is integrated instead slice by slice with
  stable tail functions and adaptive quadrature.
- `RasterDensity`: piecewise constant on a grid; cells inside the polygon use exact rectangle moments,
  cells cut by the boundary are clipped exactly (shapely) and use polygon moments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike
from scipy import special

from planner.area import csr_next_index
from planner.errors import PlannerInputError

__all__ = [
    "Density",
    "BatchDensity",
    "UniformDensity",
    "GaussianMixtureDensity",
    "RasterDensity",
    "polygon_moments",
    "polygon_moments_batch",
    "clip_polygons_batch",
]

_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_INV_2PI = 1.0 / (2.0 * math.pi)
_GL_X, _GL_W = np.polynomial.legendre.leggauss(20)


@runtime_checkable
class Density(Protocol):
    """A coverage density phi(q) >= 0 over the plane, ENU metres."""

    def moments(self, polygon_enu_m: np.ndarray) -> tuple[float, np.ndarray, float]:
        """`(int_P phi, int_P q phi (2,), int_P |q|^2 phi)` over a convex polygon `(k, 2)`."""
        ...


@runtime_checkable
class BatchDensity(Density, Protocol):
    """Optional: a `Density` that also gives the moments of many polygons in one call.

    `planner.voronoi` uses `moments_batch` when a density has it (looked up at run time, so a
    density with only `moments` still works, one polygon at a time). The three densities here
    all implement it.
    """

    def moments_batch(
        self, vertices_enu_m: np.ndarray, indptr: np.ndarray, about_enu_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mass `(n,)`, first moment `(n, 2)` and polar moment `(n,)` of the CCW polygons
        `vertices_enu_m[indptr[c]:indptr[c + 1]]`, polygon c about `about_enu_m[c]` `(n, 2)`."""
        ...


# ---------------------------------------------------------------------------- helpers
def _polygon_array(polygon_enu_m: ArrayLike, name: str = "polygon_enu_m") -> np.ndarray:
    """The polygon as a float `(k, 2)` array, counter-clockwise (clockwise input is reversed)."""
    p = np.asarray(polygon_enu_m, dtype=float)
    if p.ndim != 2 or (p.shape[1] != 2):
        raise PlannerInputError(f"{name} must have shape (k, 2), got {p.shape}")
    if not np.isfinite(p).all():
        raise PlannerInputError(f"{name} has non-finite coordinates")
    if len(p) >= 3:
        d = p - p[0]
        if float(np.sum(d[:-1, 0] * d[1:, 1] - d[1:, 0] * d[:-1, 1])) < 0.0:
            p = p[::-1]
    return p


def _about_point(about_enu_m: ArrayLike | None) -> np.ndarray:
    if about_enu_m is None:
        return np.zeros(2)
    a = np.asarray(about_enu_m, dtype=float)
    if a.shape != (2,) or not np.isfinite(a).all():
        raise PlannerInputError(f"about_enu_m must be a finite (2,) point, got {about_enu_m!r}")
    return a


def _cell_ids(indptr: np.ndarray) -> np.ndarray:
    return np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))


def clip_polygons_batch(
    vertices: np.ndarray, indptr: np.ndarray, normals: np.ndarray, offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Clip every polygon c (rows `indptr[c]:indptr[c+1]`) by its half-plane `normals[c] @ q <= offsets[c]`.

    Sutherland-Hodgman against one line per polygon, vectorised: each vertex emits itself when it is
    inside (on the line counts as inside), then the crossing point when its outgoing edge changes
    side strictly. A convex polygon stays convex and counter-clockwise.
    """
    counts = np.diff(indptr)
    cell = np.repeat(np.arange(len(counts)), counts)
    d = vertices[:, 0] * normals[cell, 0] + vertices[:, 1] * normals[cell, 1] - offsets[cell]
    nxt = csr_next_index(indptr)
    dn = d[nxt]
    keep = d <= 0.0
    cross = d * dn < 0.0
    emit = keep.astype(np.int64) + cross
    pos = np.cumsum(emit) - emit
    out = np.empty((int(pos[-1] + emit[-1]) if len(emit) else 0, 2))
    out[pos[keep]] = vertices[keep]
    if cross.any():
        dc, dnc = d[cross], dn[cross]
        t = (dc / (dc - dnc))[:, None]
        a = vertices[cross]
        out[pos[cross] + keep[cross]] = a + t * (vertices[nxt[cross]] - a)
    new_counts = np.bincount(cell, emit, minlength=len(counts))
    new_indptr = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(new_counts, out=new_indptr[1:])
    return out, new_indptr


def polygon_moments_batch(
    vertices_enu_m: np.ndarray, indptr: np.ndarray, about_enu_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform (phi = 1) moments of many polygons at once, each about its own point.

    vertices_enu_m `(V, 2)`: polygon c's vertices are rows `indptr[c]:indptr[c+1]`, CCW.
    about_enu_m `(n, 2)`. Returns area `(n,)`, first moment `(n, 2)`, polar moment `(n,)`, all
    about the polygon's point. Polygons with fewer than 3 vertices give zeros.
    """
    n = len(indptr) - 1
    cell = _cell_ids(indptr)
    p = vertices_enu_m - about_enu_m[cell]
    q = p[csr_next_index(indptr)]
    px, py, qx, qy = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    cross = px * qy - qx * py
    area = np.bincount(cell, cross, minlength=n) * 0.5
    first = np.empty((n, 2))
    first[:, 0] = np.bincount(cell, (px + qx) * cross, minlength=n) / 6.0
    first[:, 1] = np.bincount(cell, (py + qy) * cross, minlength=n) / 6.0
    polar = np.bincount(cell, (px * px + px * qx + qx * qx + py * py + py * qy + qy * qy) * cross, minlength=n) / 12.0
    return area, first, polar


def polygon_moments(polygon_enu_m: ArrayLike, about_enu_m: ArrayLike | None = None) -> tuple[float, np.ndarray, float]:
    """Uniform (phi = 1) moments of one CCW polygon `(k, 2)` about `about_enu_m` (origin by default).

    Computed about the polygon's first vertex and shifted exactly (parallel-axis), for precision.
    """
    p = _polygon_array(polygon_enu_m)
    a = _about_point(about_enu_m)
    if len(p) < 3:
        return 0.0, np.zeros(2), 0.0
    ref = p[0]
    areas, firsts, polars = polygon_moments_batch(p, np.array([0, len(p)]), ref[None, :])
    area, first, polar = float(areas[0]), firsts[0], float(polars[0])
    d = ref - a  # q - a = (q - ref) + d
    return area, first + d * area, polar + 2.0 * float(d @ first) + float(d @ d) * area


# ---------------------------------------------------------------------------- uniform
@dataclass(frozen=True)
class UniformDensity:
    """phi(q) = value_per_m2 everywhere (the paper's assumption 1)."""

    value_per_m2: float = 1.0
    """Density, mass per square metre, finite and > 0."""

    def __post_init__(self) -> None:
        v = self.value_per_m2
        if not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v) or v <= 0:
            raise PlannerInputError(f"value_per_m2 must be finite and > 0, got {v!r}")

    def value_at(self, points_enu_m: ArrayLike) -> np.ndarray:
        p = np.asarray(points_enu_m, dtype=float)
        return np.full(p.shape[:-1], float(self.value_per_m2))

    def moments(
        self, polygon_enu_m: ArrayLike, *, about_enu_m: ArrayLike | None = None
    ) -> tuple[float, np.ndarray, float]:
        m, s1, s2 = polygon_moments(polygon_enu_m, about_enu_m)
        v = float(self.value_per_m2)
        return m * v, s1 * v, s2 * v

    def moments_batch(
        self, vertices_enu_m: np.ndarray, indptr: np.ndarray, about_enu_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m, s1, s2 = polygon_moments_batch(vertices_enu_m, indptr, about_enu_m)
        v = float(self.value_per_m2)
        return m * v, s1 * v, s2 * v


# ---------------------------------------------------------------------------- Gaussian mixture
def _ndtr_diff(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Phi(hi) - Phi(lo) for hi >= lo, without cancellation in either tail."""
    upper: np.ndarray = special.ndtr(-lo) - special.ndtr(-hi)
    lower: np.ndarray = special.ndtr(hi) - special.ndtr(lo)
    return np.where(lo > 0.0, upper, lower)


def _owen_wedge(h: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Standard-normal mass of the signed triangle (0, foot, foot + s u) under a line at distance h.

    atan(s/h)/(2 pi) - T(h, s/h), Owen's T; zero when the line passes through the origin.
    """
    safe = np.abs(h) > 1e-300
    hh = np.where(safe, h, 1.0)
    a = s / hh
    out = np.arctan(a) * _INV_2PI - special.owens_t(hh, a)
    return np.where(safe, out, 0.0)


def _std_normal_moments_batch(
    z: np.ndarray, indptr: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Moments of the standard bivariate normal over many CCW polygons in whitened coordinates.

    z `(V, 2)`, polygon c in rows `indptr[c]:indptr[c+1]`. Returns P0 `(n,)`, Z1 `(n, 2)`,
    Z2 `(n, 2, 2)` and the sum of |triangle terms| `(n,)` (P0 is reliable while much larger than
    1e-16 of that sum; far in the tail the terms cancel).

    P0 sums, over the edges, the signed mass of the triangle (origin, edge): the difference of two
    Owen's T wedges. Z1 = -sum_e n_e int_e N ds and Z2 = P0 I - sum_e n_e (int_e z N ds)^T follow
    from the divergence theorem (grad N = -z N, d_i(z_j N) = delta_ij N - z_i z_j N).
    """
    n_cells = len(indptr) - 1
    cell = _cell_ids(indptr)
    a = z
    b = z[csr_next_index(indptr)]
    e = b - a
    length = np.hypot(e[:, 0], e[:, 1])
    ok = length > 0.0
    a, b, e, length, cell = a[ok], b[ok], e[ok], length[ok], cell[ok]
    u = e / length[:, None]
    n = np.column_stack([u[:, 1], -u[:, 0]])  # outward normal of a CCW polygon
    h = n[:, 0] * a[:, 0] + n[:, 1] * a[:, 1]
    s_a = u[:, 0] * a[:, 0] + u[:, 1] * a[:, 1]
    s_b = u[:, 0] * b[:, 0] + u[:, 1] * b[:, 1]
    terms = _owen_wedge(h, s_b) - _owen_wedge(h, s_a)
    p0 = np.bincount(cell, terms, minlength=n_cells)
    scale = np.bincount(cell, np.abs(terms), minlength=n_cells)
    pdf_h = _INV_SQRT_2PI * np.exp(-0.5 * h * h)
    e0 = pdf_h * _ndtr_diff(s_a, s_b)  # int_edge N ds
    e1 = pdf_h * _INV_SQRT_2PI * (np.exp(-0.5 * s_a * s_a) - np.exp(-0.5 * s_b * s_b))  # int s N ds
    z1 = np.empty((n_cells, 2))
    z1[:, 0] = -np.bincount(cell, n[:, 0] * e0, minlength=n_cells)
    z1[:, 1] = -np.bincount(cell, n[:, 1] * e0, minlength=n_cells)
    line = h[:, None] * n * e0[:, None] + u * e1[:, None]  # int_edge z N ds
    z2 = np.zeros((n_cells, 2, 2))
    for i in range(2):
        for j in range(2):
            z2[:, i, j] = -np.bincount(cell, n[:, i] * line[:, j], minlength=n_cells)
    z2[:, 0, 0] += p0
    z2[:, 1, 1] += p0
    z2 = 0.5 * (z2 + np.swapaxes(z2, 1, 2))
    return p0, z1, z2, scale


def _nearest_distance(z: np.ndarray, indptr: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Distance from the origin to each listed polygon's boundary `(len(cells),)` (origin outside)."""
    out = np.empty(len(cells))
    nxt = csr_next_index(indptr)
    for k, c in enumerate(cells.tolist()):
        a = z[indptr[c] : indptr[c + 1]]
        e = z[nxt[indptr[c] : indptr[c + 1]]] - a
        len_sq = (e * e).sum(axis=1)
        t = np.clip(-(a * e).sum(axis=1) / np.where(len_sq > 0, len_sq, 1.0), 0.0, 1.0)
        near = a + t[:, None] * e
        out[k] = np.sqrt((near * near).sum(axis=1).min())
    return out


def _std_normal_polygon_moments_tail(z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The same moments for a polygon far in the tail, integrated slice by slice.

    Rotate so that the polygon's nearest point to the origin lies on +x; then slice along y. For each
    y the inner integral over x in [x_lo(y), x_hi(y)] is exact in tail-stable form (log-CDF), and the
    outer integral runs over the pieces between vertex ordinates with 20-point Gauss-Legendre on
    sub-intervals short enough for the integrand's decay. Beyond about 38 standard deviations the
    result underflows to zero.
    """
    # Nearest point of the polygon to the origin (origin outside: on an edge).
    a = z
    b = np.roll(z, -1, axis=0)
    e = b - a
    len_sq = np.einsum("ij,ij->i", e, e)
    t = np.clip(-np.einsum("ij,ij->i", a, e) / np.where(len_sq > 0, len_sq, 1.0), 0.0, 1.0)
    near = a + t[:, None] * e
    k = int(np.argmin(np.einsum("ij,ij->i", near, near)))
    r0 = float(np.hypot(*near[k]))
    c, s = (near[k] / r0) if r0 > 0 else (1.0, 0.0)
    rot = np.array([[c, s], [-s, c]])  # rows: new x axis, new y axis
    w = z @ rot.T
    ys = np.unique(w[:, 1])
    if len(ys) < 2:
        return 0.0, np.zeros(2), np.zeros((2, 2))
    wa, wb = w, np.roll(w, -1, axis=0)
    # Gauss-Legendre nodes on each piece between vertex ordinates, the piece cut into enough
    # sub-intervals that the integrand varies by at most about e^15 across each.
    x_ext = float(np.abs(w[:, 0]).max())
    y_ext = float(np.abs(w[:, 1]).max())
    x_span = float(w[:, 0].max() - w[:, 0].min())
    lo, hi = ys[:-1], ys[1:]
    pieces = np.clip(np.ceil((y_ext * (hi - lo) + x_ext * x_span) / 15.0), 1, 400).astype(np.int64)
    sub_lo = np.concatenate([lo[i] + (hi[i] - lo[i]) * np.arange(p) / p for i, p in enumerate(pieces)])
    sub_len = np.repeat((hi - lo) / pieces, pieces)
    y = (sub_lo[:, None] + sub_len[:, None] * 0.5 * (_GL_X + 1.0)[None, :]).ravel()
    wy = (sub_len[:, None] * 0.5 * _GL_W[None, :]).ravel()
    # x-extent of the convex polygon at each ordinate: the edges that cross it.
    ya, yb = wa[:, 1][None, :], wb[:, 1][None, :]
    yy = y[:, None]
    crossing = (np.minimum(ya, yb) <= yy) & (yy <= np.maximum(ya, yb)) & (ya != yb)
    with np.errstate(divide="ignore", invalid="ignore"):  # horizontal edges: masked by `crossing`
        t = (yy - ya) / (yb - ya)
        xs = wa[:, 0][None, :] + t * (wb[:, 0] - wa[:, 0])[None, :]
    x_lo = np.where(crossing, xs, np.inf).min(axis=1)
    x_hi = np.where(crossing, xs, -np.inf).max(axis=1)
    ok = np.isfinite(x_lo) & np.isfinite(x_hi)
    y, wy, x_lo, x_hi = y[ok], wy[ok], x_lo[ok], x_hi[ok]
    # Inner integrals over x, exact and tail-stable, all scaled by exp(r0^2 / 2).
    log_q_lo = special.log_ndtr(-x_lo)
    log_q_hi = special.log_ndtr(-x_hi)
    base = 0.5 * r0 * r0 - 0.5 * y * y
    mass_x = np.exp(base + log_q_lo) * -np.expm1(log_q_hi - log_q_lo) * _INV_SQRT_2PI
    pdf_lo = np.exp(base - 0.5 * x_lo * x_lo) * _INV_2PI
    pdf_hi = np.exp(base - 0.5 * x_hi * x_hi) * _INV_2PI
    x1 = pdf_lo - pdf_hi  # int x phi(x) phi(y) dx
    x2 = x_lo * pdf_lo - x_hi * pdf_hi + mass_x  # int x^2 phi(x) phi(y) dx
    total = np.array([wy @ mass_x, wy @ x1, wy @ (y * mass_x), wy @ x2, wy @ (y * x1), wy @ (y * y * mass_x)])
    scale = math.exp(-0.5 * r0 * r0)
    m, x1, y1, xx, xy, yy = total * scale
    z1 = rot.T @ np.array([x1, y1])
    z2 = rot.T @ np.array([[xx, xy], [xy, yy]]) @ rot
    return float(m), z1, z2


@dataclass(frozen=True, eq=False)
class GaussianMixtureDensity:
    """phi(q) = floor + sum_k w_k N(q; mu_k, Sigma_k), ENU metres.

    Each component integrates to its weight over the whole plane (a weight is a mass).
    """

    weights: np.ndarray
    """`(K,)` component masses, > 0."""
    means_enu_m: np.ndarray
    """`(K, 2)` component means, ENU metres."""
    covariances_enu_m2: np.ndarray
    """`(K, 2, 2)` symmetric positive definite covariances, square metres."""
    floor_per_m2: float = 0.0
    """Constant added everywhere, mass per square metre, >= 0."""
    _chol: np.ndarray = field(init=False, repr=False)
    _chol_inv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        w = np.atleast_1d(np.asarray(self.weights, dtype=float))
        if w.ndim != 1 or len(w) == 0:
            raise PlannerInputError(f"weights must be a non-empty (K,) array, got shape {w.shape}")
        k = len(w)
        if not np.isfinite(w).all() or (w <= 0).any():
            raise PlannerInputError(f"weights must be finite and > 0, got {w.tolist()}")
        mu = np.asarray(self.means_enu_m, dtype=float)
        if mu.shape == (2,) and k == 1:
            mu = mu[None, :]
        if mu.shape != (k, 2):
            raise PlannerInputError(f"means_enu_m must have shape ({k}, 2), got {np.shape(self.means_enu_m)}")
        if not np.isfinite(mu).all():
            raise PlannerInputError("means_enu_m must be finite")
        cov = np.asarray(self.covariances_enu_m2, dtype=float)
        if cov.shape == (2, 2) and k == 1:
            cov = cov[None]
        if cov.shape != (k, 2, 2):
            raise PlannerInputError(
                f"covariances_enu_m2 must have shape ({k}, 2, 2), got {np.shape(self.covariances_enu_m2)}"
            )
        if not np.isfinite(cov).all():
            raise PlannerInputError("covariances_enu_m2 must be finite")
        asym = np.abs(cov - np.swapaxes(cov, 1, 2)).max(axis=(1, 2))
        size = np.abs(cov).max(axis=(1, 2))
        for i in range(k):
            if asym[i] > 1e-12 * max(size[i], 1e-300):
                raise PlannerInputError(f"covariances_enu_m2[{i}] is not symmetric: {cov[i].tolist()}")
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        eig = np.linalg.eigvalsh(cov)
        for i in range(k):
            if eig[i, 0] <= 1e-12 * max(eig[i, 1], 0.0) or eig[i, 0] <= 0.0:
                raise PlannerInputError(
                    f"covariances_enu_m2[{i}] is not positive definite (eigenvalues {eig[i].tolist()})"
                )
        floor = float(self.floor_per_m2)
        if not np.isfinite(floor) or floor < 0:
            raise PlannerInputError(f"floor_per_m2 must be finite and >= 0, got {self.floor_per_m2!r}")
        chol = np.linalg.cholesky(cov)
        chol_inv = np.linalg.inv(chol)
        for name, value in (
            ("weights", w),
            ("means_enu_m", mu),
            ("covariances_enu_m2", cov),
            ("_chol", chol),
            ("_chol_inv", chol_inv),
        ):
            value = np.array(value)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "floor_per_m2", floor)

    def value_at(self, points_enu_m: ArrayLike) -> np.ndarray:
        """phi at points `(..., 2)`, mass per square metre."""
        p = np.asarray(points_enu_m, dtype=float)
        flat = p.reshape(-1, 2)
        out = np.full(len(flat), self.floor_per_m2)
        for w, mu, li, l in zip(self.weights, self.means_enu_m, self._chol_inv, self._chol):
            z = (flat - mu) @ li.T
            out += w * np.exp(-0.5 * np.einsum("ij,ij->i", z, z)) * _INV_2PI / np.linalg.det(l)
        return out.reshape(p.shape[:-1])

    def moments(
        self, polygon_enu_m: ArrayLike, *, about_enu_m: ArrayLike | None = None
    ) -> tuple[float, np.ndarray, float]:
        p = _polygon_array(polygon_enu_m)
        a = _about_point(about_enu_m)
        if len(p) < 3:
            return 0.0, np.zeros(2), 0.0
        mass, first, polar = self.moments_batch(p, np.array([0, len(p)]), a[None, :])
        return float(mass[0]), first[0], float(polar[0])

    def moments_batch(
        self, vertices_enu_m: ArrayLike, indptr: ArrayLike, about_enu_m: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Moments of many CCW polygons (CSR `indptr`), polygon c about `about_enu_m[c]`."""
        vertices = np.asarray(vertices_enu_m, dtype=float)
        indptr = np.asarray(indptr, dtype=np.int64)
        about = np.asarray(about_enu_m, dtype=float)
        n_cells = len(indptr) - 1
        if self.floor_per_m2 > 0:
            m0, f0, s0 = polygon_moments_batch(vertices, indptr, about)
            mass, first, polar = m0 * self.floor_per_m2, f0 * self.floor_per_m2, s0 * self.floor_per_m2
        else:
            mass, first, polar = np.zeros(n_cells), np.zeros((n_cells, 2)), np.zeros(n_cells)
        if len(vertices) == 0:
            return mass, first, polar
        parts = []
        for w, mu, li in zip(self.weights, self.means_enu_m, self._chol_inv):
            z = (vertices - mu) @ li.T
            p0, z1, z2, scale = _std_normal_moments_batch(z, indptr)
            parts.append((z, p0, z1, z2, np.abs(p0) < 1e-8 * scale))
        reliable = mass + sum(w * np.where(bad, 0.0, p0) for w, (_, p0, _, _, bad) in zip(self.weights, parts))
        counts = np.diff(indptr)
        for w, mu, l, (z, p0, z1, z2, bad) in zip(self.weights, self.means_enu_m, self._chol, parts):
            # Far in this component's tail the triangle terms cancel (|P0| < 1e-8 of them). Where
            # the component is negligible beside the rest of the density (below 1e-12 of it), drop
            # it; otherwise integrate that cell slice by slice.
            cells = np.flatnonzero(bad & (counts >= 3))
            if len(cells):
                # The polygon lies beyond its nearest distance r0 from the mean (whitened), so the
                # component's mass there is at most w Q(r0).
                bound = w * special.ndtr(-_nearest_distance(z, indptr, cells))
                for c, b in zip(cells.tolist(), bound.tolist()):
                    if b <= 1e-12 * reliable[c]:
                        p0[c], z1[c], z2[c] = 0.0, 0.0, 0.0
                    else:
                        p0[c], z1[c], z2[c] = _std_normal_polygon_moments_tail(z[indptr[c] : indptr[c + 1]])
            d = mu - about  # q - a = d + L z
            lz1 = z1 @ l.T
            ltl = l.T @ l
            mass += w * p0
            first += w * (d * p0[:, None] + lz1)
            polar += w * ((d * d).sum(axis=1) * p0 + 2.0 * (d * lz1).sum(axis=1) + np.einsum("ij,cij->c", ltl, z2))
        return mass, first, polar


# ---------------------------------------------------------------------------- raster
@dataclass(frozen=True, eq=False)
class RasterDensity:
    """Piecewise-constant phi on a regular grid; zero outside the grid.

    Cell (row r, column c) covers e in [e0 + c dx, e0 + (c+1) dx), n in [n0 + r dy, n0 + (r+1) dy):
    row 0 is the southern edge, column 0 the western edge.
    """

    origin_enu_m: np.ndarray
    """`(2,)` south-west corner of the grid, ENU metres."""
    cell_size_m: float | tuple[float, float]
    """Cell size, metres: one number for square cells or `(dx, dy)`."""
    values: np.ndarray
    """`(ny, nx)` density per cell, mass per square metre, finite and >= 0."""
    _size: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        o = np.asarray(self.origin_enu_m, dtype=float)
        if o.shape != (2,) or not np.isfinite(o).all():
            raise PlannerInputError(f"origin_enu_m must be a finite (2,) point, got {self.origin_enu_m!r}")
        size = (
            np.broadcast_to(np.asarray(self.cell_size_m, dtype=float), (2,)).copy()
            if np.ndim(self.cell_size_m) <= 1 and np.size(self.cell_size_m) in (1, 2)
            else None
        )
        if size is None or not np.isfinite(size).all() or (size <= 0).any():
            raise PlannerInputError(f"cell_size_m must be finite and > 0, got {self.cell_size_m!r}")
        v = np.asarray(self.values, dtype=float)
        if v.ndim != 2 or v.shape[0] < 1 or v.shape[1] < 1:
            raise PlannerInputError(f"values must be a non-empty (ny, nx) array, got shape {v.shape}")
        if not np.isfinite(v).all():
            raise PlannerInputError("values must be finite (found NaN or infinity)")
        if (v < 0).any():
            r, c = np.argwhere(v < 0)[0]
            raise PlannerInputError(f"values must be >= 0, got {v[r, c]} at row {r}, column {c}")
        for name, value in (("origin_enu_m", o), ("values", v), ("_size", size)):
            value = np.array(value)
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape

    def value_at(self, points_enu_m: ArrayLike) -> np.ndarray:
        """phi at points `(..., 2)` (zero outside the grid)."""
        p = np.asarray(points_enu_m, dtype=float)
        ij = np.floor((p - self.origin_enu_m) / self._size).astype(np.int64)
        col, row = ij[..., 0], ij[..., 1]
        ny, nx = self.values.shape
        inside = (col >= 0) & (col < nx) & (row >= 0) & (row < ny)
        out = np.zeros(p.shape[:-1])
        out[inside] = self.values[row[inside], col[inside]]
        return out

    def moments(
        self, polygon_enu_m: ArrayLike, *, about_enu_m: ArrayLike | None = None
    ) -> tuple[float, np.ndarray, float]:
        p = _polygon_array(polygon_enu_m)
        a = _about_point(about_enu_m)
        if len(p) < 3:
            return 0.0, np.zeros(2), 0.0
        mass, first, polar = self.moments_batch(p, np.array([0, len(p)]), a[None, :])
        return float(mass[0]), first[0], float(polar[0])

    def moments_batch(
        self, vertices_enu_m: ArrayLike, indptr: ArrayLike, about_enu_m: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Moments of many CCW convex polygons (CSR `indptr`), polygon c about `about_enu_m[c]`.

        Exact and vectorised: each polygon is cut into its grid rows (clipped between the row's
        lines), each row piece is clipped by every column line x <= X_j, and the moments of a
        (row, column) cell are the differences of consecutive column pieces' moments, weighted by
        the cell's value. All in coordinates about each polygon's point.
        """
        vertices = np.asarray(vertices_enu_m, dtype=float)
        indptr = np.asarray(indptr, dtype=np.int64)
        about = np.asarray(about_enu_m, dtype=float)
        n = len(indptr) - 1
        mass, first, polar = np.zeros(n), np.zeros((n, 2)), np.zeros(n)
        counts = np.diff(indptr)
        polys = np.flatnonzero(counts >= 3)
        if len(polys) == 0:
            return mass, first, polar
        ny, nx = self.values.shape
        dx, dy = (float(s) for s in self._size)
        cell = _cell_ids(indptr)
        g = self.origin_enu_m
        lo = np.full((n, 2), np.inf)
        hi = np.full((n, 2), -np.inf)
        np.minimum.at(lo, cell, vertices)
        np.maximum.at(hi, cell, vertices)
        lo, hi = lo[polys] - g, hi[polys] - g
        c0 = np.clip(np.floor(lo[:, 0] / dx), 0, nx).astype(np.int64)
        c1 = np.clip(np.floor(hi[:, 0] / dx) + 1, 0, nx).astype(np.int64)
        r0 = np.clip(np.floor(lo[:, 1] / dy), 0, ny).astype(np.int64)
        r1 = np.clip(np.floor(hi[:, 1] / dy) + 1, 0, ny).astype(np.int64)
        width = np.maximum(c1 - c0, 0)
        height = np.where(width > 0, np.maximum(r1 - r0, 0), 0)
        if height.sum() == 0:
            return mass, first, polar
        a = about[polys]
        # 1. Row strips: copies of each polygon, clipped to r0 + i <= row < r0 + i + 1.
        strip_poly = np.repeat(np.arange(len(polys)), height)
        strip_row = r0[strip_poly] + np.arange(int(height.sum())) - np.repeat(np.cumsum(height) - height, height)
        sv, sp = _copies(vertices, indptr, polys[strip_poly])
        sv = sv - a[np.repeat(strip_poly, np.diff(sp))]
        y_lo = g[1] + dy * strip_row - a[strip_poly, 1]
        up = np.tile([0.0, 1.0], (len(strip_poly), 1))
        sv, sp = clip_polygons_batch(sv, sp, up, y_lo + dy)
        sv, sp = clip_polygons_batch(sv, sp, -up, -y_lo)
        # 2. Each strip clipped by every column line x <= X_j, j = c0 .. c1 (cumulative pieces),
        # in chunks of strips that keep the copies to about a million vertices.
        lines = width[strip_poly] + 1
        load = np.cumsum(lines * np.diff(sp))
        start = 0
        while start < len(lines):
            before = int(load[start - 1]) if start else 0
            stop = max(start + 1, int(np.searchsorted(load, before + 1_000_000, side="right")))
            self._add_strips(
                slice(start, stop), sv, sp, lines, strip_poly, strip_row, polys, a, c0, (mass, first, polar)
            )
            start = stop
        return mass, first, polar

    def _add_strips(
        self,
        chunk: slice,
        sv: np.ndarray,
        sp: np.ndarray,
        lines: np.ndarray,
        strip_poly: np.ndarray,
        strip_row: np.ndarray,
        polys: np.ndarray,
        a: np.ndarray,
        c0: np.ndarray,
        out: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> None:
        """Step 2-3 of `RasterDensity.moments_batch` for the strips in `chunk`, added into `out`."""
        mass, first, polar = out
        n = len(mass)
        dx = float(self._size[0])
        g = self.origin_enu_m
        ids = np.arange(chunk.start, chunk.stop)
        lines = lines[chunk]
        piece_strip = np.repeat(ids, lines)
        piece_col = (
            c0[strip_poly[piece_strip]] + np.arange(int(lines.sum())) - np.repeat(np.cumsum(lines) - lines, lines)
        )
        pv, pp = _copies(sv, sp, piece_strip)
        x_line = g[0] + dx * piece_col - a[strip_poly[piece_strip], 0]
        right = np.tile([1.0, 0.0], (len(piece_strip), 1))
        pv, pp = clip_polygons_batch(pv, pp, right, x_line)
        pm, pf, ps = polygon_moments_batch(pv, pp, np.zeros((len(piece_strip), 2)))
        # 3. Cell (row, column j) = piece up to X_{j+1} minus piece up to X_j.
        body = np.ones(len(piece_strip), dtype=bool)
        body[np.cumsum(lines) - 1] = False  # each strip's last piece starts no cell
        cur = np.flatnonzero(body)
        nxt = cur + 1
        value = self.values[strip_row[piece_strip[cur]], piece_col[cur]]
        owner = polys[strip_poly[piece_strip[cur]]]
        mass += np.bincount(owner, value * (pm[nxt] - pm[cur]), minlength=n)
        first[:, 0] += np.bincount(owner, value * (pf[nxt, 0] - pf[cur, 0]), minlength=n)
        first[:, 1] += np.bincount(owner, value * (pf[nxt, 1] - pf[cur, 1]), minlength=n)
        polar += np.bincount(owner, value * (ps[nxt] - ps[cur]), minlength=n)


def _copies(vertices: np.ndarray, indptr: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polygons `which` (indices, repeats allowed) of a CSR set, copied into a new CSR set."""
    counts = np.diff(indptr)[which]
    new_indptr = np.zeros(len(which) + 1, dtype=np.int64)
    np.cumsum(counts, out=new_indptr[1:])
    rows = np.repeat(indptr[:-1][which] - new_indptr[:-1], counts) + np.arange(int(new_indptr[-1]))
    return vertices[rows], new_indptr
