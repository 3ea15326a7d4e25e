"""Anchor integrity: which announced anchors the robot may trust (what GNSS receivers call RAIM).

An anchor can be wrong in ways no single epoch shows: a position typed with the
height above sea level instead of above the ellipsoid, a survey 3 m off, a
forged announcement for an existing id, a clock off by a microsecond, two
anchors on one pulse and slot.  :class:`AnchorIntegrity` watches the anchors
across epochs and says which ones the robot may use, and why the others are
out.  Pure: the robot node feeds it what it heard (announcements, liveliness,
transmit slots) and each epoch's result, and publishes its warnings.

Checks, each with its reason in the warning:

- **outside the site's volume** (at once, from the announcement): below the
  floor or above the site's top by more than a margin, or farther from every
  point of the robots' paths than the longest link the symbol period holds;
- **moved** (at once): an announcement for a live anchor that disagrees with
  the position it first announced by more than their GPS uncertainties allow
  (a forgery, or a second node on the same id).  The anchor stays out until the
  disagreement has stopped for ``moved_hold_s``, then returns at the position it
  had first announced; if it leaves and rejoins it starts afresh;
- **duplicate pulse and slot** (at once): two live anchors with the same pulse,
  code and transmit slot; no receiver can tell their frames apart, so both are out;
- **ranges** (over epochs): the anchor's link disagrees with a fix of the other
  links that has a link to spare (so that the fix is checked), by more than
  ``range_sigmas`` of the range and GPS uncertainties.  An early link (before the
  fix of the others puts it: no obstruction does that) counts at once; a late one
  only while its signal is not attenuated (an obstruction that delays by metres
  attenuates too) and only once the robot has moved ``late_travel_m`` with it late
  (a body's shadow is decimetres wide).  An anchor whose ranges stepped between two
  epochs while the robot barely moved is called a clock jump (a position that
  changed at once reads the same).  Out for ``range_hold_s`` (doubling on each
  repeat), then tried again on probation: one more bad epoch puts it out again;
- **unidentified**: the links disagree with no link to spare once the wrong one
  would be left out (``n == need + 1``): detected, and said, without naming one.

Judging an anchor against its announced GPS uncertainty: a 3 m error is a fault
for an anchor that says 2 cm, not for one that says 5 m.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["IntegrityParams", "SiteVolume", "AnchorIntegrity", "Warning_", "volume_fault", "moved"]


@dataclass(frozen=True)
class IntegrityParams:
    """Thresholds of the anchor checks (units in the names)."""

    #: An anchor may stand this far above the site's top (a mast, a roof) (m) ...
    height_margin_m: float = 10.0
    #: ... and this far below its floor (a slope outside, a basement) (m).
    depth_margin_m: float = 5.0
    #: Two announcements of one anchor disagree when they differ by more than this many
    #: of their combined GPS sigmas plus ``moved_floor_m`` (m).
    moved_sigmas: float = 5.0
    moved_floor_m: float = 0.05
    #: A moved anchor is out until its announcements have agreed for this long (s).
    moved_hold_s: float = 10.0
    #: A range is off when its residual against the checked fix of the others exceeds
    #: this many sigmas of sqrt(range_sigma^2 + gps sigma^2 of it and of the fix) ...
    range_sigmas: float = 5.0
    #: ... and at least this (m): a wall the plan does not know delays by decimetres.
    range_floor_m: float = 0.3
    #: Early evidence: out after this many early epochs among the last ``early_window``
    #: judged ones.
    early_votes: int = 5
    early_window: int = 8
    #: Late evidence: out after the link has been late (and not attenuated beyond
    #: ``late_max_att_db``) in ``late_fraction`` of its judged epochs while the robot
    #: moved ``late_travel_m``.
    late_fraction: float = 0.8
    late_travel_m: float = 1.5
    late_max_att_db: float = 6.0
    #: An anchor out for its ranges is tried again after this long, doubled on each
    #: repeat up to ``range_hold_max_s`` (s).
    range_hold_s: float = 5.0
    range_hold_max_s: float = 120.0
    #: Back from a range fault, an anchor is on probation: one early or late epoch puts it
    #: out again, this many checked epochs in agreement clear its record.
    probation_epochs: int = 50
    #: A residual that steps by more than this between two epochs at most
    #: ``jump_travel_m`` apart is a clock jump (m).
    jump_m: float = 1.0
    jump_travel_m: float = 0.2
    #: The links disagree (an unidentified fault) when, with one link to spare, the fix of
    #: all of them has an RMS residual over ``unidentified_rms_m`` (m) in
    #: ``unidentified_fraction`` of the epochs over the last ``unidentified_travel_m`` the
    #: robot drove (a body's shadow is crossed in less); cleared when that falls under
    #: ``1 - unidentified_fraction``.
    unidentified_rms_m: float = 0.1
    unidentified_fraction: float = 0.8
    unidentified_travel_m: float = 3.0

    def __post_init__(self):
        for name, value in vars(self).items():
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"IntegrityParams.{name}: must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class SiteVolume:
    """Where an anchor of this site can plausibly stand."""

    floor_m: float
    top_m: float
    #: where the robots go (m, site ENU), and the longest link the symbol period holds
    points_m: np.ndarray
    max_link_m: float

    @classmethod
    def of(cls, floor_m: float, top_m: float, points_m, max_link_m: float) -> "SiteVolume":
        pts = np.asarray(points_m, float).reshape(-1, 3)
        if pts.size == 0 or not np.all(np.isfinite(pts)) or not max_link_m > 0:
            raise ValueError("SiteVolume: needs the robots' points and a positive longest link")
        return cls(float(floor_m), float(top_m), pts, float(max_link_m))


def volume_fault(enu_m, sigma_m: float, volume: SiteVolume, params: IntegrityParams = IntegrityParams()) -> str | None:
    """Why an announced position cannot be right (None if it can): below the floor,
    above the top, or out of reach of every point of the robots' paths, each by more
    than its margin plus three GPS sigmas."""
    p = np.asarray(enu_m, float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        return "its position is not a finite ENU point"
    slack = 3.0 * sigma_m
    if p[2] < volume.floor_m - params.depth_margin_m - slack:
        return (f"it says it stands {volume.floor_m - p[2]:.1f} m below the site's floor "
                f"(at most {params.depth_margin_m:g} m is plausible; a height above sea level "
                f"given for one above the ellipsoid?)")
    if p[2] > volume.top_m + params.height_margin_m + slack:
        return (f"it says it stands {p[2] - volume.top_m:.1f} m above the site's top "
                f"(at most {params.height_margin_m:g} m is plausible)")
    near = float(np.min(np.linalg.norm(volume.points_m - p, axis=1)))
    if near > volume.max_link_m + slack:
        return (f"it says it stands {near:.1f} m from the nearest point of the robots' paths; the symbol "
                f"period holds links of {volume.max_link_m:.1f} m")
    return None


def moved(enu_a, sigma_a: float, enu_b, sigma_b: float,
          params: IntegrityParams = IntegrityParams()) -> tuple[float, float] | None:
    """``(distance, tolerance)`` (m) when two announcements of one anchor disagree by more
    than their GPS sigmas allow (``moved_sigmas`` combined sigmas + ``moved_floor_m``), else None."""
    tol = params.moved_sigmas * float(np.hypot(sigma_a, sigma_b)) + params.moved_floor_m
    d = float(np.linalg.norm(np.asarray(enu_b, float) - np.asarray(enu_a, float)))
    return (d, tol) if d > tol else None


@dataclass(frozen=True)
class Warning_:
    """One integrity event, said once: ``anchor_id`` is "" when no anchor can be named."""

    t_s: float
    anchor_id: str
    kind: str           # outside_volume, moved, duplicate, ranges, clock_jump, unidentified, cleared
    excluded: bool
    detail: str


@dataclass
class _Anchor:
    enu_m: np.ndarray                   # the position first announced (pinned while alive)
    sigma_m: float
    pulse: tuple
    volume: str | None = None
    moved_until: float = -np.inf
    moved_detail: str = ""
    range_until: float = -np.inf
    range_hold_s: float = 0.0
    range_kind: str = ""
    clean: int = 0                          # checked epochs in agreement since it came back
    slot: int | None = None
    votes: deque = field(default_factory=lambda: deque(maxlen=64))     # (t, travel, kind, residual)
    last_residual: tuple | None = None      # (travel, residual) of the last judged epoch
    out_reason: str | None = None           # the reason last said (to say each change once)


class AnchorIntegrity:
    """Which anchors the robot may use, and why the others are out (see the module doc).

    ``need``: links a fix needs (3 at known height).  ``range_sigma_m``: a clear
    link's range sigma.  Events come back from every method as :class:`Warning_`
    lists; each is new (a state said once is not said again until it changes).
    """

    def __init__(self, volume: SiteVolume | None, need: int, range_sigma_m: float,
                 params: IntegrityParams = IntegrityParams()):
        self.volume = volume
        self.need = int(need)
        self.range_sigma_m = float(range_sigma_m)
        self.p = params
        self.anchors: dict[str, _Anchor] = {}
        self.travel_m = 0.0                 # how far the robot has moved (its fixes)
        self._last_xy: np.ndarray | None = None
        self._agree: deque = deque(maxlen=2000)      # (travel, the links disagreed), four-link epochs
        self._unidentified_said = False
        self.duplicates: dict[str, str] = {}    # anchor -> the other anchor on its pulse and slot

    # -- what the robot heard ------------------------------------------------------------
    def announce(self, t_s: float, aid: str, enu_m, sigma_m: float, pulse: tuple) -> list[Warning_]:
        """An announcement: the first one pins the anchor's position; one that disagrees
        with the pin marks the anchor moved (out for ``moved_hold_s`` after the last)."""
        enu = np.asarray(enu_m, float)
        a = self.anchors.get(aid)
        if a is None:
            a = self.anchors[aid] = _Anchor(enu.copy(), float(sigma_m), tuple(pulse))
            a.volume = None if self.volume is None else volume_fault(enu, sigma_m, self.volume, self.p)
        else:
            off = moved(a.enu_m, a.sigma_m, enu, sigma_m, self.p)
            if off is not None or tuple(pulse) != a.pulse:
                a.moved_until = t_s + self.p.moved_hold_s
                a.moved_detail = (f"an announcement puts it {off[0]:.2f} m from where it first said it stands "
                                  f"(more than {off[1]:.2f} m its GPS sigmas allow)" if off is not None else
                                  "an announcement changes its pulse")
        return self._check_duplicates(t_s) + self._said(t_s, aid)

    def left(self, t_s: float, aid: str) -> list[Warning_]:
        """The anchor left (its liveliness token is gone): forgotten, pin and all."""
        a = self.anchors.pop(aid, None)
        ev = []
        if a is not None and a.out_reason is not None:
            ev.append(Warning_(t_s, aid, "cleared", False, "it left the site"))
        return ev + self._check_duplicates(t_s)

    def slot(self, t_s: float, aid: str, slot: int) -> list[Warning_]:
        """The anchor's transmit slot (its transmit time less the epoch's start, in ns
        rounded to the slot grid; one value for every anchor in simultaneous mode)."""
        a = self.anchors.get(aid)
        if a is None or a.slot == slot:
            return []
        a.slot = int(slot)
        return self._check_duplicates(t_s)

    def _check_duplicates(self, t_s: float) -> list[Warning_]:
        by: dict[tuple, list[str]] = {}
        for aid, a in self.anchors.items():
            if a.slot is not None:
                by.setdefault((a.pulse, a.slot), []).append(aid)
        dup = {}
        for ids in by.values():
            if len(ids) > 1:
                for aid in ids:
                    dup[aid] = ", ".join(sorted(set(ids) - {aid}))
        changed = set(dup) ^ set(self.duplicates) | {a for a in dup if dup[a] != self.duplicates.get(a)}
        self.duplicates = dup
        return [w for aid in sorted(changed) for w in self._said(t_s, aid)]

    # -- what the epochs showed ----------------------------------------------------------
    def observe(self, t_s: float, ids, residuals_m, used, all_links_rms_m: float,
                attenuation_db=None, fix_xy=None, gps_sigma_m=None) -> list[Warning_]:
        """One epoch's evidence.

        ``ids``: the anchors the epoch used, in order; ``residuals_m``: each link's
        range less the fix's prediction (NaN where none); ``used``: the links in the
        fix; ``all_links_rms_m``: how well all links agreed; ``attenuation_db``: each
        link's excess attenuation (NaN where not measured); ``fix_xy``: the fix's
        floor position (the robot's travel), None without a fix."""
        ids = list(ids)
        n = len(ids)
        used = np.asarray(used, bool) if n else np.zeros(0, bool)
        r = np.asarray(residuals_m, float) if n else np.zeros(0)
        att = np.full(n, np.nan) if attenuation_db is None else np.asarray(attenuation_db, float)
        if fix_xy is not None:
            xy = np.asarray(fix_xy, float)[:2]
            if self._last_xy is not None:
                self.travel_m += float(np.linalg.norm(xy - self._last_xy))
            self._last_xy = xy
        events: list[Warning_] = []
        checked = fix_xy is not None and int(used.sum()) > self.need
        sig = [self.anchors[a].sigma_m if a in self.anchors else 0.0 for a in ids] \
            if gps_sigma_m is None else list(gps_sigma_m)
        for i, aid in enumerate(ids):
            a = self.anchors.get(aid)
            if a is None or not np.isfinite(r[i]):
                continue
            if not checked:
                continue
            others = float(np.sqrt(np.mean(np.square([s for j, s in enumerate(sig) if used[j] and j != i] or [0.0]))))
            gate = max(self.p.range_sigmas * float(np.sqrt(self.range_sigma_m ** 2 + sig[i] ** 2 + others ** 2)),
                       self.p.range_floor_m)
            if used[i]:
                kind = "ok"
            elif r[i] < -gate:
                kind = "early"
            elif r[i] > gate and not (np.isfinite(att[i]) and att[i] > self.p.late_max_att_db):
                kind = "late"
            else:
                kind = "ok" if abs(r[i]) <= gate else "unknown"
            jump = (a.last_residual is not None and self.travel_m - a.last_residual[0] <= self.p.jump_travel_m
                    and abs(r[i] - a.last_residual[1]) > max(self.p.jump_m, gate) and kind in ("early", "late"))
            a.last_residual = (self.travel_m, float(r[i]))
            a.votes.append((t_s, self.travel_m, kind, float(r[i]), jump))
            if t_s < a.range_until:
                continue
            if a.range_hold_s > 0 and kind == "ok":
                a.clean += 1
                if a.clean >= self.p.probation_epochs:       # its record is cleared
                    a.range_hold_s, a.clean = 0.0, 0
            # back from a range fault, on probation: one bad epoch puts it out again
            verdict = (a.range_kind if a.range_hold_s > 0 and kind in ("early", "late") else self._range_verdict(a))
            if verdict is not None:
                a.range_hold_s = min(max(2 * a.range_hold_s, self.p.range_hold_s), self.p.range_hold_max_s)
                a.range_until = t_s + a.range_hold_s
                a.range_kind = verdict
                a.votes.clear()
                events += self._said(t_s, aid)
        # links that disagree with none to spare once one is left out: said, not named
        if n == self.need + 1:
            self._agree.append((self.travel_m, bool(all_links_rms_m > self.p.unidentified_rms_m)))
        elif n > self.need + 1:
            self._agree.clear()
        while self._agree and self.travel_m - self._agree[0][0] > self.p.unidentified_travel_m:
            self._agree.popleft()
        span = self._agree[-1][0] - self._agree[0][0] if self._agree else 0.0
        frac = float(np.mean([d for _, d in self._agree])) if self._agree else 0.0
        if (not self._unidentified_said and span >= 0.9 * self.p.unidentified_travel_m
                and frac >= self.p.unidentified_fraction):
            self._unidentified_said = True
            events.append(Warning_(t_s, "", "unidentified", False,
                                   f"the ranges of {', '.join(ids)} disagree (RMS over "
                                   f"{self.p.unidentified_rms_m:g} m in {100 * frac:.0f} % of the epochs of the last "
                                   f"{span:.1f} m driven): an anchor is wrong, or a link has been blocked all along (a body, "
                                   f"rubble); {n} links cannot say which ({self.need + 2} are needed), and the fixes "
                                   f"may be off by metres"))
        elif self._unidentified_said and (not self._agree or frac < 1 - self.p.unidentified_fraction):
            self._unidentified_said = False
            events.append(Warning_(t_s, "", "cleared", False, "the links agree again"))
        return events + self.tick(t_s)

    def _range_verdict(self, a: _Anchor) -> str | None:
        votes = list(a.votes)
        early = [v for v in votes[-self.p.early_window:] if v[2] == "early"]
        if len(early) >= self.p.early_votes:
            return "clock_jump" if any(v[4] for v in votes) else "ranges"
        # late: the latest run over which the link was mostly late while the robot moved
        judged = [v for v in votes if v[2] != "unknown"]
        # the runs judged[k:] from the longest: how many of each were not ok, counted from the end
        not_ok = np.cumsum([v[2] != "ok" for v in reversed(judged)])[::-1].tolist()
        for k in range(len(judged)):
            if judged[-1][1] - judged[k][1] < self.p.late_travel_m:
                break
            if not_ok[k] / (len(judged) - k) >= self.p.late_fraction:
                return "clock_jump" if any(v[4] for v in judged[k:]) else "ranges"
        return None

    def tick(self, t_s: float) -> list[Warning_]:
        """Holds that ran out (a moved anchor's, a range fault's): said as cleared."""
        return [w for aid in sorted(self.anchors) for w in self._said(t_s, aid)]

    # -- the answer ------------------------------------------------------------------------
    def reason(self, t_s: float, aid: str) -> tuple[str, str] | None:
        """``(kind, detail)`` of why ``aid`` is out, None if it may be used."""
        a = self.anchors.get(aid)
        if a is None:
            return None
        if a.volume is not None:
            return "outside_volume", a.volume
        if aid in self.duplicates:
            return "duplicate", f"it shares its pulse and transmit slot with {self.duplicates[aid]}"
        if t_s < a.moved_until:
            return "moved", a.moved_detail
        if t_s < a.range_until:
            what = ("its ranges stepped between two epochs with the robot nearly still (a clock jump, or its "
                    "announced position is wrong)" if a.range_kind == "clock_jump" else
                    "its ranges disagree with the other anchors' (a wrong position or clock)")
            return a.range_kind, f"{what}; out for {a.range_hold_s:.0f} s, then tried again"
        return None

    def position(self, aid: str) -> np.ndarray | None:
        """The position the anchor first announced (the one the robot uses)."""
        a = self.anchors.get(aid)
        return None if a is None else a.enu_m

    def admitted(self, t_s: float, ids) -> list[str]:
        return [a for a in ids if self.reason(t_s, a) is None]

    def _said(self, t_s: float, aid: str) -> list[Warning_]:
        a = self.anchors.get(aid)
        if a is None:
            return []
        why = self.reason(t_s, aid)
        now = None if why is None else why[0]
        if now == a.out_reason:
            return []
        a.out_reason = now
        if why is None:
            return [Warning_(t_s, aid, "cleared", False, "back in use")]
        return [Warning_(t_s, aid, why[0], True, why[1])]
