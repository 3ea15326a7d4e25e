"""Slab and body responses: known answers and bounds."""

import numpy as np
import pytest

from common.propagation.body import BodyScreen, body_response, fresnel_aperture
from common.propagation.materials import Layer, cole_cole, itu_permittivity, slab_transmission, stack_transmission
from common.propagation.scene import (Body, Scene, Slab, crossed_slabs, link_response, path_response, paths_crossings,
                                     segment_crossings)

F = np.linspace(3.1e9, 10.6e9, 301)
C = 299_792_458.0


def test_air_layer_is_transparent_and_lossless_slab_single_pass_is_pure_delay():
    # a lossless dielectric in the single-pass model: |H| = 1, phase = -2 pi f (n - 1) t / c
    from common.propagation import materials
    materials.ITU_P2040["_lossless_test"] = (4.0, 0.0, 0.0, 0.0)
    try:
        h = slab_transmission(F, "_lossless_test", 0.1, multiple_reflections=False)
        np.testing.assert_allclose(np.abs(h), 1.0, atol=1e-12)
        np.testing.assert_allclose(np.angle(h * np.exp(2j * np.pi * F * (2 - 1) * 0.1 / C)), 0, atol=1e-9)
        # with interfaces it conserves energy: |T|^2 <= 1, with Fabry-Perot ripple
        ht = slab_transmission(F, "_lossless_test", 0.1)
        assert np.all(np.abs(ht) <= 1 + 1e-12) and np.ptp(np.abs(ht)) > 0.05
    finally:
        del materials.ITU_P2040["_lossless_test"]


def test_thicker_slabs_attenuate_more_and_reference_losses():
    for m in ("wood", "brick", "concrete"):
        a = [np.mean(-20 * np.log10(np.abs(slab_transmission(F, m, t)))) for t in (0.05, 0.1, 0.2)]
        assert a[0] < a[1] < a[2]
    # ITU-R P.2040 ([P.2040]): 10 cm concrete ~10/16/21 dB at 3.5/6.5/10 GHz (single-pass slab loss)
    for f, ref in ((3.5e9, 10), (6.5e9, 16), (10e9, 21)):
        att = -20 * np.log10(np.abs(slab_transmission(np.array([f]), "concrete", 0.1)))[0]
        assert att == pytest.approx(ref, abs=2.5)


@pytest.fixture
def lossless4():
    from common.propagation import materials
    materials.ITU_P2040["_lossless4"] = (4.0, 0.0, 0.0, 0.0)
    yield "_lossless4"
    del materials.ITU_P2040["_lossless4"]


def test_oblique_slab_known_answers(lossless4):
    # normal incidence: the closed form equals the transfer-matrix stack, for both polarizations
    for m in ("brick", "wood", "concrete"):
        ref = stack_transmission(F, [Layer(m, 0.2)])
        for w in (0.0, 1.0):
            np.testing.assert_allclose(slab_transmission(F, m, 0.2, te_weight=w), ref, atol=1e-12)
    # a lossless slab in one pass at 60 degrees: a pure delay of d (sqrt(eps - sin^2) - cos) / c,
    # shorter than (n - 1) times the slanted chord (the wave refracts towards the normal)
    th = np.deg2rad(60.0)
    h = slab_transmission(F, lossless4, 0.1, multiple_reflections=False, cos_incidence=np.cos(th))
    delay = 0.1 * (np.sqrt(4.0 - np.sin(th) ** 2) - np.cos(th)) / C
    np.testing.assert_allclose(np.abs(h), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.angle(h * np.exp(2j * np.pi * F * delay)), 0, atol=1e-9)
    assert delay * C < (2 - 1) * 0.1 / np.cos(th) * 0.75
    # TM at Brewster's angle (tan = n): no interface reflection, so |T| = 1 with reflections on
    brewster = np.arctan(2.0)
    tm = slab_transmission(F, lossless4, 0.1, cos_incidence=np.cos(brewster), te_weight=0.0)
    np.testing.assert_allclose(np.abs(tm), 1.0, atol=1e-9)
    te = slab_transmission(F, lossless4, 0.1, cos_incidence=np.cos(brewster), te_weight=1.0)
    assert np.all(np.abs(te) <= 1 + 1e-12) and np.min(np.abs(te)) < 0.8
    # a lossy wall: TE loses more at a steep angle than at normal incidence; TM less
    att = lambda c, w: np.mean(-20 * np.log10(np.abs(slab_transmission(F, "brick", 0.25, cos_incidence=c,
                                                                       te_weight=w))))
    assert att(0.5, 1.0) > att(1.0, 1.0) + 2.0 > att(0.5, 0.0) + 2.0
    with pytest.raises(ValueError):
        slab_transmission(F, "brick", 0.25, cos_incidence=0.0)


