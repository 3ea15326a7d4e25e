"""B-spline basis: partition of unity, support, closed-form spectrum, Gram matrix."""

import numpy as np
import pytest
from scipy.integrate import quad

from common.pulses.bspline import bspline, bspline_spectrum, gram_matrix, pulse_spectrum, pulse_waveform

ATOL = 1e-12


@pytest.mark.parametrize("m", [1, 2, 3, 4, 5, 6])
def test_partition_of_unity(m):
    x = np.linspace(m, m + 7, 1001)             # away from the ends of the shifted sum
    total = sum(bspline(x - k, m) for k in range(0, 20))
    np.testing.assert_allclose(total, 1.0, atol=1e-10)


@pytest.mark.parametrize("m", [2, 3, 4, 6])
def test_support_and_unit_area(m):
    x = np.linspace(-1, m + 1, 20001)
    b = bspline(x, m)
    assert np.all(b[(x < 0) | (x >= m)] == 0)
    assert np.all(b[(x > 0) & (x < m)] > 0)
    area, _ = quad(lambda u: bspline(np.array([u]), m)[0], 0, m, points=list(range(1, m)))
    assert area == pytest.approx(1.0, abs=1e-10)


def test_known_values_cubic():
    # cubic B-spline N_4 at integers: 1/6, 4/6, 1/6
    np.testing.assert_allclose(bspline(np.array([1.0, 2.0, 3.0, 0.0, 4.0]), 4), [1 / 6, 4 / 6, 1 / 6, 0, 0],
                               atol=ATOL)


@pytest.mark.parametrize("m", [2, 4])
def test_closed_form_spectrum_matches_numerical_transform(m):
    T = 40e-12
    f = np.array([0.0, 1e9, 3.3e9, 7.7e9, 12e9, 30e9])
    t = np.linspace(0, m * T, 40001)
    x = bspline(t / T, m)
    dt = t[1] - t[0]
    num = np.array([np.trapezoid(x * np.exp(-2j * np.pi * fk * t), dx=dt) for fk in f])
    np.testing.assert_allclose(bspline_spectrum(f, m, T), num, rtol=1e-6, atol=1e-9 * T)


def test_gram_matrix_against_quadrature_and_parseval():
    m, n, T = 4, 6, 1.0
    g = gram_matrix(n, m, T)
    for i, j in [(0, 0), (0, 1), (0, 3), (2, 5)]:
        val, _ = quad(lambda u: bspline(np.array([u - i]), m)[0] * bspline(np.array([u - j]), m)[0],
                      0, n + m, points=list(range(1, n + m)), limit=200)
        assert g[i, j] == pytest.approx(val, abs=1e-10)
    np.testing.assert_allclose(g, g.T)
    # Parseval: c^T G c equals the integral of |pulse spectrum|^2
    c = np.random.default_rng(3).standard_normal(n)
    f = np.linspace(-8, 8, 160001)
    e = np.trapezoid(np.abs(pulse_spectrum(f, c, m, T)) ** 2, f)
    assert c @ g @ c == pytest.approx(e, rel=1e-6)
    t = np.linspace(0, n + m, 20001)
    assert np.trapezoid(pulse_waveform(t, c, m, T) ** 2, t) == pytest.approx(c @ g @ c, rel=1e-6)
