"""Channel synthesis: exact delays, image method, 802.15.4a rays, noise level, clock."""

import numpy as np
import pytest

from common.propagation.channel import (C_M_S, IEEE_802_15_4A, Clock, FrontEnd, Link, Room, diffuse_paths,
                            direct_path, filtered_noise, image_paths, pulse_template, quantize,
                            symbol_energy, synthesize_frame)
from common.edge.pulse_library import load_pulse_set
from common.propagation.radio import AnchorPulse, RadioConfig, anchor_symbols, build_link
from common.estimation.toa import matched_filter

ATOL_S = 1e-15          # one femtosecond
FE = FrontEnd()
PS = load_pulse_set(4)
PULSE = AnchorPulse(PS, 0)


def mf_peak_s(frame, lead=16):
    """Fractional position of the matched-filter peak (s), by parabolic interpolation."""
    tmpl = pulse_template(PULSE, FE, PS.basis.duration_s, lead)
    z = matched_filter(frame, tmpl)
    i = int(np.argmax(z))
    y0, y1, y2 = z[i - 1], z[i], z[i + 1]
    return (i + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) + lead) / FE.fs_hz


def test_direct_path_delay_is_d_over_c():
    tx, rx = np.array([0.1, 0.2, 2.9]), np.array([3.3, 4.4, 0.1])
    p = direct_path(tx, rx)
    assert p.delay_s == pytest.approx(np.linalg.norm(rx - tx) / C_M_S, abs=ATOL_S)
    assert p.gain == pytest.approx(1 / np.linalg.norm(rx - tx))
    with pytest.raises(ValueError):
        direct_path(tx, tx)


@pytest.mark.parametrize("frac", [0.0, 0.25, 0.5, 0.137])
def test_frame_places_pulse_at_exact_fractional_delay(frac):
    delay = (400 + frac) / FE.fs_hz
    link = Link(PULSE, [direct_path(np.zeros(3), np.array([delay * C_M_S, 0, 0]))], np.ones(1))
    fr = synthesize_frame([link], FE, 4000, 60e-9)
    # band-limited parabolic interpolation is good to a few hundredths of a sample here
    assert mf_peak_s(fr) == pytest.approx(delay, abs=0.05 / FE.fs_hz)


def test_image_method_delays_and_gains():
    room = Room()
    tx, rx = np.array([1.0, 2.0, 2.5]), np.array([4.0, 3.0, 0.2])
    paths = {p.kind: p for p in image_paths(tx, rx, room)}
    assert len(paths) == 6
    floor_img = np.array([1.0, 2.0, -2.5])
    d = np.linalg.norm(rx - floor_img)
    assert paths["reflection:z0"].delay_s == pytest.approx(d / C_M_S, abs=ATOL_S)
    assert paths["reflection:z0"].gain == pytest.approx(room.reflection["z0"] / d)
    ceil_img = np.array([1.0, 2.0, 3.5])
    assert paths["reflection:z1"].delay_s == pytest.approx(np.linalg.norm(rx - ceil_img) / C_M_S)
    # every reflection is longer than the direct path
    dd = direct_path(tx, rx).delay_s
    assert all(p.delay_s > dd for p in paths.values())
    assert len(image_paths(tx, rx, room, order=2)) == 6 + 12


@pytest.mark.parametrize("order", [1, 2])
def test_reflection_points_lie_on_their_surfaces_and_unfold_to_the_image_distance(order):
    room = Room()
    tx, rx = np.array([0.1, 0.1, 2.9]), np.array([3.7, 2.2, 0.1])
    for p in image_paths(tx, rx, room, order=order):
        pts = [tx, *p.via, rx]
        length = sum(np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:]))
        assert length == pytest.approx(p.delay_s * C_M_S, abs=1e-9), p.kind
        surfaces = p.kind.split(":")[1].split("+")
        assert len(p.via) == len(surfaces)
        for q, name in zip(p.via, surfaces):
            ax, side = "xyz".index(name[0]), int(name[1])
            assert q[ax] == pytest.approx((room.lo if side == 0 else room.hi)[ax], abs=1e-12)
            assert room.contains(q, 1e-9)


