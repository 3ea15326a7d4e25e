"""One positioning-and-detection epoch of the robot's receiver.

Frames in, fix and per-link detections out: the ToA of every anchor, a first
fix, each link's transfer function and features against the range that fix
implies, then a second fix without the links classified as body-obstructed
(or attenuated as through a wall, if enough clear links remain).  A victim on
a link therefore does not pull the robot's position.

Also :func:`simulate_epoch`, the front end of the emulation: the frames a
robot at a true pose receives through the scene.  Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import numpy as np

from common.propagation.channel import C_M_S, Clock, Room
from common.detection.detector import (DetectorParams, LinkFeatures, classify_many, excess_attenuation_db, peak_ratio_db,
                        spectrum_stats, transfer_function)
from common.estimation.position import Fix, GeometryError, gauss_newton, locate
from common.propagation.radio import RadioConfig, RxSpectrum, build_link, frame, n0_for_snr
from common.propagation.scene import Scene, crossings_response, paths_crossings
from common.estimation.toa import ToaContext, ToaEstimator, context_response, envelope, matched_filter

__all__ = ["EpochResult", "process_epoch", "simulate_epoch"]


@dataclass(frozen=True)
class EpochResult:
    fix: Fix | None
    toa_s: np.ndarray
    features: list[LinkFeatures | None]
    used: np.ndarray            # bool per anchor: used in the final fix
    error: str | None = None


def process_epoch(frames: Sequence[np.ndarray], contexts: Sequence[ToaContext], anchors_m: np.ndarray,
                  tx_times_s: np.ndarray, estimator: ToaEstimator, cfg: RadioConfig,
                  known_height_m: float | None, bounds, tx_gains: np.ndarray | None = None,
                  detector: DetectorParams = DetectorParams(), nlos_att_db: float = 6.0,
                  range_sigma_m: float = 0.003, weak_nlos_att_db: float = 1.5,
                  early_m: float = 0.05, wild_rms_m: float = 0.5,
                  prior: tuple[np.ndarray, float] | None = None) -> EpochResult:
    """Estimate ToAs, fix, detect bodies per link, and re-fix without blocked links.

    Parameters
    ----------
    frames : one received frame per anchor (or the same summed frame, simultaneous mode)
    contexts : ToaContext per anchor
    anchors_m : ndarray, shape (n, 3)
    tx_times_s : ndarray, shape (n,)
        Transmit epoch of each anchor's frame relative to the frame start of the
        receiver's clock model (pseudo-range = c (toa - tx)).
    tx_gains : ndarray, shape (n,), optional
        Transmit amplitude of each anchor (path gain at 1 m); 1 by default.
    nlos_att_db : float
        A link whose excess attenuation exceeds this is left out of the fix
        (while enough links remain), as is one the detector calls a body.
    range_sigma_m : float
        Range standard deviation of a clear link; residuals over 3 of them make
        the fix inconsistent.
    weak_nlos_att_db : float
        In an inconsistent fix with no link over ``nlos_att_db``, the most
        attenuated link is left out if it exceeds this (a door delays the first
        arrival by centimetres and attenuates it by a few dB).
    wild_rms_m : float
        A fix of all links whose RMS residual exceeds this holds a wild link (a ToA
        metres late), as does a closed form with no root at all: the link left out
        first is the most attenuated of those that would be late against the fix
        of the others (not the latest of them: which reads latest follows from the
        geometry).
    early_m : float
        A link that arrives more than this before the fix of the other links
        predicts is not late because of anything on it: that fix is off (another
        link of it is late, e.g. through a wall).  Its lateness is then reported as
        not observed, so that the link is judged on its other features; before,
        such a clear link read "human" and was dropped while the late wall link
        stayed in the fix.
    prior : (position, radius), optional
        Where the robot can be at this epoch: its last fix and how far it can
        have moved since (m).  Only used to choose which links leave the fix,
        never as an equation of it: a wild-link hypothesis whose fix lies outside
        ranks after every one inside (a wild link can leave two exact three-link
        fixes metres apart, and the links of both read clear against them); and
        a settled fix with a link left out that lies outside is replaced by the
        one-link-out hypothesis inside, if there is one.  With every link in the
        fix it is not looked at.
    """
    n = len(frames)
    if prior is not None:
        centre, radius = np.asarray(prior[0], float), float(prior[1])
        if centre.shape != (3,) or not np.all(np.isfinite(centre)) or not radius > 0:
            raise ValueError(f"prior must be (a finite 3-vector, a radius > 0), got {prior!r}")
        prior = (centre, radius)
    anchors = np.asarray(anchors_m, float)
    gains = np.ones(n) if tx_gains is None else np.asarray(tx_gains, float)
    # one ISI-free symbol response per link serves both the ToA and the detection
    ys, responses = [], []
    for fr, ctx in zip(frames, contexts):
        try:
            r = context_response(fr, ctx)
        except ValueError:
            r = None
        responses.append(r)
        ys.append(None if r is None else r[0])
    toas = np.array([estimator.estimate(fr, ctx, response=r).toa_s
                     for fr, ctx, r in zip(frames, contexts, responses)])
    rho = (toas - np.asarray(tx_times_s)) * C_M_S
    need = 3 if known_height_m is not None else 4

    def solve(mask):
        return locate(anchors[mask], rho[mask], known_height_m=known_height_m, bounds=bounds,
                      sigma_m=range_sigma_m)

    def solve_from(mask, start: Fix, warm_first: bool = False):
        """A subset's fix: the closed form, or Gauss-Newton started at a fix of a
        superset (first, with ``warm_first``: a subset without one link is close to
        it and needs no root selection); ``start`` itself if both fail."""
        p0 = start.position_m.copy()
        if known_height_m is not None:
            p0[2] = known_height_m
        tries = [lambda: solve(mask),
                 # a micrometre is plenty for a reference fix (ranges are good to mm)
                 lambda: gauss_newton(anchors[mask], rho[mask], p0, start.bias_m, range_sigma_m,
                                      known_height=known_height_m is not None, tol_m=1e-6)]
        for attempt in (tries[::-1] if warm_first else tries):
            try:
                return attempt()
            except GeometryError:
                continue
        return start

    # each link's transfer function does not depend on the reference fix: once per link
    stats = []
    for i in range(n):
        try:
            if ys[i] is None:
                raise ValueError("no symbol response")
            ctx = contexts[i]
            f, h = transfer_function(ys[i], ctx.fs_hz, float(toas[i]), _rx_pulse_spectrum_fn(ctx, cfg), detector)
            z = ys[i] if ctx.prefiltered else matched_filter(ys[i], ctx.template)
            stats.append((*spectrum_stats(f, h), peak_ratio_db(envelope(z), ctx.fs_hz, ctx.template_lead,
                                                               float(toas[i]))))
        except ValueError:
            stats.append(None)

    def expected_amplitude(i: int, position: np.ndarray) -> tuple[float, float]:
        d_hat = float(np.linalg.norm(anchors[i] - position))
        return d_hat, gains[i] * d_hat ** (-cfg.path_loss_exponent / 2)

    def inside(fix) -> bool:
        """The fix lies where the robot can be (``prior``)."""
        return float(np.linalg.norm(fix.position_m - prior[0])) <= prior[1]

    def one_link_out():
        """Each fix of all links but one: ``(i, mask, fix)`` for the link ``i`` left out
        (none with no link to spare; a subset without a root is skipped)."""
        if n - 1 < need:
            return
        for i in range(n):
            m = np.ones(n, bool)
            m[i] = False
            try:
                yield i, m, solve(m)
            except GeometryError:
                continue

    def without_culprit():
        """The fix without the wild link, or None.

        With one link to spare every subset fits exactly, so ranges alone cannot
        tell which link is wrong; they only rule out a link that would have to be
        early (an obstruction only ever delays the first arrival).  Which link is
        latest is no evidence: it follows from the geometry, not from the error.
        Of the links that would be late, the one whose signal is most attenuated
        against the fix of the others is taken (the body hiding its direct path
        leaves its first arrival weak); a link with no usable signal, or when no
        signal is usable at all, by its lateness.  With a ``prior``, the
        hypotheses whose fix is inside it come first.
        """
        best, pick = (False, -np.inf, -np.inf), None
        for i, _, cand in one_link_out():
            d_hat, amp = expected_amplitude(i, cand.position_m)
            late = rho[i] - d_hat - cand.bias_m
            if late < -early_m:
                continue
            att = excess_attenuation_db(stats[i][0], amp) if stats[i] is not None else np.inf
            merit = (prior is None or inside(cand), att, late - 10 * _rms(cand))
            if merit > best:
                best, pick = merit, (cand, i)
        return pick

    def inside_prior():
        """The links of the best one-link-out fix inside the prior (None if none is):
        nearest the prior's centre plus its RMS residual (with five links or more, a
        hypothesis that kept a wild link fits badly)."""
        best, pick = np.inf, None
        for _, m, cand in one_link_out():
            d = float(np.linalg.norm(cand.position_m - prior[0]))
            if d <= prior[1] and d + _rms(cand) < best:
                best, pick = d + _rms(cand), m
        return pick

    used = np.ones(n, bool)
    try:
        fix0 = solve(used)
        wild = _rms(fix0) > wild_rms_m
    except GeometryError as e:
        # one wild link (a body hiding the direct path by metres) can leave the closed
        # form without a valid root
        fix0, wild, no_root = None, True, str(e)
    if wild:
        # or give a root that fits nobody: the ToA of a link whose direct path a body
        # hides can lock on a ray metres later, and the attenuation of the links read
        # against such a fix points at the wrong one
        pick = without_culprit()
        if pick is not None:
            fix0, worst = pick
            used[worst] = False
        elif fix0 is None:
            return EpochResult(None, toas, [None] * n, np.zeros(n, bool), no_root)

    def features(used, prev: Fix):
        """Each link judged against the fix of the other used links (leave one out)."""
        full = solve_from(used, prev)
        out = []
        for i in range(n):
            if stats[i] is None:
                out.append(None)
                continue
            ref = full
            others = used.copy()
            others[i] = False
            # the link's lateness needs a reference fix without it; a used link with
            # no link to spare fits the fix exactly, so its lateness is not observed
            independent = not used[i]
            if used[i] and others.sum() >= need:
                ref = solve_from(others, full, warm_first=True)
                independent = True
            # where the direct path should be, from the other links; the window holds
            # the first arrival the receiver saw, judged against free space there
            d_hat, expected = expected_amplitude(i, ref.position_m)
            toa_exp = (d_hat + ref.bias_m) / C_M_S + float(tx_times_s[i])
            lateness = float((toas[i] - toa_exp) * C_M_S) if independent else float("nan")
            if lateness < -early_m:
                lateness = float("nan")      # the reference is off, not this link (see early_m)
            att_raw, phase, peak = stats[i]
            out.append((excess_attenuation_db(att_raw, expected), phase, lateness, peak))
        # every link of the round scored at once (one likelihood evaluation, not n)
        rows = [i for i in range(n) if out[i] is not None]
        if rows:
            conf, human = classify_many(np.array([out[i] for i in rows]), detector)
            for j, i in enumerate(rows):
                att, phase, lateness, peak = out[i]
                out[i] = LinkFeatures(att, phase, lateness, float(conf[j]), bool(human[j]), peak)
        return full, out

    def settle(used, fix):
        """Drop the most obstructed link while obstructed links remain and enough are left."""
        used = used.copy()
        for _ in range(n):
            fix, feats = features(used, fix)
            bad = [i for i in range(n) if used[i] and feats[i] is not None
                   and (feats[i].human or feats[i].excess_att_db > nlos_att_db)]
            if bad or _rms(fix) > 3 * range_sigma_m:
                # the culprit is the most attenuated of the suspects, and every link
                # attenuated at all is one: a wall's late link biases the reference fixes
                # of the others, so a clear link can read late (or early) and "human"
                # against them while the wall reads merely attenuated; with one link to
                # spare lateness cannot tell them apart, attenuation (nearly independent
                # of the fix) can.  With no suspect, an inconsistent fix keeps its links
                # (a door delays by centimetres and attenuates by a few dB).
                bad = bad + [i for i in range(n) if used[i] and feats[i] is not None and i not in bad
                             and feats[i].excess_att_db > weak_nlos_att_db]
            if not bad or used.sum() <= need:
                break
            worst = max(bad, key=lambda i: feats[i].excess_att_db)
            used[worst] = False
        return used, fix, feats

    used, fix, feats = settle(used, fix0)
    if prior is not None and not used.all() and not inside(fix):
        # the links left out were the wrong ones: a link whose first arrival is a strong
        # ray metres late reads clear, and another link goes in its place.  Of the
        # hypotheses with one link left out, the one whose fix is where the robot can be
        alt = inside_prior()
        if alt is not None:
            used, fix, feats = settle(alt, solve(alt))
    return EpochResult(fix, toas, feats, used)


def _rms(fix: Fix) -> float:
    """RMS range residual of a fix (m)."""
    return float(np.sqrt(np.mean(fix.residuals_m ** 2)))


def _rx_pulse_spectrum_fn(ctx: ToaContext, cfg: RadioConfig):
    """``f -> Psi(f) H_fe(f)`` of the anchor's pulse as received (cached on the context by
    :func:`common.propagation.radio.toa_context`; built here for a context made another way)."""
    fn = ctx.params.get("rx_spectrum")
    if fn is not None:
        return fn
    pulse = ctx.params.get("pulse")
    if pulse is None:
        raise ValueError("the ToA context carries no pulse (params['pulse'])")
    return RxSpectrum(pulse, cfg.front_end)


def simulate_epoch(rng: np.random.Generator, robot_m: np.ndarray, anchors_m: np.ndarray, pulses: Sequence,
                   symbols: Sequence[np.ndarray], cfg: RadioConfig, room: Room | None, scene: Scene | None,
                   clock: Clock, snr_db: float | None = None, n0: float | None = None,
                   simultaneous: bool = False, diffuse_seed: int | None = None,
                   noise_bank=None) -> tuple[list, np.ndarray]:
    """Frames a robot at ``robot_m`` receives from every anchor through the scene.

    Noise: ``n0`` directly, or ``snr_db`` (Es/N0 per symbol of the weakest link
    without obstruction).  Returns (frames, true direct-path delays in s).
    """
    links = []
    obstruction = None
    if scene is not None and (scene.slabs or scene.bodies):
        def obstruction(polylines):
            return _scene_responses(polylines, scene)
    for i, a in enumerate(np.asarray(anchors_m, float)):
        drng = None if diffuse_seed is None else np.random.default_rng([diffuse_seed, i])
        links.append(build_link(rng, a, robot_m, pulses[i], symbols[i], cfg, room,
                                obstruction=obstruction, diffuse_rng=drng))
    if n0 is None:
        if snr_db is None:
            raise ValueError("give snr_db or n0")
        clear = [build_link(rng, a, robot_m, pulses[i], symbols[i], cfg, None)
                 for i, a in enumerate(np.asarray(anchors_m, float))]
        n0 = min(n0_for_snr(lk, cfg, snr_db) for lk in clear)
    if simultaneous:
        fr = frame(links, cfg, clock, n0, rng, noise_bank)
        frames = [fr] * len(links)
    else:
        frames = [frame([lk], cfg, clock, n0, rng, noise_bank) for lk in links]
    return frames, np.array([lk.paths[0].delay_s for lk in links])


def _scene_responses(polylines, scene: Scene) -> list:
    """Response callable of the scene along each polyline (None where it crosses nothing).
    The responses of one link's paths are evaluated together (:class:`_BatchResponse`)."""
    crossings = paths_crossings(polylines, scene)
    active = [k for k, c in enumerate(crossings) if c]
    out = [None] * len(polylines)
    if active:
        batch = _BatchResponse([crossings[k] for k in active])
        for row, k in enumerate(active):
            out[k] = _Row(batch, row)
    return out


