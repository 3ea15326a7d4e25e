"""The site's scene: walls, doors and human bodies, and what a link crosses.

A scenario is a validated pydantic model (:class:`Scenario`); its scene part
(walls and doors as vertical slabs, bodies as boxes) decides, for each link,
the frequency response of its direct path:

* a slab crossed by the segment multiplies the path by its transmission
  (ITU-R P.2040 at the segment's angle of incidence, refracted inside the
  slab, for vertical antennas' TE / TM split, :mod:`common.propagation.materials`);
* a body near the segment multiplies it by its shadow (:mod:`common.propagation.body`).

Coordinates are site-local ENU metres.  Pure: no file is read here (see
:mod:`common.edge.scenario`).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from common.propagation.body import POSTURES, BodyScreen, body_response, body_responses
from common.propagation.channel import C_M_S, Path, grid_key
from common.propagation.materials import (ITU_P2040, slab_reflections_of, slab_transmission,
                                          slab_transmissions)

__all__ = ["Slab", "Body", "Scene", "link_response", "plan_responses", "slab_reflections", "slab_reflections_many", "path_response", "path_crossings", "paths_crossings",
           "segment_crossings", "crossings_response", "crossed_slabs", "body_screen", "body_screens", "SlabCrossing",
           "crossings_responses", "wall_keys", "wall_response"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Slab(_Model):
    """A vertical wall or door: a floor segment ``p0 -> p1``, a height and a thickness."""

    kind: Literal["wall", "door", "rubble"] = Field("wall", description="what it is: a wall or a door is on the "
                                                    "site's plan (the robot may know it), rubble is not; the "
                                                    "physics is the material's")
    material: str = Field(description="an ITU-R P.2040 material: " + ", ".join(sorted(ITU_P2040)))
    p0: tuple[float, float] = Field(description="one end on the floor [east, north] (m)")
    p1: tuple[float, float] = Field(description="the other end (m), at least 1 mm from p0")
    z0: float = Field(0.0, description="height of its bottom edge (m)")
    height: float = Field(2.5, gt=0, description="height from z0 (m)")
    thickness: float = Field(gt=0, le=1.0, description="thickness (m)")

    @field_validator("material")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in ITU_P2040:
            raise ValueError(f"unknown material {v!r}; choose one of {sorted(ITU_P2040)}")
        return v

    @model_validator(mode="after")
    def _length(self):
        if np.hypot(self.p1[0] - self.p0[0], self.p1[1] - self.p0[1]) < 1e-3:
            raise ValueError("a slab needs p0 and p1 at least 1 mm apart")
        return self


class Body(_Model):
    """A human body: floor position (m), posture, heading (deg from +x), size scale."""

    id: str = Field(description="the victim's id (for the benchmarks' truth)")
    position: tuple[float, float] = Field(description="floor position of its centre [east, north] (m)")
    posture: Literal["standing", "sitting", "lying"] = Field("lying", description="standing, sitting or lying")
    heading_deg: float = Field(0.0, description="direction it faces, degrees from east towards north")
    scale: float = Field(1.0, gt=0.3, le=1.5, description="size relative to an adult")

    def box(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Centre (3,), unit axes along and across the heading (2,) each, and height."""
        length, width, height = (x * self.scale for x in POSTURES[self.posture])
        h = np.deg2rad(self.heading_deg)
        along = np.array([np.cos(h), np.sin(h)])
        across = np.array([-np.sin(h), np.cos(h)])
        return np.array([*self.position, height / 2]), along * length / 2, across * width / 2, height


