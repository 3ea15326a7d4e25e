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
from common.propagation.smooth import smooth_delayed, smooth_response

__all__ = ["BodyScreen", "fresnel_aperture", "creeping_decay", "creeping_decays", "body_transmission",
           "body_transmissions", "body_response", "body_responses", "body_responses_smoothed",
           "THROUGH_NEGLIGIBLE",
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
    f = np.asarray(f_hz, float)
    edges = _Edges(screens)
    waves = edges.rows(f) * np.exp(-2j * np.pi * edges.tau[:, :, None] * np.maximum(f, 1e6))
    return edges.assemble(waves, edges.through_rows(f))


def body_responses_smoothed(f_hz: np.ndarray, screens, step: int) -> np.ndarray:
    """:func:`body_responses` on a long uniform grid from every ``step``-th bin: what varies
    slowly with frequency is evaluated there and interpolated, each edge's diffracted wave
    with its delay taken out and put back exactly on the grid
    (:func:`common.propagation.smooth.smooth_delayed`), the wave through the body in
    magnitude and phase (:func:`common.propagation.smooth.smooth_response`; a short chord's
    is 1-2 ns late).  The wave over a standing body's head reaches the shadow 5-10 ns after
    the direct path, so its phase turns by radians between coarse bins: the response itself,
    that wave summed with the sides', cannot be interpolated there."""
    f = np.asarray(f_hz, float)
    edges = _Edges(screens)
    waves = smooth_delayed(lambda g: edges.rows(np.asarray(g, float)).reshape(4 * edges.n, -1),
                           edges.tau.ravel(), f, step=step).reshape(edges.n, 4, f.size)
    edges.prune_through(float(f.min()) if f.size else 0.0)
    through = (smooth_response(lambda g: edges.through_rows(np.asarray(g, float)), f, step=step)
               if edges.through.size else np.zeros((0, f.size), complex))
    return edges.assemble(waves, through)


#: a wave through the body weaker than this at the grid's lowest frequency, where muscle
#: absorbs least, is left out of :func:`body_responses_smoothed`: 140 dB under the
#: unobstructed field (a chord over about 0.4 m at 1.85 GHz); on 1.85-11.85 and 3.1-10.6 GHz
#: grids the wave's largest value is at most 1.6 times its value at the lowest frequency
#: (the test of this rule)
THROUGH_NEGLIGIBLE = 1e-7


#: the four edges of a screen: (edge, its axis' other edge, the aperture runs from the edge
#: to +inf)
_EDGES = (("x_lo_m", "x_hi_m", False), ("x_hi_m", "x_lo_m", True),
          ("y_lo_m", "y_hi_m", False), ("y_hi_m", "y_lo_m", True))


class _Edges:
    """A set of screens as a geometric-optics field per axis and a diffracted wave per edge.

    The half aperture of an edge at ``nu`` is ``GO + s G(|nu|) exp(-j pi nu^2 / 2)``: ``GO``
    is 1 where the half line from the edge outwards holds the line of sight (else 0),
    ``s = -1`` there (the whole line is 1), and ``G(v) = H(v) exp(j pi v^2 / 2)``, with
    ``H(v)`` the aperture from ``v >= 0`` to infinity, falls as ``1 / (pi v)`` without
    turning.  ``pi nu^2 / 2 = 2 pi f tau`` with ``tau = e^2 (d1 + d2) / (2 c d1 d2)``: the
    edge's diffracted wave is ``tau`` late on the direct path (paraxially).  An edge at
    infinity (the floor under a body) has no wave: its row is 0, its delay 0."""

    def __init__(self, screens):
        self.col = {name: np.array([getattr(sc, name) for sc in screens], float)[:, None]
                    for name in ("d1_m", "d2_m", "x_lo_m", "x_hi_m", "y_lo_m", "y_hi_m", "chord_m", "radius_m")}
        self.n = len(screens)
        self.rounded = {"x": np.array([sc.sides_axis == "x" for sc in screens]),
                        "y": np.array([sc.sides_axis == "y" for sc in screens])}
        col = self.col
        d1, d2 = col["d1_m"][:, 0], col["d2_m"][:, 0]
        self.go = np.zeros((self.n, 2))
        self.tau = np.zeros((self.n, 4))
        self.finite = []
        for j, (name, _, upper) in enumerate(_EDGES):
            e = col[name][:, 0]
            rows = np.flatnonzero(np.isfinite(e))
            self.finite.append(rows)
            self.tau[rows, j] = e[rows] ** 2 * (d1[rows] + d2[rows]) / (2 * C * d1[rows] * d2[rows])
            self.go[rows, j // 2] += (e[rows] < 0) if upper else (e[rows] > 0)
        self.through = np.flatnonzero(col["chord_m"][:, 0] > 0)

    def rows(self, f: np.ndarray) -> np.ndarray:
        """Each edge's diffracted wave with its delay taken out: (n, 4, n_f), smooth in
        frequency."""
        fc = np.maximum(f, 1e6)
        col = self.col
        d1, d2 = col["d1_m"], col["d2_m"]
        k = np.sqrt(2 * (d1 + d2) / ((C / fc) * d1 * d2))
        blocked = ((col["x_lo_m"] < 0) & (0 < col["x_hi_m"]) & (col["y_lo_m"] < 0) & (0 < col["y_hi_m"]))[:, 0]
        out = np.zeros((self.n, 4, f.size), complex)
        for j, ((name, other, upper), rows) in enumerate(zip(_EDGES, self.finite)):
            if not rows.size:
                continue
            edge = col[name][:, 0]
            u = (edge[rows, None] if upper else -edge[rows, None]) * k[rows]      # this edge's term is H(u)
            v = np.abs(u)
            g = _half_aperture(v, True) * np.exp(0.5j * np.pi * v ** 2)
            g[u[:, 0] < 0] *= -1.0
            # a blocked screen (both edges of each axis on their shadow side: no geometric-optics
            # term) multiplies its rounded sides' waves by the creeping decay and its ends' by
            # the two legs' exact spreading instead of the paraxial one
            sides = self.rounded[name[0]]
            creep = np.flatnonzero(blocked[rows] & sides[rows] & (col["radius_m"][rows, 0] > 0))
            if creep.size:
                r = rows[creep]
                with np.errstate(invalid="ignore"):
                    both = col[name][r, 0] + col[other][r, 0]
                centre = np.where(np.isfinite(both), both / 2, 0.0)
                g[creep] *= creeping_decays(fc, col["radius_m"][r], d1[r], d2[r], (1.0 if upper else -1.0) * centre)
            ends = np.flatnonzero(blocked[rows] & ~sides[rows])
            if ends.size:
                r = rows[ends]
                legs = np.hypot(d1[r], edge[r, None]) + np.hypot(d2[r], edge[r, None])
                g[ends] *= (d1[r] + d2[r]) / legs
            out[rows, j] = g
        return out

    def through_rows(self, f: np.ndarray) -> np.ndarray:
        """The wave through the body of each screen in :attr:`through`: (n_chords, n_f)."""
        if not self.through.size:
            return np.zeros((0, f.size), complex)
        return body_transmissions(np.maximum(f, 1e6), self.col["chord_m"][self.through, 0])

    def prune_through(self, lowest_hz: float) -> None:
        """Leave out of :attr:`through` the chords whose wave is under :data:`THROUGH_NEGLIGIBLE`
        at ``lowest_hz``."""
        if self.through.size:
            t = self.through_rows(np.array([lowest_hz]))[:, 0]
            self.through = self.through[np.abs(t) >= THROUGH_NEGLIGIBLE]

    def assemble(self, waves: np.ndarray, through: np.ndarray) -> np.ndarray:
        """``K_x + K_y - K_x K_y + (1 - K_x)(1 - K_y) t`` per screen from the edges' waves with
        their delays (n, 4, n_f) and the waves through the bodies of :attr:`through`."""
        kx = waves[:, 0] + waves[:, 1]
        kx += self.go[:, :1]
        ky = waves[:, 2] + waves[:, 3]
        ky += self.go[:, 1:]
        out = kx + ky
        out -= kx * ky
        if self.through.size:
            th = self.through
            out[th] += (1 - kx[th]) * (1 - ky[th]) * through
        return out
