"""Building materials and human tissue as lossy dielectrics, and slab transmission.

* ITU-R P.2040-1 building materials: ``eps_r' = a f^b`` and ``sigma = c f^d``
  (f in GHz, sigma in S/m); coefficients in :data:`ITU_P2040` ([P.2040], docs/references.md).
* Human tissue, Gabriel et al. (1996) four-pole Cole-Cole model:
  ``eps(w) = eps_inf + sum_n d_eps_n / (1 + (j w tau_n)^(1 - alpha_n)) + sigma_i / (j w eps0)``.
* Slab transmission with the interface reflections and the multiple internal
  reflections of a Fabry-Perot layer: one slab at any incidence and
  polarization (ITU-R P.2040-1 sec. 2.2: Fresnel coefficients and Snell's law,
  the wave refracts towards the slab's normal), or a stack of layers at normal
  incidence (transfer matrices; the body's skin / muscle / skin).

Transfer functions are **relative to free space** over the same thickness: a
layer of air gives exactly 1.  The time convention is ``exp(+j w t)``, so a
delay ``tau`` is ``exp(-j w tau)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["EPS0", "ITU_P2040", "TISSUES", "permittivity", "cole_cole", "Layer",
           "layered_response", "stack_transmission", "stack_transmissions", "slab_transmission", "slab_transmissions",
           "slab_reflection", "slab_reflections_of", "slab_echoes"]

EPS0 = 8.8541878128e-12
C = 299_792_458.0

#: ITU-R P.2040-1 Table 3 coefficients (a, b, c, d) per material.  The table
#: gives each a measured band (1-100 GHz for most; brick and plywood to 40 GHz,
#: floorboard from 50 GHz, the three grounds 1-10 GHz); below and above it the
#: formula is extrapolated, as the Recommendation's models are used in practice.
ITU_P2040 = {
    "concrete": (5.24, 0.0, 0.0462, 0.7822),
    "brick": (3.91, 0.0, 0.0238, 0.16),
    "wood": (1.99, 0.0, 0.0047, 1.0718),
    "plasterboard": (2.73, 0.0, 0.0085, 0.9395),
    "glass": (6.31, 0.0, 0.0036, 1.3394),
    "ceiling_board": (1.48, 0.0, 0.0011, 1.0750),
    "chipboard": (2.58, 0.0, 0.0217, 0.7800),
    "plywood": (2.71, 0.0, 0.33, 0.0),
    "marble": (7.074, 0.0, 0.0055, 0.9262),
    "floorboard": (3.66, 0.0, 0.0044, 1.3515),
    "metal": (1.0, 0.0, 1e7, 0.0),
    "very_dry_ground": (3.0, 0.0, 0.00015, 2.52),
    "medium_dry_ground": (15.0, -0.1, 0.035, 1.63),
    "wet_ground": (30.0, -0.4, 0.15, 1.30),
}

#: Gabriel (1996) Cole-Cole parameters: eps_inf, sigma_ionic (S/m), poles (d_eps, tau_s, alpha).
TISSUES = {
    "muscle": (4.0, 0.20, ((50.0, 7.23e-12, 0.1), (7000.0, 353.68e-9, 0.1),
                           (1.2e6, 318.31e-6, 0.1), (2.5e7, 2.274e-3, 0.0))),
    "skin_dry": (4.0, 0.0002, ((32.0, 7.23e-12, 0.0), (1100.0, 32.48e-9, 0.2))),
}


def itu_permittivity(material: str, f_hz: np.ndarray) -> np.ndarray:
    """Complex relative permittivity ``eps' - j sigma / (w eps0)`` of an ITU-R P.2040 material."""
    try:
        a, b, c, d = ITU_P2040[material]
    except KeyError:
        raise ValueError(f"unknown material {material!r}; choose one of {sorted(ITU_P2040)}") from None
    f = np.asarray(f_hz, float)
    fg = np.maximum(f, 1e3) / 1e9
    sigma = c * fg ** d
    return a * fg ** b - 1j * sigma / (2 * np.pi * np.maximum(f, 1e3) * EPS0)


