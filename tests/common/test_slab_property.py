"""Slab and stack physics over the whole domain the site can ask for (hypothesis).

Every ITU-R P.2040 material, 0.5 mm to 1 m thick, incidence 0 to 89 degrees,
0.1 to 12 GHz, any TE / TM split: finite, passive (|T|^2 + |R|^2 <= 1), and equal
to the textbook closed forms wherever those are finite.
"""

import numpy as np
from hypothesis import given, settings, strategies as st

from common.propagation.materials import (C, ITU_P2040, TISSUES, Layer, layered_response, permittivity,
                                          slab_reflection, slab_transmission, stack_transmission)

MATERIALS = sorted(ITU_P2040)
freqs = st.lists(st.floats(0.1e9, 12e9), min_size=1, max_size=8).map(lambda v: np.array(sorted(v)))
thickness = st.floats(0.5e-3, 1.0)
angle = st.floats(0.0, 89.0)
weight = st.floats(0.0, 1.0)


def closed_form(f, material, d, cos_t, te_weight):
    """The unscaled single-slab formula (Born & Wolf 1.6), with cos / sin of the complex phase."""
    eps = permittivity(material, f)
    k0 = 2 * np.pi * f / C
    zeta = np.sqrt(eps - (1 - cos_t ** 2))
    zeta = np.where(zeta.imag > 0, -zeta, zeta)
    t_out = np.zeros(f.shape, complex)
    r_out = np.zeros(f.shape, complex)
    with np.errstate(all="ignore"):
        for w, y0, y1 in ((te_weight, cos_t, zeta), (1 - te_weight, 1 / cos_t, eps / zeta)):
            q = k0 * d * zeta
            cq, sq = np.cos(q), np.sin(q)
            # characteristic matrix of the layer, tangential E and H (admittance y1, air y0)
            m11, m12, m21, m22 = cq, 1j * sq / y1, 1j * y1 * sq, cq
            den = y0 * m11 + y0 * y0 * m12 + m21 + y0 * m22
            t_out += w * 2 * y0 / den
            r_out += w * (y0 * m11 + y0 * y0 * m12 - m21 - y0 * m22) / den
    return t_out * np.exp(1j * k0 * d * cos_t), r_out


@settings(max_examples=400, deadline=None, derandomize=True)
@given(freqs, st.sampled_from(MATERIALS), thickness, angle, weight)
def test_slab_is_finite_passive_and_matches_the_closed_form(f, material, d, theta_deg, te_weight):
    cos_t = max(np.cos(np.deg2rad(theta_deg)), 1e-12)
    t, r = layered_response(f, [Layer(material, d)], cos_t, te_weight)
    assert np.all(np.isfinite(t)) and np.all(np.isfinite(r))
    assert np.all(np.abs(t) ** 2 + np.abs(r) ** 2 <= 1 + 1e-9)
    assert np.allclose(t, slab_transmission(f, material, d, cos_incidence=cos_t, te_weight=te_weight))
    assert np.allclose(r, slab_reflection(f, material, d, cos_incidence=cos_t, te_weight=te_weight))
    t_ref, r_ref = closed_form(f, material, d, cos_t, te_weight)
    ok = np.isfinite(t_ref) & np.isfinite(r_ref)
    # where the unscaled form is finite it agrees (to its own rounding: it cancels cosh against sinh)
    assert np.allclose(t[ok], t_ref[ok], rtol=1e-6, atol=1e-9)
    assert np.allclose(r[ok], r_ref[ok], rtol=1e-6, atol=1e-9)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(freqs, st.lists(st.tuples(st.sampled_from(MATERIALS + sorted(TISSUES)), thickness), min_size=1,
                       max_size=4), angle, weight)
def test_stacks_are_finite_and_passive(f, layers, theta_deg, te_weight):
    cos_t = max(np.cos(np.deg2rad(theta_deg)), 1e-12)
    t, r = layered_response(f, [Layer(m, d) for m, d in layers], cos_t, te_weight)
    assert np.all(np.isfinite(t)) and np.all(np.isfinite(r))
    assert np.all(np.abs(t) ** 2 + np.abs(r) ** 2 <= 1 + 1e-9)


def test_a_stack_of_one_material_is_one_slab():
    f = np.linspace(3e9, 10e9, 50)
    one = slab_transmission(f, "brick", 0.25, cos_incidence=0.6, te_weight=0.3)
    two = layered_response(f, [Layer("brick", 0.1), Layer("brick", 0.15)], 0.6, 0.3)[0]
    assert np.allclose(one, two, rtol=1e-10, atol=1e-14)


def test_the_body_stack_that_overflowed_is_finite():
    # a metre of muscle between skins: cosh of the complex phase overflowed the transfer matrix
    f = np.linspace(0.1e9, 12e9, 200)
    h = stack_transmission(f, [Layer("skin_dry", 0.002), Layer("muscle", 1.0), Layer("skin_dry", 0.002)])
    assert np.all(np.isfinite(h))
    assert np.all(np.abs(h) < 1e-5) and np.all(np.abs(h[f > 3e9]) < 1e-20)      # a metre of muscle


def test_known_answers():
    f = np.array([5e9])
    # a thick lossy slab reflects like its front face: (1 - n) / (1 + n) at normal incidence
    n = np.sqrt(permittivity("concrete", f))
    assert np.allclose(slab_reflection(f, "concrete", 1.0), (1 - n) / (1 + n), rtol=1e-6)
    # metal reflects everything, with the sign of a short
    assert np.allclose(slab_reflection(f, "metal", 1e-3), -1, atol=2e-3)
    # a layer of nothing changes nothing
    t, r = layered_response(f, [Layer("wood", 0.0)], 0.7, 0.5)
    assert np.allclose(t, 1) and np.allclose(r, 0)
