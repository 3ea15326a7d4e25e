"""Propagation channel and UWB receiver front end (the paper, sec. IV.C, Fig. 6).

A link from an anchor to the robot is a set of propagation paths:

* the **direct path**, with its exact delay ``d / c`` (never rounded to the sample
  grid) and free-space or log-distance path loss;
* **specular reflections** from the floor, ceiling and walls of a box room by the
  image method (first order, or second order on request), each with a
  reflection coefficient per surface;
* **diffuse multipath** from the IEEE 802.15.4a stochastic model (Molisch et al.
  2006; CM1, CM2, CM3 parameters in :data:`IEEE_802_15_4A`), whose tail is longer
  than a symbol so that inter-symbol interference happens.

Deterministic paths may carry a frequency response (a material crossed; see the
detection issue), given as a callable ``H(f_hz) -> complex``.

The receiver samples the sum of all links at ``fs_hz`` after a zero-phase
front-end band-pass, adds white Gaussian noise shaped by the same band-pass, and
optionally quantizes.  With ``FrontEnd.carrier_hz > 0`` (the default radio) the
samples are **complex baseband**, as a real receiver's I/Q mixer and ADCs give
them: ``x(t) = 2 Re{x_b(t) exp(j 2 pi f_c t)}``, ``x_b`` the complex envelope of
the analytic signal, so that ``X_b(f) = X(f_c + f)`` and every spectrum keeps its
passband value; ``fs_hz`` is then the complex sample rate, which only has to
cover the band and its skirts (10 GSa/s for 3.1-10.6 GHz instead of 40 GSa/s
real).  With ``carrier_hz = 0`` the samples are real passband.  Its clock has an offset and a drift: a symbol sent at
true time ``t`` is seen at receiver time ``t + offset + drift * (t - t_ref)``.

SNR convention (used throughout the project): **Es/N0 per symbol**, where ``Es``
is the energy of one received symbol waveform of the link (all paths, after the
front-end filter) and ``N0`` the one-sided noise PSD; the sampled noise has
variance ``N0 / 2 * fs`` before the front-end filter.

Diffuse rays are placed on the sample grid (their delays are random anyway, and
the mean ray spacing, >0.5 ns, is five samples at 10 GSa/s); the direct and
specular paths keep their exact fractional delays.

Pure: numpy in, numpy out; randomness only from an explicit ``rng``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np
import scipy.fft as sfft

__all__ = [
    "C_M_S",
    "Room",
    "Path",
    "CM",
    "IEEE_802_15_4A",
    "direct_path",
    "image_paths",
    "diffuse_paths",
    "diffuse_paths_many",
    "FrontEnd",
    "Clock",
    "Link",
    "link_symbol_spectrum",
    "link_symbol_spectra",
    "synthesize_frame",
    "synthesize_frames",
    "training_symbols",
    "NoiseBank",
    "passband_equivalent",
    "band_limited_upsample",
    "pulse_template",
    "symbol_energy",
]

#: Speed of light in vacuum (m/s).
C_M_S = 299_792_458.0


@dataclass(frozen=True)
class Room:
    """An axis-aligned box room (metres) with a reflection coefficient per surface.

    ``reflection`` maps ``"x0", "x1", "y0", "y1", "z0"`` (floor), ``"z1"`` (ceiling)
    to a real amplitude coefficient (negative for a phase inversion).
    """

    size_m: tuple[float, float, float] = (6.0, 6.0, 3.0)
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    reflection: dict = field(default_factory=lambda: {
        "x0": -0.4, "x1": -0.4, "y0": -0.4, "y1": -0.4, "z0": -0.5, "z1": -0.4})

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.origin_m, float)

    @property
    def hi(self) -> np.ndarray:
        return self.lo + np.asarray(self.size_m, float)

    def contains(self, p: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """True where points ``p`` (shape (..., 3)) are inside the box grown by ``margin_m``."""
        p = np.asarray(p, float)
        return np.all((p >= self.lo - margin_m) & (p <= self.hi + margin_m), axis=-1)


@dataclass(frozen=True)
class Path:
    """One propagation path: delay (s), real amplitude gain, optional response ``H(f)``.

    ``via`` holds the points where a reflected path bounces (tx -> via... -> rx),
    so that the scene can test each of its legs; empty for the direct path.
    """

    delay_s: float
    gain: float
    response: Callable[[np.ndarray], np.ndarray] | None = None
    kind: str = "direct"
    via: tuple = ()


@dataclass(frozen=True)
class CM:
    """IEEE 802.15.4a channel-model parameters ([802.15.4a], docs/references.md).

    Rates in 1/s, decays in s, path loss ``pl0_db`` at 1 m with exponent ``n``.
    """

    name: str
    cluster_rate: float
    mean_clusters: float
    ray_rate_1: float
    ray_rate_2: float
    ray_mix: float
    cluster_decay_s: float
    ray_decay_s: float
    k_gamma: float
    cluster_shadow_db: float
    nakagami_m0: float
    nakagami_m_sigma: float
    pl0_db: float
    pl_exponent: float


IEEE_802_15_4A = {
    "CM1": CM("CM1", 0.047e9, 3.0, 1.54e9, 0.15e9, 0.095, 22.61e-9, 12.53e-9, 0.0,
              2.75, 0.67, 0.28, 43.9, 1.79),
    # CM2: the standard leaves the cluster count, shadowing and Nakagami figures as in CM1
    "CM2": CM("CM2", 0.12e9, 3.0, 1.77e9, 0.15e9, 0.045, 26.27e-9, 17.5e-9, 0.0,
              2.75, 0.67, 0.28, 48.7, 4.58),
    "CM3": CM("CM3", 0.016e9, 5.4, 0.19e9, 2.97e9, 0.0184, 14.6e-9, 6.4e-9, 0.0,
              3.0, 0.42, 0.31, 36.6, 1.63),
}


def direct_path(tx_m: np.ndarray, rx_m: np.ndarray, path_loss_exponent: float = 2.0,
                response=None) -> Path:
    """The line-of-sight path: delay ``d / c`` and amplitude ``(1 m / d) ** (n / 2)``.

    Amplitudes are relative to a path of 1 m (free space for ``n = 2``).
    """
    d = float(np.linalg.norm(np.asarray(rx_m, float) - np.asarray(tx_m, float)))
    if d <= 0:
        raise ValueError("transmitter and receiver coincide")
    return Path(d / C_M_S, d ** (-path_loss_exponent / 2), response, "direct")


def _mirror(p: np.ndarray, axis: int, plane: float) -> np.ndarray:
    q = p.copy()
    q[axis] = 2 * plane - q[axis]
    return q


def image_paths(tx_m: np.ndarray, rx_m: np.ndarray, room: Room, order: int = 1,
                path_loss_exponent: float = 2.0) -> list[Path]:
    """Specular reflections of a box room by the image method.

    Parameters
    ----------
    tx_m, rx_m : ndarray, shape (3,)
    room : Room
    order : int
        1 for single bounces, 2 adds the double bounces from two different surfaces.

    Returns
    -------
    list of Path, one per image, sorted by delay.  Gains include the product of the
    reflection coefficients and ``(1 m / unfolded length) ** (n / 2)``.
    """
    if order not in (0, 1, 2):
        raise ValueError("image order must be 0, 1 or 2")
    tx = np.asarray(tx_m, float)
    rx = np.asarray(rx_m, float)
    bounds = (room.lo, room.hi)
    surfaces = [(ax, side, bounds[side][ax]) for ax in range(3) for side in (0, 1)]
    names = {(0, 0): "x0", (0, 1): "x1", (1, 0): "y0", (1, 1): "y1", (2, 0): "z0", (2, 1): "z1"}
    out = []
    if order >= 1:
        # the six single bounces at once, each to the last bit as _mirror, np.linalg.norm and _cross give it
        ax = np.array([a for a, _, _ in surfaces])
        plane = np.array([p for _, _, p in surfaces])
        rows = np.arange(ax.size)
        img = np.repeat(tx[None], ax.size, 0)
        img[rows, ax] = 2 * plane - tx[ax]
        diff = rx - img
        den = diff[rows, ax]
        flat = np.abs(den) < 1e-12
        t = np.clip(np.where(flat, 0.5, (plane - img[rows, ax]) / np.where(flat, 1.0, den)), 0.0, 1.0)
        via = img + diff * t[:, None]
        for k, (a, side, _) in enumerate(surfaces):
            d = np.sqrt(diff[k].dot(diff[k]))
            out.append(Path(d / C_M_S, room.reflection[names[a, side]] * d ** (-path_loss_exponent / 2),
                            None, f"reflection:{names[a, side]}", (via[k],)))
    if order >= 2:
        for i, (ax1, s1, p1) in enumerate(surfaces):
            for ax2, s2, p2 in surfaces[i + 1:]:
                if ax1 == ax2:
                    continue     # parallel pairs need alternate bounces; kept to first order
                img = _mirror(_mirror(tx, ax1, p1), ax2, p2)
                d = np.linalg.norm(rx - img)
                g = room.reflection[names[ax1, s1]] * room.reflection[names[ax2, s2]]
                # mirrors in perpendicular planes commute: one image, and the bounce
                # order is whichever puts both points on the surfaces
                via, kind = _two_bounces(tx, rx, (ax1, p1), (ax2, p2)), (names[ax1, s1], names[ax2, s2])
                if via is None:
                    via, kind = _two_bounces(tx, rx, (ax2, p2), (ax1, p1)), kind[::-1]
                if via is None:          # grazing geometry: keep the path, bounce points approximate
                    q2 = _cross(img, rx, ax2, p2)
                    via = (_cross(_mirror(tx, ax1, p1), q2, ax1, p1), q2)
                out.append(Path(d / C_M_S, g * d ** (-path_loss_exponent / 2), None,
                                f"reflection:{kind[0]}+{kind[1]}", via))
    return sorted(out, key=lambda p: p.delay_s)


def _cross_t(a: np.ndarray, b: np.ndarray, axis: int, plane: float) -> float:
    den = b[axis] - a[axis]
    return 0.5 if abs(den) < 1e-12 else float((plane - a[axis]) / den)


def _cross(a: np.ndarray, b: np.ndarray, axis: int, plane: float) -> np.ndarray:
    """Where the segment a -> b meets the plane ``x[axis] = plane`` (a reflection point)."""
    return a + (b - a) * float(np.clip(_cross_t(a, b, axis, plane), 0.0, 1.0))


def _two_bounces(tx, rx, first, second) -> tuple | None:
    """Bounce points of tx -> plane ``first`` -> plane ``second`` -> rx, or None if
    that order does not hit both planes within the path's segments."""
    (ax1, p1), (ax2, p2) = first, second
    img1 = _mirror(tx, ax1, p1)
    img = _mirror(img1, ax2, p2)
    t2 = _cross_t(img, rx, ax2, p2)
    if not 0.0 <= t2 <= 1.0:
        return None
    q2 = img + (rx - img) * t2
    t1 = _cross_t(img1, q2, ax1, p1)
    if not 0.0 <= t1 <= 1.0:
        return None
    return img1 + (q2 - img1) * t1, q2


