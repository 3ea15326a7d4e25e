"""The complex-baseband front end against the real passband one, on the same links."""

from dataclasses import replace

import numpy as np
import pytest

from common.edge.detector_file import default_detector
from common.edge.pulse_library import load_pulse_set
from common.estimation.links import measure_links
from common.estimation.toa import SymbolResponse, context_response, get_estimator, matched_filter
from common.propagation.channel import (Clock, FrontEnd, Room, band_limited_upsample, passband_equivalent,
                                        symbol_energy)
from common.propagation.radio import AnchorPulse, RadioConfig, anchor_symbols, build_link, frame, toa_context
from common.propagation.scene import Body, Scene, Slab
from common.emulation.frontend import simulate_epoch

PS = load_pulse_set(4)
ROBOT = np.array([2.0, 3.6, 0.1])
ANCHORS = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [0.1, 5.9, 2.9], [5.9, 5.9, 2.9]])
PASSBAND = RadioConfig(fs_hz=40e9, sampling="passband", n_symbols=16)
BASEBAND = RadioConfig(n_symbols=16)


def test_the_default_radio_is_complex_baseband_at_10_gsa_s():
    cfg = RadioConfig()
    assert cfg.front_end.baseband and cfg.fs_hz == 10e9 and cfg.response_upsample == 4
    assert cfg.carrier_hz * cfg.symbol_period_s == pytest.approx(round(cfg.carrier_hz * cfg.symbol_period_s))
    assert cfg.samples_per_symbol == 600 and PASSBAND.samples_per_symbol == 2400     # 4x fewer samples


@pytest.mark.parametrize("bad, match", [
    (dict(fs_hz=6e9), "does not cover the band"),
    (dict(fs_hz=20e9, sampling="passband"), "does not reach"),
    (dict(carrier_hz=6.86e9), "whole number of cycles"),
    (dict(sampling="iq"), "sampling"),
])
def test_a_radio_that_cannot_hold_the_band_is_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        RadioConfig(**bad)


@pytest.mark.parametrize("i", range(4))
def test_noise_free_free_space_toa_agrees_with_passband_to_0_1_ps(i):
    est = get_estimator("dt_leading_edge")
    toas = []
    for cfg in (PASSBAND, BASEBAND):
        cfg = replace(cfg, channel_model="none", image_order=0)
        p, sym = AnchorPulse(PS, i), anchor_symbols(cfg.n_symbols, 1000 + i)
        link = build_link(np.random.default_rng(i), ANCHORS[i], ROBOT, p, sym, cfg, None)
        fr = frame([link], cfg, Clock(3e-9, 0.0), 0.0, np.random.default_rng(0))
        assert np.iscomplexobj(fr) == cfg.front_end.baseband
        toas.append(est.estimate(fr, toa_context(p, sym, cfg, PS.basis.duration_s)).toa_s)
        truth = 3e-9 + link.paths[0].delay_s
    assert abs(toas[1] - toas[0]) < 0.1e-12
    assert abs(toas[1] - truth) < 0.2e-12


def test_es_n0_means_the_same_in_both():
    # the energy of a symbol and the noise PSD both refer to the real passband signal
    p, sym = AnchorPulse(PS, 0), anchor_symbols(16, 1000)
    e = [symbol_energy(build_link(np.random.default_rng(0), ANCHORS[0], ROBOT, p, sym,
                                  replace(cfg, channel_model="none", image_order=0), None), cfg.front_end)
         for cfg in (PASSBAND, BASEBAND)]
    assert e[1] == pytest.approx(e[0], rel=0.02)          # the band beyond 10.6 GHz holds ~1 % of it
    # the matched filter's noise in the passband equivalent of a baseband response
    cfg = replace(BASEBAND, channel_model="none", image_order=0)
    ctx = toa_context(p, sym, cfg, PS.basis.duration_s)
    rng = np.random.default_rng(1)
    link = build_link(rng, ANCHORS[0], ROBOT, p, sym, cfg, None)
    n0 = 1e-6 * e[1]
    sig = [np.std(matched_filter(context_response(frame([link], cfg, Clock(3e-9, 0.0), n0, rng), ctx)[1],
                                 ctx.template)) for _ in range(20)]
    cfg_p = replace(PASSBAND, channel_model="none", image_order=0)
    ctx_p = toa_context(p, sym, cfg_p, PS.basis.duration_s)
    link_p = build_link(rng, ANCHORS[0], ROBOT, p, sym, cfg_p, None)
    sig_p = [np.std(matched_filter(context_response(frame([link_p], cfg_p, Clock(3e-9, 0.0), n0, rng), ctx_p)[1],
                                   ctx_p.template)) for _ in range(20)]
    # the baseband response is 4x interpolated from 4x fewer samples: same noise per unit energy
    assert np.median(sig) / np.linalg.norm(ctx.template) == pytest.approx(
        np.median(sig_p) / np.linalg.norm(ctx_p.template), rel=0.15)


