"""The epoch's scene work done at once equals the link-by-link computation exactly: the links
of an epoch drawn one by one and finished together, the slab transmissions of many rays, the
crossings' responses of many paths."""

from functools import partial

import numpy as np
import pytest

from common.edge.pulse_library import load_pulse_set
from common.emulation.frontend import _scatter_room, _scene_responses, simulate_epoch
from common.propagation.channel import Clock, Room
from common.propagation.materials import ITU_P2040, slab_transmission, slab_transmissions
from common.propagation.radio import (AnchorPulse, RadioConfig, anchor_symbols, build_link, draw_link,
                                      finish_links)
from common.propagation.scene import (Body, Scene, Slab, crossings_response, crossings_responses,
                                      paths_crossings, slab_reflections, wall_keys)

CFG = RadioConfig(symbol_period_s=90e-9)
SITE = Room((14.0, 14.0, 4.0), (0.0, 0.0, 0.0), {"x0": 0.0, "x1": 0.0, "y0": 0.0, "y1": 0.0, "z0": -0.8, "z1": 0.0})
CORNERS = [(4.0, 4.0), (10.0, 4.0), (10.0, 10.0), (4.0, 10.0)]
SCENE = Scene(slabs=tuple(Slab(kind="wall", material=m, p0=CORNERS[k], p1=CORNERS[(k + 1) % 4], height=3.0,
                               thickness=t) for k, (m, t) in enumerate([("concrete", 0.22), ("brick", 0.15),
                                                                        ("concrete", 0.22), ("wood", 0.04)]))
              + (Slab(kind="rubble", material="concrete", p0=(6.0, 8.0), p1=(7.0, 8.6), height=1.2, thickness=0.15),),
              bodies=(Body(id="v", position=(7.5, 6.0), posture="standing"),
                      Body(id="w", position=(5.5, 8.5), posture="lying")))
ANCHORS = np.array([[1.0, 1.5, 1.5], [13.0, 2.0, 0.4], [12.5, 12.5, 1.8], [1.5, 12.0, 1.0], [7.0, 1.0, 0.3]])
ROBOT = np.array([6.2, 7.1, 0.3])


def test_slab_transmissions_are_the_one_ray_transmissions_row_by_row():
    f = np.linspace(0.5e9, 12e9, 97)
    rng = np.random.default_rng(5)
    for material in sorted(ITU_P2040):
        c = np.r_[1.0, 0.05, rng.uniform(0.05, 1.0, 6)]
        te = np.r_[1.0, 0.0, 0.5, rng.uniform(0, 1, 5)]
        rows = slab_transmissions(f, material, 0.17, c, te)
        for i in range(len(c)):
            one = slab_transmission(f, material, 0.17, cos_incidence=float(c[i]), te_weight=float(te[i]))
            assert np.array_equal(rows[i], one), material



def test_slab_transmissions_of_mixed_slabs_are_the_one_ray_transmissions_row_by_row():
    f = np.linspace(0.5e9, 12e9, 97)
    rng = np.random.default_rng(6)
    mats = [str(m) for m in rng.choice(sorted(ITU_P2040), 12)]
    d = rng.uniform(0.0005, 1.0, 12)
    c, te = rng.uniform(0.02, 1.0, 12), rng.uniform(0, 1, 12)
    rows = slab_transmissions(f, mats, d, c, te)
    for i in range(12):
        one = slab_transmission(f, mats[i], float(d[i]), cos_incidence=float(c[i]), te_weight=float(te[i]))
        assert np.array_equal(rows[i], one), mats[i]
    with pytest.raises(ValueError, match="one material"):
        slab_transmissions(f, mats[:3], d[:3], c[:4], te[:4])

def test_crossings_responses_are_the_path_by_path_products():
    legs = [np.array([a, ROBOT]) for a in ANCHORS] + [np.array([ANCHORS[0], [7.0, 9.0, 1.0], ROBOT])]
    crossings = [c for c in paths_crossings(legs, SCENE) if c]
    assert len(crossings) >= 4 and any(len(c) >= 2 for c in crossings)
    f = np.linspace(3e9, 10e9, 50)
    both = crossings_responses(f, crossings)
    for row, c in zip(both, crossings):
        assert np.array_equal(row, crossings_response(f, c))