def diffuse_paths(rng: np.random.Generator, cm: CM, start_s: float, direct_energy: float,
                  diffuse_to_direct_db: float = -3.0, max_excess_s: float = 150e-9) -> tuple[np.ndarray, np.ndarray]:
    """Diffuse multipath from the IEEE 802.15.4a cluster model.

    Clusters arrive as a Poisson process (rate ``Lambda``) after the direct path,
    their number drawn from a Poisson law of mean ``L``; rays inside a cluster
    follow the mixed Poisson process (``lambda1``, ``lambda2``, ``beta``).  Mean
    power decays as ``exp(-T_l / Gamma) exp(-tau / gamma_l)`` with lognormal
    cluster shadowing; amplitudes are Nakagami-m (``m`` lognormal around ``m0``)
    with random polarity.  The total diffuse energy is set to
    ``diffuse_to_direct_db`` relative to ``direct_energy``.  The one-link case of
    :func:`diffuse_paths_many`.

    Returns
    -------
    delays_s : ndarray, shape (n_rays,)
        Cluster by cluster, in time order within each cluster.
    gains : ndarray, shape (n_rays,)
    """
    return diffuse_paths_many(rng, cm, [start_s], [direct_energy], diffuse_to_direct_db, max_excess_s)[0]


def diffuse_paths_many(rng: np.random.Generator, cm: CM, starts_s, direct_energies,
                       diffuse_to_direct_db: float = -3.0,
                       max_excess_s: float = 150e-9) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`diffuse_paths` of several links (link ``l`` after ``starts_s[l]``, its diffuse
    energy set against ``direct_energies[l]``), each an independent realization, all drawn
    at once: every law of the model is sampled for every cluster (or ray) of every link in
    one call."""
    starts = np.asarray(starts_s, float).ravel()
    energies = np.asarray(direct_energies, float).ravel()
    n_links = starts.size
    n_cl = np.maximum(1, rng.poisson(cm.mean_clusters, n_links))
    # cluster arrival times: the first of each link at 0, then exponential gaps
    gaps = rng.exponential(1 / cm.cluster_rate, int(n_cl.sum()))
    first = np.r_[0, np.cumsum(n_cl)[:-1]]
    gaps[first] = 0.0
    t_cl = np.cumsum(gaps)
    t_cl -= np.repeat(t_cl[first], n_cl)
    keep = t_cl <= max_excess_s                 # the clusters that start within the kept span
    tl = t_cl[keep]
    link_cl = np.repeat(np.arange(n_links), n_cl)[keep]
    gamma = cm.ray_decay_s + cm.k_gamma * tl
    horizon = np.minimum(max_excess_s - tl, 8 * gamma)
    # mixed Poisson ray arrivals: both processes drawn for every cluster and merged
    counts = [rng.poisson(rate * horizon * share) if rate > 0 else np.zeros(tl.size, int)
              for rate, share in ((cm.ray_rate_1, cm.ray_mix), (cm.ray_rate_2, 1 - cm.ray_mix))]
    n_ray = counts[0] + counts[1]
    ray_cl = np.repeat(np.arange(tl.size), n_ray)
    tau = rng.uniform(0.0, 1.0, ray_cl.size) * horizon[ray_cl]
    ok = tau > 0                                # the direct path is the cluster-0 ray at 0
    ray_cl, tau = ray_cl[ok], tau[ok]
    order = np.lexsort((tau, ray_cl))           # cluster by cluster, in time within each
    ray_cl, tau = ray_cl[order], tau[order]
    shadow = 10 ** (rng.normal(0, cm.cluster_shadow_db, tl.size) / 10)
    power = (shadow * np.exp(-tl / cm.cluster_decay_s))[ray_cl] * np.exp(-tau / gamma[ray_cl])
    m = np.maximum(0.5, cm.nakagami_m0 * np.exp(rng.normal(0, cm.nakagami_m_sigma, power.size)))
    energy = rng.gamma(m, power / m)
    link_ray = link_cl[ray_cl]
    total = np.bincount(link_ray, energy, n_links)
    energy *= (energies * 10 ** (diffuse_to_direct_db / 10) / np.maximum(total, 1e-300))[link_ray]
    gains = np.sqrt(energy) * rng.choice([-1.0, 1.0], energy.size)
    delays = starts[link_ray] + tl[ray_cl] + tau
    cuts = np.cumsum(np.bincount(link_ray, minlength=n_links))[:-1]
    return list(zip(np.split(delays, cuts), np.split(gains, cuts)))


@dataclass(frozen=True)
class FrontEnd:
    """Receiver front end: sampling rate, band-pass, optional ADC.

    The band-pass is zero phase, with Butterworth-like skirts of order ``order``
    around ``[f_lo_hz, f_hi_hz]``.  ``carrier_hz > 0``: complex baseband samples
    at ``fs_hz`` around that carrier (the I/Q receiver; its decimation filter keeps
    ``carrier_hz +- fs_hz / 2``); 0: real passband samples.
    """

    fs_hz: float = 40e9
    f_lo_hz: float = 3.1e9
    f_hi_hz: float = 10.6e9
    order: int = 8
    adc_bits: int | None = None
    adc_full_scale_sigma: float = 4.0
    carrier_hz: float = 0.0

    def __post_init__(self):
        if self.carrier_hz < 0:
            raise ValueError("carrier_hz must be >= 0")
        if self.carrier_hz > 0 and not (self.carrier_hz - self.fs_hz / 2 < self.f_lo_hz
                                        and self.carrier_hz + self.fs_hz / 2 > self.f_hi_hz):
            raise ValueError(f"complex sampling at {self.fs_hz / 1e9:g} GSa/s around {self.carrier_hz / 1e9:g} GHz "
                             f"does not cover the band {self.f_lo_hz / 1e9:g}-{self.f_hi_hz / 1e9:g} GHz")
        if self.carrier_hz == 0 and self.fs_hz / 2 <= self.f_hi_hz:
            raise ValueError(f"real sampling at {self.fs_hz / 1e9:g} GSa/s does not reach {self.f_hi_hz / 1e9:g} GHz")

    @property
    def baseband(self) -> bool:
        return self.carrier_hz > 0

    def grid(self, n: int) -> np.ndarray:
        """Absolute frequencies (Hz) of the DFT bins of an ``n``-sample record:
        ``rfftfreq`` in passband, ``carrier + fftfreq`` (in FFT order) in baseband."""
        if self.baseband:
            return self.carrier_hz + np.fft.fftfreq(n, 1 / self.fs_hz)
        return np.fft.rfftfreq(n, 1 / self.fs_hz)

    def to_time(self, spec: np.ndarray, n: int) -> np.ndarray:
        """Samples of the record whose DFT on :meth:`grid` is ``spec``."""
        return np.fft.ifft(spec, n) if self.baseband else np.fft.irfft(spec, n)

    def to_freq(self, x: np.ndarray, n: int | None = None) -> np.ndarray:
        """DFT of ``x`` on :meth:`grid`."""
        return np.fft.fft(x, n) if self.baseband else np.fft.rfft(x, n)

    def energy(self, x: np.ndarray) -> float:
        """Energy of the real passband signal the samples stand for (V^2 s into 1 ohm)."""
        e = float(np.sum(np.abs(x) ** 2) / self.fs_hz)
        return 2 * e if self.baseband else e

    def response(self, f_hz: np.ndarray) -> np.ndarray:
        f = np.abs(np.asarray(f_hz, float))
        with np.errstate(divide="ignore"):
            hp = 1 / np.sqrt(1 + (self.f_lo_hz / np.maximum(f, 1e-3)) ** (2 * self.order))
        lp = 1 / np.sqrt(1 + (f / self.f_hi_hz) ** (2 * self.order))
        if not self.baseband:
            return hp * lp
        # the I/Q receiver's anti-alias (decimation) filter: flat to 0.4 fs from the
        # carrier, a raised-cosine roll-off to zero at the edges of the sampled band
        x = np.clip((np.abs(f - self.carrier_hz) / self.fs_hz - 0.4) / 0.1, 0.0, 1.0)
        return hp * lp * (0.5 + 0.5 * np.cos(np.pi * x))


@dataclass(frozen=True)
class Clock:
    """Receiver clock: ``t_rx = t + offset_s + drift * (t - t_ref)`` (drift dimensionless)."""

    offset_s: float = 0.0
    drift: float = 0.0


@dataclass(frozen=True)
class Link:
    """One anchor's contribution to a frame.

    Attributes
    ----------
    pulse_spectrum : callable
        ``f_hz -> Psi(f)`` of the anchor's pulse (V s), e.g. ``PulseSet.spectrum`` row.
    paths : sequence of Path
        Deterministic paths (direct, reflections), delays from the transmit epoch.
    diffuse_delays_s, diffuse_gains : ndarray
        Diffuse rays (delays from the transmit epoch).
    symbols : ndarray, shape (n_symbols,)
        +-1 symbols of the anchor's frame.
    tx_offset_s : float
        Transmit epoch of the first symbol, relative to the receiver's frame
        start, in true time.
    """

    pulse_spectrum: Callable[[np.ndarray], np.ndarray]
    paths: Sequence[Path]
    symbols: np.ndarray
    tx_offset_s: float = 0.0
    diffuse_delays_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    diffuse_gains: np.ndarray = field(default_factory=lambda: np.empty(0))
    #: diffuse rays through walls and doors, grouped by what they cross: ``(key, delays_s,
    #: gains)`` with ``key`` the binned crossings of :func:`common.propagation.scene.wall_keys`
    diffuse_through: tuple = ()


def training_symbols(n_symbols: int, kind: str = "da", rng: np.random.Generator | None = None) -> np.ndarray:
    """Symbol sequence of a frame.

    ``"da"``: the dirty-template training pattern -1 +1 +1 -1 repeated
    ([Yang-Giannakis], docs/references.md); ``"random"``: i.i.d. +-1 from ``rng``.
    """
    if kind == "da":
        return np.resize(np.array([-1.0, 1.0, 1.0, -1.0]), n_symbols)
    if kind == "random":
        if rng is None:
            raise ValueError("random symbols need an rng")
        return rng.choice([-1.0, 1.0], n_symbols)
    raise ValueError(f"unknown symbol kind {kind!r}")


@lru_cache(maxsize=64)
def _rx_pulse_spectrum(pulse_spectrum, fe: "FrontEnd", n_fft: int) -> np.ndarray:
    """``Psi(f) H_fe(f) fs`` on the front end's DFT grid; cached per (pulse, front end, length).

    The pulse spectrum callable must be a persistent object (not a new lambda per
    call) for the cache to help; results are read-only.
    """
    f = fe.grid(n_fft)
    out = pulse_spectrum(f) * fe.response(f) * fe.fs_hz
    out.setflags(write=False)
    return out


@lru_cache(maxsize=16)
def _fe_response(fe: "FrontEnd", n: int) -> np.ndarray:
    out = fe.response(fe.grid(n))
    out.setflags(write=False)
    return out


def _delay_sum(link: Link, f: np.ndarray, base_delay_s: float, block: int = 64) -> np.ndarray:
    """``sum_p g_p H_p(f) exp(-j 2 pi f (tau_p - base))`` on a uniform grid ``f = f0 + k df``.

    The phasor of bin ``b block + k`` factors as ``exp(-j 2 pi (f0 + b block df) tau)
    exp(-j 2 pi k df tau)``, so the paths without a response of their own sum as
    one small matrix product instead of ``n_paths x n_f`` complex exponentials
    (exact to rounding, ~1e-13).  The paths with a response are summed in their order
    after those, all at once (one reduction over the rows adds them in that order).
    """
    out = np.zeros(f.size, complex)
    if not link.paths:
        return out
    tau = np.array([p.delay_s - base_delay_s for p in link.paths])
    g = np.array([p.gain for p in link.paths])
    inner, outer = _phasor_blocks(tau, f, block)
    plain = np.array([p.response is None for p in link.paths])
    if plain.any():
        out += ((g[plain, None] * outer[plain]).T @ inner[plain]).ravel()[:f.size]
    own = np.flatnonzero(~plain)
    if own.size:
        ph = (outer[own][:, :, None] * inner[own][:, None, :]).reshape(own.size, -1)[:, :f.size]
        resp = np.stack([link.paths[i].response(f) for i in own])
        rows = np.empty((own.size + 1, f.size), complex)
        rows[0] = out
        np.multiply(g[own, None] * ph, resp, out=rows[1:])
        out = np.add.reduce(rows, axis=0)
    return out


def _phasor_blocks(tau_s: np.ndarray, f: np.ndarray, block: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """``exp(-j 2 pi tau f)`` on a uniform grid ``f = f0 + k df`` (n bins) in factors: bin
    ``b block + k`` is ``outer[:, b] inner[:, k]``, ``inner`` (len(tau), block) and ``outer``
    (len(tau), ceil(n / block)): a few exponentials per row instead of n."""
    df = (f[-1] - f[0]) / (f.size - 1) if f.size > 1 else 0.0      # the step, not one rounded difference
    nb = -(-f.size // block)
    inner = np.exp(-2j * np.pi * (tau_s[:, None] * (np.arange(block) * df)))
    outer = np.exp(-2j * np.pi * (tau_s[:, None] * (f[0] + np.arange(nb) * block * df)))
    return inner, outer


def _phasors(tau_s: np.ndarray, f: np.ndarray, block: int = 64) -> np.ndarray:
    """``exp(-j 2 pi tau_r f)`` (len(tau), n) on a uniform grid ``f``, from its factors
    (:func:`_phasor_blocks`; equal to the direct exponentials to rounding, ~1e-15)."""
    inner, outer = _phasor_blocks(tau_s, f, block)
    return (outer[:, :, None] * inner[:, None, :]).reshape(len(tau_s), -1)[:, :f.size]


def grid_key(f: np.ndarray) -> tuple:
    """What identifies a uniform frequency grid for the responses that remember their last one
    (every path of a link, every epoch's detector, asks for the same grids)."""
    f = np.asarray(f)
    return (f.shape, float(f.flat[0]), float(f.flat[-1])) if f.size else (f.shape,)


def link_symbol_spectrum(link: Link, fe: FrontEnd, n_fft: int, base_delay_s: float) -> np.ndarray:
    """Spectrum of one received symbol waveform on the front end's DFT grid of ``n_fft``
    samples (:meth:`FrontEnd.grid`).

    The waveform is expressed relative to ``base_delay_s`` (so that it starts near
    sample 0).  In baseband the grid is evaluated in increasing frequency and
    returned in FFT order; a diffuse ray on sample ``m`` carries its carrier phase
    ``exp(-j 2 pi f_c m / fs)`` (the whole ray is delayed by ``m / fs``).
    """
    return link_symbol_spectra([link], fe, n_fft, [base_delay_s])[0]


def link_symbol_spectra(links: Sequence[Link], fe: FrontEnd, n_fft: int, bases_s: Sequence[float]) -> np.ndarray:
    """:func:`link_symbol_spectrum` of several links (row ``l``: ``links[l]`` relative to
    ``bases_s[l]``), equal to it to the last bit: the diffuse rays of every link go through
    one batched DFT."""
    f = _grid(fe, n_fft)
    out = np.empty((len(links), f.size), complex)
    if fe.baseband:
        fi = _grid(fe, n_fft, shifted=True)
        for row, (link, base) in enumerate(zip(links, bases_s)):
            out[row] = np.fft.ifftshift(_delay_sum(link, fi, base))
    else:
        for row, (link, base) in enumerate(zip(links, bases_s)):
            out[row] = _delay_sum(link, f, base)
    free = [row for row, link in enumerate(links) if link.diffuse_delays_s.size]
    if free:
        trains = np.stack([_ray_train(links[row].diffuse_delays_s, links[row].diffuse_gains, fe, n_fft, bases_s[row])
                           for row in free])
        out[free] += fe.to_freq(trains)
    groups = [(row, key, d, g) for row, link in enumerate(links) for key, d, g in link.diffuse_through]
    if groups:                             # every link's groups of rays through walls: one DFT
        spectra = fe.to_freq(np.stack([_ray_train(d, g, fe, n_fft, bases_s[row]) for row, _, d, g in groups]))
        at = 0
        for row, link in enumerate(links):
            k = len(link.diffuse_through)
            if k:
                through = np.stack([_through_response(key, fe, n_fft) for key, _, _ in link.diffuse_through])
                out[row] += np.einsum("gk,gk->k", spectra[at:at + k], through)
                at += k
    for row, link in enumerate(links):
        out[row] *= _rx_pulse_spectrum(link.pulse_spectrum, fe, n_fft)   # samples: x[n] = p(n / fs)
    return out


@lru_cache(maxsize=32)
def _grid(fe: "FrontEnd", n: int, shifted: bool = False) -> np.ndarray:
    """:meth:`FrontEnd.grid` of ``n`` samples (read-only); ``shifted``: in increasing
    frequency (``fftshift``)."""
    out = fe.grid(n)
    if shifted:
        out = np.fft.fftshift(out)
    out.setflags(write=False)
    return out


def _ray_train(delays_s: np.ndarray, gains: np.ndarray, fe: FrontEnd, n_fft: int, base_delay_s: float) -> np.ndarray:
    """Diffuse rays as impulses on the sample grid (rounded to a sample); in baseband each
    carries its carrier phase ``exp(-j 2 pi f_c m / fs)``."""
    idx = np.round((delays_s - base_delay_s) * fe.fs_hz).astype(int)
    keep = (idx >= 0) & (idx < n_fft)
    if fe.baseband:
        w = gains[keep] * np.exp(-2j * np.pi * fe.carrier_hz * idx[keep] / fe.fs_hz)
        h = np.empty(n_fft, complex)
        # summed in the rays' order, as np.add.at would (to the last bit), but in one pass
        h.real = np.bincount(idx[keep], w.real, n_fft)
        h.imag = np.bincount(idx[keep], w.imag, n_fft)
        return h
    return np.bincount(idx[keep], gains[keep], n_fft).astype(float)


@lru_cache(maxsize=512)
def _through_response(key: tuple, fe: "FrontEnd", n_fft: int) -> np.ndarray:
    """What the binned crossings ``key`` pass, on the front end's DFT grid (read-only): the
    product, in the key's order, of each crossing's transmission (:func:`_crossing_response`),
    so equal to :func:`common.propagation.scene.wall_response` of the key to the last bit.
    A site with many walls has more combinations of crossings than this cache holds, but
    few crossings (slab, incidence bin, TE bin): those are computed once per run."""
    out = np.ones(fe.grid(n_fft).shape, complex)
    for crossing in key:
        out = out * _crossing_response(crossing, fe, n_fft)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=2048)
