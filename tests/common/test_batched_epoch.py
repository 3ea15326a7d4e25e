"""The epoch's links done at once equal the link-by-link computation to the last bit: the
frames of every capture, the walls' reflections of every link, the room's single bounces,
the bodies' screens and shadows, the dirty template of several frames and the receiver's
matched filters and ToAs."""

from functools import partial

import numpy as np
import pytest

from common.edge.pulse_library import load_pulse_set
from common.emulation.frontend import _scatter_room, _scene_responses, simulate_epoch
from common.propagation.channel import (C_M_S, Clock, NoiseBank, Room, image_paths, synthesize_frame,
                                        synthesize_frames)
from common.propagation.radio import (AnchorPulse, anchor_symbols, draw_link, finish_links, n0_for_snr,
                                      toa_context)
from common.propagation.body import body_transmissions, creeping_decay, creeping_decays
from common.propagation.materials import Layer, stack_transmission, stack_transmissions
from common.propagation.scene import (Body, Scene, body_screen, body_screens, slab_reflections, slab_reflections_many,
                                     wall_keys)
from common.estimation.toa import (DtLeadingEdge, context_response, dt_objective, dt_objective_rows, get_estimator,
                                   prime_responses)
from tests.common.test_batched_synthesis import ANCHORS, CFG, ROBOT, SCENE, SITE      # a walled site with bodies

PULSES = load_pulse_set(8)


def _links(seed: int):
    """Links of the five anchors through the scene (crossing paths, rays through walls)."""
    kw = dict(reflectors=partial(slab_reflections, scene=SCENE), scatter_room=_scatter_room(SITE, SCENE))
    rng = np.random.default_rng(seed)
    drafts = [draw_link(rng, a, ROBOT, AnchorPulse(PULSES, i), anchor_symbols(CFG.n_symbols, 1000 + i), CFG, SITE,
                        tx_offset_s=1e-9 * i, scene_tested=True, walls_tested=True, **kw)
              for i, a in enumerate(ANCHORS)]
    return finish_links(drafts, partial(_scene_responses, scene=SCENE), partial(wall_keys, scene=SCENE))


@pytest.mark.parametrize("noise", ["none", "bank", "filtered"])
def test_the_frames_of_an_epoch_at_once_are_the_frames_one_capture_at_a_time(noise):
    links = _links(1)
    assert any(any(p.response is not None for p in lk.paths) for lk in links)
    assert any(lk.diffuse_through for lk in links)
    groups = [[links[0]], [links[1], links[2]], [], [links[3]], [links[4]]]   # one capture holds two anchors
    fe, n = CFG.front_end, CFG.frame_samples
    n0 = 0.0 if noise == "none" else n0_for_snr(links[0], CFG, 15.0)
    bank = NoiseBank(np.random.default_rng(9), fe, 1 << 16) if noise == "bank" else None
    clock = Clock(3.3e-9, 2e-6)
    kw = dict(clock=clock, n0_w_per_hz=n0, channel_span_s=CFG.channel_span_s, noise_bank=bank)
    rng = np.random.default_rng(4)
    one = [synthesize_frame(g, fe, n, CFG.symbol_period_s, rng=rng, **kw) for g in groups]
    rng = np.random.default_rng(4)
    together = synthesize_frames(groups, fe, n, CFG.symbol_period_s, rng=rng, **kw)
    assert len(together) == len(groups)
    for a, b in zip(one, together):
        assert a.shape == b.shape == (n,)
        assert np.array_equal(a, b)
    assert not np.any(together[2]) if noise == "none" else np.any(together[2])    # an empty capture: noise only
    assert np.max(np.abs(together[1])) > 0


def test_the_walls_reflections_of_every_link_at_once_are_the_link_by_link_reflections():
    rng = np.random.default_rng(21)
    f = np.linspace(3e9, 10e9, 64)
    txs = np.r_[ANCHORS, rng.uniform([-2, -2, 0.1], [16, 16, 3.5], (40, 3))]
    rxs = np.r_[np.repeat(ROBOT[None], len(ANCHORS), 0), rng.uniform([0.5, 0.5, 0.1], [13.5, 13.5, 3.0], (40, 3))]
    many = slab_reflections_many(txs, rxs, SCENE)
    assert len(many) == len(txs) and sum(len(m) for m in many) > 20
    for tx, rx, got in zip(txs, rxs, many):
        want = slab_reflections(tx, rx, SCENE)
        assert [(p.delay_s, p.gain, p.kind) for p in want] == [(p.delay_s, p.gain, p.kind) for p in got]
        for p, q in zip(want, got):
            assert np.array_equal(p.via[0], q.via[0])
            assert np.array_equal(p.response(f), q.response(f))
    assert slab_reflections_many(txs, rxs, Scene()) == [[] for _ in txs]