class _BatchResponse:
    """The scene's responses of several paths, ``f -> (n_paths, n_f)``, computed once per grid
    (every path of a link asks for the same synthesis grid)."""

    def __init__(self, crossings: list):
        self.crossings = crossings
        self._last = (None, None)

    def __call__(self, f: np.ndarray) -> np.ndarray:
        f = np.asarray(f, float)
        key = (f.shape, float(f.flat[0]), float(f.flat[-1]))
        if self._last[0] == key:
            return self._last[1]
        h = _smooth_response(lambda g: np.stack([crossings_response(g, c) for c in self.crossings]), f)
        self._last = (key, h)
        return h


class _Row:
    """One path's response out of a :class:`_BatchResponse`."""

    def __init__(self, batch: _BatchResponse, row: int):
        self.batch, self.row = batch, row

    def __call__(self, f: np.ndarray) -> np.ndarray:
        return self.batch(f)[self.row]


def _smooth_response(fn, f: np.ndarray, lo_hz: float = 1.0e9, hi_hz: float = 16.0e9, step: int = 8):
    """``fn(f)`` of a response that is smooth in frequency (slabs, bodies), on a long
    uniform grid: evaluated on every ``step``-th bin from ``lo_hz`` to past ``hi_hz``
    and interpolated (cubic Catmull-Rom) in magnitude and unwrapped phase; outside
    that band (where the front end has cut the signal by 20-50 dB) the edge values
    are held.  A short grid is evaluated directly.  ``fn`` may return several
    responses, shape (..., n_f)."""
    if f.ndim != 1 or f.size < 64 * step:
        return fn(f)
    idx = np.flatnonzero((f >= lo_hz) & (f <= hi_hz))
    n_sub = -(-(idx[-1] - idx[0]) // step) + 1 if idx.size else 0
    if n_sub < 8 or idx[0] + (n_sub - 1) * step >= f.size:
        return fn(f)
    sub = idx[0] + step * np.arange(n_sub)
    hs = fn(f[sub])
    if hs is None:
        return None
    lead = hs.shape[:-1]
    hs = hs.reshape(-1, n_sub)
    y = np.concatenate([np.abs(hs), np.unwrap(np.angle(hs), axis=-1)])      # (2 m, n_sub)
    # uniform Catmull-Rom: every coarse interval holds ``step`` fine bins at the same
    # fractions t, so the spline is one small product with precomputed weights
    ypad = np.concatenate([y[:, :1], y, y[:, -1:]], axis=1)
    win = np.lib.stride_tricks.sliding_window_view(ypad, 4, axis=1)[:, :n_sub - 1]   # (2 m, n_sub - 1, 4)
    val = np.concatenate([(win @ _catmull_rom_weights(step)).reshape(len(y), -1), y[:, -1:]], axis=1)
    val = val[:, :idx.size]
    m = len(hs)
    out = np.empty((m, f.size), complex)
    out[:, idx[0]:idx[-1] + 1] = val[:m] * np.exp(1j * val[m:])
    out[:, :idx[0]] = out[:, idx[0]:idx[0] + 1]
    out[:, idx[-1] + 1:] = out[:, idx[-1]:idx[-1] + 1]
    return out.reshape(*lead, f.size)


@lru_cache(maxsize=4)
def _catmull_rom_weights(step: int) -> np.ndarray:
    """(4, step) weights of p0..p3 at t = 0, 1/step, ..., (step - 1)/step."""
    t = np.arange(step) / step
    return 0.5 * np.array([-t + 2 * t ** 2 - t ** 3, 2 - 5 * t ** 2 + 3 * t ** 3,
                           t + 4 * t ** 2 - 3 * t ** 3, -t ** 2 + t ** 3])
