"""The emulated robot: motion, radio front end and per-epoch estimation (no I/O).

:class:`RobotEmulator` is what the robot node runs for each epoch of anchor
transmissions.  Its true pose and clock exist only inside :meth:`epoch`, where
the front end synthesizes the received samples through the channel and the
scene; everything it returns is estimated from those samples and from what the
anchors announced.

Clock model: the robot's clock reads ``t + b(t)`` with ``b(t) = offset + drift t``
(``t`` since the robot started).  The receiver opens each frame's capture at
``t_tx + b_hat - guard`` (``b_hat`` extrapolated from the last two fixes), so
that arrivals fall inside the first symbol; the pseudo-range is then
``c (toa - guard) + c b_hat``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from common.pulses.bspline import pulse_spectrum
from common.propagation.channel import C_M_S, Clock, NoiseBank, Room
from common.detection.detector import DetectorParams
from common.emulation.frontend import simulate_epoch
from common.estimation.fixing import rms_residual
from common.estimation.params import EpochGeometry, ReceiverParams
from common.estimation.receiver import EpochResult, process_epoch
from common.estimation.tracking import Track, clock_line
from common.propagation.radio import RadioConfig, anchor_symbols, build_link, n0_for_snr, toa_context
from common.propagation.scene import Scene
from common.estimation.toa import get_estimator

__all__ = ["AnchorView", "path_position", "RobotEmulator", "EpochOutput"]


class CoefficientPulse:
    """Hashable pulse ``f -> Psi(f)`` rebuilt from an announcement's coefficients."""

    def __init__(self, coefficients, order: int, knot_s: float):
        self.c = np.asarray(coefficients, float)
        self.order = int(order)
        self.knot_s = float(knot_s)
        self._key = (self.c.tobytes(), self.order, self.knot_s)

    def __call__(self, f_hz):
        return pulse_spectrum(f_hz, self.c, self.order, self.knot_s)

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, CoefficientPulse) and self._key == other._key

    @property
    def duration_s(self) -> float:
        return (self.c.size + self.order - 1) * self.knot_s


@dataclass(frozen=True)
class AnchorView:
    """An anchor as the robot knows it (announced) and as the physics places it (true)."""

    anchor_id: str
    enu_m: np.ndarray
    true_enu_m: np.ndarray
    pulse: CoefficientPulse
    code_seed: int
    tx_gain: float = 1.0
    #: the physics only (emulated faults): how late the anchor really transmits against the
    #: time it stamps, and its TDMA slot (anchors in one slot reach the antenna together)
    true_tx_offset_s: float = 0.0
    slot: int | None = None


@dataclass(frozen=True)
class EpochOutput:
    result: EpochResult
    truth_m: np.ndarray
    anchor_ids: tuple[str, ...]
    #: the tracked estimate (odometry and fixes, :mod:`common.estimation.tracking`): position
    #: (3,) at the known height and its 3x3 covariance, None before the filter starts
    track_m: np.ndarray | None = None
    track_cov_m2: np.ndarray | None = None
    #: what the filter did with this epoch's fix (init, accepted, rejected, reinit, bridged)
    track_event: str = ""


class Odometry:
    """Emulated wheel odometry: the true displacement since the last reading, scaled by a
    per-robot error, turned by a heading error that random-walks with the distance
    driven, plus noise (the drift of a real robot's odometry: a few percent)."""

    def __init__(self, rng: np.random.Generator, scale_sigma: float = 0.01,
                 heading_walk_rad_per_sqrt_m: float = np.deg2rad(0.5), noise_m: float = 0.001):
        self.rng = rng
        self.scale = 1.0 + rng.normal(0.0, scale_sigma)
        self.walk = heading_walk_rad_per_sqrt_m
        self.noise = noise_m
        self.heading = 0.0
        self.last: np.ndarray | None = None

    def read(self, true_xy: np.ndarray) -> np.ndarray:
        """Displacement (m, floor) reported for the motion to ``true_xy`` since the last reading."""
        xy = np.asarray(true_xy, float)[:2]
        if self.last is None:
            self.last = xy.copy()
            return np.zeros(2)
        d = xy - self.last
        self.last = xy.copy()
        dist = float(np.hypot(*d))
        self.heading += self.rng.normal(0.0, self.walk * np.sqrt(dist)) if dist > 0 else 0.0
        c, s = np.cos(self.heading), np.sin(self.heading)
        return self.scale * np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]]) + self.rng.normal(0, self.noise, 2)


