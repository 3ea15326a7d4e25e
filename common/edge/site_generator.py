"""Generated sites: collapsed buildings with their anchors outside, written as scenario files.

``generate_site(seed, ...)`` draws one site from a seed and returns its TOML
text (with a header saying what it is) after validating it as a
:class:`common.edge.scenario.Scenario`; ``bench/sites.py --generate`` writes
them.  What a site holds:

* a site of up to 40 x 40 m: the image method's box, open to the sky with a
  ground bounce (Fresnel coefficient of medium-dry ground at the grazing angle
  of a typical link) where the anchors stand outside, a building's box with a
  floor and ceiling where they stand inside;
* a building of 1 to 4 rooms: exterior walls of concrete or brick, 10-30 cm;
  partitions of any ITU-R P.2040 building material, each with a free doorway
  the robots use and, in some, a second opening with a closed door;
* rubble: concrete slabs at random angles, some lying low (30-60 cm high);
* 4 to 8 anchors, outside the building on the ground or on tripods (0.2-2 m)
  in most sites, inside at mixed heights in the others; each announces its
  position with the error of its GPS receiver (RTK 2 cm, or standalone 2-5 m);
* 1 to 4 victims, standing, sitting or lying, in the open, behind a partition
  or a door or against one (a wall's inner face too: half of those drawn behind a
  wall), among the rubble, sometimes two close together;
* 1 to 3 robots whose closed paths visit every room through the doorways,
  out and back, at a speed that makes one loop 300-1500 epochs.

A site whose links cannot be received (fewer than four anchors above the
detector's threshold on more than 5 % of a path) is redrawn, up to 30 times,
then labelled in its header.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.edge.geodesy import Origin, enu_to_wgs84
from common.edge.scenario import Scenario, parse_scenario
from common.propagation.body import POSTURES
from common.propagation.materials import slab_reflection
from common.propagation.scene import Scene, paths_crossings

__all__ = ["generate_site", "GeneratedSite", "PARTITION_MATERIALS", "DOOR_MATERIALS", "SEARCH_PATTERNS", "SWEEP_LANE_M"]

PARTITION_MATERIALS = ("concrete", "brick", "plasterboard", "wood", "glass", "chipboard", "marble", "floorboard",
                       "ceiling_board")
DOOR_MATERIALS = ("wood", "glass", "plywood", "chipboard", "metal", "plasterboard")
DOORWAY_M = 1.0
WALL_HEIGHT_M = 3.0
#: the robots' search patterns: "tour" (a few random free points per room) or "sweep" (lanes
#: this far apart across every room, a boustrophedon)
SEARCH_PATTERNS = ("tour", "sweep")
SWEEP_LANE_M = 1.5


@dataclass
class GeneratedSite:
    seed: int
    toml: str
    scenario: Scenario
    labels: dict


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(round(float(v), 9))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def to_toml(data: dict, header: str) -> str:
    """The site as TOML: top-level keys, then tables, then arrays of tables (readable, commented)."""
    lines = ["# " + line if line else "#" for line in header.splitlines()]
    lines.append("")
    for k, v in data.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and v and not isinstance(v[0], dict)):
            lines.append(f"{k} = {_toml_value(v)}")

    def table(name, d):
        lines.append("")
        lines.append(f"[{name}]")
        subs = []
        for k, v in d.items():
            if isinstance(v, dict):
                lines.append(f"{k} = {{ " + ", ".join(f"{a} = {_toml_value(b)}" for a, b in v.items()) + " }")
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                subs.append((k, v))
            else:
                lines.append(f"{k} = {_toml_value(v)}")
        for k, items in subs:
            for it in items:
                lines.append("")
                lines.append(f"[[{name}.{k}]]")
                lines.extend(f"{a} = {_toml_value(b)}" for a, b in it.items())

    for k, v in data.items():
        if isinstance(v, dict):
            table(k, v)
    for k, v in data.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for it in v:
                lines.append("")
                lines.append(f"[[{k}]]")
                lines.extend(f"{a} = {_toml_value(b)}" for a, b in it.items())
    return "\n".join(lines) + "\n"


def _ground_reflection(height_m: float, distance_m: float) -> float:
    """Frequency-flat ground bounce: medium-dry ground at the link's grazing angle, 6.85 GHz, TE."""
    cos_inc = 2 * height_m / np.hypot(distance_m, 2 * height_m)
    r = slab_reflection(np.array([6.85e9]), "medium_dry_ground", 1.0, max(cos_inc, 1e-3), 1.0)[0]
    return float(np.clip(np.real(r), -1, 1))


