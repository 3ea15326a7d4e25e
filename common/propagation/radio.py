"""The robot's radio: from geometry to received frames to pseudo-ranges.

Glue between :mod:`common.propagation.channel` (synthesis) and :mod:`common.estimation.toa`
(estimation) that the benchmarks and the robot node share.  Still pure: numpy
in, numpy out, randomness from an explicit ``rng``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from common.propagation.channel import (C_M_S, IEEE_802_15_4A, Clock, FrontEnd, Link, Path, Room, diffuse_paths_many,
                      direct_path, grid_key, image_paths, passband_equivalent, pulse_template, symbol_energy,
                      synthesize_frames, training_symbols)
from common.pulses.pulse_design import PulseSet
from common.estimation.toa import ToaContext, matched_filter

__all__ = ["RadioConfig", "AnchorPulse", "RxSpectrum", "anchor_symbols", "build_link", "diffuse_scatterers",
           "toa_context",
           "prefilter", "n0_for_snr", "frame"]


@dataclass(frozen=True)
class RadioConfig:
    """Physical-layer parameters of the site (one validated set, shared by all nodes).

    Attributes
    ----------
    fs_hz : float
        Receiver sampling rate: complex samples per second in baseband, real ones
        in passband.
    sampling : str
        ``"baseband"`` (complex I/Q samples around ``carrier_hz``, the default) or
        ``"passband"`` (real samples; ``fs_hz`` must then exceed twice the band's top).
    carrier_hz : float or None
        Baseband carrier; None: the band's centre rounded to a whole number of
        cycles per symbol (``carrier * Ts`` must be whole, so that every symbol
        sees the same carrier phase and the symbol average holds).
    response_fs_hz : float or None
        Rate of the symbol response the fine stages read (leading edge, sub-sample
        peak, transfer function): a baseband response is interpolated (band-limited)
        to it as its passband equivalent.  None: the first whole multiple of
        ``fs_hz`` from 40 GSa/s up (the rate the fine stages were designed at);
        in passband, ``fs_hz``.
    symbol_period_s : float
        ``Ts``; must be a whole number of samples.
    n_symbols : int
        Symbols per frame.
    channel_model : str
        ``"CM1"``, ``"CM2"``, ``"CM3"`` or ``"none"`` (no diffuse multipath).
    diffuse_to_direct_db : float
        Total diffuse energy relative to the direct path.
    image_order : int
        Specular reflections (0, 1 or 2).
    path_loss_exponent : float
        Amplitude ``d ** (-n / 2)`` on deterministic paths.
    channel_span_s : float
        Length of one received symbol waveform (covers the multipath tail).
    diffuse_geometry_s : float
        Diffuse rays that arrive within this time of the direct path get a
        scatterer on their delay ellipsoid, so that the scene can shadow them
        (0: no diffuse ray is ever obstructed).
    """

    fs_hz: float = 10e9
    symbol_period_s: float = 60e-9
    n_symbols: int = 64
    channel_model: str = "CM1"
    diffuse_to_direct_db: float = -3.0
    image_order: int = 1
    path_loss_exponent: float = 2.0
    channel_span_s: float = 200e-9
    diffuse_geometry_s: float = 10e-9
    front_end: FrontEnd = field(default_factory=lambda: FrontEnd(fs_hz=10e9, carrier_hz=6.85e9))
    sampling: str = "baseband"
    carrier_hz: float | None = None
    response_fs_hz: float | None = None

    def __post_init__(self) -> None:
        ns = self.symbol_period_s * self.fs_hz
        if abs(ns - round(ns)) > 1e-6:
            raise ValueError("symbol_period_s must be a whole number of samples")
        if self.n_symbols < 4:
            raise ValueError("a frame needs at least 4 symbols")
        if self.channel_model != "none" and self.channel_model not in IEEE_802_15_4A:
            raise ValueError(f"unknown channel model {self.channel_model!r}")
        if self.sampling not in ("baseband", "passband"):
            raise ValueError("sampling must be 'baseband' or 'passband'")
        fe = self.front_end
        if self.sampling == "passband":
            carrier = 0.0
        else:
            carrier = self.carrier_hz
            if carrier is None:
                carrier = round(0.5 * (fe.f_lo_hz + fe.f_hi_hz) * self.symbol_period_s) / self.symbol_period_s
            cycles = carrier * self.symbol_period_s
            if carrier <= 0 or abs(cycles - round(cycles)) > 1e-6:
                raise ValueError(f"carrier_hz * symbol_period_s must be a whole number of cycles, got {cycles:g}")
        object.__setattr__(self, "carrier_hz", float(carrier))
        if self.sampling == "passband":
            object.__setattr__(self, "response_fs_hz", float(self.fs_hz))
        elif self.response_fs_hz is None:
            object.__setattr__(self, "response_fs_hz", float(self.fs_hz * max(1, int(np.ceil(40e9 / self.fs_hz - 1e-9)))))
        up = self.response_fs_hz / self.fs_hz
        if up < 1 - 1e-9 or abs(up - round(up)) > 1e-9:
            raise ValueError("response_fs_hz must be a whole multiple of fs_hz")
        if abs(fe.fs_hz - self.fs_hz) > 1e-3 or fe.carrier_hz != carrier:
            object.__setattr__(self, "front_end", FrontEnd(fs_hz=self.fs_hz, f_lo_hz=fe.f_lo_hz, f_hi_hz=fe.f_hi_hz,
                                                          order=fe.order, adc_bits=fe.adc_bits,
                                                          adc_full_scale_sigma=fe.adc_full_scale_sigma,
                                                          carrier_hz=carrier))

    @property
    def response_upsample(self) -> int:
        """Interpolation factor from the frame's samples to the symbol response's."""
        return int(round(self.response_fs_hz / self.fs_hz))        # 1 in passband (response_fs_hz = fs_hz)

    def kept_band(self, n: int = 1 << 14) -> np.ndarray:
        """``n`` uniformly spaced absolute frequencies (Hz) spanning what the receiver's
        samples hold: ``carrier +- fs / 2`` in baseband, ``0 .. fs / 2`` in passband
        (for bandwidths and bounds)."""
        fe = self.front_end
        if fe.baseband:
            return np.linspace(fe.carrier_hz - fe.fs_hz / 2, fe.carrier_hz + fe.fs_hz / 2, n)
        return np.linspace(0.0, fe.fs_hz / 2, n)

    @property
    def samples_per_symbol(self) -> int:
        return int(round(self.symbol_period_s * self.fs_hz))

    @property
    def frame_samples(self) -> int:
        """Samples captured per frame: the symbols plus one symbol of tail."""
        return (self.n_symbols + 1) * self.samples_per_symbol


class AnchorPulse:
    """Hashable callable ``f_hz -> Psi_l(f)`` for pulse ``index`` of a set.

    Persistent objects let the channel cache the received pulse spectrum.
    """

    def __init__(self, pulse_set: PulseSet, index: int):
        if not 0 <= index < pulse_set.n_pulses:
            raise ValueError(f"pulse index {index} outside the set of {pulse_set.n_pulses}")
        self.pulse_set = pulse_set
        self.index = index
        self.coefficients = pulse_set.coefficients[index]

    def __call__(self, f_hz: np.ndarray) -> np.ndarray:
        from common.pulses.bspline import pulse_spectrum
        b = self.pulse_set.basis
        return pulse_spectrum(f_hz, self.coefficients, b.order, b.knot_s)

    def __hash__(self) -> int:
        return hash((self.index, self.coefficients.tobytes(), self.pulse_set.basis))

    def __eq__(self, other) -> bool:
        return isinstance(other, AnchorPulse) and hash(self) == hash(other)


def anchor_symbols(n_symbols: int, code_seed: int | None) -> np.ndarray:
    """Training symbols of an anchor: pairs of equal symbols (the DA pattern).

    ``code_seed=None`` gives the canonical -1 +1 +1 -1 pattern; an integer gives
    a pair-wise +-1 cover code, different per anchor, so that simultaneous
    anchors decorrelate in the symbol average.
    """
    base = training_symbols(n_symbols, "da")
    if code_seed is None:
        return base
    rng = np.random.default_rng(code_seed)
    cover = np.repeat(rng.choice([-1.0, 1.0], (n_symbols + 2) // 2), 2)
    # pairs are (1,2), (3,4), ...: shift the cover by one so each pair shares a sign
    cover = np.r_[cover[0], cover][:n_symbols]
    return base * cover


def build_link(rng: np.random.Generator, tx_m: np.ndarray, rx_m: np.ndarray, pulse: Callable,
               symbols: np.ndarray, cfg: RadioConfig, room: Room | None, tx_offset_s: float = 0.0,
               extra_paths: Sequence[Path] = (), obstruction=None, gain_scale: float = 1.0,
               diffuse_rng: np.random.Generator | None = None, reflectors=None, walls=None,
               scatter_room: Room | None = None) -> Link:
    """One anchor-to-robot link: direct path, reflections, diffuse multipath.

    ``obstruction(polylines)`` gives, for each polyline (tx, bounce points..., rx),
    the frequency response of what it crosses (materials, bodies), or None if it
    crosses nothing: the direct path and each specular reflection are tested
    along their own legs, all in one call.  The 802.15.4a diffuse rays have delays but no
    directions; each ray within ``cfg.diffuse_geometry_s`` of the direct path is
    given a scatterer drawn uniformly in direction on its delay ellipsoid (foci
    tx and rx) inside the room, and is tested along tx -> scatterer -> rx (see
    :func:`diffuse_scatterers`).  ``gain_scale`` multiplies every path (transmit
    amplitude).  The diffuse realization comes from ``diffuse_rng`` (default
    ``rng``); the scatterers are drawn after it from the same generator, and only
    when ``obstruction`` is given (a run without a scene draws what it always did).
    ``reflectors(tx, rx)`` adds specular paths off the scene's slabs (their own
    response, the reflection coefficient, is multiplied by what their legs cross).
    ``walls(a, b)``: what of the walls and doors segments ``a[i] -> b[i]`` cross, binned
    (:func:`common.propagation.scene.wall_keys`); the later diffuse rays (those not tested
    above) are given a scatterer too, drawn after the early ones, and those whose legs
    cross a slab go through its transmission (at the centre of their bin of incidence;
    grouped by what they cross, :attr:`Link.diffuse_through`): a link into a closed
    concrete building loses its diffuse tail through the walls as it loses its direct
    path, not only the tail's first 10 ns.  A late ray without a scatterer is taken to
    cross what the direct path crosses.  ``scatter_room``: where scatterers can be
    (default ``room``; under an open sky, not above the site's walls).
    """
    draft = draw_link(rng, tx_m, rx_m, pulse, symbols, cfg, room, tx_offset_s, extra_paths,
                      obstruction is not None, gain_scale, diffuse_rng, reflectors, walls is not None, scatter_room)
    return finish_links([draft], obstruction, walls)[0]


@dataclass
class LinkDraft:
    """A link's paths and its random draws, before the scene's crossings are known
    (:func:`draw_link`; :func:`finish_links` tests the crossings of many at once)."""

    pulse: Callable
    symbols: np.ndarray
    tx_offset_s: float
    tx: np.ndarray
    rx: np.ndarray
    paths: list
    n_specular: int
    polylines: list                 # the specular paths' and the early diffuse rays' legs
    dd: np.ndarray                  # diffuse rays: delays (s), gains
    dg: np.ndarray
    early: list                     # (index in dd, scatterer) of the early diffuse rays tested
    late: np.ndarray                # indices in dd of the later rays given a scatterer
    late_q: np.ndarray              # their scatterers (k, 3) (tx where a ray has none)


def draw_link(rng: np.random.Generator, tx_m: np.ndarray, rx_m: np.ndarray, pulse: Callable,
              symbols: np.ndarray, cfg: RadioConfig, room: Room | None, tx_offset_s: float = 0.0,
              extra_paths: Sequence[Path] = (), scene_tested: bool = False, gain_scale: float = 1.0,
              diffuse_rng: np.random.Generator | None = None, reflectors=None, walls_tested: bool = False,
              scatter_room: Room | None = None) -> LinkDraft:
    """:func:`build_link`'s paths and random draws (``scene_tested``: an ``obstruction`` will
    test the crossings; ``walls_tested``: ``walls`` will bin the later diffuse rays'); the
    one-link case of :func:`draw_links`."""
    return draw_links(rng, [tx_m], rx_m, [pulse], [symbols], cfg, room, [tx_offset_s], [extra_paths],
                      scene_tested, [gain_scale], [diffuse_rng], [reflectors], walls_tested, scatter_room)[0]


def draw_links(rng: np.random.Generator, tx_m, rx_m, pulses: Sequence[Callable], symbols: Sequence[np.ndarray],
               cfg: RadioConfig, room: Room | None, tx_offsets_s=None, extra_paths=None, scene_tested: bool = False,
               gain_scales=None, diffuse_rngs=None, reflectors=None, walls_tested: bool = False,
               scatter_room: Room | None = None) -> list[LinkDraft]:
    """:func:`draw_link` of several links (``tx_m`` (k, 3); ``rx_m`` one point or one per link;
    the other per-link arguments as lists, None for their defaults).  The links that draw
    from the same generator (``diffuse_rngs[l]``, default ``rng``) draw together: first
    every such link's diffuse rays (one :func:`diffuse_paths_many`), then every one's
    scatterers (one :func:`diffuse_points_many`)."""
    txs = np.asarray(tx_m, float).reshape(-1, 3)
    k = len(txs)
    rxs = np.broadcast_to(np.asarray(rx_m, float), (k, 3))
    def per_link(values, default):
        return [default] * k if values is None else list(values)
    offsets, extras, scales = per_link(tx_offsets_s, 0.0), per_link(extra_paths, ()), per_link(gain_scales, 1.0)
    drngs, reflects = per_link(diffuse_rngs, None), per_link(reflectors, None)
    specular = []
    for tx, rx, extra, scale, reflect in zip(txs, rxs, extras, scales, reflects):
        d = direct_path(tx, rx, cfg.path_loss_exponent)
        paths = [d]
        if room is not None and cfg.image_order > 0:
            paths += image_paths(tx, rx, room, cfg.image_order, cfg.path_loss_exponent)
        if reflect is not None and cfg.image_order > 0:
            paths += reflect(tx, rx)
        n_specular = len(paths)
        paths += list(extra)
        if scale != 1.0:
            paths = [replace(p, gain=p.gain * scale) for p in paths]
        specular.append((d, paths, n_specular))
    groups: dict = {}                                   # links by the generator they draw from
    for i, g in enumerate(drngs):
        gen = g or rng
        groups.setdefault(id(gen), (gen, []))[1].append(i)
    diffuse = [(np.empty(0), np.empty(0))] * k
    if cfg.channel_model != "none":
        for gen, ids in groups.values():
            rays = diffuse_paths_many(gen, IEEE_802_15_4A[cfg.channel_model], [specular[i][0].delay_s for i in ids],
                                      [(specular[i][0].gain * scales[i]) ** 2 for i in ids],
                                      cfg.diffuse_to_direct_db, cfg.channel_span_s * 0.75)
            for i, r in zip(ids, rays):
                diffuse[i] = r
    # scatterers: the early rays' (tested against the whole scene), then the later rays'
    # (walls only), each link's in that order, every link of a generator in one call
    geom = cfg.diffuse_geometry_s
    none = np.empty(0, int)
    picks = []
    for (d, _, _), (dd, _) in zip(specular, diffuse):
        near = np.flatnonzero(dd - d.delay_s <= geom) if scene_tested and room is not None and geom > 0 else none
        late = ((np.flatnonzero(dd - d.delay_s > geom) if geom > 0 else np.arange(dd.size))
                if walls_tested and room is not None else none)
        picks.append((near, late))
    points = [np.zeros((0, 3))] * k
    for gen, ids in groups.values():
        ids = [i for i in ids if picks[i][0].size + picks[i][1].size]
        if ids:
            got = diffuse_points_many(gen, txs[ids], rxs[ids],
                                      [diffuse[i][0][np.r_[picks[i][0], picks[i][1]]] * C_M_S for i in ids],
                                      scatter_room or room)
            for i, q in zip(ids, got):
                points[i] = q
    drafts = []
    for i in range(k):
        (d, paths, n_specular), (dd, dg), (near, late), q = specular[i], diffuse[i], picks[i], points[i]
        tx, rx = txs[i], rxs[i].copy()
        polylines = [(tx, *p.via, rx) for p in paths[:n_specular]]
        early = [(j, p) for j, p in zip(near, q[:near.size]) if not np.isnan(p[0])]
        polylines += [(tx, p, rx) for _, p in early]
        # a later ray with no scatterer in the site crosses what the direct path crosses
        late_q = np.where(np.isfinite(q[near.size:, :1]), q[near.size:], tx)
        drafts.append(LinkDraft(pulses[i], symbols[i], offsets[i], tx, rx, paths, n_specular, polylines, dd, dg,
                                early, late, late_q))
    return drafts


def finish_links(drafts: Sequence[LinkDraft], obstruction=None, walls=None) -> list[Link]:
    """The links of ``drafts``, with what their paths cross: one ``obstruction`` call for every
    polyline of every draft, one ``walls`` call for every later diffuse ray's legs (see
    :func:`build_link`)."""
    responses = [None] * sum(len(dr.polylines) for dr in drafts)
    if obstruction is not None and responses:
        responses = obstruction([pl for dr in drafts for pl in dr.polylines])
    keys: list = []
    if walls is not None:
        with_late = [dr for dr in drafts if dr.late.size]
        if with_late:
            a = np.vstack([np.vstack([np.repeat(dr.tx[None], dr.late.size, 0), dr.late_q]) for dr in with_late])
            b = np.vstack([np.vstack([dr.late_q, np.repeat(dr.rx[None], dr.late.size, 0)]) for dr in with_late])
            keys = walls(a, b)
    links, at, at_key = [], 0, 0
    for dr in drafts:
        resp = responses[at:at + len(dr.polylines)]
        at += len(dr.polylines)
        groups: dict[tuple, list[int]] = {}
        if dr.late.size:
            n = dr.late.size
            k_out, k_back = keys[at_key:at_key + n], keys[at_key + n:at_key + 2 * n]
            at_key += 2 * n
            for j, k1, k2 in zip(dr.late.tolist(), k_out, k_back):
                if k1 or k2:
                    groups.setdefault(tuple(sorted(k1 + k2)), []).append(j)
        links.append(_assemble(dr, resp if obstruction is not None else None, groups))
    return links


def _assemble(dr: LinkDraft, responses, groups: dict) -> Link:
    """The link of a draft: its specular paths and early rays with what they cross
    (``responses``, one per polyline; None without a scene), its later rays grouped by the
    walls they cross (``groups``: key -> indices in ``dr.dd``), the others free."""
    paths, dd, dg = list(dr.paths), dr.dd, dr.dg
    shadowed = []
    if responses is not None:
        for k, resp in enumerate(responses[:dr.n_specular]):
            if resp is not None:
                own = paths[k].response
                paths[k] = replace(paths[k], response=resp if own is None else _Product(own, resp))
        for (j, q), resp in zip(dr.early, responses[dr.n_specular:]):
            if resp is not None:
                paths.append(Path(float(dd[j]), float(dg[j]), resp, "diffuse", (q,)))
                shadowed.append(j)
    through = tuple((key, dd[ids], dg[ids]) for key, ids in groups.items())
    drop = shadowed + [j for ids in groups.values() for j in ids]
    if drop:
        dd, dg = np.delete(dd, drop), np.delete(dg, drop)
    return Link(dr.pulse, paths, dr.symbols, dr.tx_offset_s, dd, dg, through)


class _Product:
    """``f -> a(f) b(f)``: a path's own response times what its legs cross."""

    def __init__(self, a, b):
        self.a, self.b = a, b

    def __call__(self, f):
        return self.a(f) * self.b(f)


