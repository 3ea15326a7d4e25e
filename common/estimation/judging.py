"""Stages 4-5 of the receiver: judge each link, and settle the fix without blocked links.

A link is judged against where the other links put the robot (leave one out):
its excess attenuation over free space at that range, its phase non-linearity,
its lateness and its peak ratio go to the detector in one batch.  A link whose
direct path the plan's walls and doors put under the link budget's receivable
threshold is marked not judged (``ReceiverParams.budget_1m_db``): the detector's
call on it stays for the fix, but it says nothing about a body.  A link the
detector calls a body, or one attenuated as through a wall, leaves the fix
while enough links remain, and the links are judged again against the new fix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.detection.detector import DetectorParams, LinkFeatures, classify_many, excess_attenuation_db
from common.estimation.budget import first_path_snr_db
from common.estimation.fixing import Solver, rms_residual
from common.estimation.links import LinkMeasurements
from common.estimation.position import Fix

__all__ = ["judge_links", "settle", "Settled"]


def judge_links(solver: Solver, links: LinkMeasurements, used: np.ndarray, prev: Fix,
                detector: DetectorParams) -> tuple[Fix, list[LinkFeatures | None]]:
    """The fix of the ``used`` links, and each link judged against the fix of the other
    used links (leave one out)."""
    g, params, n = solver.geometry, solver.params, solver.n
    full = solver.solve_from(used, prev)
    # the link's lateness needs a reference fix without it; a used link with no link to
    # spare fits the fix exactly, so its lateness is not observed
    spare = used.sum() - 1 >= g.need
    refs = solver.leave_one_out(used, [i for i in range(n) if used[i] and spare and links.stats[i] is not None],
                                full)
    out = []
    ref_of = {i: refs.get(i, (full.position_m, full.bias_m)) for i in range(n)}
    loss_db = np.zeros(n)
    if g.plan is not None:
        # what the plan's walls and doors do on each link, at that link's reference fix
        positions = np.array([ref_of[i][0] for i in range(n)])
        planned, loss_db = g.plan_link_view(links.band_hz(), positions)
    judged = np.ones(n, bool)
    against: dict = {}
    if g.plan is not None:              # the plan's walls divided out, every such link's at once
        ids = [i for i in range(n) if planned[i] is not None and links.stats[i] is not None]
        against = dict(zip(ids, links.stats_against_many(ids, [_on_link_grid(links, i, planned[i]) for i in ids])))
    for i in range(n):
        st = links.stats[i]
        if st is None:
            out.append(None)
            continue
        position, bias = ref_of[i]
        independent = not used[i] or i in refs
        st = against.get(i, st)
        # where the direct path should be, from the other links; the window holds the
        # first arrival the receiver saw, judged against free space there (and the
        # plan's walls: the solver's ranges have their delay taken off)
        d_hat, expected = g.expected_amplitude(i, position)
        if params.budget_1m_db is not None and loss_db[i] > 0:
            # the plan's direct path under the leading edge's reach: not judged
            judged[i] = first_path_snr_db(params.budget_1m_db, expected, loss_db[i]) >= params.judge_min_snr_db
        lateness = float(solver.rho[i] - d_hat - bias) if independent else float("nan")
        if lateness < -params.early_m:
            lateness = float("nan")      # the reference is off, not this link (ReceiverParams.early_m)
        out.append((excess_attenuation_db(st.att_raw_db, expected), st.phase_nl_rad, lateness,
                    st.peak_ratio_db))
    # every link of the round scored at once (one likelihood evaluation, not n)
    rows = [i for i in range(n) if out[i] is not None]
    if rows:
        conf, human = classify_many(np.array([out[i] for i in rows]), detector)
        for j, i in enumerate(rows):
            att, phase, lateness, peak = out[i]
            out[i] = LinkFeatures(att, phase, lateness, float(conf[j]), bool(human[j]), peak, bool(judged[i]))
    return full, out


def _on_link_grid(links: LinkMeasurements, i: int, h: np.ndarray) -> np.ndarray:
    f_link = links.transfers[i][0]
    f_grid = links.band_hz()
    if f_link.shape == f_grid.shape and np.allclose(f_link, f_grid):
        return h
    return np.interp(f_link, f_grid, h.real) + 1j * np.interp(f_link, f_grid, h.imag)


@dataclass(frozen=True)
class Settled:
    """Stage 5's output: the links left in, the fix of them, each link's features, and
    the links in the fix at each round (the first is the round's input)."""

    used: np.ndarray
    fix: Fix
    features: list[LinkFeatures | None]
    rounds: tuple[np.ndarray, ...]


def settle(solver: Solver, links: LinkMeasurements, used: np.ndarray, fix: Fix,
           detector: DetectorParams) -> Settled:
    """Drop the most obstructed link while obstructed links remain and enough are left."""
    params, n, need = solver.params, solver.n, solver.geometry.need
    used = used.copy()
    rounds = []
    for _ in range(n):
        rounds.append(used.copy())
        fix, feats = judge_links(solver, links, used, fix, detector)
        bad = [i for i in range(n) if used[i] and feats[i] is not None
               and (feats[i].human or feats[i].excess_att_db > params.nlos_att_db)]
        if bad or rms_residual(fix) > params.inconsistent_rms_m:
            # the culprit is the most attenuated of the suspects, and every link
            # attenuated at all is one: a wall's late link biases the reference fixes
            # of the others, so a clear link can read late (or early) and "human"
            # against them while the wall reads merely attenuated; with one link to
            # spare lateness cannot tell them apart, attenuation (nearly independent
            # of the fix) can.  With no suspect, an inconsistent fix keeps its links
            # (a door delays by centimetres and attenuates by a few dB).
            bad = bad + [i for i in range(n) if used[i] and feats[i] is not None and i not in bad
                         and feats[i].excess_att_db > params.weak_nlos_att_db]
        if not bad or used.sum() <= need:
            break
        worst = max(bad, key=lambda i: feats[i].excess_att_db)
        used[worst] = False
    return Settled(used, fix, feats, tuple(rounds))