def test_diffuse_rays_are_seeded_normalized_and_late():
    cm = IEEE_802_15_4A["CM1"]
    a = diffuse_paths(np.random.default_rng(11), cm, 10e-9, 2.0, -3.0)
    b = diffuse_paths(np.random.default_rng(11), cm, 10e-9, 2.0, -3.0)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert np.all(a[0] > 10e-9)
    assert np.sum(a[1] ** 2) == pytest.approx(2.0 * 10 ** -0.3, rel=1e-9)
    # multipath longer than a 60 ns symbol (inter-symbol interference, as in the paper)
    spans = [np.ptp(diffuse_paths(np.random.default_rng(s), cm, 0.0, 1.0)[0]) for s in range(20)]
    assert np.median(spans) > 60e-9


def _diffuse_reference(rng, cm, max_excess_s=150e-9):
    """The 802.15.4a draw written cluster by cluster, as the standard states it (excess
    delays and energies, not normalized)."""
    n_clusters = max(1, rng.poisson(cm.mean_clusters))
    t_cl = np.concatenate(([0.0], np.cumsum(rng.exponential(1 / cm.cluster_rate, n_clusters - 1))))
    delays, energies = [], []
    for tl in t_cl[t_cl <= max_excess_s]:
        gamma = cm.ray_decay_s + cm.k_gamma * tl
        horizon = min(max_excess_s - tl, 8 * gamma)
        tau = np.sort(np.concatenate([rng.uniform(0, horizon, rng.poisson(rate * horizon * share))
                                      for rate, share in ((cm.ray_rate_1, cm.ray_mix),
                                                          (cm.ray_rate_2, 1 - cm.ray_mix))]))
        tau = tau[tau > 0]
        p = 10 ** (rng.normal(0, cm.cluster_shadow_db) / 10) * np.exp(-tl / cm.cluster_decay_s - tau / gamma)
        m = np.maximum(0.5, cm.nakagami_m0 * np.exp(rng.normal(0, cm.nakagami_m_sigma, p.size)))
        delays.append(tl + tau)
        energies.append(rng.gamma(m, p / m))
    return np.concatenate(delays), np.concatenate(energies)