def cole_cole(tissue: str, f_hz: np.ndarray) -> np.ndarray:
    """Complex relative permittivity of a tissue (Gabriel 1996 Cole-Cole).

    The last few grids asked for are remembered (a body's shadow asks for skin and
    muscle on the same grid for every path that meets it); results are read-only."""
    if tissue not in TISSUES:
        raise ValueError(f"unknown tissue {tissue!r}; choose one of {sorted(TISSUES)}")
    f = np.ascontiguousarray(f_hz, float)
    return _cole_cole(tissue, f.shape, f.tobytes())


@lru_cache(maxsize=8)
def _cole_cole(tissue: str, shape: tuple, raw: bytes) -> np.ndarray:
    eps_inf, sigma_i, poles = TISSUES[tissue]
    w = 2 * np.pi * np.maximum(np.frombuffer(raw).reshape(shape), 1e3)
    eps = np.full(w.shape, eps_inf, complex)
    for d_eps, tau, alpha in poles:
        eps += d_eps / (1 + (1j * w * tau) ** (1 - alpha))
    eps += sigma_i / (1j * w * EPS0)
    eps.setflags(write=False)
    return eps


def permittivity(material: str, f_hz: np.ndarray) -> np.ndarray:
    """Permittivity of a building material (ITU-R P.2040) or a tissue (Cole-Cole), by name."""
    if material in TISSUES:
        return cole_cole(material, f_hz)
    return itu_permittivity(material, f_hz)


@dataclass(frozen=True)
class Layer:
    """One layer of a stack: material name and thickness (m)."""

    material: str
    thickness_m: float