class _Plan:
    """The building being drawn: rooms as boxes, walls as slabs with their openings."""

    def __init__(self, rng, x0, y0, w, h, n_rooms, exterior_slabs=True):
        self.rng = rng
        self.x0, self.y0, self.w, self.h = x0, y0, w, h
        self.slabs: list[dict] = []
        self.doorways: list[tuple[float, float]] = []       # free openings (centre) in partitions
        ext = rng.choice(["concrete", "brick"])
        t_ext = float(rng.uniform(0.10, 0.30))
        self.exterior = (str(ext), t_ext)
        x1, y1 = x0 + w, y0 + h
        for p0, p1 in (((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))):
            if not exterior_slabs:
                break               # the box itself is the building: its walls reflect in the image method
            self.slabs.append({"kind": "wall", "material": str(ext), "p0": list(p0), "p1": list(p1),
                               "height": WALL_HEIGHT_M, "thickness": round(t_ext, 3)})
        # rooms: columns along the longer side, or a 2 x 2 grid for four
        if n_rooms == 4:
            xs, ys = [x0, x0 + w * rng.uniform(0.4, 0.6), x1], [y0, y0 + h * rng.uniform(0.4, 0.6), y1]
        elif w >= h:
            xs, ys = [x0, *sorted(x0 + w * rng.uniform(0.25, 0.75, n_rooms - 1)), x1], [y0, y1]
        else:
            xs, ys = [x0, x1], [y0, *sorted(y0 + h * rng.uniform(0.25, 0.75, n_rooms - 1)), y1]
        xs = self._spread(xs)
        ys = self._spread(ys)
        self.rooms = [(xs[i], ys[j], xs[i + 1], ys[j + 1]) for i in range(len(xs) - 1) for j in range(len(ys) - 1)]
        for x in xs[1:-1]:
            self._partition((x, ys[0]), (x, ys[-1]), axis=1)
        for y in ys[1:-1]:
            self._partition((xs[0], y), (xs[-1], y), axis=0)

    @staticmethod
    def _spread(v, gap=2.5):
        v = list(v)
        for i in range(1, len(v) - 1):
            v[i] = float(np.clip(v[i], v[i - 1] + gap, v[-1] - gap * (len(v) - 1 - i)))
        return v

    def _partition(self, a, b, axis):
        """A partition from a to b along ``axis`` (0: x, 1: y) with a doorway in each room it borders."""
        rng = self.rng
        mat = str(rng.choice(PARTITION_MATERIALS))
        t = round(float(rng.uniform(0.05, 0.25) if mat in ("concrete", "brick", "marble") else rng.uniform(0.01, 0.12)), 3)
        lo, hi = a[axis], b[axis]
        fixed = a[1 - axis]
        # one free doorway per room crossed, and maybe a closed door
        cuts = []
        bounds = sorted({lo, hi, *[r[axis] for r in self.rooms], *[r[axis + 2] for r in self.rooms]})
        bounds = [x for x in bounds if lo - 1e-9 <= x <= hi + 1e-9]
        for s0, s1 in zip(bounds[:-1], bounds[1:]):
            if s1 - s0 < DOORWAY_M + 1.0:
                continue
            c = float(rng.uniform(s0 + 0.5 + DOORWAY_M / 2, s1 - 0.5 - DOORWAY_M / 2))
            cuts.append((c, False))
            if rng.random() < 0.5 and s1 - s0 > 2 * DOORWAY_M + 1.5:
                # a closed door in a second opening, away from the doorway
                for _ in range(10):
                    d = float(rng.uniform(s0 + 0.3 + DOORWAY_M / 2, s1 - 0.3 - DOORWAY_M / 2))
                    if abs(d - c) > DOORWAY_M + 0.3:
                        cuts.append((d, True))
                        break
        cuts.sort()
        start = lo
        for c, closed in cuts:
            self._segment(axis, fixed, start, c - DOORWAY_M / 2, "wall", mat, t)
            if closed:
                dm = str(rng.choice(DOOR_MATERIALS))
                self._segment(axis, fixed, c - DOORWAY_M / 2, c + DOORWAY_M / 2, "door", dm,
                              round(float(rng.uniform(0.003, 0.02) if dm in ("metal", "glass") else rng.uniform(0.03, 0.06)), 3),
                              height=2.0)
            else:
                p = [fixed, fixed]
                p[axis] = c
                self.doorways.append((p[0], p[1]) if axis == 1 else (c, fixed))
            start = c + DOORWAY_M / 2
        self._segment(axis, fixed, start, hi, "wall", mat, t)

    def _segment(self, axis, fixed, s0, s1, kind, mat, t, height=WALL_HEIGHT_M):
        if s1 - s0 < 0.05:
            return
        p0, p1 = [0.0, 0.0], [0.0, 0.0]
        p0[axis], p1[axis] = s0, s1
        p0[1 - axis] = p1[1 - axis] = fixed
        self.slabs.append({"kind": kind, "material": mat, "p0": [round(x, 3) for x in p0],
                           "p1": [round(x, 3) for x in p1], "height": height, "thickness": t})

    def room_of(self, p):
        for k, (ax, ay, bx, by) in enumerate(self.rooms):
            if ax <= p[0] <= bx and ay <= p[1] <= by:
                return k
        return None


