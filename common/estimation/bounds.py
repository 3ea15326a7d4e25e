"""Cramer-Rao bound of the ToA and the position error bound ([Sahinoglu], docs/references.md).

* ToA: ``var(tau) >= 1 / (8 pi^2 beta^2 SNR)`` with the effective bandwidth
  ``beta^2 = int f^2 |P(f)|^2 df / int |P(f)|^2 df`` and ``SNR = E / N0`` of the
  first path (E its energy over the whole observation, N0 the one-sided noise
  PSD).  The Fisher information of a delay in white noise of two-sided PSD
  ``N0 / 2`` is ``(2 / N0) int (2 pi f)^2 |P(f)|^2 df = 8 pi^2 beta^2 E / N0``.
  (Writing ``SNR = 2 E / N0`` in the same formula, as some texts do, is a
  factor 2 too optimistic, and our matched-filter test lands 1.4x above it at
  every SNR, which is the square root of that 2.)
* Position (Shen & Win 2010): ``J = sum_k (8 pi^2 beta^2 SNR_k / c^2) u_k u_k^T``
  over the state ``(position, bias)``; ``PEB = sqrt(trace of the position block
  of J^-1)``.  With the height known the state is ``(x, y, bias)``.
"""

from __future__ import annotations

import numpy as np

from common.propagation.channel import C_M_S
from common.estimation.position import GeometryError

__all__ = ["effective_bandwidth_hz", "crlb_toa_s", "peb_m"]


def effective_bandwidth_hz(f_hz: np.ndarray, energy_spectrum: np.ndarray) -> float:
    """RMS bandwidth ``beta`` (Hz) from a one-sided energy spectrum on a uniform grid."""
    f = np.asarray(f_hz, float)
    e = np.asarray(energy_spectrum, float)
    return float(np.sqrt(np.sum(f ** 2 * e) / np.sum(e)))


def crlb_toa_s(beta_hz: float, snr_linear: np.ndarray | float) -> np.ndarray:
    """Standard deviation bound of the ToA (s) for ``SNR = E / N0`` of the first path (linear)."""
    snr = np.asarray(snr_linear, float)
    if np.any(snr <= 0):
        raise ValueError("SNR must be > 0")
    return 1.0 / np.sqrt(8 * np.pi ** 2 * beta_hz ** 2 * snr)


def peb_m(anchors: np.ndarray, p: np.ndarray, beta_hz: float, snr_linear: np.ndarray | float,
          known_height: bool = False) -> float:
    """Position error bound (m) with the clock bias as a nuisance state.

    Parameters
    ----------
    anchors : ndarray, shape (n, 3)
    p : ndarray, shape (3,)
    snr_linear : float or ndarray, shape (n,)
        ``E / N0`` of each link's first path.
    """
    a = np.asarray(anchors, float)
    diff = np.asarray(p, float) - a
    u = diff / np.linalg.norm(diff, axis=1)[:, None]
    if known_height:
        u = u[:, :2]
    g = np.column_stack([u, np.ones(a.shape[0])])         # d rho / d (position, bias)
    snr = np.broadcast_to(np.asarray(snr_linear, float), (a.shape[0],))
    w = 8 * np.pi ** 2 * beta_hz ** 2 * snr / C_M_S ** 2
    J = (g.T * w) @ g
    if np.linalg.cond(J) > 1e14:
        raise GeometryError("degenerate geometry: the Fisher information is singular")
    k = g.shape[1] - 1
    return float(np.sqrt(np.trace(np.linalg.inv(J)[:k, :k])))
