"""Walls, doors and rubble reflect as well as transmit: first-order image paths off the scene's slabs."""

import numpy as np
import pytest

from common.propagation.channel import C_M_S
from common.propagation.materials import slab_reflection
from common.propagation.radio import RadioConfig, anchor_symbols, build_link
from common.propagation.scene import Scene, Slab, slab_reflections

WALL = Slab(material="concrete", p0=(2.0, -5.0), p1=(2.0, 5.0), height=3.0, thickness=0.2)


def test_the_bounce_is_on_the_face_with_the_unfolded_length_and_the_slabs_coefficient():
    tx, rx = np.array([0.0, -1.0, 1.0]), np.array([0.0, 1.0, 1.0])
    (p,) = slab_reflections(tx, rx, Scene(slabs=(WALL,)))
    assert p.delay_s * C_M_S == pytest.approx(np.hypot(2.0, 3.8))          # face at x = 1.9
    assert np.allclose(p.via[0], [1.9, 0.0, 1.0])
    assert p.gain == pytest.approx(1 / np.hypot(2.0, 3.8))
    f = np.linspace(3e9, 10e9, 5)
    cos_i = 1.9 / np.hypot(1.9, 1.0)
    assert np.allclose(p.response(f), slab_reflection(f, "concrete", 0.2, cos_incidence=cos_i, te_weight=1.0))


def test_no_bounce_across_the_slab_or_off_its_ends_or_over_it():
    sc = Scene(slabs=(WALL,))
    assert slab_reflections(np.array([0.0, 0, 1]), np.array([4.0, 0, 1]), sc) == []     # opposite sides
    short = Scene(slabs=(WALL.model_copy(update={"p0": (2.0, 3.0), "p1": (2.0, 5.0)}),))
    assert slab_reflections(np.array([0.0, -1, 1]), np.array([0.0, 1, 1]), short) == []  # bounce at y = 0
    low = Scene(slabs=(WALL.model_copy(update={"height": 0.5}),))
    assert slab_reflections(np.array([0.0, -1, 1]), np.array([0.0, 1, 1]), low) == []    # bounce at 1 m high


def test_a_link_beside_a_wall_gets_its_echo():
    cfg = RadioConfig(channel_model="none")
    sym = anchor_symbols(cfg.n_symbols, 1)
    tx, rx = np.array([0.0, -1.0, 1.0]), np.array([0.0, 1.0, 1.0])
    refl = lambda a, b: slab_reflections(a, b, Scene(slabs=(WALL,)))      # noqa: E731
    bare = build_link(np.random.default_rng(0), tx, rx, lambda f: np.ones_like(f), sym, cfg, None)
    echo = build_link(np.random.default_rng(0), tx, rx, lambda f: np.ones_like(f), sym, cfg, None,
                      reflectors=refl)
    assert len(echo.paths) == len(bare.paths) + 1
    assert echo.paths[-1].kind == "reflection:slab0"