def _free_point(rng, room, keep, margin=0.5, clear=0.6, tries=200):
    ax, ay, bx, by = room
    for _ in range(tries):
        p = np.array([rng.uniform(ax + margin, bx - margin), rng.uniform(ay + margin, by - margin)])
        if all(np.hypot(*(p - q)) >= clear + r for q, r in keep):
            return p
    return None


def _draw_rubble(rng, plan: _Plan, keep: list) -> list[dict]:
    """Concrete slabs at random angles, some lying low (each kept clear of by what follows)."""
    rubble = []
    for _ in range(int(rng.integers(0, 4))):
        room = plan.rooms[int(rng.integers(len(plan.rooms)))]
        c = _free_point(rng, room, keep, margin=0.8, clear=0.8)
        if c is None:
            continue
        ang = rng.uniform(0, np.pi)
        half = rng.uniform(0.3, 0.9)
        d = np.array([np.cos(ang), np.sin(ang)]) * half
        low = rng.random() < 0.5
        rubble.append({"kind": "rubble", "material": "concrete", "p0": [round(float(x), 3) for x in c - d],
                       "p1": [round(float(x), 3) for x in c + d], "height": round(float(rng.uniform(0.3, 0.6) if low else rng.uniform(0.8, 1.6)), 2),
                       "thickness": round(float(rng.uniform(0.1, 0.2)), 3)})
        keep.append((c, half + 0.4))

    return rubble


