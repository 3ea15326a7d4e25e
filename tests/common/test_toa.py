"""ToA estimators: O(N) dirty template, known answers, the CRLB, multipath."""

import dataclasses

import numpy as np
import pytest

from common.estimation.bounds import crlb_toa_s, effective_bandwidth_hz
from common.propagation.channel import C_M_S, Clock, Link, Room
from common.edge.pulse_library import load_pulse_set
from common.propagation.radio import (AnchorPulse, RadioConfig, anchor_symbols, build_link, frame, n0_for_snr,
                          toa_context)
from common.estimation.toa import (ESTIMATORS, dt_objective, dt_objective_loop, get_estimator, register,
                        symbol_response)

PS = load_pulse_set(4)
PULSE = AnchorPulse(PS, 1)
ANCHOR = np.array([0.1, 0.1, 2.9])


def setup(n_symbols=64, model="CM1", image_order=1):
    cfg = RadioConfig(n_symbols=n_symbols, channel_model=model, image_order=image_order)
    syms = anchor_symbols(n_symbols, 42)
    return cfg, syms, toa_context(PULSE, syms, cfg, PS.basis.duration_s)


@pytest.mark.parametrize("da", [False, True])
def test_fast_dirty_template_equals_loop(da):
    rng = np.random.default_rng(0)
    r = rng.standard_normal(10 * 37)
    np.testing.assert_allclose(dt_objective(r, 37, 37 if not da else 60, da),
                               dt_objective_loop(r, 37, 37 if not da else 60, da), rtol=1e-10, atol=1e-10)


def test_noise_free_direct_path_toa_within_fraction_of_sample():
    cfg, syms, ctx = setup(16, "none", 0)
    rng = np.random.default_rng(1)
    for name in ("dt_leading_edge", "matched_filter"):
        est = get_estimator(name)
        for _ in range(5):
            rx = np.r_[rng.uniform(0.5, 5.5, 2), 0.1]
            off = rng.uniform(0, 10e-9)
            link = build_link(rng, ANCHOR, rx, PULSE, syms, cfg, None)
            fr = frame([link], cfg, Clock(off, 0.0), 0.0, rng)
            truth = link.paths[0].delay_s + off
            assert abs(est.estimate(fr, ctx).toa_s - truth) < 0.02 / cfg.fs_hz, name


def test_leading_edge_in_dense_multipath_beats_plain_dirty_template():
    cfg, syms, ctx = setup(64)
    rng = np.random.default_rng(7)
    le, dt = get_estimator("dt_leading_edge"), get_estimator("dirty_template")
    e_le, e_dt = [], []
    for _ in range(12):
        rx = np.r_[rng.uniform(0.5, 5.5, 2), 0.1]
        link = build_link(rng, ANCHOR, rx, PULSE, syms, cfg, Room())
        off = rng.uniform(0, 10e-9)
        fr = frame([link], cfg, Clock(off, 0.0), n0_for_snr(link, cfg, 20.0), rng)
        truth = link.paths[0].delay_s + off
        e_le.append(le.estimate(fr, ctx).toa_s - truth)
        e_dt.append(dt.estimate(fr, ctx).toa_s - truth)
    assert np.max(np.abs(e_le)) < 10e-12            # 3 mm of range at 20 dB
    assert np.median(np.abs(e_dt)) > 100e-12        # the plain argmax wanders by far more


def test_matched_filter_toa_reaches_crlb_on_awgn():
    """Direct path only, Es/N0 = 5 dB per symbol, 16 symbols: RMSE within 20 % of the CRLB.

    With no multipath there is no ISI to remove, so the symbol response is the
    plain data-aided average (one block); the 4-block LS costs ~1.6 dB of noise.
    """
    cfg, syms, ctx = setup(16, "none", 0)
    ctx = dataclasses.replace(ctx, params={"isi_blocks": 1})
    rng = np.random.default_rng(2024)
    est = get_estimator("matched_filter")
    rx = np.array([3.0, 2.0, 0.1])
    link = build_link(rng, ANCHOR, rx, PULSE, syms, cfg, None)
    n0 = n0_for_snr(link, cfg, 5.0)
    truth = link.paths[0].delay_s
    errs = np.array([est.estimate(frame([link], cfg, Clock(), n0, rng), ctx).toa_s - truth
                     for _ in range(300)])
    f = cfg.kept_band()
    beta = effective_bandwidth_hz(f, np.abs(PULSE(f) * cfg.front_end.response(f)) ** 2)
    from common.propagation.channel import symbol_energy
    snr1 = symbol_energy(link, cfg.front_end) * cfg.n_symbols / n0
    bound = crlb_toa_s(beta, snr1)
    rmse = np.sqrt(np.mean(errs ** 2))
    # the RMSE of 300 draws has a relative standard error of 1/sqrt(600) = 4 %
    assert 0.85 * bound < rmse < 1.2 * bound


