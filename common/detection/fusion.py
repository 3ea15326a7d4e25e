"""Victim localization from link detections: a shadow-evidence image on a floor grid.

Each detection is a link (anchor position, robot position estimate with its
covariance, time, and the detector's probability ``p`` that a body is on it).
As in radio tomographic imaging (Wilson & Patwari 2010), every link casts
evidence on the floor cells whose body column (a vertical segment from the
floor to a body's height) comes within ``radius_m`` (plus the robot's
position sigma) of the link, weighted down linearly with the distance.  There
is one image per posture (``body_heights_m``: standing, sitting, lying): a
clear link that passes a metre above a cell says nobody stands there, not
that nobody lies there, so a lying victim is sought in the image of the links
that pass below 0.28 m, where the links over it do not count against it.

What a link adds to the cells it passes (``evidence``):

* ``"anchor_rate"`` (the default, with ``threshold=5``): its likelihood ratio,
  ``log(Pd / Pb)`` if called blocked, ``log((1 - Pd) / (1 - Pb))`` if clear (mixed by
  ``p``).  ``Pd`` is the detector's rate of blocked calls on links a body shadows
  (``body_detection``, measured on training sites) and ``Pb`` the rate at which the
  links of the same anchor through the same walls and doors of the plan are called
  blocked.  So an anchor's links together add nothing where they all pass (its own
  cell: without a plan the share of blocked calls there is the anchor's, and the sum
  is minus its divergence from ``Pd``), and what a wall of the plan makes the detector
  call on the links through it is the wall's (a victim that most of one anchor's links
  through a wall pass raises that rate itself).
* ``"logit"`` (with ``threshold=10``): its log-odds ``logit(p)``, positive for a blocked
  link (a victim is somewhere on it), negative for a clear one (nobody is there).  What
  walls, rubble and bodies block from one anchor then piles up at the anchor's own cell.

On held-out generated sites the likelihood ratio finds more victims with fewer false
ones than the log-odds; docs/sites.md and docs/detection.md have the figures.

The sum is an evidence image (back-projection).  Victims come out of the images by an
explaining-away pursuit (method ``"pursuit"``, the default): the strongest peak of any image,
where the most blocked links cross and the fewest clear links pass, is a
victim if at least ``min_detections`` blocked links pass over it; the blocked
links that pass near it are then explained and taken out, the image is
recomputed from the others, and the search goes on.  A peak inside a wall or door of
the plan (grown by ``wall_margin_m``) is the wall's: it explains its links and nothing is
reported, unless it lies beside the wall's face and its image falls off along the wall
within ``wall_ridge_m`` (a body against the wall, not the wall's long ridge).  The ghosts where two
victims' shadows cross lose their support once the real victims have claimed
their links.  With ``min_anchors=2`` (an option; the default, 1, does not test
it) a peak over which the links (blocked or clear) of fewer than ``min_anchors``
anchors pass (each with ``min_links_per_anchor``) is set aside without explaining
its links: every link of an anchor passes over the anchor's own
cell and no other anchor's does, so what walls, rubble and bodies block from one
anchor piles up there, and a victim reported at the anchor would take the links of
the real victims with it.  Each victim gets the peak refined to the evidence-weighted
centroid of its neighbourhood, a sigma from the spread of the region around
it, the number of blocked links it explains, and the first and last times it
was seen.  Clear links are what separates two victims close together and what
trims the long shadow a single viewing direction leaves.  A victim whose peak
is under ``relative`` times the strongest one is dropped (a last guard against
remnants; a victim seen by fewer links than another scores lower, so the
guard is kept loose).

Method ``"tomography"`` runs the same pursuit over the damped least-squares
image (regularized RTI) instead; it is kept for comparison: the inversion
favours the cells where a fan of blocked links converges and pulls a victim
seen mostly from one side along that fan.  docs/detection.md gives the
figures and the choice against least-squares intersection.

Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.linalg import lsmr

__all__ = ["FusionParams", "LinkObservation", "ShadowGrid", "Victim"]


@dataclass(frozen=True)
class LinkObservation:
    """One link's verdict.  Positions (m) are site ENU; ``robot_cov_m2`` is (3, 3)."""

    anchor_m: np.ndarray
    robot_m: np.ndarray
    robot_cov_m2: np.ndarray
    t: float
    p_human: float


@dataclass(frozen=True)
class Victim:
    id: int
    enu_m: np.ndarray
    sigma_m: float
    detections: int
    first_seen: float
    last_seen: float
    score: float


