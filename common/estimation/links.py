"""Stage 1 of the receiver: measure every link of an epoch.

One ISI-free symbol response per link serves both the time of arrival (the
chosen :class:`~common.estimation.toa.ToaEstimator`) and the detection: the
link's direct-path transfer function, reduced to its raw attenuation, its
phase non-linearity and the ratio of its strongest to its first peak.  None of
this depends on where the robot is, so it is done once per link and epoch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from common.detection.detector import (DetectorParams, linear_phase_fit, peak_ratio_db, spectrum_stats_many,
                                      transfer_functions)
from common.estimation.toa import (SymbolResponse, ToaContext, ToaEstimator, code_slip, context_response,
                                   envelope, matched_filter, prime_responses)
from common.propagation.channel import C_M_S, grid_key
from common.propagation.radio import RadioConfig, RxSpectrum

__all__ = ["LinkStats", "LinkMeasurements", "measure_links", "rx_pulse_spectrum_fn", "linear_delay_m"]


class LinkStats(NamedTuple):
    """What a link's transfer function says, before any fix."""

    att_raw_db: float           # attenuation against a unit-gain path at 1 m (dB)
    phase_nl_rad: float         # RMS phase residual after the best linear phase (rad)
    peak_ratio_db: float        # strongest peak over the first arrival's (dB)


@dataclass(frozen=True)
class LinkMeasurements:
    """Stage 1's output: per link, its ToA and (None where it had no usable response) its stats."""

    toas_s: np.ndarray
    stats: tuple[LinkStats | None, ...]
    #: per link, its direct-path transfer function ``(f_hz, h)`` (None where it had none)
    transfers: tuple = ()
    #: per link, the whole symbol periods its training code says the capture was opened
    #: late by (:func:`common.estimation.toa.code_slip`; 0 where aligned or unreadable)
    slips: tuple[int, ...] = ()

    def band_hz(self) -> np.ndarray:
        """The frequencies the links' transfer functions share (the detector's band), or a
        64-point grid of 3.5-10 GHz when no link has one."""
        for t in self.transfers:
            if t is not None:
                return t[0]
        return np.linspace(3.5e9, 10e9, 64)

    def stats_against(self, i: int, expected) -> LinkStats | None:
        """Link ``i``'s stats with what the site's plan predicts on it (``expected``: its
        transmission on the link's own frequencies, or None) divided out: a wall the
        plan knows then reads as free space."""
        return self.stats_against_many([i], [expected])[0]

    def stats_against_many(self, links: Sequence[int], expected: Sequence) -> list[LinkStats | None]:
        """:meth:`stats_against` of several links at once (``expected[k]`` on link ``links[k]``)."""
        out: list[LinkStats | None] = [self.stats[i] for i in links]
        rows = [k for k, (i, e) in enumerate(zip(links, expected))
                if e is not None and out[k] is not None and self.transfers and self.transfers[i] is not None]
        raw = _stats_rows([(self.transfers[links[k]][0],
                            self.transfers[links[k]][1] / np.where(np.abs(expected[k]) > 1e-12, expected[k], 1e-12))
                           for k in rows])
        for k, (att, phase) in zip(rows, raw):
            out[k] = LinkStats(att, phase, out[k].peak_ratio_db)
        return out

    def pseudoranges_m(self, tx_times_s: np.ndarray) -> np.ndarray:
        """``c (toa - tx)`` of each link (m)."""
        return (self.toas_s - np.asarray(tx_times_s)) * C_M_S


