"""Which epoch the robot processes next, and which it drops (real time).

A robot that works through every pending epoch oldest first falls behind for
good once one epoch costs more than its period.  Here each epoch has a
deadline, the robot only ever starts the newest epoch that is ready, and every
epoch it does not process is dropped and counted, never queued:

- an epoch is *ready* when every usable anchor's transmit event is in, or once
  ``overdue_periods`` of the period have passed since its start (an anchor's
  event was lost);
- it may *start* until ``start_deadline_periods`` after its start; later, its
  capture is stale (the next epoch's frames are already in) and it is dropped;
- a ready epoch older than the one started is dropped (superseded);
- the work it may spend on recovery (acquisition retries) ends at
  ``work_deadline_periods`` after its start (:meth:`EpochScheduler.work_deadline_ns`).

So a robot on a loaded machine is behind by at most about one period and is
back in step as soon as an epoch costs less than the period again.  What it lost
is not silent: :class:`LoadMeter` measures, window by window, the robot's
real-time margin (an epoch's processing time against the period, the share of the
window its main thread was on a core, the epochs lost), and a window that lost
more than :data:`LOST_LIMIT` of its epochs is an overload, which the robot logs as a
warning with what to change.  Times are passed in (GPS ns, seconds), so the policy
and the meter are tested without a clock.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

__all__ = ["EpochScheduler", "ScheduleCounts", "LoadMeter", "Margin", "LOST_LIMIT", "margins_in"]

#: a report window in which the robot lost (dropped late or superseded) more than this share
#: of its epochs is an overload: the real-time work's target is 99 % of the epochs fixed
LOST_LIMIT = 0.01


@dataclass
class ScheduleCounts:
    """What happened to the epochs seen (each counted once)."""

    started: int = 0
    dropped_late: int = 0           # ready, but past its start deadline
    dropped_superseded: int = 0     # ready, but a newer epoch was ready too
    too_few_anchors: int = 0        # ready with fewer usable anchors than a fix needs
    by_reason: dict = field(default_factory=dict)

    def dropped(self) -> int:
        return self.dropped_late + self.dropped_superseded


class EpochScheduler:
    """Pending transmit events by epoch, and the choice of the next epoch to process."""

    def __init__(self, period_ns: int, overdue_periods: float = 0.6, start_deadline_periods: float = 1.0,
                 work_deadline_periods: float = 1.5, max_pending: int = 64):
        if period_ns <= 0:
            raise ValueError("period_ns must be > 0")
        if not 0 < overdue_periods <= start_deadline_periods <= work_deadline_periods:
            raise ValueError("need 0 < overdue_periods <= start_deadline_periods <= work_deadline_periods")
        self.period_ns = int(period_ns)
        self.overdue_ns = int(overdue_periods * period_ns)
        self.start_ns = int(start_deadline_periods * period_ns)
        self.work_ns = int(work_deadline_periods * period_ns)
        self.max_pending = max_pending
        self.pending: dict[int, dict] = {}
        self.counts = ScheduleCounts()
        self.last_started = -1

    def add(self, epoch: int, anchor_id: str, event) -> None:
        """A transmit event of ``anchor_id`` for ``epoch`` (ignored if that epoch was decided)."""
        if epoch <= self.last_started:
            return
        self.pending.setdefault(int(epoch), {})[anchor_id] = event
        while len(self.pending) > self.max_pending:          # events of epochs far in the future
            self.pending.pop(max(self.pending))

    def start_ns_of(self, epoch: int) -> int:
        return epoch * self.period_ns

    def work_deadline_ns(self, epoch: int) -> int:
        """GPS time (ns) by which the work on ``epoch``, recovery included, must end."""
        return self.start_ns_of(epoch) + self.work_ns

    def _ready(self, epoch: int, now_ns: int, usable: set[str]) -> bool:
        evs = self.pending[epoch]
        return usable <= set(evs) or now_ns > self.start_ns_of(epoch) + self.overdue_ns

    def next_epoch(self, now_ns: int, usable: set[str], need: int) -> tuple[int, dict] | None:
        """The epoch to process now and its events (only those of ``usable`` anchors), or None.

        Every ready epoch older than the one returned is dropped; a ready epoch past
        its start deadline is dropped; one with fewer than ``need`` usable anchors is
        counted and dropped.
        """
        ready = [e for e in sorted(self.pending) if self._ready(e, now_ns, usable)]
        if not ready:
            return None
        # a later epoch still filling up does not make a ready one stale: only ready ones compete
        newest = ready[-1]
        for e in ready[:-1]:
            del self.pending[e]
            self.counts.dropped_superseded += 1
        evs = self.pending.pop(newest)
        self.last_started = max(self.last_started, newest)
        for e in [e for e in self.pending if e <= newest]:     # not ready, but older: never to be processed
            del self.pending[e]
            self.counts.dropped_superseded += 1
        if now_ns > self.start_ns_of(newest) + self.start_ns:
            self.counts.dropped_late += 1
            return None
        mine = {a: ev for a, ev in evs.items() if a in usable}
        if len(mine) < need:
            self.counts.too_few_anchors += 1
            return None
        self.counts.started += 1
        return newest, mine


@dataclass(frozen=True)
class Margin:
    """The robot's real-time margin over one report window."""

    window_s: float
    period_ms: float
    processed: int                  # epochs processed (fixed or not)
    lost: int                       # epochs dropped late or superseded
    busy: float                     # share of the window the robot's main thread was on a core
    median_ms: float                # an epoch's processing, start to end (wall time); nan if none
    p95_ms: float
    max_ms: float

    @property
    def lost_fraction(self) -> float:
        n = self.processed + self.lost
        return self.lost / n if n else 0.0

    @property
    def overloaded(self) -> bool:
        """More than :data:`LOST_LIMIT` of the window's epochs lost."""
        return self.lost_fraction > LOST_LIMIT

    def fields(self) -> dict:
        """The window as :class:`common.edge.messages.RobotStatus` gives it (less the robot,
        the time and the period): the epoch times None in a window without an epoch."""
        def ms(x):
            return None if math.isnan(x) else float(x)
        return {"window_s": self.window_s, "processed": self.processed, "lost": self.lost, "busy": self.busy,
                "epoch_ms_median": ms(self.median_ms), "epoch_ms_p95": ms(self.p95_ms),
                "epoch_ms_max": ms(self.max_ms), "overloaded": self.overloaded}

    def text(self) -> str:
        """One log line (``bench/_siterun.py`` reads it back)."""
        return (f"real-time margin over {self.window_s:.1f} s: {self.processed} epochs processed, "
                f"{self.lost} lost ({100 * self.lost_fraction:.1f} %); an epoch {_ms(self.median_ms)} ms median, "
                f"{_ms(self.p95_ms)} ms p95, {_ms(self.max_ms)} ms max of its {self.period_ms:g} ms period; "
                f"main thread busy {100 * self.busy:.0f} %")

    def advice(self) -> str:
        """What to change when the window is an overload."""
        return (f"this robot cannot keep up with its site: it lost {100 * self.lost_fraction:.1f} % of its "
                f"epochs (an epoch {_ms(self.p95_ms)} ms at p95 against a {self.period_ms:g} ms period, main "
                f"thread busy {100 * self.busy:.0f} %); lower the site's timing.rate_hz, give the robot fewer "
                f"anchors, or give it a core to spare (--front-end process moves the emulated synthesis to "
                f"a second core)")


