"""Position and clock bias from pseudo-ranges (the paper, sec. IV.B).

Measurement model: ``rho_i = ||p - a_i|| + b`` with ``b = c * dt`` the receiver
clock bias expressed in metres.

* :func:`bancroft` -- Bancroft's closed form (IEEE TAES 21, 1985) for 4 or more
  anchors, with root selection by physical validity (inside the site bounds).
* :func:`solve_known_height` -- the robot on the floor: ``z`` known, solve
  ``x, y, b`` in closed form from 3 or more anchors.
* :func:`gauss_newton` -- weighted Gauss-Newton refinement (3D or known height),
  returning a covariance.
* :func:`gdop`, and the position error bound in :mod:`common.estimation.bounds`.

Degenerate geometry or too few anchors raise :class:`GeometryError`, never NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GeometryError", "Fix", "bancroft", "bancroft_roots", "solve_known_height",
           "gauss_newton", "gdop", "locate"]


class GeometryError(ValueError):
    """Anchors too few, degenerate geometry, or no physically valid solution."""


@dataclass(frozen=True)
class Fix:
    """A position solution.

    Attributes
    ----------
    position_m : ndarray, shape (3,)
    bias_m : float
        Clock bias ``c * dt`` (m).
    cov_m2 : ndarray, shape (3, 3)
        Position covariance (m^2); zero row/column for a known coordinate.
    residuals_m : ndarray, shape (n_anchors,)
    method : str
    """

    position_m: np.ndarray
    bias_m: float
    cov_m2: np.ndarray
    residuals_m: np.ndarray
    method: str


def _lorentz(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Lorentz inner product <a, b> = a1 b1 + a2 b2 + a3 b3 - a4 b4 (last axis)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2] - a[..., 3] * b[..., 3]


def _check(anchors: np.ndarray, rho: np.ndarray, n_min: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(anchors, float)
    r = np.asarray(rho, float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise GeometryError(f"anchors must have shape (n, 3), got {a.shape}")
    if r.shape != (a.shape[0],):
        raise GeometryError(f"need one pseudo-range per anchor, got {r.shape} for {a.shape[0]} anchors")
    if a.shape[0] < n_min:
        raise GeometryError(f"need at least {n_min} anchors, got {a.shape[0]}")
    if not (np.isfinite(a).all() and np.isfinite(r).all()):
        raise GeometryError("anchor positions and pseudo-ranges must be finite")
    return a, r


def bancroft_roots(anchors: np.ndarray, rho: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """Both candidate solutions ``(position, bias)`` of Bancroft's equation.

    Steps ([Bancroft], docs/references.md): rows ``B = [x_i, y_i, z_i, rho_i]``; ``B+`` its
    (pseudo-)inverse; with ``alpha_i = <b_i, b_i> / 2``:
    ``a = <B+ e, B+ e>``, ``b = <B+ e, B+ alpha> - 1``, ``c = <B+ alpha, B+ alpha>``;
    roots of ``a L^2 + 2 b L + c = 0`` give ``y = L B+ e + B+ alpha = (p, -bias)``.
    """
    a, r = _check(anchors, rho, 4)
    B = np.column_stack([a, r])
    scale = max(float(np.abs(B).max()), 1.0)             # condition the Lorentz algebra
    Bs = B / scale
    if np.linalg.matrix_rank(Bs, tol=1e-9) < 4:
        raise GeometryError("degenerate anchor geometry (rows of B are rank deficient)")
    Bp = np.linalg.pinv(Bs) if B.shape[0] > 4 else np.linalg.inv(Bs)
    e = np.ones(B.shape[0])
    alpha = 0.5 * _lorentz(Bs, Bs)
    u, v = Bp @ e, Bp @ alpha
    qa, qb, qc = _lorentz(u, u), _lorentz(u, v) - 1.0, _lorentz(v, v)
    if abs(qa) < 1e-14:
        lams = [-qc / (2 * qb)] if abs(qb) > 1e-14 else []
    else:
        disc = qb * qb - qa * qc
        if disc < 0:
            if disc < -1e-9 * max(qb * qb, 1e-30):
                return []
            disc = 0.0
        sq = np.sqrt(disc)
        lams = [(-qb + sq) / qa, (-qb - sq) / qa]
    out = []
    for lam in lams:
        y = (lam * u + v) * scale
        out.append((y[:3].copy(), float(-y[3])))
    return out


def _svd_scaled(M: np.ndarray):
    """SVD of each system of the stack ``M`` (m, c, 4), scaled by its largest entry (at least
    1): ``U, s, Vt, scale``."""
    scale = np.maximum(np.abs(M).max(axis=(1, 2)), 1.0)
    U, s, Vt = np.linalg.svd(M / scale[:, None, None])
    return U, s, Vt, scale


def _bancroft_rows(a: np.ndarray, r: np.ndarray):
    """Bancroft's two roots for each of a stack of link sets (``a`` (m, c, 3), ``r`` (m, c),
    ``c >= 4``): positions (m, 2, 3), biases (m, 2), which roots exist (m, 2), and which sets
    are rank deficient (m,)."""
    B = np.concatenate([a, r[:, :, None]], axis=2)
    scale = np.maximum(np.abs(B).max(axis=(1, 2)), 1.0)            # condition the Lorentz algebra
    Bs = B / scale[:, None, None]
    degenerate = np.linalg.matrix_rank(Bs, tol=1e-9) < 4
    Bs_ok = np.where(degenerate[:, None, None], np.eye(r.shape[1], 4), Bs)
    Bp = np.linalg.pinv(Bs_ok) if r.shape[1] > 4 else np.linalg.inv(Bs_ok)
    alpha = 0.5 * _lorentz(Bs_ok, Bs_ok)
    u, v = Bp @ np.ones(r.shape[1]), (Bp @ alpha[:, :, None])[:, :, 0]      # B+ e, B+ alpha
    qa, qb, qc = _lorentz(u, u), _lorentz(u, v) - 1.0, _lorentz(v, v)
    linear = np.abs(qa) < 1e-14
    disc = qb * qb - qa * qc
    sq = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(linear[:, None], (-qc / (2 * qb))[:, None], np.stack([(-qb + sq) / qa, (-qb - sq) / qa], 1))
    exists = np.where(linear[:, None], np.array([True, False]) & (np.abs(qb) > 1e-14)[:, None],
                      (disc >= -1e-9 * np.maximum(qb * qb, 1e-30))[:, None]) & ~degenerate[:, None]
    y = (lam[:, :, None] * u[:, None, :] + v[:, None, :]) * scale[:, None, None]
    return y[:, :, :3], -y[:, :, 3], exists, degenerate


def _known_height_rows(a: np.ndarray, r: np.ndarray, z_m: float):
    """:func:`solve_known_height`'s two candidates for each of a stack of link sets (``a``
    (m, c, 3), ``r`` (m, c), ``c >= 3``): positions (m, 2, 3), biases (m, 2), which exist
    (m, 2), which sets are degenerate (m,)."""
    dz2 = (z_m - a[:, :, 2]) ** 2
    A = np.stack([2 * a[:, :, 0], 2 * a[:, :, 1], -2 * r, -np.ones(r.shape)], axis=2)
    rhs = a[:, :, 0] ** 2 + a[:, :, 1] ** 2 + dz2 - r ** 2
    U, s, Vt, scale = _svd_scaled(A)
    degenerate = ~(s[:, 2] >= 1e-9 * s[:, 0])
    s3 = np.where(degenerate[:, None], 1.0, s[:, :3])
    # least squares in the three strongest directions; the weakest one (the null
    # direction for 3 anchors, and often ill conditioned for more, e.g. coplanar
    # anchors on a square) is fixed by the constraint instead
    coef = (np.swapaxes(U[:, :, :3], 1, 2) @ rhs[:, :, None])[:, :, 0] / (s3 * scale[:, None])
    u0 = (np.swapaxes(Vt[:, :3], 1, 2) @ coef[:, :, None])[:, :, 0]
    n = Vt[:, 3]
    # u = u0 + t n ; impose w = x^2 + y^2 - b^2 -> quadratic in t.  With noisy
    # ranges the roots can turn complex: take the closest real point then.
    qa = n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1] - n[:, 2] * n[:, 2]
    qb = 2 * (u0[:, 0] * n[:, 0] + u0[:, 1] * n[:, 1] - u0[:, 2] * n[:, 2]) - n[:, 3]
    qc = u0[:, 0] * u0[:, 0] + u0[:, 1] * u0[:, 1] - u0[:, 2] * u0[:, 2] - u0[:, 3]
    linear = np.abs(qa) < 1e-14
    sq = np.sqrt(np.maximum(qb * qb - 4 * qa * qc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(linear[:, None], np.where(np.abs(qb) > 1e-14, -qc / qb, 0.0)[:, None],
                     np.stack([(-qb + sq) / (2 * qa), (-qb - sq) / (2 * qa)], axis=1))
    exists = np.where(linear[:, None], np.array([True, False]), True) & ~degenerate[:, None]
    u = u0[:, None, :] + t[:, :, None] * n[:, None, :]
    p = np.concatenate([u[:, :, :2], np.full(u.shape[:2] + (1,), float(z_m))], axis=2)
    return p, u[:, :, 2], exists, degenerate


def _pick_roots(a: np.ndarray, r: np.ndarray, p: np.ndarray, b: np.ndarray, exists: np.ndarray, bounds,
                margin_m: float, dims: int, nonneg_ranges: bool):
    """Of each link set's candidates ``(p, b)`` (m, 2, ...), the physically valid one that
    fits its links (``a`` (m, c, 3), ``r`` (m, c)) best: finite, inside the site bounds (their
    first ``dims`` coordinates, grown by ``margin_m``) and, with ``nonneg_ranges``, with no
    range negative; of candidates that fit equally well (within ``_TIE_M2``), one inside the
    site itself before one inside only its margin.  Returns positions (m, 3), biases (m,),
    and which sets have one (m,)."""
    valid = exists & np.isfinite(p).all(axis=2) & np.isfinite(b)
    p = np.where(valid[:, :, None], p, 0.0)
    b = np.where(valid, b, 0.0)
    if bounds is not None:
        lo, hi = (np.asarray(x, float)[:dims] for x in bounds)
        valid &= ((p[:, :, :dims] >= lo - margin_m) & (p[:, :, :dims] <= hi + margin_m)).all(axis=2)
    if nonneg_ranges:
        valid &= (r[:, None, :] - b[:, :, None]).min(axis=2) >= -1e-6
    dd = a[:, None] - p[:, :, None, :]
    res = r[:, None, :] - np.sqrt((dd * dd).sum(axis=3)) - b[:, :, None]
    cost = np.where(valid, (res * res).sum(axis=2), np.inf)
    tied = valid & (cost <= cost.min(axis=1, keepdims=True) + _TIE_M2)
    if bounds is not None:
        inside = tied & ((p[:, :, :dims] >= lo) & (p[:, :, :dims] <= hi)).all(axis=2)
        tied = np.where((tied.sum(axis=1) > 1)[:, None] & inside.any(axis=1, keepdims=True), inside, tied)
    k = np.argmin(np.where(tied, cost, np.inf), axis=1)
    m = np.arange(len(k))
    return p[m, k], b[m, k], valid.any(axis=1)


def _closed_form_rows(a: np.ndarray, r: np.ndarray, known_height_m: float | None, bounds, margin_m: float = 0.5):
    """:func:`solve_known_height` (with ``known_height_m``) or :func:`bancroft` of each of a
    stack of link sets (``a`` (m, c, 3), ``r`` (m, c)), the same operations on the stack
    (equal to them to the last bit; the single solvers keep their scalar form, cheaper for
    one set): positions (m, 3), biases (m,), and why a set has none (m,): 0 it has one,
    1 degenerate geometry, 2 no valid root."""
    if known_height_m is None:
        p, b, exists, degenerate = _bancroft_rows(a, r)
    else:
        p, b, exists, degenerate = _known_height_rows(a, r, known_height_m)
    pos, bias, ok = _pick_roots(a, r, p, b, exists, bounds, margin_m, 3 if known_height_m is None else 2,
                                known_height_m is not None)
    return pos, bias, np.where(degenerate, 1, np.where(ok, 0, 2))


#: Two roots whose squared residuals differ by less than this fit the ranges equally (m^2):
#: with exactly the links a fix needs, both roots of the quadratic do.
_TIE_M2 = 1e-4


def _prefer_inside(cands: list, bounds, dims: int) -> tuple:
    """The best-fitting candidate ``(cost, p, b)``; among those that fit equally well, one
    inside the site itself before one inside only its margin."""
    lowest = min(c[0] for c in cands)
    tied = [c for c in cands if c[0] <= lowest + _TIE_M2]
    if bounds is not None and len(tied) > 1:
        lo, hi = (np.asarray(x, float)[:dims] for x in bounds)
        inside = [c for c in tied if np.all(c[1][:dims] >= lo) and np.all(c[1][:dims] <= hi)]
        if inside:
            tied = inside
    return min(tied, key=lambda c: c[0])


def bancroft(anchors: np.ndarray, rho: np.ndarray, bounds: tuple[np.ndarray, np.ndarray] | None = None,
             margin_m: float = 0.5) -> tuple[np.ndarray, float]:
    """Bancroft's closed-form position and bias, choosing the physically valid root.

    Parameters
    ----------
    anchors : ndarray, shape (n >= 4, 3)
    rho : ndarray, shape (n,)
        Pseudo-ranges (m).
    bounds : (lo, hi), optional
        Site bounds (m); a root outside them (grown by ``margin_m``) is rejected.
        Among valid roots the one with the smaller residual wins.

    Raises
    ------
    GeometryError
        Too few anchors, degenerate geometry, or no valid root.
    """
    a, r = _check(anchors, rho, 4)
    roots = bancroft_roots(a, r)
    cands = []
    for p, b in roots:
        if not np.all(np.isfinite(p)):
            continue
        if bounds is not None:
            lo, hi = (np.asarray(x, float) for x in bounds)
            if np.any(p < lo - margin_m) or np.any(p > hi + margin_m):
                continue
        res = r - np.linalg.norm(a - p, axis=1) - b
        cands.append((float(np.sum(res ** 2)), p, b))
    if not cands:
        raise GeometryError("Bancroft: no physically valid root (check anchors, pseudo-ranges and bounds)")
    best = _prefer_inside(cands, bounds, 3)
    return best[1], best[2]


def solve_known_height(anchors: np.ndarray, rho: np.ndarray, z_m: float,
                       bounds: tuple[np.ndarray, np.ndarray] | None = None,
                       margin_m: float = 0.5) -> tuple[np.ndarray, float]:
    """Closed-form ``x, y, b`` with the height known (the robot on the floor), >= 3 anchors.

    Squaring ``rho_i - b = ||p - a_i||`` gives equations linear in
    ``u = (x, y, b, w)`` with ``w = x^2 + y^2 - b^2``:
    ``2 x_i x + 2 y_i y - 2 rho_i b - w = x_i^2 + y_i^2 + (z - z_i)^2 - rho_i^2``.
    ``u`` is solved by least squares in the three best-determined directions of
    the system (all there is with 3 anchors); along the fourth the constraint on
    ``w`` is a quadratic, whose valid root completes the solution.
    """
    a, r = _check(anchors, rho, 3)
    dz2 = (z_m - a[:, 2]) ** 2
    A = np.column_stack([2 * a[:, 0], 2 * a[:, 1], -2 * r, -np.ones(a.shape[0])])
    rhs = a[:, 0] ** 2 + a[:, 1] ** 2 + dz2 - r ** 2
    scale = max(float(np.abs(A).max()), 1.0)
    U, s, Vt = np.linalg.svd(A / scale)
    if s.size < 3 or s[2] < 1e-9 * s[0]:
        raise GeometryError("degenerate anchor geometry for a known-height fix")
    # least squares in the three strongest directions; the weakest one (the null
    # direction for 3 anchors, and often ill conditioned for more, e.g. coplanar
    # anchors on a square) is fixed by the constraint instead
    u0 = Vt[:3].T @ ((U[:, :3].T @ rhs) / (s[:3] * scale))
    n = Vt[3]
    # u = u0 + t n ; impose w = x^2 + y^2 - b^2 -> quadratic in t.  With noisy
    # ranges the roots can turn complex: take the closest real point then.
    qa = n[0] * n[0] + n[1] * n[1] - n[2] * n[2]
    qb = 2 * (u0[0] * n[0] + u0[1] * n[1] - u0[2] * n[2]) - n[3]
    qc = u0[0] * u0[0] + u0[1] * u0[1] - u0[2] * u0[2] - u0[3]
    if abs(qa) < 1e-14:
        ts = [-qc / qb] if abs(qb) > 1e-14 else [0.0]
    else:
        sq = np.sqrt(max(qb * qb - 4 * qa * qc, 0.0))
        ts = [(-qb + sq) / (2 * qa), (-qb - sq) / (2 * qa)]
    cands = [u0 + t * n for t in ts]
    kept = []
    lo_hi = None if bounds is None else (np.asarray(bounds[0], float), np.asarray(bounds[1], float))
    for u in cands:
        x, y, b = float(u[0]), float(u[1]), float(u[2])
        if lo_hi is not None:
            lo, hi = lo_hi
            if not (lo[0] - margin_m <= x <= hi[0] + margin_m and lo[1] - margin_m <= y <= hi[1] + margin_m):
                continue
        if float((r - b).min()) < -1e-6:      # a range would be negative
            continue
        p = np.array([x, y, z_m])
        dd = a - p
        res = r - np.sqrt((dd * dd).sum(axis=1)) - b
        kept.append((float(res @ res), p, b))
    if not kept:
        raise GeometryError("known-height fix: no physically valid solution")
    best = _prefer_inside(kept, bounds, 2)
    return best[1], best[2]


def _jacobian(a: np.ndarray, p: np.ndarray, known_height: bool) -> tuple[np.ndarray, np.ndarray]:
    diff = p - a
    d = np.sqrt((diff * diff).sum(axis=1))
    if d.min() < 1e-9:
        raise GeometryError("position coincides with an anchor")
    u = diff / d[:, None]
    cols = u[:, :2] if known_height else u
    return np.column_stack([cols, np.ones(a.shape[0])]), d


def gauss_newton(anchors: np.ndarray, rho: np.ndarray, p0: np.ndarray, b0: float,
                 sigma_m: np.ndarray | float = 1.0, known_height: bool = False,
                 iterations: int = 10, tol_m: float = 1e-9) -> Fix:
    """Weighted Gauss-Newton on ``rho_i = ||p - a_i|| + b``, with a covariance.

    Parameters
    ----------
    sigma_m : float or ndarray, shape (n,)
        Range standard deviation per anchor (m); weights are ``1 / sigma^2``.
    known_height : bool
        Keep ``p0[2]`` fixed (solve x, y, b).

    Returns
    -------
    Fix
        ``cov_m2`` is ``(J^T W J)^-1`` restricted to the position.
    """
    a, r = _check(anchors, rho, 3 if known_height else 4)
    w = 1.0 / np.broadcast_to(np.asarray(sigma_m, float), r.shape) ** 2
    p = np.asarray(p0, float).copy()
    b = float(b0)
    n_state = 3 if known_height else 4
    for _ in range(iterations):
        J, d = _jacobian(a, p, known_height)
        res = r - d - b
        JW = J.T * w
        try:
            step = np.linalg.solve(JW @ J, JW @ res)
        except np.linalg.LinAlgError:
            raise GeometryError("degenerate geometry (normal matrix is singular)") from None
        if known_height:
            p[:2] += step[:2]
        else:
            p += step[:3]
        b += step[-1]
        if np.dot(step, step) < tol_m * tol_m:
            break
    J, d = _jacobian(a, p, known_height)
    res = r - d - b
    H = (J.T * w) @ J
    ev = np.linalg.eigvalsh(H)
    if ev[0] <= 1e-12 * ev[-1]:
        raise GeometryError("degenerate geometry (normal matrix is singular)")
    cov_s = np.linalg.inv(H)
    cov = np.zeros((3, 3))
    k = n_state - 1
    cov[:k, :k] = cov_s[:k, :k]
    return Fix(p, b, cov, res, "gauss_newton_known_height" if known_height else "gauss_newton")


def _jacobians(a: np.ndarray, p: np.ndarray, known_height: bool) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_jacobian` at many positions ``p`` (k, 3): (k, n, states) and distances (k, n)."""
    diff = p[:, None, :] - a[None, :, :]
    d = np.sqrt((diff * diff).sum(axis=2))
    u = diff / np.maximum(d, 1e-300)[:, :, None]
    cols = u[:, :, :2] if known_height else u
    return np.concatenate([cols, np.ones(d.shape + (1,))], axis=2), d