def test_detection_features_agree_with_passband_within_their_noise():
    body = Scene(bodies=(Body(id="v", position=(1.5, 3.0), posture="standing", heading_deg=40.0),),
                 slabs=(Slab(kind="wall", material="brick", p0=(4.0, 3.0), p1=(4.6, 5.0), height=2.8,
                             thickness=0.25),))
    det = default_detector()
    feats = {}
    for name, cfg in (("passband", PASSBAND), ("baseband", BASEBAND)):
        pulses = [AnchorPulse(PS, i) for i in range(4)]
        codes = [anchor_symbols(cfg.n_symbols, 1000 + i) for i in range(4)]
        ctx = [toa_context(p, c, cfg, PS.basis.duration_s) for p, c in zip(pulses, codes)]
        rows = []
        for seed in range(6):
            rng = np.random.default_rng(seed)
            frames, _ = simulate_epoch(rng, ROBOT, ANCHORS, pulses, codes, cfg, Room(), body, Clock(3e-9, 0.0),
                                       snr_db=25.0, diffuse_seed=seed)
            links = measure_links(frames, ctx, get_estimator("dt_leading_edge"), cfg, det)
            rows.append([[st.att_raw_db, st.phase_nl_rad, st.peak_ratio_db] for st in links.stats])
        feats[name] = np.array(rows)                       # (seeds, links, 3)
    diff = np.median(feats["baseband"] - feats["passband"], axis=0)
    spread = np.std(feats["passband"], axis=0) + np.array([0.3, 0.05, 0.5])
    assert np.all(np.abs(diff) < 2 * spread), (diff, spread)


def test_passband_equivalent_is_the_band_limited_real_signal():
    # a 7 GHz pulse of 0.5 ns (a UWB pulse's width) 30 ns into a 60 ns record, as a
    # first arrival sits in a symbol response: its complex envelope at 10 GSa/s comes
    # back as the real signal at 40 GSa/s
    fe = FrontEnd(fs_hz=10e9, carrier_hz=6.85e9)
    f0, t0, width = 7.0e9, 30e-9, 0.25e-9

    def real(t):
        return np.exp(-0.5 * ((t - t0) / width) ** 2) * np.cos(2 * np.pi * f0 * (t - t0))

    t = np.arange(600) / 10e9
    xb = 0.5 * np.exp(-0.5 * ((t - t0) / width) ** 2) * np.exp(2j * np.pi * (f0 - fe.carrier_hz) * t
                                                              - 2j * np.pi * f0 * t0)
    x = passband_equivalent(xb, fe.fs_hz, fe.carrier_hz, 4)
    tt = np.arange(2400) / 40e9
    assert np.max(np.abs(x - real(tt))) < 1e-6
    r = real(tt)
    assert np.array_equal(passband_equivalent(r, 40e9, 0.0, 1), r)          # passband is left as it is


@pytest.mark.parametrize("n", [600, 601, 622, 752, 777])
def test_band_limited_upsampling_returns_the_band_limited_signal_at_any_record_length(n):
    # a complex Gaussian envelope (0.25 ns, band-limited to far below 5 GHz) in the middle
    # of a record of n samples at 10 GSa/s: interpolated by 4, whatever the record's length
    # pads to, it is the envelope at 40 GSa/s
    t0, width, f1 = n / 2 / 10e9, 0.25e-9, 0.7e9

    def env(t):
        return np.exp(-0.5 * ((t - t0) / width) ** 2) * np.exp(2j * np.pi * f1 * t)

    x = band_limited_upsample(env(np.arange(n) / 10e9), 4)
    assert x.shape == (4 * n,)
    assert np.max(np.abs(x - env(np.arange(4 * n) / 40e9))) < 1e-9
    rows = np.stack([env(np.arange(n) / 10e9), 2 * env(np.arange(n) / 10e9)])
    np.testing.assert_array_equal(band_limited_upsample(rows, 4)[1], band_limited_upsample(rows[1], 4))


