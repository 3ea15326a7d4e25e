"""Radio shadow of a human body on a link (the paper, sec. III.C and Fig. 4).

Two mechanisms, combined as in Kirchhoff's diffraction theory:

* **Through the body**: a stack dry skin / muscle / dry skin (Gabriel's Cole-Cole
  tissues, :mod:`common.propagation.materials`) along the chord of the link.  Muscle loses
  5-26 dB/cm over 3-10 GHz, so this path is almost fully absorbed.
* **Around the body**: the body is an absorbing screen, a rectangle
  perpendicular to the link.  In Fresnel-Kirchhoff theory the field behind a
  separable rectangle is ``E / E0 = K_x + K_y - K_x K_y`` where ``K = 1 - A`` is
  the field the edges of one axis diffract (``A`` the Fresnel integral over the
  screen's extent on that axis).  A body is not a thin screen: the wave
  creeps around its rounded side before it reaches the shadow.  Each edge's
  field is therefore multiplied by the creeping-wave decay
  ``exp(-alpha t)`` of the first mode on a soft cylinder of radius ``a``,
  ``alpha = (k a / 2)^(1/3) q1 sin(pi/3) / a`` with ``q1 = 2.338``
  (Keller/Fock), over the arc ``t = a (pi - acos(a/d1) - acos(a/d2))`` between
  the tangent points seen from the two antennas.  Both factors depend on
  ``f^(1/2)`` and ``f^(1/3)``: the shadow's attenuation and phase are not linear
  in frequency, the signature the paper measured.  The closer the antennas,
  the longer the arc and the deeper the shadow (about 20 dB at 1 m, 50 dB at
  0.35 m for a torso).

Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import fresnel

from common.propagation.materials import stack_transmissions

__all__ = ["BodyScreen", "fresnel_aperture", "creeping_decay", "creeping_decays", "body_transmission",
           "body_transmissions", "body_response", "body_responses",
           "POSTURES"]

C = 299_792_458.0

#: Body box per posture: (length along the body's heading, width across, height), metres.
POSTURES = {
    "standing": (0.28, 0.45, 1.75),
    "sitting": (0.60, 0.45, 1.00),
    "lying": (1.75, 0.45, 0.28),
}

SKIN_M = 0.002


def fresnel_aperture(nu1: np.ndarray, nu2: np.ndarray) -> np.ndarray:
    """``((1+j)/2) int_{nu1}^{nu2} exp(-j pi t^2 / 2) dt`` (one axis of a Kirchhoff aperture).

    Equals 1 for the whole line (``nu1 -> -inf``, ``nu2 -> +inf``).
    """
    s2, c2 = fresnel(nu2)
    s1, c1 = fresnel(nu1)
    return (1 + 1j) / 2 * ((c2 - c1) - 1j * (s2 - s1))


def _half_aperture(nu: np.ndarray, upper: bool) -> np.ndarray:
    """:func:`fresnel_aperture` from ``nu`` to +inf (``upper``) or from -inf to ``nu``, with the
    Fresnel integrals at infinity taken as their limits (+-1/2, what scipy returns there)."""
    s, c = fresnel(nu)
    if upper:
        return (1 + 1j) / 2 * ((0.5 - c) - 1j * (0.5 - s))
    return (1 + 1j) / 2 * ((c - -0.5) - 1j * (s - -0.5))


@dataclass(frozen=True)
class BodyScreen:
    """The body as a screen across a link.

    Attributes
    ----------
    d1_m, d2_m : float
        Distances from the transmitter and the receiver to the screen plane.
    x_lo_m, x_hi_m, y_lo_m, y_hi_m : float
        Screen edges in the plane, relative to the line of sight (the LOS
        crosses at 0, 0); the screen covers ``[x_lo, x_hi] x [y_lo, y_hi]``.
    chord_m : float
        Length of the line of sight inside the body (0 if it misses).
    radius_m : float
        Radius of curvature the creeping wave follows (half the body's depth
        along the link); 0 for a thin screen.
    sides_axis : {"x", "y"}
        The axis whose edges are the body's rounded sides; the other axis has
        its ends (head, feet).  An edge at infinity is absent (the floor).
    """

    d1_m: float
    d2_m: float
    x_lo_m: float
    x_hi_m: float
    y_lo_m: float
    y_hi_m: float
    chord_m: float
    radius_m: float = 0.0
    sides_axis: str = "x"


Q1_SOFT = 2.338          # first zero of Ai(-q): soft-cylinder creeping mode


def creeping_decay(f_hz: np.ndarray, radius_m: float, d1_m: float, d2_m: float,
                   shift_m: float = 0.0) -> np.ndarray:
    """Decay and extra phase ``exp(-(alpha + j beta) t)`` of a creeping wave around a rounded side.

    ``shift_m`` shortens (positive) or lengthens the arc when the line of sight
    passes off the body's centre, towards (or away from) this side.
    """
    if radius_m <= 0:
        return np.ones(np.shape(f_hz))
    f = np.asarray(f_hz, float)
    return creeping_decays(f.ravel(), [radius_m], [d1_m], [d2_m], [shift_m])[0].reshape(f.shape)


def creeping_decays(f_hz: np.ndarray, radius_m, d1_m, d2_m, shift_m) -> np.ndarray:
    """:func:`creeping_decay` of several rounded sides (radii > 0) on one grid ``f_hz`` (n_f,):
    shape (n_sides, n_f)."""
    a, d1, d2, shift = (np.asarray(v, float).reshape(-1, 1) for v in (radius_m, d1_m, d2_m, shift_m))
    arc = a * np.maximum(np.pi - np.arccos(np.minimum(a / d1, 1.0)) - np.arccos(np.minimum(a / d2, 1.0)), 0.0)
    arc = np.maximum(arc - shift, 0.0)
    k = 2 * np.pi * np.asarray(f_hz, float)[None, :] / C
    alpha = (k * a / 2) ** (1 / 3) * Q1_SOFT * np.sin(np.pi / 3) / a
    # the creeping wave also travels slower than light: phase of the same mode
    beta_extra = (k * a / 2) ** (1 / 3) * Q1_SOFT * np.cos(np.pi / 3) / a
    return np.exp(-(alpha + 1j * beta_extra) * arc)


def body_transmission(f_hz: np.ndarray, chord_m: float) -> np.ndarray:
    """Through-body transmission along a chord (skin, muscle, skin), relative to free space."""
    if chord_m <= 0:
        return np.zeros(np.shape(f_hz), complex)
    return body_transmissions(f_hz, [chord_m])[0]


def body_transmissions(f_hz: np.ndarray, chords_m) -> np.ndarray:
    """:func:`body_transmission` of several chords (each > 0) on one grid: (n_chords, n_f)."""
    muscle = np.maximum(np.asarray(chords_m, float) - 2 * SKIN_M, 0.0)
    return stack_transmissions(f_hz, ["skin_dry", "muscle", "skin_dry"],
                               [np.full(muscle.shape, SKIN_M), muscle, np.full(muscle.shape, SKIN_M)])


def body_response(f_hz: np.ndarray, screen: BodyScreen) -> np.ndarray:
    """Field behind the body relative to the unobstructed field, ``E / E0`` (one screen of
    :func:`body_responses`)."""
    return body_responses(f_hz, [screen])[0]


def body_responses(f_hz: np.ndarray, screens) -> np.ndarray:
    """Field behind each body relative to the unobstructed field, ``E / E0``, for several
    screens at once: shape (n_screens, n_f), each row independent of the others."""
    f = np.maximum(np.asarray(f_hz, float), 1e6)
    lam = C / f
    col = {name: np.array([getattr(sc, name) for sc in screens], float)[:, None]
           for name in ("d1_m", "d2_m", "x_lo_m", "x_hi_m", "y_lo_m", "y_hi_m", "chord_m", "radius_m")}
    d1, d2 = col["d1_m"], col["d2_m"]
    k = np.sqrt(2 * (d1 + d2) / (lam * d1 * d2))
    blocked = ((col["x_lo_m"] < 0) & (0 < col["x_hi_m"]) & (col["y_lo_m"] < 0) & (0 < col["y_hi_m"]))[:, 0]

    def edges(lo, hi, rounded):
        """Field diffracted by the two edges of one axis, per screen.

        ``rounded``: the edges are the body's rounded sides (creeping decay);
        otherwise they are its ends (head, feet), treated as knife edges with
        the exact two-leg spreading instead of the paraxial one.  An infinite edge is
        absent (the body rests on the floor).
        """
        out = np.zeros(k.shape, complex)
        with np.errstate(invalid="ignore"):
            centre = np.where(np.isfinite(lo + hi), (lo + hi) / 2, 0.0)[:, 0]
        for edge, sign in ((lo[:, 0], -1.0), (hi[:, 0], 1.0)):
            rows = np.flatnonzero(np.isfinite(edge))
            if not rows.size:
                continue
            kk = _half_aperture(edge[rows, None] * k[rows], sign > 0)
            # a blocked screen's rounded sides: the creeping decay; its ends: the two legs' spreading
            creep = np.flatnonzero(blocked[rows] & rounded[rows] & (col["radius_m"][rows, 0] > 0))
            if creep.size:
                r = rows[creep]
                kk[creep] = kk[creep] * creeping_decays(f, col["radius_m"][r], d1[r], d2[r], sign * centre[r])
            ends = np.flatnonzero(blocked[rows] & ~rounded[rows])
            if ends.size:
                r = rows[ends]
                legs = np.hypot(d1[r], edge[r, None]) + np.hypot(d2[r], edge[r, None])
                kk[ends] = kk[ends] * (d1[r] + d2[r]) / legs
            out[rows] = out[rows] + kk
        return out

    x_sides = np.array([sc.sides_axis == "x" for sc in screens])
    y_sides = np.array([sc.sides_axis == "y" for sc in screens])
    kx = edges(col["x_lo_m"], col["x_hi_m"], x_sides)
    ky = edges(col["y_lo_m"], col["y_hi_m"], y_sides)
    t = np.zeros(k.shape, complex)
    through = np.flatnonzero(col["chord_m"][:, 0] > 0)
    if through.size:
        t[through] = body_transmissions(f, col["chord_m"][through, 0])
    return kx + ky - kx * ky + (1 - kx) * (1 - ky) * t