def test_the_rooms_single_bounces_are_mirror_images():
    room = Room((7.0, 5.0, 3.0), (1.0, -2.0, 0.5), {"x0": 0.6, "x1": 0.5, "y0": 0.4, "y1": 0.3, "z0": 0.2, "z1": 0.1})
    rng = np.random.default_rng(3)
    for _ in range(200):
        tx = room.lo + rng.uniform(-0.3, 1.3, 3) * room.size_m
        rx = room.lo + rng.uniform(0.0, 1.0, 3) * room.size_m
        paths = image_paths(tx, rx, room, order=1)
        assert [p.delay_s for p in paths] == sorted(p.delay_s for p in paths)
        for p in paths:
            name = p.kind.split(":")[1]
            ax, side = "xyz".index(name[0]), int(name[1])
            plane = (room.lo if side == 0 else room.hi)[ax]
            img = tx.copy()
            img[ax] = 2 * plane - tx[ax]
            d = np.linalg.norm(rx - img)
            assert p.delay_s == d / C_M_S
            assert p.gain == room.reflection[name] * d ** -1.0
            (q,) = p.via
            if 0 < (plane - img[ax]) / (rx[ax] - img[ax]) < 1:       # the bounce lies on the segment
                assert q[ax] == pytest.approx(plane, abs=1e-12)
                assert np.linalg.norm(tx - q) + np.linalg.norm(q - rx) == pytest.approx(d, rel=1e-12)


def test_the_dirty_template_of_several_frames_is_each_frames():
    rng = np.random.default_rng(8)
    ns, size = 120, 2400
    frames = rng.normal(size=(4, size)) + 1j * rng.normal(size=(4, size))
    symbols = [rng.choice([-1.0, 1.0], 20), None, rng.choice([-1.0, 1.0], 4), rng.choice([-1.0, 1.0], 20)]
    for da in (True, False):
        rows = dt_objective_rows(frames, ns, ns, da, symbols)
        for fr, sy, row in zip(frames, symbols, rows):
            assert np.array_equal(row, dt_objective(fr, ns, ns, da, sy))
    with pytest.raises(ValueError, match="too short"):
        dt_objective_rows(frames[:, :300], ns, ns, True, symbols)


def _epoch(seed: int, snr_db: float = 20.0):
    pulses = [AnchorPulse(PULSES, i) for i in range(len(ANCHORS))]
    syms = [anchor_symbols(CFG.n_symbols, 1000 + i) for i in range(len(ANCHORS))]
    frames, _ = simulate_epoch(np.random.default_rng(seed), ROBOT, ANCHORS, pulses, syms, CFG, SITE, SCENE,
                               Clock(4e-9, 0.0), snr_db=snr_db)
    ctxs = [toa_context(p, s, CFG, PULSES.basis.duration_s) for p, s in zip(pulses, syms)]
    return frames, ctxs


def test_the_receivers_work_on_every_link_at_once_is_each_links():
    frames, ctxs = _epoch(5)
    alone = [context_response(fr, c) for fr, c in zip(frames, ctxs)]
    primed = [context_response(fr, c) for fr, c in zip(frames, ctxs)]
    prime_responses(primed)
    for a, b, c in zip(alone, primed, ctxs):
        assert ("zb", id(c.template)) in b._memo                      # done at once, not when asked
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        assert np.array_equal(a.matched(c.template), b.matched(c.template))
        assert np.array_equal(a.envelope(c.template), b.envelope(c.template))
        assert a.noise_sigma(c.template) == b.noise_sigma(c.template)
    est = get_estimator("dt_leading_edge")
    assert isinstance(est, DtLeadingEdge)
    for responses in ([None] * len(frames), [context_response(fr, c) for fr, c in zip(frames, ctxs)]):
        many = est.estimate_many(frames, ctxs, responses)
        one = [est.estimate(fr, c, response=context_response(fr, c)) for fr, c in zip(frames, ctxs)]
        assert many == one
    toas = np.array([e.toa_s for e in one])
    assert np.all(np.isfinite(toas)) and np.ptp(toas) > 1e-9


def test_an_estimator_of_ones_own_overriding_estimate_is_asked_link_by_link():
    frames, ctxs = _epoch(6)

    class Shifted(DtLeadingEdge):
        def estimate(self, frame, ctx, response=None):
            e = super().estimate(frame, ctx, response)
            return type(e)(e.toa_s + 1e-9, e.coarse_s, e.peak, e.snr_db)

    base = DtLeadingEdge().estimate_many(frames, ctxs, [context_response(fr, c) for fr, c in zip(frames, ctxs)])
    got = Shifted().estimate_many(frames, ctxs, [context_response(fr, c) for fr, c in zip(frames, ctxs)])
    assert [g.toa_s for g in got] == [b.toa_s + 1e-9 for b in base]


