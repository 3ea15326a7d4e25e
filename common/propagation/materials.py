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
           "stack_transmission", "slab_transmission"]

EPS0 = 8.8541878128e-12
C = 299_792_458.0

#: ITU-R P.2040 coefficients (a, b, c, d) per material.
ITU_P2040 = {
    "concrete": (5.24, 0.0, 0.0462, 0.7822),
    "brick": (3.91, 0.0, 0.0238, 0.16),
    "wood": (1.99, 0.0, 0.0047, 1.0718),
    "plasterboard": (2.73, 0.0, 0.0085, 0.9395),
    "glass": (6.31, 0.0, 0.0036, 1.3394),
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


def stack_transmission(f_hz: np.ndarray, layers: list[Layer] | tuple[Layer, ...],
                       multiple_reflections: bool = True) -> np.ndarray:
    """Transmission through a stack of layers in air, relative to free space.

    Parameters
    ----------
    f_hz : ndarray, shape (n_f,)
    layers : sequence of Layer
    multiple_reflections : bool
        ``True``: exact normal-incidence transfer-matrix solution (interfaces and
        internal reflections).  ``False``: single pass, no interface loss (each
        layer contributes only ``exp(-j (k - k0) t)``).

    Returns
    -------
    ndarray, complex, shape (n_f,)
    """
    f = np.asarray(f_hz, float)
    k0 = 2 * np.pi * f / C
    total_t = 0.0
    if not multiple_reflections:
        h = np.ones(f.shape, complex)
        for lay in layers:
            n = np.sqrt(permittivity(lay.material, f))
            t = lay.thickness_m
            h = h * np.exp(-1j * (n - 1) * k0 * t)
        return h
    # characteristic (ABCD) matrices, normalized impedances (eta0 = 1)
    m11 = np.ones(f.shape, complex)
    m12 = np.zeros(f.shape, complex)
    m21 = np.zeros(f.shape, complex)
    m22 = np.ones(f.shape, complex)
    for lay in layers:
        if lay.thickness_m < 0:
            raise ValueError("layer thickness must be >= 0")
        n = np.sqrt(permittivity(lay.material, f))
        n = np.where(n.imag > 0, np.conj(n), n)            # decaying wave for exp(+jwt)
        t = lay.thickness_m
        total_t += t
        d = n * k0 * t
        c, s = np.cos(d), np.sin(d)
        z = 1 / n
        a11, a12, a21, a22 = c, 1j * z * s, 1j * s / z, c
        m11, m12, m21, m22 = (m11 * a11 + m12 * a21, m11 * a12 + m12 * a22,
                              m21 * a11 + m22 * a21, m21 * a12 + m22 * a22)
    t_stack = 2 / (m11 + m12 + m21 + m22)
    return t_stack * np.exp(1j * k0 * total_t)


def slab_transmission(f_hz: np.ndarray, material: str, thickness_m: float,
                      multiple_reflections: bool = True, cos_incidence: float = 1.0,
                      te_weight: float = 1.0) -> np.ndarray:
    """Transmission of one slab in air, relative to free space along the same ray.

    ITU-R P.2040-1 sec. 2.2 (also Born & Wolf 1.6): with ``s = sin(theta)`` and
    ``zeta = sqrt(eps - s^2)`` (the normal component of the refracted wave number,
    in units of ``k0``), the interface coefficient is
    ``(cos - zeta) / (cos + zeta)`` for TE (E perpendicular to the plane of
    incidence) and ``(eps cos - zeta) / (eps cos + zeta)`` for TM, and the slab's
    ``T = (1 - G^2) e^{-jq} / (1 - G^2 e^{-2jq})`` with ``q = k0 d zeta``.  The ray
    outside the slab would have travelled ``d cos(theta)`` along the normal in
    the same time, so the result is ``T exp(+j k0 d cos(theta))``: a lossless slab
    delays by ``d (zeta - cos(theta)) / c``, not by ``(n - 1)`` times the slanted
    chord (the wave bends towards the normal inside; a 25 cm brick wall met at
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
    if thickness_m < 0:
        raise ValueError("slab thickness must be >= 0")
    if not 0.0 < cos_incidence <= 1.0:
        raise ValueError("cos_incidence must be in (0, 1]")
    if not 0.0 <= te_weight <= 1.0:
        raise ValueError("te_weight must be in [0, 1]")
    f = np.asarray(f_hz, float)
    k0d = 2 * np.pi * f / C * thickness_m
    eps = permittivity(material, f)
    c = cos_incidence
    # principal root: Re >= 0, and Im <= 0 since Im(eps) <= 0 in a passive medium
    # (exp(+jwt) convention): the wave inside travels on and decays
    zeta = np.sqrt(eps - (1.0 - c * c))
    ref = np.exp(1j * k0d * c)
    e1 = np.exp(-1j * k0d * zeta)
    if not multiple_reflections:
        return e1 * ref
    out = np.zeros(f.shape, complex)
    for weight, g in ((te_weight, (c - zeta) / (c + zeta)), (1.0 - te_weight, (eps * c - zeta) / (eps * c + zeta))):
        if weight > 0:
            out += weight * (1 - g * g) * e1 / (1 - g * g * e1 * e1)
    return out * ref