def _draw_victims(rng, plan: _Plan, keep: list, rubble: list[dict], outside: bool,
                  against: np.random.Generator | None = None) -> tuple[list, list]:
    """Victims: standing, sitting or lying, in the open, behind a partition or against a wall
    (with ``against``, the stream that draws those), by rubble, in pairs."""
    bodies, kinds = [], []
    n_vict = int(rng.integers(1, 5))
    for v in range(n_vict):
        posture = str(rng.choice(["standing", "sitting", "lying"]))
        wall_heading = None
        where = str(rng.choice(["open", "behind", "rubble", "pair"])) if v else str(rng.choice(["open", "behind", "rubble"]))
        p = None
        if where == "rubble" and rubble:
            r = rubble[int(rng.integers(len(rubble)))]
            c = (np.array(r["p0"]) + np.array(r["p1"])) / 2
            nrm = np.array([-(r["p1"][1] - r["p0"][1]), r["p1"][0] - r["p0"][0]])
            nrm /= np.linalg.norm(nrm)
            p = c + nrm * rng.choice([-1, 1]) * rng.uniform(0.45, 0.7)
        elif where == "behind":
            walls = [s for s in plan.slabs[4 if outside else 0:]]
            if walls:
                s = walls[int(rng.integers(len(walls)))]
                a, b = np.array(s["p0"]), np.array(s["p1"])
                t = rng.uniform(0.2, 0.8)
                nrm = np.array([-(b - a)[1], (b - a)[0]])
                nrm /= np.linalg.norm(nrm)
                p = a + (b - a) * t + nrm * rng.choice([-1, 1]) * rng.uniform(0.5, 0.9)
                if against is not None and against.random() < AGAINST_SHARE:
                    # against a wall or door (exterior walls' inner faces included), drawn from a
                    # stream of its own so that the rest of the site is drawn as before
                    placed = _against_wall(against, plan, posture)
                    if placed is not None:
                        where, p, wall_heading = "against", placed[0], placed[1]
        elif where == "pair" and bodies:
            p = np.array(bodies[-1]["position"]) + rng.normal(0, 1, 2) / np.sqrt(2) * 0.9
        if p is None or plan.room_of(p) is None:
            where = "open"
            p = _free_point(rng, plan.rooms[int(rng.integers(len(plan.rooms)))], keep, margin=0.7, clear=0.5)
        if p is None or plan.room_of(p) is None:
            continue
        room = plan.rooms[plan.room_of(p)]
        if where != "against":              # clear of the room's walls (an against victim touches one)
            p = np.array([np.clip(p[0], room[0] + 0.45, room[2] - 0.45), np.clip(p[1], room[1] + 0.45, room[3] - 0.45)])
        if any(np.hypot(*(p - q)) < r + 0.3 for q, r in keep[: len(plan.doorways)]):
            continue
        heading = round(float(rng.uniform(0, 180)), 1)
        bodies.append({"id": f"V{len(bodies) + 1}", "position": [round(float(x), 3) for x in p],
                       "posture": posture, "heading_deg": wall_heading if where == "against" else heading})
        kinds.append(where)
        keep.append((p, 0.9 if posture == "lying" else 0.5))

    return bodies, kinds


#: the share of the victims drawn "behind" a wall who lie, sit or stand against one instead
AGAINST_SHARE = 0.5


def _against_wall(rng, plan: _Plan, posture: str) -> tuple[np.ndarray, float] | None:
    """A body against a wall or door of the plan, inside the building: its centre half its
    depth from the face (standing and sitting: facing away from the wall; lying: along it)
    and 3-15 cm more, and its heading (deg).  None if the drawn spot is outside every room."""
    s = plan.slabs[int(rng.integers(len(plan.slabs)))]
    a, b = np.array(s["p0"], float), np.array(s["p1"], float)
    u = (b - a) / np.linalg.norm(b - a)
    nrm = np.array([-u[1], u[0]])
    length, width, _ = POSTURES[posture]
    lying = posture == "lying"
    off = s["thickness"] / 2 + (width if lying else length) / 2 + rng.uniform(0.03, 0.15)
    centre = a + (b - a) * rng.uniform(0.2, 0.8)
    for side in rng.permutation([-1.0, 1.0]):
        p = centre + nrm * side * off
        k = plan.room_of(p)
        if k is None:
            continue
        room = plan.rooms[k]
        # clear of the room's other walls (a lying body by its half length)
        m = max(0.45, length / 2 + 0.1) if lying else 0.45
        along = np.clip(p, [room[0] + m, room[1] + m], [room[2] - m, room[3] - m])
        q = p.copy()
        axis = 0 if abs(u[0]) > abs(u[1]) else 1                 # the coordinate along the wall
        q[axis] = along[axis]
        vec = u if lying else nrm
        return q, round(float(np.degrees(np.arctan2(vec[1], vec[0])) % 180.0), 1)
    return None


