"""Orthogonal B-spline UWB pulses under a spectral mask (the paper, sec. III.A).

Each pulse is ``psi_l(t) = sum_k c[l, k] phi_m(t - k T)`` (eq. 1).  The design
maximizes the spectral efficiency ``xi_l`` (NESP, eq. 3) of every pulse subject
to (eq. 2):

* the bin-averaged PSD under the mask after power scaling,
* zero DC, ``sum_k c[l, k] = 0``,
* orthogonality with equal energy, ``c_l^T G c_p = E_s delta_lp`` (``G`` is the
  B-spline Gram matrix).

Method (``"slsqp"``): pulses are designed one after the other.  Given the pulses
already fixed, the zero-DC and orthogonality constraints on the next one are
linear, so the search runs over a basis of their null space and every iterate is
exactly orthogonal.  SLSQP maximizes the in-band energy subject to the mask on a
working set of bins (every ``coarse_step``-th bin plus all bins near each mask
edge); bins of the full 1 MHz grid that end up above the mask are added and the
problem is solved again (cutting planes) until the full grid is clean.  Several
random starts are tried per pulse, and a final round re-optimizes each pulse
against all the others, which lifts the pulses designed first.

Method (``"ga"``): the paper's baseline, a real-coded genetic algorithm
(tournament selection, blend crossover, Gaussian mutation, elitism) over the
same null-space coordinates, with NESP as the fitness.

Everything here is pure: numpy in, numpy out, randomness from an explicit
``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.linalg import null_space
from scipy.optimize import linprog, minimize

from common.pulses.bspline import gram_matrix, pulse_spectrum, pulse_waveform
from common.pulses.masks import Mask, psd_dbm_per_mhz
from common.pulses.spectrum import BinGrid, bin_grid, nesp_from_bins

__all__ = [
    "BasisSpec",
    "PulseSet",
    "design_pulses",
    "single_pulse_lp_bound",
    "Progress",
]

#: ``progress(stage, done, total)``; called from the design loop, never required.
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class BasisSpec:
    """B-spline basis: ``n_basis`` shifted splines of order ``order``, knot step ``knot_s``.

    The pulse lasts ``(n_basis + order - 1) * knot_s`` seconds.
    """

    order: int
    n_basis: int
    knot_s: float

    def __post_init__(self) -> None:
        if self.order < 2:
            raise ValueError("B-spline order must be >= 2 (order 1 has an unbounded spectrum tail)")
        if self.n_basis < 2:
            raise ValueError("need at least 2 basis functions for a zero-DC pulse")
        if not self.knot_s > 0:
            raise ValueError("knot_s must be > 0")

    @property
    def duration_s(self) -> float:
        """Support of every pulse (s)."""
        return (self.n_basis + self.order - 1) * self.knot_s

    @classmethod
    def for_duration(cls, order: int, n_basis: int, duration_s: float) -> "BasisSpec":
        """The basis whose pulses last exactly ``duration_s``."""
        return cls(order, n_basis, duration_s / (n_basis + order - 1))


@dataclass(frozen=True)
class PulseSet:
    """A designed set of pulses.

    Attributes
    ----------
    basis : BasisSpec
    coefficients : ndarray, shape (n_pulses, n_basis), volts
        Each pulse has energy ``E_s``; see :meth:`energy_v2s`.
    mask : Mask
    f_max_hz : float
    nesp : ndarray, shape (n_pulses,)
    method : str
    info : dict
        Solver details (timings, restarts, bound).
    """

    basis: BasisSpec
    coefficients: np.ndarray
    mask: Mask
    f_max_hz: float
    nesp: np.ndarray
    method: str
    info: dict = field(default_factory=dict)

    @property
    def n_pulses(self) -> int:
        return self.coefficients.shape[0]

    def gram(self) -> np.ndarray:
        """``<psi_l, psi_p>`` (V^2 s), shape (n_pulses, n_pulses)."""
        g = gram_matrix(self.basis.n_basis, self.basis.order, self.basis.knot_s)
        return self.coefficients @ g @ self.coefficients.T

    def energy_v2s(self) -> np.ndarray:
        """Energy of each pulse (V^2 s)."""
        return np.diag(self.gram()).copy()

    def orthogonality(self) -> np.ndarray:
        """Normalized cross-correlation ``<psi_l, psi_p> / E_s``."""
        g = self.gram()
        d = np.sqrt(np.diag(g))
        return g / np.outer(d, d)

    def spectrum(self, f_hz: np.ndarray) -> np.ndarray:
        """Pulse spectra (V s), shape (n_pulses, n_f)."""
        b = self.basis
        return pulse_spectrum(f_hz, self.coefficients, b.order, b.knot_s)

    def waveforms(self, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """Sample the pulses on ``t = n / fs``, covering the whole support.

        Returns
        -------
        t_s : ndarray, shape (n_t,)
        v : ndarray, shape (n_pulses, n_t), volts
        """
        n_t = int(np.ceil(self.basis.duration_s * fs_hz)) + 1
        t = np.arange(n_t) / fs_hz
        return t, pulse_waveform(t, self.coefficients, self.basis.order, self.basis.knot_s)

    def psd_dbm(self, grid: BinGrid, prf_hz: float, load_ohm: float = 50.0) -> np.ndarray:
        """Bin-averaged PSD of each pulse train (dBm/MHz), shape (n_pulses, n_bins)."""
        e = grid.average(np.abs(self.spectrum(grid.nodes_hz.ravel())) ** 2)
        return psd_dbm_per_mhz(e, prf_hz, load_ohm)

    def mask_excess_db(self, grid: BinGrid, prf_hz: float, load_ohm: float = 50.0) -> np.ndarray:
        """Worst PSD-minus-mask of each pulse over the grid (dB)."""
        lim = 10 * np.log10(grid.mask_mw)
        return (self.psd_dbm(grid, prf_hz, load_ohm) - lim).max(axis=1)

    def scaled_to_mask(self, prf_hz: float, load_ohm: float = 50.0,
                       grid: BinGrid | None = None) -> "PulseSet":
        """Scale all pulses by one factor so the highest one just touches the mask.

        The pulses keep their equal energy; at ``prf_hz`` every pulse train is
        then at or under the mask and the worst one touches it.
        """
        grid = grid or bin_grid(self.mask, self.f_max_hz)
        excess = self.mask_excess_db(grid, prf_hz, load_ohm).max()
        factor = 10 ** (-excess / 20)
        info = dict(self.info, prf_hz=prf_hz, load_ohm=load_ohm)
        return PulseSet(self.basis, self.coefficients * factor, self.mask, self.f_max_hz,
                        self.nesp, self.method, info)


class _SpectralModel:
    """Precomputed real matrices giving the energy spectrum of coefficients on bins.

    ``E(f) = |Phi(f)|^2 |C(f)|^2 = (A_c(f) c)^2 + (A_s(f) c)^2`` with the B-spline
    envelope folded into the rows; spectra are normalized by ``T^2`` and the mask
    by its largest level so that the numbers are O(1).
    """

    def __init__(self, basis: BasisSpec, grid: BinGrid):
        self.grid = grid
        f = grid.nodes_hz                                     # (n_bins, 3)
        k = np.arange(basis.n_basis)
        env = np.abs(np.sinc(f * basis.knot_s)) ** basis.order   # |Phi| / T
        arg = 2 * np.pi * f[..., None] * k * basis.knot_s       # (n_bins, 3, n_basis)
        self.ac = env[..., None] * np.cos(arg)
        self.asn = env[..., None] * np.sin(arg)
        self.w = grid.weights
        self.mask = grid.mask_mw / grid.mask_mw.max()            # (n_bins,)
        q = np.einsum("g,bgk,bgl->kl", self.w, self.ac, self.ac) + \
            np.einsum("g,bgk,bgl->kl", self.w, self.asn, self.asn)
        self.q = q / self.mask.sum()                             # NESP = c^T q c at touch

    def energy(self, c: np.ndarray, bins: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Bin-averaged normalized energy, shape (..., n_bins_selected); c shape (..., n_basis)."""
        re = self.ac[bins] @ c.T if c.ndim > 1 else self.ac[bins] @ c
        im = self.asn[bins] @ c.T if c.ndim > 1 else self.asn[bins] @ c
        e = re ** 2 + im ** 2                                    # (nb, 3[, P])
        e = np.moveaxis(e, 1, -1) @ self.w                       # (nb[, P])
        return e.T if c.ndim > 1 else e

    def energy_jac(self, c: np.ndarray, bins: np.ndarray) -> np.ndarray:
        """d energy / d c on ``bins``, shape (n_bins_selected, n_basis)."""
        ac, asn = self.ac[bins], self.asn[bins]
        re = ac @ c
        im = asn @ c
        return 2 * np.einsum("g,bg,bgk->bk", self.w, re, ac) + \
            2 * np.einsum("g,bg,bgk->bk", self.w, im, asn)

    def nesp(self, c: np.ndarray) -> np.ndarray:
        """NESP on the full grid, c shape (n_basis,) or (n_pulses, n_basis)."""
        return nesp_from_bins(self.energy(c) * self.grid.mask_mw.max(), self.grid)[0]

    def peak_ratio(self, c: np.ndarray, bins=slice(None)) -> np.ndarray:
        return (self.energy(c, bins) / self.mask[bins]).max(axis=-1)