def measure_links(frames: Sequence[np.ndarray], contexts: Sequence[ToaContext], estimator: ToaEstimator,
                  cfg: RadioConfig, detector: DetectorParams, slip_margin_db: float = 6.0) -> LinkMeasurements:
    """ToA, transfer-function statistics and code alignment of every link (one frame and
    context per anchor); ``slip_margin_db``: :func:`common.estimation.toa.code_slip`'s margin."""
    responses = []
    for fr, ctx in zip(frames, contexts):
        try:
            responses.append(context_response(fr, ctx))
        except ValueError:
            responses.append(None)
    many = getattr(estimator, "estimate_many", None)      # an estimator of one's own may have estimate only
    estimates = many(frames, contexts, responses) if many is not None else \
        [estimator.estimate(fr, ctx, response=r) for fr, ctx, r in zip(frames, contexts, responses)]
    toas = np.array([e.toa_s for e in estimates])
    prime_responses(responses, matched=False)       # the passband responses the transfer functions read
    peaks, transfers = [], []
    for ctx, r, toa, tf in zip(contexts, responses, toas, _transfers(contexts, responses, toas, cfg, detector)):
        try:
            if isinstance(tf, ValueError):
                raise tf
            y = r[0]
            f, h = tf
            if ctx.prefiltered:
                env = envelope(y)
            elif isinstance(r, SymbolResponse):
                env = r.envelope(ctx.template)          # the estimator's, already computed
            else:
                env = envelope(matched_filter(y, ctx.template))
            peaks.append(peak_ratio_db(env, ctx.fs_hz, ctx.template_lead, float(toa)))
            transfers.append((f, h))
        except ValueError:
            peaks.append(None)
            transfers.append(None)
    # every link's attenuation and phase residual at once (the links share the detector's band)
    raw = _stats_rows([t for t in transfers if t is not None])
    stats, at = [], 0
    for t, peak in zip(transfers, peaks):
        if t is None:
            stats.append(None)
        else:
            stats.append(LinkStats(*raw[at], peak))
            at += 1
    slips = tuple(0 if r is None or not np.isfinite(toa) else code_slip(fr, ctx, float(toa), slip_margin_db)
                  for fr, ctx, r, toa in zip(frames, contexts, responses, toas))
    return LinkMeasurements(toas, tuple(stats), tuple(transfers), slips)


def linear_delay_m(f_hz: np.ndarray, h: np.ndarray) -> float:
    """The delay (m) of the best linear phase of ``h`` over ``f_hz``, weighted by ``|h|``:
    what a wall adds to a link's first arrival (a lossless slab of ``n`` and ``d``
    gives ``(n - 1) d``)."""
    return -linear_phase_fit(np.asarray(f_hz, float), h)[0] / (2 * np.pi) * C_M_S


def rx_pulse_spectrum_fn(ctx: ToaContext, cfg: RadioConfig):
    """``f -> Psi(f) H_fe(f)`` of the anchor's pulse as received (cached on the context by
    :func:`common.propagation.radio.toa_context`; built here for a context made another way)."""
    fn = ctx.params.get("rx_spectrum")
    if fn is not None:
        return fn
    pulse = ctx.params.get("pulse")
    if pulse is None:
        raise ValueError("the ToA context carries no pulse (params['pulse'])")
    return RxSpectrum(pulse, cfg.front_end)


def _stats_rows(transfers: Sequence[tuple]) -> list[tuple[float, float]]:
    """:func:`~common.detection.detector.spectrum_stats` of each ``(f, h)``, the transfer
    functions on one grid in one call (the usual case: every link's is on the detector's
    band), per grid otherwise; in the given order."""
    out: list = [None] * len(transfers)
    groups: dict = {}
    for k, (f, _) in enumerate(transfers):
        groups.setdefault(grid_key(f), []).append(k)
    for ks in groups.values():
        f = transfers[ks[0]][0]
        att, phase = spectrum_stats_many(f, np.stack([transfers[k][1] for k in ks]))
        for k, a, p in zip(ks, att.tolist(), phase.tolist()):
            out[k] = (a, p)
    return out


def _transfers(contexts, responses, toas, cfg: RadioConfig, detector: DetectorParams) -> list:
    """Every link's direct-path transfer function (:func:`transfer_functions`, the links of one
    response rate at once): ``(f, h)``, or the ``ValueError`` that says why it has none."""
    out: list = [ValueError("no symbol response or no ToA")] * len(contexts)
    by_rate: dict = {}
    for k, (ctx, r, toa) in enumerate(zip(contexts, responses, toas)):
        if r is not None and np.isfinite(toa):
            by_rate.setdefault(float(ctx.fs_hz), []).append(k)
    for fs, ks in by_rate.items():
        got = transfer_functions([responses[k][0] for k in ks], fs, [float(toas[k]) for k in ks],
                                 [rx_pulse_spectrum_fn(contexts[k], cfg) for k in ks], detector)
        for k, tf in zip(ks, got):
            out[k] = tf
    return out