def _crossing_response(crossing: tuple, fe: "FrontEnd", n_fft: int) -> np.ndarray:
    """One binned crossing's transmission on the front end's DFT grid (read-only).  Outside
    1-16 GHz, where the front end has cut the signal, the edge values are held."""
    from common.propagation.scene import wall_response      # the scene builds on this module
    out = wall_response(np.clip(fe.grid(n_fft), 1.0e9, 16.0e9), (crossing,))
    out.setflags(write=False)
    return out


def _span_samples(fe: FrontEnd, channel_span_s: float) -> int:
    """Length of one symbol waveform's DFT: the channel span and 64 samples of lead,
    rounded up to a power of two (passband) or to a fast DFT length (baseband)."""
    n = int(np.ceil(channel_span_s * fe.fs_hz)) + 64
    return sfft.next_fast_len(n) if fe.baseband else 1 << int(np.ceil(np.log2(n)))


def synthesize_frame(links: Sequence[Link], fe: FrontEnd, n_samples: int, symbol_period_s: float,
                     *, clock: Clock = Clock(), n0_w_per_hz: float = 0.0,
                     rng: np.random.Generator | None = None, channel_span_s: float = 200e-9,
                     delay_resolution_s: float = 0.1e-12, noise_bank: "NoiseBank | None" = None) -> np.ndarray:
    """Received samples of one frame (volts; complex in baseband), shape (n_samples,).

    Each link's symbol ``k`` is sent at true time ``tx_offset_s + k * Ts`` after the
    receiver's frame start and arrives, through the link's paths, at receiver time
    ``(t + clock.offset_s) + clock.drift * t``.  The start of each symbol's waveform
    (the first path's delay, the clock offset and the drift) is placed to within
    ``delay_resolution_s`` (a fractional delay in the frequency domain; a frame has
    one or two distinct ones); in baseband the same delay turns the carrier phase.

    Parameters
    ----------
    links : sequence of Link
    fe : FrontEnd
    n_samples : int
    symbol_period_s : float
    clock : Clock
    n0_w_per_hz : float
        One-sided noise PSD (V^2/Hz into 1 ohm); 0 for a noise-free frame.
    rng : numpy.random.Generator
        Required when ``n0_w_per_hz > 0``.
    channel_span_s : float
        Length of one received symbol waveform kept (must cover the multipath).
    noise_bank : NoiseBank, optional
        Draw the noise from a pre-generated record (fast) instead of new FFTs.
    """
    return synthesize_frames([links], fe, n_samples, symbol_period_s, clock=clock, n0_w_per_hz=n0_w_per_hz,
                             rng=rng, channel_span_s=channel_span_s, delay_resolution_s=delay_resolution_s,
                             noise_bank=noise_bank)[0]


