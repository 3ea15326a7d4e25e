"""Classic UWB pulses, for comparison with the B-spline design.

* Gaussian n-th derivative: ``g(t) = d^n/dt^n exp(-t^2 / (2 sigma^2))`` with
  ``|G(f)|^2 = 2 pi sigma^2 (2 pi f)^(2n) exp(-(2 pi f sigma)^2)``.
* Modified Hermite pulses (Ghavami, Michael & Kohno 2002): Hermite functions
  ``h_n(t / tau)``, mutually orthogonal for a common ``tau``.  A Hermite function
  is its own Fourier transform up to ``(-j)^n``, so
  ``|H_n(f)|^2 = 2 pi tau^2 h_n(2 pi f tau)^2``.

Spectra are given up to a constant factor (NESP does not depend on scale).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import eval_hermite, gammaln

from common.pulses.spectrum import BinGrid, nesp_from_bins

__all__ = ["gaussian_derivative_energy", "hermite_energy", "hermite_function",
           "best_gaussian_derivative", "best_hermite_set"]


def gaussian_derivative_energy(f_hz: np.ndarray, sigma_s: float, n: int) -> np.ndarray:
    """``|G(f)|^2`` of the n-th derivative of a Gaussian of std ``sigma_s`` (relative units)."""
    w = 2 * np.pi * np.asarray(f_hz) * sigma_s
    return w ** (2 * n) * np.exp(-w ** 2)


def hermite_function(x: np.ndarray, n: int) -> np.ndarray:
    """Normalized Hermite function ``h_n(x) = H_n(x) exp(-x^2/2) / sqrt(2^n n! sqrt(pi))``."""
    x = np.asarray(x, dtype=float)
    lognorm = 0.5 * (n * np.log(2) + gammaln(n + 1) + 0.5 * np.log(np.pi))
    return eval_hermite(n, x) * np.exp(-x ** 2 / 2 - lognorm)


def hermite_energy(f_hz: np.ndarray, tau_s: float, n: int) -> np.ndarray:
    """``|H(f)|^2`` of ``h_n(t / tau)`` (relative units)."""
    return hermite_function(2 * np.pi * np.asarray(f_hz) * tau_s, n) ** 2


def _nesp(energy_fn, grid: BinGrid) -> float:
    e = grid.average(energy_fn(grid.nodes_hz.ravel()))
    return float(nesp_from_bins(e, grid)[0])


def _argmax_log_grid(fun, lo: float, hi: float, n_grid: int = 60) -> tuple[float, float]:
    """Maximize a scalar function of a width: log-spaced grid, then bounded refinement.

    The NESP of a classic pulse against its width has several local maxima
    (the FCC mask's steps), so a grid comes first.
    """
    xs = np.geomspace(lo, hi, n_grid)
    vals = np.array([fun(x) for x in xs])
    i = int(np.argmax(vals))
    a, b = xs[max(i - 1, 0)], xs[min(i + 1, n_grid - 1)]
    res = minimize_scalar(lambda x: -fun(x), bounds=(a, b), method="bounded",
                          options={"xatol": 1e-4 * xs[i]})
    return (res.x, -res.fun) if -res.fun >= vals[i] else (xs[i], vals[i])


def best_gaussian_derivative(grid: BinGrid, n: int = 5,
                             sigma_range_s: tuple[float, float] = (10e-12, 1e-9)) -> tuple[float, float]:
    """Width maximizing the NESP of the n-th Gaussian derivative; returns (sigma_s, nesp)."""
    sig_ps, val = _argmax_log_grid(
        lambda s: _nesp(lambda f: gaussian_derivative_energy(f, s * 1e-12, n), grid),
        sigma_range_s[0] * 1e12, sigma_range_s[1] * 1e12)
    return sig_ps * 1e-12, float(val)


def best_hermite_set(grid: BinGrid, orders: tuple[int, ...] = (1, 2, 3, 4),
                     tau_range_s: tuple[float, float] = (5e-12, 2e-9)) -> tuple[float, np.ndarray]:
    """Common ``tau`` maximizing the mean NESP of an orthogonal set of modified Hermite pulses.

    Returns (tau_s, nesp per order).
    """
    def per_order(tau_ps):
        return np.array([_nesp(lambda f: hermite_energy(f, tau_ps * 1e-12, n), grid) for n in orders])

    tau_ps, _ = _argmax_log_grid(lambda t: per_order(t).mean(),
                                 tau_range_s[0] * 1e12, tau_range_s[1] * 1e12)
    return tau_ps * 1e-12, per_order(tau_ps)