def test_incidence_polarization_split_of_vertical_antennas():
    wall = Slab(material="brick", p0=(2.0, -5.0), p1=(2.0, 5.0), thickness=0.2, height=10.0)
    sc = Scene(slabs=(wall,))
    # climbing straight at the wall's face: the vertical field lies in the plane of incidence (TM)
    (_, up), = crossed_slabs(np.array([1.0, 0.0, 0.0]), np.array([3.0, 0.0, 2.0]), sc)
    assert up.te_weight == pytest.approx(0.0, abs=1e-12)
    assert up.cos_incidence == pytest.approx(np.cos(np.deg2rad(45.0)))
    # climbing and slanting: a mix; the slab's response is the weighted sum
    (_, mix), = crossed_slabs(np.array([1.0, 0.0, 0.0]), np.array([3.0, 2.0, 2.0]), sc)
    assert 0.0 < mix.te_weight < 1.0
    h = link_response(F, np.array([1.0, 0.0, 0.0]), np.array([3.0, 2.0, 2.0]), sc)
    ref = slab_transmission(F, "brick", 0.2, cos_incidence=mix.cos_incidence, te_weight=mix.te_weight)
    np.testing.assert_allclose(h, ref, rtol=1e-3, atol=1e-6)


def test_tissue_permittivity_and_muscle_loss():
    eps = cole_cole("muscle", np.array([3.1e9, 6.5e9, 10e9]))
    assert np.all(eps.real > 40) and np.all(eps.real < 60) and np.all(eps.imag < 0)
    # Gabriel et al. 1996 muscle ([Gabriel]): about 5, 14, 26 dB/cm at 3.1, 6.5, 10 GHz
    per_cm = [-20 * np.log10(np.abs(stack_transmission(np.array([f]), [Layer("muscle", 0.01)],
                                                       multiple_reflections=False)))[0]
              for f in (3.1e9, 6.5e9, 10e9)]
    np.testing.assert_allclose(per_cm, [5, 14, 26], rtol=0.35)
    with pytest.raises(ValueError):
        itu_permittivity("cheese", F)


def test_fresnel_aperture_limits_and_body_shadow():
    assert fresnel_aperture(np.array([-np.inf]), np.array([np.inf]))[0] == pytest.approx(1.0)
    near = body_response(F, BodyScreen(0.35, 0.35, -0.225, 0.225, -np.inf, 0.95, 0.28, 0.14))
    far = body_response(F, BodyScreen(1.0, 1.0, -0.225, 0.225, -np.inf, 0.95, 0.28, 0.14))
    miss = body_response(F, BodyScreen(1.0, 1.0, 0.5, 0.95, -np.inf, 0.95, 0.0, 0.14))
    att = lambda h: np.mean(-20 * np.log10(np.abs(h)))
    assert att(near) > 40 and att(far) > 15 and att(near) > att(far)
    assert att(miss) < 1.0


def test_an_edge_is_its_geometric_optics_field_plus_its_wave_with_the_delay_taken_out():
    # the decomposition the smoothed body responses rest on: the half aperture from nu to
    # +inf is GO + s G(|nu|) exp(-j pi nu^2 / 2), G = H exp(j pi nu^2 / 2) slowly varying
    from common.propagation.body import _half_aperture
    nu = np.r_[-np.logspace(-3, 2.5, 200)[::-1], 0.0, np.logspace(-3, 2.5, 200)]
    v = np.abs(nu)
    g = _half_aperture(v, True) * np.exp(0.5j * np.pi * v ** 2)
    direct = _half_aperture(nu, True)
    rebuilt = (nu < 0) + np.where(nu < 0, -1.0, 1.0) * g * np.exp(-0.5j * np.pi * nu ** 2)
    np.testing.assert_allclose(rebuilt, direct, rtol=0, atol=1e-12)
    # |G| falls as |(1 + j) / 2| / (pi v) without turning: its phase moves by under 0.8 rad
    # over five decades of v (H's by pi v^2 / 2 more)
    far = v > 30
    np.testing.assert_allclose(np.abs(g[far]), 1 / (np.sqrt(2) * np.pi * v[far]), rtol=2e-3)
    assert np.ptp(np.unwrap(np.angle(g[nu >= 0]))) < 0.8


