"""A site's link budget and geometry along the robots' paths: can any receiver fix there?

For every point of a path and every anchor, the first path's ``E / N0`` is the
link budget's (``Es / N0`` of a clear 1 m link, times the symbols a frame
averages, over ``d^2``) times the power the site's walls and doors let
through on the segment (their mean transmission over the band; bodies are
what the robot looks for and do not count).  A link is receivable when that
exceeds ``min_snr_db`` (the leading-edge detector asks 5.5 noise sigmas of its
matched filter, 15 dB); a point is fixable when it has at least ``need + 1``
receivable links (a fix and one spare to check it), and the position error
bound (:func:`common.estimation.bounds.peb_m`) of its receivable links says
how well any unbiased receiver can do there.

Pure: numpy in, numbers out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.estimation.bounds import peb_m
from common.estimation.position import GeometryError
from common.propagation.scene import Scene, crossings_response, segment_crossings

__all__ = ["PathBudget", "RECEIVABLE_SNR_DB", "frame_budget_db", "first_path_snr_db", "link_snr_db", "path_budget"]

#: the first-path ``E / N0`` (dB) at which a link is receivable: the leading-edge detector asks
#: 5.5 noise sigmas of its matched filter
RECEIVABLE_SNR_DB = 15.0


def frame_budget_db(snr_1m_db: float, n_symbols: int) -> float:
    """First-path ``E / N0`` (dB) of a clear 1 m link after a frame's averaging: ``Es / N0`` of
    one symbol times the symbols averaged."""
    return snr_1m_db + 10 * np.log10(n_symbols)


def first_path_snr_db(budget_1m_db, amplitude, loss_db):
    """First-path ``E / N0`` (dB) of a link whose free-space amplitude is ``amplitude`` (the
    anchor's gain times ``d ** (-n / 2)``) and whose direct path walls take ``loss_db`` off."""
    return budget_1m_db + 20 * np.log10(np.maximum(amplitude, 1e-30)) - loss_db


@dataclass(frozen=True)
class PathBudget:
    """Figures of a path's link budget (fractions of its points, metres, dB)."""

    points: int
    fixable_fraction: float
    receivable_links_median: float
    peb_median_m: float
    peb_p95_m: float
    weakest_link_snr_db: float
    strongest_link_snr_db: float
    min_snr_db: float
    spare: int

    def describe(self) -> str:
        return (f"{self.fixable_fraction:.0%} of {self.points} path points have {self.spare} spare receivable "
                f"link(s) or more (median {self.receivable_links_median:.0f} links above {self.min_snr_db:.0f} dB); "
                f"position error bound median {self.peb_median_m * 1e3:.2f} mm, p95 {self.peb_p95_m * 1e3:.2f} mm")


def link_snr_db(anchors_m: np.ndarray, points_m: np.ndarray, scene: Scene, snr_1m_db: float, n_symbols: int,
                f_hz: np.ndarray, path_loss_exponent: float = 2.0) -> np.ndarray:
    """First-path ``E / N0`` (dB) of every anchor-point link, shape (points, anchors)."""
    a = np.asarray(anchors_m, float).reshape(-1, 3)
    p = np.asarray(points_m, float).reshape(-1, 3)
    d = np.linalg.norm(p[:, None, :] - a[None, :, :], axis=2)
    snr = frame_budget_db(snr_1m_db, n_symbols) - 10 * path_loss_exponent * np.log10(np.maximum(d, 1e-3))
    walls = Scene(slabs=scene.slabs)
    if walls.slabs:
        aa = np.repeat(a[None, :, :], len(p), axis=0).reshape(-1, 3)
        pp = np.repeat(p[:, None, :], len(a), axis=1).reshape(-1, 3)
        loss = np.zeros(len(aa))
        for k, hits in enumerate(segment_crossings(aa, pp, walls)):
            if hits:
                h = crossings_response(f_hz, hits)
                loss[k] = 10 * np.log10(max(float(np.mean(np.abs(h) ** 2)), 1e-30))
        snr = snr + loss.reshape(len(p), len(a))
    return snr


def path_budget(anchors_m: np.ndarray, points_m: np.ndarray, scene: Scene, snr_1m_db: float, n_symbols: int,
                f_hz: np.ndarray, beta_hz: float, known_height: bool, min_snr_db: float = RECEIVABLE_SNR_DB,
                spare: int = 1) -> PathBudget:
    """The budget of a path (see the module's text)."""
    a = np.asarray(anchors_m, float).reshape(-1, 3)
    p = np.asarray(points_m, float).reshape(-1, 3)
    snr = link_snr_db(a, p, scene, snr_1m_db, n_symbols, f_hz)
    need = (3 if known_height else 4) + spare
    ok = snr >= min_snr_db
    pebs = []
    for k in range(len(p)):
        use = np.flatnonzero(ok[k])
        if use.size < need:
            pebs.append(np.inf)
            continue
        try:
            pebs.append(peb_m(a[use], p[k], beta_hz, 10 ** (snr[k, use] / 10), known_height=known_height))
        except GeometryError:
            pebs.append(np.inf)
    pebs = np.asarray(pebs)
    return PathBudget(len(p), float(np.mean(np.isfinite(pebs))), float(np.median(ok.sum(axis=1))),
                      float(np.quantile(pebs, 0.5, method="higher")), float(np.quantile(pebs, 0.95, method="higher")),
                      float(snr.min()), float(snr.max()),
                      min_snr_db, spare)
