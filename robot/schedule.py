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
back in step as soon as an epoch costs less than the period again.  Times are
passed in (GPS ns), so the policy is tested without a clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["EpochScheduler", "ScheduleCounts"]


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