@dataclass(frozen=True)
class FusionParams:
    cell_m: float = 0.05
    radius_m: float = 0.25
    #: the body columns the links are judged against, one evidence image each: standing,
    #: sitting and lying (:data:`common.propagation.body.POSTURES`)
    body_heights_m: tuple[float, ...] = (1.75, 1.0, 0.28)
    #: ... and their length along the body (:data:`common.propagation.body.POSTURES`).  With
    #: ``lying_extent`` (an option: a wash on generated training sites, docs/sites.md), a body
    #: whose half length exceeds ``local_radius_m + radius_m`` (lying) is taken to spread its
    #: evidence along it, its peak at its head or feet: the victim is the centre of the
    #: connected region around the peak above ``long_fraction`` of it, within the body's
    #: length, and it explains the blocked links over that region (without it, one lying body
    #: can come out as two or three victims 0.5-0.9 m from its centre)
    body_lengths_m: tuple[float, ...] = (0.28, 0.60, 1.75)
    lying_extent: bool = False
    #: pursuit: a peak below this evidence ends the search (None: 5 for ``"anchor_rate"``, 10
    #: for ``"logit"``; the likelihood ratio weighs about 0.4 times a link's log-odds)
    threshold: float | None = None
    relative: float = 0.2
    relative_within_m: float | None = None
    min_detections: int = 8
    #: pursuit: a victim's cell is crossed by the links (blocked or clear) of this many
    #: anchors, each with this many (where one anchor's links alone pass, at the anchor
    #: itself or along one line of sight, the place is not determined)
    min_anchors: int = 1
    min_links_per_anchor: int = 3
    #: ... within this horizontal distance of an anchor (None: everywhere); the rescuers
    #: who set an anchor up saw its surroundings
    anchor_zone_m: float | None = None
    max_peaks: int = 20              # pursuit: peaks examined at most (set-aside ones count)
    #: pursuit: a peak within a wall or door of the plan (its half thickness and this much: a
    #: body's centre is at least half its depth, 0.14 m standing, from the wall's face) is the
    #: wall's: its blocked links are explained by the wall and no victim is reported
    wall_margin_m: float = 0.14
    #: ... except a peak beside the wall's face (outside its thickness) whose image falls under
    #: ``wall_ridge_fraction`` of the peak at ``wall_ridge_m`` either way along the wall: a
    #: compact shadow, a body against the wall, not the wall's long one (0: no such exception)
    wall_ridge_m: float = 0.5
    wall_ridge_fraction: float = 0.5
    claim_weight: float = 0.2        # a link passes over a cell: its footprint weight there exceeds this
    claim_reach_m: float = 0.25      # pursuit: a victim explains the blocked links over cells this close to it
    p_clip: float = 0.995
    #: what a link's verdict weighs (see the module's doc): ``"logit"``, its log-odds; or
    #: ``"anchor_rate"``, the likelihood ratio of a body on the link against the rate at which
    #: the links of its anchor through the same walls and doors of the plan are called blocked
    evidence: str = "anchor_rate"
    #: ``"place_rate"`` (an option): as ``"anchor_rate"``, but at each place the rate of a
    #: group is counted without its links that pass within ``place_m`` of that place (blocks
    #: of ``place_block_m``), where at least ``place_min_share`` of the group's links (and
    #: ``base_links``) are left: a victim does not set the rate it is judged against, and at an
    #: anchor's own place (where all of its links pass) the group's rate stands
    place_m: float = 0.5
    place_block_m: float = 0.5
    place_min_share: float = 0.5
    #: the detector's rate of blocked calls on links a body shadows (measured on training sites)
    body_detection: float = 0.79
    #: ``"anchor_rate"``: that rate is shrunk by this many links toward the anchor's share, and
    #: that toward ``base_blocked``
    base_blocked: float = 0.05
    base_links: float = 20.0
    method: str = "pursuit"          # or "tomography" (the damped least-squares image; docs/detection.md)
    local_radius_m: float = 0.25     # pursuit: the peak's refinement window
    local_fraction: float = 0.7      # pursuit: cells above this fraction of the peak refine it
    long_fraction: float = 0.3       # ... of a lying body, whose evidence runs along it
    damp: float = 0.3                # tomography only
    image_threshold: float = 0.35    # tomography only

    def __post_init__(self) -> None:
        if self.method not in ("pursuit", "tomography"):
            raise ValueError(f"unknown fusion method {self.method!r}; choose 'pursuit' or 'tomography'")
        if not self.body_heights_m or min(self.body_heights_m) <= 0:
            raise ValueError("body_heights_m needs one or more heights > 0")
        if len(self.body_lengths_m) < len(self.body_heights_m) or min(self.body_lengths_m) <= 0:
            raise ValueError("body_lengths_m needs a length > 0 per body height")
        if self.evidence not in ("logit", "anchor_rate", "place_rate"):
            raise ValueError(f"unknown fusion evidence {self.evidence!r}; choose 'logit', 'anchor_rate' "
                             "or 'place_rate'")
        if not (self.place_m >= 0 and self.place_block_m > 0 and 0 <= self.place_min_share <= 1):
            raise ValueError("place_rate needs place_m >= 0, place_block_m > 0, 0 <= place_min_share <= 1")
        if not 0 < self.base_blocked < self.body_detection < 1:
            raise ValueError("fusion needs 0 < base_blocked < body_detection < 1")

    @property
    def peak_threshold(self) -> float:
        """``threshold``, or its evidence's own value when it is None (derived, so that
        ``dataclasses.replace(params, evidence=...)`` never carries the other one's)."""
        if self.threshold is not None:
            return self.threshold
        return 10.0 if self.evidence == "logit" else 5.0