def test_links_finished_together_equal_links_built_one_by_one():
    ps = load_pulse_set(8)
    kw = dict(reflectors=partial(slab_reflections, scene=SCENE), scatter_room=_scatter_room(SITE, SCENE))
    obstruction, walls = partial(_scene_responses, scene=SCENE), partial(wall_keys, scene=SCENE)
    for seed in (0, 1):
        args = [(AnchorPulse(ps, i), anchor_symbols(CFG.n_symbols, 1000 + i)) for i in range(len(ANCHORS))]
        rng = np.random.default_rng(seed)
        one = [build_link(rng, a, ROBOT, p, s, CFG, SITE, obstruction=obstruction, walls=walls, **kw)
               for a, (p, s) in zip(ANCHORS, args)]
        rng = np.random.default_rng(seed)
        drafts = [draw_link(rng, a, ROBOT, p, s, CFG, SITE, scene_tested=True, walls_tested=True, **kw)
                  for a, (p, s) in zip(ANCHORS, args)]
        together = finish_links(drafts, obstruction, walls)
        f = np.linspace(3e9, 10e9, 40)
        for x, y in zip(one, together):
            assert [(p.delay_s, p.gain, p.kind) for p in x.paths] == [(p.delay_s, p.gain, p.kind) for p in y.paths]
            for p, q in zip(x.paths, y.paths):
                assert (p.response is None) == (q.response is None)
                if p.response is not None:
                    assert np.array_equal(p.response(f), q.response(f))
            assert np.array_equal(x.diffuse_delays_s, y.diffuse_delays_s)
            assert np.array_equal(x.diffuse_gains, y.diffuse_gains)
            assert [(k, list(d), list(g)) for k, d, g in x.diffuse_through] == \
                   [(k, list(d), list(g)) for k, d, g in y.diffuse_through]
        assert any(lk.diffuse_through for lk in together)


def test_an_epoch_synthesized_at_once_is_reproducible_and_crosses_the_scene():
    ps = load_pulse_set(8)
    pulses = [AnchorPulse(ps, i) for i in range(len(ANCHORS))]
    syms = [anchor_symbols(CFG.n_symbols, 1000 + i) for i in range(len(ANCHORS))]
    run = [simulate_epoch(np.random.default_rng(3), ROBOT, ANCHORS, pulses, syms, CFG, SITE, SCENE, Clock(),
                          snr_db=30.0)[0] for _ in range(2)]
    for a, b in zip(*run):
        assert np.array_equal(a, b)
    bare = simulate_epoch(np.random.default_rng(3), ROBOT, ANCHORS, pulses, syms, CFG, SITE, None, Clock(),
                          snr_db=30.0)[0]
    assert not np.array_equal(run[0][0], bare[0])


def test_body_responses_are_the_one_screen_responses_row_by_row():
    from common.propagation.body import body_response, body_responses
    from common.propagation.scene import body_screen
    rng = np.random.default_rng(11)
    screens = []
    for posture in ("standing", "sitting", "lying"):
        body = Body(id="v", position=(5.0, 5.0), posture=posture, heading_deg=float(rng.uniform(0, 180)))
        for _ in range(30):
            a = np.r_[rng.uniform(0, 10, 2), rng.uniform(0.1, 2.0)]
            across = rng.normal(0, 0.3, 2)
            b = 2 * np.r_[5.0 + across[0], 5.0 + across[1], rng.uniform(0.1, 1.5)] - a   # through the body's box
            scr = body_screen(a, b, body)
            if scr is not None:
                screens.append(scr)
    assert len(screens) > 40
    assert any(s.chord_m > 0 for s in screens) and any(s.chord_m == 0 for s in screens)
    assert {s.sides_axis for s in screens} == {"x", "y"}
    assert any(not np.isfinite(s.y_lo_m) for s in screens)           # resting on the floor
    f = np.linspace(3e9, 10e9, 33)
    rows = body_responses(f, screens)
    for row, scr in zip(rows, screens):
        assert np.array_equal(row, body_response(f, scr))
