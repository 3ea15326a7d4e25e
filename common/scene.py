"""The site's scene: walls, doors and human bodies, and what a link crosses.

A scenario is a validated pydantic model (:class:`Scenario`); its scene part
(walls and doors as vertical slabs, bodies as boxes) decides, for each link,
the frequency response of its direct path:

* a slab crossed by the segment multiplies the path by its transmission
  (ITU-R P.2040, along the slanted chord, :mod:`common.materials`);
* a body near the segment multiplies it by its shadow (:mod:`common.body`).

Coordinates are site-local ENU metres.  Pure: no file is read here (see
:mod:`common.scenario_file`).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .body import POSTURES, BodyScreen, body_response
from .materials import ITU_P2040, slab_transmission

__all__ = ["Slab", "Body", "Scene", "link_response", "path_response", "path_crossings", "crossings_response",
           "crossed_slabs", "body_screen"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Slab(_Model):
    """A vertical wall or door: a floor segment ``p0 -> p1``, a height and a thickness."""

    kind: Literal["wall", "door"] = "wall"
    material: str
    p0: tuple[float, float]
    p1: tuple[float, float]
    z0: float = 0.0
    height: float = Field(2.5, gt=0)
    thickness: float = Field(gt=0, le=1.0)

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

    id: str
    position: tuple[float, float]
    posture: Literal["standing", "sitting", "lying"] = "lying"
    heading_deg: float = 0.0
    scale: float = Field(1.0, gt=0.3, le=1.5)

    def box(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Centre (3,), unit axes along and across the heading (2,) each, and height."""
        length, width, height = (x * self.scale for x in POSTURES[self.posture])
        h = np.deg2rad(self.heading_deg)
        along = np.array([np.cos(h), np.sin(h)])
        across = np.array([-np.sin(h), np.cos(h)])
        return np.array([*self.position, height / 2]), along * length / 2, across * width / 2, height


class Scene(_Model):
    """Walls, doors and bodies of a site."""

    slabs: tuple[Slab, ...] = ()
    bodies: tuple[Body, ...] = ()


def _segment_slab_chord(a: np.ndarray, b: np.ndarray, slab: Slab) -> float | None:
    """Path length of segment a->b inside the slab, or None if it misses."""
    p0, p1 = np.asarray(slab.p0, float), np.asarray(slab.p1, float)
    t_dir = p1 - p0
    length = np.linalg.norm(t_dir)
    t_dir = t_dir / length
    n = np.array([-t_dir[1], t_dir[0]])
    da, db = float((a[:2] - p0) @ n), float((b[:2] - p0) @ n)
    half = slab.thickness / 2
    # parameter range where the segment is inside the slab's thickness
    if abs(db - da) < 1e-12:
        if abs(da) > half:
            return None
        s0, s1 = 0.0, 1.0
    else:
        s0, s1 = sorted(((-half - da) / (db - da), (half - da) / (db - da)))
        s0, s1 = max(s0, 0.0), min(s1, 1.0)
        if s1 <= s0:
            return None
    mid = a + (b - a) * (s0 + s1) / 2
    along = float((mid[:2] - p0) @ t_dir)
    if not (0 <= along <= length and slab.z0 <= mid[2] <= slab.z0 + slab.height):
        return None
    return float(np.linalg.norm(b - a) * (s1 - s0))


def crossed_slabs(a: np.ndarray, b: np.ndarray, scene: Scene) -> list[tuple[Slab, float]]:
    """Slabs the segment from ``a`` to ``b`` crosses, with the chord length in each."""
    return [(obj, chord) for obj, chord in _crossings(np.asarray(a, float), np.asarray(b, float), scene)
            if isinstance(obj, Slab)]


_BODY_MARGIN_M = 0.3