def test_symbol_response_removes_intersymbol_interference():
    cfg, syms, ctx = setup(64)
    rng = np.random.default_rng(5)
    link = build_link(rng, ANCHOR, np.array([4.0, 4.5, 0.1]), PULSE, syms, cfg, Room())
    fr = frame([link], cfg, Clock(2e-9, 0.0), 0.0, rng)
    single = frame([Link(link.pulse_spectrum, link.paths, np.ones(1), 0.0, link.diffuse_delays_s,
                         link.diffuse_gains)], cfg, Clock(2e-9, 0.0), 0.0, rng)
    ns = cfg.samples_per_symbol
    y = symbol_response(fr, ns, syms, 100)
    np.testing.assert_allclose(y, single[: ns + 100], atol=1e-9 * np.abs(single).max())


def test_co_channel_anchors_are_separated_jointly():
    cfg = RadioConfig(n_symbols=64)
    rng = np.random.default_rng(9)
    pulses = [AnchorPulse(PS, i) for i in range(4)]
    codes = [anchor_symbols(64, 100 + i) for i in range(4)]
    anchors = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [0.1, 5.9, 2.9], [5.9, 5.9, 2.9]])
    rx = np.array([1.0, 1.5, 0.1])        # near anchor 0: the others are much weaker
    links = [build_link(rng, a, rx, p, c, cfg, Room()) for a, p, c in zip(anchors, pulses, codes)]
    fr = frame(links, cfg, Clock(), n0_for_snr(links[3], cfg, 20.0), rng)
    le = get_estimator("dt_leading_edge")
    for i in range(4):
        ctx = toa_context(pulses[i], codes[i], cfg, PS.basis.duration_s,
                          co_channel=[codes[j] for j in range(4) if j != i])
        assert abs(le.estimate(fr, ctx).toa_s - links[i].paths[0].delay_s) < 10e-12


def test_registry():
    assert {"dirty_template", "dirty_template_da", "dt_leading_edge", "matched_filter"} <= set(ESTIMATORS)
    with pytest.raises(ValueError, match="unknown ToA estimator"):
        get_estimator("nope")
    with pytest.raises(ValueError, match="already registered"):
        register("matched_filter", lambda **kw: None)
    assert get_estimator("dt_leading_edge", threshold=0.5).threshold == 0.5
    # an estimator of one's own, by module path (what a scenario can name for the robot)
    assert get_estimator("common.estimation.toa:MatchedFilterPeak").name == "matched_filter"
    with pytest.raises(ValueError, match="cannot load"):
        get_estimator("no_such_module:Thing")
    with pytest.raises(ValueError, match="did not build"):
        get_estimator("common.estimation.toa:ToaContext", fs_hz=1, samples_per_symbol=1, symbols=None, template=None,
                      template_lead=0)


def test_crlb_known_value():
    assert crlb_toa_s(1e9, 1.0) == pytest.approx(1 / np.sqrt(8 * np.pi ** 2 * 1e18))
    with pytest.raises(ValueError):
        crlb_toa_s(1e9, 0.0)
    assert C_M_S * crlb_toa_s(7.1e9, 1e4) < 1e-3     # sub-mm at 40 dB for a full-band pulse


def test_joint_path_fit_reduces_the_multipath_bias():
    """Noise-free CM1 links with reflections: the joint fit beats the single-peak edge."""
    cfg, syms, ctx = setup(64)
    rng = np.random.default_rng(5)
    le, ml = get_estimator("dt_leading_edge"), get_estimator("dt_leading_edge_ml")
    e_le, e_ml = [], []
    for _ in range(12):
        rx = np.r_[rng.uniform(0.3, 5.7, 2), 0.1]
        link = build_link(rng, ANCHOR, rx, PULSE, syms, cfg, Room())
        fr = frame([link], cfg, Clock(3e-9, 0.0), 0.0, rng)
        truth = link.paths[0].delay_s + 3e-9
        e_le.append(le.estimate(fr, ctx).toa_s - truth)
        e_ml.append(ml.estimate(fr, ctx).toa_s - truth)
    assert np.sqrt(np.mean(np.square(e_ml))) < np.sqrt(np.mean(np.square(e_le)))
    assert np.max(np.abs(e_ml)) < 10e-12
