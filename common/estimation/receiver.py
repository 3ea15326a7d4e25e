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

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from common.detection.detector import DetectorParams, LinkFeatures
from common.estimation.fixing import FirstFix, Solver, best_inside_prior, first_fix
from common.estimation.judging import settle
from common.estimation.links import LinkMeasurements, measure_links
from common.estimation.params import EpochGeometry, ReceiverParams, check_prior
from common.estimation.position import Fix
from common.estimation.toa import ToaContext, ToaEstimator
from common.propagation.radio import RadioConfig

__all__ = ["EpochResult", "EpochTrace", "process_epoch"]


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
    links = measure_links(frames, contexts, estimator, cfg, detector)
    solver = Solver(geometry, links.pseudoranges_m(geometry.tx_times_s), params)
    first = first_fix(solver, links, prior)
    if first.fix is None:
        return EpochResult(None, links.toas_s, [None] * n, first.used, first.error,
                           EpochTrace(links, first, (), False) if trace else None)
    out = settle(solver, links, first.used, first.fix, detector)
    rounds, rechoice = out.rounds, False
    if prior is not None and not out.used.all() and not prior.holds(out.fix.position_m):
        # the links left out were the wrong ones: a link whose first arrival is a strong
        # ray metres late reads clear, and another link goes in its place.  Of the
        # hypotheses with one link left out, the one whose fix is where the robot can be
        alt = best_inside_prior(solver, prior)
        if alt is not None:
            out = settle(solver, links, alt, solver.solve(alt), detector)
            rounds, rechoice = rounds + out.rounds, True
    return EpochResult(out.fix, links.toas_s, out.features, out.used, None,
                       EpochTrace(links, first, rounds, rechoice) if trace else None)