class Scene(_Model):
    """Walls, doors and bodies of a site."""

    slabs: tuple[Slab, ...] = Field((), description="[[scene.slabs]] tables")
    bodies: tuple[Body, ...] = Field((), description="[[scene.bodies]] tables")

    def plan(self) -> "Scene":
        """The building's plan: its walls and doors (not the rubble, not the bodies)."""
        return Scene(slabs=tuple(s for s in self.slabs if s.kind != "rubble"))

    def wall_rows(self) -> np.ndarray:
        """The walls and doors of the plan as rows ``(x0, y0, x1, y1, thickness)`` (m), shape (n, 5)."""
        return np.array([[*s.p0, *s.p1, s.thickness] for s in self.slabs if s.kind != "rubble"],
                        float).reshape(-1, 5)


def crossed_slabs(a: np.ndarray, b: np.ndarray, scene: Scene) -> list[tuple[Slab, SlabCrossing]]:
    """Slabs the segment from ``a`` to ``b`` crosses, with how it crosses each."""
    return [(obj, x) for obj, x in _crossings(np.asarray(a, float), np.asarray(b, float), scene)
            if isinstance(obj, Slab)]


_BODY_MARGIN_M = 0.3


def body_screen(a: np.ndarray, b: np.ndarray, body: Body, margin_m: float = _BODY_MARGIN_M) -> BodyScreen | None:
    """The body as a screen across the link a->b, or None if it is out of the way.

    The screen sits at the body's centre, perpendicular to the link; its edges
    are the body box projected on the screen plane.  Bodies farther than
    ``margin_m`` from the segment's line of sight, or behind an end, are ignored.
    The one-link case of :func:`body_screens`.
    """
    centre, along, across, height = body.box()
    return body_screens(np.asarray(a, float)[None], np.asarray(b, float)[None], centre[None], along[None],
                        across[None], np.array([height]), np.array([body.posture == "lying"]), margin_m)[0]