@dataclass
class ShadowGrid:
    """The evidence floor image and the links that built it.

    Parameters
    ----------
    lo_m, hi_m : array-like, shape (2,)
        Floor bounds (m).
    """

    lo_m: np.ndarray
    hi_m: np.ndarray
    params: FusionParams = field(default_factory=FusionParams)
    #: the site's plan as the fusion knows it: walls and doors as rows ``(x0, y0, x1, y1,
    #: thickness)`` (m); a peak inside one is the wall's, not a body's (see the pursuit)
    walls: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.lo_m = np.asarray(self.lo_m, float)[:2]
        self.hi_m = np.asarray(self.hi_m, float)[:2]
        if np.any(self.hi_m <= self.lo_m):
            raise ValueError("fusion grid bounds must have hi > lo")
        c = self.params.cell_m
        self.xs = np.arange(self.lo_m[0] + c / 2, self.hi_m[0], c)
        self.ys = np.arange(self.lo_m[1] + c / 2, self.hi_m[1], c)
        self.shape = (self.xs.size, self.ys.size)
        self._cells = np.stack(np.meshgrid(self.xs, self.ys, indexing="ij"), axis=-1)
        self._in_wall = _inside_walls(self._cells.reshape(-1, 2), self.walls, self.params.wall_margin_m)
        # the band beside a wall's faces (inside the margin, outside the thickness) and, per
        # cell there, the direction along its wall
        self._beside_wall, self._wall_dir = _beside_walls(self._cells.reshape(-1, 2), self.walls,
                                                          self.params.wall_margin_m, self.params.wall_ridge_m)
        # per link: per body height its footprint cells and weights; tomography target 2p - 1,
        # time, log-odds
        self._rows: list[tuple[tuple, float, float, float]] = []
        self._anchor_of: list[int] = []          # per row, which anchor (by position) sent it
        self._anchors: dict[tuple, int] = {}
        self._group_of: list[int] = []           # per row: its anchor and the plan's walls it crosses
        self._groups: dict[tuple, int] = {}

    def _footprint(self, obs: LinkObservation, h: float) -> np.ndarray:
        """Weights in [0, 1] of the cells whose body column of height ``h`` the link passes near.

        The distance from a cell's column (floor to ``h``) to the link
        is the horizontal distance where the link runs below the body's height
        and the 3-D distance to the column's top where it runs above it (up to
        ``radius_m`` above: higher, no body reaches it); the weight falls
        linearly from 1 on the link to 0 at ``radius_m`` plus the robot's
        position sigma.
        """
        p = self.params
        a, r = np.asarray(obs.anchor_m, float), np.asarray(obs.robot_m, float)
        reach = _below(r[2], a[2], h + p.radius_m)
        out = np.zeros(self.shape)
        if reach is None:
            return out
        low = _below(r[2], a[2], h)

        def at(s: float) -> np.ndarray:                # the point at s along robot -> anchor
            return r + s * (a - r)

        ends = np.array([at(reach[0]), at(reach[1])])
        pos_sigma = float(np.sqrt(max(np.trace(np.asarray(obs.robot_cov_m2)[:2, :2]), 0.0)))
        rad = p.radius_m + pos_sigma
        # only the cells around the reachable part can be touched
        c = p.cell_m
        lo = np.clip(np.floor((ends[:, :2].min(axis=0) - rad - self.lo_m) / c).astype(int), 0, out.shape)
        hi = np.clip(np.ceil((ends[:, :2].max(axis=0) + rad - self.lo_m) / c).astype(int), 0, out.shape)
        if np.any(hi <= lo):
            return out
        sub = self._cells[lo[0]:hi[0], lo[1]:hi[1]].reshape(-1, 2)
        d = np.full(len(sub), np.inf)
        if low is not None:
            d = _segment_distance(sub, at(low[0])[:2], at(low[1])[:2])
        # the part above the body's height (z is linear along the link, so it is the
        # reachable interval less the low one): distance to the top of each column
        if low is None:
            high = reach
        elif a[2] >= r[2]:
            high = (low[1], reach[1])
        else:
            high = (reach[0], low[0])
        if high[1] > high[0]:
            tops = np.column_stack([sub, np.full(len(sub), h)])
            d = np.minimum(d, _segment_distance(tops, at(high[0]), at(high[1])))
        near = np.clip(1.0 - d / rad, 0.0, 1.0)
        out[lo[0]:hi[0], lo[1]:hi[1]] = near.reshape(hi[0] - lo[0], hi[1] - lo[1])
        return out

    def add(self, obs: LinkObservation) -> None:
        """Fold one link's evidence into the image."""
        pc = float(np.clip(obs.p_human, 1 - self.params.p_clip, self.params.p_clip))
        lg = float(np.log(pc / (1 - pc)))
        prints = []
        for h in self.params.body_heights_m:
            flat = self._footprint(obs, h).ravel()
            nz = np.flatnonzero(flat)
            prints.append((nz, flat[nz]))
        if prints[0][0].size:         # the tallest column: a link that misses it misses them all
            self._rows.append((tuple(prints), 2 * pc - 1, float(obs.t), lg))
            key = tuple(np.round(np.asarray(obs.anchor_m, float), 2))
            self._anchor_of.append(self._anchors.setdefault(key, len(self._anchors)))
            if self.params.evidence != "logit":       # only the rates read the groups
                crossed = _crossed_walls(np.asarray(obs.anchor_m, float)[:2], np.asarray(obs.robot_m, float)[:2],
                                         self.walls)
                self._group_of.append(self._groups.setdefault((self._anchor_of[-1], crossed.tobytes()),
                                                              len(self._groups)))

    def evidence(self, max_cells: int = 160) -> tuple[np.ndarray, float]:
        """The evidence floor image of every link (each link's weight, see ``evidence``; the
        pursuit's first images: positive where blocked links cross, negative where clear ones
        pass; per cell the posture's image of
        largest magnitude), shape (east, north), pooled by its largest magnitude to at most
        ``max_cells`` a side; and its cell size (m)."""
        img = np.zeros(self.shape)
        if self._rows:
            Ws = [self._system(k)[0] for k in range(len(self.params.body_heights_m))]
            if self.params.evidence == "place_rate":
                ones = np.ones(len(self._rows))
                imgs = [np.asarray(Wp.T @ ones).reshape(self.shape) for Wp in self._weighted(Ws)]
            else:
                w = self._weights(np.array([r[3] for r in self._rows]))
                imgs = [np.asarray(W.T @ w).reshape(self.shape) for W in Ws]
            img = _largest(np.stack(imgs))
        k = max(1, int(np.ceil(max(self.shape) / max_cells)))
        if k > 1:
            nx, ny = -(-self.shape[0] // k), -(-self.shape[1] // k)
            pad = np.zeros((nx * k, ny * k))
            pad[:self.shape[0], :self.shape[1]] = img
            blocks = pad.reshape(nx, k, ny, k).transpose(0, 2, 1, 3).reshape(nx, ny, k * k)
            idx = np.abs(blocks).argmax(axis=2)
            img = np.take_along_axis(blocks, idx[..., None], axis=2)[..., 0]
        return img, self.params.cell_m * k

    def victims(self) -> list[Victim]:
        """Current victim estimates, strongest first."""
        if not self._rows:
            return []
        found = (self._victims_by_evidence_pursuit() if self.params.method == "pursuit"
                 else self._victims_by_tomography())
        p = self.params
        if found:
            # a remnant: weaker than ``relative`` times a victim within ``relative_within_m``
            # of it (None: anywhere on the site)
            found = [v for v in found if not any(
                u.score * p.relative > v.score and (p.relative_within_m is None or
                                                     np.hypot(*(u.enu_m[:2] - v.enu_m[:2])) <= p.relative_within_m)
                for u in found)]
        return [Victim(i + 1, v.enu_m, v.sigma_m, v.detections, v.first_seen, v.last_seen, v.score)
                for i, v in enumerate(found)]

    def _system(self, k: int = 0):
        """Footprint matrix ``W`` (links x cells) of body height ``k``, per-link tomography
        targets, log-odds and times."""
        rows = self._rows
        idx = np.concatenate([r[0][k][0] for r in rows])
        val = np.concatenate([r[0][k][1] for r in rows])
        ptr = np.r_[0, np.cumsum([r[0][k][0].size for r in rows])]
        W = csr_matrix((val, idx, ptr), shape=(len(rows), int(np.prod(self.shape))))
        return W, np.array([r[1] for r in rows]), np.array([r[3] for r in rows]), np.array([r[2] for r in rows])

    def _weights(self, lg: np.ndarray) -> np.ndarray:
        """What each link adds to the cells it passes: its log-odds ``lg`` (``evidence="logit"``)
        or its likelihood ratio (``"anchor_rate"``, :meth:`_rate_weights`)."""
        return lg if self.params.evidence == "logit" else self._rate_weights()

    def _weighted(self, Ws: list) -> list:
        """``"place_rate"``: per posture, the footprint matrix with each entry times what its link
        adds at that cell, its likelihood ratio against its group's rate at that place
        (:meth:`_place_rates`)."""
        rates, block_of = self._place_rates(Ws[0])
        pc, _ = self._calls()
        group = np.asarray(self._group_of)
        out = []
        for W in Ws:
            row = np.repeat(np.arange(W.shape[0]), np.diff(W.indptr))
            w = _rate_ratio(pc[row], self.params.body_detection, rates[group[row], block_of[W.indices]])
            out.append(csr_matrix((W.data * w, W.indices, W.indptr), shape=W.shape))
        return out

    def _place_rates(self, W: csr_matrix) -> tuple[np.ndarray, np.ndarray]:
        """Per group and floor block, the rate its links are called blocked at, counted without
        the group's links that pass within ``place_m`` of the block (the tallest posture's
        footprint ``W``), where enough are left (``place_min_share`` of the group, and
        ``base_links``); else the group's own rate (:meth:`_rate_weights`).  And each cell's
        block."""
        p = self.params
        nbx = int(np.ceil((self.hi_m[0] - self.lo_m[0]) / p.place_block_m))
        nby = int(np.ceil((self.hi_m[1] - self.lo_m[1]) / p.place_block_m))
        ij = np.floor((self._cells.reshape(-1, 2) - self.lo_m) / p.place_block_m).astype(int)
        block_of = np.clip(ij[:, 0], 0, nbx - 1) * nby + np.clip(ij[:, 1], 0, nby - 1)
        n_blocks = nbx * nby
        row = np.repeat(np.arange(W.shape[0]), np.diff(W.indptr)).astype(np.int64)
        pairs = np.unique(row * n_blocks + block_of[W.indices])
        link, blk = pairs // n_blocks, pairs % n_blocks
        reach = int(np.ceil(p.place_m / p.place_block_m - 1e-9))
        bx, by = blk // nby, blk % nby
        grown = []
        for dx in range(-reach, reach + 1):
            for dy in range(-reach, reach + 1):
                ok = (bx + dx >= 0) & (bx + dx < nbx) & (by + dy >= 0) & (by + dy < nby)
                grown.append(link[ok] * n_blocks + (bx[ok] + dx) * nby + by[ok] + dy)
        pairs = np.unique(np.concatenate(grown))
        link, blk = pairs // n_blocks, pairs % n_blocks
        _, called = self._calls()
        group = np.asarray(self._group_of)
        n_g = len(self._groups)
        near_n = np.bincount(group[link] * n_blocks + blk, minlength=n_g * n_blocks).reshape(n_g, n_blocks)
        near_b = np.bincount(group[link] * n_blocks + blk, weights=called[link],
                             minlength=n_g * n_blocks).reshape(n_g, n_blocks)
        tot_n = np.bincount(group, minlength=n_g).astype(float)
        tot_b = np.bincount(group, weights=called, minlength=n_g)
        # the prior each group's rate is shrunk toward: its anchor's share (as _rate_weights)
        g_anchor = np.zeros(n_g, int)
        g_anchor[group] = np.asarray(self._anchor_of)
        prior = self._anchor_shares(called)[g_anchor][:, None]
        rest_n, rest_b = tot_n[:, None] - near_n, tot_b[:, None] - near_b
        own = (tot_b[:, None] + prior * p.base_links) / (tot_n[:, None] + p.base_links)
        left = (rest_b + prior * p.base_links) / (rest_n + p.base_links)
        use = (rest_n >= p.place_min_share * tot_n[:, None]) & (rest_n >= p.base_links)
        return np.minimum(np.where(use, left, own), p.body_detection), block_of

    def _rate_weights(self) -> np.ndarray:
        """Per link, ``log(Pd / Pb)`` if called blocked, ``log((1 - Pd) / (1 - Pb))`` if clear
        (mixed by ``p``): ``Pd`` = ``body_detection``, ``Pb`` the share of blocked calls among
        the links of the same anchor through the same walls and doors of the plan, shrunk by
        ``base_links`` toward the anchor's share, and that toward ``base_blocked``.  Where all
        of an anchor's links pass (its own cell) their sum is minus the divergence of the
        anchor's share from ``Pd`` (without a plan; with one, of each group's share), never
        above zero."""
        p = self.params
        pc, called = self._calls()
        pb = self._anchor_shares(called)[np.asarray(self._anchor_of)]
        group = np.asarray(self._group_of)
        n_g = np.bincount(group, minlength=len(self._groups))[group]
        pb = (np.bincount(group, weights=called, minlength=len(self._groups))[group] + pb * p.base_links) / (
            n_g + p.base_links)
        return _rate_ratio(pc, p.body_detection, np.minimum(pb, p.body_detection))

    def _calls(self) -> tuple[np.ndarray, np.ndarray]:
        """Per link, the detector's probability of a body, and 1.0 where it is called blocked."""
        pc = (np.array([r[1] for r in self._rows]) + 1) / 2
        return pc, (pc > 0.5).astype(float)

    def _anchor_shares(self, called: np.ndarray) -> np.ndarray:
        """Per anchor, its share of blocked calls shrunk by ``base_links`` toward ``base_blocked``
        (the prior every group's rate of that anchor is shrunk toward)."""
        p = self.params
        anchor = np.asarray(self._anchor_of)
        n_a = np.bincount(anchor, minlength=len(self._anchors))
        return ((np.bincount(anchor, weights=called, minlength=len(self._anchors)) + p.base_blocked * p.base_links)
                / (n_a + p.base_links))

    def _images_of_active(self, Ws: list, lg: np.ndarray):
        """``active -> images`` (posture x cells): the evidence of the active links, for the
        pursuit (``Ws``: the postures' footprints, ``lg``: the links' log-odds)."""
        if self.params.evidence == "place_rate":
            # what each link adds to each cell it passes depends on the place: per posture the
            # weighted footprints, summed over the active links
            WTs = [Wp.T.tocsr() for Wp in self._weighted(Ws)]
            return lambda active: np.stack([WT @ active.astype(float) for WT in WTs])
        lw = self._weights(lg)                    # what each link adds
        return lambda active: np.stack([W.T @ np.where(active, lw, 0.0) for W in Ws])

    def _claims(self, passes, cells: np.ndarray, eligible: np.ndarray) -> np.ndarray:
        """The eligible links that pass over any of ``cells`` (flat indices)."""
        over = np.zeros(eligible.size, bool)
        over[np.unique(passes[:, cells].indices)] = True
        return over & eligible

    def _victims_by_evidence_pursuit(self) -> list[Victim]:
        """Peaks of the evidence images, strongest first, each explaining its blocked links.

        The evidence images (one per body height) of the links not yet explained are
        recomputed after each victim; the strongest peak of any of them is where the
        most blocked links cross and the fewest clear links pass below that height.  The
        victim's position is the evidence-weighted centroid of the cells within
        ``local_radius_m`` of the peak that hold at least
        ``local_fraction`` of it (a refinement of the peak below the grid step);
        its sigma is the spread of the whole connected region above that level, so
        an elongated shadow (a victim seen from one side) reports its elongation.
        The victim explains the blocked links that pass over any cell within
        ``claim_reach_m`` of it.  A peak that fewer than ``min_detections`` blocked
        links pass over is set aside with its neighbourhood and the search goes on.
        """
        p = self.params
        systems = [self._system(k) for k in range(len(p.body_heights_m))]
        Ws = [sy[0] for sy in systems]
        t = systems[0][3]
        images = self._images_of_active(Ws, systems[0][2])
        passes = [(W > p.claim_weight).tocsc() for W in Ws]
        blocked = systems[0][1] > 0                    # called a body (p > 0.5)
        active = np.ones(t.size, bool)
        cells = self._cells.reshape(-1, 2)
        allowed = np.ones((len(Ws), len(cells)), bool)        # per posture
        found: list[Victim] = []
        for _ in range(p.max_peaks):
            if (blocked & active).sum() < p.min_detections:
                break
            imgs = images(active)
            h, k = np.unravel_index(int(np.argmax(np.where(allowed, imgs, -np.inf))), imgs.shape)
            img, peak = imgs[h], float(imgs[h, k])
            if not allowed[h, k] or peak <= p.peak_threshold:
                break
            claim = self._claims(passes[h], np.array([k]), blocked & active)
            dist = np.hypot(*(cells - cells[k]).T)
            if claim.sum() < p.min_detections:
                allowed[h] &= dist > 2 * p.radius_m
                continue
            if self._in_wall[k] and not (p.wall_ridge_m and self._beside_wall[k] and self._compact(img, k, peak)):
                # no body stands inside a wall: the links that a wall of the plan still made
                # read blocked cross at it, and it explains them (the next peak is sought
                # without them); nothing is reported there.  A peak beside the wall's face
                # that falls off along the wall is compact, a body against the wall, and goes
                # on as any other peak
                active &= ~claim
                allowed[:, dist <= p.radius_m] = False
                continue
            if not self._seen_from_enough_anchors(passes[h], k):
                allowed[h] &= dist > 2 * p.radius_m
                continue
            level = p.local_fraction * peak
            labels, _ = ndimage.label((img > level).reshape(self.shape))
            region = (labels == labels.flat[k]).ravel()
            half = p.body_lengths_m[h] / 2
            if p.lying_extent and half > p.local_radius_m + p.radius_m:
                # a lying body: its evidence runs along it and the peak may be at its head or
                # its feet; the centre of the region around the peak (above ``long_fraction``
                # of it) within the body's length
                low = p.long_fraction * peak
                lab, _ = ndimage.label((img > low).reshape(self.shape))
                near = (lab == lab.flat[k]).ravel() & (dist <= 2 * half)
                w = np.where(near, img - low, 0.0)
            else:
                near = np.zeros(len(cells), bool)
                w = np.where((dist <= p.local_radius_m) & (img > level), img - level, 0.0)
            c = (w[:, None] * cells).sum(axis=0) / w.sum()
            # it explains every blocked link that passes near it, not only over its peak:
            # the links of a fan that pass just beside the peak would otherwise be left
            # to pile up into a remnant further along the fan (a lying body: along itself)
            claim |= self._claims(passes[h], np.flatnonzero((np.hypot(*(cells - c).T) <= p.claim_reach_m) | near),
                                  blocked & active)
            wr = np.where(region, img - level, 0.0)
            var = float((wr * ((cells - c) ** 2).sum(axis=1)).sum() / wr.sum())
            active &= ~claim
            self._record(found, c, var, claim, t, peak)
        return found

    def _compact(self, img: np.ndarray, k: int, peak: float) -> bool:
        """The image falls under ``wall_ridge_fraction`` of ``peak`` at ``wall_ridge_m`` either
        way along the wall beside cell ``k``: a compact shadow (a body), not a wall's ridge."""
        p = self.params
        at = self._cells.reshape(-1, 2)[k] + np.outer([-1.0, 1.0], p.wall_ridge_m * self._wall_dir[k])
        i = np.clip(np.round((at[:, 0] - self.xs[0]) / p.cell_m).astype(int), 0, self.shape[0] - 1)
        j = np.clip(np.round((at[:, 1] - self.ys[0]) / p.cell_m).astype(int), 0, self.shape[1] - 1)
        return bool(np.all(img[i * self.shape[1] + j] < p.wall_ridge_fraction * peak))

    def _seen_from_enough_anchors(self, passes, k: int) -> bool:
        """Cell ``k`` is farther than ``anchor_zone_m`` from every anchor, or the links over it
        (blocked or clear) come from ``min_anchors`` anchors or more, each with
        ``min_links_per_anchor`` of them: at an anchor its links converge and no other
        anchor's pass, and what its links cross anywhere piles up there."""
        p = self.params
        if p.min_anchors <= 1:
            return True
        here = self._cells.reshape(-1, 2)[k]
        if p.anchor_zone_m is not None and not any(np.hypot(a[0] - here[0], a[1] - here[1]) <= p.anchor_zone_m
                                                   for a in self._anchors):
            return True
        links = passes[:, k].indices
        per = np.bincount(np.asarray(self._anchor_of)[links], minlength=len(self._anchors))
        return int(np.sum(per >= p.min_links_per_anchor)) >= p.min_anchors

    def _victims_by_tomography(self) -> list[Victim]:
        """The ``"tomography"`` method: the same pursuit over the damped least-squares image.

        Kept for comparison (docs/detection.md): the inversion favours the cells
        where a fan of blocked links converges, so it pulls a victim seen mostly
        from one side along that fan.
        """
        p = self.params
        W, y, lg, t = self._system()
        passes = (W > p.claim_weight).tocsc()                   # which links pass over which cell
        active = np.ones(y.size, bool)
        blocked = y > 0
        cells = self._cells.reshape(-1, 2)
        strong = W.T @ self._weights(lg) > p.peak_threshold     # the back-projected evidence
        found = []
        smooth = None                                  # the image of the active links (redone when they change)
        for _ in range(20):
            if (blocked & active).sum() < p.min_detections:
                break
            if smooth is None:
                x = lsmr(W[active], y[active], damp=p.damp, atol=1e-5, btol=1e-5, maxiter=400)[0]
                smooth = ndimage.gaussian_filter(np.maximum(x, 0).reshape(self.shape), 1.5)
            img = np.where(strong.reshape(smooth.shape), smooth, 0.0)     # only where the evidence is strong
            k = int(np.argmax(img))
            peak = img.flat[k]
            if peak <= 0:
                break
            region_all, _ = ndimage.label(img > p.image_threshold * peak)
            region = region_all == region_all.flat[k]
            w = np.where(region, img, 0.0).ravel()
            c = (w[:, None] * cells).sum(axis=0) / w.sum()
            var = float((w * ((cells - c) ** 2).sum(axis=1)).sum() / w.sum())
            # the blocked links that pass over the victim's cell claim it
            claim = self._claims(passes, np.array([np.argmin(((cells - c) ** 2).sum(axis=1))]), blocked & active)
            if claim.sum() < p.min_detections:
                # too few links for a victim: this blob is set aside and the search goes
                # on (a weak remnant beside a found victim must not hide a victim elsewhere)
                strong &= ~region.ravel()
                continue
            active &= ~claim
            smooth = None
            self._record(found, c, var, claim, t, float(peak))
        return found

    def _record(self, found: list, c: np.ndarray, var: float, claim: np.ndarray, t: np.ndarray,
                peak: float) -> None:
        """Append the victim at ``c`` that explains the links ``claim`` (unless one found
        already stands within two body radii: the same victim again)."""
        p = self.params
        if any(np.hypot(*(v.enu_m[:2] - c)) < 2 * p.radius_m for v in found):
            return
        found.append(Victim(0, np.array([c[0], c[1], 0.0]), float(np.sqrt(var / 2 + p.cell_m ** 2 / 12)),
                            int(claim.sum()), float(t[claim].min()), float(t[claim].max()), peak))


def _wall_coordinates(cells: np.ndarray, walls: np.ndarray | None):
    """Per wall of ``walls`` (rows x0, y0, x1, y1, thickness) of non-zero length: its unit
    vector ``u``, its length, its thickness, and the floor points' (n, 2) distances along it
    from its start and across its centre line."""
    for x0, y0, x1, y1, th in ([] if walls is None else np.asarray(walls, float).reshape(-1, 5)):
        d = np.array([x1 - x0, y1 - y0])
        length = float(np.hypot(*d))
        if length <= 0:
            continue
        u = d / length
        rel = cells - [x0, y0]
        yield u, length, th, rel @ u, np.abs(rel[:, 0] * u[1] - rel[:, 1] * u[0])


def _inside_walls(cells: np.ndarray, walls: np.ndarray | None, margin_m: float) -> np.ndarray:
    """Which floor points (n, 2) lie inside a wall of ``walls`` (rows x0, y0, x1, y1, thickness)
    grown by ``margin_m`` across it."""
    out = np.zeros(len(cells), bool)
    for _, length, th, along, across in _wall_coordinates(cells, walls):
        out |= (along >= 0) & (along <= length) & (across <= th / 2 + margin_m)
    return out


def _beside_walls(cells: np.ndarray, walls: np.ndarray | None, margin_m: float,
                  end_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Which floor points (n, 2) lie within ``margin_m`` of a wall's face but not inside its
    thickness, nor within ``end_m`` of its ends (where it meets another wall or a door), and
    per point the unit vector along that wall (zero elsewhere)."""
    beside = np.zeros(len(cells), bool)
    along_u = np.zeros((len(cells), 2))
    for u, length, th, along, across in _wall_coordinates(cells, walls):
        here = ((along >= end_m) & (along <= length - end_m) & (across > th / 2)
                & (across <= th / 2 + margin_m) & ~beside)
        beside |= here
        along_u[here] = u
    inside = _inside_walls(cells, walls, 0.0)
    beside &= ~inside
    along_u[inside] = 0.0
    return beside, along_u


def _crossed_walls(a: np.ndarray, b: np.ndarray, walls: np.ndarray | None) -> np.ndarray:
    """Which walls of ``walls`` (rows x0, y0, x1, y1, thickness; their centre lines) the floor
    segment ``a``-``b`` crosses (bool per wall)."""
    if walls is None or len(walls) == 0:
        return np.zeros(0, bool)
    w = np.asarray(walls, float).reshape(-1, 5)
    p0, p1 = w[:, :2], w[:, 2:4]

    def side(o, u, q):                       # sign of the cross product (u - o) x (q - o)
        return np.sign((u[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1])
                       - (u[..., 1] - o[..., 1]) * (q[..., 0] - o[..., 0]))

    return (side(p0, p1, a) * side(p0, p1, b) < 0) & (side(a, b, p0) * side(a, b, p1) < 0)


def _rate_ratio(pc: np.ndarray, pd: float, pb: np.ndarray) -> np.ndarray:
    """A link's likelihood ratio of a body (detection rate ``pd``) against the background rate
    ``pb`` of blocked calls, its call mixed by its probability ``pc``."""
    return np.log((pc * pd + (1 - pc) * (1 - pd)) / (pc * pb + (1 - pc) * (1 - pb)))


def _largest(imgs: np.ndarray) -> np.ndarray:
    """Per cell, the value of largest magnitude over the first axis."""
    return np.take_along_axis(imgs, np.abs(imgs).argmax(axis=0)[None], axis=0)[0]


def _below(z0: float, z1: float, z_max: float) -> tuple[float, float] | None:
    """The interval of ``s`` in [0, 1] where ``z0 + s (z1 - z0) <= z_max``, or None."""
    dz = z1 - z0
    if abs(dz) < 1e-12:
        return (0.0, 1.0) if z0 <= z_max else None
    s = (z_max - z0) / dz
    lo, hi = (0.0, min(s, 1.0)) if dz > 0 else (max(s, 0.0), 1.0)
    return (lo, hi) if hi >= lo else None


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of the points ``q`` (n, k) to the segment ``a``-``b``."""
    ab = b - a
    l2 = float(ab @ ab)
    t = np.clip((q - a) @ ab / l2, 0.0, 1.0) if l2 > 0 else np.zeros(len(q))
    return np.linalg.norm(q - (a + t[:, None] * ab), axis=1)