def path_position(path: np.ndarray, t_s: float, speed_m_s: float, loop: bool) -> np.ndarray:
    """Floor position (x, y) at time ``t_s`` along a polyline traversed at constant speed."""
    pts = np.asarray(path, float)
    if loop and not np.allclose(pts[0], pts[-1]):
        pts = np.vstack([pts, pts[:1]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    total = seg.sum()
    if total <= 0:
        return pts[0].copy()
    s = speed_m_s * max(t_s, 0.0)
    s = s % total if loop else min(s, total)
    k = int(np.searchsorted(np.cumsum(seg), s, side="right"))
    k = min(k, seg.size - 1)
    s0 = s - (np.cumsum(seg)[k - 1] if k > 0 else 0.0)
    return pts[k] + (pts[k + 1] - pts[k]) * (s0 / seg[k] if seg[k] > 0 else 0.0)


class RobotEmulator:
    """One robot: its path, clock, front end and estimation chain.

    Parameters
    ----------
    path : ndarray, shape (n, 2); speed_m_s; height_m; loop
    cfg : RadioConfig
    room : Room; scene : Scene
    clock_offset_s, clock_drift : the true clock (front end only)
    snr_1m_db : Es/N0 per symbol of a clear direct path at 1 m (link budget)
    estimator : registry name of the ToA estimator
    rng : numpy.random.Generator
    detector : the likelihood test (the shipped one: ``common.edge.detector_file.default_detector()``)
    params : the receiver's tuning, acquisition and prior included
    plan : the site's walls and doors as the receiver knows them (None: no plan)
    """

    def __init__(self, path, speed_m_s: float, height_m: float, loop: bool, cfg: RadioConfig, room: Room,
                 scene: Scene, clock_offset_s: float, clock_drift: float, snr_1m_db: float,
                 estimator: str, rng: np.random.Generator, detector: DetectorParams,
                 params: ReceiverParams = ReceiverParams(), plan: Scene | None = None):
        self.path = np.asarray(path, float)
        self.speed = speed_m_s
        self.height = height_m
        self.loop = loop
        self.cfg = cfg
        self.room = room
        self.scene = scene
        self.clock = (clock_offset_s, clock_drift)
        self.snr_1m_db = snr_1m_db
        self.estimator_name = estimator
        self.estimator = get_estimator(estimator)
        self.rng = rng
        self.detector = detector
        self.params = params
        self.plan = plan
        self.bias_hist: list[tuple[float, float]] = []        # (t, bias_s) of recent fixes
        self.last_fix: tuple[float, np.ndarray] | None = None  # (t, position) of the last good fix
        self._ctx_cache: dict = {}
        self._n0_cache: dict = {}
        self.misses = 0
        self.resets = 0             # times the robot forgot its tracking and acquired afresh
        self.last_good_t: float | None = None
        self.budget_stops = 0       # acquisition searches cut short by ``out_of_time``
        self.clock_refused = 0      # good fixes kept out of the clock tracking (its bias jumped)
        self.realigned = 0          # captures opened again whole symbol periods earlier (code slip)
        self.prepared_used = 0      # captures prepared ahead (:meth:`prepare`) that the epoch used
        self.prepared_missed = 0    # ... that it could not (other anchors or window): made afresh
        self.refused_since: float | None = None     # first refused fix since the last that fed the clock
        self.refused_hist: list[tuple[float, float]] = []   # (t, bias_s) of those refused fixes
        self.window_hist: list[tuple[float, float]] = []    # (t, bias_s) of the last two good fixes
        self.noise = NoiseBank(rng, cfg.front_end)
        self._prepared: tuple | None = None
        #: where the captures are synthesized: None, here; else an object with ``submit(key,
        #: args)``, ``result(key)`` and ``capture(key, args)`` for ``_capture(*args)`` (the
        #: robot node's front-end process, :class:`robot.front_end.FrontEndProcess`)
        self.front_end = None
        self.odometry = Odometry(np.random.default_rng(rng.integers(1 << 62)))
        self.track = Track()

    @property
    def links_needed(self) -> int:
        """Links a fix needs: three, the antenna height being known (as ``EpochGeometry.need``)."""
        return 3 if self.height is not None else 4

    def true_position(self, t_s: float) -> np.ndarray:
        return np.r_[path_position(self.path, t_s, self.speed, self.loop), self.height]

    def bias_estimate(self, t_s: float) -> float:
        """Clock bias (s) extrapolated from the fixes that fed the tracking
        (:func:`common.estimation.tracking.clock_line`); 0 before the first."""
        if self.bias_hist:
            return clock_line(self.bias_hist, t_s)
        if self.window_hist:
            # no checked fix has fed the tracking yet (every fix without a link to spare):
            # the window follows the good fixes all the same (a wrong one is off by metres, a
            # few nanoseconds; a window left at zero is off by the drift, a symbol period within
            # seconds, and then every link of a capture misaligned by a symbol reads attenuated
            # while its ranges, modulo the period, still fit)
            return clock_line(self.window_hist, t_s)
        return 0.0

    def _unwrapped(self, hist: list, t_s: float, bias_s: float) -> list:
        """``hist`` with ``(t_s, bias_s)`` appended, the bias moved by whole symbol periods to
        the tracking's prediction (a window a whole period off reads the same frame timing),
        and only the last ``clock_points``, those older than ``clock_window_s`` dropped but the
        last two kept."""
        p = self.params
        if self.bias_hist or self.window_hist:
            period = self.cfg.symbol_period_s
            b_hat = self.bias_estimate(t_s)
            d = bias_s - b_hat
            bias_s = b_hat + d - period * np.round(d / period)
        out = (hist + [(t_s, bias_s)])[-p.clock_points:]
        return [h for k, h in enumerate(out) if t_s - h[0] <= p.clock_window_s or k >= len(out) - 2]

    def prior(self, t_s: float) -> tuple[np.ndarray, float] | None:
        """Where the robot can be at ``t_s``, from its last good fix (None without a recent one):
        ``params.prior_base_m`` plus twice the distance it can have driven since at its
        commanded speed (a robot knows its own motion)."""
        p = self.params
        if self.last_fix is None or not 0 <= t_s - self.last_fix[0] <= p.prior_max_age_s:
            return None
        return self.last_fix[1], p.prior_base_m + 2 * self.speed * (t_s - self.last_fix[0])

    def _contexts(self, anchors, simultaneous):
        key = (tuple(a.anchor_id for a in anchors), tuple(a.code_seed for a in anchors), simultaneous,
               tuple(hash(a.pulse) for a in anchors))
        if key not in self._ctx_cache:
            codes = [anchor_symbols(self.cfg.n_symbols, a.code_seed) for a in anchors]
            ctxs = []
            for i, a in enumerate(anchors):
                co = [codes[j] for j in range(len(anchors)) if j != i] if simultaneous else ()
                ctxs.append(toa_context(a.pulse, codes[i], self.cfg, a.pulse.duration_s, co_channel=co))
            if len(self._ctx_cache) > 32:
                self._ctx_cache.clear()
            self._ctx_cache[key] = (codes, ctxs)
        return self._ctx_cache[key]

    def _n0(self, anchors) -> float:
        """N0 from the link budget: a clear 1 m direct path has Es/N0 = ``snr_1m_db``."""
        a = anchors[0]
        if hash(a.pulse) in self._n0_cache:
            return self._n0_cache[hash(a.pulse)]
        ref = build_link(self.rng, np.zeros(3), np.array([1.0, 0, 0]), a.pulse,
                         anchor_symbols(self.cfg.n_symbols, a.code_seed),
                         replace(self.cfg, channel_model="none", image_order=0), None)
        n0 = n0_for_snr(ref, self.cfg, self.snr_1m_db)
        self._n0_cache[hash(a.pulse)] = n0
        return n0

    def _capture(self, t_s, anchors, simultaneous, b_hat) -> list:
        """The front end: frames captured from ``t_tx + b_hat - guard`` (true pose and clock)."""
        truth = self.true_position(t_s)
        codes, _ = self._contexts(anchors, simultaneous)
        b_true = self.clock[0] + self.clock[1] * t_s
        clock = Clock(b_true - b_hat + self.params.guard_s, self.clock[1])
        true_pos = np.array([a.true_enu_m for a in anchors])
        slots = [a.slot for a in anchors]
        frames, _ = simulate_epoch(self.rng, truth, true_pos, [a.pulse for a in anchors], codes, self.cfg,
                                   self.room, self.scene, clock, n0=self._n0(anchors), simultaneous=simultaneous,
                                   noise_bank=self.noise, tx_offsets_s=[a.true_tx_offset_s for a in anchors],
                                   slots=None if None in slots else slots)
        return frames

    def _estimate(self, frames, anchors, simultaneous, b_hat, t_s: float) -> EpochResult:
        """The receiver: estimation on the captured samples, the announcements and the
        robot's own last fix only."""
        _, ctxs = self._contexts(anchors, simultaneous)
        # receiver frame starts sit at each anchor's own transmit time (TDMA slots)
        geometry = EpochGeometry.of(np.array([a.enu_m for a in anchors]),
                                    np.full(len(anchors), self.params.guard_s - b_hat), self.cfg, self.height,
                                    (self.room.lo, self.room.hi), tx_gains=np.array([a.tx_gain for a in anchors]),
                                    plan=self.plan)
        return process_epoch(frames, ctxs, geometry, self.estimator, self.cfg, self.detector, self.params,
                             prior=self.prior(t_s))

    def _receive(self, t_s, anchors, simultaneous, b_hat) -> EpochResult:
        key = self._capture_key(t_s, anchors, simultaneous, b_hat)
        frames = None
        if self._prepared is not None and self._prepared[0] == key:
            frames = self._prepared[1]
            if frames is None and self.front_end is not None:      # asked of the front end ahead
                frames = self.front_end.result(key)
        if self._prepared is not None:
            self.prepared_used += frames is not None
            self.prepared_missed += frames is None
        self._prepared = None
        if frames is None:
            args = (t_s, anchors, simultaneous, b_hat)
            frames = self.front_end.capture(key, args) if self.front_end is not None else self._capture(*args)
        return self._estimate(frames, anchors, simultaneous, b_hat, t_s)

    @staticmethod
    def _capture_key(t_s, anchors, simultaneous, b_hat) -> tuple:
        return (round(t_s, 9), tuple((a.anchor_id, a.code_seed, hash(a.pulse), a.true_enu_m.tobytes(),
                                      a.true_tx_offset_s, a.slot) for a in anchors), simultaneous, b_hat)

    def prepare(self, t_s: float, anchors: list[AnchorView], simultaneous: bool) -> None:
        """Synthesize the next epoch's capture ahead of its transmissions.

        An emulation artefact, not a receiver step: a real front end records the
        samples while the pulses arrive, so the time the emulator spends
        synthesizing them should not count as processing latency.  The robot node
        calls this in its idle time for the epoch it expects next; :meth:`epoch`
        uses the capture if the epoch, the anchors and the capture window match,
        and synthesizes afresh otherwise.  With a ``front_end`` the capture is only asked
        for here and made beside the receiver.
        """
        b_hat = self.bias_estimate(t_s)
        key = self._capture_key(t_s, anchors, simultaneous, b_hat)
        if self.front_end is not None:
            # the front end synthesizes it beside the receiver; :meth:`_receive` waits for it
            self.front_end.submit(key, (t_s, anchors, simultaneous, b_hat))
            self._prepared = (key, None)
        else:
            self._prepared = (key, self._capture(t_s, anchors, simultaneous, b_hat))

    def _good(self, res: EpochResult, t_s: float | None = None) -> bool:
        """A fix the robot may track with: it fits its links, and either it has a link
        to spare, or the fix of all the epoch's links agreed (``params.trust_rms_m``),
        or it lies inside the prior (a fix of exactly the links it needs fits any
        ranges, right or wrong), or the robot hears no more anchors than a fix needs."""
        if self._checked(res):
            return True
        if res.fix is None or rms_residual(res.fix) >= self.params.good_fix_rms_m:
            return False
        prior = self.prior(t_s) if t_s is not None else None
        return prior is not None and float(np.linalg.norm(res.fix.position_m - prior[0])) <= prior[1]

    def _checked(self, res: EpochResult) -> bool:
        """A fix the receiver could test against its links (not only plausible): :meth:`_good`
        without the prior's clause (a fix of exactly the links it needs fits any ranges)."""
        if res.fix is None or rms_residual(res.fix) >= self.params.good_fix_rms_m:
            return False
        need = self.links_needed
        return (int(np.sum(res.used)) > need or len(res.used) <= need
                or res.all_links_rms_m <= self.params.trust_rms_m)

    def feeds_clock(self, res: EpochResult, t_s: float) -> bool:
        """A fix the clock tracking may learn from: consistent (``params.fde_rms_m``);
        checkable: a link to spare in it, or, without one but with exactly one link to
        spare in the epoch (four anchors, one link left out as a body or attenuated), the
        fix of all the epoch's links agreed (``params.trust_rms_m``); and with a bias
        where the tracking predicts it, within ``params.clock_jump_m`` plus
        ``params.clock_jump_rate_m_s`` per second since the last fix that fed it (modulo a
        whole symbol period, which is the same frame timing; ``params.clock_max_drift`` of
        the oscillator per second while only one fix has fed it).

        A fix of exactly the links it needs fits any ranges, so its bias alone is no
        evidence; but with four anchors and one link always read a body a clock that is
        never fed leaves the capture window to slide with the oscillator's drift, tens of
        nanoseconds a second, until the pulses leave it.  An epoch with no link to spare
        never feeds it.  With more anchors a fix keeps a link to spare unless two or more
        are out, and feeding the clock from three-link fixes there lost the track on four
        generated sites of 5-7 anchors.  A bias that jumps is a fault, not a new truth;
        after ``params.reset_after_s`` of such fixes refused, the tracking starts again
        from the next one."""
        p = self.params
        if res.fix is None or rms_residual(res.fix) > p.fde_rms_m:
            return False
        if int(np.sum(res.used)) <= self.links_needed:
            if len(res.used) != self.links_needed + 1 or res.all_links_rms_m > p.trust_rms_m:
                return False
        if not self.bias_hist:
            return True
        period_m = C_M_S * self.cfg.symbol_period_s
        d = res.fix.bias_m - C_M_S * self.bias_estimate(t_s)
        d -= period_m * np.round(d / period_m)
        # with one fix the rate is not known yet: anything the oscillator's drift allows
        rate = p.clock_jump_rate_m_s if len(self.bias_hist) > 1 else C_M_S * p.clock_max_drift
        return abs(d) <= p.clock_jump_m + rate * max(t_s - self.bias_hist[-1][0], 0.0)

    def _rank(self, res: EpochResult, t_s: float) -> tuple:
        """How much an acquisition trial's result is worth: good and aligned with the training
        code, links used, agreement."""
        return (self._good(res, t_s) and not self.slip_of(res),
                int(np.sum(res.used)) if res.fix is not None else -1, -res.all_links_rms_m)

    @staticmethod
    def slip_of(res: EpochResult) -> int:
        """The whole symbol periods the capture of ``res`` was opened late by, as more than half
        of its links' training codes read it (:attr:`EpochResult.slips`); else 0."""
        read = [k for k in res.slips if k]
        if not read:
            return 0
        k = max(set(read), key=read.count)
        return k if 2 * read.count(k) > len(res.slips) else 0

    def _realign(self, k: int) -> float:
        """The capture was opened ``k`` symbol periods late: the clock tracking (and the
        window's and the refused fixes' histories) had the bias on the wrong period (ranges
        modulo the period cannot tell).  Move them all ``k`` periods back; returns the move (s)."""
        d = k * self.cfg.symbol_period_s
        self.bias_hist, self.window_hist, self.refused_hist = (
            [(t, b - d) for t, b in h] for h in (self.bias_hist, self.window_hist, self.refused_hist))
        self.realigned += 1
        return d

    def epoch(self, t_s: float, anchors: list[AnchorView], simultaneous: bool,
              out_of_time: Callable[[], bool] | None = None) -> EpochOutput:
        """Receive one epoch's frames and estimate.

        ``t_s``: time of the epoch since the robot started (s).  In TDMA mode each
        anchor's frame is captured in its own slot, opened at its announced
        transmit time; the clock drifts by well under a picosecond between slots.

        A good fix (it fits its links and has one to spare) feeds the clock tracking
        and the prior; after ``params.reset_after_s`` without one, the clock's rate
        and the prior are forgotten and the robot acquires afresh around the bias the
        clock is expected at (:meth:`_reset_if_lost`).

        A capture that more than half of its links' training codes read as opened whole
        symbol periods late (:meth:`slip_of`) moves the clock tracking by those periods
        and is opened again (:meth:`_realign`).

        Acquisition: until two fixes give the clock's rate, or after two missed
        epochs (``params.reacquire_after_misses``), a capture that yields no good
        fix is retried with the window moved by ``params.acquisition_step_symbols``
        of a symbol at a time, up to ``params.acquisition_steps`` each way (a
        receiver searching a longer recording).  ``out_of_time()``, when given, is
        asked before each retry: once it says True the search stops and the epoch
        returns what it has (the real-time robot bounds the work an epoch may spend
        on recovery; offline runs leave it unbounded).
        """
        p = self.params
        self._reset_if_lost(t_s)
        b_hat = self.bias_estimate(t_s)
        res = self._receive(t_s, anchors, simultaneous, b_hat)
        k = self.slip_of(res)
        if k:
            b_hat -= self._realign(k)
            res = self._receive(t_s, anchors, simultaneous, b_hat)
        if not self._good(res, t_s) and (len(self.bias_hist) < 2 or self.misses >= p.reacquire_after_misses):
            res = self._acquire(t_s, anchors, simultaneous, b_hat, res, out_of_time)
        self._learn(res, t_s)
        truth = self.true_position(t_s)
        self.track.predict(self.odometry.read(truth))
        usable = res.fix is not None and rms_residual(res.fix) < p.good_fix_rms_m
        event = self.track.update(res.fix.position_m if usable else None, res.fix.cov_m2 if usable else None,
                                  self._good(res, t_s), self._checked(res))
        track = cov = None
        if self.track.ready:
            track = np.r_[self.track.x, self.height]
            cov = np.zeros((3, 3))
            cov[:2, :2] = self.track.P
        return EpochOutput(res, truth, tuple(a.anchor_id for a in anchors), track, cov, event)

    def _reset_if_lost(self, t_s: float) -> None:
        """Forget what a bad stretch left: after ``reset_after_s`` without a good fix, the clock's
        rate, the prior and the refused fixes (the capture stays where the clock is expected:
        the oscillator does not forget its time, and after a minute of drift the bias is
        microseconds from where it started, far outside the acquisition's search); after as
        long of consistent fixes the tracking refused, the tracking, which learns afresh from
        those fixes."""
        p = self.params
        if self.last_good_t is not None and t_s - self.last_good_t > p.reset_after_s:
            here = [(t_s, self.bias_estimate(t_s))] if self.bias_hist or self.window_hist else []
            self.bias_hist, self.last_fix, self.last_good_t, self.refused_since = here, None, None, None
            self.refused_hist, self.window_hist = [], []
            self.resets += 1
        elif self.refused_since is not None and t_s - self.refused_since > p.reset_after_s:
            self.bias_hist, self.refused_since = self.refused_hist[-2:], None
            self.refused_hist = []
            self.resets += 1

    def _acquire(self, t_s, anchors, simultaneous, b_hat, res, out_of_time) -> EpochResult:
        """Every window of the grid (one symbol period's worth) around ``b_hat`` until one gives
        a good fix with a link to spare; else the best of them and ``res``: most links, then the
        links that agree best (a wrapped window fits three links as well as the right one, but
        never all of them)."""
        p = self.params
        step = self.cfg.symbol_period_s * p.acquisition_step_symbols
        best = res
        for k in sorted(range(-p.acquisition_steps, p.acquisition_steps + 1), key=abs)[1:]:
            if out_of_time is not None and out_of_time():
                self.budget_stops += 1
                break
            trial = self._receive(t_s, anchors, simultaneous, b_hat + k * step)
            if self._rank(trial, t_s) > self._rank(best, t_s):
                best = trial
            if self._good(trial, t_s) and int(np.sum(trial.used)) > self.links_needed:
                break
        return best

    def _learn(self, res: EpochResult, t_s: float) -> None:
        """What the epoch's result teaches: a good fix moves the capture window, feeds the clock
        tracking if it may (or is counted as refused), and becomes the prior; else a miss."""
        p = self.params
        if not self._good(res, t_s):
            self.misses += 1
            return
        bias_s = res.fix.bias_m / C_M_S
        self.window_hist = self._unwrapped(self.window_hist, t_s, bias_s)[-2:]
        if self.feeds_clock(res, t_s):
            self.bias_hist = self._unwrapped(self.bias_hist, t_s, bias_s)
            self.refused_since, self.refused_hist = None, []
        elif int(np.sum(res.used)) > self.links_needed and rms_residual(res.fix) <= p.fde_rms_m:
            self.clock_refused += 1
            self.refused_since = t_s if self.refused_since is None else self.refused_since
            self.refused_hist = self._unwrapped(self.refused_hist, t_s, bias_s)
        self.last_fix = (t_s, res.fix.position_m.copy())
        self.last_good_t = t_s
        self.misses = 0