def test_cached_filtering_returns_what_a_fresh_computation_returns():
    # passband frames: the remembered matched filter is the fresh one, exactly
    cfg = replace(PASSBAND, channel_model="CM1")
    p, sym = AnchorPulse(PS, 1), anchor_symbols(cfg.n_symbols, 1001)
    ctx = toa_context(p, sym, cfg, PS.basis.duration_s)
    link = build_link(np.random.default_rng(3), ANCHORS[1], ROBOT, p, sym, cfg, Room())
    fr = frame([link], cfg, Clock(3e-9, 0.0), 1e-3 * symbol_energy(link, cfg.front_end), np.random.default_rng(4))
    r = context_response(fr, ctx)
    assert isinstance(r, SymbolResponse)
    y, noise = r
    first = r.matched(ctx.template)
    assert r.matched(ctx.template) is first                                  # remembered
    np.testing.assert_array_equal(first, matched_filter(y, ctx.template))    # and equal to a fresh one
    np.testing.assert_array_equal(r.matched(ctx.template, noise=True), matched_filter(noise, ctx.template))
    assert r.noise_sigma(ctx.template) == float(np.std(matched_filter(noise, ctx.template)))


def test_baseband_matched_filter_is_the_passband_equivalents_one():
    # baseband frames: the matched filter runs on the complex samples and only its output
    # is interpolated; it is the matched filter of the passband equivalents, to the
    # interpolation's accuracy, over the part of the record the estimators read
    from common.estimation.toa import envelope
    cfg = BASEBAND
    p, sym = AnchorPulse(PS, 1), anchor_symbols(cfg.n_symbols, 1001)
    ctx = toa_context(p, sym, cfg, PS.basis.duration_s)
    link = build_link(np.random.default_rng(3), ANCHORS[1], ROBOT, p, sym, cfg, Room())
    fr = frame([link], cfg, Clock(3e-9, 0.0), 1e-3 * symbol_energy(link, cfg.front_end), np.random.default_rng(4))
    r = context_response(fr, ctx)
    z = r.matched(ctx.template)
    assert r.matched(ctx.template) is z
    y, noise = r
    direct = matched_filter(y, ctx.template)
    assert z.shape == direct.shape
    inner = slice(0, int(0.8 * z.size))                    # the leading edge and 30 ns after it
    peak = np.abs(direct).max()
    assert np.abs(z[inner] - direct[inner]).max() < 0.01 * peak
    assert np.abs(r.envelope(ctx.template)[inner] - envelope(direct)[inner]).max() < 0.01 * peak
    assert r.noise_sigma(ctx.template) == pytest.approx(np.std(matched_filter(noise, ctx.template)), rel=0.05)


def test_site_files_choose_the_sampling_and_old_files_still_load(tmp_path):
    from pathlib import Path

    from common.edge.scenario import ScenarioError
    text = (Path(__file__).resolve().parents[2] / "common/data/default_site.toml").read_text()
    assert load_scenario_text(tmp_path, text).radio.config().front_end.baseband           # the default
    old = text.replace("fs_hz = 10e9", "fs_hz = 40e9")            # a file written before the field existed
    cfg = load_scenario_text(tmp_path, old).radio.config()
    assert cfg.front_end.baseband and cfg.response_upsample == 1
    cfg = load_scenario_text(tmp_path, old.replace("fs_hz = 40e9", 'fs_hz = 40e9\nsampling = "passband"')).radio.config()
    assert not cfg.front_end.baseband and cfg.carrier_hz == 0.0
    with pytest.raises(ScenarioError, match="does not cover the band"):
        load_scenario_text(tmp_path, text.replace("fs_hz = 10e9", "fs_hz = 6e9"))
    with pytest.raises(ScenarioError, match="whole number of cycles"):
        load_scenario_text(tmp_path, text.replace("fs_hz = 10e9", "fs_hz = 10e9\ncarrier_hz = 6.86e9"))


def load_scenario_text(tmp_path, text):
    from common.edge.scenario import load_scenario
    p = tmp_path / "site.toml"
    p.write_text(text)
    return load_scenario(p)


