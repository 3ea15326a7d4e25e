"""Measured PSD and normalized effective signal power (NESP, the paper's eq. 3).

Convention (stated in every report that quotes a NESP):

* the band is ``0 .. f_max_hz`` (12 GHz by default), cut into 1 MHz resolution
  bins ``[k, k+1)`` MHz, the way 47 CFR 15.521 measures the average limit;
* the pulse's energy spectrum is averaged over each bin with 3-point
  Gauss-Legendre quadrature;
* the pulse is scaled until its bin-averaged PSD first touches the mask; NESP is
  then the in-band power over the mask's power, ``sum_k E_k / max_k(E_k / M_k) / sum_k M_k``;
* the band below 960 MHz is counted at the level the mask gives it
  (-41.3 dBm/MHz for the masks built with ``below_960="nesp"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.pulses.masks import Mask

__all__ = ["BinGrid", "bin_grid", "nesp_from_bins", "dtft", "nesp_of_samples", "CONVENTION"]

CONVENTION = ("NESP over 0..{fmax:g} GHz, PSD averaged over each 1 MHz bin [k, k+1) MHz "
              "(3-point Gauss-Legendre), pulse scaled to touch the mask, band below 960 MHz "
              "counted at the mask's level there ({low:.1f} dBm/MHz)")

_GL_X = np.array([-np.sqrt(3 / 5), 0.0, np.sqrt(3 / 5)])
_GL_W = np.array([5 / 18, 8 / 18, 5 / 18])


@dataclass(frozen=True)
class BinGrid:
    """Resolution bins and their quadrature nodes.

    Attributes
    ----------
    centers_hz : ndarray, shape (n_bins,)
    nodes_hz : ndarray, shape (n_bins, 3)
    weights : ndarray, shape (3,), summing to 1 (bin average)
    mask_mw : ndarray, shape (n_bins,), the mask's limit in each bin (mW/MHz)
    """

    centers_hz: np.ndarray
    nodes_hz: np.ndarray
    weights: np.ndarray
    mask_mw: np.ndarray
    rbw_hz: float

    def average(self, values_at_nodes: np.ndarray) -> np.ndarray:
        """Average values given at the nodes, shape (..., n_bins * 3), over each bin."""
        v = np.asarray(values_at_nodes)
        v = v.reshape(v.shape[:-1] + self.nodes_hz.shape)
        return v @ self.weights


def bin_grid(mask: Mask, f_max_hz: float = 12e9, rbw_hz: float = 1e6,
             f_min_hz: float = 0.0) -> BinGrid:
    """Bins ``[f_min + k rbw, f_min + (k+1) rbw)`` up to ``f_max_hz``, with their mask limit."""
    if f_max_hz <= f_min_hz or rbw_hz <= 0:
        raise ValueError("need f_max_hz > f_min_hz and rbw_hz > 0")
    n = int(round((f_max_hz - f_min_hz) / rbw_hz))
    lo = f_min_hz + rbw_hz * np.arange(n)
    centers = lo + rbw_hz / 2
    nodes = centers[:, None] + (rbw_hz / 2) * _GL_X[None, :]
    return BinGrid(centers, nodes, _GL_W.copy(), mask.limit_mw_per_mhz(centers), rbw_hz)


def nesp_from_bins(energy_bins: np.ndarray, grid: BinGrid) -> tuple[np.ndarray, np.ndarray]:
    """NESP of one or several pulses from their bin-averaged energy spectra.

    Parameters
    ----------
    energy_bins : ndarray, shape (n_bins,) or (n_pulses, n_bins)
        Bin-averaged ``|P(f)|^2`` in any linear unit (NESP is scale free).

    Returns
    -------
    nesp : ndarray, shape () or (n_pulses,)
    worst_bin : ndarray of int, index of the bin that touches the mask
    """
    e = np.asarray(energy_bins, dtype=float)
    ratio = e / grid.mask_mw
    worst = np.argmax(ratio, axis=-1)
    peak = np.take_along_axis(ratio, worst[..., None], axis=-1)[..., 0] if e.ndim > 1 \
        else ratio[worst]
    if np.any(peak <= 0):
        raise ValueError("pulse has no energy in the band")
    return e.sum(axis=-1) / peak / grid.mask_mw.sum(), worst


def dtft(samples: np.ndarray, fs_hz: float, f_hz: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Continuous-time Fourier transform estimate of sampled waveforms (V s).

    ``X(f) = (1/fs) sum_n x[n] exp(-j 2 pi f n / fs)``; exact for band-limited
    signals and accurate to the aliasing level otherwise.

    Parameters
    ----------
    samples : ndarray, shape (n,) or (n_pulses, n)
    f_hz : ndarray, shape (n_f,)
    """
    x = np.atleast_2d(np.asarray(samples, dtype=float))
    f = np.asarray(f_hz, dtype=float).ravel()
    n = np.arange(x.shape[1])
    out = np.empty((x.shape[0], f.size), dtype=complex)
    for s in range(0, f.size, chunk):
        ph = np.exp(-2j * np.pi * np.outer(n, f[s:s + chunk]) / fs_hz)
        out[:, s:s + chunk] = x @ ph
    out /= fs_hz
    return out[0] if np.ndim(samples) == 1 else out


def nesp_of_samples(samples: np.ndarray, fs_hz: float, grid: BinGrid) -> np.ndarray:
    """NESP of sampled waveforms (shape (n,) or (n_pulses, n)) under ``grid``."""
    spec = dtft(samples, fs_hz, grid.nodes_hz.ravel())
    return nesp_from_bins(grid.average(np.abs(spec) ** 2), grid)[0]
