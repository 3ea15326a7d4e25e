"""The emulator's front end: the frames a robot at a true pose receives.

:func:`simulate_epoch` synthesizes, through the site's room, walls, doors and
bodies, every anchor's frame as the robot's antenna and front end see it,
with the noise of the link budget.  It is the emulation's only view of the
truth; the receiver (:mod:`common.estimation.receiver`) sees its output only.
Pure: numpy in, numpy out.
"""

from __future__ import annotations

from functools import partial
from typing import Sequence

import numpy as np

from common.propagation.channel import Clock, Room, grid_key
from common.propagation.radio import RadioConfig, build_link, draw_links, finish_links, n0_for_snr
from common.propagation.radio import frames as frames_of
from common.propagation.materials import slab_echoes
from common.propagation.body import body_responses_smoothed
from common.propagation.scene import Scene, Slab, crossings_responses, paths_crossings, slab_reflections_many, wall_keys
from common.propagation.smooth import smooth_response, steps_for

__all__ = ["simulate_epoch", "smooth_response", "interpolated_responses", "BODY_STEP"]


def simulate_epoch(rng: np.random.Generator, robot_m: np.ndarray, anchors_m: np.ndarray, pulses: Sequence,
                   symbols: Sequence[np.ndarray], cfg: RadioConfig, room: Room | None, scene: Scene | None,
                   clock: Clock, snr_db: float | None = None, n0: float | None = None,
                   simultaneous: bool = False, diffuse_seed: int | None = None,
                   noise_bank=None, tx_offsets_s=None, slots=None) -> tuple[list, np.ndarray]:
    """Frames a robot at ``robot_m`` receives from every anchor through the scene.

    Noise: ``n0`` directly, or ``snr_db`` (Es/N0 per symbol of the weakest link
    without obstruction).  ``tx_offsets_s``: per anchor, how late it really transmits
    against the time it stamps (a clock fault; 0 by default).  ``slots``: per anchor, its
    TDMA slot; anchors in one slot reach the antenna together, so each of their
    captures holds all of their frames (by default every anchor has its own).
    Returns (frames, true direct-path delays in s).
    """
    obstruction = partial(_scene_responses, scene=scene) if scene is not None and (scene.slabs or scene.bodies) else None
    anchors_m = np.asarray(anchors_m, float)
    # the walls, doors and rubble reflect as well as transmit (first order): every link's at once
    echoes = slab_reflections_many(anchors_m, np.repeat(np.asarray(robot_m, float)[None], len(anchors_m), 0),
                                   scene, cfg.path_loss_exponent) if scene is not None and scene.slabs else None
    walls = partial(wall_keys, scene=scene) if scene is not None and scene.slabs else None
    scatter_room = _scatter_room(room, scene)
    n = len(anchors_m)
    drngs = None if diffuse_seed is None else [np.random.default_rng([diffuse_seed, i]) for i in range(n)]
    drafts = draw_links(rng, anchors_m, robot_m, pulses, symbols, cfg, room,
                        tx_offsets_s=None if tx_offsets_s is None else [float(x) for x in tx_offsets_s],
                        scene_tested=obstruction is not None, diffuse_rngs=drngs,
                        reflectors=None if echoes is None else [(lambda tx, rx, own=own: own) for own in echoes],
                        walls_tested=walls is not None, scatter_room=scatter_room)
    # what every link's paths and rays cross, tested at once for the whole epoch
    links = finish_links(drafts, obstruction, walls)
    if n0 is None:
        if snr_db is None:
            raise ValueError("give snr_db or n0")
        clear = [build_link(rng, a, robot_m, pulses[i], symbols[i], cfg, None)
                 for i, a in enumerate(np.asarray(anchors_m, float))]
        n0 = min(n0_for_snr(lk, cfg, snr_db) for lk in clear)
    if simultaneous:
        frames = frames_of([links], cfg, clock, n0, rng, noise_bank) * len(links)
    elif slots is not None and len(set(slots)) < len(links):
        shared = {}
        for i, sl in enumerate(slots):
            shared.setdefault(sl, []).append(i)
        by_slot = dict(zip(shared, frames_of([[links[i] for i in ids] for ids in shared.values()], cfg, clock,
                                             n0, rng, noise_bank)))
        frames = [by_slot[sl] for sl in slots]
    else:
        frames = frames_of([[lk] for lk in links], cfg, clock, n0, rng, noise_bank)
    return frames, np.array([lk.paths[0].delay_s for lk in links])


