"""Slab and body responses: known answers and bounds."""

import numpy as np
import pytest

from common.propagation.body import BodyScreen, body_response, fresnel_aperture
from common.propagation.materials import Layer, cole_cole, itu_permittivity, slab_transmission, stack_transmission
from common.propagation.scene import Body, Scene, Slab, crossed_slabs, link_response, paths_crossings, segment_crossings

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
