"""The robot's real-time policy: newest ready epoch first, stale epochs dropped and counted."""

import pytest

from robot.schedule import EpochScheduler

P = 100_000_000            # 100 ms in ns
ANCHORS = {"A1", "A2", "A3", "A4"}


def fill(s, epoch, anchors=ANCHORS):
    for a in anchors:
        s.add(epoch, a, (epoch, a))


def test_a_complete_epoch_is_started_at_once_with_its_usable_anchors():
    s = EpochScheduler(P)
    fill(s, 10)
    s.add(10, "A9", "not usable")
    got = s.next_epoch(10 * P + 5_000_000, ANCHORS, 3)
    assert got is not None and got[0] == 10 and set(got[1]) == ANCHORS
    assert s.counts.started == 1 and s.counts.dropped() == 0


def test_an_incomplete_epoch_waits_until_it_is_overdue():
    s = EpochScheduler(P)
    fill(s, 10, {"A1", "A2", "A3"})
    assert s.next_epoch(10 * P + 10_000_000, ANCHORS, 3) is None          # A4's event may still come
    got = s.next_epoch(10 * P + 61_000_000, ANCHORS, 3)                   # 0.6 period passed
    assert got[0] == 10 and set(got[1]) == {"A1", "A2", "A3"}


def test_a_robot_that_fell_behind_starts_the_newest_epoch_and_drops_the_rest():
    s = EpochScheduler(P)
    for e in range(10, 15):
        fill(s, e)
    got = s.next_epoch(14 * P + 2_000_000, ANCHORS, 3)
    assert got[0] == 14
    assert s.counts.dropped_superseded == 4 and not s.pending
    # late events of a decided epoch are ignored
    fill(s, 12)
    assert not s.pending


def test_an_epoch_past_its_start_deadline_is_dropped_not_processed():
    s = EpochScheduler(P)
    fill(s, 10)
    assert s.next_epoch(11 * P + 1, ANCHORS, 3) is None
    assert s.counts.dropped_late == 1 and s.counts.started == 0


def test_an_epoch_with_too_few_anchors_is_counted():
    s = EpochScheduler(P)
    fill(s, 10, {"A1", "A2"})
    assert s.next_epoch(10 * P + 61_000_000, ANCHORS, 3) is None
    assert s.counts.too_few_anchors == 1


def test_an_older_epoch_still_filling_is_dropped_once_a_newer_one_starts():
    s = EpochScheduler(P)
    fill(s, 10, {"A1"})
    fill(s, 11)
    got = s.next_epoch(11 * P + 1_000_000, ANCHORS, 3)
    assert got[0] == 11 and s.counts.dropped_superseded == 1 and not s.pending


def test_the_work_deadline_follows_the_epoch():
    s = EpochScheduler(P, work_deadline_periods=1.5)
    assert s.work_deadline_ns(10) == 10 * P + 150_000_000


def test_bad_settings_are_refused():
    with pytest.raises(ValueError):
        EpochScheduler(0)
    with pytest.raises(ValueError):
        EpochScheduler(P, overdue_periods=1.2, start_deadline_periods=1.0)
