"""What the command center accepts, and how an epoch's records are kept together (no I/O).

A robot publishes an epoch's detections first and its fix last, the fix saying
how many detections came before it (``Fix.n_detections``).  :class:`Intake`
holds each half until the other is in and hands the epoch over whole, so
that the store writes a fix and its detections in one transaction: a kill
between two messages loses neither half for good (the robot's history holds the
epoch, and the command center fetches it again from the last epoch it stored).

Every record is checked against what the command center can check itself
(:func:`refusal`): the sender's key (done by the decoder), a sender that is a
live member of the site (or whose history the command center asked for), a time
that is not in the future and agrees with its epoch, and values that mean
something (a robot position inside the site, a known anchor).  A refused record
is logged with its reason and never reaches the victims.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.edge.messages import Detection, Fix

__all__ = ["Limits", "refusal", "Intake", "Epoch"]


@dataclass(frozen=True)
class Limits:
    """How far a record may stray from the command center's own view."""

    period_ns: int
    #: the site's box (m, ENU) and how far outside it a robot may be placed (its fix's error)
    lo_m: tuple[float, float, float]
    hi_m: tuple[float, float, float]
    margin_m: float = 10.0
    #: a record's time may lead the command center's clock by this much (clock skew) (s)
    future_s: float = 2.0


def refusal(rec: Fix | Detection, now_ns: int, limits: Limits, robots: set[str], anchors: set[str] | None) -> str | None:
    """Why the command center refuses a record (None: accepted).

    ``robots``: the robots it takes records from (live members, and those whose
    history it asked for); ``anchors``: the anchors it knows (None: not checked)."""
    if rec.robot_id not in robots:
        return f"robot {rec.robot_id!r} is not a live member of the site"
    if rec.t * 1e9 > now_ns + limits.future_s * 1e9:
        return f"its time is {rec.t - now_ns / 1e9:.1f} s in the future"
    if isinstance(rec, Fix):
        if rec.t_tx_ns > now_ns + limits.future_s * 1e9:
            return f"its epoch's transmission is {(rec.t_tx_ns - now_ns) / 1e9:.1f} s in the future"
        if not 0 <= rec.t_tx_ns - rec.epoch * limits.period_ns < limits.period_ns:
            return f"epoch {rec.epoch} does not hold its transmit time {rec.t_tx_ns} ns"
        where = rec.enu_m
    else:
        if anchors is not None and rec.anchor_id not in anchors:
            return f"anchor {rec.anchor_id!r} is not known to the command center"
        where = rec.robot_enu_m
    lo = np.asarray(limits.lo_m) - limits.margin_m
    hi = np.asarray(limits.hi_m) + limits.margin_m
    if np.any(np.asarray(where) < lo) or np.any(np.asarray(where) > hi):
        return f"it places the robot at {np.round(where, 1).tolist()} m, outside the site"
    return None


@dataclass
class Epoch:
    """One robot epoch: its fix (None until it arrives) and the detections before it."""

    fix: tuple[Fix, bytes] | None = None
    detections: dict[str, tuple[Detection, bytes]] = field(default_factory=dict)
    first_ns: int = 0


class Intake:
    """Detections held until their fix, fixes until their detections; whole epochs handed over.

    ``offer_detection`` and ``offer_fix`` return the epochs ready to store, each as
    ``(robot_id, epoch, Epoch, complete)``: an epoch is ready once its fix and every
    detection the fix counted are in (subscriptions on two keys need not deliver in
    the order the robot published).  ``expire`` hands over, incomplete, what has waited
    longer than ``wait_s``: what is missing is then fetched from the robot's history.
    """

    def __init__(self, wait_s: float = 3.0, max_pending: int = 20000):
        self.wait_ns = int(wait_s * 1e9)
        self.max_pending = max_pending
        self.pending: dict[tuple[str, int], Epoch] = {}

    def offer_detection(self, d: Detection, payload: bytes, now_ns: int) -> list:
        key = (d.robot_id, d.epoch)
        ep = self.pending.setdefault(key, Epoch(first_ns=now_ns))
        ep.detections[d.anchor_id] = (d, payload)
        out = self._ready(key)
        if len(self.pending) > self.max_pending:        # a flood: the oldest go first
            oldest = min(self.pending, key=lambda k: self.pending[k].first_ns)
            out.append(self._out(oldest, False))
        return out

    def offer_fix(self, f: Fix, payload: bytes, now_ns: int) -> list:
        key = (f.robot_id, f.epoch)
        ep = self.pending.setdefault(key, Epoch(first_ns=now_ns))
        ep.fix = (f, payload)
        return self._ready(key)

    def _ready(self, key) -> list:
        ep = self.pending[key]
        if ep.fix is not None and len(ep.detections) >= ep.fix[0].n_detections:
            return [self._out(key, True)]
        return []

    def expire(self, now_ns: int) -> list:
        late = [k for k, ep in self.pending.items() if now_ns - ep.first_ns > self.wait_ns]
        return [self._out(k, False) for k in late]

    def _out(self, key, complete: bool):
        ep = self.pending.pop(key)
        return key[0], key[1], ep, complete