def gauss_newton_many(anchors: np.ndarray, rho: np.ndarray, masks: np.ndarray, p0: np.ndarray, b0: float,
                      sigma_m: float = 1.0, known_height: bool = False, iterations: int = 10,
                      tol_m: float = 1e-9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`gauss_newton` of many subsets of the same links at once, started at ``(p0, b0)``
    (one start for all, or one per subset: shapes (m, 3) and (m,)): the detector's
    leave-one-out reference fixes, the subset searches' fixes.

    ``masks`` (m, n) selects each subset's links.  Each subset iterates exactly as
    :func:`gauss_newton` would on its own links (a converged one stops); the sums run
    over all links with weight 0 for those left out, so the results agree with it
    to rounding.  Returns positions (m, 3), biases (m,) and whether each is a usable
    fix (a singular or ill-conditioned normal matrix, or a position on an anchor:
    False, where :func:`gauss_newton` would raise; the caller solves those otherwise).
    """
    a = np.asarray(anchors, float)
    r = np.asarray(rho, float)
    w = np.asarray(masks, bool).astype(float) / float(sigma_m) ** 2          # (m, n)
    m = w.shape[0]
    p = np.array(np.broadcast_to(np.asarray(p0, float), (m, 3)))
    b = np.array(np.broadcast_to(np.asarray(b0, float), (m,)))
    active = np.ones(m, bool)
    ok = np.ones(m, bool)
    for _ in range(iterations):
        idx = np.flatnonzero(active & ok)
        if not idx.size:
            break
        J, d = _jacobians(a, p[idx], known_height)                              # (k, n, s), (k, n)
        near = (np.where(w[idx] > 0, d, np.inf)).min(axis=1) < 1e-9
        ok[idx[near]] = False
        res = r[None, :] - d - b[idx, None]
        JW = np.swapaxes(J, 1, 2) * w[idx, None, :]                            # (k, s, n)
        H = JW @ J
        g = (JW @ res[:, :, None])[:, :, 0]
        det_ok = np.abs(np.linalg.det(H)) > 0
        ok[idx[~det_ok]] = False
        good = det_ok & ~near
        step = np.zeros_like(g)
        if good.any():
            step[good] = np.linalg.solve(H[good], g[good][:, :, None])[:, :, 0]
        if known_height:
            p[idx, :2] += step[:, :2]
        else:
            p[idx] += step[:, :3]
        b[idx] += step[:, -1]
        done = (step * step).sum(axis=1) < tol_m * tol_m
        active[idx[done & good]] = False
    # as gauss_newton: the normal matrix at the result must be well conditioned
    idx = np.flatnonzero(ok)
    if idx.size:
        J, _ = _jacobians(a, p[idx], known_height)
        H = (np.swapaxes(J, 1, 2) * w[idx, None, :]) @ J
        ev = np.linalg.eigvalsh(H)
        ok[idx[ev[:, 0] <= 1e-12 * ev[:, -1]]] = False
    return p, b, ok


def locate_many(anchors: np.ndarray, rho: np.ndarray, masks: np.ndarray, *, known_height_m: float | None = None,
                sigma_m: float = 1.0, bounds: tuple[np.ndarray, np.ndarray] | None = None) -> list[Fix | None]:
    """:func:`locate` of many subsets (``masks``, (m, n)) of the same links: each subset's
    closed form, then one batched Gauss-Newton of all (:func:`gauss_newton_many`); equal to
    :func:`locate` to rounding.  None for a subset that has no root or whose Gauss-Newton
    fails (where :func:`locate` raises :class:`GeometryError`)."""
    a = np.asarray(anchors, float)
    r = np.asarray(rho, float)
    masks = np.asarray(masks, bool).reshape(-1, len(r))
    known = known_height_m is not None
    need = 3 if known else 4
    # every subset's closed form, the subsets of one size at once (each one's links in order,
    # so that the stack holds exactly the systems locate would solve one by one)
    finite = np.isfinite(a).all(axis=1) & np.isfinite(r)
    if not finite.all():            # a link without a range: no subset holding it is solved, and
        a, r = np.where(finite[:, None], a, 0.0), np.where(finite, r, 0.0)   # the others weigh it 0
    p0, b0 = np.zeros((len(masks), 3)), np.zeros(len(masks))
    found = np.zeros(len(masks), bool)
    counts = masks.sum(axis=1)
    usable = (counts >= need) & ~(masks & ~finite).any(axis=1)
    for c in np.unique(counts[usable]):
        group = np.flatnonzero(usable & (counts == c))
        links = np.nonzero(masks[group])[1].reshape(group.size, c)
        p0[group], b0[group], why = _closed_form_rows(a[links], r[links], known_height_m, bounds)
        found[group] = why == 0
    rows = np.flatnonzero(found).tolist()
    out: list[Fix | None] = [None] * len(masks)
    if not rows:
        return out
    pos, bias, ok = gauss_newton_many(a, r, masks[rows], p0[rows], b0[rows], sigma_m, known_height=known)
    method = ("known_height" if known else "bancroft") + "+gauss_newton"
    n_state = 3 if known else 4
    good = [j for j in range(len(rows)) if ok[j]]
    if not good:
        return out
    J, d = _jacobians(a, pos[good], known)
    w = masks[[rows[j] for j in good]].astype(float) / float(sigma_m) ** 2
    cov_s = np.linalg.inv((np.swapaxes(J, 1, 2) * w[:, None, :]) @ J)
    for g, j in enumerate(good):
        mk = masks[rows[j]]
        cov = np.zeros((3, 3))
        cov[:n_state - 1, :n_state - 1] = cov_s[g, :n_state - 1, :n_state - 1]
        out[rows[j]] = Fix(pos[j].copy(), float(bias[j]), cov, r[mk] - d[g, mk] - bias[j], method)
    return out


def gdop(anchors: np.ndarray, p: np.ndarray, known_height: bool = False) -> float:
    """Geometric dilution of precision ``sqrt(trace((H^T H)^-1))`` over position and bias."""
    a = np.asarray(anchors, float)
    J, _ = _jacobian(a, np.asarray(p, float), known_height)
    H = J.T @ J
    if np.linalg.cond(H) > 1e12:
        raise GeometryError("degenerate geometry: GDOP is unbounded")
    return float(np.sqrt(np.trace(np.linalg.inv(H))))


def locate(anchors: np.ndarray, rho: np.ndarray, *, known_height_m: float | None = None,
           sigma_m: np.ndarray | float = 1.0, bounds: tuple[np.ndarray, np.ndarray] | None = None,
           refine: bool = True) -> Fix:
    """Closed form (Bancroft, or the known-height solution) then Gauss-Newton.

    The solver of choice for a node: with ``known_height_m`` it needs 3 anchors,
    otherwise 4.
    """
    if known_height_m is None:
        p, b = bancroft(anchors, rho, bounds)
        method = "bancroft"
    else:
        p, b = solve_known_height(anchors, rho, known_height_m, bounds)
        method = "known_height"
    a, r = _check(anchors, rho, 3 if known_height_m is not None else 4)
    if not refine:
        J, d = _jacobian(a, p, known_height_m is not None)
        w = 1.0 / np.broadcast_to(np.asarray(sigma_m, float), r.shape) ** 2
        cov_s = np.linalg.pinv((J.T * w) @ J)
        cov = np.zeros((3, 3))
        k = J.shape[1] - 1
        cov[:k, :k] = cov_s[:k, :k]
        return Fix(p, b, cov, r - d - b, method)
    fix = gauss_newton(a, r, p, b, sigma_m, known_height=known_height_m is not None)
    return Fix(fix.position_m, fix.bias_m, fix.cov_m2, fix.residuals_m, method + "+gauss_newton")