def synthesize_frames(groups: Sequence[Sequence[Link]], fe: FrontEnd, n_samples: int, symbol_period_s: float,
                      *, clock: Clock = Clock(), n0_w_per_hz: float = 0.0,
                      rng: np.random.Generator | None = None, channel_span_s: float = 200e-9,
                      delay_resolution_s: float = 0.1e-12, noise_bank: "NoiseBank | None" = None) -> list[np.ndarray]:
    """The frames of several captures at once, one per group of links (an epoch's anchors,
    each in its own capture or several in one), equal to the last bit to
    ``[synthesize_frame(g, ...) for g in groups]`` with the noise drawn from ``rng`` in the
    groups' order: every link's symbol spectrum (:func:`link_symbol_spectra`) and every
    fractional delay's waveform go through one batched DFT each."""
    fs = fe.fs_hz
    phases = max(1, int(np.ceil(1 / (delay_resolution_s * fs))))
    n_fft = _span_samples(fe, channel_span_s)
    lead = 32                                               # samples kept before the first path
    f = _grid(fe, n_fft)
    links = [link for g in groups for link in g]
    bases = [min([p.delay_s for p in link.paths] or [0.0]) - lead / fs for link in links]
    specs = link_symbol_spectra(links, fe, n_fft, bases) if links else np.zeros((0, f.size), complex)
    placed, rows, ramps = [], [], []
    for row, (link, base) in enumerate(zip(links, bases)):
        k = np.arange(link.symbols.size)
        t_sym = link.tx_offset_s + k * symbol_period_s     # true send times after frame start
        t_rx = t_sym + base + clock.offset_s + clock.drift * t_sym
        pos = t_rx * fs
        ipos = np.floor(pos).astype(int)
        frac = np.round((pos - ipos) * phases).astype(int)
        ipos += frac // phases
        frac %= phases
        uniq = np.unique(frac)
        placed.append((ipos, frac, len(ramps), uniq))
        rows += [row] * uniq.size
        ramps += uniq.tolist()
    # every (link, fractional delay) waveform in one inverse DFT; the delays' phase ramps from
    # their factors on the grid in increasing frequency
    waves = None
    if ramps:
        delays = np.array(ramps, dtype=int) / (phases * fs)
        if fe.baseband:
            ramp = np.fft.ifftshift(_phasors(delays, _grid(fe, n_fft, shifted=True)), axes=-1)
        else:
            ramp = _phasors(delays, f)
        waves = fe.to_time(specs[rows] * ramp, n_fft)
    frames, at = [], 0
    for g in groups:
        out = np.zeros(n_samples + n_fft, complex if fe.baseband else float)
        for link in g:
            ipos, frac, first_wave, uniq = placed[at]
            at += 1
            # in baseband a whole-sample delay also turns the carrier: exp(-j 2 pi f_c i0 / fs)
            weights = link.symbols * (np.exp(-2j * np.pi * fe.carrier_hz * ipos / fs) if fe.baseband else 1.0)
            # every symbol's waveform scaled at once (the same products as one by one), then
            # added in the symbols' order
            scaled = weights[:, None] * waves[first_wave + np.searchsorted(uniq, frac)]
            for row, i0 in zip(scaled, ipos.tolist()):
                if i0 >= n_samples or i0 + n_fft <= 0:
                    continue
                lo = max(i0, 0)
                out[lo:i0 + n_fft] += row[lo - i0:]
        frames.append(out[:n_samples])
    for k, frame in enumerate(frames):
        if n0_w_per_hz > 0:
            if rng is None:
                raise ValueError("a noisy frame needs an rng")
            if noise_bank is not None:
                frame = frame + noise_bank.draw(rng, n_samples, n0_w_per_hz)
            else:
                frame = frame + filtered_noise(rng, n_samples, fe, n0_w_per_hz)
        if fe.adc_bits:
            frame = quantize(frame, fe.adc_bits, fe.adc_full_scale_sigma)
        frames[k] = frame
    return frames


