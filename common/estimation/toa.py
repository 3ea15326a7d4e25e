"""Time-of-arrival estimation (the paper, sec. IV.A).

Frame model: symbol ``k`` of the anchor's pulse train occupies
``[tau0 + k Ts, tau0 + (k+1) Ts)`` of the received frame; the frame is captured so
that ``0 <= tau0 < Ts`` (coarse synchronization; ``Ts`` is a whole number ``Ns`` of
samples).  ``toa_s`` is the arrival of the direct path's pulse origin
(``psi(t - toa)``), relative to the first sample of the frame.

Estimators (one interface, :class:`ToaEstimator`, and a registry by name):

``dirty_template``
    Yang & Giannakis (2005), non-data-aided: ``tau = argmax_tau mean_k x(k; tau)^2``
    with ``x(k; tau) = integral_0^Ts r(t + 2k Ts + tau) r(t + (2k-1) Ts + tau) dt``.
``dirty_template_da``
    The data-aided form, ``argmax mean_k x(k; tau)`` with the training pattern of
    paired equal symbols.
``dt_leading_edge``
    Our chain: data-aided dirty template for coarse timing, then a least-squares
    estimate of the received symbol waveform that removes the inter-symbol
    interference of multipath longer than a symbol (:func:`symbol_response`),
    a matched filter with the known pulse, the
    first envelope peak above a threshold near the coarse timing, and a
    band-limited interpolation of the matched-filter peak.
``matched_filter``
    Baseline: the strongest peak of the matched filter on the same symbol response.
``dt_leading_edge_ml``
    ``dt_leading_edge`` followed by a joint fit of the first few paths (slower,
    about a third less multipath bias).

All candidate offsets of the dirty template are evaluated at once in O(N): with
``q(n) = r(n) r(n - Ns)`` and its cumulative sum ``Q``, each ``x(k; n)`` is
``Q[2k Ns + n + Ns] - Q[2k Ns + n]``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Sequence

import numpy as np

from common.propagation.channel import band_limited_upsample, passband_equivalent

__all__ = [
    "ToaContext",
    "ToaEstimate",
    "ToaEstimator",
    "dt_objective",
    "dt_objective_loop",
    "dt_objective_rows",
    "prime_responses",
    "symbol_response",
    "context_response",
    "matched_filter",
    "envelope",
    "ESTIMATORS",
    "get_estimator",
    "register",
]


@dataclass(frozen=True)
class ToaContext:
    """What the receiver knows about a frame.

    Attributes
    ----------
    fs_hz : float
        Sample rate of the symbol response, the template and every time the
        estimators return (s from the frame's first sample).
    samples_per_symbol : int
        ``Ns = Ts * fs`` of the *frame* (``fs_hz / upsample``).
    symbols : ndarray, shape (n_symbols,)
        The anchor's training symbols (+-1).
    template : ndarray, shape (n_t,)
        The anchor's pulse as the front end passes it, sampled at ``fs``; the
        pulse origin is at sample ``template_lead``.
    template_lead : int
    prefiltered : bool
        The frame was already matched-filtered with ``template`` (simultaneous
        mode, where the filter separates the orthogonal pulses).
    co_channel : tuple of ndarray
        Symbol sequences of the other anchors sharing the frame (simultaneous
        mode); the symbol-response estimate separates them jointly.
    upsample : int
        The frame's samples are ``upsample`` times coarser than the response's.
    carrier_hz : float
        Carrier of complex baseband frames (0: real passband frames).  The symbol
        response of a baseband frame is turned into its band-limited passband
        equivalent at ``fs_hz`` (:func:`common.propagation.channel.passband_equivalent`),
        so the fine stages work as on a passband receiver.
    """

    fs_hz: float
    samples_per_symbol: int
    symbols: np.ndarray
    template: np.ndarray
    template_lead: int
    prefiltered: bool = False
    co_channel: tuple = ()
    params: dict = field(default_factory=dict)
    upsample: int = 1
    carrier_hz: float = 0.0

    @property
    def frame_fs_hz(self) -> float:
        return self.fs_hz / self.upsample


@dataclass(frozen=True)
class ToaEstimate:
    """A ToA (s, from the frame's first sample) and diagnostics."""

    toa_s: float
    coarse_s: float
    peak: float = 0.0
    snr_db: float = float("nan")


def dt_objective(r: np.ndarray, ns: int, n_offsets: int, data_aided: bool,
                 symbols: np.ndarray | None = None) -> np.ndarray:
    """Dirty-template objective for offsets ``n = 0 .. n_offsets - 1`` (O(N)).

    Parameters
    ----------
    r : ndarray, shape (n,)
        Received samples.
    ns : int
        Samples per symbol.
    n_offsets : int
        Number of candidate offsets (``ns`` for NDA, up to ``2 ns`` for DA).
    data_aided : bool
        ``mean_k x`` (DA) instead of ``mean_k x^2`` (NDA).
    symbols : ndarray, optional
        With DA, the products ``s(2k) s(2k-1)`` weight each ``x(k)`` so that pair
        codes other than the canonical pattern work too.

    Returns
    -------
    ndarray, shape (n_offsets,)
    """
    return dt_objective_rows(np.asarray(r)[None], ns, n_offsets, data_aided, [symbols])[0]


def dt_objective_rows(r: np.ndarray, ns: int, n_offsets: int, data_aided: bool,
                      symbols: Sequence[np.ndarray | None] | None = None) -> np.ndarray:
    """:func:`dt_objective` of every row of ``r`` (frames of one length; ``symbols``: each
    row's, or None), shape (n_rows, n_offsets), each row to the last bit as alone."""
    r = np.asarray(r)
    if not np.iscomplexobj(r):
        r = r.astype(float, copy=False)
    n_rows, size = r.shape
    q = np.empty(r.shape)
    q[:, :ns] = 0.0
    # complex baseband: Re{r(t) r*(t - Ts)} is the passband product without its 2 f_c term
    q[:, ns:] = (r[:, ns:] * np.conj(r[:, :-ns])).real if np.iscomplexobj(r) else r[:, ns:] * r[:, :-ns]
    c = np.concatenate([np.zeros((n_rows, 1)), np.cumsum(q, axis=1)], axis=1)     # c[i] = sum q[:i]
    n = np.arange(n_offsets)
    k_max = (size - n_offsets - ns) // (2 * ns)
    if k_max < 1:
        raise ValueError("frame too short for the dirty template (needs >= 3 symbols)")
    k = np.arange(1, k_max + 1)
    start = 2 * k[:, None] * ns + n[None, :]
    x = c[:, start + ns] - c[:, start]                     # (rows, K, n_offsets)
    if not data_aided:
        return (x ** 2).mean(axis=1)
    # a row without pair codes long enough weighs every x(k) by 1 (the plain mean)
    syms = symbols if symbols is not None else [None] * n_rows
    w = np.array([sy[2 * k] * sy[2 * k - 1] if sy is not None and sy.size >= 2 * k_max + 1 else np.ones(k_max)
                  for sy in syms])
    return (w[:, :, None] * x).mean(axis=1)


def dt_objective_loop(r: np.ndarray, ns: int, n_offsets: int, data_aided: bool) -> np.ndarray:
    """Reference implementation of :func:`dt_objective` with explicit loops (slow)."""
    r = np.asarray(r, float)
    k_max = (r.size - n_offsets - ns) // (2 * ns)
    out = np.zeros(n_offsets)
    for n in range(n_offsets):
        xs = []
        for k in range(1, k_max + 1):
            a = r[2 * k * ns + n: 2 * k * ns + n + ns]
            b = r[(2 * k - 1) * ns + n: (2 * k - 1) * ns + n + ns]
            xs.append(float(np.dot(a, b)))
        xs = np.array(xs)
        out[n] = xs.mean() if data_aided else (xs ** 2).mean()
    return out


def _symbol_matrix(symbols: np.ndarray, n_rows: int, n_blocks: int) -> np.ndarray:
    k = np.arange(n_rows)[:, None] - np.arange(n_blocks)[None, :]
    sym = np.asarray(symbols, float)
    return np.where((k >= 0) & (k < sym.size), sym[np.clip(k, 0, sym.size - 1)], 0.0)


def _code_matrix(n_rows: int, n_blocks: int, codes: tuple[bytes, ...]) -> np.ndarray:
    """The ISI model's symbol matrix of every training code in ``codes`` (float64 bytes),
    side by side: the columns :func:`symbol_response` fits."""
    return np.hstack([_symbol_matrix(np.frombuffer(c, float), n_rows, n_blocks) for c in codes])


def _response_extra(ctx: "ToaContext") -> int:
    """Samples of the frame's rows past one symbol that the symbol response keeps: room for
    the matched filter (the template, at the frame's rate)."""
    return ctx.template.size if ctx.upsample == 1 else -(-ctx.template.size // ctx.upsample) + 1


def symbol_response(r: np.ndarray, ns: int, symbols: np.ndarray, extra: int,
                    n_blocks: int = 4, with_noise: bool = False,
                    co_channel: tuple[np.ndarray, ...] = ()):
    """Least-squares estimate of the received symbol waveform, free of ISI.

    With a channel longer than a symbol, block ``k`` of the frame (samples
    ``[k Ns, (k+1) Ns)``) is ``R_k = sum_j s_{k-j} P_j``, where ``P_j`` is block ``j``
    of the received symbol waveform.  The same ``(n_frames x n_blocks)`` symbol
    matrix serves every sample offset, so the LS solution is one small
    pseudo-inverse applied to the frame reshaped as blocks: O(N).  The symbols
    must make that matrix well conditioned (pair-coded training does; the
    periodic -1 +1 +1 -1 pattern does not, since it repeats negated every two).

    ``co_channel`` lists the symbol sequences of other anchors transmitting in
    the same frame (simultaneous mode).  Their symbol responses join the
    unknowns, so the joint LS separates the anchors by their codes and removes
    their interference along with the ISI.

    Returns
    -------
    y : ndarray, shape (ns + extra,)
        The first ``ns + extra`` samples of the waveform (block 0 and the start
        of block 1), relative to the frame start.
    noise : ndarray, shape (ns + extra,), only if ``with_noise``
        A noise-only realization with the statistics of the noise in ``y``: a
        combination of frame rows orthogonal to the symbol matrix, scaled to
        the norm of the LS row.
    """
    r = np.asarray(r)
    if not np.iscomplexobj(r):
        r = r.astype(float, copy=False)
    n_rows = (r.size - extra) // ns
    sp0, wn = _ls_rows(n_rows, n_blocks, tuple(np.asarray(x, float).tobytes() for x in (symbols, *co_channel)))
    # row k: samples [k Ns, k Ns + Ns + extra); the same model holds past Ns
    idx = np.arange(n_rows)[:, None] * ns + np.arange(ns + extra)[None, :]
    R = r[idx]
    y = sp0 @ R
    if not with_noise:
        return y
    if wn is None:
        raise ValueError("frame has no degrees of freedom left to measure the noise")
    return y, wn @ R


@lru_cache(maxsize=128)
def _ls_rows(n_rows: int, n_blocks: int, codes: tuple[bytes, ...]):
    """The row weights of the symbol response's LS estimate and of its noise record for
    one set of training codes (the same every epoch of an anchor): ``pinv(S)[0]``, and
    a combination of frame rows orthogonal to every symbol column, scaled to its norm
    (None if none is left)."""
    S = _code_matrix(n_rows, n_blocks, codes)
    if n_rows <= S.shape[1] or np.linalg.matrix_rank(S) < S.shape[1]:
        raise ValueError("training symbols cannot separate the inter-symbol interference "
                         "(use pair-coded symbols, fewer ISI blocks, or a longer frame)")
    Sp = np.linalg.pinv(S)
    # a combination of frame rows orthogonal to every symbol column cancels the
    # signal exactly and leaves noise with the statistics of the noise in y
    u = 1.0 - 2.0 * (np.array([bin(i).count("1") for i in range(n_rows)]) % 2)   # Thue-Morse +-1
    w = u - S @ (Sp @ u)
    sp0 = Sp[0].copy()
    sp0.setflags(write=False)
    if np.linalg.norm(w) < 1e-9:
        return sp0, None
    wn = w * (np.linalg.norm(Sp[0]) / np.linalg.norm(w))
    wn.setflags(write=False)
    return sp0, wn


def _shifted(symbols: np.ndarray, k: int) -> np.ndarray:
    """The training sequence as a frame opened ``k`` symbol periods late reads it (``k < 0``:
    early): symbol ``m`` of the frame is symbol ``m + k`` of the sequence, zero outside it."""
    s = np.asarray(symbols, float)
    out = np.zeros(s.size)
    m = np.arange(s.size) + k
    ok = (m >= 0) & (m < s.size)
    out[ok] = s[m[ok]]
    return out


def code_slip_residuals(frame: np.ndarray, ctx: "ToaContext", toa_s: float,
                        slips: Sequence[int] = (0, 1, 2), span: tuple[int, int] = (-8, 56)) -> np.ndarray:
    """For each ``k`` of ``slips``, the fraction of the frame's energy around the link's first
    arrival (``span`` samples of it, in every symbol block) that the ISI model leaves
    unexplained if the frame was opened ``k`` whole symbol periods late.

    A capture opened a period late reads the link's ranges right modulo the period, but the
    block that holds the first arrival then carries the *next* training symbol: the aligned
    model cannot explain it (a fraction near 1, and the symbol response it estimates reads
    the link tens of dB attenuated), the model of the right shift leaves only noise.  A body
    or a wall attenuates every block alike and moves no fraction.  (A capture opened early
    holds no first arrival in its response, and gives no fix to mistake.)  Every anchor's
    sequence, its co-channel ones too, moves together."""
    r = np.asarray(frame)
    ns = ctx.samples_per_symbol
    extra = _response_extra(ctx)
    n_rows = (r.size - extra) // ns
    i0 = int(np.floor(toa_s * ctx.frame_fs_hz))
    cols = np.arange(max(i0 + span[0], 0), min(i0 + span[1], ns + extra))
    if cols.size == 0:
        return np.ones(len(slips))
    R = r[np.arange(n_rows)[:, None] * ns + cols[None, :]]
    total = float(np.sum(np.abs(R) ** 2))
    if total <= 0:
        return np.ones(len(slips))
    out = np.empty(len(slips))
    bases = _slip_bases(n_rows, ctx.params.get("isi_blocks", 4),
                        tuple(np.asarray(c, float).tobytes() for c in (ctx.symbols, *ctx.co_channel)), tuple(slips))
    for i, Q in enumerate(bases):
        out[i] = max(total - float(np.sum(np.abs(Q.T @ R) ** 2)), 0.0) / total
    return out


@lru_cache(maxsize=128)
def _slip_bases(n_rows: int, n_blocks: int, codes: tuple[bytes, ...], slips: tuple[int, ...]) -> tuple:
    """:func:`_ls_basis` of the codes shifted by each of ``slips`` (an anchor's codes are the
    same every epoch: made once)."""
    seqs = [np.frombuffer(c, float) for c in codes]
    return tuple(_ls_basis(n_rows, n_blocks, tuple(_shifted(c, k).tobytes() for c in seqs)) for k in slips)


def code_slip(frame: np.ndarray, ctx: "ToaContext", toa_s: float, margin_db: float) -> int:
    """The whole symbol periods (0, 1 or 2) the frame was opened late by, read from its
    training code (:func:`code_slip_residuals`): the shift whose model leaves ``margin_db``
    less unexplained than the aligned one, else 0."""
    res = code_slip_residuals(frame, ctx, toa_s)
    k = int(np.argmin(res))
    if k == 0 or res[k] * 10 ** (margin_db / 10) > res[0]:
        return 0
    return k


@lru_cache(maxsize=256)
def _ls_basis(n_rows: int, n_blocks: int, codes: tuple[bytes, ...]) -> np.ndarray:
    """An orthonormal basis (real, read-only) of the symbol matrix's columns for the training
    codes ``codes``: the ISI model's span (:func:`symbol_response`)."""
    Q, rr = np.linalg.qr(_code_matrix(n_rows, n_blocks, codes))
    Q = Q[:, np.abs(np.diag(rr)) > 1e-9 * max(1.0, float(np.max(np.abs(np.diag(rr)))))]
    Q.setflags(write=False)
    return Q


def context_response(frame: np.ndarray, ctx: "ToaContext"):
    """:func:`symbol_response` of ``frame`` as ``ctx`` describes it, with its noise record.

    ``extra`` is the template length (room for the matched filter), and the
    co-channel anchors and ISI depth come from the context.  A complex baseband
    frame's response (and noise record) comes back as its band-limited passband
    equivalent at the context's rate ``fs_hz``.
    """
    extra = _response_extra(ctx)
    y, noise = symbol_response(frame, ctx.samples_per_symbol, ctx.symbols, extra,
                               ctx.params.get("isi_blocks", 4), with_noise=True, co_channel=ctx.co_channel)
    return SymbolResponse(y, noise, ctx)


class SymbolResponse:
    """The symbol response of :func:`context_response` and its noise record, unpacking as
    the pair ``(y, noise)`` at the context's rate ``fs_hz`` (for a baseband frame their
    band-limited passband equivalents, made when first asked for), and remembering the
    matched-filter output and envelope that the stages of an epoch (the ToA estimator,
    the detector's features) share.

    For a baseband frame the matched filter runs on the complex samples at the frame
    rate with the frame-rate template, and only its output is interpolated:
    ``z(t) = 2 up Re{z_b(t) exp(j 2 pi f_c t)}`` is the passband matched filter of the
    passband equivalents (their sum runs over ``up`` times more samples), and its
    envelope is ``2 up |z_b(t)|`` with no Hilbert transform; the noise level is the RMS
    of the complex noise output times ``sqrt(2) up`` (the standard deviation of the
    real part of a circular process)."""

    def __init__(self, y: np.ndarray, noise: np.ndarray, ctx: "ToaContext | None" = None):
        self._raw = (y, noise)
        self._ctx = ctx
        self._baseband = bool(np.iscomplexobj(y) and ctx is not None)
        self._pair = [None, None] if self._baseband else [y, noise]
        self._memo = {}

    # the (y, noise) pair (each interpolated only when asked for) --------------------
    def _passband(self, i: int) -> np.ndarray:
        if self._pair[i] is None:
            c = self._ctx
            self._pair[i] = passband_equivalent(self._raw[i], c.frame_fs_hz, c.carrier_hz, c.upsample)
        return self._pair[i]

    def __iter__(self):
        return iter((self._passband(0), self._passband(1)))

    def __getitem__(self, i):
        return self._passband(range(2)[i])

    def __len__(self) -> int:
        return 2

    def _get(self, key, make):
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]

    def _fast(self, template) -> bool:
        """The baseband route applies: the context's own template, not prefiltered."""
        c = self._ctx
        return (self._baseband and template is c.template and not c.prefiltered
                and "frame_template" in c.params)

    def _baseband_mf(self, template):
        """``(z_up, n_out)``: the frame-rate matched filter interpolated to the response rate."""
        def make():
            c = self._ctx
            zb = matched_filter(self._raw[0], c.params["frame_template"])
            # the passband route's length: (up * len(y_b)) - len(template) + 1
            return band_limited_upsample(zb, c.upsample)[:c.upsample * self._raw[0].size - template.size + 1]
        return self._get(("zb", id(template)), make)

    # shared results -----------------------------------------------------------------
    def matched(self, template: np.ndarray, noise: bool = False) -> np.ndarray:
        """:func:`matched_filter` of the response (or of its noise record) with ``template``."""
        if noise or not self._fast(template):
            return self._get(("mf", id(template), noise), lambda: matched_filter(self[1 if noise else 0], template))

        def make():
            c = self._ctx
            zu = self._baseband_mf(template)
            return (2 * c.upsample) * (zu * _carrier(zu.size, c.fs_hz, c.carrier_hz)).real
        return self._get(("mf", id(template), False), make)

    def envelope(self, template: np.ndarray) -> np.ndarray:
        """:func:`envelope` of the matched-filter output."""
        if not self._fast(template):
            return self._get(("env", id(template)), lambda: envelope(self.matched(template)))
        return self._get(("env", id(template)), lambda: (2 * self._ctx.upsample) * np.abs(self._baseband_mf(template)))

    def noise_sigma(self, template: np.ndarray) -> float:
        """Standard deviation of the matched-filter output's noise."""
        if not self._fast(template):
            return self._get(("sigma", id(template)), lambda: float(np.std(self.matched(template, noise=True))))

        def make():
            c = self._ctx
            return float(_noise_sigma(matched_filter(self._raw[1], c.params["frame_template"])[None], c.upsample)[0])
        return self._get(("sigma", id(template)), make)


def _noise_sigma(zn: np.ndarray, up: int) -> np.ndarray:
    """The real passband noise level of each row of frame-rate complex matched-filter noise
    outputs ``zn`` (2-D; each row's to the last bit as alone)."""
    return np.sqrt(2) * up * np.sqrt(np.mean(np.abs(zn - zn.mean(axis=1, keepdims=True)) ** 2, axis=1))


def prime_responses(responses: Sequence, matched: bool = True) -> None:
    """Work the :class:`SymbolResponse` objects of an epoch would each do alone, done for
    all of them at once and remembered in each: the passband equivalent of the response
    and, with ``matched``, its frame-rate matched filter interpolated to the response rate,
    that filter's passband output, envelope and noise level (the baseband route).  Each
    to the last bit as the response computes it alone: the responses of one shape go
    through one DFT along the rows.  Anything else in ``responses`` (None, a plain pair)
    is left alone."""
    groups: dict[tuple, list] = {}
    for r in responses:
        if isinstance(r, SymbolResponse) and r._fast(r._ctx.template):
            c, (y, noise) = r._ctx, r._raw
            key = (y.size, noise.size, c.params["frame_template"].size, c.template.size, c.upsample,
                   c.fs_hz, c.carrier_hz)
            groups.setdefault(key, []).append(r)
    for rs in groups.values():
        c0 = rs[0]._ctx
        up = c0.upsample
        pending = [r for r in rs if r._pair[0] is None]
        if pending:
            pb = passband_equivalent(np.stack([r._raw[0] for r in pending]), c0.frame_fs_hz, c0.carrier_hz, up)
            for r, row in zip(pending, pb):
                r._pair[0] = row
        if not matched:
            continue
        y = np.stack([r._raw[0] for r in rs])
        tmpls = [r._ctx.params["frame_template"] for r in rs]
        zu = band_limited_upsample(_matched_rows(y, tmpls), up)[:, :up * y.shape[1] - c0.template.size + 1]
        mf = (2 * up) * (zu * _carrier(zu.shape[1], c0.fs_hz, c0.carrier_hz)).real
        env = (2 * up) * np.abs(zu)
        sigma = _noise_sigma(_matched_rows(np.stack([r._raw[1] for r in rs]), tmpls), up).tolist()
        for k, r in enumerate(rs):
            t = id(r._ctx.template)
            r._memo.setdefault(("zb", t), zu[k])
            r._memo.setdefault(("mf", t, False), mf[k])
            r._memo.setdefault(("env", t), env[k])
            r._memo.setdefault(("sigma", t), sigma[k])


def _matched_rows(y: np.ndarray, templates: Sequence[np.ndarray]) -> np.ndarray:
    """:func:`matched_filter` of each row of ``y`` with its template (one length), complex."""
    size = templates[0].size
    nfft = _mf_length(y.shape[1], size)
    spec = np.stack([_template_spectrum(t, nfft, True) for t in templates])
    return np.fft.ifft(np.fft.fft(y, nfft) * spec, nfft)[:, :y.shape[1] - size + 1]


@lru_cache(maxsize=64)
def _carrier(n: int, fs_hz: float, carrier_hz: float) -> np.ndarray:
    out = np.exp(2j * np.pi * carrier_hz * np.arange(n) / fs_hz)
    out.setflags(write=False)
    return out


def matched_filter(y: np.ndarray, template: np.ndarray) -> np.ndarray:
    """``z[n] = sum_m y[n + m] conj(template[m])`` for every ``n`` with full overlap."""
    if np.iscomplexobj(y) or np.iscomplexobj(template):
        return _matched_rows(np.asarray(y)[None], [template])[0]
    nfft = _mf_length(y.size, template.size)
    z = np.fft.irfft(np.fft.rfft(y, nfft) * _template_spectrum(template, nfft, False), nfft)
    return z[: y.size - template.size + 1]


def _mf_length(n_y: int, n_template: int) -> int:
    """The DFT length of a matched filter: the next power of two holding both."""
    return 1 << int(np.ceil(np.log2(n_y + n_template)))


_TEMPLATE_SPECTRA: dict = {}


def _template_spectrum(template: np.ndarray, nfft: int, cplx: bool) -> np.ndarray:
    """``conj(DFT(template, nfft))``, remembered per template array (a context's template
    is filtered against every epoch's responses)."""
    key = (id(template), nfft, cplx)
    hit = _TEMPLATE_SPECTRA.get(key)
    if hit is not None and hit[0] is template:
        return hit[1]
    spec = np.conj(np.fft.fft(template, nfft) if cplx else np.fft.rfft(template, nfft))
    if len(_TEMPLATE_SPECTRA) > 256:
        _TEMPLATE_SPECTRA.clear()
    _TEMPLATE_SPECTRA[key] = (template, spec)
    return spec


def envelope(z: np.ndarray) -> np.ndarray:
    """Magnitude of the analytic signal of ``z`` (Hilbert envelope)."""
    n = z.size
    spec = np.fft.fft(z)
    h = np.zeros(n)
    h[0] = 1
    if n % 2 == 0:
        h[n // 2] = 1
        h[1:n // 2] = 2
    else:
        h[1:(n + 1) // 2] = 2
    return np.abs(np.fft.ifft(spec * h))


def _interp_peak(z: np.ndarray, i: int, half: int = 16, up: int = 32) -> float:
    """Fractional index of the local maximum of band-limited ``z`` near ``i``."""
    a, b = max(i - half, 0), min(i + half, z.size)
    seg = z[a:b] * _soft_taper(b - a)                     # soft taper against edge ringing
    n = seg.size
    spec = np.fft.rfft(seg)
    fine = np.fft.irfft(spec, n * up) * up
    j0 = (i - a) * up
    lo, hi = max(j0 - up, 1), min(j0 + up, fine.size - 2)
    j = lo + int(np.argmax(fine[lo:hi + 1]))
    y0, y1, y2 = fine[j - 1], fine[j], fine[j + 1]
    den = y0 - 2 * y1 + y2
    frac = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    return a + (j + frac) / up


@lru_cache(maxsize=64)
def _soft_taper(n: int) -> np.ndarray:
    """``hanning(n + 2)[1:-1] ** 0.25`` (read-only)."""
    out = np.hanning(n + 2)[1:-1] ** 0.25
    out.setflags(write=False)
    return out


class ToaEstimator(ABC):
    """Interface: ``estimate(frame, ctx) -> ToaEstimate``."""

    name = "base"

    @abstractmethod
    def estimate(self, frame: np.ndarray, ctx: ToaContext, response=None) -> ToaEstimate:
        """ToA of the anchor's direct path in ``frame`` (s from its first sample).

        ``response``: the ``(y, noise)`` pair of :func:`symbol_response` for this
        frame and context (``extra = template size``), when the caller already has
        it; estimators that work on the symbol response then skip that step.
        """

    def estimate_many(self, frames: Sequence[np.ndarray], contexts: Sequence[ToaContext],
                      responses: Sequence) -> list[ToaEstimate]:
        """:meth:`estimate` of every link of an epoch (``responses``: each link's, or None).
        By default one call per link; an estimator may do the links' common work at once,
        as long as each estimate is the one :meth:`estimate` gives."""
        return [self.estimate(fr, ctx, response=r) for fr, ctx, r in zip(frames, contexts, responses)]


class DirtyTemplate(ToaEstimator):
    """Plain dirty-template timing (NDA or DA): the argmax is the ToA."""

    def __init__(self, data_aided: bool = False):
        self.data_aided = data_aided
        self.name = "dirty_template_da" if data_aided else "dirty_template"

    def coarse(self, frame: np.ndarray, ctx: ToaContext) -> int:
        """The argmax of the objective, in samples of the response rate ``ctx.fs_hz``."""
        return self.coarse_many([frame], [ctx])[0]

    def coarse_many(self, frames: Sequence[np.ndarray], contexts: Sequence[ToaContext]) -> list[int]:
        """:meth:`coarse` of several frames, those of one length and symbol period at once."""
        groups: dict[tuple, list[int]] = {}
        for i, (fr, ctx) in enumerate(zip(frames, contexts)):
            groups.setdefault((np.shape(fr), ctx.samples_per_symbol, np.iscomplexobj(fr)), []).append(i)
        out = [0] * len(frames)
        for (_, ns, _), rows in groups.items():
            syms = [contexts[i].symbols if self.data_aided else None for i in rows]
            j = dt_objective_rows(np.stack([frames[i] for i in rows]), ns, ns, self.data_aided, syms)
            for i, best in zip(rows, np.argmax(j, axis=1).tolist()):
                out[i] = best * contexts[i].upsample
        return out

    def estimate(self, frame, ctx, response=None):
        n = self.coarse(frame, ctx)
        lag = ctx.template_lead if ctx.prefiltered else 0
        t = (n + lag) / ctx.fs_hz
        return ToaEstimate(t, t)


class _AveragedMF(ToaEstimator):
    """Shared steps: symbol average, matched filter, envelope."""

    def _mf(self, frame, ctx, with_noise=False, response=None):
        """Matched filter of the symbol response; with ``with_noise`` also its noise std."""
        if response is None:
            response = context_response(frame, ctx)
        if isinstance(response, SymbolResponse) and not ctx.prefiltered:
            z = response.matched(ctx.template)
            if with_noise:
                return z, ctx.template_lead, response.noise_sigma(ctx.template)
            return z, ctx.template_lead
        y, noise = response
        if not ctx.prefiltered:
            y = matched_filter(y, ctx.template)
            noise = matched_filter(noise, ctx.template) if with_noise else None
        if with_noise:
            return y, ctx.template_lead, float(np.std(noise))
        return y, ctx.template_lead


class MatchedFilterPeak(_AveragedMF):
    """Strongest matched-filter peak of the data-aided symbol average."""

    name = "matched_filter"

    def estimate(self, frame, ctx, response=None):
        z, lead = self._mf(frame, ctx, response=response)
        i = int(np.argmax(z))
        t = (_interp_peak(z, i) + lead) / ctx.fs_hz
        return ToaEstimate(t, t, float(z[i]))


class DtLeadingEdge(_AveragedMF):
    """Dirty-template coarse timing, then leading-edge detection on the matched filter.

    Parameters
    ----------
    threshold : float
        The first envelope peak above ``threshold * max envelope`` in the search
        window is the direct path.
    early_s, late_s : float
        Search window around the coarse timing (s).
    noise_factor : float
        The peak must also exceed ``noise_factor`` times the noise standard
        deviation of the matched-filter output, measured on the LS residual
        (about 1e-3 false alarms per window for 5.5).
    """

    name = "dt_leading_edge"

    def __init__(self, threshold: float = 0.35, early_s: float = 15e-9, late_s: float = 30e-9,
                 noise_factor: float = 5.5, data_aided: bool = True):
        self.threshold = threshold
        self.early_s = early_s
        self.late_s = late_s
        self.noise_factor = noise_factor
        self.dt = DirtyTemplate(data_aided)

    def estimate(self, frame, ctx, response=None):
        return self._from_coarse(frame, ctx, response, self.dt.coarse(frame, ctx))

    def estimate_many(self, frames, contexts, responses):
        """The links' dirty templates, matched filters and interpolations at once
        (:meth:`DirtyTemplate.coarse_many`, :func:`prime_responses`), then each link's
        leading edge: each estimate equal to :meth:`estimate`'s to the last bit."""
        prime_responses(responses)
        if type(self).estimate is not DtLeadingEdge.estimate:      # a subclass's own estimate
            return [self.estimate(fr, ctx, response=r) for fr, ctx, r in zip(frames, contexts, responses)]
        coarse = self.dt.coarse_many(frames, contexts)
        return [self._from_coarse(fr, ctx, r, n_c) for fr, ctx, r, n_c in zip(frames, contexts, responses, coarse)]

    def _from_coarse(self, frame, ctx, response, n_c: int) -> ToaEstimate:
        fs = ctx.fs_hz
        if ctx.prefiltered:
            n_c += ctx.template_lead
        if response is None:
            response = context_response(frame, ctx)
        z, lead, sigma = self._mf(frame, ctx, with_noise=True, response=response)
        shared = isinstance(response, SymbolResponse) and not ctx.prefiltered
        env = response.envelope(ctx.template) if shared else envelope(z)
        # search window: around the coarse estimate, and before the strongest
        # matched-filter peak (the direct path is never after it)
        c_idx = n_c - lead
        g_idx = int(np.argmax(env))
        early = int(self.early_s * fs)
        a = max(min(c_idx, g_idx) - early, 0)
        b = min(max(c_idx + int(self.late_s * fs), g_idx + 1), z.size)
        w = env[a:b]
        floor = sigma
        thr = max(self.threshold * w.max(), self.noise_factor * floor)
        above = np.flatnonzero(w >= thr)
        first = a + int(above[0]) if above.size else a + int(np.argmax(w))
        # climb to the envelope's local maximum, then take the nearest MF maximum
        j = first
        while j + 1 < z.size and env[j + 1] >= env[j]:
            j += 1
        half = max(2, int(round(0.08e-9 * fs)))
        lo, hi = max(j - half, 0), min(j + half + 1, z.size)
        i = lo + int(np.argmax(z[lo:hi]))
        t = (_interp_peak(z, i) + lead) / fs
        snr = 20 * np.log10(max(env[j], 1e-300) / max(floor, 1e-300))
        return ToaEstimate(t, (n_c) / fs, float(z[i]), float(snr))


ESTIMATORS: dict[str, type | callable] = {
    "dirty_template": lambda **kw: DirtyTemplate(False, **kw),
    "dirty_template_da": lambda **kw: DirtyTemplate(True, **kw),
    "dt_leading_edge": lambda **kw: DtLeadingEdge(**kw),
    "matched_filter": lambda **kw: MatchedFilterPeak(**kw),
}


def register(name: str, factory) -> None:
    """Add an estimator factory (``**params -> ToaEstimator``) to the registry."""
    if name in ESTIMATORS:
        raise ValueError(f"estimator {name!r} already registered")
    ESTIMATORS[name] = factory


def get_estimator(name: str, **params) -> ToaEstimator:
    """Build an estimator from a configuration string.

    ``name`` is a registered name, or ``"package.module:factory"`` for an estimator
    of your own (a class or callable taking ``**params``): the module is imported
    in the process that asks, so a scenario can name it for the robot node.
    """
    if ":" in name:
        import importlib
        mod, _, attr = name.partition(":")
        try:
            factory = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"cannot load ToA estimator {name!r}: {exc}") from None
        est = factory(**params)
        if not isinstance(est, ToaEstimator):
            raise ValueError(f"{name!r} did not build a ToaEstimator")
        return est
    try:
        factory = ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown ToA estimator {name!r}; choose one of {sorted(ESTIMATORS)} "
                         "or give 'module:factory'") from None
    return factory(**params)


class DtLeadingEdgeML(DtLeadingEdge):
    """:class:`DtLeadingEdge`, then a joint fit of the first few paths.

    Paths that arrive within the pulse's autocorrelation (a few hundred ps: the
    reflections off the walls and ceiling next to an anchor, the floor bounce)
    bias a single-peak estimate by picoseconds.  Here the matched-filter output
    around the leading edge is modelled as ``sum_k a_k R(t - tau_k)`` with ``R`` the
    template's autocorrelation; paths are seeded greedily (CLEAN), then all
    delays are refined by nonlinear least squares with the amplitudes solved
    linearly at each step (variable projection).  The earliest path is the ToA.

    Parameters
    ----------
    n_paths : int
        Paths in the model.
    before_s, after_s : float
        Fit window around the leading-edge estimate.
    """

    name = "dt_leading_edge_ml"

    def __init__(self, n_paths: int = 4, before_s: float = 0.3e-9, after_s: float = 1.2e-9, **kw):
        super().__init__(**kw)
        self.n_paths = n_paths
        self.before_s = before_s
        self.after_s = after_s
        self._acf: dict = {}

    def _autocorr(self, ctx: ToaContext):
        key = (id(ctx.template), ctx.template.size)
        if key not in self._acf:
            from scipy.interpolate import CubicSpline
            t = ctx.template
            r = np.correlate(t, t, mode="full")                # lags -(n-1) .. n-1
            up = 16
            n = r.size
            spec = np.fft.rfft(r, n)
            fine = np.fft.irfft(spec, n * up) * up
            lags = np.arange(n * up) / up - (t.size - 1)
            self._acf[key] = CubicSpline(lags, fine, extrapolate=False)
        return self._acf[key]

    def estimate(self, frame, ctx, response=None):
        from scipy.optimize import least_squares
        if response is None:
            response = context_response(frame, ctx)
        base = super().estimate(frame, ctx, response)
        fs = ctx.fs_hz
        z, lead = self._mf(frame, ctx, response=response)
        i0 = base.toa_s * fs - lead                            # fractional index of the first path
        a = max(int(np.floor(i0 - self.before_s * fs)), 0)
        b = min(int(np.ceil(i0 + self.after_s * fs)) + 1, z.size)
        if b - a < 8:
            return base
        n = np.arange(a, b, dtype=float)
        seg = z[a:b]
        acf = self._autocorr(ctx)

        def basis(taus):
            m = np.stack([acf(n - tk) for tk in taus], axis=1)
            return np.nan_to_num(m)

        # greedy seeding on the residual, the first path fixed at the leading edge
        taus = [i0]
        for _ in range(self.n_paths - 1):
            A = basis(taus)
            coef = np.linalg.lstsq(A, seg, rcond=None)[0]
            res = seg - A @ coef
            j = int(np.argmax(np.abs(res)))
            cand = float(n[j])
            if min(abs(cand - t) for t in taus) < 2:           # too close to an existing path
                break
            taus.append(cand)

        def resid(x):
            A = basis(x)
            coef = np.linalg.lstsq(A, seg, rcond=None)[0]
            return seg - A @ coef

        lo = np.array(taus) - 3
        hi = np.array(taus) + 3
        sol = least_squares(resid, np.array(taus), bounds=(lo, hi), x_scale=1.0, max_nfev=60)
        first = float(sol.x[0])
        if not np.isfinite(first) or abs(first - i0) > 2:       # a fit that ran away: keep the edge
            return base
        return ToaEstimate((first + lead) / fs, base.coarse_s, base.peak, base.snr_db)


ESTIMATORS["dt_leading_edge_ml"] = lambda **kw: DtLeadingEdgeML(**kw)
