"""Link detection on synthesized links: the transfer-function estimate, the features and the likelihood test."""

from dataclasses import replace

import numpy as np
import pytest

from common.propagation.channel import Clock, Room
from common.detection.detector import (DetectorParams, GaussianClass, classify, fit_classes, log_likelihood_ratio,
                              peak_ratio_db)
from common.propagation.materials import slab_transmission
from common.edge.pulse_library import load_pulse_set
from common.propagation.radio import AnchorPulse, RadioConfig, anchor_symbols, toa_context
from common.edge.detector_file import default_detector
from common.emulation.frontend import simulate_epoch
from common.estimation.params import EpochGeometry
from common.estimation.receiver import process_epoch
from common.propagation.scene import Body, Scene, Slab
from common.estimation.toa import get_estimator

ROOM = Room()
H = 0.1
ANCHORS = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [0.1, 5.9, 2.9], [5.9, 5.9, 2.9]])
ROBOT = np.array([3.4, 2.6, H])
FREE = replace(RadioConfig(), channel_model="none", image_order=0)
DETECTOR = default_detector()
BOUNDS = (ROOM.lo, ROOM.hi)


def rig(cfg):
    ps = load_pulse_set(4)
    pulses = [AnchorPulse(ps, i) for i in range(4)]
    codes = [anchor_symbols(cfg.n_symbols, 1000 + i) for i in range(4)]
    return pulses, codes, [toa_context(p, c, cfg, ps.basis.duration_s) for p, c in zip(pulses, codes)]


def run(cfg, scene, seed=0, room=None, snr_db=None):
    pulses, codes, ctx = rig(cfg)
    rng = np.random.default_rng(seed)
    frames, _ = simulate_epoch(rng, ROBOT, ANCHORS, pulses, codes, cfg, room, scene, Clock(3e-9, 0.0),
                               snr_db=snr_db, n0=None if snr_db is not None else 0.0, diffuse_seed=seed)
    geometry = EpochGeometry.of(ANCHORS, np.zeros(4), cfg, H, BOUNDS)
    return process_epoch(frames, ctx, geometry, get_estimator("dt_leading_edge"), cfg, DETECTOR)


def slab_across(k: int, material: str, thickness: float, r: float = 0.8) -> Scene:
    u = (ANCHORS[k, :2] - ROBOT[:2]) / np.linalg.norm(ANCHORS[k, :2] - ROBOT[:2])
    n = np.array([-u[1], u[0]])
    at = ROBOT[:2] + r * u
    return Scene(slabs=(Slab(material=material, p0=tuple(at - 0.6 * n), p1=tuple(at + 0.6 * n),
                             thickness=thickness, height=2.8),))


def test_clear_free_space_link_has_no_excess_attenuation_linear_phase_and_no_stronger_peak():
    res = run(FREE, None)
    for ft in res.features:
        assert abs(ft.excess_att_db) < 0.5
        assert ft.phase_nl_rad < 0.05
        assert abs(ft.excess_delay_m) < 0.003
        assert ft.peak_ratio_db == pytest.approx(0.0, abs=0.1)
        assert not ft.human


def test_a_slab_on_a_free_space_link_shows_its_loss_and_its_delay():
    # a 25 cm brick wall across link 0: the estimate recovers the ITU-R P.2040 loss
    # over the detector band and the slab's excess delay; the other links stay clear
    res = run(FREE, slab_across(0, "brick", 0.25))
    ft = res.features[0]
    p = DETECTOR
    f = np.linspace(p.f_lo_hz, p.f_hi_hz, 400)
    u = ANCHORS[0] - ROBOT
    # the link climbs at the wall's face: it meets it at an angle, mostly TM for vertical antennas
    cos_t = np.linalg.norm(u[:2]) / np.linalg.norm(u)
    loss = np.mean(-20 * np.log10(np.abs(slab_transmission(f, "brick", 0.25, cos_incidence=cos_t,
                                                           te_weight=0.0))))
    assert ft.excess_att_db == pytest.approx(loss, abs=1.0)
    eps = 3.91
    # the delay through the slab against the air it replaces, for the wave refracted inside
    delay = 0.25 * (np.sqrt(eps - (1 - cos_t ** 2)) - cos_t)
    assert 0.7 * delay < ft.excess_delay_m < 1.3 * delay
    assert all(abs(f_.excess_att_db) < 0.5 for f_ in res.features[1:])


def test_peak_ratio_of_a_weak_first_arrival():
    fs, lead = 40e9, 16
    env = np.zeros(4000)
    env[1000 - lead] = 0.1          # first arrival at 25 ns
    env[1400 - lead] = 1.0          # a ten times stronger echo 10 ns later
    assert peak_ratio_db(env, fs, lead, 1000 / fs) == pytest.approx(20.0, abs=1e-9)
    assert peak_ratio_db(env, fs, lead, 1400 / fs) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError):
        peak_ratio_db(env, fs, lead, 1 / fs)