def filtered_noise(rng: np.random.Generator, n: int, fe: FrontEnd, n0_w_per_hz: float) -> np.ndarray:
    """White Gaussian noise of one-sided PSD ``N0`` shaped by the front-end filter.

    Passband: real samples of variance ``N0 / 2 fs``.  Baseband: the complex envelope
    of that noise, circular, of variance ``N0 / 2 fs`` (two-sided PSD ``N0 / 2`` over
    the complex band), so that Es/N0 means the same in both.
    """
    sigma = np.sqrt(n0_w_per_hz / 2 * fe.fs_hz)
    if fe.baseband:
        g = rng.standard_normal((2, n))
        spec = (g[0] + 1j * g[1]) * (np.sqrt(n / 2) * sigma)      # DFT bins of variance n sigma^2
        return sfft.ifft(spec * _fe_response(fe, n), n, workers=1)
    m = n // 2 + 1
    # rfft of white noise of variance s^2: bins of variance n s^2 (real and imag halves)
    g = rng.standard_normal((2, m))
    spec = (g[0] + 1j * g[1]) * (np.sqrt(n / 2) * sigma)
    spec[0] = spec[0].real * np.sqrt(2)
    if n % 2 == 0:
        spec[-1] = spec[-1].real * np.sqrt(2)
    spec *= _fe_response(fe, n)
    return sfft.irfft(spec, n, workers=1)


