"""Cardinal B-splines: the basis functions of the pulse design (paper, eq. 1).

``phi_m(t)`` is the cardinal B-spline of order ``m`` (degree ``m - 1``) with knot
spacing ``T``, supported on ``[0, m T]``.  Its Fourier transform is

    Phi_m(f) = T * sinc(f T)**m * exp(-j pi f m T)          ([Matsuo], docs/references.md)

with ``sinc(x) = sin(pi x) / (pi x)``.  A pulse ``sum_k c_k phi_m(t - k T)`` has the
spectrum ``Phi_m(f) * C(f)`` with ``C(f) = sum_k c_k exp(-j 2 pi f k T)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["bspline", "bspline_spectrum", "gram_matrix", "pulse_spectrum", "pulse_waveform"]


def bspline(x: np.ndarray, order: int) -> np.ndarray:
    """Cardinal B-spline ``N_m(x)`` with unit knot spacing, support ``[0, m]``.

    Cox-de Boor recursion for uniform knots,
    ``N_m(x) = (x N_{m-1}(x) + (m - x) N_{m-1}(x - 1)) / (m - 1)``,
    starting from the unit box ``N_1 = 1 on [0, 1)``; non-negative and stable.

    Parameters
    ----------
    x : ndarray
        Abscissa in knot units.
    order : int
        Order ``m >= 1`` (``m = 1`` is the unit box).
    """
    if order < 1:
        raise ValueError("B-spline order must be >= 1")
    x = np.asarray(x, dtype=float)
    # values of N_1(x - j) for j = 0 .. m-1, then raise the order in place
    shifts = x[..., None] - np.arange(order)
    n = ((shifts >= 0) & (shifts < 1)).astype(float)
    for k in range(2, order + 1):
        u = shifts[..., : order - k + 1]
        n = (u * n[..., : order - k + 1] + (k - u) * n[..., 1: order - k + 2]) / (k - 1)
    return n[..., 0]


def bspline_spectrum(f_hz: np.ndarray, order: int, knot_s: float) -> np.ndarray:
    """Fourier transform ``Phi_m(f)`` of ``phi_m(t) = N_m(t / T)`` (seconds, complex)."""
    f = np.asarray(f_hz, dtype=float)
    return knot_s * np.sinc(f * knot_s) ** order * np.exp(-1j * np.pi * f * order * knot_s)


def pulse_spectrum(f_hz: np.ndarray, coeffs: np.ndarray, order: int, knot_s: float) -> np.ndarray:
    """Spectrum of ``sum_k c_k phi_m(t - k T)``.

    Parameters
    ----------
    f_hz : ndarray, shape (n_f,)
    coeffs : ndarray, shape (n_basis,) or (n_pulses, n_basis), volts
    Returns
    -------
    ndarray, shape (n_f,) or (n_pulses, n_f), V s
    """
    f = np.asarray(f_hz, dtype=float)
    c = np.atleast_2d(coeffs)
    k = np.arange(c.shape[1])
    steer = np.exp(-2j * np.pi * np.outer(k, f) * knot_s)        # (n_basis, n_f)
    out = (c @ steer) * bspline_spectrum(f, order, knot_s)
    return out[0] if np.ndim(coeffs) == 1 else out


def gram_matrix(n_basis: int, order: int, knot_s: float) -> np.ndarray:
    """Gram matrix ``G[i, j] = integral phi_m(t - iT) phi_m(t - jT) dt`` (s).

    Closed form: ``G[i, j] = T * N_{2m}(m + i - j)`` (the autocorrelation of a
    B-spline is the B-spline of twice the order).
    """
    lag = np.arange(n_basis)[:, None] - np.arange(n_basis)[None, :]
    return knot_s * bspline(order + lag.astype(float), 2 * order)


def pulse_waveform(t_s: np.ndarray, coeffs: np.ndarray, order: int, knot_s: float) -> np.ndarray:
    """Evaluate ``sum_k c_k phi_m(t - kT)`` at times ``t_s``; shape as :func:`pulse_spectrum`."""
    t = np.asarray(t_s, dtype=float) / knot_s
    c = np.atleast_2d(coeffs)
    basis = np.stack([bspline(t - k, order) for k in range(c.shape[1])])   # (n_basis, n_t)
    out = c @ basis
    return out[0] if np.ndim(coeffs) == 1 else out
