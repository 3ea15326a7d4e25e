"""The radio's timing from the site: symbol period, capture window, acquisition grid.

A receiver averages its training symbols modulo the symbol period ``Ts`` and
opens each anchor's capture at that anchor's transmit time (plus its clock
estimate, minus a guard).  A link of length ``d`` then lands at
``guard + d / c`` in the symbol; everything it brings (its direct path, the
reflections and diffuse multipath that follow) must fit before the symbol
wraps, or the wrapped tail lands in front of the next symbol's leading edge and
the link reads early by a whole period (``c Ts``: 18 m at 60 ns).  So

    Ts >= guard + d_max / c + tail,

with ``d_max`` the longest anchor-robot link along any robot's path and
``tail`` the time after a direct path within which its multipath could still
trip the leading-edge detector (its threshold is 0.35 of the peak, -9 dB): the
specular reflections of the site's room within ``specular_floor_db`` (12 dB:
3 dB under that threshold; their amplitude is deterministic) and the mean
power-delay profile of its IEEE 802.15.4a diffuse model, gathered over one
pulse, within ``diffuse_floor_db`` (20 dB: a Nakagami ray fades up by 10 dB
about once in a hundred).  :func:`site_timing` derives it; a scenario's
``symbol_period_s = "auto"`` takes the smallest period on a 10 ns grid that
holds it, and an explicit period below it is refused.

Acquisition (no clock estimate yet, or after missed epochs) moves the capture
by steps until a consistent fix appears.  The arrivals of one epoch occupy the
guard, the spread of its links (longest minus shortest) and the tail; the rest,
``free = Ts - guard - spread / c - tail``, is where the capture's start may fall
(a shift by whole symbols is common to all links and goes into the clock
bias), so a grid of steps no coarser than ``free`` (and no coarser than half a
symbol) is sure to put one trial there:
:attr:`SiteTiming.acquisition_step_symbols`, with enough steps each way to
cover a whole period (:attr:`SiteTiming.acquisition_steps`).

Pure: numpy in, numbers out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.propagation.channel import C_M_S, CM, Room, image_paths

__all__ = ["SiteTiming", "site_timing", "diffuse_tail_s", "latest_reflection_s", "auto_period_s"]

#: Grid of the automatic symbol period (s): round numbers a user recognises.
PERIOD_GRID_S = 10e-9


@dataclass(frozen=True)
class SiteTiming:
    """What the site asks of the radio's timing (seconds unless said)."""

    longest_link_m: float
    #: largest difference between one point's longest and shortest link (m)
    spread_m: float
    guard_s: float
    tail_s: float
    diffuse_tail_s: float
    #: latest strong reflection's arrival after the longest link's direct path (may be < 0)
    reflection_tail_s: float
    min_symbol_period_s: float
    symbol_period_s: float

    @property
    def max_link_m(self) -> float:
        """The longest anchor-robot link the symbol period holds (m)."""
        return C_M_S * (self.symbol_period_s - self.guard_s - self.tail_s)

    @property
    def free_s(self) -> float:
        """The part of a symbol where the capture's start may fall with every link of an
        epoch in the same symbol: what acquisition must land in."""
        return self.symbol_period_s - self.guard_s - self.spread_m / C_M_S - self.tail_s

    @property
    def acquisition_step_symbols(self) -> float:
        """Acquisition step (fraction of a symbol): at most half a symbol and at most ``free_s``."""
        return float(min(0.5, max(self.free_s, 0.0) / self.symbol_period_s))

    @property
    def acquisition_steps(self) -> int:
        """Steps each way so that the trials cover a whole symbol period."""
        step = self.acquisition_step_symbols
        return int(np.ceil(0.5 / step - 1e-9)) if step > 0 else 0

    def describe(self) -> str:
        return (f"symbol period {self.symbol_period_s * 1e9:.0f} ns (needs {self.min_symbol_period_s * 1e9:.1f}: "
                f"guard {self.guard_s * 1e9:.0f} ns + longest link {self.longest_link_m:.1f} m "
                f"({self.longest_link_m / C_M_S * 1e9:.1f} ns) + multipath tail {self.tail_s * 1e9:.1f} ns); "
                f"acquisition steps of {self.acquisition_step_symbols:.3g} symbol, {self.acquisition_steps} each way")