def _working_bins(grid: BinGrid, mask: Mask, coarse_step: int, edge_halfwidth_hz: float) -> np.ndarray:
    """Every ``coarse_step``-th bin plus every bin within ``edge_halfwidth_hz`` of a mask edge."""
    n = grid.centers_hz.size
    sel = np.zeros(n, bool)
    sel[::coarse_step] = True
    sel[-1] = True
    edges = list(mask.edges_hz) + [e for lo, hi, _ in mask.notches for e in (lo, hi)]
    for e in edges:
        sel |= np.abs(grid.centers_hz - e) <= edge_halfwidth_hz
    return np.flatnonzero(sel)


def _local_violators(ratio: np.ndarray, tol: float) -> np.ndarray:
    """Bins above ``1 + tol`` that are local maxima of the PSD/mask ratio."""
    above = ratio > 1 + tol
    if not above.any():
        return np.empty(0, int)
    left = np.r_[-np.inf, ratio[:-1]]
    right = np.r_[ratio[1:], -np.inf]
    peaks = above & (ratio >= left) & (ratio >= right)
    if not peaks.any():
        peaks = above
    return np.flatnonzero(peaks)


def _solve_one(model: _SpectralModel, basis_z: np.ndarray, z0: np.ndarray, work: np.ndarray,
               maxiter: int, tol: float = 1e-7) -> tuple[np.ndarray, int]:
    """Maximize in-band energy of ``c = basis_z z`` under the mask; returns (c, n_refinements)."""
    work = np.array(work)
    z = z0 / np.sqrt(model.peak_ratio(basis_z @ z0, work))
    qz = basis_z.T @ model.q @ basis_z
    rounds = 0
    for rounds in range(1, 8):
        m_w = model.mask[work]

        def fun(z):
            return -z @ qz @ z, -2 * qz @ z

        def cons(z):
            return 1.0 - model.energy(basis_z @ z, work) / m_w

        def cons_jac(z):
            return -(model.energy_jac(basis_z @ z, work) / m_w[:, None]) @ basis_z

        res = minimize(fun, z, jac=True, method="SLSQP",
                       constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac}],
                       options={"maxiter": maxiter, "ftol": 1e-10})
        z = res.x
        ratio = model.energy(basis_z @ z) / model.mask
        viol = _local_violators(ratio, tol)
        if viol.size == 0:
            break
        work = np.union1d(work, viol)
    c = basis_z @ z
    c = c / np.sqrt(model.peak_ratio(c))        # exact touch on the full grid
    return c, rounds


