"""Known-answer tests for the spectral masks (47 CFR 15.517 / 15.519 breakpoints)."""

import numpy as np
import pytest

from common.pulses.masks import fcc_handheld, fcc_indoor, generic_fcc_like, get_mask, psd_dbm_per_mhz

EPS_HZ = 1.0  # one hertz either side of a breakpoint

# (frequency just below, at/just above) -> expected levels, from 15.517 (indoor)
INDOOR = [(960e6, -41.3, -75.3), (1610e6, -75.3, -53.3), (1990e6, -53.3, -51.3),
          (3100e6, -51.3, -41.3), (10600e6, -41.3, -51.3)]
HANDHELD = [(960e6, -41.3, -75.3), (1610e6, -75.3, -63.3), (1990e6, -63.3, -61.3),
            (3100e6, -61.3, -41.3), (10600e6, -41.3, -61.3)]


@pytest.mark.parametrize("mask_fn, table", [(fcc_indoor, INDOOR), (fcc_handheld, HANDHELD)])
def test_levels_at_and_around_breakpoints(mask_fn, table):
    mask = mask_fn()
    for f, below, above in table:
        assert mask.limit_dbm(f - EPS_HZ) == pytest.approx(below)
        assert mask.limit_dbm(f) == pytest.approx(above)      # an edge belongs to the upper band
        assert mask.limit_dbm(f + EPS_HZ) == pytest.approx(above)


def test_band_interiors_and_far_ends():
    m = fcc_indoor()
    f = np.array([0.0, 500e6, 1.2e9, 1.8e9, 2.5e9, 6e9, 11e9, 30e9])
    np.testing.assert_allclose(m.limit_dbm(f), [-41.3, -41.3, -75.3, -53.3, -51.3, -41.3, -51.3, -51.3])


def test_part15_low_band_and_gps_notches():
    m = fcc_indoor(below_960="part15", gps_notches=True)
    np.testing.assert_allclose(m.limit_dbm([50e6, 100e6, 500e6]), [-55.2, -51.7, -49.2])
    assert m.limit_dbm(1200e6) == pytest.approx(-85.3)
    assert m.limit_dbm(1580e6) == pytest.approx(-85.3)
    assert m.limit_dbm(1300e6) == pytest.approx(-75.3)


def test_generic_mask_and_registry():
    g = generic_fcc_like(3.1e9, 10.6e9, -41.3, -75.3)
    assert g.limit_dbm(5e9) == pytest.approx(-41.3)
    assert g.limit_dbm(2e9) == pytest.approx(-75.3)
    assert get_mask("fcc_handheld").name == "fcc_handheld"
    with pytest.raises(ValueError, match="unknown mask"):
        get_mask("etsi")
    with pytest.raises(ValueError):
        fcc_indoor(below_960="bogus")
    with pytest.raises(ValueError):
        m = fcc_indoor()
        m.limit_dbm(-1.0)


def test_psd_units():
    # 1 V s^2... |P|^2 = 2.5e-17 V^2 s^2 at 1 MHz PRF into 50 ohm -> 2*1e6*2.5e-17/50 = 1e-12 W/Hz
    # = 1e-6 W/MHz = 1e-3 mW/MHz = -30 dBm/MHz
    assert psd_dbm_per_mhz(np.array([2.5e-17]), 1e6, 50.0)[0] == pytest.approx(-30.0)