def test_diffuse_rays_of_many_links_at_once_follow_the_model():
    # every link of an epoch draws its rays in one call: each link must be its own
    # realization of the same law as the cluster-by-cluster draw, normalized on its own
    from scipy.stats import ks_2samp
    from common.propagation.channel import diffuse_paths_many
    cm = IEEE_802_15_4A["CM1"]
    n = 3000
    ref = [_diffuse_reference(np.random.default_rng([5, k]), cm) for k in range(n)]
    starts = np.linspace(5e-9, 40e-9, n)
    energy = np.linspace(0.5, 2.0, n)
    many = diffuse_paths_many(np.random.default_rng(6), cm, starts, energy, -3.0)
    assert len(many) == n
    for (d, g), s0, e0 in zip(many, starts, energy):
        assert d.size == g.size and np.all(d > s0)
        assert np.sum(g ** 2) == pytest.approx(e0 * 10 ** -0.3, rel=1e-9)
    counts = np.array([d.size for d, _ in many])
    ref_counts = np.array([d.size for d, _ in ref])
    assert counts.mean() == pytest.approx(ref_counts.mean(), rel=0.03)
    # rays of one link are not independent (clusters): compare per-link statistics
    assert ks_2samp(counts, ref_counts).pvalue > 1e-3
    spread = [np.mean(d - s0) for (d, _), s0 in zip(many, starts)]
    assert ks_2samp(spread, [np.mean(d) for d, _ in ref]).pvalue > 1e-3
    # the power-delay profile: each link's energy share per 10 ns of excess delay
    bins = np.arange(0, 160e-9, 10e-9)

    def profile(rows):
        return np.mean([np.histogram(d, bins, weights=w / w.sum())[0] for d, w in rows], axis=0)
    got = profile([(d - s0, g ** 2) for (d, g), s0 in zip(many, starts)])
    want = profile(ref)
    assert np.abs(got - want).max() < 0.01
    # random polarity, and the links independent of each other
    signs = np.concatenate([np.sign(g) for _, g in many])
    assert abs(signs.mean()) < 0.02
    assert abs(np.corrcoef(counts[:-1], counts[1:])[0, 1]) < 0.06
    # the one-link form is the one-link case
    a = diffuse_paths(np.random.default_rng(9), cm, 1e-8, 1.0)
    b = diffuse_paths_many(np.random.default_rng(9), cm, [1e-8], [1.0])[0]
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_scatterers_of_many_links_at_once_lie_on_their_own_ellipsoids():
    from common.propagation.radio import diffuse_points_many
    room = Room()
    rng = np.random.default_rng(4)
    txs = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.6], [3.0, 5.9, 0.3]])
    rx = np.array([3.7, 2.2, 0.1])
    d = np.linalg.norm(rx - txs, axis=1)
    lengths = [d[0] + np.array([0.01, 0.5]), np.array([]), d[2] + np.array([0.2, 1.0, 200.0])]
    got = diffuse_points_many(rng, txs, np.repeat(rx[None], 3, 0), lengths, room)
    assert [len(q) for q in got] == [2, 0, 3]
    for tx, q, ls in zip(txs, got, lengths):
        for p, length in zip(q, ls):
            if length > 100:                     # wholly outside the room: none
                assert np.isnan(p).all()
                continue
            assert room.contains(p)
            assert np.linalg.norm(p - tx) + np.linalg.norm(p - rx) == pytest.approx(length, abs=1e-9)


def test_phase_ramps_from_their_factors_equal_the_exponentials():
    # the frames' fractional delays and the paths' delay sums take exp(-j 2 pi tau f) on a
    # uniform grid from a few exponentials per row; against the direct ones, on baseband grids
    # of odd, even and fast lengths (FFT order: the increasing grid shifted back)
    from common.propagation.channel import _grid, _phasors
    fe = FrontEnd(fs_hz=10e9, carrier_hz=6.85e9)
    tau = np.arange(0, 1000, 37) / (1000 * fe.fs_hz)
    for n in (777, 2079, 2080, 4096):
        direct = np.exp(-2j * np.pi * fe.grid(n) * tau[:, None])
        got = np.fft.ifftshift(_phasors(tau, _grid(fe, n, shifted=True)), axes=-1)
        assert got.shape == direct.shape
        assert np.abs(got - direct).max() < 1e-14


def test_noise_level_matches_n0_and_filter():
    n0 = 1e-20
    rng = np.random.default_rng(3)
    n = 1 << 18
    x = filtered_noise(rng, n, FE, n0)
    f = np.fft.rfftfreq(n, 1 / FE.fs_hz)
    expected = n0 / 2 * FE.fs_hz * np.mean(FE.response(f) ** 2)
    # the variance estimate over n correlated samples: 2 % is ~10 sigma here
    assert np.var(x) == pytest.approx(expected, rel=0.02)


def test_es_over_n0_definition():
    cfg = RadioConfig(channel_model="none")
    link = build_link(np.random.default_rng(0), np.array([0.1, 0.1, 2.9]), np.array([3.0, 3.0, 0.1]),
                      PULSE, anchor_symbols(8, 1), cfg, None)
    es = symbol_energy(link, FE)
    # energy of the direct path alone: gain^2 times the filtered pulse energy
    tmpl = pulse_template(PULSE, FE, PS.basis.duration_s, 64)
    assert es == pytest.approx(link.paths[0].gain ** 2 * np.sum(tmpl ** 2) / FE.fs_hz, rel=1e-3)


