"""Stages 2-3 of the receiver: the first fix, and the search for a wild link.

A link whose direct path a body hides can lock its ToA on a ray metres late.
The fix of all links then fits nobody (or the closed form has no root), and
the link has to leave the fix before any link can be judged against it.
:class:`Solver` fits subsets of an epoch's links; :func:`first_fix` is the fix
of all links, or of all but the wild one.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations, islice
from typing import Iterator

import numpy as np

from common.detection.detector import excess_attenuation_db
from common.estimation.links import LinkMeasurements
from common.estimation.params import EpochGeometry, Prior, ReceiverParams
from common.estimation.position import Fix, GeometryError, gauss_newton, gauss_newton_many, locate, locate_many

__all__ = ["Solver", "FirstFix", "first_fix", "best_inside_prior", "largest_consistent_subset", "rms_residual"]


def rms_residual(fix: Fix) -> float:
    """RMS range residual of a fix (m)."""
    return float(np.sqrt(np.mean(fix.residuals_m ** 2)))


class Solver:
    """Fixes of subsets (boolean masks) of one epoch's links."""

    def __init__(self, geometry: EpochGeometry, pseudoranges_m: np.ndarray, params: ReceiverParams):
        self.geometry = geometry
        self.rho = np.asarray(pseudoranges_m, float)
        self.params = params

    @property
    def n(self) -> int:
        return self.geometry.n

    def solve(self, mask: np.ndarray) -> Fix:
        """The closed-form fix of the links in ``mask`` (``GeometryError`` without a root)."""
        g = self.geometry
        return locate(g.anchors_m[mask], self.rho[mask], known_height_m=g.known_height_m, bounds=g.bounds,
                      sigma_m=self.params.range_sigma_m)

    def solve_many(self, masks: np.ndarray) -> list[Fix | None]:
        """:meth:`solve` of many subsets at once (None where it would raise), to rounding."""
        g = self.geometry
        return locate_many(g.anchors_m, self.rho, masks, known_height_m=g.known_height_m, bounds=g.bounds,
                           sigma_m=self.params.range_sigma_m)

    def solve_from(self, mask: np.ndarray, start: Fix, warm_first: bool = False) -> Fix:
        """A subset's fix: the closed form, or Gauss-Newton started at a fix of a
        superset (first, with ``warm_first``: a subset without one link is close to
        it and needs no root selection); ``start`` itself if both fail."""
        g = self.geometry
        p0 = start.position_m.copy()
        if g.known_height_m is not None:
            p0[2] = g.known_height_m

        def warm():
            return gauss_newton(g.anchors_m[mask], self.rho[mask], p0, start.bias_m, self.params.range_sigma_m,
                                known_height=g.known_height_m is not None, tol_m=self.params.reference_tol_m)

        tries = [lambda: self.solve(mask), warm]
        for attempt in (tries[::-1] if warm_first else tries):
            try:
                return attempt()
            except GeometryError:
                continue
        return start

    def leave_one_out(self, used: np.ndarray, links: list[int], start: Fix) -> dict[int, tuple[np.ndarray, float]]:
        """``i -> (position, bias)`` of the fix of the ``used`` links without link ``i``, for each
        ``i`` of ``links``: what :meth:`solve_from` ``(used without i, start, warm_first=True)``
        gives, with the Gauss-Newton runs of all of them batched; a subset whose batched run
        fails is solved by :meth:`solve_from`."""
        g = self.geometry
        if not links:
            return {}
        masks = np.tile(used, (len(links), 1))
        masks[np.arange(len(links)), links] = False
        p0 = start.position_m.copy()
        if g.known_height_m is not None:
            p0[2] = g.known_height_m
        pos, bias, ok = gauss_newton_many(g.anchors_m, self.rho, masks, p0, start.bias_m, self.params.range_sigma_m,
                                          known_height=g.known_height_m is not None, tol_m=self.params.reference_tol_m)
        out = {}
        for k, i in enumerate(links):
            if ok[k]:
                out[i] = (pos[k], float(bias[k]))
            else:
                ref = self.solve_from(masks[k], start, warm_first=True)
                out[i] = (ref.position_m, ref.bias_m)
        return out

    def one_link_out(self) -> Iterator[tuple[int, np.ndarray, Fix]]:
        """Each fix of all links but one: ``(i, mask, fix)`` for the link ``i`` left out
        (none with no link to spare; a subset without a root is skipped)."""
        if self.n - 1 < self.geometry.need:
            return
        masks = ~np.eye(self.n, dtype=bool)
        for i, fix in enumerate(self.solve_many(masks)):
            if fix is not None:
                yield i, masks[i], fix


@dataclass(frozen=True)
class FirstFix:
    """Stages 2-3's output: the fix to judge the links against (None: no fix this epoch)."""

    fix: Fix | None
    used: np.ndarray            # bool per link
    wild_link: int | None       # the link left out as wild, if any
    error: str | None = None
    all_links_rms_m: float = float("inf")     # RMS residual of the fix of all links (inf: no root)