def test_interpolated_slab_transmissions_resolve_the_slabs_internal_echo():
    # a low-loss slab's internal echo ripples its transmission with period 1 / (its round
    # trip); on every 8th bin a metre of very dry ground at grazing incidence was 20 % off
    # (and 1 m of marble 7 %): the coarse step follows the echo
    from common.propagation.materials import ITU_P2040, slab_echoes, slab_transmission
    from common.propagation.smooth import smooth_response, steps_for
    f = np.sort(6.85e9 + np.fft.fftfreq(2079, 1 / 10e9))
    band = (f >= 3.1e9) & (f <= 10.6e9)
    worst, fixed_worst = 0.0, 0.0
    for m in sorted(ITU_P2040):
        for d in (0.0005, 0.02, 0.05, 0.1, 0.3, 1.0):
            for c in (1.0, 0.5, 0.1):
                exact = slab_transmission(f, m, d, cos_incidence=c, te_weight=0.7)
                scale = np.abs(exact[band]).max()
                if scale < 1e-6:                # under -120 dB (a metal sheet): nothing arrives
                    continue
                fn = lambda g: slab_transmission(g, m, d, cos_incidence=c, te_weight=0.7)  # noqa: E731
                approx = smooth_response(fn, f, step=int(steps_for(f, slab_echoes(m, d, c))[0]))
                worst = max(worst, np.abs(approx - exact)[band].max() / scale)
                fixed_worst = max(fixed_worst, np.abs(smooth_response(fn, f) - exact)[band].max() / scale)
    assert worst < 5e-3
    assert fixed_worst > 0.1            # what the fixed step did
    # a lossy wall's echo is negligible, a brick wall's weak: the step stays coarse
    assert steps_for(f, slab_echoes("concrete", 0.2, 1.0))[0] == 8
    assert steps_for(f, slab_echoes("brick", 0.25, 1.0))[0] == 8


@pytest.mark.parametrize("grid", ["passband", "baseband", "baseband_odd", "short"])
def test_a_smooth_amplitude_under_a_long_delay_is_interpolated_with_the_delay_exact(grid):
    # rows a(f) exp(-j 2 pi f tau): a smooth, tau up to 40 ns (the phase turns by 2 pi every
    # 25 MHz, several times between coarse bins); the amplitude alone is interpolated
    from common.propagation.smooth import smooth_delayed, smooth_response
    f = {"passband": np.fft.rfftfreq(8192, 1 / 40e9),              # held below 1 GHz and over 16 GHz
         "baseband": np.sort(6.85e9 + np.fft.fftfreq(2079, 1 / 10e9)),
         # 16 k + 1 bins: the last one is a coarse point
         "baseband_odd": np.sort(6.85e9 + np.fft.fftfreq(2081, 1 / 10e9)),
         "short": np.linspace(3e9, 10e9, 101)}[grid]                 # too short: evaluated directly
    tau = np.array([0.0, 0.3e-9, 8e-9, 40e-9])
    rng = np.random.default_rng(4)
    coef = rng.normal(size=(4, 4)) + 1j * rng.normal(size=(4, 4))

    def amp(g):
        x = (np.asarray(g) - 7e9) / 5e9
        return np.array([np.polyval(c, x) * np.exp(-0.3 * x) for c in coef])

    exact = amp(f) * np.exp(-2j * np.pi * tau[:, None] * f)
    got = smooth_delayed(amp, tau, f, step=16)
    band = (f >= 3.1e9) & (f <= 10.6e9)          # the ends of the coarse grid (1, 16 GHz) are coarser
    scale = np.abs(exact[:, band]).max(axis=1, keepdims=True)
    assert np.all(np.abs(got - exact)[:, band] / scale < 1e-5)
    # outside 1-16 GHz the edge amplitude is held under the exact ramp
    below = f < 1e9
    if below.any():
        first = f[np.flatnonzero(~below)[0]]
        np.testing.assert_allclose(got[:, below], amp([first]) * np.exp(-2j * np.pi * tau[:, None] * f[below]),
                                   rtol=1e-12)
    # the delayed wave interpolated as a whole misses by far more
    if grid != "short":
        whole = smooth_response(lambda g: amp(g) * np.exp(-2j * np.pi * tau[:, None] * g), f, step=16)
        assert np.abs(whole - exact)[2:, band].max() > 100 * np.abs(got - exact)[2:, band].max()
