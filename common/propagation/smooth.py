"""Responses that are smooth in frequency (slabs, bodies, their echoes), evaluated on a
coarse grid and interpolated onto the synthesis grid.  Pure: numpy in, numpy out."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["smooth_response", "smooth_delayed", "steps_for"]


def steps_for(f: np.ndarray, echoes, step: int = 8, tol: float = 3e-3) -> np.ndarray:
    """Per echo ``(delay_s, amplitude)``, the coarse step (at most ``step``) that resolves it.
    The echo turns its phase by ``x = 2 pi delay step df`` between coarse bins; its ripple's
    peaks narrow as ``1 - amplitude`` (a Fabry-Perot layer's finesse), and the interpolation's
    error, measured over the ITU-R P.2040 materials at 0.5 mm - 1 m and 0-84 degrees, stays
    under ``0.1 amplitude (x / (1 - amplitude))^3``: kept under ``tol``."""
    delay, amp = (np.asarray(v, float).ravel() for v in echoes)
    if f.size < 2:
        return np.full(delay.shape, step, int)
    df = abs(float(f[1] - f[0]))
    a = np.clip(amp, 1e-300, 1 - 1e-9)
    x = (1 - a) * (10 * tol / a) ** (1 / 3)              # the largest phase step each allows
    allowed = np.floor(x / np.maximum(2 * np.pi * delay * df, 1e-300))
    return np.clip(allowed, 1, step).astype(int)


def smooth_response(fn, f: np.ndarray, lo_hz: float = 1.0e9, hi_hz: float = 16.0e9, step: int = 8):
    """``fn(f)`` of a response that is smooth in frequency (slabs, bodies), on a long
    uniform increasing grid: evaluated on every ``step``-th bin from ``lo_hz`` to past ``hi_hz``
    and interpolated (cubic Catmull-Rom) in magnitude and unwrapped phase; outside
    that band (where the front end has cut the signal by 20-50 dB) the edge values
    are held.  A short grid is evaluated directly.  ``fn`` may return several
    responses, shape (..., n_f)."""
    coarse = _coarse_bins(f, lo_hz, hi_hz, step)
    if coarse is None:
        return fn(f)
    idx, f_sub = coarse
    hs = fn(f_sub)
    if hs is None:
        return None
    n_sub = f_sub.size
    lead = hs.shape[:-1]
    hs = hs.reshape(-1, n_sub)
    m = len(hs)
    out = np.empty((m, f.size), complex)
    y = np.concatenate([np.abs(hs), np.unwrap(np.angle(hs), axis=-1)])      # (2 m, n_sub)
    val = _catmull_rom(y, step)[:, :idx.size]
    inner = out[:, idx[0]:idx[-1] + 1]                 # magnitude and phase, as mag * exp(1j phase)
    np.multiply(val[:m], np.cos(val[m:]), out=inner.real)
    np.multiply(val[:m], np.sin(val[m:]), out=inner.imag)
    out[:, :idx[0]] = out[:, idx[0]:idx[0] + 1]
    out[:, idx[-1] + 1:] = out[:, idx[-1]:idx[-1] + 1]
    return out.reshape(*lead, f.size)


def smooth_delayed(fn, tau_s, f: np.ndarray, lo_hz: float = 1.0e9, hi_hz: float = 16.0e9, step: int = 8):
    """``fn(f) exp(-j 2 pi f tau)`` of rows ``fn(f)`` (m, n_f) smooth in frequency, each delayed by
    its own ``tau_s`` (m,), on a long uniform increasing grid: ``fn`` evaluated on every
    ``step``-th bin as :func:`smooth_response` does, interpolated in its real and imaginary
    parts (cubic Catmull-Rom) and multiplied by its delay's phase ramp in one product per
    coarse interval (the ramp in factors: one per coarse interval, one per offset in it);
    outside ``[lo_hz, hi_hz]`` the edge amplitudes are held under the exact ramp.  A short
    grid is evaluated directly."""
    tau = np.asarray(tau_s, float).ravel()
    coarse = _coarse_bins(f, lo_hz, hi_hz, step)
    if coarse is None:
        return fn(f) * np.exp(-2j * np.pi * tau[:, None] * f)
    idx, f_sub = coarse
    a = fn(f_sub)
    m, n_sub = a.shape
    df = (f[-1] - f[0]) / (f.size - 1)
    i0, n_in = idx[0], idx.size
    win = _windows(a)
    # the ramp at each coarse interval's start by repeated products (1e-14 after 500 of them)
    outer = np.empty((m, n_sub - 1), complex)
    outer[:, 0] = np.exp(-2j * np.pi * tau * f[i0])
    outer[:, 1:] = np.exp(-2j * np.pi * tau * step * df)[:, None]
    np.cumprod(outer, axis=1, out=outer)
    inner = np.exp(-2j * np.pi * tau[:, None] * (df * np.arange(step)))
    weights = _catmull_rom_weights(step)[None] * inner[:, None, :]                        # (m, 4, step)
    vals = ((win * outer[:, :, None]) @ weights).reshape(m, (n_sub - 1) * step)
    out = np.empty((m, f.size), complex)
    take = min(n_in, vals.shape[1])
    out[:, i0:i0 + take] = vals[:, :take]
    if take < n_in:                        # the last in-band bin is the last coarse point
        out[:, i0 + take] = a[:, -1] * np.exp(-2j * np.pi * tau * f[i0 + take])
    if i0:
        out[:, :i0] = a[:, :1] * np.exp(-2j * np.pi * tau[:, None] * f[:i0])
    if i0 + n_in < f.size:
        out[:, i0 + n_in:] = a[:, -1:] * np.exp(-2j * np.pi * tau[:, None] * f[i0 + n_in:])
    return out


def _coarse_bins(f: np.ndarray, lo_hz: float, hi_hz: float, step: int):
    """The fine bins inside ``[lo_hz, hi_hz]`` and the coarse grid over them (every ``step``-th
    bin from the first, the last one possibly past the grid's end); None for a grid too short
    to interpolate."""
    if f.ndim != 1 or f.size < 64 * step:
        return None
    idx = np.flatnonzero((f >= lo_hz) & (f <= hi_hz))
    n_sub = -(-(idx[-1] - idx[0]) // step) + 1 if idx.size else 0
    if n_sub < 8:
        return None
    sub = idx[0] + step * np.arange(n_sub)
    # the last coarse point may lie past the grid's end (a baseband grid is all band):
    # the response is defined there too
    f_sub = f[idx[0]] + (f[1] - f[0]) * (sub - idx[0])
    inside = sub < f.size
    f_sub[inside] = f[sub[inside]]
    return idx, f_sub


def _catmull_rom(y: np.ndarray, step: int) -> np.ndarray:
    """Rows ``y`` (m, n_sub) on the coarse grid through ``step`` fine bins per coarse interval:
    (m, step (n_sub - 1) + 1).  Uniform Catmull-Rom: every coarse interval holds ``step`` fine
    bins at the same fractions t, so the spline is one small product with precomputed
    weights."""
    n_sub = y.shape[1]
    win = _windows(y)
    return np.concatenate([(win @ _catmull_rom_weights(step)).reshape(len(y), (n_sub - 1) * step), y[:, -1:]], axis=1)


def _windows(y: np.ndarray) -> np.ndarray:
    """The four coarse points around each coarse interval of rows ``y`` (m, n_sub), the ends
    repeated: a view (m, n_sub - 1, 4)."""
    ypad = np.concatenate([y[:, :1], y, y[:, -1:]], axis=1)
    return np.lib.stride_tricks.sliding_window_view(ypad, 4, axis=1)[:, :y.shape[1] - 1]


@lru_cache(maxsize=4)
def _catmull_rom_weights(step: int) -> np.ndarray:
    """(4, step) weights of p0..p3 at t = 0, 1/step, ..., (step - 1)/step."""
    t = np.arange(step) / step
    return 0.5 * np.array([-t + 2 * t ** 2 - t ** 3, 2 - 5 * t ** 2 + 3 * t ** 3,
                           t + 4 * t ** 2 - 3 * t ** 3, -t ** 2 + t ** 3])