def _draw_anchors(rng, centre, w: float, h: float, site_wh, ring: float, outside: bool, gps: str) -> list:
    """Anchors around the building (outside: on the ground or tripods; inside: at mixed heights), with their GPS error."""
    n_anchors = int(rng.integers(4, 9))
    anchors = []
    angles = np.sort((rng.uniform(0, 2 * np.pi) + np.arange(n_anchors) * 2 * np.pi / n_anchors
                      + rng.normal(0, 0.25, n_anchors)) % (2 * np.pi))
    cx, cy = centre
    site_w, site_h = site_wh
    for k, ang in enumerate(angles):
        u = np.array([np.cos(ang), np.sin(ang)])
        # the building's edge along u, then out by 1 m to the ring
        s_edge = min(abs((w / 2) / u[0]) if abs(u[0]) > 1e-9 else np.inf,
                     abs((h / 2) / u[1]) if abs(u[1]) > 1e-9 else np.inf)
        if outside:
            s = s_edge + rng.uniform(1.0, ring)
            z = float(rng.choice([rng.uniform(0.2, 0.5), rng.uniform(1.2, 2.0)]))
        else:
            s = s_edge - rng.uniform(0.3, 0.6)
            z = float(rng.uniform(0.3, WALL_HEIGHT_M - 0.2))
        x = float(np.clip(cx + u[0] * s, 0.2, site_w - 0.2))
        y = float(np.clip(cy + u[1] * s, 0.2, site_h - 0.2))
        sigma = 0.02 if gps == "rtk" else float(rng.uniform(2.0, 5.0)) if gps == "standalone" else \
            (0.02 if rng.random() < 0.7 else float(rng.uniform(2.0, 5.0)))
        anchors.append((f"A{k + 1}", np.array([x, y, z]), k, sigma))

    return anchors


def _draw_robots(rng, plan: _Plan, keep: list, rubble: list[dict], search: str = "tour") -> list[dict]:
    """Robots on closed tours of the rooms through the doorways, none of whose legs meets a slab."""
    robots = []
    walls = Scene.model_validate({"slabs": plan.slabs + rubble})

    def leg_ok(p, q) -> bool:
        return not paths_crossings([np.array([[*p, 0.2], [*q, 0.2]])], walls)[0]
    for r in range(int(rng.integers(1, 4))):
        for _ in range(20):                     # a tour whose legs meet no wall, door or rubble
            route = _tour(rng, plan, keep, int(rng.integers(len(plan.rooms))), search, leg_ok)
            legs = np.c_[np.vstack([route, route[:1]]), np.full(len(route) + 1, 0.2)] if len(route) >= 3 else None
            if legs is not None and not paths_crossings([legs], walls)[0]:
                break
        else:
            continue
        length = float(np.sum(np.linalg.norm(np.diff(np.vstack([route, route[:1]]), axis=0), axis=1)))
        epochs = int(rng.integers(300, 1501))
        speed = float(np.clip(length / (epochs / 10.0), 0.1, 1.0))
        robots.append({"id": f"R{r + 1}", "path": [[round(float(a), 3), round(float(b), 3)] for a, b in route],
                       "speed_m_s": round(speed, 3), "height_m": round(float(rng.uniform(0.1, 0.3)), 2),
                       "clock_offset_s": float(rng.uniform(-10e-9, 10e-9)),
                       "clock_drift": float(rng.uniform(-0.1e-6, 0.1e-6)), "loop": True})

    return robots