def test_a_screen_beside_the_line_of_sight_is_kirchhoffs_separable_aperture():
    # unblocked thin screens (no creeping, no chord): E / E0 = Kx + Ky - Kx Ky with
    # K = 1 - A, A the Fresnel aperture over the screen's extent on that axis
    f = np.linspace(1e9, 16e9, 97)
    lam = C / f
    for d1, d2, xlo, xhi, ylo, yhi in [(1.0, 2.0, 0.05, 0.5, -0.3, 1.2), (0.4, 0.6, -0.6, -0.02, -np.inf, 1.5),
                                       (2.0, 0.3, -0.2, 0.2, 0.1, 0.9), (1.5, 1.5, 0.3, 2.0, -np.inf, -0.05)]:
        scr = BodyScreen(d1, d2, xlo, xhi, ylo, yhi, 0.0, 0.0)
        k = np.sqrt(2 * (d1 + d2) / (lam * d1 * d2))
        kx = 1 - fresnel_aperture(xlo * k, xhi * k)
        ky = 1 - fresnel_aperture(ylo * k, yhi * k)
        np.testing.assert_allclose(body_response(f, scr), kx + ky - kx * ky, rtol=0, atol=1e-12)


def test_the_smoothed_body_responses_are_the_exact_ones_on_random_links():
    # every posture, links through and beside the body (deep shadow included, where the wave
    # over the head arrives ns late and the response itself cannot be interpolated)
    from common.emulation.frontend import BODY_STEP, interpolated_responses
    from common.propagation.body import body_responses, body_responses_smoothed
    from common.propagation.scene import body_screen
    from common.propagation.smooth import smooth_response
    rng = np.random.default_rng(5)
    f = np.sort(6.85e9 + np.fft.fftfreq(2079, 1 / 10e9))
    band = (f >= 3.1e9) & (f <= 10.6e9)
    screens = []
    for posture in ("standing", "sitting", "lying"):
        body = Body(id="v", position=(5.0, 5.0), posture=posture, heading_deg=float(rng.uniform(0, 180)))
        while len(screens) < 40 * ("standing", "sitting", "lying").index(posture) + 40:
            a = np.r_[rng.uniform(3, 7, 2), rng.uniform(0.1, 2.9)]
            b = 2 * np.r_[5.0 + rng.normal(0, 0.3), 5.0 + rng.normal(0, 0.3), rng.uniform(0.1, 1.5)] - a
            scr = body_screen(a, b, body)
            if scr is not None:
                screens.append(scr)
    exact = body_responses(f, screens)
    peak = np.abs(exact[:, band]).max(axis=1)
    assert np.median(20 * np.log10(peak)) < -3 and (20 * np.log10(peak)).min() < -25      # deep shadows among them
    smoothed = body_responses_smoothed(f, screens, step=BODY_STEP)
    err = np.abs(smoothed - exact)[:, band].max(axis=1) / peak
    assert err.max() < 1e-4 and np.median(err) < 1e-6
    # the waves through long chords (lying bodies) were left out as negligible, the short ones kept
    from common.propagation.body import _Edges
    edges = _Edges(screens)
    edges.prune_through(float(f.min()))
    assert 0 < edges.through.size < sum(s.chord_m > 0 for s in screens)
    # every through wave pruned leaves no row to interpolate: an empty set of responses
    assert smooth_response(lambda g: np.zeros((0, g.size), complex), f, step=BODY_STEP).shape == (0, f.size)
    # the whole response interpolated as it is (magnitude and unwrapped phase) misses by far more
    whole = smooth_response(lambda g: body_responses(g, screens), f, step=BODY_STEP)
    assert (np.abs(whole - exact)[:, band].max(axis=1) / peak).max() > 100 * err.max()
    # the synthesis's own path: a brick wall and a body on one path, the body alone on another
    from common.propagation.scene import path_crossings
    scene = Scene(slabs=(Slab(material="brick", p0=(4.0, 3.0), p1=(4.0, 7.0), thickness=0.25),),
                  bodies=(Body(id="v", position=(5.0, 5.0), posture="standing"),))
    paths = [(np.array([2.0, 5.1, 1.2]), np.array([7.5, 4.9, 0.3])),
             (np.array([5.0, 2.0, 1.0]), np.array([5.1, 7.0, 0.2]))]
    crossings = [path_crossings(p, scene) for p in paths]
    assert [len(c) for c in crossings] == [2, 1]
    got = interpolated_responses(f, crossings)
    for row, p in zip(got, paths):
        ref = path_response(f, p, scene)
        assert np.abs(row - ref)[band].max() / np.abs(ref[band]).max() < 5e-3