class NoiseBank:
    """Filtered receiver noise drawn from one long pre-generated record.

    Generating band-limited noise for every frame costs two long FFTs; a bank
    holds ``length`` samples of noise of unit one-sided PSD shaped by the
    front end, and each draw is a random circular slice of it, scaled to the
    frame's ``N0``.  Slices are stationary Gaussian noise with the right
    spectrum; two frames share samples only when their random offsets fall
    within a frame of each other.
    """

    def __init__(self, rng: np.random.Generator, fe: FrontEnd, length: int = 1 << 20):
        self.fe = fe
        self.buf = filtered_noise(rng, length, fe, 1.0)

    def draw(self, rng: np.random.Generator, n: int, n0_w_per_hz: float) -> np.ndarray:
        if n > self.buf.size:
            raise ValueError("frame longer than the noise bank")
        i = int(rng.integers(0, self.buf.size))
        idx = (i + np.arange(n)) % self.buf.size if i + n > self.buf.size else slice(i, i + n)
        return self.buf[idx] * np.sqrt(n0_w_per_hz)


def quantize(x: np.ndarray, bits: int, full_scale_sigma: float) -> np.ndarray:
    """Mid-rise uniform ADC with full scale ``full_scale_sigma`` times the RMS of ``x`` (AGC);
    complex samples go through two such ADCs (I and Q)."""
    if np.iscomplexobj(x):
        return quantize(x.real, bits, full_scale_sigma) + 1j * quantize(x.imag, bits, full_scale_sigma)
    fs = full_scale_sigma * max(float(np.sqrt(np.mean(x ** 2))), 1e-300)
    step = 2 * fs / 2 ** bits
    q = (np.floor(x / step) + 0.5) * step
    return np.clip(q, -fs + step / 2, fs - step / 2)