def _draw(site: int, draw: int, anchors_outside: bool | None, gps: str, search: str = "tour") -> tuple[dict, dict]:
    rng = np.random.default_rng([site, draw])
    n_rooms = int(rng.integers(1, 5))
    w = float(rng.uniform(6, 9) * (1 + 0.5 * (n_rooms - 1)) if n_rooms < 4 else rng.uniform(9, 14))
    h = float(rng.uniform(5, 9) if n_rooms < 4 else rng.uniform(8, 12))
    w, h = min(w, 24.0), min(h, 24.0)
    outside = bool(rng.random() < 0.75) if anchors_outside is None else anchors_outside
    ring = float(rng.uniform(2.0, 6.0)) if outside else 0.0
    site_w, site_h = (min(w + 2 * ring + 1.0, 40.0), min(h + 2 * ring + 1.0, 40.0)) if outside else (w, h)
    bx0, by0 = (site_w - w) / 2, (site_h - h) / 2
    plan = _Plan(rng, bx0, by0, w, h, n_rooms, exterior_slabs=outside)
    keep: list[tuple[np.ndarray, float]] = [(np.array(d), 0.6) for d in plan.doorways]

    rubble = _draw_rubble(rng, plan, keep)
    bodies, kinds = _draw_victims(rng, plan, keep, rubble, outside, np.random.default_rng([site, draw, 1]))
    cx, cy = bx0 + w / 2, by0 + h / 2
    anchors = _draw_anchors(rng, (cx, cy), w, h, (site_w, site_h), ring, outside, gps)
    n_anchors = len(anchors)
    robots = _draw_robots(rng, plan, keep, rubble, search)

    lat0, lon0 = 48.39 + rng.uniform(0, 0.02), -4.51 + rng.uniform(0, 0.02)
    origin = Origin(lat0, lon0, 50.0)
    if outside:
        mean_d = float(np.mean([np.hypot(*(a[1][:2] - [cx, cy])) for a in anchors]))
        z0 = _ground_reflection(float(np.mean([a[1][2] for a in anchors])), mean_d)
        refl = {"x0": 0.0, "x1": 0.0, "y0": 0.0, "y1": 0.0, "z0": round(z0, 3), "z1": 0.0}
        height = WALL_HEIGHT_M + 1.0
    else:
        refl = {"x0": -0.4, "x1": -0.4, "y0": -0.4, "y1": -0.4, "z0": -0.5, "z1": -0.4}
        height = WALL_HEIGHT_M
    data = {
        "site_id": f"gen{site}",
        "origin": {"lat_deg": round(lat0, 9), "lon_deg": round(lon0, 9), "alt_m": 50.0},
        "room": {"size_m": [round(site_w, 3), round(site_h, 3), height], "reflection": refl},
        "radio": {"fs_hz": 10e9, "symbol_period_s": "auto", "n_symbols": 16, "channel_model": "CM1",
                  "snr_1m_db": 50.0, "estimator": "dt_leading_edge"},
        "timing": {"mode": "tdma", "rate_hz": 10.0},
        "anchors": [],
        "robots": robots,
        "scene": {"slabs": plan.slabs + rubble, "bodies": bodies},
    }
    for aid, enu, k, sigma in anchors:
        lat, lon, alt = enu_to_wgs84(enu, origin)
        data["anchors"].append({"id": aid, "lat_deg": round(float(lat), 10), "lon_deg": round(float(lon), 10),
                                "alt_m": round(float(alt), 4), "pulse": k, "gps_sigma_m": sigma})
    labels = {"rooms": n_rooms, "anchors_outside": outside, "anchors": n_anchors,
              "exterior": {"material": plan.exterior[0], "thickness_m": round(plan.exterior[1], 3)},
              "concrete": any(s["material"] == "concrete" for s in plan.slabs + rubble),
              "rubble": len(rubble), "victims": [{"id": b["id"], "posture": b["posture"], "where": k}
                                                  for b, k in zip(bodies, kinds)],
              "gps": gps, "robots": len(robots), "search": search}
    return data, labels


