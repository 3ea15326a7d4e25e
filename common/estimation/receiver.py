"""One positioning-and-detection epoch of the robot's receiver.

Frames in, fix and per-link detections out, in the paper's order:

1. measure the links: each anchor's symbol response, its ToA (dirty template
   and leading edge) and its transfer function (:mod:`~common.estimation.links`);
2. the first fix, of all links (Bancroft or the known-height closed form);
3. wild-link handling: a fix that fits nobody holds a link metres late, which
   leaves it first (:mod:`~common.estimation.fixing`);
4. judge each link against the fix of the others: the detector's call
   (:mod:`~common.estimation.judging`);
5. settle the fix without the links called a body or attenuated as through a
   wall, while enough links remain; a victim on a link therefore does not pull
   the robot's position.

With a prior (where the robot can be, from its last fix), a settled fix that
lies outside it is replaced by the one-link-out hypothesis inside.  Every
tuning value is a field of :class:`~common.estimation.params.ReceiverParams`.
Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from common.detection.detector import DetectorParams, LinkFeatures
from common.estimation.fixing import FirstFix, Solver, best_inside_prior, first_fix, rms_residual
from common.estimation.judging import settle
from common.estimation.links import LinkMeasurements, linear_delay_m, measure_links
from common.estimation.params import EpochGeometry, ReceiverParams, check_prior
from common.estimation.position import Fix, GeometryError
from common.estimation.toa import ToaContext, ToaEstimator
from common.propagation.radio import RadioConfig

__all__ = ["EpochResult", "EpochTrace", "process_epoch", "planned_ranges"]


@dataclass(frozen=True)
class EpochTrace:
    """The intermediate results of an epoch, for benches and diagnosis."""

    links: LinkMeasurements
    first: FirstFix
    rounds: tuple[np.ndarray, ...]      # links in the fix at each settling round
    prior_rechoice: bool                # the prior replaced the settled links


@dataclass(frozen=True)
class EpochResult:
    fix: Fix | None
    toa_s: np.ndarray
    features: list[LinkFeatures | None]
    used: np.ndarray            # bool per anchor: used in the final fix
    error: str | None = None
    trace: EpochTrace | None = None
    #: RMS residual of the fix of all links before any was left out (m; inf without one):
    #: how well the epoch's links agree with each other at all
    all_links_rms_m: float = float("inf")
    #: per link, why it is out of the fix ("" if in it): "inconsistent" (left out by the
    #: range checks: a wild or blocked link), "body" (called one) or "attenuated"
    why: tuple[str, ...] = ()
    #: per link, its range (the plan's delay taken off) less what the final fix predicts for
    #: it (m): near zero for the links in the fix, the link's error for those left out
    #: (what the anchor integrity checks read); empty without a fix
    range_residuals_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: per link, the whole symbol periods its training code says the capture was opened late
    #: by (:attr:`LinkMeasurements.slips`): a capture most of whose links read a slip gives
    #: ranges right modulo the period and every link attenuated, and is opened again
    slips: tuple[int, ...] = ()


def planned_ranges(geometry: EpochGeometry, links: LinkMeasurements, params: ReceiverParams,
                   prior, at: np.ndarray | None = None) -> np.ndarray:
    """The links' pseudo-ranges, less the delay the site's plan puts on each: its walls
    and doors on the segment from the anchor to ``at``, else to where the robot is
    (the prior's centre, else the fix of all links); unchanged without a plan or a
    place to start from.  (A blocked link pulls the fix of all links, so that fix is
    only the fallback, and the receiver evaluates the plan again at its answer.)"""
    rho = links.pseudoranges_m(geometry.tx_times_s)
    if geometry.plan is None:
        return rho
    if at is None and prior is not None:
        at = prior.centre
    if at is None:
        try:
            at = Solver(geometry, rho, params).solve(np.ones(geometry.n, bool)).position_m
        except GeometryError:
            return rho
    f = links.band_hz()
    return rho - np.array([0.0 if h is None else linear_delay_m(f, h) for h in geometry.plan_responses(f, at)])


def _readmit(solver: Solver, links: LinkMeasurements, first: FirstFix, out, detector: DetectorParams):
    """Links the wild-link search left out that agree with the settled fix after all
    (within ``params.fde_rms_m``, read clear by the detector) go back in: with two links
    wrong at once the search can leave out a good one, and a fix with a link to spare
    is one that can be checked.  Kept only if the fix of them all stays consistent."""
    params = solver.params
    resid = solver.rho - np.linalg.norm(solver.geometry.anchors_m - out.fix.position_m, axis=1) - out.fix.bias_m
    back = [i for i in range(solver.n) if not first.used[i] and not out.used[i] and out.features[i] is not None
            and not out.features[i].human and out.features[i].excess_att_db <= params.nlos_att_db
            and abs(resid[i]) <= params.fde_rms_m]
    if not back:
        return out
    used = out.used.copy()
    used[back] = True
    again = settle(solver, links, used, solver.solve_from(used, out.fix, warm_first=True), detector)
    if again.used.sum() > out.used.sum() and rms_residual(again.fix) <= params.fde_rms_m:
        return again
    return out


def process_epoch(frames: Sequence[np.ndarray], contexts: Sequence[ToaContext], geometry: EpochGeometry,
                  estimator: ToaEstimator, cfg: RadioConfig, detector: DetectorParams,
                  params: ReceiverParams = ReceiverParams(), prior: tuple[np.ndarray, float] | None = None,
                  trace: bool = False) -> EpochResult:
    """Estimate ToAs, fix, detect bodies per link, and re-fix without blocked links.

    Parameters
    ----------
    frames : one received frame per anchor (or the same summed frame, simultaneous mode)
    contexts : ToaContext per anchor
    geometry : the anchors, transmit times and gains, known height and bounds
    estimator : the ToA estimator
    cfg : the radio (its front end shapes the received pulse)
    detector : the likelihood test that calls a link a body
    params : the receiver's tuning
    prior : (position, radius), optional
        Where the robot can be at this epoch: its last fix and how far it can have
        moved since (m).  Only used to choose which links leave the fix, never as
        an equation of it: a wild-link hypothesis whose fix lies outside ranks after
        every one inside (a wild link can leave two exact three-link fixes metres
        apart, and the links of both read clear against them); and a settled fix
        with a link left out that lies outside is replaced by the one-link-out
        hypothesis inside, if there is one.  With every link in the fix it is not
        looked at.  A malformed prior is a ``ValueError``.
    trace : keep the intermediate results (:class:`EpochTrace`) in the result
    """
    prior = check_prior(prior)
    n = len(frames)
    links = measure_links(frames, contexts, estimator, cfg, detector, params.slip_margin_db)
    solver = Solver(geometry, planned_ranges(geometry, links, params, prior), params)
    first = first_fix(solver, links, prior)
    agree = first.all_links_rms_m
    if first.fix is None:
        return EpochResult(None, links.toas_s, [None] * n, first.used, first.error,
                           EpochTrace(links, first, (), False) if trace else None, agree, slips=links.slips)
    out = settle(solver, links, first.used, first.fix, detector)
    if geometry.plan is not None:
        # the plan's delays where the answer is, not where the epoch started from
        rho = planned_ranges(geometry, links, params, prior, at=out.fix.position_m)
        if np.max(np.abs(rho - solver.rho)) > 1e-3:
            solver = Solver(geometry, rho, params)
            out = settle(solver, links, out.used, solver.solve_from(out.used, out.fix, warm_first=True), detector)
    out = _readmit(solver, links, first, out, detector)
    rounds, rechoice = out.rounds, False
    if prior is not None and not out.used.all() and not prior.holds(out.fix.position_m):
        # the links left out were the wrong ones: a link whose first arrival is a strong
        # ray metres late reads clear, and another link goes in its place.  Of the
        # hypotheses with one link left out, the one whose fix is where the robot can be
        alt = best_inside_prior(solver, prior)
        if alt is not None:
            out = settle(solver, links, alt, solver.solve(alt), detector)
            rounds, rechoice = rounds + out.rounds, True
    why = tuple("" if out.used[i] else "inconsistent" if not first.used[i] or out.features[i] is None
                else "body" if out.features[i].human else "attenuated" for i in range(n))
    if geometry.bounds is not None:
        lo, hi = (np.asarray(x, float) for x in geometry.bounds)
        p = out.fix.position_m
        if np.any(p < lo - params.outside_margin_m) or np.any(p > hi + params.outside_margin_m):
            # a refinement walked out of the site (the closed forms never root there): no fix,
            # rather than one metres outside that the command center would refuse
            return EpochResult(None, links.toas_s, [None] * n, np.zeros(n, bool),
                               f"the fix left the site ({np.round(p, 1).tolist()} m)",
                               EpochTrace(links, first, rounds, rechoice) if trace else None, agree,
                               slips=links.slips)
    resid = solver.rho - np.linalg.norm(geometry.anchors_m - out.fix.position_m, axis=1) - out.fix.bias_m
    return EpochResult(out.fix, links.toas_s, out.features, out.used, None,
                       EpochTrace(links, first, rounds, rechoice) if trace else None, agree, why, resid,
                       links.slips)
