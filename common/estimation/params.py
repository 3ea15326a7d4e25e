"""Every tuning value of the robot's receiver chain, and an epoch's geometry.

:class:`ReceiverParams` is frozen (like :class:`common.detection.fusion.FusionParams`):
a chain is configured once, and every value carries its unit and its reason.
:class:`EpochGeometry` is what an epoch's links are measured against: where the
anchors say they are, when their frames start, how strong they transmit, and
what bounds the fix.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from common.estimation.budget import RECEIVABLE_SNR_DB
from common.propagation.scene import crossings_responses, segment_crossings

__all__ = ["ReceiverParams", "EpochGeometry", "Prior", "check_prior"]


@dataclass(frozen=True)
class ReceiverParams:
    """Tuning of the receiver chain (units in the names; defaults are the shipped chain)."""

    #: Range standard deviation of a clear link (m); residuals beyond
    #: ``inconsistent_sigmas`` of it make a fix inconsistent.
    range_sigma_m: float = 0.003
    #: How many ``range_sigma_m`` of RMS residual make a fix inconsistent (a link
    #: through a door or wall left in it).
    inconsistent_sigmas: float = 3.0
    #: A link whose excess attenuation exceeds this is left out of the fix while
    #: enough links remain, as is one the detector calls a body (dB).
    nlos_att_db: float = 6.0
    #: In an inconsistent fix with no link over ``nlos_att_db``, every link
    #: attenuated beyond this is a suspect (a door delays the first arrival by
    #: centimetres and attenuates it by a few dB) (dB).
    weak_nlos_att_db: float = 1.5
    #: A link that arrives more than this before the fix of the other links predicts
    #: is not late because of anything on it: that fix is off, so its lateness is
    #: reported as not observed (m).
    early_m: float = 0.05
    #: A fix of all links whose RMS residual exceeds this holds a wild link (a ToA
    #: metres late): the receiver's "good fix" threshold (m).
    wild_rms_m: float = 0.5
    #: Among wild-link hypotheses equally attenuated, lateness minus this many times
    #: the hypothesis' RMS residual picks one (m per m).
    culprit_rms_weight: float = 10.0
    #: Fault detection and exclusion over several links: a subset of links is
    #: consistent when its fix fits it within this RMS (m): a wall left in biases a
    #: fix by decimetres at most, a blocked link's ray is metres late.
    fde_rms_m: float = 0.15
    #: At most this many subset fixes per epoch in that search (its bounded work).
    fde_budget: int = 200
    #: Convergence of the Gauss-Newton reference fixes (m): ranges are good to mm,
    #: a micrometre is plenty.
    reference_tol_m: float = 1e-6
    #: The emulated robot's "good fix" (m of RMS residual): only such a fix feeds
    #: the clock tracking and the prior.
    good_fix_rms_m: float = 0.3
    #: A good fix with no link to spare fits any ranges; the robot tracks with it only
    #: if the fix of all the epoch's links agreed within this (m), or it lies inside
    #: the prior.
    trust_rms_m: float = 0.05
    #: A settled fix farther than this outside the site's bounds is no fix (m): the closed
    #: forms keep their roots within 0.5 m of the site, a Gauss-Newton refinement may not.
    outside_margin_m: float = 1.0
    #: A good fix feeds the clock tracking only if its bias is within this of the
    #: tracking's prediction (m) ...
    clock_jump_m: float = 1.0
    #: ... plus this per second since the last fix that fed it (m/s): the rate of two
    #: fixes 0.1 s apart is good to about 0.15 m/s.
    clock_jump_rate_m_s: float = 1.0
    #: The oscillator's largest drift (dimensionless): the bound while one fix has fed the
    #: tracking and its rate is not known yet (2 ppm: a temperature-compensated crystal).
    clock_max_drift: float = 2e-6
    #: The clock tracking keeps the biases of this many fixes that fed it, within
    #: ``clock_window_s`` of the latest, and extrapolates the robust line through them
    #: (:func:`common.estimation.tracking.clock_line`).
    clock_points: int = 10
    clock_window_s: float = 2.0
    #: The capture opens this long before the predicted first arrival (s).
    guard_s: float = 3e-9
    #: A link's training code reads the capture opened whole symbol periods late when the
    #: ISI model of that shift leaves this much less of the first arrival's energy
    #: unexplained than the aligned model (dB; :func:`common.estimation.toa.code_slip`).
    slip_margin_db: float = 6.0
    #: Acquisition: a capture with no good fix is retried with the window moved by
    #: ``acquisition_step_symbols`` of a symbol period, up to this many steps each way.
    acquisition_steps: int = 8
    acquisition_step_symbols: float = 0.5
    #: Acquisition runs until two fixes give the clock's rate, or after this many
    #: missed epochs in a row.
    reacquire_after_misses: int = 2
    #: Radius of the prior around the last good fix (m), plus twice the distance the
    #: robot can have driven since.  It rules out hypotheses metres away (a wild
    #: link), not decimetres: a wall left in the fix biases it by 0.1-0.4 m, and a
    #: smaller radius lets such a fix pull the next epochs' hypotheses to it.
    prior_base_m: float = 1.0
    #: The prior is dropped once the last good fix is older than this (s).
    prior_max_age_s: float = 2.0
    #: With no good fix for this long, the robot forgets its clock tracking and its
    #: prior and acquires from scratch (s): whatever state a bad stretch left.
    reset_after_s: float = 1.0
    #: The link budget: first-path ``E / N0`` of a clear 1 m link after a frame's
    #: averaging (dB; the site's ``snr_1m_db`` plus ``10 log10(n_symbols)``), or None.
    #: With it and a plan, a link whose direct path the plan's walls and doors put
    #: under ``judge_min_snr_db`` (the budget's receivable threshold, the leading
    #: edge's 5.5 noise sigmas) is *not judged*: what arrives first is a ray round the
    #: walls, and a body on the direct path would change nothing the receiver sees.
    budget_1m_db: float | None = None
    judge_min_snr_db: float = RECEIVABLE_SNR_DB

    def __post_init__(self):
        for name, value in vars(self).items():
            if value is None and name == "budget_1m_db":
                continue
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"ReceiverParams.{name}: must be a finite number >= 0, got {value!r}")
        if self.clock_points < 2 or not self.clock_window_s > 0:
            raise ValueError("ReceiverParams: clock_points must be >= 2 and clock_window_s > 0")
        if self.range_sigma_m <= 0 or self.acquisition_step_symbols <= 0:
            raise ValueError("ReceiverParams: range_sigma_m and acquisition_step_symbols must be > 0")

    @property
    def inconsistent_rms_m(self) -> float:
        """RMS residual over which a fix is inconsistent (m)."""
        return self.inconsistent_sigmas * self.range_sigma_m


@dataclass(frozen=True, eq=False)
class EpochGeometry:
    """What an epoch's links are measured against.

    Attributes
    ----------
    anchors_m : ndarray, shape (n, 3)
        Announced anchor positions (site ENU, m).
    tx_times_s : ndarray, shape (n,)
        Transmit epoch of each anchor's frame relative to the frame start of the
        receiver's clock model (pseudo-range ``c (toa - tx)``).
    tx_gains : ndarray, shape (n,)
        Transmit amplitude of each anchor (path gain at 1 m).
    known_height_m : float or None
        The robot's antenna height when known (the fix then needs three links).
    bounds : (lo, hi) or None
        The box a fix must lie in (the site).
    path_loss_exponent : float
        Free-space amplitude falls as ``d ** (-path_loss_exponent / 2)``.
    plan : Scene or None
        The site's walls and doors as the robot knows them (its building plan), or
        None: each link is then judged against the response the plan predicts for
        it (:meth:`plan_responses`), and its range corrected by the delay the plan's
        walls add.
    """

    anchors_m: np.ndarray
    tx_times_s: np.ndarray
    tx_gains: np.ndarray
    known_height_m: float | None
    bounds: tuple | None
    path_loss_exponent: float = 2.0
    plan: object = None

    def __post_init__(self):
        a = np.asarray(self.anchors_m, float)
        n = len(a)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"anchors_m must have shape (n, 3), got {a.shape}")
        tx = np.asarray(self.tx_times_s, float).reshape(-1)
        g = np.ones(n) if self.tx_gains is None else np.asarray(self.tx_gains, float).reshape(-1)
        if tx.shape != (n,) or g.shape != (n,):
            raise ValueError(f"tx_times_s and tx_gains need one value per anchor ({n})")
        object.__setattr__(self, "anchors_m", a)
        object.__setattr__(self, "tx_times_s", tx)
        object.__setattr__(self, "tx_gains", g)

    @classmethod
    def of(cls, anchors_m, tx_times_s, cfg, known_height_m: float | None, bounds,
           tx_gains=None, plan=None) -> "EpochGeometry":
        """The geometry of an epoch under a :class:`common.propagation.radio.RadioConfig`."""
        return cls(anchors_m, tx_times_s, tx_gains, known_height_m, bounds, cfg.path_loss_exponent,
                   None if plan is None or not plan.slabs else plan)

    def plan_responses(self, f_hz: np.ndarray, position: np.ndarray) -> list:
        """Per link, the plan's transmission on ``f_hz`` at ``position`` (None: nothing
        on the plan crosses it for sure, or no plan; see :meth:`plan_link_responses`)."""
        return self.plan_link_responses(f_hz, np.repeat(np.asarray(position, float).reshape(1, 3), self.n, axis=0))

    #: How far the robot may be from where a link is judged (m): a link that crosses a
    #: plan's slab from one of these neighbours and not from another grazes its edge,
    #: and the plan cannot say what it does (it is judged against free space).
    PLAN_MARGIN_M = 0.1
    #: A plan's response whose peak is under this (-60 dB) is opaque, not a prediction.
    PLAN_OPAQUE = 1e-3

    def plan_link_responses(self, f_hz: np.ndarray, positions: np.ndarray) -> list:
        """Per link ``i``, the plan's transmission on ``f_hz`` from anchor ``i`` to
        ``positions[i]`` (each link judged at its own reference fix); None where the
        link crosses nothing on the plan, or where it crosses a slab from some points
        within :attr:`PLAN_MARGIN_M` and not from others (an edge: unknown)."""
        return self.plan_link_view(f_hz, positions)[0]

    def plan_link_view(self, f_hz: np.ndarray, positions: np.ndarray) -> tuple[list, np.ndarray]:
        """:meth:`plan_link_responses`, and per link the power the plan's walls and doors
        take off its direct path (dB, the mean over ``f_hz``; 0 where it crosses nothing
        for sure or grazes an edge, opaque slabs included)."""
        loss = np.zeros(self.n)
        if self.plan is None:
            return [None] * self.n, loss
        p = np.asarray(positions, float).reshape(-1, 3)
        r = self.PLAN_MARGIN_M
        offsets = np.array([[0, 0, 0], [r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0]], float)
        a = np.tile(self.anchors_m, (len(offsets), 1))
        b = np.concatenate([p + o for o in offsets])
        hits = segment_crossings(a, b, self.plan)
        known = [i for i in range(self.n)
                 if hits[i] and len({tuple(id(obj) for obj, _ in hits[k * self.n + i]) for k in range(len(offsets))}) == 1]
        out: list = [None] * self.n
        # every known link's crossings at once (the same products as one by one)
        for i, h in zip(known, crossings_responses(f_hz, [hits[i] for i in known]) if known else ()):
            # a slab the plan says lets nothing through (a metal door: under -60 dB) says
            # nothing about what arrives instead (it went round): judged against free space
            out[i] = None if float(np.max(np.abs(h))) < self.PLAN_OPAQUE else h
            loss[i] = -10 * np.log10(max(float(np.mean(np.abs(h) ** 2)), 1e-30))
        return out, loss

    @property
    def n(self) -> int:
        return len(self.anchors_m)

    @property
    def need(self) -> int:
        """Links a fix needs: three at known height, four otherwise."""
        return 3 if self.known_height_m is not None else 4

    def expected_amplitude(self, i: int, position: np.ndarray) -> tuple[float, float]:
        """Distance from anchor ``i`` to ``position`` and its free-space amplitude there."""
        d_hat = float(np.linalg.norm(self.anchors_m[i] - position))
        return d_hat, self.tx_gains[i] * d_hat ** (-self.path_loss_exponent / 2)


class Prior(NamedTuple):
    """Where the robot can be at this epoch: its last fix and how far it can have moved (m)."""

    centre: np.ndarray
    radius_m: float

    def holds(self, position: np.ndarray) -> bool:
        return float(np.linalg.norm(position - self.centre)) <= self.radius_m


def check_prior(prior) -> Prior | None:
    """``(position, radius)`` as a :class:`Prior`; ``ValueError`` if malformed."""
    if prior is None:
        return None
    centre, radius = np.asarray(prior[0], float), float(prior[1])
    if centre.shape != (3,) or not np.all(np.isfinite(centre)) or not radius > 0:
        raise ValueError(f"prior must be (a finite 3-vector, a radius > 0), got {prior!r}")
    return Prior(centre, radius)