def test_clock_offset_and_drift_shift_symbols():
    ts = 60e-9
    link = Link(PULSE, [direct_path(np.zeros(3), np.array([3.0, 0, 0]))], np.ones(40))
    drift, offset = 5e-5, 1.3e-9          # exaggerated drift so the shift is many samples
    fr = synthesize_frame([link], FE, 41 * 2400, ts, clock=Clock(offset, drift))
    t0 = mf_peak_s(fr[:2400])
    t39 = mf_peak_s(fr[39 * 2400:40 * 2400 + 200]) + 39 * 2400 / FE.fs_hz
    d = 3.0 / C_M_S
    assert t0 == pytest.approx(d + offset, abs=0.05 / FE.fs_hz)
    assert t39 - 39 * ts == pytest.approx(d + offset + drift * 39 * ts, abs=0.1 / FE.fs_hz)


def test_quantize_levels():
    x = np.random.default_rng(1).standard_normal(10000)
    q = quantize(x, 4, 4.0)
    assert len(np.unique(q)) <= 16
    assert np.max(np.abs(q - np.clip(x, -4, 4))) <= 8 / 16


def test_frames_are_deterministic_for_a_seed():
    cfg = RadioConfig(n_symbols=8)
    def make(seed):
        rng = np.random.default_rng(seed)
        link = build_link(rng, np.array([0.1, 0.1, 2.9]), np.array([2.0, 3.0, 0.1]), PULSE,
                          anchor_symbols(8, 3), cfg, Room())
        return synthesize_frame([link], FE, cfg.frame_samples, cfg.symbol_period_s,
                                n0_w_per_hz=1e-22, rng=rng)
    np.testing.assert_array_equal(make(5), make(5))
    assert not np.array_equal(make(5), make(6))


def test_factored_delay_sum_equals_the_direct_sum():
    from common.propagation.channel import Link, Path as RayPath, _delay_sum
    rng = np.random.default_rng(5)
    f = np.fft.rfftfreq(8192, 1 / 40e9)
    resp = lambda f: np.exp(-f / 20e9) * np.exp(-2j * np.pi * f * 0.3e-9)   # noqa: E731
    paths = [RayPath(float(d), float(g), resp if i == 2 else None)
             for i, (d, g) in enumerate(zip(rng.uniform(10e-9, 60e-9, 9), rng.normal(size=9)))]
    link = Link(paths=tuple(paths), pulse_spectrum=None, symbols=np.ones(1), tx_offset_s=0.0,
                diffuse_delays_s=np.zeros(0), diffuse_gains=np.zeros(0))
    direct = sum(p.gain * np.exp(-2j * np.pi * f * (p.delay_s - 5e-9)) * (1 if p.response is None else p.response(f))
                 for p in paths)
    got = _delay_sum(link, f, 5e-9)
    assert np.max(np.abs(got - direct)) < 1e-10 * np.max(np.abs(direct))


def test_diffuse_scatterers_lie_on_their_delay_ellipsoid_inside_the_room():
    from common.propagation.radio import diffuse_scatterers
    room = Room()
    tx, rx = np.array([0.1, 0.1, 2.9]), np.array([3.7, 2.2, 0.1])
    d = np.linalg.norm(rx - tx)
    lengths = d + np.array([0.01, 0.3, 1.0, 3.0])
    pts = diffuse_scatterers(np.random.default_rng(2), tx, rx, lengths, room)
    for q, length in zip(pts, lengths):
        assert q is not None and room.contains(q)
        assert np.linalg.norm(q - tx) + np.linalg.norm(q - rx) == pytest.approx(length, abs=1e-9)
    # an ellipsoid that lies wholly outside the room has no scatterer
    far = diffuse_scatterers(np.random.default_rng(2), tx, rx, np.array([d + 200.0]), room)
    assert far == [None]