def test_likelihood_ratio_known_answers():
    eye = tuple(tuple(float(i == j) for j in range(4)) for i in range(4))
    a = GaussianClass("clear", False, (0.0, 0.0, 0.0, 0.0), eye)
    b = GaussianClass("body", True, (4.0, 0.0, 0.0, 0.0), eye)
    x = np.array([[2.0, 0, 0, 0], [4.0, 0, 0, 0], [0.0, 0, 0, 0]])
    # equal covariances: log LR = (mu_b - mu_a) . (x - mid), zero half way
    assert log_likelihood_ratio(x, (a, b)) == pytest.approx([0.0, 8.0, -8.0])
    conf, human = classify(4.0, 0.0, 0.0, DetectorParams(classes=(a, b), offset=0.0), 0.0)
    assert human and conf == pytest.approx(1 / (1 + np.exp(-8.0)))
    # the offset moves the operating point, not the ranking
    assert not classify(4.0, 0.0, 0.0, DetectorParams(classes=(a, b), offset=-9.0), 0.0)[1]


def test_fitted_classes_recover_means_and_keep_the_variance_floor():
    rng = np.random.default_rng(4)
    x = np.r_[rng.normal([0, 0.8, 0, 2.0], [1, 0.2, 1e-4, 0.5], (200, 4)),
              rng.normal([14, 0.3, 1.0, 5], [4, 0.2, 1.0, 3], (200, 4))]
    labels = ["clear"] * 200 + ["body"] * 200
    classes = fit_classes(x, labels, {"body"})
    clear, body = classes
    assert not clear.human and body.human
    assert clear.mean == pytest.approx([0, 0.8, 0, 2.0], abs=0.2)
    assert body.mean[0] == pytest.approx(14, abs=1.0)
    assert clear.cov[2][2] >= 0.03 ** 2            # the floor, not the 1e-4 m spread
    with pytest.raises(ValueError):
        fit_classes(x[:200], labels[:200], {"body"})


@pytest.mark.parametrize("case", ["clear", "wood_door", "body", "body_behind_concrete"])
def test_default_detector_on_room_links(case):
    # the default room (CM1 diffuse multipath, reflections) at 20 dB, seeds fixed:
    # a body 0.8 m from the robot on link 0 is found, alone or behind a 7.5 cm concrete
    # wall (a material the classes never saw), a door or nothing is not.  (The concrete
    # wall alone is called a body too: docs/detection.md, "Materials".)
    cfg = RadioConfig()
    u = (ANCHORS[0, :2] - ROBOT[:2]) / np.linalg.norm(ANCHORS[0, :2] - ROBOT[:2])
    at = ROBOT[:2] + 0.8 * u
    body = (Body(id="v", position=tuple(at), posture="standing",
                 heading_deg=float(np.degrees(np.arctan2(u[0], -u[1])))),)
    scene = {"clear": None, "wood_door": slab_across(0, "wood", 0.045),
             "body": Scene(bodies=body),
             "body_behind_concrete": Scene(slabs=slab_across(0, "concrete", 0.075, r=0.5).slabs,
                                           bodies=body)}[case]
    calls = [run(cfg, scene, seed, ROOM, 20.0).features[0].human for seed in range(8)]
    if case.startswith("body"):
        assert sum(calls) >= 7, calls
    else:
        assert not any(calls), calls


def test_expected_arrival_is_not_moved_by_a_slab_on_another_link():
    # the wall's link is judged against the fix of the others and found late; once it
    # is left out, the three links left fit exactly: link 0's lateness is then not
    # observed (NaN), rather than read as on time against a fix made with it, and
    # link 0 is not called a body
    res = run(FREE, slab_across(2, "brick", 0.25))
    assert not res.used[2] and res.features[2].excess_delay_m > 0.1
    assert np.isnan(res.features[0].excess_delay_m) and not res.features[0].human
    assert np.linalg.norm(res.fix.position_m - ROBOT) < 0.01


