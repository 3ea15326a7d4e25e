"""Human-body detection on a link, from received samples only (the paper, sec. III.C).

1. **Direct-path transfer function.**  From the link's ISI-free symbol response
   (:func:`common.estimation.toa.symbol_response`) take a tapered window that starts just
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
   * ``peak_ratio_db``: the strongest matched-filter envelope peak in the
     30 ns after the first arrival, over the first arrival's own peak
     (:func:`peak_ratio_db`; the "first path to strongest path" ratio of UWB
     NLOS identification).  A slab leaves the first arrival the strongest; a
     body leaves its diffraction weaker than the multipath that goes round it.
3. **Decision.**  A likelihood-ratio test: a Gaussian over the four features
   per obstruction class, fitted on emulated links (:class:`DetectorParams`,
   ``bench/detection.py`` fits them); ``confidence`` is the logistic of the
   log likelihood ratio plus an operating-point offset.  ``human = confidence >= 0.5``.

Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import numpy as np

__all__ = ["LinkFeatures", "DetectorParams", "GaussianClass", "FEATURES", "fit_classes", "log_likelihood_ratio",
           "transfer_function", "transfer_functions", "spectrum_stats", "spectrum_stats_many", "linear_phase_fit",
           "linear_phase_fits", "peak_ratio_db", "excess_attenuation_db", "classify", "classify_many", "score",
           "scores"]


#: The feature vector, in this order, and the range each is clipped to before it is
#: scored (a wild window must not dominate a likelihood).
FEATURES = ("excess_att_db", "phase_nl_rad", "excess_delay_m", "peak_ratio_db")
FEATURE_LO = (-30.0, 0.0, -1.0, 0.0)
FEATURE_HI = (80.0, 6.0, 5.0, 40.0)


@dataclass(frozen=True)
class GaussianClass:
    """One obstruction class of the likelihood test: a Gaussian over :data:`FEATURES`."""

    label: str
    human: bool
    mean: tuple[float, ...]
    cov: tuple[tuple[float, ...], ...]


#: Smallest standard deviation a class keeps per feature: what a site adds to the
#: bench's ideal links (a fix a few centimetres off, a dB of antenna pattern), so a
#: clear link whose reference fix is 3 cm off is not an outlier of its class.
FEATURE_STD_FLOOR = (1.0, 0.1, 0.03, 1.0)


#: chi-square (4 degrees of freedom) 99 % quantile: rows beyond it are trimmed from a class's fit
_TRIM_M2 = 13.2767


def fit_classes(x: np.ndarray, labels, human_labels, reg: float = 0.05,
                std_floor=FEATURE_STD_FLOOR, trim_rounds: int = 3) -> tuple[GaussianClass, ...]:
    """A Gaussian per label from feature rows ``x`` (n, 4) and their ``labels``.

    Rows with a NaN (an unobserved feature) are left out.  Each covariance is the
    sample covariance plus ``reg`` times its diagonal, with
    each variance raised to at least ``std_floor ** 2``, so a tight class (a clear
    link has no excess delay at all) still has a usable and tolerant inverse.
    The fit is robust: ``trim_rounds`` times, the rows whose Mahalanobis distance
    exceeds the chi-square 99 % quantile are left out and the class refitted (one
    wall trial whose reference fix went wrong would otherwise widen the wall
    class over the bodies; without trimming the bench's Pd at 1 % false alarms
    moved between 0.88 and 0.98 with the training draw).
    """
    x = np.clip(np.asarray(x, float), FEATURE_LO, FEATURE_HI)
    labels = np.asarray(labels)
    whole = ~np.isnan(x).any(axis=1)          # a row with an unobserved feature is left out
    x, labels = x[whole], labels[whole]
    floor = np.asarray(std_floor, float) ** 2
    out = []
    for lab in dict.fromkeys(labels.tolist()):
        xi = x[labels == lab]
        keep = np.ones(len(xi), bool)
        for _ in range(trim_rounds + 1):
            if keep.sum() < x.shape[1] + 2:
                raise ValueError(f"class {lab!r} has {int(keep.sum())} usable rows; need at least {x.shape[1] + 2}")
            mean = xi[keep].mean(axis=0)
            cov = np.cov(xi[keep].T)
            cov = cov + reg * np.diag(np.diag(cov))
            cov = cov + np.diag(np.maximum(floor - np.diag(cov), 0.0))
            d = xi - mean
            keep = np.sum(d * np.linalg.solve(cov, d.T).T, axis=1) <= _TRIM_M2
        out.append(GaussianClass(str(lab), lab in human_labels, tuple(map(float, mean)),
                                 tuple(tuple(map(float, r)) for r in cov)))
    if not any(c.human for c in out) or all(c.human for c in out):
        raise ValueError("the classes need both human and not-human labels")
    return tuple(out)


@lru_cache(maxsize=32)
def _prepared(classes: tuple[GaussianClass, ...], observed: tuple[bool, ...] | None = None):
    """Means, inverse covariances, log normalizers and labels of the classes (once per set),
    over the ``observed`` features only (a Gaussian's marginal: drop the others' rows and columns)."""
    keep = np.ones(len(FEATURES), bool) if observed is None else np.asarray(observed, bool)
    covs = np.array([c.cov for c in classes], float)[:, keep][:, :, keep]
    return (np.array([c.mean for c in classes], float)[:, keep], np.linalg.inv(covs),
            -0.5 * np.linalg.slogdet(covs)[1], np.array([c.human for c in classes]))


def log_likelihood_ratio(x: np.ndarray, classes: Sequence[GaussianClass]) -> np.ndarray:
    """``log mean_h N(x; h) - log mean_n N(x; n)`` over the human classes ``h`` and the
    not-human classes ``n`` (each group an equal-weight mixture); ``x`` is (n, 4).

    A NaN feature is one the receiver could not observe (the excess delay of a link
    whose reference fix has no link to spare); its row is scored on the marginal of
    the features it has."""
    x = np.clip(np.atleast_2d(np.asarray(x, float)), FEATURE_LO, FEATURE_HI)
    seen = ~np.isnan(x)
    out = np.full(len(x), np.nan)
    for pattern in {tuple(r) for r in seen.tolist()}:
        rows = np.flatnonzero((seen == pattern).all(axis=1))
        if not any(pattern):
            out[rows] = 0.0                   # nothing observed: no evidence either way
            continue
        means, precisions, norms, human = _prepared(tuple(classes), pattern)
        d = x[rows][:, np.asarray(pattern)][:, None, :] - means[None]          # (n, k, m)
        ll = -0.5 * np.einsum("nki,kij,nkj->nk", d, precisions, d) + norms[None]
        out[rows] = _log_mean_exp(ll[:, human]) - _log_mean_exp(ll[:, ~human])
    return out


def _log_mean_exp(a: np.ndarray) -> np.ndarray:
    m = a.max(axis=1, keepdims=True)
    return m[:, 0] + np.log(np.mean(np.exp(a - m), axis=1))


@dataclass(frozen=True)
class DetectorParams:
    """Likelihood test ``score = log LR(features) + offset``; a body if ``score >= 0``.

    ``log LR`` is :func:`log_likelihood_ratio` over ``classes``: one Gaussian per
    obstruction seen in training (nothing, a wood door, a brick wall; a body
    alone, behind the door, behind the wall), human classes against the others.
    A Gaussian per class rather than one linear boundary, because the not-human
    classes are tight, correlated clusters (a wall's material and thickness tie
    its attenuation to the delay of the first arrival) while a body's shadow
    varies with where it stands: on the bench, walls up to 60 degrees, a logistic
    regression on the same four features finds 0.93 of the bodies at 1 % false
    alarms, this test 0.99 (docs/detection.md).
    The shipped model is the data file ``common/data/detector_default.json``
    (loaded at the edge by :func:`common.edge.detector_file.default_detector`).
    ``offset`` sets the operating point: the shipped one puts 0.1 % of the training
    half's not-human links from 10 dB up above 0 (Neyman-Pearson; on a site a
    false blocked link costs the victim fusion more than a missed one).
    ``confidence`` is the logistic of the score, a monotone score in [0, 1], not
    a calibrated probability.  The classes are fitted to emulated links; a team
    with measured links refits them the same way (``bench/detection.py``).
    """

    classes: tuple[GaussianClass, ...]
    offset: float
    f_lo_hz: float = 3.5e9
    f_hi_hz: float = 10.0e9
    window_s: float = 1.6e-9
    pre_s: float = 0.15e-9

    def to_dict(self) -> dict:
        """Plain data (JSON-ready) that :meth:`from_dict` reads back exactly."""
        return {"features": list(FEATURES), "offset": float(self.offset),
                "classes": [{"label": c.label, "human": bool(c.human), "mean": list(c.mean),
                             "cov": [list(r) for r in c.cov]} for c in self.classes],
                "f_lo_hz": self.f_lo_hz, "f_hi_hz": self.f_hi_hz, "window_s": self.window_s,
                "pre_s": self.pre_s}

    @classmethod
    def from_dict(cls, d) -> "DetectorParams":
        """A detector from :meth:`to_dict`'s data (a refitted model, e.g. on measured links).

        Raises
        ------
        ValueError
            Naming the field and the reason: features other than :data:`FEATURES`,
            a class whose mean or covariance has the wrong shape, a covariance that
            is not symmetric positive definite, no human or no not-human class,
            a band or window that is not positive.
        """
        if not isinstance(d, dict):
            raise ValueError(f"a detector model is a mapping, got {type(d).__name__}")
        if list(d.get("features", [])) != list(FEATURES):
            raise ValueError(f"features: the model must score {list(FEATURES)}, got {d.get('features')!r}")
        if "classes" not in d or "offset" not in d:
            raise ValueError("a detector model needs 'classes' and 'offset'")
        optional = ("f_lo_hz", "f_hi_hz", "window_s", "pre_s")
        unknown = set(d) - {"features", "classes", "offset", "description", *optional}
        if unknown:
            raise ValueError(f"unknown fields {sorted(unknown)}")
        if not isinstance(d.get("description", ""), str):
            raise ValueError("description: must be a string")
        if not isinstance(d["classes"], list):
            raise ValueError("classes: must be a list")

        def number(name):
            try:
                v = float(d[name])
            except (TypeError, ValueError):
                raise ValueError(f"{name}: must be a number, got {d[name]!r}") from None
            if not np.isfinite(v):
                raise ValueError(f"{name}: must be finite")
            return v

        k = len(FEATURES)
        classes, labels = [], set()
        for i, c in enumerate(d["classes"]):
            where = f"classes.{i}"
            try:
                label, human = str(c["label"]), c["human"]
                mean = np.asarray(c["mean"], float)
                cov = np.asarray(c["cov"], float)
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{where}: needs label, human, mean and cov ({exc})") from None
            if not isinstance(human, bool):
                raise ValueError(f"{where}.human: must be true or false")
            if label in labels:
                raise ValueError(f"{where}.label: {label!r} appears twice")
            labels.add(label)
            if mean.shape != (k,) or not np.all(np.isfinite(mean)):
                raise ValueError(f"{where}.mean: need {k} finite numbers")
            if cov.shape != (k, k) or not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T, rtol=1e-9, atol=0):
                raise ValueError(f"{where}.cov: need a symmetric {k} x {k} matrix")
            if np.linalg.eigvalsh(cov).min() <= 0:
                raise ValueError(f"{where}.cov: not positive definite")
            classes.append(GaussianClass(label, human, tuple(map(float, mean)), tuple(tuple(map(float, r)) for r in cov)))
        if not any(c.human for c in classes) or all(c.human for c in classes):
            raise ValueError("classes: need at least one human and one not-human class")
        offset = number("offset")
        extra = {}
        for name in optional:
            if name in d:
                extra[name] = number(name)
                if not extra[name] > 0:
                    raise ValueError(f"{name}: must be > 0")
        out = cls(classes=tuple(classes), offset=offset, **extra)
        if not out.f_hi_hz > out.f_lo_hz:
            raise ValueError("f_hi_hz: must be above f_lo_hz")
        return out


@dataclass(frozen=True)
class LinkFeatures:
    """What the detector measured on one link."""

    excess_att_db: float
    phase_nl_rad: float
    excess_delay_m: float       # NaN when not observed (no reference fix without the link)
    confidence: float
    human: bool
    peak_ratio_db: float = 0.0
    #: False where the plan's walls put the direct path under what the receiver can see
    #: (common.estimation.judging): the call says nothing about a body
    judged: bool = True

    @property
    def reported_human(self) -> bool:
        """The body call as published: the detector's, on a judged link only (``human``
        itself still decides whether the link leaves the fix)."""
        return self.human and self.judged


def transfer_function(y: np.ndarray, fs_hz: float, toa_s: float, rx_pulse_spectrum,
                      params: DetectorParams) -> tuple[np.ndarray, np.ndarray]:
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
    out = transfer_functions([y], fs_hz, [toa_s], [rx_pulse_spectrum], params)[0]
    if isinstance(out, ValueError):
        raise out
    return out


def transfer_functions(ys, fs_hz: float, toas_s, rx_pulse_spectra, params: DetectorParams) -> list:
    """:func:`transfer_function` of several symbol responses at one rate (one DFT over their
    windows, each row as alone): per response ``(f_hz, h)``, or the ``ValueError`` that says
    why it has none."""
    n_win = int(np.ceil(params.window_s * fs_hz))
    n0s = [int(np.floor((toa - params.pre_s) * fs_hz)) for toa in toas_s]
    out: list = [None] * len(ys)
    rows = []
    for k, (y, n0) in enumerate(zip(ys, n0s)):
        if n0 < 0 or n0 + n_win > y.size:
            out[k] = ValueError("ToA too close to the edge of the symbol response for a transfer estimate")
        else:
            rows.append(k)
    if not rows:
        return out
    taper, f, band, n_fft = _transfer_grid(n_win, float(fs_hz), float(params.f_lo_hz), float(params.f_hi_hz))
    seg = np.stack([ys[k][n0s[k]:n0s[k] + n_win] for k in rows])
    spec = np.fft.rfft(seg * taper, n_fft, axis=-1)[:, band] / fs_hz
    for j, k in enumerate(rows):
        h = spec[j] * np.exp(2j * np.pi * f * (toas_s[k] - n0s[k] / fs_hz))     # remove the ToA delay
        out[k] = (f, h / rx_pulse_spectra[k](f))
    return out


@lru_cache(maxsize=8)
def _transfer_grid(n_win: int, fs_hz: float, f_lo_hz: float, f_hi_hz: float):
    """The window's taper, the band's frequencies, the band's bins and the DFT length of a
    transfer estimate (read-only)."""
    taper = np.ones(n_win)
    m = max(n_win // 8, 1)
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(m) / m)
    taper[:m] = ramp
    taper[-m:] = ramp[::-1]
    n_fft = 1 << int(np.ceil(np.log2(8 * n_win)))
    f = np.fft.rfftfreq(n_fft, 1 / fs_hz)
    band = (f >= f_lo_hz) & (f <= f_hi_hz)
    f = f[band]
    for arr in (taper, f, band):
        arr.setflags(write=False)
    return taper, f, band, n_fft


def linear_phase_fit(f: np.ndarray, h: np.ndarray) -> tuple[float, float]:
    """The best linear phase of ``h`` over ``f`` weighted by ``|h|``: its slope (rad/Hz)
    and the RMS residual around it (rad).  The one-row case of :func:`linear_phase_fits`."""
    slope, residual = linear_phase_fits(f, np.asarray(h)[None])
    return float(slope[0]), float(residual[0])


def linear_phase_fits(f: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`linear_phase_fit` of every row of ``h`` (n, n_f) on the grid ``f``: slopes and
    RMS residuals, shape (n,) each."""
    f = np.asarray(f, float)
    w = np.abs(h)
    ph = np.unwrap(np.angle(h), axis=-1)
    x = f - f.mean()
    # the weighted least squares of ph ~ a + b x (rows weighted by w) in closed form: the
    # 2 x 2 normal equations, as the SVD would solve them (to rounding); the SVD only
    # where they are singular (fewer than two weighted bins)
    w2 = w * w
    s0, s1, s2 = w2.sum(axis=-1), w2 @ x, w2 @ (x * x)
    t0, t1 = np.sum(w2 * ph, axis=-1), np.sum(w2 * (x * ph), axis=-1)
    det = s0 * s2 - s1 * s1
    ok = det > 1e-12 * np.maximum(s0 * s2, 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = np.where(ok, (s0 * t1 - s1 * t0) / det, 0.0)
        a = np.where(ok, (t0 - b * s1) / s0, 0.0)
    for k in np.flatnonzero(~ok):
        A = np.column_stack([np.ones_like(f), x])
        a[k], b[k] = np.linalg.lstsq(A * w[k, :, None], ph[k] * w[k], rcond=None)[0]
    res = ph - a[:, None] - b[:, None] * x
    with np.errstate(divide="ignore", invalid="ignore"):
        return b, np.sqrt(np.sum(w * res ** 2, axis=-1) / np.sum(w, axis=-1))


def scores(x: np.ndarray, params: DetectorParams) -> np.ndarray:
    """Scores (log-odds) of a body on many links: ``x`` is (n, 4) in :data:`FEATURES` order."""
    if not params.classes:
        raise ValueError("the detector has no classes (DetectorParams.classes)")
    return log_likelihood_ratio(x, params.classes) + params.offset


def score(excess_att_db: float, phase_nl_rad: float, excess_delay_m: float,
          params: DetectorParams, peak_ratio_db: float = 0.0) -> float:
    """Score (log-odds) of a body on the link: the log likelihood ratio plus the offset."""
    return float(scores(np.array([[excess_att_db, phase_nl_rad, excess_delay_m, peak_ratio_db]]), params)[0])


def classify_many(x: np.ndarray, params: DetectorParams) -> tuple[np.ndarray, np.ndarray]:
    """:func:`classify` of many links at once: ``x`` is (n, 4) in :data:`FEATURES` order."""
    conf = 1 / (1 + np.exp(-np.clip(scores(x, params), -50, 50)))
    return conf, conf >= 0.5


def classify(excess_att_db: float, phase_nl_rad: float, excess_delay_m: float,
             params: DetectorParams, peak_ratio_db: float = 0.0) -> tuple[float, bool]:
    """Confidence of a body on the link (logistic of the score), and the decision."""
    conf, human = classify_many(np.array([[excess_att_db, phase_nl_rad, excess_delay_m, peak_ratio_db]]), params)
    return float(conf[0]), bool(human[0])


def spectrum_stats(f: np.ndarray, h: np.ndarray) -> tuple[float, float]:
    """What the features need from a transfer function, independent of the range.

    Returns ``(mean over the band of -20 log10 |H|, phase residual in rad)``; the
    excess attenuation is the first plus ``20 log10`` of the expected gain.  The one-row
    case of :func:`spectrum_stats_many`.
    """
    att, phase = spectrum_stats_many(f, np.asarray(h)[None])
    return float(att[0]), float(phase[0])


def spectrum_stats_many(f: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`spectrum_stats` of every row of ``h`` (n, n_f) on the grid ``f``: shape (n,) each."""
    mag = np.maximum(np.abs(h), 1e-300)
    return np.mean(-20 * np.log10(mag), axis=-1), linear_phase_fits(f, h)[1]


def peak_ratio_db(env: np.ndarray, fs_hz: float, lead: int, toa_s: float, span_s: float = 30e-9,
                  first_s: float = 0.2e-9) -> float:
    """Strongest envelope peak within ``span_s`` after the first arrival over the
    first arrival's own peak (dB, >= 0).

    ``env`` is the matched-filter envelope of the symbol response, its sample
    ``n`` at time ``(n + lead) / fs``; the first arrival's peak is the maximum
    within ``first_s`` of ``toa_s``.
    """
    n = int(round(toa_s * fs_hz)) - lead
    w = int(round(first_s * fs_hz))
    if n - w < 0 or n + w >= env.size:
        raise ValueError("ToA too close to the edge of the symbol response for a peak ratio")
    first = float(env[n - w:n + w + 1].max())
    strongest = float(env[n - w:min(n + int(round(span_s * fs_hz)), env.size)].max())
    return float(20 * np.log10(strongest / max(first, 1e-300)))


def excess_attenuation_db(att_raw_db: float, expected_gain: float) -> float:
    """Excess attenuation from :func:`spectrum_stats`'s raw figure and the free-space
    amplitude expected at the estimated range."""
    if expected_gain <= 0:
        raise ValueError("expected_gain must be > 0")
    return att_raw_db + 20 * float(np.log10(expected_gain))