def _ms(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.0f}"


class LoadMeter:
    """The robot's real-time margin, window by window.

    :meth:`epoch` records each processed epoch's duration (s, wall time: what the period
    must hold); :meth:`window` closes the window at ``now_s`` with the main thread's CPU
    time ``cpu_s`` and the scheduler's counts, and opens the next one."""

    def __init__(self, period_ns: int, now_s: float, cpu_s: float, counts: ScheduleCounts):
        if period_ns <= 0:
            raise ValueError("period_ns must be > 0")
        self.period_ms = period_ns / 1e6
        self._open(now_s, cpu_s, counts)

    def _open(self, now_s: float, cpu_s: float, counts: ScheduleCounts) -> None:
        self._t0, self._cpu0, self._lost0 = now_s, cpu_s, counts.dropped()
        self._times: list[float] = []

    def epoch(self, seconds: float) -> None:
        self._times.append(float(seconds))

    def window(self, now_s: float, cpu_s: float, counts: ScheduleCounts) -> Margin:
        span = now_s - self._t0
        t = 1e3 * np.array(self._times)
        q = np.percentile(t, [50, 95, 100]) if t.size else np.full(3, np.nan)
        m = Margin(window_s=span, period_ms=self.period_ms, processed=int(t.size),
                   lost=counts.dropped() - self._lost0,
                   busy=min(max((cpu_s - self._cpu0) / span, 0.0), 1.0) if span > 0 else 0.0,
                   median_ms=float(q[0]), p95_ms=float(q[1]), max_ms=float(q[2]))
        self._open(now_s, cpu_s, counts)
        return m


_MARGIN = re.compile(r"real-time margin over ([\d.]+) s: (\d+) epochs processed, (\d+) lost \([\d.]+ %\); "
                     r"an epoch ([\d-]+) ms median, ([\d-]+) ms p95, ([\d-]+) ms max of its ([\d.e+-]+) ms "
                     r"period; main thread busy (\d+) %")


def margins_in(text: str) -> list[Margin]:
    """The margins of :meth:`Margin.text` lines in a log, in order (to the lines' rounding)."""
    def ms(x):
        return float("nan") if x == "-" else float(x)
    return [Margin(window_s=float(w), period_ms=float(per), processed=int(n), lost=int(lost), busy=int(b) / 100,
                   median_ms=ms(med), p95_ms=ms(p95), max_ms=ms(mx))
            for w, n, lost, med, p95, mx, per, b in _MARGIN.findall(text)]