def diffuse_scatterers(rng: np.random.Generator, tx: np.ndarray, rx: np.ndarray, lengths_m: np.ndarray,
                       room: Room, tries: int = 8) -> list[np.ndarray | None]:
    """A scatterer for each diffuse ray of path length ``lengths_m``: a point of the
    ellipsoid with foci ``tx`` and ``rx`` (every point of it gives that length),
    in a uniformly drawn direction from its centre, redrawn up to ``tries`` times
    until it falls inside the room (None if it never does).  Always draws
    ``len(lengths_m) * tries`` directions."""
    return [None if np.isnan(q[0]) else q for q in diffuse_points(rng, tx, rx, lengths_m, room, tries)]


def diffuse_points(rng: np.random.Generator, tx: np.ndarray, rx: np.ndarray, lengths_m: np.ndarray,
                   room: Room, tries: int = 8) -> np.ndarray:
    """:func:`diffuse_scatterers` as an array (k, 3), NaN rows where a ray has none (the
    one-link case of :func:`diffuse_points_many`)."""
    return diffuse_points_many(rng, [tx], [rx], [lengths_m], room, tries)[0]


def diffuse_points_many(rng: np.random.Generator, txs, rxs, lengths_m, room: Room, tries: int = 8) -> list:
    """:func:`diffuse_points` of several links (``txs[l]``, ``rxs[l]``, the path lengths
    ``lengths_m[l]`` of its rays), every ray's directions drawn in one call."""
    tx, rx = np.asarray(txs, float).reshape(-1, 3), np.asarray(rxs, float).reshape(-1, 3)
    sizes = [len(x) for x in lengths_m]
    lengths = np.concatenate([np.asarray(x, float).ravel() for x in lengths_m]) if sizes else np.zeros(0)
    link = np.repeat(np.arange(len(sizes)), sizes)
    u = rng.normal(size=(lengths.size, tries, 3))
    u /= np.sqrt((u * u).sum(axis=-1, keepdims=True))
    d = np.sqrt(((rx - tx) ** 2).sum(axis=1))
    e0 = (rx - tx) / d[:, None]
    x, y, z = e0.T
    # e1 = e0 x z (or e0 x x for a steep link), e2 = e0 x e1, written out (np.cross is slow on 3-vectors)
    zero = np.zeros_like(x)
    e1 = np.where((np.abs(z) < 0.9)[:, None], np.stack([y, -x, zero], 1), np.stack([zero, z, -y], 1))
    e1 /= np.sqrt((e1 * e1).sum(axis=1, keepdims=True))
    p, q, r = e1.T
    e2 = np.stack([y * r - z * q, z * p - x * r, x * q - y * p], 1)
    a = np.maximum(lengths, d[link]) / 2
    b = np.sqrt(np.maximum(a ** 2 - (d[link] / 2) ** 2, 0.0))
    pts = (((tx + rx) / 2)[link][:, None, :] + a[:, None, None] * u[..., :1] * e0[link][:, None, :]
           + b[:, None, None] * (u[..., 1:2] * e1[link][:, None, :] + u[..., 2:3] * e2[link][:, None, :]))
    inside = room.contains(pts)
    out = pts[np.arange(len(pts)), np.argmax(inside, axis=1)] if len(pts) else np.zeros((0, 3))
    out[~inside.any(axis=1)] = np.nan
    return np.split(out, np.cumsum(sizes)[:-1]) if sizes else []


