"""Human-body detection on a link, from received samples only (the paper, sec. III.C).

1. **Direct-path transfer function.**  From the link's ISI-free symbol response
   (:func:`common.toa.symbol_response`) take a tapered window that starts just
   before the estimated ToA and holds the direct pulse; divide its spectrum by
   the known received pulse (the anchor's pulse through the front end) over
   the band where the pulse is strong.  The ToA's linear phase is removed.
2. **Features.**
   * ``excess_att_db``: mean over the band of ``-20 log10 |H / H_fs|``, where
     ``H_fs = g / d`` is the free-space gain at the range ``d`` implied by the
     robot's own position estimate (``g`` the anchor's transmit amplitude).
   * ``phase_nl_rad``: RMS residual of a magnitude-weighted linear fit to the
     unwrapped phase of ``H``.
3. **Decision.**  A logistic score of both features (thresholds in
   :class:`DetectorParams`); ``confidence`` is the posterior probability of a
   body on the link under equal priors.  ``human = confidence >= 0.5``.

Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LinkFeatures", "DetectorParams", "transfer_function", "link_features", "classify"]


@dataclass(frozen=True)
class DetectorParams:
    """Decision rule ``score = (att - att0) / att_scale + (phase - ph0) / ph_scale``.

    ``att0`` sits between the 2-8 dB of doors and walls and the 20-50 dB of a
    body; the defaults come from ``bench/detection.py`` (see docs/detection.md).
    """

    att0_db: float = 14.0
    att_scale_db: float = 2.5
    phase0_rad: float = 0.6
    phase_scale_rad: float = 0.3
    f_lo_hz: float = 3.5e9
    f_hi_hz: float = 10.0e9
    window_s: float = 1.6e-9
    pre_s: float = 0.15e-9


@dataclass(frozen=True)
class LinkFeatures:
    """What the detector measured on one link."""

    excess_att_db: float
    phase_nl_rad: float
    confidence: float
    human: bool


def transfer_function(y: np.ndarray, fs_hz: float, toa_s: float, rx_pulse_spectrum,
                      params: DetectorParams = DetectorParams()) -> tuple[np.ndarray, np.ndarray]:
    """Direct-path transfer function from a symbol response.

    Parameters
    ----------
    y : ndarray
        Symbol response, sample 0 at the frame start.
    toa_s : float
        Estimated ToA of the direct path (s from the frame start).
    rx_pulse_spectrum : callable
        ``f_hz -> Psi(f) H_fe(f)`` of the anchor's pulse as received (V s).

    Returns
    -------
    f_hz : ndarray, shape (n_f,)
    h : ndarray, complex, shape (n_f,), with the delay ``toa_s`` removed
    """
    n0 = int(np.floor((toa_s - params.pre_s) * fs_hz))
    n_win = int(np.ceil(params.window_s * fs_hz))
    if n0 < 0 or n0 + n_win > y.size:
        raise ValueError("ToA too close to the edge of the symbol response for a transfer estimate")
    seg = y[n0:n0 + n_win]
    taper = np.ones(n_win)
    m = max(n_win // 8, 1)
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(m) / m)
    taper[:m] = ramp
    taper[-m:] = ramp[::-1]
    n_fft = 1 << int(np.ceil(np.log2(8 * n_win)))
    f = np.fft.rfftfreq(n_fft, 1 / fs_hz)
    band = (f >= params.f_lo_hz) & (f <= params.f_hi_hz)
    f = f[band]
    spec = np.fft.rfft(seg * taper, n_fft)[band] / fs_hz
    spec = spec * np.exp(2j * np.pi * f * (toa_s - n0 / fs_hz))     # remove the ToA delay
    return f, spec / rx_pulse_spectrum(f)


def _phase_residual(f: np.ndarray, h: np.ndarray) -> float:
    w = np.abs(h)
    ph = np.unwrap(np.angle(h))
    A = np.column_stack([np.ones_like(f), f - f.mean()])
    coef = np.linalg.lstsq(A * w[:, None], ph * w, rcond=None)[0]
    res = ph - A @ coef
    return float(np.sqrt(np.sum(w * res ** 2) / np.sum(w)))


def classify(excess_att_db: float, phase_nl_rad: float,
             params: DetectorParams = DetectorParams()) -> tuple[float, bool]:
    """Posterior probability of a body on the link, and the decision."""
    score = (excess_att_db - params.att0_db) / params.att_scale_db + \
        (phase_nl_rad - params.phase0_rad) / params.phase_scale_rad
    conf = float(1 / (1 + np.exp(-np.clip(score, -50, 50))))
    return conf, conf >= 0.5


def link_features(f: np.ndarray, h: np.ndarray, expected_gain: float,
                  params: DetectorParams = DetectorParams()) -> LinkFeatures:
    """Features and decision for one link.

    ``expected_gain`` is the free-space amplitude expected at the estimated
    range (transmit amplitude over distance, same units as ``h``).
    """
    if expected_gain <= 0:
        raise ValueError("expected_gain must be > 0")
    mag = np.maximum(np.abs(h), 1e-300)
    att = float(np.mean(-20 * np.log10(mag / expected_gain)))
    ph = _phase_residual(f, h)
    conf, human = classify(att, ph, params)
    return LinkFeatures(att, ph, conf, human)
