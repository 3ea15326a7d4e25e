"""What the site map shows, kept live by the command center (docs/protocol.md, "Site map").

:class:`SiteView` holds, beside the command center's state, what only the map needs:
each robot's recent track and the links of its last epoch (each classified as the
legend says), when each anchor left, the latest evidence image.  It turns each
change into an event of the :class:`~command_center.web.LiveHub` (one key per
robot, per anchor, the victims, the warnings, the evidence) and answers the page's
documents.  Times in these documents are Unix seconds (UTC); the messages' GPS
seconds are converted here.
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from common.edge.node_util import GPS_MINUS_UTC_S

__all__ = ["SiteView", "LINK_CLASSES", "link_classes", "cov_2d"]

#: the link classes of the legend: used in the fix and clear; called a body by the detector;
#: left out of the fix (its range disagreed, or attenuated as through a wall); its anchor held
#: out by the integrity checks
LINK_CLASSES = ("clear", "body", "not_judged", "left_out", "integrity")
TRACK_POINTS = 600
TAIL_POINTS = 40


def status_fields(st) -> dict:
    """What the robots reply and the site map say of a robot's last real-time status
    (a :class:`common.edge.messages.RobotStatus`, or None before its first)."""
    if st is None:
        return {"busy": None, "lost_fraction": None, "epoch_ms_p95": None, "overloaded": None}
    return {"busy": st.busy, "lost_fraction": round(st.lost_fraction, 4), "epoch_ms_p95": st.epoch_ms_p95,
            "overloaded": st.overloaded}


def _unix(t_gps: float) -> float:
    return float(t_gps) - GPS_MINUS_UTC_S


def cov_2d(cov) -> list[list[float]]:
    """The east-north block of a 3x3 covariance (m^2)."""
    c = np.asarray(cov, float)
    return [[float(c[0, 0]), float(c[0, 1])], [float(c[1, 0]), float(c[1, 1])]]


def link_classes(fix, detections: dict) -> dict[str, str]:
    """anchor id -> link class (:data:`LINK_CLASSES`) for one epoch: its fix and its detections
    (anchor id -> Detection)."""
    out = {a: ("body" if detections.get(a) is not None and detections[a].human else "clear") for a in fix.anchors}
    why = dict(zip(fix.excluded, fix.excluded_why or ("inconsistent",) * len(fix.excluded)))
    for a, w in why.items():
        out[a] = "body" if w == "body" else "left_out"
    for a, d in detections.items():
        if a in out and d is not None and not d.judged:
            out[a] = "not_judged"           # behind more of the plan's walls than the radio sees through
    for a in fix.held_out:
        out[a] = "integrity"
    return out


class SiteView:
    """The map's live data.  ``hub``: where changes go (None: nothing is pushed)."""

    def __init__(self, scenario, run_id: str, hub=None, secured: bool = False):
        self.sc, self.run_id, self.hub, self.secured = scenario, run_id, hub, secured
        self.origin = scenario.origin_()
        self.lock = threading.Lock()
        self.tracks: dict[str, deque] = {}
        self.robot_state: dict[str, dict] = {}
        self.status: dict[str, dict] = {}           # robot -> its last real-time status' fields
        self.anchor_left: dict[str, float] = {}
        self.evidence: dict | None = None
        self.evidence_version = 0
        self._anchor_out: dict[str, dict] = {}

    # --- what changes ---------------------------------------------------------------
    def fix(self, f, detections: dict, anchors_enu: dict, fixes: int, alive: bool, stored_unix: float | None,
            live: bool = True) -> None:
        """A stored fix (and its epoch's detections, anchor id -> Detection)."""
        pos = list(f.track_enu_m if f.track_enu_m is not None else f.enu_m)
        cov = f.track_cov_m2 if f.track_cov_m2 is not None else f.cov_m2
        with self.lock:
            tr = self.tracks.setdefault(f.robot_id, deque(maxlen=TRACK_POINTS))
            prev = self.robot_state.get(f.robot_id)
            if prev is not None and f.epoch < prev["epoch"]:
                return                              # an old epoch fetched from a history: not the newest
            tr.append([f.epoch, _unix(f.t), round(pos[0], 4), round(pos[1], 4)])
            classes = link_classes(f, detections)
            links = [{"anchor_id": a, "class": c, "anchor_enu_m": [round(x, 3) for x in anchors_enu[a]]}
                     for a, c in sorted(classes.items()) if a in anchors_enu]
            st = {"robot_id": f.robot_id, "epoch": f.epoch, "t": _unix(f.t), "enu_m": [round(x, 4) for x in pos],
                  "fix_enu_m": [round(x, 4) for x in f.enu_m], "cov_en_m2": cov_2d(cov),
                  "lat_deg": f.lat_deg, "lon_deg": f.lon_deg, "fixes": fixes, "alive": alive,
                  "links": links, "held_out": list(f.held_out), "track_event": f.track_event,
                  "stored_unix_ms": None if stored_unix is None else round(stored_unix * 1000, 1),
                  **self.status.get(f.robot_id, status_fields(None))}
            self.robot_state[f.robot_id] = st
            ev = dict(st, track_tail=list(tr)[-TAIL_POINTS:])
        if live and self.hub is not None:
            self.hub.publish(f"robot/{f.robot_id}", "robot", ev)

    def robot_status(self, rid: str, fields: dict) -> None:
        """A robot's last real-time status (``busy``, ``lost_fraction``, ``epoch_ms_p95``,
        ``overloaded``): kept beside its fix, sent with it."""
        with self.lock:
            self.status[rid] = dict(fields)
            st = self.robot_state.get(rid)
            if st is None or all(st.get(k) == v for k, v in fields.items()):
                return
            st.update(fields)
            ev = dict(st, track_tail=list(self.tracks.get(rid, []))[-TAIL_POINTS:])
        if self.hub is not None:
            self.hub.publish(f"robot/{rid}", "robot", ev)

    def robot_alive(self, rid: str, alive: bool) -> None:
        with self.lock:
            st = self.robot_state.get(rid)
            if st is None or st["alive"] == alive:
                return
            st["alive"] = alive
            ev = dict(st, track_tail=list(self.tracks.get(rid, []))[-TAIL_POINTS:])
        if self.hub is not None:
            self.hub.publish(f"robot/{rid}", "robot", ev)

    def anchor(self, a: dict, alive: bool) -> None:
        """An anchor as the ``anchors`` query answers it (``alive`` and ``warning`` current)."""
        with self.lock:
            if alive:
                self.anchor_left.pop(a["anchor_id"], None)
            elif a["anchor_id"] not in self.anchor_left:
                self.anchor_left[a["anchor_id"]] = time.time()
            out = dict(a, alive=alive, left_unix=self.anchor_left.get(a["anchor_id"]))
            if self._anchor_out.get(a["anchor_id"]) == out:
                return
            self._anchor_out[a["anchor_id"]] = out
        if self.hub is not None:
            self.hub.publish(f"anchor/{a['anchor_id']}", "anchor", out)

    def victims(self, victims: list[dict]) -> None:
        if self.hub is not None:
            self.hub.publish("victims", "victims", {"victims": self._victims(victims)})

    def warnings(self, warnings: list[dict]) -> None:
        if self.hub is not None:
            self.hub.publish("warnings", "warnings", {"warnings": self._warnings(warnings)})

    def set_evidence(self, ev: dict | None) -> None:
        if ev is None:
            return
        with self.lock:
            self.evidence_version += 1
            self.evidence = dict(ev, version=self.evidence_version)
            v = self.evidence_version
        if self.hub is not None:
            self.hub.publish("evidence", "evidence", {"version": v})

    # --- what the page asks for ----------------------------------------------------------
    @staticmethod
    def _victims(victims: list[dict]) -> list[dict]:
        return [dict(v, first_seen=_unix(v["first_seen"]), last_seen=_unix(v["last_seen"])) for v in victims]

    @staticmethod
    def _warnings(warnings: list[dict]) -> list[dict]:
        return [dict(w, t=_unix(w["t"])) for w in warnings[-50:]]

    def site(self) -> dict:
        plan = self.sc.scene.plan()
        return {"site_id": self.sc.site_id, "run_id": self.run_id, "secured": self.secured,
                "origin": {"lat_deg": self.origin.lat_deg, "lon_deg": self.origin.lon_deg,
                           "alt_m": self.origin.alt_m},
                "floor_m": [float(x) for x in self.sc.room.size_m],
                "plan": [{"kind": s.kind, "material": s.material, "p0": list(s.p0), "p1": list(s.p1),
                          "thickness_m": s.thickness, "z0_m": s.z0, "height_m": s.height} for s in plan.slabs],
                "link_classes": list(LINK_CLASSES), "rate_hz": self.sc.timing.rate_hz}

    def state(self, victims: list[dict], warnings: list[dict]) -> dict:
        with self.lock:
            robots = [dict(st, track=list(self.tracks.get(rid, []))) for rid, st in sorted(self.robot_state.items())]
            anchors = [self._anchor_out[a] for a in sorted(self._anchor_out)]
            ev = self.evidence_version
        return {"run_id": self.run_id, "server_unix_ms": round(time.time() * 1000, 1), "robots": robots,
                "anchors": anchors, "victims": self._victims(victims), "warnings": self._warnings(warnings),
                "evidence_version": ev}

    def evidence_doc(self) -> dict:
        with self.lock:
            if self.evidence is None:
                return {"version": 0, "lo_m": [0.0, 0.0], "cell_m": 1.0, "shape": [0, 0], "logodds": []}
            return self.evidence



def export_data(fix_payloads, run_id: str, victims: list[dict], anchors: list[dict]) -> dict:
    """What :func:`command_center.export.export` writes: the victims and anchors (as the
    queries answer them), and every robot's track from the stored fixes' payloads."""
    from common.edge.codec import decode
    from common.edge.messages import Fix
    tracks: dict[str, list] = {}
    for p in fix_payloads:
        f = decode(p, Fix)
        tracks.setdefault(f.robot_id, []).append((f.epoch, {"lat_deg": f.lat_deg, "lon_deg": f.lon_deg,
                                                            "alt_m": f.alt_m, "t_unix": _unix(f.t)}))
    return {"run_id": run_id, "victims": SiteView._victims(victims), "anchors": anchors,
            "tracks": {r: [p for _, p in sorted(pts, key=lambda x: x[0])] for r, pts in tracks.items()}}