def test_a_level_link_through_a_standing_bodys_centre_meets_its_whole_width():
    # a standing adult at (5, 5) facing east: 0.28 m deep along x, 0.45 m wide along y, 1.75 m
    # tall; a level link along y at 1 m passes through its axis, 3 m from either end
    body = Body(id="v", position=(5.0, 5.0), posture="standing", heading_deg=0.0)
    scr = body_screen(np.array([5.0, 2.0, 1.0]), np.array([5.0, 8.0, 1.0]), body)
    assert (scr.d1_m, scr.d2_m) == pytest.approx((3.0, 3.0))
    assert (scr.x_lo_m, scr.x_hi_m) == pytest.approx((-0.14, 0.14))      # its 0.28 m front to back, across the link
    assert (scr.y_lo_m, scr.y_hi_m) == pytest.approx((-1.0, 0.75))       # floor to head, from 1 m up
    assert scr.chord_m == pytest.approx(0.45) and scr.radius_m == pytest.approx(0.225)
    assert scr.sides_axis == "x"
    assert body_screen(np.array([7.0, 2.0, 1.0]), np.array([7.0, 8.0, 1.0]), body) is None     # 2 m to the side
    lying = Body(id="v", position=(5.0, 5.0), posture="lying", heading_deg=0.0)
    low = body_screen(np.array([5.0, 2.0, 0.1]), np.array([5.0, 8.0, 0.1]), lying)
    assert low.sides_axis == "y" and not np.isfinite(low.y_lo_m)        # it rests on the floor


def test_the_screens_of_many_links_and_bodies_at_once_are_the_one_link_screens():
    rng = np.random.default_rng(21)
    bodies = [Body(id=f"v{k}", position=tuple(rng.uniform(3, 7, 2)), posture=p, heading_deg=float(rng.uniform(0, 360)),
                   scale=float(rng.uniform(0.6, 1.3))) for k, p in enumerate(["standing", "sitting", "lying"] * 40)]
    a = np.c_[rng.uniform(0, 10, (120, 2)), rng.uniform(0.05, 3.0, 120)]
    b = 2 * np.array([[*bd.position, rng.uniform(0, 1.5)] for bd in bodies]) + rng.normal(0, 0.4, (120, 3)) - a
    b[:5, :2] = a[:5, :2]                                                   # vertical links: no body model
    boxes = [bd.box() for bd in bodies]
    many = body_screens(a, b, np.array([bx[0] for bx in boxes]), np.array([bx[1] for bx in boxes]),
                        np.array([bx[2] for bx in boxes]), np.array([bx[3] for bx in boxes]),
                        np.array([bd.posture == "lying" for bd in bodies]))
    one = [body_screen(a[k], b[k], bodies[k]) for k in range(len(bodies))]
    assert many == one
    assert all(s is None for s in one[:5])
    assert sum(s is not None for s in one) > 40 and sum(s is None for s in one) > 10


def test_the_body_and_stack_responses_of_several_rows_are_the_one_row_responses():
    f = np.linspace(1.85e9, 11.85e9, 261)
    chords = np.array([0.01, 0.2, 0.45, 0.6])
    rows = body_transmissions(f, chords)
    for row, ch in zip(rows, chords):
        assert np.array_equal(row, stack_transmission(f, [Layer("skin_dry", 0.002), Layer("muscle", ch - 0.004),
                                                           Layer("skin_dry", 0.002)]))
    assert np.all(np.abs(rows[1:]) < np.abs(rows[:-1]))                        # a longer chord absorbs more
    radius, d1, d2, shift = [0.1, 0.2, 0.3], [0.5, 1.0, 4.0], [2.0, 0.3, 4.0], [0.0, 0.05, -0.05]
    decays = creeping_decays(f, radius, d1, d2, shift)
    for k in range(3):
        assert np.array_equal(decays[k], creeping_decay(f, radius[k], d1[k], d2[k], shift[k]))
    assert np.all(np.abs(decays) <= 1.0)
    bricks = stack_transmissions(f, ["brick", "concrete"], [[0.1, 0.05], [0.02, 0.2]])
    for row, (d_brick, d_concrete) in zip(bricks, [(0.1, 0.02), (0.05, 0.2)]):
        assert np.array_equal(row, stack_transmission(f, [Layer("brick", d_brick), Layer("concrete", d_concrete)]))