def _constraint_rows(gram: np.ndarray, fixed: list[np.ndarray]) -> np.ndarray:
    """Rows of the linear constraints on a new pulse: zero DC and orthogonality to ``fixed``."""
    rows = [np.ones(gram.shape[0])] + [gram @ c for c in fixed]
    return np.array(rows)


def _ga_one(model: _SpectralModel, basis_z: np.ndarray, rng: np.random.Generator, work: np.ndarray,
            pop_size: int, generations: int, progress: Callable[[int], None] | None) -> np.ndarray:
    """Genetic search for one pulse; fitness = NESP on the working bins."""
    d = basis_z.shape[1]
    m_w = model.mask[work]
    qz = basis_z.T @ model.q @ basis_z

    def fitness(pop):
        c = pop @ basis_z.T
        peak = (model.energy(c, work) / m_w).max(axis=1)
        return np.einsum("pi,ij,pj->p", pop, qz, pop) / peak

    pop = rng.standard_normal((pop_size, d))
    fit = fitness(pop)
    for g in range(generations):
        order = np.argsort(fit)[::-1]
        elite = pop[order[:2]]
        # tournament selection of parents
        a = rng.integers(0, pop_size, (pop_size, 2))
        parents = np.where((fit[a[:, 0]] > fit[a[:, 1]])[:, None], pop[a[:, 0]], pop[a[:, 1]])
        mates = parents[rng.permutation(pop_size)]
        alpha = 0.3
        lo, hi = np.minimum(parents, mates), np.maximum(parents, mates)
        span = hi - lo
        child = rng.uniform(lo - alpha * span, hi + alpha * span)
        mut = rng.random(child.shape) < 0.1
        scale = np.abs(child).mean(axis=1, keepdims=True)
        child = child + mut * rng.standard_normal(child.shape) * 0.2 * scale
        child[:2] = elite
        pop = child
        fit = fitness(pop)
        if progress:
            progress(g + 1)
    best = pop[np.argmax(fit)]
    c = basis_z @ best
    return c / np.sqrt(model.peak_ratio(c))