def test_the_wave_through_the_body_is_largest_near_the_grids_lowest_frequency():
    # what leaving a weak through-body wave out of the smoothed responses rests on
    from common.propagation.body import THROUGH_NEGLIGIBLE, body_transmissions
    chords = np.r_[np.linspace(0.0041, 0.2, 60), np.linspace(0.2, 1.8, 30)]
    for f in (np.sort(6.85e9 + np.fft.fftfreq(2079, 1 / 10e9)), np.linspace(3.1e9, 10.6e9, 500)):
        t = np.abs(body_transmissions(f, chords))
        assert np.all(t.max(axis=1) <= 1.6 * t[:, 0])
    t = np.abs(body_transmissions(np.array([1.85e9]), chords))[:, 0]
    assert t[chords < 0.3].min() > THROUGH_NEGLIGIBLE > t[chords > 0.5].max()


def test_scene_crossings():
    wall = Slab(material="brick", p0=(2.0, 0.0), p1=(2.0, 4.0), thickness=0.2)
    sc = Scene(slabs=(wall,), bodies=(Body(id="v", position=(4.0, 1.0), posture="standing"),))
    a, b = np.array([0.5, 1.0, 0.1]), np.array([5.5, 1.0, 0.1])
    (s, x), = crossed_slabs(a, b, sc)
    assert x.chord_m == pytest.approx(0.2) and x.cos_incidence == pytest.approx(1.0)
    assert x.thickness_m == pytest.approx(0.2)
    h = link_response(F, a, b, sc)
    assert np.mean(-20 * np.log10(np.abs(h))) > 20           # wall and body on the way
    assert crossed_slabs(np.array([0.5, 5.0, 0.1]), np.array([1.5, 5.0, 0.1]), sc) == []
    with pytest.raises(ValueError, match="unknown material"):
        Slab(material="cheese", p0=(0, 0), p1=(1, 0), thickness=0.1)


def test_segment_crossings_batch_known_answers():
    # one wall along y at x = 2 (0.2 m thick, 0..4 m long, 2.5 m high), a standing body at (4, 1)
    wall = Slab(material="brick", p0=(2.0, 0.0), p1=(2.0, 4.0), thickness=0.2)
    body = Body(id="v", position=(4.0, 1.0), posture="standing")
    sc = Scene(slabs=(wall,), bodies=(body,))
    theta = np.deg2rad([0.0, 30.0, 60.0])
    a = np.array([[2 - 1.5 * np.cos(t), 2 - 1.5 * np.sin(t), 1.0] for t in theta]
                 + [[1.0, 5.0, 1.0],                 # past the wall's end
                    [1.0, 2.0, 3.0],                 # over its top
                    [2.05, 0.5, 1.0],                # inside it, running along it
                    [0.5, 1.0, 1.0]])                # through the wall and the body
    b = np.array([[2 + 1.5 * np.cos(t), 2 + 1.5 * np.sin(t), 1.0] for t in theta]
                 + [[3.0, 5.0, 1.0], [3.0, 2.0, 3.0], [2.05, 3.5, 1.0], [5.5, 1.0, 1.0]])
    hits = segment_crossings(a, b, sc)
    for t, h in zip(theta, hits[:3]):                       # slanted chord t / cos(theta), no body
        (obj, x), = h
        assert obj is wall and x.chord_m == pytest.approx(0.2 / np.cos(t))
        assert x.cos_incidence == pytest.approx(np.cos(t)) and x.thickness_m == pytest.approx(0.2)
        assert x.te_weight == pytest.approx(1.0)              # level link, vertical antennas: all TE
    assert hits[3] == [] and hits[4] == []
    (obj, x), = hits[5]                                     # running inside the wall: grazing
    assert x.chord_m == pytest.approx(3.0) and x.cos_incidence == pytest.approx(0.05)
    assert [type(o).__name__ for o, _ in hits[6]] == ["Slab", "Body"]
    assert hits[6][1][1].chord_m > 0                        # the line of sight goes through the torso
    # a polyline's legs are tested together and its hits kept in leg order
    (first, _), (second, _) = paths_crossings([(a[6], np.array([3.0, 1.0, 1.0]), b[6])], sc)[0]
    assert first is wall and second is body