class RxSpectrum:
    """Received pulse spectrum ``Psi(f) H_fe(f)`` at any frequencies, remembering the last grid
    (the detector asks for the same band grid every epoch)."""

    def __init__(self, pulse: Callable, fe):
        self.pulse, self.fe = pulse, fe
        self._last = (None, None)

    def __call__(self, f: np.ndarray) -> np.ndarray:
        key = grid_key(f)
        if self._last[0] == key:
            return self._last[1]
        out = self.pulse(f) * self.fe.response(f)
        self._last = (key, out)
        return out


def toa_context(pulse: Callable, symbols: np.ndarray, cfg: RadioConfig, duration_s: float,
                prefiltered: bool = False, lead: int = 16, co_channel: Sequence[np.ndarray] = ()) -> ToaContext:
    """What the robot's receiver knows of an anchor's frames.

    ``co_channel``: symbols of the other anchors in the same frame (simultaneous mode).
    The template is the pulse as the fine stages see it: real passband at the
    response rate; in baseband, the band-limited passband equivalent of the
    pulse's complex envelope (so it holds what the receiver's band holds), and the
    frame-rate complex template is kept for :func:`prefilter`.
    """
    up = cfg.response_upsample
    params = {"pulse": pulse, "rx_spectrum": RxSpectrum(pulse, cfg.front_end)}
    if up > 1 or cfg.front_end.baseband:
        if lead % up:
            raise ValueError(f"template lead {lead} must be a multiple of the response upsampling {up}")
        frame_tmpl = pulse_template(pulse, cfg.front_end, duration_s, lead // up)
        tmpl = passband_equivalent(frame_tmpl, cfg.fs_hz, cfg.carrier_hz, up)
        params.update(frame_template=frame_tmpl, frame_lead=lead // up)
    else:
        tmpl = pulse_template(pulse, cfg.front_end, duration_s, lead)
    return ToaContext(cfg.fs_hz * up, cfg.samples_per_symbol, symbols, tmpl, lead, prefiltered,
                      tuple(co_channel), params, upsample=up, carrier_hz=cfg.carrier_hz)


def prefilter(frame: np.ndarray, ctx: ToaContext) -> np.ndarray:
    """Matched-filter a whole frame with the anchor's pulse (simultaneous mode).

    The output keeps the frame's length; a pulse whose origin is at ``tau`` peaks
    at sample ``tau * fs - lead`` (at the response rate once interpolated), which
    estimators undo when the context says ``prefiltered``.
    """
    tmpl = ctx.params.get("frame_template", ctx.template)
    z = matched_filter(np.r_[frame, np.zeros(tmpl.size)], tmpl)
    return z[: frame.size]


def n0_for_snr(link: Link, cfg: RadioConfig, snr_db: float) -> float:
    """One-sided N0 giving ``Es/N0 = snr_db`` per symbol on ``link``."""
    return symbol_energy(link, cfg.front_end, cfg.channel_span_s) / 10 ** (snr_db / 10)


def frame(links: Sequence[Link], cfg: RadioConfig, clock: Clock, n0: float,
          rng: np.random.Generator, noise_bank=None) -> np.ndarray:
    """Received frame of the given links (see :func:`common.propagation.channel.synthesize_frame`)."""
    return frames([links], cfg, clock, n0, rng, noise_bank)[0]


def frames(groups: Sequence[Sequence[Link]], cfg: RadioConfig, clock: Clock, n0: float,
           rng: np.random.Generator, noise_bank=None) -> list[np.ndarray]:
    """:func:`frame` of each group of links, all synthesized at once (equal to the last bit to
    one :func:`frame` call per group, in order; see
    :func:`common.propagation.channel.synthesize_frames`)."""
    return synthesize_frames(groups, cfg.front_end, cfg.frame_samples, cfg.symbol_period_s, clock=clock,
                             n0_w_per_hz=n0, rng=rng, channel_span_s=cfg.channel_span_s, noise_bank=noise_bank)