def test_unobserved_feature_is_scored_on_the_marginal():
    # correlated classes: the marginal over the three observed features drops the
    # delay's row and column, so the score is that of 3-D Gaussians, not of delay = 0
    cov = np.eye(4)
    cov[0, 2] = cov[2, 0] = 0.5
    a = GaussianClass("wall", False, (8.0, 0.2, 0.3, 1.0), tuple(map(tuple, cov)))
    b = GaussianClass("body", True, (12.0, 0.6, 1.5, 4.0), tuple(map(tuple, 4 * np.eye(4))))
    x = np.array([[8.0, 0.2, np.nan, 1.0], [8.0, 0.2, 0.0, 1.0]])
    llr = log_likelihood_ratio(x, (a, b))

    def logpdf(v, mean, c):
        d = v - mean
        return -0.5 * d @ np.linalg.solve(c, d) - 0.5 * np.linalg.slogdet(c)[1]
    keep = [0, 1, 3]
    want = (logpdf(x[0, keep], np.array(b.mean)[keep], (4 * np.eye(4))[np.ix_(keep, keep)])
            - logpdf(x[0, keep], np.array(a.mean)[keep], cov[np.ix_(keep, keep)]))
    assert llr[0] == pytest.approx(want)
    assert llr[0] < 0 and np.isfinite(llr[1])
    # a fit leaves rows with an unobserved feature out
    rng = np.random.default_rng(5)
    rows = rng.normal(size=(40, 4))
    rows[:5, 2] = np.nan
    (c,) = fit_classes(np.r_[rows, rows + 5], ["n"] * 40 + ["h"] * 40, {"h"})[:1]
    assert np.all(np.isfinite(c.mean))


def test_lateness_is_unobserved_when_the_fix_has_no_link_to_spare():
    # known height, three anchors: the fix fits every link exactly, so no link can be
    # judged against a fix without it; its lateness is NaN and it is still scored
    res = run(FREE, None)
    three = run_anchors([0, 1, 2])
    assert three.fix is not None
    for ft in three.features:
        assert np.isnan(ft.excess_delay_m) and not ft.human
    assert all(np.isfinite(ft.excess_delay_m) for ft in res.features)


def run_anchors(keep):
    """One free-space epoch with only the anchors ``keep``."""
    pulses, codes, ctx = rig(FREE)
    rng = np.random.default_rng(0)
    frames, _ = simulate_epoch(rng, ROBOT, ANCHORS[keep], [pulses[i] for i in keep], [codes[i] for i in keep],
                               FREE, None, None, Clock(3e-9, 0.0), n0=0.0, diffuse_seed=0)
    geometry = EpochGeometry.of(ANCHORS[keep], np.zeros(len(keep)), FREE, H, BOUNDS)
    return process_epoch(frames, [ctx[i] for i in keep], geometry, get_estimator("dt_leading_edge"), FREE, DETECTOR)


def test_detector_model_round_trips_through_a_file(tmp_path):
    from common.edge.detector_file import load_detector, save_detector
    shipped = DETECTOR
    path = tmp_path / "model.json"
    save_detector(shipped, path)
    assert load_detector(path) == shipped
    # a refitted model is what the robot then scores with: one that never calls a body
    never = replace(shipped, offset=-1e6)
    save_detector(never, path)
    loaded = load_detector(path)
    assert loaded.offset == -1e6
    cfg = RadioConfig()
    u = (ANCHORS[0, :2] - ROBOT[:2]) / np.linalg.norm(ANCHORS[0, :2] - ROBOT[:2])
    scene = Scene(bodies=(Body(id="v", position=tuple(ROBOT[:2] + 0.8 * u), posture="standing",
                               heading_deg=float(np.degrees(np.arctan2(u[0], -u[1])))),))
    pulses, codes, ctx = rig(cfg)
    calls = {}
    for name, det in (("shipped", shipped), ("loaded", loaded)):
        rng = np.random.default_rng(2)
        frames, _ = simulate_epoch(rng, ROBOT, ANCHORS, pulses, codes, cfg, ROOM, scene, Clock(3e-9, 0.0),
                                   snr_db=20.0, diffuse_seed=2)
        geometry = EpochGeometry.of(ANCHORS, np.zeros(4), cfg, H, BOUNDS)
        res = process_epoch(frames, ctx, geometry, get_estimator("dt_leading_edge"), cfg, det)
        calls[name] = res.features[0].human
    assert calls == {"shipped": True, "loaded": False}


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(features=["excess_att_db"]), "features"),
    (lambda d: d.pop("offset"), "'classes' and 'offset'"),
    (lambda d: d["classes"][0].update(mean=[0.0, 0.0]), "classes.0.mean"),
    (lambda d: d["classes"][1].update(cov=[[1, 0, 0, 0]] * 4), "classes.1.cov"),
    (lambda d: d["classes"][2]["cov"][0].__setitem__(0, -5.0), "not positive definite"),
    (lambda d: d["classes"][0].update(human="yes"), "classes.0.human"),
    (lambda d: d["classes"][1].update(label=d["classes"][0]["label"]), "appears twice"),
    (lambda d: [c.update(human=False) for c in d["classes"]], "one human and one not-human"),
    (lambda d: d.update(f_hi_hz=1e9), "f_hi_hz"),
    (lambda d: d.update(offset=float("nan")), "offset"),
    (lambda d: d.update(ofset=1.0), "unknown fields"),
    (lambda d: d.update(offset=[1.0]), "offset: must be a number"),
    (lambda d: d.update(classes=3), "classes: must be a list"),
])
def test_a_bad_detector_model_is_a_clear_error(tmp_path, edit, message):
    from common.edge.detector_file import load_detector
    import json
    d = DETECTOR.to_dict()
    edit(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=message) as err:
        load_detector(path)
    assert str(path) in str(err.value)


