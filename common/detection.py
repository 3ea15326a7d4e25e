"""Human-body detection on a link, from received samples only (the paper, sec. III.C).

1. **Direct-path transfer function.**  From the link's ISI-free symbol response
   (:func:`common.toa.symbol_response`) take a tapered window that starts just
   before the estimated ToA and holds the direct pulse; divide its spectrum by
   the known received pulse (the anchor's pulse through the front end) over
   the band where the pulse is strong.  The ToA's linear phase is removed.
2. **Features**, on a window at the first arrival the receiver found, against
   the range and clock bias implied by the robot's fix from its other links:
   * ``excess_att_db``: mean over the band of ``-20 log10 |H / H_fs|``, where
     ``H_fs = g / d`` is the free-space gain at that range (``g`` the anchor's
     transmit amplitude);
   * ``phase_nl_rad``: RMS residual of a magnitude-weighted linear fit to the
     unwrapped phase of ``H``;
   * ``excess_delay_m``: how much later than expected the receiver's ToA is
     (``c (toa - toa_expected)``).  A body hides the direct path and the ToA
     locks on a later one; a wall only delays it by ``(sqrt(eps) - 1) t``.
3. **Decision.**  A logistic score ``w0 + w . features`` (weights in
   :class:`DetectorParams`; ``bench/detection.py`` also fits them);
   ``confidence`` is the logistic of that score.  ``human = confidence >= 0.5``.

Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LinkFeatures", "DetectorParams", "transfer_function", "link_features", "spectrum_stats",
           "features_from_stats", "classify", "score"]


@dataclass(frozen=True)
class DetectorParams:
    """Decision rule ``score = w0 + w_att att_db + w_phase phase_rad + w_delay delay_m``.

    The default weights are the logistic regression of ``bench/detection.py``
    (seed 11, its training half: 30 trials per case and SNR, 0-30 dB, in the
    default room with CM1 diffuse multipath and first-order reflections), with
    ``w0`` then moved so that 5 % of the not-human training trials from 10 dB up
    score above 0 (the bench's ``calibrated_pfa5`` rule).  On the bench's test
    half from 10 dB up it calls a brick wall a body in 2-8 of 30 trials, never a
    door or a clear link, and finds 22-29 of 30 bodies (alone, behind the door,
    behind the wall).
    The phase weight comes out negative: in this room the anchors' own echoes
    inside the window make a clear link's phase more irregular than a shadowed
    one's (docs/detection.md).  The rule is fitted to emulated links: a team with
    measured links should refit it (``bench/detection.py`` shows how).  The
    confidence is a score, not a calibrated probability.
    """

    w0: float = -3.576
    w_att: float = 0.412
    w_phase: float = -1.407
    w_delay: float = 1.103
    f_lo_hz: float = 3.5e9
    f_hi_hz: float = 10.0e9
    window_s: float = 1.6e-9
    pre_s: float = 0.15e-9


@dataclass(frozen=True)
class LinkFeatures:
    """What the detector measured on one link."""

    excess_att_db: float
    phase_nl_rad: float
    excess_delay_m: float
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


def score(excess_att_db: float, phase_nl_rad: float, excess_delay_m: float,
          params: DetectorParams = DetectorParams()) -> float:
    """Logistic score (log-odds) of a body on the link."""
    return (params.w0 + params.w_att * excess_att_db + params.w_phase * phase_nl_rad
            + params.w_delay * excess_delay_m)


def classify(excess_att_db: float, phase_nl_rad: float, excess_delay_m: float = 0.0,
             params: DetectorParams = DetectorParams()) -> tuple[float, bool]:
    """Posterior probability of a body on the link, and the decision."""
    s = score(excess_att_db, phase_nl_rad, excess_delay_m, params)
    conf = float(1 / (1 + np.exp(-np.clip(s, -50, 50))))
    return conf, conf >= 0.5


def spectrum_stats(f: np.ndarray, h: np.ndarray) -> tuple[float, float]:
    """What the features need from a transfer function, independent of the range.

    Returns ``(mean over the band of -20 log10 |H|, phase residual in rad)``; the
    excess attenuation is the first plus ``20 log10`` of the expected gain.
    """
    mag = np.maximum(np.abs(h), 1e-300)
    return float(np.mean(-20 * np.log10(mag))), _phase_residual(f, h)


def features_from_stats(att_raw_db: float, phase_nl_rad: float, expected_gain: float,
                        excess_delay_m: float = 0.0, params: DetectorParams = DetectorParams()) -> LinkFeatures:
    """Features and decision from :func:`spectrum_stats` and the expected free-space gain."""
    if expected_gain <= 0:
        raise ValueError("expected_gain must be > 0")
    att = att_raw_db + 20 * float(np.log10(expected_gain))
    conf, human = classify(att, phase_nl_rad, excess_delay_m, params)
    return LinkFeatures(att, phase_nl_rad, excess_delay_m, conf, human)


def link_features(f: np.ndarray, h: np.ndarray, expected_gain: float, excess_delay_m: float = 0.0,
                  params: DetectorParams = DetectorParams()) -> LinkFeatures:
    """Features and decision for one link.

    ``expected_gain`` is the free-space amplitude expected at the estimated
    range (transmit amplitude over distance, same units as ``h``);
    ``excess_delay_m`` the measured ToA's lateness against that range.
    """
    return features_from_stats(*spectrum_stats(f, h), expected_gain, excess_delay_m, params)