def symbol_energy(link: Link, fe: FrontEnd, channel_span_s: float = 200e-9) -> float:
    """Energy of one received symbol waveform of ``link`` (V^2 s into 1 ohm, passband)."""
    n_fft = _span_samples(fe, channel_span_s)
    first = min([p.delay_s for p in link.paths] or [0.0])
    w = fe.to_time(link_symbol_spectrum(link, fe, n_fft, first - 32 / fe.fs_hz), n_fft)
    return fe.energy(w)


def pulse_template(pulse_spectrum: Callable[[np.ndarray], np.ndarray], fe: FrontEnd,
                   duration_s: float, lead: int = 16) -> np.ndarray:
    """The pulse as the front end passes it, sampled at ``fs``, origin at sample ``lead``
    (in baseband its complex envelope, carrier phase included).

    Length covers ``duration_s`` plus ``lead`` samples either side (the zero-phase
    filter spreads the pulse slightly both ways).
    """
    n = int(np.ceil(duration_s * fe.fs_hz)) + 2 * lead
    n_fft = 1 << int(np.ceil(np.log2(4 * n)))
    f = fe.grid(n_fft)
    spec = pulse_spectrum(f) * fe.response(f) * fe.fs_hz * np.exp(-2j * np.pi * f * lead / fe.fs_hz)
    return fe.to_time(spec, n_fft)[:n]