def layered_response(f_hz: np.ndarray, layers, cos_incidence: float = 1.0,
                     te_weight: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Transmission and reflection of a stack of layers in air, at any incidence.

    Numerically safe everywhere (any material of :data:`ITU_P2040` or
    :data:`TISSUES`, any thickness, incidence up to grazing): the stack is solved
    by the recursion of the reflection coefficient from the back (Rouard's
    method, the multilayer form of ITU-R P.2040-1 sec. 2.2.2), which only ever
    multiplies by the *decaying* wave ``exp(-j q)`` (``Im q <= 0`` in a passive
    layer), never by ``cos q`` / ``sin q`` of a large complex ``q`` as the
    transfer-matrix form does (that one overflows for a metre of tissue or a
    metal sheet; this one underflows harmlessly to 0).

    With ``s = sin(theta)``, layer ``j`` has ``zeta_j = sqrt(eps_j - s^2)`` (the
    normal component of its wave number in units of ``k0``; air: ``cos theta``),
    ``q_j = k0 d_j zeta_j``, and the tangential-field admittance ``Y = zeta``
    (TE) or ``eps / zeta`` (TM), so that an interface reflects
    ``r = (Y_prev - Y_next) / (Y_prev + Y_next)`` and transmits ``1 + r``.  From
    the back, ``G <- (r_j + G e^{-2jq_j}) / (1 + r_j G e^{-2jq_j})`` and the
    forward wave is multiplied by ``(1 + r_j) e^{-jq_j} / (1 + r_j G e^{-2jq_j})``.

    Parameters
    ----------
    f_hz : ndarray, shape (n_f,)
    layers : sequence of :class:`Layer` (front to back)
    cos_incidence : float
        Cosine of the angle between the ray and the normal, in (0, 1].
    te_weight : float
        Share of the field that is TE (the rest is TM), in [0, 1].

    Returns
    -------
    (T, R) : ndarray, complex, shape (n_f,) each
        ``T`` relative to free space along the same ray (a layer of air gives 1;
        the ray outside would have travelled ``sum d_j cos(theta)`` along the
        normal in the same time); ``R`` referred to the front face.  Passive:
        ``|T|^2 + |R|^2 <= 1``.
    """
    t, r = _layered_rows(f_hz, [lay.material for lay in layers], [[lay.thickness_m] for lay in layers],
                         cos_incidence, te_weight)
    return t[0], r[0]


def _layered_rows(f_hz: np.ndarray, materials, thicknesses, cos_incidence: float = 1.0,
                  te_weight: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`layered_response` of ``m`` stacks of the same materials, layer ``j`` of stack ``i``
    ``thicknesses[j][i]`` thick: (T, R), shape (m, *f.shape) each."""
    if not 0.0 < cos_incidence <= 1.0:
        raise ValueError("cos_incidence must be in (0, 1]")
    if not 0.0 <= te_weight <= 1.0:
        raise ValueError("te_weight must be in [0, 1]")
    f = np.asarray(f_hz, float)
    k0 = 2 * np.pi * f / C
    c = float(cos_incidence)
    eps_l, zeta_l, d_l = [], [], []
    m = 1
    for material, d in zip(materials, thicknesses):
        d = np.asarray(d, float).reshape(-1)
        if not np.all(d >= 0):
            raise ValueError("layer thickness must be >= 0")
        eps = permittivity(material, f)
        eps_l.append(eps)
        zeta_l.append(_normal_wavenumber(eps, c))
        d_l.append(d.reshape(d.shape + (1,) * f.ndim))         # a column per stack
        m = max(m, d.size)
    shape = (m,) + f.shape
    ref = np.exp(1j * k0 * sum(d_l) * c)
    t_out = np.zeros(shape, complex)
    r_out = np.zeros(shape, complex)
    with np.errstate(under="ignore"):
        halves = [np.exp(-1j * k0 * d * z) for d, z in zip(d_l, zeta_l)]     # decaying: |.| <= 1
        for weight, te in ((te_weight, True), (1.0 - te_weight, False)):
            if weight <= 0:
                continue
            y_air = np.full(f.shape, c if te else 1.0 / c, complex)
            ys = [y_air] + [z if te else e / z for e, z in zip(eps_l, zeta_l)] + [y_air]
            r = [(ys[j - 1] - ys[j]) / (ys[j - 1] + ys[j]) for j in range(1, len(ys))]
            g = r[-1]
            t = 1 + r[-1]
            for j in range(len(halves) - 1, -1, -1):
                gp = g * halves[j] * halves[j]
                den = 1 + r[j] * gp
                t = t * (1 + r[j]) * halves[j] / den
                g = (r[j] + gp) / den
            t_out += weight * t
            r_out += weight * g
    return t_out * ref, r_out


def stack_transmission(f_hz: np.ndarray, layers: list[Layer] | tuple[Layer, ...],
                       multiple_reflections: bool = True) -> np.ndarray:
    """Transmission through a stack of layers in air at normal incidence, relative to free space.

    ``multiple_reflections=True``: the exact solution (interfaces and internal
    reflections, :func:`layered_response`).  ``False``: single pass, no
    interface loss (each layer contributes only ``exp(-j (n - 1) k0 t)``).
    """
    f = np.asarray(f_hz, float)
    if multiple_reflections:
        return layered_response(f, layers)[0]
    k0 = 2 * np.pi * f / C
    h = np.ones(f.shape, complex)
    for lay in layers:
        if not lay.thickness_m >= 0:
            raise ValueError("layer thickness must be >= 0")
        n = np.sqrt(permittivity(lay.material, f))
        n = np.where(n.imag > 0, np.conj(n), n)
        with np.errstate(under="ignore"):
            h = h * np.exp(-1j * (n - 1) * k0 * lay.thickness_m)
    return h


def stack_transmissions(f_hz: np.ndarray, materials, thicknesses) -> np.ndarray:
    """:func:`stack_transmission` (internal reflections included) of several stacks of the same
    materials at normal incidence: layer ``j`` of stack ``i`` is ``thicknesses[j][i]`` thick;
    shape (n_stacks, n_f), each row the one-stack transmission."""
    return _layered_rows(f_hz, materials, thicknesses)[0]


def slab_transmission(f_hz: np.ndarray, material: str, thickness_m: float,
                      multiple_reflections: bool = True, cos_incidence: float = 1.0,
                      te_weight: float = 1.0) -> np.ndarray:
    """Transmission of one slab in air, relative to free space along the same ray.

    ITU-R P.2040-1 sec. 2.2 (also Born & Wolf 1.6): with ``s = sin(theta)`` and
    ``zeta = sqrt(eps - s^2)`` (the normal component of the refracted wave number,
    in units of ``k0``), the interface coefficient is
    ``(cos - zeta) / (cos + zeta)`` for TE (E perpendicular to the plane of
    incidence) and ``(eps cos - zeta) / (eps cos + zeta)`` for TM, and the slab's
    ``T = (1 - G^2) e^{-jq} / (1 - G^2 e^{-2jq})`` with ``q = k0 d zeta``
    (:func:`layered_response` with one layer).  The ray outside the slab would
    have travelled ``d cos(theta)`` along the normal in the same time, so the
    result is ``T exp(+j k0 d cos(theta))``: a lossless slab delays by
    ``d (zeta - cos(theta)) / c``, not by ``(n - 1)`` times the slanted chord
    (the wave bends towards the normal inside; a 25 cm brick wall met at
    60 degrees delays by 0.32 m of air, not 0.49 m).

    Parameters
    ----------
    cos_incidence : float
        Cosine of the angle between the ray and the slab's normal (1: normal incidence).
    te_weight : float
        Share of the field that is TE (``(e . s)^2`` for a field ``e`` and the unit
        normal ``s`` of the plane of incidence); the rest is TM.  A vertical
        antenna's field through a vertical wall on a level link is all TE.
    multiple_reflections : bool
        ``False``: one pass, no interface loss, only ``exp(-j k0 d (zeta - cos))``.
    """
    if not thickness_m >= 0:
        raise ValueError("slab thickness must be >= 0")
    if multiple_reflections:
        return layered_response(f_hz, [Layer(material, thickness_m)], cos_incidence, te_weight)[0]
    if not 0.0 < cos_incidence <= 1.0:
        raise ValueError("cos_incidence must be in (0, 1]")
    f = np.asarray(f_hz, float)
    k0d = 2 * np.pi * f / C * thickness_m
    c = cos_incidence
    zeta = np.sqrt(permittivity(material, f) - (1.0 - c * c))
    with np.errstate(under="ignore"):
        return np.exp(-1j * k0d * (zeta - c))


def slab_transmissions(f_hz: np.ndarray, material, thickness_m, cos_incidence: np.ndarray,
                       te_weight: np.ndarray) -> np.ndarray:
    """:func:`slab_transmission` (multiple reflections) of several rays at once: row ``i``
    through ``material[i]`` of ``thickness_m[i]`` at ``cos_incidence[i]``, ``te_weight[i]``
    (a single material or thickness stands for every row); shape (k, n_f), each row equal to
    the one-ray call to the last bit (the same operations, broadcast)."""
    return _slabs(f_hz, material, thickness_m, cos_incidence, te_weight, reflect=False)


def slab_echoes(material, thickness_m, cos_incidence, band_hz=(3.1e9, 6.85e9, 10.6e9)) -> tuple[np.ndarray, np.ndarray]:
    """Per row, a slab's internal echo: its round-trip delay (s), ``2 d Re(zeta) / c``, and its
    largest amplitude over ``band_hz`` (``|r|^2`` times the round trip's loss, TE): how finely
    and how deeply its transmission and reflection ripple in frequency (period ``1 / delay``).
    Rows as :func:`slab_transmissions`."""
    c = np.asarray(cos_incidence, float).reshape(-1, 1)
    d = np.broadcast_to(np.asarray(thickness_m, float).reshape(-1, 1), c.shape)
    f = np.asarray(band_hz, float)
    eps = _rows_permittivity(material, len(c), f)                             # (rows, bands)
    z = _normal_wavenumber(eps, c)
    r = (c - z) / (c + z)
    with np.errstate(under="ignore"):
        amp = np.abs(r) ** 2 * np.exp(4 * np.pi * f / C * d * z.imag)
    return 2 * d[:, 0] * z.real.max(axis=1) / C, amp.max(axis=1)


def _rows_permittivity(material, k: int, f: np.ndarray) -> np.ndarray:
    """Permittivity per row on ``f``: (1, n_f) for one material, else (k, n_f), each material
    evaluated once."""
    if isinstance(material, str):
        return permittivity(material, f)[None, :]
    names = sorted(set(material))
    if len(names) == 1:
        return permittivity(names[0], f)[None, :]
    return np.stack([permittivity(m, f) for m in names])[[names.index(m) for m in material]]


def _normal_wavenumber(eps: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``zeta = sqrt(eps - sin^2)`` of the refracted wave (units of ``k0``), the root that
    travels on and decays (``Im <= 0`` with ``exp(+jwt)``)."""
    z = np.sqrt(eps - (1.0 - c * c))
    return np.where(z.imag > 0, -z, z)


def slab_reflections_of(f_hz: np.ndarray, material, thickness_m, cos_incidence: np.ndarray,
                        te_weight: np.ndarray) -> np.ndarray:
    """:func:`slab_reflection` of several rays at once (rows as :func:`slab_transmissions`),
    each row equal to the one-ray call to the last bit."""
    return _slabs(f_hz, material, thickness_m, cos_incidence, te_weight, reflect=True)


def _slabs(f_hz, material, thickness_m, cos_incidence, te_weight, reflect: bool) -> np.ndarray:
    """One layer's transmission (or reflection), row by row, as :func:`layered_response`."""
    c = np.asarray(cos_incidence, float).reshape(-1, 1)
    w_te = np.asarray(te_weight, float).reshape(-1, 1)
    k = len(c)
    d = np.asarray(thickness_m, float).reshape(-1, 1)
    if (not isinstance(material, str) and len(material) != k) or len(w_te) != k or len(d) not in (1, k):
        raise ValueError("one material, thickness, incidence and TE share per row")
    if not np.all(d >= 0):
        raise ValueError("slab thickness must be >= 0")
    if np.any((c <= 0.0) | (c > 1.0)):
        raise ValueError("cos_incidence must be in (0, 1]")
    if np.any((w_te < 0.0) | (w_te > 1.0)):
        raise ValueError("te_weight must be in [0, 1]")
    f = np.asarray(f_hz, float)
    k0 = (2 * np.pi * f / C)[None, :]
    eps = _rows_permittivity(material, k, f)
    z = _normal_wavenumber(eps, c)
    t_out = np.zeros(z.shape, complex)
    with np.errstate(under="ignore"):
        half = np.exp(-1j * k0 * d * z)
        for weight, te in ((w_te, True), (1.0 - w_te, False)):
            if not np.any(weight > 0):
                continue
            y_air = (c if te else 1.0 / c).astype(complex)                  # (k, 1), broadcast
            y_in = z if te else eps / z
            r0 = (y_air - y_in) / (y_air + y_in)
            r1 = -r0                      # (y_in - y_air) / (y_in + y_air), to the last bit
            gp = r1 * half * half
            den = 1 + r0 * gp
            t = (r0 + gp) / den if reflect else (1 + r1) * (1 + r0) * half / den
            t_out += np.where(weight > 0, weight * t, 0.0)
    return t_out if reflect else t_out * np.exp(1j * k0 * d * c)


def slab_reflection(f_hz: np.ndarray, material: str, thickness_m: float, cos_incidence: float = 1.0,
                    te_weight: float = 1.0) -> np.ndarray:
    """Reflection of one slab in air (its front face, internal reflections included).

    The coefficient of the tangential field, referred to the front face, for the
    TE / TM split of :func:`slab_transmission` (the two agree at normal
    incidence: ``(1 - n) / (1 + n)`` for a thick lossy slab).  The image method
    places the reflected path's image behind the face; this is its amplitude.
    """
    if not thickness_m >= 0:
        raise ValueError("slab thickness must be >= 0")
    return layered_response(f_hz, [Layer(material, thickness_m)], cos_incidence, te_weight)[1]