def _tour(rng, plan: _Plan, keep, start: int, search: str = "tour", leg_ok=None) -> list:
    """A closed walk from room ``start`` that visits every room it can reach through the free
    doorways (depth first, back out through the same doorway): a few free points in each
    (``search="tour"``), or lanes across each (``"sweep"``: :func:`_sweep_points`, the points
    kept clear of the victims and the rubble and joined by legs that ``leg_ok``)."""
    seen = set()
    route: list = []
    clear = keep[len(plan.doorways):]

    def visit(k):
        seen.add(k)
        room = plan.rooms[k]
        if search == "sweep":
            def joins(p, q):
                return _segment_clear(p, q, clear) and leg_ok(p, q)
            for q in _sweep_points(rng, room):
                if not all(np.hypot(*(q - c)) >= 0.5 + r for c, r in clear):
                    continue
                if not route or joins(route[-1], q):
                    route.append(q)
                    continue
                # round an obstacle: through a point beside the leg's middle, or two beside its
                # ends, inside the room
                p0 = route[-1]
                u = (q - p0) / max(np.hypot(*(q - p0)), 1e-9)
                for off in (0.75, -0.75, 1.5, -1.5, 2.5, -2.5):
                    n = off * np.array([-u[1], u[0]])
                    for via in ([(p0 + q) / 2 + n], [p0 + n, q + n]):
                        legs = [p0, *via, q]
                        if (all(room[0] + 0.5 <= w[0] <= room[2] - 0.5 and room[1] + 0.5 <= w[1] <= room[3] - 0.5
                                for w in via) and all(joins(a, b) for a, b in zip(legs[:-1], legs[1:]))):
                            route.extend(legs[1:])
                            break
                    else:
                        continue
                    break
        else:
            for _ in range(int(rng.integers(3, 6)) + (3 if len(plan.rooms) == 1 else 0)):
                q = _free_point(rng, room, keep, margin=0.6, clear=0.5)
                if q is not None and (not route or _segment_clear(route[-1], q, clear)):
                    route.append(q)
        for j in range(len(plan.rooms)):
            if j in seen:
                continue
            door = _doorway_between(plan, room, plan.rooms[j])
            if door is None:
                continue
            route.extend(door)
            visit(j)
            route.extend(door[::-1])

    visit(start)
    return route