def passband_equivalent(x: np.ndarray, fs_hz: float, carrier_hz: float, up: int, taper: float = 0.08) -> np.ndarray:
    """The real passband signal at ``up * fs_hz`` that complex baseband samples ``x``
    stand for: ``2 Re{x_up(t) exp(j 2 pi f_c t)}``, ``x_up`` the band-limited
    (DFT zero-padding) interpolation of ``x``; ``t = 0`` at sample 0.

    The last ``taper`` of the record is tapered (raised cosine) and the record is
    zero-padded by a quarter before the DFT, so the cut at its end does not ring
    into its start.  Real ``x`` (already passband) is returned as it is.  Several
    records of one length go as the rows of ``x`` (each row to the last bit as alone).
    """
    if not np.iscomplexobj(x):
        return np.asarray(x, float)
    w, carrier = _reconstruction_tables(x.shape[-1], float(fs_hz), float(carrier_hz), int(up), float(taper))
    return (band_limited_upsample(x * w, up, scale=False) * carrier).real


def band_limited_upsample(x: np.ndarray, up: int, scale: bool = True) -> np.ndarray:
    """Band-limited (DFT zero-padding) interpolation of complex ``x`` by ``up``: ``up * n``
    samples.  The record is zero-padded by at least a quarter first so its end does not ring
    into its start (to a fast DFT length: 622 samples pad to 784 = 2^4 7^2, not 777 = 3 7 37,
    whose DFTs take 1.25 times as long).  ``scale=False`` leaves out the factor ``up`` (a
    caller that folds it into a table of its own).  Several records of one length go as the
    rows of ``x`` (each row to the last bit as alone: one DFT along the last axis)."""
    n = x.shape[-1]
    n_pad = sfft.next_fast_len(n + n // 4)
    spec = sfft.fft(x, n_pad, axis=-1)
    big = np.zeros(x.shape[:-1] + (n_pad * up,), complex)
    half = n_pad // 2
    big[..., :half] = spec[..., :half]
    big[..., -(n_pad - half):] = spec[..., half:]
    xu = sfft.ifft(big, axis=-1)[..., :n * up]
    return xu * up if scale else xu


@lru_cache(maxsize=64)
def _reconstruction_tables(n: int, fs_hz: float, carrier_hz: float, up: int, taper: float):
    """The end taper of :func:`passband_equivalent` and its ``2 up exp(j 2 pi f_c t)``."""
    m = max(int(taper * n), 1)
    w = np.ones(n)
    w[n - m:] = 0.5 + 0.5 * np.cos(np.pi * (np.arange(m) + 1) / m)
    t = np.arange(n * up) / (fs_hz * up)
    carrier = 2 * up * np.exp(2j * np.pi * carrier_hz * t)
    w.setflags(write=False)
    carrier.setflags(write=False)
    return w, carrier