def body_screen(a: np.ndarray, b: np.ndarray, body: Body, margin_m: float = _BODY_MARGIN_M) -> BodyScreen | None:
    """The body as a screen across the link a->b, or None if it is out of the way.

    The screen sits at the body's centre, perpendicular to the link; its edges
    are the body box projected on the screen plane.  Bodies farther than
    ``margin_m`` from the segment's line of sight, or behind an end, are ignored.
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    centre, along, across, height = body.box()
    u = b - a
    dist = np.linalg.norm(u)
    horiz = float(u[:2] @ u[:2])
    if horiz < 1e-12:
        return None                       # vertical link: no body model
    # where the link passes the body's vertical axis (a steep link seen in 3D
    # would otherwise meet a body standing behind its low end)
    t = float((centre[:2] - a[:2]) @ u[:2]) / horiz
    u = u / dist
    s = t * dist
    if not (0.05 < s < dist - 0.05):
        return None
    # screen basis: x horizontal and perpendicular to the link, y completes it
    # (ex = u x z, ey = ex x u, written out: this runs for every path of every link)
    hn = float(np.hypot(u[0], u[1]))
    if hn < 1e-6:
        return None                       # vertical link: no body model
    ex = np.array([u[1] / hn, -u[0] / hn, 0.0])
    # the body's centre is farther from the link, across it, than the body is wide
    if abs(float((centre[:2] - a[:2]) @ ex[:2])) > np.hypot(*along) + np.hypot(*across) + margin_m:
        return None
    ey = np.array([ex[1] * u[2], -ex[0] * u[2], ex[0] * u[1] - ex[1] * u[0]])
    los = a + s * u                       # where the LOS crosses the body's axis
    rel = centre - los
    half_x = abs(along @ ex[:2]) + abs(across @ ex[:2])
    half_y = height / 2 * abs(ey[2]) + (abs(along @ ey[:2]) + abs(across @ ey[:2]))
    cx, cy = float(rel @ ex), float(rel @ ey)
    if abs(cx) > half_x + margin_m or abs(cy) > half_y + margin_m:
        return None
    x_lo, x_hi = cx - half_x, cx + half_x
    y_lo, y_hi = cy - half_y, cy + half_y
    # the body rests on the floor: no diffraction under it when the floor is below the LOS
    if los[2] - (centre[2] - height / 2) < half_y + 0.05:
        y_lo = -np.inf
    depth = abs(along @ u[:2]) + abs(across @ u[:2])        # extent of the body along the link
    blocked = x_lo < 0 < x_hi and y_lo < 0 < y_hi
    chord = 2 * depth if blocked else 0.0
    sides = "x" if body.posture != "lying" else "y"
    return BodyScreen(s, dist - s, x_lo, x_hi, y_lo, y_hi, chord, max(depth, 0.05), sides)


@lru_cache(maxsize=32)
def _footprints(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Floor boxes (lo, hi), shape (n, 2) each, of the slabs then the bodies, grown by
    what :func:`body_screen` and the slab test can still reach: a segment whose own
    floor box misses an object's box cannot cross it."""
    lo, hi = [], []
    for sl in scene.slabs:
        p = np.array([sl.p0, sl.p1], float)
        lo.append(p.min(axis=0) - sl.thickness)
        hi.append(p.max(axis=0) + sl.thickness)
    for body in scene.bodies:
        centre, along, across, _ = body.box()
        r = np.hypot(*along) + np.hypot(*across) + _BODY_MARGIN_M
        lo.append(centre[:2] - r)
        hi.append(centre[:2] + r)
    return np.array(lo).reshape(-1, 2), np.array(hi).reshape(-1, 2)


def _crossings(a: np.ndarray, b: np.ndarray, scene: Scene) -> list:
    """What the segment a->b meets: ``(slab, chord)`` and ``(body, screen)`` pairs."""
    lo, hi = _footprints(scene)
    near = np.all((np.minimum(a[:2], b[:2]) <= hi) & (np.maximum(a[:2], b[:2]) >= lo), axis=1)
    if not near.any():
        return []
    n_slabs = len(scene.slabs)
    out = []
    for i in np.flatnonzero(near[:n_slabs]):
        chord = _segment_slab_chord(a, b, scene.slabs[i])
        if chord is not None and chord > 0:
            out.append((scene.slabs[i], chord))
    for i in np.flatnonzero(near[n_slabs:]):
        scr = body_screen(a, b, scene.bodies[i], _BODY_MARGIN_M)
        if scr is not None:
            out.append((scene.bodies[i], scr))
    return out


def link_response(f_hz: np.ndarray, a: np.ndarray, b: np.ndarray, scene: Scene) -> np.ndarray | None:
    """Frequency response of what the segment a->b crosses (None if nothing)."""
    return crossings_response(f_hz, _crossings(np.asarray(a, float), np.asarray(b, float), scene))


def path_crossings(points, scene: Scene) -> list:
    """What every leg of the polyline meets (see :func:`crossings_response`); empty if nothing."""
    pts = [np.asarray(p, float) for p in points]
    return [c for a, b in zip(pts[:-1], pts[1:]) for c in _crossings(a, b, scene)]


def crossings_response(f_hz: np.ndarray, crossings) -> np.ndarray | None:
    """Product of the responses of what a path crosses (None if it crosses nothing)."""
    h = None
    for obj, what in crossings:
        if isinstance(obj, Slab):
            r = slab_transmission(f_hz, obj.material, obj.thickness, path_factor=what / obj.thickness)
        else:
            r = body_response(f_hz, what)
        h = r if h is None else h * r
    return h





def path_response(f_hz: np.ndarray, points, scene: Scene) -> np.ndarray | None:
    """Frequency response of what the polyline ``points`` (tx, bounce points..., rx)
    crosses: the product of :func:`link_response` over its legs (None if nothing)."""
    return crossings_response(f_hz, path_crossings(points, scene))