def design_pulses(n_pulses: int, basis: BasisSpec, mask: Mask, *, rng: np.random.Generator,
                  f_max_hz: float = 12e9, method: str = "slsqp", n_starts: int = 3,
                  maxiter: int = 400, coarse_step: int = 25, edge_halfwidth_hz: float = 15e6,
                  refine_rounds: int = 1, ga_population: int = 100, ga_generations: int = 300,
                  progress: Progress | None = None) -> PulseSet:
    """Design ``n_pulses`` mutually orthogonal, zero-DC, mask-compliant pulses.

    Parameters
    ----------
    n_pulses : int
        ``L``, the number of pulses (one per anchor transmitting at once).
    basis : BasisSpec
    mask : Mask
    rng : numpy.random.Generator
        Source of the random starts.
    f_max_hz : float
        Upper end of the NESP band (Hz).
    method : {"slsqp", "ga"}
    n_starts : int
        Random starts per pulse (``"slsqp"``).
    refine_rounds : int
        Rounds that re-optimize each pulse against all others (``"slsqp"``).

    Returns
    -------
    PulseSet
        Coefficients normalized to unit energy ``c^T G c / T = 1``; use
        :meth:`PulseSet.scaled_to_mask` for absolute volts.

    Raises
    ------
    ValueError
        If the basis has too few functions for ``n_pulses`` zero-DC orthogonal pulses.
    """
    if n_pulses < 1:
        raise ValueError("n_pulses must be >= 1")
    if basis.n_basis < n_pulses + 1:
        raise ValueError(f"{n_pulses} zero-DC orthogonal pulses need n_basis >= {n_pulses + 1}, "
                         f"got {basis.n_basis}")
    if method not in ("slsqp", "ga"):
        raise ValueError(f"unknown design method {method!r}; choose 'slsqp' or 'ga'")
    grid = bin_grid(mask, f_max_hz)
    model = _SpectralModel(basis, grid)
    work = _working_bins(grid, mask, coarse_step, edge_halfwidth_hz)
    gram = gram_matrix(basis.n_basis, basis.order, basis.knot_s) / basis.knot_s
    total = n_pulses * (n_starts if method == "slsqp" else ga_generations) + \
        (n_pulses * refine_rounds if method == "slsqp" else 0)
    done = 0

    def tick(stage):
        nonlocal done
        done += 1
        if progress:
            progress(stage, done, total)

    pulses: list[np.ndarray] = []
    refinements = 0
    for l in range(n_pulses):
        bz = null_space(_constraint_rows(gram, pulses))
        if method == "slsqp":
            best, r = _best_of_starts(model, bz, rng, work, maxiter, n_starts,
                                      lambda: tick(f"pulse {l + 1}/{n_pulses}"))
            refinements += r
        else:
            best = _ga_one(model, bz, rng, work, ga_population, ga_generations,
                           lambda g: tick(f"GA pulse {l + 1}/{n_pulses}"))
        pulses.append(best)
    if method == "slsqp":
        refinements += _refine(model, gram, pulses, work, maxiter, refine_rounds, lambda: tick("refine"))
    coeffs = np.array(pulses)
    coeffs /= np.sqrt(np.einsum("lk,kj,lj->l", coeffs, gram, coeffs))[:, None]
    info = {"working_bins": int(work.size),
            "n_starts": n_starts, "cutting_plane_solves": refinements}
    return PulseSet(basis, coeffs, mask, f_max_hz, model.nesp(coeffs), method, info)