def _sweep_points(rng, room, lane_m: float = SWEEP_LANE_M, margin: float = 0.6, step_m: float = 1.0) -> list:
    """A boustrophedon over a room: lanes along its longer side, ``lane_m`` apart (at a random
    offset), ``margin`` from its walls, with a point every ``step_m`` or less along each; from a
    random corner."""
    ax, ay, bx, by = room
    along_x = (bx - ax) >= (by - ay)
    (a0, a1), (c0, c1) = ((ax, bx), (ay, by)) if along_x else ((ay, by), (ax, bx))
    a0, a1, c0, c1 = a0 + margin, a1 - margin, c0 + margin, c1 - margin
    if a1 <= a0 or c1 < c0:
        return []
    lanes = c0 + (c1 - c0) % lane_m * rng.random() + lane_m * np.arange(int((c1 - c0) // lane_m) + 1)
    if rng.random() < 0.5:
        lanes = lanes[::-1]
    ts = np.linspace(a0, a1, max(2, int(np.ceil((a1 - a0) / step_m)) + 1))
    flip = rng.random() < 0.5
    out = []
    for i, c in enumerate(lanes):
        for t in (ts[::-1] if (i % 2 == 1) != flip else ts):
            out.append(np.array([t, c]) if along_x else np.array([c, t]))
    return out


def _segment_clear(p, q, keep, clear=0.4) -> bool:
    """True if the floor segment p -> q stays ``clear`` away from every kept circle."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    d = q - p
    for c, r in keep:
        t = float(np.clip((c - p) @ d / max(d @ d, 1e-12), 0, 1))
        if np.hypot(*(p + d * t - c)) < r + clear - 0.3:
            return False
    return True


def _doorway_between(plan: _Plan, a, b):
    """Points on each side of a free doorway joining rooms a and b (None if they do not touch)."""
    for d in plan.doorways:
        d = np.array(d)
        for off in (np.array([0.6, 0.0]), np.array([0.0, 0.6])):
            p, q = d - off, d + off
            ra, rb = plan.room_of(p), plan.room_of(q)
            if {ra, rb} == {plan.rooms.index(a), plan.rooms.index(b)}:
                return [p, q] if ra == plan.rooms.index(a) else [q, p]
    return None


def generate_site(seed: int, anchors_outside: bool | None = None, gps: str = "rtk",
                  max_tries: int = 30, search: str = "tour") -> GeneratedSite:
    """One generated site from ``seed`` (redrawn from derived seeds until its link budget works).
    ``search``: the robots' search pattern (:data:`SEARCH_PATTERNS`); a seed's building, anchors
    and victims (in site coordinates) are the same with either, unless the link budget of one
    makes the site be redrawn."""
    if gps not in ("rtk", "standalone", "mixed"):
        raise ValueError("gps must be rtk, standalone or mixed")
    if search not in SEARCH_PATTERNS:
        raise ValueError(f"search must be one of {', '.join(SEARCH_PATTERNS)}, not {search!r}")
    last = None
    for attempt in range(max_tries):
        data, labels = _draw(seed, attempt, anchors_outside, gps, search)
        if not data["robots"] or not data["scene"]["bodies"]:
            continue
        header = _header(seed, attempt, labels, None)
        sc = parse_scenario(to_toml(data, header), f"(generated site {seed})")
        budget = sc.budget()
        worst = min(b.fixable_fraction for b in budget.values())
        last = (data, labels, budget, attempt)
        if worst >= 0.95:
            break
    if last is None:
        raise ValueError(f"site {seed}: no drawable site in {max_tries} tries")
    data, labels, budget, attempt = last
    labels["budget"] = {rid: {"fixable_fraction": round(b.fixable_fraction, 4), "peb_median_m": b.peb_median_m,
                              "peb_p95_m": b.peb_p95_m} for rid, b in budget.items()}
    labels["workable"] = min(b.fixable_fraction for b in budget.values()) >= 0.95
    text = to_toml(data, _header(seed, attempt, labels, budget))
    return GeneratedSite(seed, text, parse_scenario(text, f"(generated site {seed})"), labels)


def _header(seed, attempt, labels, budget) -> str:
    v = ", ".join(f"{x['id']} {x['posture']} ({x['where']})" for x in labels["victims"])
    lines = [f"Generated site {seed} (draw {attempt}): python bench/sites.py --generate 1 --seed {seed}",
             f"A building of {labels['rooms']} room(s), exterior walls of {labels['exterior']['material']} "
             f"{labels['exterior']['thickness_m'] * 100:.0f} cm, {labels['rubble']} rubble slab(s);",
             f"{labels['anchors']} anchors {'outside the building' if labels['anchors_outside'] else 'inside'} "
             f"(GPS: {labels['gps']}); {labels['robots']} robot(s)"
             f"{' sweeping every room' if labels.get('search') == 'sweep' else ''}; victims: {v}."]
    if budget is not None:
        for rid, b in budget.items():
            lines.append(f"Link budget of {rid}: {b.describe()}")
        if not labels.get("workable", True):
            lines.append("NOT WORKABLE: more than 5 % of a path lacks four receivable anchors.")
    lines.append("ENU metres are relative to [origin]; the site's box is [room].")
    return "\n".join(lines)