def diffuse_tail_s(cm: CM | None, diffuse_to_direct_db: float, pulse_duration_s: float,
                   floor_db: float = 20.0, horizon_s: float = 400e-9) -> float:
    """Time after the direct path until the mean diffuse power, gathered over one
    pulse duration, falls ``floor_db`` below the direct path's energy (0 without a model).

    The mean power-delay profile of the 802.15.4a model: clusters arrive at rate
    ``Lambda`` (the first at 0) with mean power ``exp(-T / Gamma)``, rays within a
    cluster decay as ``exp(-tau / gamma)``; its integral is scaled to the diffuse
    energy ``diffuse_to_direct_db`` relative to the direct path.
    """
    if cm is None:
        return 0.0
    t = np.arange(0.0, horizon_s, 0.05e-9)
    dt = t[1] - t[0]
    first = np.exp(-t / cm.ray_decay_s)
    # later clusters: rate Lambda, each exp(-T / Gamma) exp(-(t - T) / gamma)
    later = cm.cluster_rate * dt * np.convolve(np.exp(-t / cm.cluster_decay_s), first)[: t.size]
    pdp = first + later
    pdp *= 10 ** (diffuse_to_direct_db / 10) / (pdp.sum() * dt)        # energy re the direct path's
    gathered = pdp * pulse_duration_s
    below = np.flatnonzero(gathered < 10 ** (-floor_db / 10))
    return float(t[below[0]]) if below.size else float(horizon_s)


def latest_reflection_s(anchors_m: np.ndarray, points_m: np.ndarray, room: Room | None,
                        floor_db: float = 12.0, path_loss_exponent: float = 2.0) -> float:
    """Latest arrival (s after transmission) of a room reflection within ``floor_db`` of its
    link's direct path, over every anchor and point (0 without a room)."""
    if room is None:
        return 0.0
    worst = 0.0
    for a in np.asarray(anchors_m, float):
        for p in np.asarray(points_m, float):
            d = float(np.linalg.norm(a - p))
            if d <= 0:
                continue
            direct = d ** (-path_loss_exponent / 2)
            for path in image_paths(a, p, room, 1, path_loss_exponent):
                if abs(path.gain) >= direct * 10 ** (-floor_db / 20):
                    worst = max(worst, path.delay_s)
    return worst


def auto_period_s(min_period_s: float, fs_hz: float, grid_s: float = PERIOD_GRID_S) -> float:
    """The smallest multiple of ``grid_s`` at or above ``min_period_s`` (whole samples at ``fs_hz``)."""
    ts = max(1, int(np.ceil(min_period_s / grid_s - 1e-9))) * grid_s
    n = round(ts * fs_hz)
    return n / fs_hz


def site_timing(anchors_m: np.ndarray, points_m: np.ndarray, room: Room | None, cm: CM | None,
                diffuse_to_direct_db: float, guard_s: float, pulse_duration_s: float, fs_hz: float,
                symbol_period_s: float | None = None, specular_floor_db: float = 12.0,
                diffuse_floor_db: float = 20.0) -> SiteTiming:
    """The timing a site needs.

    Parameters
    ----------
    anchors_m : ndarray, shape (n, 3)
        Anchor positions (site ENU).
    points_m : ndarray, shape (m, 3)
        Where the robots' antennas go (their paths, sampled finely enough that the
        longest link is found to a few centimetres).
    room, cm, diffuse_to_direct_db : the site's channel
    guard_s : the capture's guard before the predicted first arrival
    pulse_duration_s : length of the anchors' pulses
    fs_hz : sampling rate (the period is a whole number of samples)
    symbol_period_s : the period in use, or None for the automatic one
    """
    a = np.asarray(anchors_m, float).reshape(-1, 3)
    p = np.asarray(points_m, float).reshape(-1, 3)
    if a.size == 0 or p.size == 0:
        raise ValueError("site timing needs at least one anchor and one robot position")
    dist = np.linalg.norm(a[:, None, :] - p[None, :, :], axis=2)          # (anchors, points)
    d_max = float(dist.max())
    spread = float(np.max(dist.max(axis=0) - dist.min(axis=0)))
    t_diff = diffuse_tail_s(cm, diffuse_to_direct_db, pulse_duration_s, diffuse_floor_db)
    t_refl = latest_reflection_s(a, p[:: max(1, len(p) // 60)], room, specular_floor_db) - d_max / C_M_S
    tail = max(t_diff, t_refl)
    need = guard_s + d_max / C_M_S + tail
    ts = auto_period_s(need, fs_hz) if symbol_period_s is None else float(symbol_period_s)
    return SiteTiming(d_max, spread, guard_s, tail, t_diff, t_refl, need, ts)