def _best_of_starts(model, bz: np.ndarray, rng: np.random.Generator, work, maxiter: int, n_starts: int,
                    tick) -> tuple[np.ndarray, int]:
    """The best of ``n_starts`` random starts in the subspace ``bz`` (coefficients, and the
    cutting-plane solves they took)."""
    best, best_val, solves = None, -np.inf, 0
    for _ in range(n_starts):
        c, r = _solve_one(model, bz, rng.standard_normal(bz.shape[1]), work, maxiter)
        solves += r
        val = float(model.nesp(c))
        if val > best_val:
            best, best_val = c, val
        tick()
    return best, solves


def _refine(model, gram: np.ndarray, pulses: list, work, maxiter: int, rounds: int, tick) -> int:
    """Re-optimize each pulse in place against all the others, ``rounds`` times (keeping a
    result only if it is better); returns the cutting-plane solves taken."""
    solves = 0
    for _ in range(rounds):
        for l in range(len(pulses)):
            others = [c for p, c in enumerate(pulses) if p != l]
            bz = null_space(_constraint_rows(gram, others))
            z0 = bz.T @ pulses[l]                       # current pulse is feasible here
            c, r = _solve_one(model, bz, z0, work, maxiter)
            solves += r
            if model.nesp(c) > model.nesp(pulses[l]):
                pulses[l] = c
            tick()
    return solves


def single_pulse_lp_bound(basis: BasisSpec, mask: Mask, f_max_hz: float = 12e9,
                          n_positivity: int = 4000) -> float:
    """Upper bound on one pulse's NESP: a linear program over the autocorrelation.

    ``|C(f)|^2 = r_0 + 2 sum_n r_n cos(2 pi f n T)`` is linear in the
    autocorrelation ``r`` of the coefficients; maximizing the in-band energy
    subject to the mask, zero DC and ``|C(f)|^2 >= 0`` (on ``n_positivity`` points of
    one period) is an LP.  Any real coefficient vector has such an ``r``, so
    the LP optimum bounds the NESP of every pulse of this basis.
    """
    grid = bin_grid(mask, f_max_hz)
    n = np.arange(basis.n_basis)
    w = np.r_[1.0, 2.0 * np.ones(basis.n_basis - 1)]

    def rows(f):
        return w * np.cos(2 * np.pi * np.asarray(f)[..., None] * n * basis.knot_s)

    env2 = np.abs(np.sinc(grid.nodes_hz * basis.knot_s)) ** (2 * basis.order)
    a_bins = np.einsum("g,bg,bgn->bn", grid.weights, env2, rows(grid.nodes_hz))
    m = grid.mask_mw / grid.mask_mw.max()
    f_pos = np.linspace(0, 0.5 / basis.knot_s, n_positivity)
    a_ub = np.vstack([a_bins, -rows(f_pos)])
    b_ub = np.r_[m, np.zeros(n_positivity)]
    cost = -a_bins.sum(axis=0) / m.sum()
    for method in ("highs", "highs-ipm", "highs-ds"):      # fall back on numerical trouble
        res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=w[None, :], b_eq=[0.0],
                      bounds=[(None, None)] * basis.n_basis, method=method)
        if res.success:
            break
    else:
        raise RuntimeError(f"LP bound failed: {res.message}")
    return float(-res.fun)