def body_screens(a: np.ndarray, b: np.ndarray, centre: np.ndarray, along: np.ndarray, across: np.ndarray,
                 height: np.ndarray, lying: np.ndarray, margin_m: float = _BODY_MARGIN_M) -> list:
    """:func:`body_screen` of ``k`` (link, body) pairs at once: the links ``a[i] -> b[i]`` (k, 3)
    and the bodies' boxes as :meth:`Body.box` gives them (centre (k, 3), half axes along and
    across (k, 2), height (k,)) and whether each lies (its rounded sides are then its ``y``
    edges); a :class:`BodyScreen` or None per pair."""
    a, b, centre = (np.asarray(v, float).reshape(-1, 3) for v in (a, b, centre))
    along, across = (np.asarray(v, float).reshape(-1, 2) for v in (along, across))
    height = np.asarray(height, float).reshape(-1)
    u = b - a
    dist = np.sqrt(_dot(u, u))
    horiz = _dot(u[:, :2], u[:, :2])
    to_c = centre[:, :2] - a[:, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        # where the link passes the body's vertical axis (a steep link seen in 3D
        # would otherwise meet a body standing behind its low end)
        s = _dot(to_c, u[:, :2]) / horiz * dist
        u = u / dist[:, None]
        # screen basis: x horizontal and perpendicular to the link, y completes it
        # (ex = u x z, ey = ex x u, written out)
        hn = np.hypot(u[:, 0], u[:, 1])
        ex = np.stack([u[:, 1] / hn, -u[:, 0] / hn, np.zeros(len(u))], axis=1)
    reach = np.hypot(along[:, 0], along[:, 1]) + np.hypot(across[:, 0], across[:, 1])
    # a vertical link has no body model; a body behind an end, or farther from the link,
    # across it, than it is wide, is out of the way
    ok = ((horiz >= 1e-12) & (0.05 < s) & (s < dist - 0.05) & (hn >= 1e-6)
          & (np.abs(_dot(to_c, ex[:, :2])) <= reach + margin_m))
    out: list = [None] * len(a)
    if not ok.any():
        return out
    k = np.flatnonzero(ok)
    u, ex, s, dist = u[k], ex[k], s[k], dist[k]
    centre, along, across, height = centre[k], along[k], across[k], height[k]
    ey = np.stack([ex[:, 1] * u[:, 2], -ex[:, 0] * u[:, 2], ex[:, 0] * u[:, 1] - ex[:, 1] * u[:, 0]], axis=1)
    los = a[k] + s[:, None] * u                              # where the LOS crosses the body's axis
    rel = centre - los
    half_x = np.abs(_dot(along, ex[:, :2])) + np.abs(_dot(across, ex[:, :2]))
    half_y = height / 2 * np.abs(ey[:, 2]) + (np.abs(_dot(along, ey[:, :2])) + np.abs(_dot(across, ey[:, :2])))
    cx, cy = _dot(rel, ex), _dot(rel, ey)
    near = (np.abs(cx) <= half_x + margin_m) & (np.abs(cy) <= half_y + margin_m)
    x_lo, x_hi = cx - half_x, cx + half_x
    # the body rests on the floor: no diffraction under it when the floor is below the LOS
    y_lo = np.where(los[:, 2] - (centre[:, 2] - height / 2) < half_y + 0.05, -np.inf, cy - half_y)
    y_hi = cy + half_y
    depth = np.abs(_dot(along, u[:, :2])) + np.abs(_dot(across, u[:, :2]))          # extent of the body along the link
    blocked = (x_lo < 0) & (0 < x_hi) & (y_lo < 0) & (0 < y_hi)
    chord = np.where(blocked, 2 * depth, 0.0)
    radius = np.maximum(depth, 0.05)
    lying = np.asarray(lying, bool).reshape(-1)[k]
    for j in np.flatnonzero(near):
        out[k[j]] = BodyScreen(float(s[j]), float(dist[j] - s[j]), float(x_lo[j]), float(x_hi[j]), float(y_lo[j]),
                               float(y_hi[j]), float(chord[j]), float(radius[j]), "y" if lying[j] else "x")
    return out


def _dot(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Row-wise dot products of (k, 2) or (k, 3) rows, summed left to right (as ``@`` sums a
    2- or 3-vector: the one-link :func:`body_screen` of before to the last bit)."""
    out = p[:, 0] * q[:, 0]
    for j in range(1, p.shape[1]):
        out = out + p[:, j] * q[:, j]
    return out


@lru_cache(maxsize=32)
def _footprints(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Floor boxes (lo, hi), shape (n, 2) each, of the slabs then the bodies, grown by
    what :func:`body_screen` and the slab test can still reach: a segment whose own
    floor box misses an object's box cannot cross it."""
    p = np.array([[sl.p0, sl.p1] for sl in scene.slabs], float).reshape(-1, 2, 2)
    t = np.array([sl.thickness for sl in scene.slabs], float)[:, None]
    centre, reach = _body_axes(scene)
    return (np.concatenate([p.min(axis=1) - t, centre - reach[:, None]]),
            np.concatenate([p.max(axis=1) + t, centre + reach[:, None]]))


@lru_cache(maxsize=32)
def _slab_arrays(scene: Scene) -> tuple[np.ndarray, ...]:
    """The slabs as arrays: start (n, 2), unit direction (n, 2), unit normal (n, 2),
    length, half thickness, bottom and top (n,) each (the scene has slabs); read-only (shared
    by every call on the scene)."""
    p0 = np.array([sl.p0 for sl in scene.slabs], float)
    d = np.array([sl.p1 for sl in scene.slabs], float) - p0
    length = np.linalg.norm(d, axis=1)
    d /= length[:, None]
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    half = np.array([sl.thickness / 2 for sl in scene.slabs])
    z0 = np.array([sl.z0 for sl in scene.slabs])
    z1 = z0 + np.array([sl.height for sl in scene.slabs])
    out = (p0, d, n, length, half, z0, z1)
    for arr in out:
        arr.setflags(write=False)
    return out


def _slab_chords(a: np.ndarray, b: np.ndarray, scene: Scene) -> np.ndarray:
    """Chord of each segment ``a[i] -> b[i]`` (shape (s, 3) each) in each slab, shape (s, n);
    0 where it misses: the segment's parameter range inside the slab's thickness, kept if
    its midpoint lies within the slab's length and height."""
    p0, t_dir, nrm, length, half, z0, z1 = _slab_arrays(scene)
    da = np.einsum("snk,nk->sn", a[:, None, :2] - p0, nrm)
    db = np.einsum("snk,nk->sn", b[:, None, :2] - p0, nrm)
    den = db - da
    flat = np.abs(den) < 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        lo, hi = (-half - da) / den, (half - da) / den
    s0 = np.where(flat, 0.0, np.maximum(np.minimum(lo, hi), 0.0))
    s1 = np.where(flat, 1.0, np.minimum(np.maximum(lo, hi), 1.0))
    ok = np.where(flat, np.abs(da) <= half, s1 > s0)
    mid = a[:, None, :] + (b - a)[:, None, :] * ((s0 + s1) / 2)[..., None]       # (s, n, 3)
    along = np.einsum("snk,nk->sn", mid[..., :2] - p0, t_dir)
    ok &= (along >= 0) & (along <= length) & (mid[..., 2] >= z0) & (mid[..., 2] <= z1)
    chord = np.linalg.norm(b - a, axis=1)[:, None] * (s1 - s0)
    return np.where(ok & (chord > 0), chord, 0.0)


class SlabCrossing(NamedTuple):
    """How a segment crosses a slab.

    ``chord_m``: length of the segment inside the slab; ``cos_incidence``: cosine of
    the angle between the segment and the slab's normal (at least
    :data:`_MIN_COS`); ``te_weight``: the share of a vertical antenna's field that
    is TE to this crossing (see :func:`_incidence`); ``thickness_m``: the slab's
    thickness along its normal that the segment traverses (the whole slab unless
    an end of the segment lies inside it).
    """

    chord_m: float
    cos_incidence: float
    te_weight: float
    thickness_m: float


#: Grazing limit: a segment running inside a slab, along it, is taken at this cosine.
_MIN_COS = 0.05


def _incidence(u: np.ndarray, normal_2d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cosine of incidence and TE share of segments ``u`` (k, 3) on vertical slabs whose
    floor normals are ``normal_2d`` (k, 2).

    The antennas are vertical dipoles: the field on a ray of direction ``u`` is
    ``e = z - (z . u) u`` (normalized); the TE direction is ``s = u x n``
    (normalized), and the TE share is ``(e . s)^2``.  A level ray through a
    vertical wall is all TE; a ray climbing straight at the wall's face is all TM.
    At normal incidence (or on a vertical ray) the split does not matter and 1
    (or 0.5) is returned.
    """
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    n = np.concatenate([normal_2d, np.zeros((len(normal_2d), 1))], axis=1)
    cos_i = np.clip(np.abs(np.einsum("kj,kj->k", u, n)), _MIN_COS, 1.0)
    # s = u x n, written out (np.cross costs a hundred calls on small arrays)
    s = np.stack([u[:, 1] * n[:, 2] - u[:, 2] * n[:, 1], u[:, 2] * n[:, 0] - u[:, 0] * n[:, 2],
                  u[:, 0] * n[:, 1] - u[:, 1] * n[:, 0]], axis=1)
    s_norm = np.linalg.norm(s, axis=1)
    e = np.array([0.0, 0.0, 1.0]) - u[:, 2:3] * u
    e_norm = np.linalg.norm(e, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        te = (np.einsum("kj,kj->k", e, s) / (e_norm * s_norm)) ** 2
    te = np.where(s_norm < 1e-9, 1.0, np.where(e_norm < 1e-9, 0.5, te))
    return cos_i, np.clip(te, 0.0, 1.0)


def segment_crossings(a: np.ndarray, b: np.ndarray, scene: Scene) -> list[list]:
    """What each segment ``a[i] -> b[i]`` (shape (s, 3) each) meets: per segment a list of
    ``(slab, SlabCrossing)`` then ``(body, BodyScreen)`` pairs, in scene order."""
    a = np.asarray(a, float).reshape(-1, 3)
    b = np.asarray(b, float).reshape(-1, 3)
    out = [[] for _ in range(len(a))]
    if not len(a):
        return out
    lo, hi = _footprints(scene)
    near = np.all((np.minimum(a[:, None, :2], b[:, None, :2]) <= hi)
                  & (np.maximum(a[:, None, :2], b[:, None, :2]) >= lo), axis=2)     # (s, n_slabs + n_bodies)
    n_slabs = len(scene.slabs)
    if n_slabs and near[:, :n_slabs].any():
        rows = np.flatnonzero(near[:, :n_slabs].any(axis=1))
        chords = _slab_chords(a[rows], b[rows], scene)
        hit_r, hit_i = np.nonzero(chords)
        if hit_r.size:
            cos_i, te = _incidence(b[rows[hit_r]] - a[rows[hit_r]], _slab_arrays(scene)[2][hit_i])
            for r, i, ch, c, w in zip(hit_r, hit_i, chords[hit_r, hit_i], cos_i, te):
                sl = scene.slabs[i]
                out[rows[r]].append((sl, SlabCrossing(float(ch), float(c), float(w),
                                                      float(min(sl.thickness, ch * c)))))
    pairs = np.nonzero(near[:, n_slabs:])
    if pairs[0].size:
        pairs = _body_candidates(a, b, scene, *pairs)
    if len(pairs[0]):
        seg, idx = pairs
        centre, along, across, height, lying = _body_boxes(scene)
        screens = body_screens(a[seg], b[seg], centre[idx], along[idx], across[idx], height[idx], lying[idx],
                               _BODY_MARGIN_M)
        for s, i, scr in zip(seg.tolist(), idx.tolist(), screens):
            if scr is not None:
                out[s].append((scene.bodies[i], scr))
    return out


@lru_cache(maxsize=32)
def _body_boxes(scene: Scene) -> tuple[np.ndarray, ...]:
    """Every body's :meth:`Body.box` as arrays (centre (n, 3), half axes (n, 2) each, height
    (n,)) and whether it lies (n,); read-only (shared by every call on the scene)."""
    boxes = [body.box() for body in scene.bodies]
    out = (np.array([c for c, _, _, _ in boxes], float).reshape(-1, 3),
           np.array([al for _, al, _, _ in boxes], float).reshape(-1, 2),
           np.array([ac for _, _, ac, _ in boxes], float).reshape(-1, 2),
           np.array([h for _, _, _, h in boxes], float),
           np.array([body.posture == "lying" for body in scene.bodies], bool))
    for arr in out:
        arr.setflags(write=False)
    return out


def _body_candidates(a: np.ndarray, b: np.ndarray, scene: Scene, seg: np.ndarray, body: np.ndarray):
    """The (segment, body) pairs that pass :func:`body_screen`'s first tests, all at once: the
    segment passes the body's vertical axis between its ends and within the body's reach."""
    centre, reach = _body_axes(scene)
    u = (b - a)[seg, :2]
    horiz = np.einsum("sk,sk->s", u, u)
    rel = centre[body] - a[seg, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("sk,sk->s", rel, u) / horiz
        across = np.abs(rel[:, 0] * u[:, 1] - rel[:, 1] * u[:, 0]) / np.sqrt(horiz)
    dist = np.linalg.norm(b[seg] - a[seg], axis=1)
    ok = (horiz > 1e-12) & (t * dist > 0.05) & (t * dist < dist - 0.05) & (across <= reach[body] + 1e-9)
    return seg[ok], body[ok]


@lru_cache(maxsize=32)
def _body_axes(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Floor position of each body's axis (n, 2), and how far across a link it can reach (n,)."""
    centre, reach = [], []
    for body in scene.bodies:
        c, along, across, _ = body.box()
        centre.append(c[:2])
        reach.append(np.hypot(*along) + np.hypot(*across) + _BODY_MARGIN_M)
    return np.array(centre, float).reshape(-1, 2), np.array(reach, float)


def _crossings(a: np.ndarray, b: np.ndarray, scene: Scene) -> list:
    """What the segment a->b meets: ``(slab, chord)`` and ``(body, screen)`` pairs."""
    return segment_crossings(a[None], b[None], scene)[0]


def link_response(f_hz: np.ndarray, a: np.ndarray, b: np.ndarray, scene: Scene) -> np.ndarray | None:
    """Frequency response of what the segment a->b crosses (None if nothing)."""
    return crossings_response(f_hz, _crossings(np.asarray(a, float), np.asarray(b, float), scene))


def path_crossings(points, scene: Scene) -> list:
    """What every leg of the polyline meets (see :func:`crossings_response`); empty if nothing."""
    return paths_crossings([points], scene)[0]


def paths_crossings(polylines, scene: Scene) -> list[list]:
    """:func:`path_crossings` of many polylines, with one vectorized test of all their legs."""
    out = [[] for _ in polylines]
    counts = np.array([len(points) for points in polylines], int)
    if not counts.size or not np.any(counts > 1):
        return out
    # every point of every polyline in one array; a leg joins two points of one polyline
    pts = np.array([p for points in polylines for p in points], float).reshape(-1, 3)
    start = np.delete(np.arange(pts.shape[0]), np.cumsum(counts) - 1)     # every point but a polyline's last
    owner = np.repeat(np.arange(counts.size), np.maximum(counts - 1, 0)).tolist()
    for k, hits in zip(owner, segment_crossings(pts[start], pts[start + 1], scene)):
        out[k] += hits
    return out


def crossings_response(f_hz: np.ndarray, crossings) -> np.ndarray | None:
    """Product of the responses of what a path crosses (None if it crosses nothing)."""
    h = None
    for obj, what in crossings:
        if isinstance(obj, Slab):
            r = slab_transmission(f_hz, obj.material, what.thickness_m, cos_incidence=what.cos_incidence,
                                  te_weight=what.te_weight)
        else:
            r = body_response(f_hz, what)
        h = r if h is None else h * r
    return h





def crossings_responses(f_hz: np.ndarray, crossings_list) -> np.ndarray:
    """:func:`crossings_response` of several paths, each crossing something: shape (n_paths, n_f).
    Every slab crossing of every path is evaluated in one broadcast call
    (:func:`slab_transmissions`); the products are taken in each path's order, as one by one."""
    f = np.asarray(f_hz, float)
    slabs: list = []
    bodies: list = []
    factor: dict[tuple[int, int], np.ndarray] = {}
    for k, crossings in enumerate(crossings_list):
        for j, (obj, what) in enumerate(crossings):
            (slabs if isinstance(obj, Slab) else bodies).append((k, j, obj, what))
    if bodies:
        for (k, j, _, _), row in zip(bodies, body_responses(f, [w for _, _, _, w in bodies])):
            factor[k, j] = row
    if slabs:
        rows = slab_transmissions(f, [o.material for _, _, o, _ in slabs], [w.thickness_m for _, _, _, w in slabs],
                                  [w.cos_incidence for _, _, _, w in slabs], [w.te_weight for _, _, _, w in slabs])
        for (k, j, _, _), row in zip(slabs, rows):
            factor[k, j] = row
    out = np.empty((len(crossings_list), f.size), complex)
    for k, crossings in enumerate(crossings_list):
        h = factor[k, 0]
        for j in range(1, len(crossings)):
            h = h * factor[k, j]
        out[k] = h
    return out


#: the late diffuse rays' crossings are binned: cosine of incidence in 6 bins over
#: [_MIN_COS, 1] (a slab's loss varies little with it: the wave bends towards the normal
#: inside), TE share in 3 (0, 1/2, 1)
_COS_BINS = 6


def wall_keys(a: np.ndarray, b: np.ndarray, scene: Scene) -> list[tuple]:
    """What each segment ``a[i] -> b[i]`` (shape (s, 3) each) crosses of the scene's slabs, binned:
    per segment a tuple of ``(material, thickness_m, cos_incidence, te_weight)`` at the centre
    of their bins (empty if it crosses none).  Vectorized over the segments; bodies are not
    counted.  What a diffuse ray's legs cross (:func:`wall_response` of the keys)."""
    a = np.asarray(a, float).reshape(-1, 3)
    b = np.asarray(b, float).reshape(-1, 3)
    out: list[tuple] = [() for _ in range(len(a))]
    if not scene.slabs or not len(a):
        return out
    chords = _slab_chords(a, b, scene)
    hit_r, hit_i = np.nonzero(chords)
    if not hit_r.size:
        return out
    cos_i, te = _incidence(b[hit_r] - a[hit_r], _slab_arrays(scene)[2][hit_i])
    width = (1.0 - _MIN_COS) / _COS_BINS
    cos_c = _MIN_COS + (np.minimum(((cos_i - _MIN_COS) // width), _COS_BINS - 1) + 0.5) * width
    te_c = np.round(te * 2) / 2
    for r, i, c, w in zip(hit_r.tolist(), hit_i.tolist(), cos_c.tolist(), te_c.tolist()):
        sl = scene.slabs[i]
        out[r] += ((sl.material, float(sl.thickness), round(c, 6), w),)
    return out


def wall_response(f_hz: np.ndarray, key: tuple) -> np.ndarray:
    """Transmission of the binned crossings ``key`` (:func:`wall_keys`) on ``f_hz``."""
    h = np.ones(np.shape(f_hz), complex)
    for material, thickness, c, w in key:
        h = h * slab_transmission(f_hz, material, thickness, cos_incidence=c, te_weight=w)
    return h


def plan_responses(f_hz: np.ndarray, anchors_m: np.ndarray, position_m: np.ndarray,
                   plan: Scene) -> list[np.ndarray | None]:
    """What the plan's walls and doors do to each anchor's direct path to ``position_m``:
    its transmission on ``f_hz`` (None for a link that crosses nothing)."""
    a = np.asarray(anchors_m, float).reshape(-1, 3)
    b = np.repeat(np.asarray(position_m, float).reshape(1, 3), len(a), axis=0)
    return [crossings_response(f_hz, hits) if hits else None for hits in segment_crossings(a, b, plan)]


class _SlabEchoes:
    """``f -> R(f)`` of a link's first-order wall echoes, (n_echoes, n_f): one slab face at one
    incidence a row, all in one broadcast call (:func:`slab_reflections_of`, each row equal to
    its own :func:`slab_reflection`), remembered for the last grid.  Not interpolated from a
    coarse grid as the transmissions are: a low-loss slab's echo has nulls where its phase
    jumps (very dry ground or marble at grazing incidence: 5-25 % off on every 8th bin)."""

    def __init__(self, args: list[tuple]):
        self.cols = [list(col) for col in zip(*args)]        # materials, thicknesses, cosines, TE shares
        self._last = (None, None)

    def __call__(self, f_hz: np.ndarray) -> np.ndarray:
        f = np.asarray(f_hz, float)
        key = grid_key(f)
        if self._last[0] != key:
            self._last = (key, slab_reflections_of(f, *self.cols))
        return self._last[1]


class _SlabEcho:
    """One echo's row of :class:`_SlabEchoes`."""

    def __init__(self, batch: _SlabEchoes, row: int):
        self.batch, self.row = batch, row

    def __call__(self, f_hz: np.ndarray) -> np.ndarray:
        return self.batch(f_hz)[self.row]


def slab_reflections(tx_m: np.ndarray, rx_m: np.ndarray, scene: Scene, path_loss_exponent: float = 2.0) -> list[Path]:
    """First-order specular reflections of the scene's walls, doors and rubble (image method).

    For each slab with both ends of the link on the same side of it, the
    transmitter is mirrored in the slab's face on that side; the path bounces where
    the image-to-receiver segment meets the face, if that point lies on the slab
    (within its length and height).  Its amplitude is ``(1 m / unfolded length)^(n/2)``
    times the slab's reflection coefficient (ITU-R P.2040 Fresnel and internal
    reflections, :func:`common.propagation.materials.slab_reflection`) at the
    bounce's incidence and TE/TM split, as a frequency response.
    """
    return slab_reflections_many(np.asarray(tx_m, float)[None], np.asarray(rx_m, float)[None], scene,
                                 path_loss_exponent)[0]


def slab_reflections_many(tx_m: np.ndarray, rx_m: np.ndarray, scene: Scene,
                          path_loss_exponent: float = 2.0) -> list[list[Path]]:
    """:func:`slab_reflections` of every link ``tx_m[l] -> rx_m[l]`` (shape (n_links, 3) each)
    at once: the same paths, to the last bit, as one call per link."""
    tx = np.asarray(tx_m, float).reshape(-1, 3)
    rx = np.asarray(rx_m, float).reshape(-1, 3)
    out: list[list[Path]] = [[] for _ in range(len(tx))]
    if not scene.slabs or not len(tx):
        return out
    p0, t_dir, nrm, length, half, z0, z1 = _slab_arrays(scene)
    dt = np.einsum("lnk,nk->ln", tx[:, None, :2] - p0, nrm)
    dr = np.einsum("lnk,nk->ln", rx[:, None, :2] - p0, nrm)
    li, ks = np.nonzero((np.sign(dt) == np.sign(dr)) & (np.abs(dt) > half) & (np.abs(dr) > half))
    if not ks.size:
        return out
    # every (link, slab) with both ends on one side at once: the transmitter mirrored in the
    # face towards the link, and where the image-to-receiver segment meets that face
    n3 = np.c_[nrm[ks], np.zeros(ks.size)]
    face = np.sign(dt[li, ks]) * half[ks]
    img = tx[li] - 2 * (dt[li, ks] - face)[:, None] * n3
    d_img = np.einsum("nk,nk->n", img[:, :2] - p0[ks], nrm[ks])
    den = dr[li, ks] - d_img
    ok = np.abs(den) >= 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        q = img + (rx[li] - img) * ((face - d_img) / np.where(ok, den, 1.0))[:, None]
    along = np.einsum("nk,nk->n", q[:, :2] - p0[ks], t_dir[ks])
    dist = np.linalg.norm(rx[li] - img, axis=1)
    ok &= (along >= 0.0) & (along <= length[ks]) & (q[:, 2] >= z0[ks]) & (q[:, 2] <= z1[ks]) & (dist > 0)
    if not ok.any():
        return out
    li, ks, q, dist = li[ok], ks[ok], q[ok], dist[ok]
    cos_i, te = _incidence(rx[li] - q, nrm[ks])
    for link in np.unique(li).tolist():
        rows = np.flatnonzero(li == link)
        hit = ks[rows].tolist()
        echoes = _SlabEchoes([(scene.slabs[k].material, scene.slabs[k].thickness, c, w)
                              for k, c, w in zip(hit, cos_i[rows].tolist(), te[rows].tolist())])
        out[link] = [Path(dk / C_M_S, dk ** (-path_loss_exponent / 2), _SlabEcho(echoes, row), f"reflection:slab{k}", (qk,))
                     for row, (k, qk, dk) in enumerate(zip(hit, q[rows], dist[rows].tolist()))]
    return out


def path_response(f_hz: np.ndarray, points, scene: Scene) -> np.ndarray | None:
    """Frequency response of what the polyline ``points`` (tx, bounce points..., rx)
    crosses: the product of :func:`link_response` over its legs (None if nothing)."""
    return crossings_response(f_hz, path_crossings(points, scene))