def test_an_unreadable_detector_model_names_the_file(tmp_path):
    from common.edge.detector_file import load_detector
    with pytest.raises(ValueError, match="cannot read"):
        load_detector(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_detector(tmp_path / "broken.json")


def test_the_linear_phase_fit_is_the_weighted_least_squares_line():
    # closed-form normal equations: the same slope and residual as the SVD solution
    from common.detection.detector import linear_phase_fit
    rng = np.random.default_rng(11)
    for _ in range(300):
        n = int(rng.integers(3, 400))
        f = np.sort(rng.uniform(3e9, 10e9, n))
        h = rng.uniform(0.01, 1, n) * np.exp(1j * (rng.uniform(-3, 3) * 2e-9 * np.pi * f + rng.normal(0, 0.3, n)))
        w, ph = np.abs(h), np.unwrap(np.angle(h))
        A = np.column_stack([np.ones_like(f), f - f.mean()])
        coef = np.linalg.lstsq(A * w[:, None], ph * w, rcond=None)[0]
        res = ph - A @ coef
        slope, rms = linear_phase_fit(f, h)
        assert np.isclose(slope, coef[1], rtol=1e-10, atol=1e-25)
        assert np.isclose(rms, np.sqrt(np.sum(w * res ** 2) / np.sum(w)), rtol=1e-10)
    # one weighted bin: no line through it is better than another, the SVD's is taken
    f = np.linspace(3e9, 4e9, 5)
    h = np.array([0, 0, 1j, 0, 0], complex)
    assert np.isfinite(linear_phase_fit(f, h)[1])


def test_the_phase_fits_and_stats_of_many_links_at_once_are_each_links_own():
    # one call for every link of an epoch (the links share the detector's band): each row as
    # alone, a singular row (one weighted bin) among them included
    from common.detection.detector import linear_phase_fit, linear_phase_fits, spectrum_stats, spectrum_stats_many
    rng = np.random.default_rng(12)
    f = np.linspace(3.5e9, 10e9, 161)
    h = rng.uniform(0.01, 1, (9, f.size)) * np.exp(1j * (rng.uniform(-3, 3, (9, 1)) * 2e-9 * np.pi * f
                                                          + rng.normal(0, 0.3, (9, f.size))))
    h[4] = 0
    h[4, 80] = 0.5j
    slopes, rms = linear_phase_fits(f, h)
    att, phase = spectrum_stats_many(f, h)
    for k in range(len(h)):
        assert np.allclose((slopes[k], rms[k]), linear_phase_fit(f, h[k]), rtol=1e-12, atol=1e-25)
        assert np.allclose((att[k], phase[k]), spectrum_stats(f, h[k]), rtol=1e-12)
    # a pure delay: its slope, and nothing around it
    tau = 3.3e-9
    slope, res = linear_phase_fits(f, np.exp(-2j * np.pi * f * tau)[None] * np.array([[1.0], [0.2]]))
    assert np.allclose(slope, -2 * np.pi * tau, rtol=1e-9) and np.all(res < 1e-9)


def test_the_transfer_functions_of_many_links_at_once_are_each_links_own():
    # a delayed pulse spectrum in each response: at once, each row is its one-link
    # transfer function, whose delay removed leaves a flat response; a ToA at the
    # response's edge is that link's error only
    from common.detection.detector import transfer_function, transfer_functions
    params, fs = default_detector(), 40e9
    spectra = [AnchorPulse(load_pulse_set(8), k) for k in range(3)]
    n = 4096
    freqs = np.fft.rfftfreq(n, 1 / fs)
    toas = [20e-9, 31.3e-9, 0.1e-9]
    ys = [np.fft.irfft(spectra[k](freqs) * np.exp(-2j * np.pi * freqs * toas[k]), n) * fs for k in range(3)]
    many = transfer_functions(ys, fs, toas, spectra, params)
    assert isinstance(many[2], ValueError)
    with pytest.raises(ValueError, match="edge"):
        transfer_function(ys[2], fs, toas[2], spectra[2], params)
    for k in range(2):
        f, h = transfer_function(ys[k], fs, toas[k], spectra[k], params)
        assert np.array_equal(many[k][0], f) and np.array_equal(many[k][1], h)
        strong = np.abs(spectra[k](f)) > 0.1 * np.abs(spectra[k](f)).max()
        assert np.allclose(h[strong], 1.0, atol=0.05)