def _scatter_room(room: Room | None, scene: Scene | None) -> Room | None:
    """Where the diffuse rays' scatterers can be: the room, but under an open sky (a ceiling
    that does not reflect) not above the site's tallest wall or door: nothing scatters in
    the air over a roofless building."""
    if room is None or scene is None or not scene.slabs or room.reflection.get("z1", 0.0) != 0.0:
        return room
    top = max(sl.z0 + sl.height for sl in scene.slabs) - room.lo[2]
    if top >= room.size_m[2]:
        return room
    return Room((room.size_m[0], room.size_m[1], top), room.origin_m, room.reflection)


def _scene_responses(polylines, scene: Scene) -> list:
    """Response callable of the scene along each polyline (None where it crosses nothing).
    The responses of one link's paths are evaluated together (:class:`_BatchResponse`)."""
    crossings = paths_crossings(polylines, scene)
    active = [k for k, c in enumerate(crossings) if c]
    out = [None] * len(polylines)
    if active:
        batch = _BatchResponse([crossings[k] for k in active])
        for row, k in enumerate(active):
            out[k] = _Row(batch, row)
    return out


#: the coarse step of a body's response: what is interpolated (each edge's diffracted wave
#: with its delay taken out, the wave through the body) gives the exact response within
#: 6e-5 of its peak at every 24th bin on 300 random body links (1.7e-5 at every 16th,
#: 2.7e-4 at every 32nd; ``bench/smoothing.py``)
BODY_STEP = 24


def interpolated_responses(f: np.ndarray, crossings_list) -> np.ndarray:
    """The responses of several paths, each crossing something, as the synthesis takes them on
    a long uniform grid ``f``: (n_paths, n_f).  A path's slabs are evaluated on the coarse
    step their internal echoes allow (most walls: every 8th bin; a thick low-loss one finer),
    the paths of one step together, and interpolated
    (:func:`~common.propagation.smooth.smooth_response`); its bodies on every
    :data:`BODY_STEP`-th bin with each edge's delay put back exactly
    (:func:`~common.propagation.body.body_responses_smoothed`)."""
    f = np.asarray(f, float)
    h = np.ones((len(crossings_list), f.size), complex)
    walls = [[c for c in crossings if isinstance(c[0], Slab)] for crossings in crossings_list]
    bodies = [(k, what) for k, crossings in enumerate(crossings_list) for obj, what in crossings
              if not isinstance(obj, Slab)]
    crossing = [k for k, w in enumerate(walls) if w]
    if crossing:
        steps = np.full(len(crossing), 8)
        slabs = [(i, obj.material, w.thickness_m, w.cos_incidence) for i, k in enumerate(crossing)
                 for obj, w in walls[k]]
        owner, *cols = (list(col) for col in zip(*slabs))
        np.minimum.at(steps, owner, steps_for(f, slab_echoes(*cols)))
        for step in np.unique(steps):
            rows = [crossing[i] for i in np.flatnonzero(steps == step)]
            part = [walls[k] for k in rows]
            h[rows] = smooth_response(lambda g, part=part: crossings_responses(g, part), f, step=int(step))
    if bodies:
        screens = body_responses_smoothed(f, [w for _, w in bodies], step=BODY_STEP)
        for (k, _), row in zip(bodies, screens):
            h[k] *= row
    return h


class _BatchResponse:
    """The scene's responses of several paths, ``f -> (n_paths, n_f)``, computed once per grid
    (every path of a link asks for the same synthesis grid)."""

    def __init__(self, crossings: list):
        self.crossings = crossings
        self._last = (None, None)

    def __call__(self, f: np.ndarray) -> np.ndarray:
        f = np.asarray(f, float)
        key = grid_key(f)
        if self._last[0] == key:
            return self._last[1]
        h = interpolated_responses(f, self.crossings)
        self._last = (key, h)
        return h


class _Row:
    """One path's response out of a :class:`_BatchResponse`."""

    def __init__(self, batch: _BatchResponse, row: int):
        self.batch, self.row = batch, row

    def __call__(self, f: np.ndarray) -> np.ndarray:
        return self.batch(f)[self.row]
