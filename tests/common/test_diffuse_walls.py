"""The diffuse tail through walls: a link into a closed building loses its later diffuse rays
through the walls as it loses its direct path (not only the rays of its first 10 ns)."""

import numpy as np
import pytest

from common.edge.pulse_library import load_pulse_set
from functools import partial

from common.emulation.frontend import _scatter_room, _scene_responses, simulate_epoch
from common.estimation.toa import get_estimator
from common.propagation.channel import C_M_S, Clock, Room
from common.propagation.materials import slab_transmission
from common.propagation.radio import AnchorPulse, RadioConfig, anchor_symbols, build_link, toa_context
from common.propagation.scene import Scene, Slab, wall_keys, wall_response

CFG = RadioConfig(symbol_period_s=90e-9)
# a roofless 6 x 6 m building of 22 cm concrete in a 14 x 14 x 4 m site, open sky
SITE = Room((14.0, 14.0, 4.0), (0.0, 0.0, 0.0), {"x0": 0.0, "x1": 0.0, "y0": 0.0, "y1": 0.0, "z0": -0.8, "z1": 0.0})
CORNERS = [(4.0, 4.0), (10.0, 4.0), (10.0, 10.0), (4.0, 10.0)]
BUILDING = Scene(slabs=tuple(Slab(kind="wall", material="concrete", p0=CORNERS[k], p1=CORNERS[(k + 1) % 4],
                                  height=3.0, thickness=0.22) for k in range(4)))
ANCHORS = np.array([[1.0, 1.5, 1.5], [13.0, 2.0, 0.4], [12.5, 12.5, 1.8], [1.5, 12.0, 1.0]])
ROBOT = np.array([6.2, 7.1, 0.3])


def test_wall_keys_bin_what_a_segment_crosses():
    keys = wall_keys(np.array([[1.0, 7.0, 1.0], [5.0, 5.0, 1.0]]), np.array([[7.0, 7.0, 1.0], [8.0, 8.0, 1.0]]),
                     BUILDING)
    assert keys[1] == ()                                          # inside the building
    (material, thickness, c, te), = keys[0]                       # through the west wall, level
    assert (material, thickness, te) == ("concrete", 0.22, 1.0)
    assert 0.9 < c <= 1.0                                         # the bin of normal incidence
    # over the top of the walls: nothing crossed
    assert wall_keys(np.array([[1.0, 7.0, 3.5]]), np.array([[7.0, 7.0, 3.5]]), BUILDING) == [()]
    f = np.linspace(3e9, 10e9, 8)
    np.testing.assert_allclose(wall_response(f, keys[0]), slab_transmission(f, "concrete", 0.22, cos_incidence=c))
    assert np.all(wall_response(f, ()) == 1)


def test_scatterers_stay_below_the_walls_under_an_open_sky():
    low = _scatter_room(SITE, BUILDING)
    assert low.size_m == (14.0, 14.0, 3.0)
    assert _scatter_room(Room(), BUILDING) == Room()              # a ceiling that reflects keeps the room


def test_the_diffuse_tail_into_a_concrete_building_is_attenuated_like_the_direct_path():
    ps = load_pulse_set(4)
    pulse = AnchorPulse(ps, 0)
    syms = anchor_symbols(CFG.n_symbols, 1000)
    scene_kw = dict(obstruction=partial(_scene_responses, scene=BUILDING), walls=partial(wall_keys, scene=BUILDING),
                    scatter_room=_scatter_room(SITE, BUILDING))
    f = np.linspace(CFG.front_end.f_lo_hz, CFG.front_end.f_hi_hz, 64)

    def tail_energy(link):
        early = sum(p.gain ** 2 * np.mean(np.abs(p.response(f)) ** 2) for p in link.paths if p.kind == "diffuse")
        late = sum(np.sum(g ** 2) * np.mean(np.abs(wall_response(f, key)) ** 2) for key, _, g in link.diffuse_through)
        return np.sum(link.diffuse_gains ** 2) + early + late

    for seed in range(4):
        free = build_link(np.random.default_rng(seed), ANCHORS[0], ROBOT, pulse, syms, CFG, SITE)
        into = build_link(np.random.default_rng(seed), ANCHORS[0], ROBOT, pulse, syms, CFG, SITE, **scene_kw)
        assert into.diffuse_through                                # the tail goes through the walls
        # every ray from outside crosses at least one 22 cm concrete wall (about -28 dB over the band)
        assert 10 * np.log10(tail_energy(into) / np.sum(free.diffuse_gains ** 2)) < -20.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_toas_into_a_concrete_building_find_the_direct_path(seed):
    # noise free: every link's ToA is its direct path, late by what the wall delays it
    # (0.2-0.4 m of air), not a diffuse ray metres later that passed the walls unattenuated
    ps = load_pulse_set(4)
    pulses = [AnchorPulse(ps, i) for i in range(4)]
    codes = [anchor_symbols(CFG.n_symbols, 1000 + i) for i in range(4)]
    ctx = [toa_context(p, c, CFG, ps.basis.duration_s) for p, c in zip(pulses, codes)]
    frames, delays = simulate_epoch(np.random.default_rng(seed), ROBOT, ANCHORS, pulses, codes, CFG, SITE,
                                    BUILDING, Clock(4e-9, 0.0), n0=0.0)
    est = get_estimator("dt_leading_edge")
    late_m = np.array([(est.estimate(fr, c).toa_s - 4e-9 - d) * C_M_S for fr, c, d in zip(frames, ctx, delays)])
    assert np.all((late_m > 0.1) & (late_m < 0.6)), late_m