def first_fix(solver: Solver, links: LinkMeasurements, prior: Prior | None) -> FirstFix:
    """The fix of all links, or, when it holds a wild link, of all but the culprit."""
    n, params = solver.n, solver.params
    used = np.ones(n, bool)
    try:
        fix0 = solver.solve(used)
        agree = rms_residual(fix0)
        wild = agree > params.wild_rms_m
    except GeometryError as e:
        # one wild link (a body hiding the direct path by metres) can leave the closed
        # form without a valid root
        fix0, wild, no_root, agree = None, True, str(e), float("inf")
    if not wild:
        return FirstFix(fix0, used, None, None, agree)
    # or give a root that fits nobody: the attenuation of the links read against such
    # a fix points at the wrong one, so each one-link-out hypothesis is read instead
    pick = _without_culprit(solver, links, prior)
    if pick is not None and (rms_residual(pick[0]) <= params.wild_rms_m or n - 1 <= solver.geometry.need + 1):
        fix0, worst = pick
        used[worst] = False
        return FirstFix(fix0, used, worst, None, agree)
    # several links blocked at once (a body beside the robot, rubble, two walls): the
    # largest subset of links that agrees with itself
    subset = largest_consistent_subset(solver, links, prior)
    if subset is not None:
        return FirstFix(subset[0], subset[1], None, None, agree)
    if pick is not None:
        fix0, worst = pick
        used[worst] = False
        return FirstFix(fix0, used, worst, None, agree)
    if fix0 is None:
        return FirstFix(None, np.zeros(n, bool), None, no_root, agree)
    return FirstFix(fix0, used, None, None, agree)


def _without_culprit(solver: Solver, links: LinkMeasurements, prior: Prior | None):
    """``(fix, i)`` without the wild link ``i``, or None.

    With one link to spare every subset fits exactly, so ranges alone cannot tell
    which link is wrong; they only rule out a link that would have to be early (an
    obstruction only ever delays the first arrival).  Which link is latest is no
    evidence: it follows from the geometry, not from the error.  Of the links that
    would be late, the one whose signal is most attenuated against the fix of the
    others is taken (the body hiding its direct path leaves its first arrival
    weak); a link with no usable signal, or when no signal is usable at all, by its
    lateness.  With a ``prior``, the hypotheses whose fix is inside it come first.
    With two links to spare, a hypothesis whose links agree (``params.fde_rms_m``) comes
    before all: the link it leaves out is then wrong whichever way (an anchor announced
    in the wrong place, or with its clock off, reads early too).
    """
    params, g = solver.params, solver.geometry
    best, pick = (False, False, -np.inf, -np.inf), None
    checkable = solver.n - 1 > g.need
    for i, _, cand in solver.one_link_out():
        d_hat, amp = g.expected_amplitude(i, cand.position_m)
        late = solver.rho[i] - d_hat - cand.bias_m
        # the others agree with a link to spare: whatever is wrong is link i itself, early or
        # not (an anchor announced in the wrong place, or its clock, makes a link early)
        consistent = checkable and rms_residual(cand) <= params.fde_rms_m
        if late < -params.early_m and not consistent:
            continue
        st = links.stats[i]
        att = excess_attenuation_db(st.att_raw_db, amp) if st is not None else np.inf
        merit = (consistent, prior is None or prior.holds(cand.position_m), att,
                 late - params.culprit_rms_weight * rms_residual(cand))
        if merit > best:
            best, pick = merit, (cand, i)
    return pick


def largest_consistent_subset(solver: Solver, links: LinkMeasurements, prior: Prior | None,
                              budget: int | None = None) -> tuple[Fix, np.ndarray] | None:
    """Fault detection and exclusion over more than one link: ``(fix, used)`` of the
    largest subset of links whose fix fits them within ``params.fde_rms_m`` and keeps
    a link to spare (so that the fit means something), or None.

    Subsets are tried with 2, 3, ... links left out (one left out is
    :func:`_without_culprit`'s), up to ``params.fde_budget`` fixes.  Among the
    consistent subsets of the largest size: those whose fix lies inside the prior
    first, then those that leave out no link that would have to be early against the
    subset's fix (an obstruction only delays; a wrong anchor may read early), then the
    ones that leave out the most attenuated links (an obstruction attenuates as it
    delays), then the best fit.
    """
    params, g, n = solver.params, solver.geometry, solver.n
    budget = params.fde_budget if budget is None else budget
    tried = 0
    for k in range(2, n - g.need):
        best, pick = None, None
        outs = list(islice(combinations(range(n), k), max(budget - tried, 0)))
        tried += len(outs)
        masks = np.ones((len(outs), n), bool)
        for row, out in enumerate(outs):
            masks[row, list(out)] = False
        for out, mask, cand in zip(outs, masks, solver.solve_many(masks) if outs else ()):
            if cand is None:
                continue
            rms = rms_residual(cand)
            if rms > params.fde_rms_m:
                continue
            late, att = [], 0.0
            for i in out:
                d_hat, amp = g.expected_amplitude(i, cand.position_m)
                late.append(solver.rho[i] - d_hat - cand.bias_m)
                st = links.stats[i]
                att += excess_attenuation_db(st.att_raw_db, amp) if st is not None else 60.0
            merit = (prior is None or prior.holds(cand.position_m), min(late) >= -params.early_m, att, -rms)
            if best is None or merit > best:
                best, pick = merit, (cand, mask)
        if pick is not None or tried >= budget:
            return pick
    return None


def best_inside_prior(solver: Solver, prior: Prior) -> np.ndarray | None:
    """The links of the best one-link-out fix inside the prior (None if none is):
    nearest the prior's centre plus its RMS residual (with five links or more, a
    hypothesis that kept a wild link fits badly)."""
    best, pick = np.inf, None
    for _, m, cand in solver.one_link_out():
        d = float(np.linalg.norm(cand.position_m - prior.centre))
        if d <= prior.radius_m and d + rms_residual(cand) < best:
            best, pick = d + rms_residual(cand), m
    return pick
