"""The robot's real-time policy: newest ready epoch first, stale epochs dropped and counted."""

import pytest

import math

from robot.schedule import LOST_LIMIT, EpochScheduler, LoadMeter, Margin, margins_in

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


def test_the_margin_of_a_window_that_kept_up():
    s = EpochScheduler(P)
    m = LoadMeter(P, now_s=100.0, cpu_s=5.0, counts=s.counts)
    for e, ms in zip(range(10, 110), [20.0] * 94 + [40.0, 45.0, 50.0, 55.0, 60.0, 90.0]):
        fill(s, e)
        assert s.next_epoch(e * P + 1_000_000, ANCHORS, 3)[0] == e
        m.epoch(ms / 1e3)
    w = m.window(now_s=110.0, cpu_s=8.5, counts=s.counts)
    assert (w.processed, w.lost, w.window_s, w.period_ms) == (100, 0, 10.0, 100.0)
    assert w.median_ms == 20.0 and 40.0 <= w.p95_ms <= 45.0 and w.max_ms == 90.0
    assert abs(w.busy - 0.35) < 1e-12 and not w.overloaded
    assert "100 epochs processed, 0 lost (0.0 %)" in w.text() and "busy 35 %" in w.text()


def test_a_window_that_lost_epochs_is_an_overload_and_the_next_window_starts_afresh():
    s = EpochScheduler(P)
    m = LoadMeter(P, now_s=0.0, cpu_s=0.0, counts=s.counts)
    for e in range(0, 100, 2):                 # every other epoch superseded by the next
        fill(s, e)
        fill(s, e + 1)
        assert s.next_epoch((e + 1) * P + 1_000_000, ANCHORS, 3)[0] == e + 1
        m.epoch(0.150)
    w = m.window(now_s=10.0, cpu_s=9.9, counts=s.counts)
    assert (w.processed, w.lost) == (50, 50) and w.lost_fraction == 0.5 and w.overloaded
    assert "lost 50.0 % of its epochs" in w.advice() and "timing.rate_hz" in w.advice()
    assert w.busy == 0.99 and w.p95_ms == 150.0
    # the next window counts only its own epochs
    fill(s, 200)
    s.next_epoch(200 * P + 1_000_000, ANCHORS, 3)
    m.epoch(0.01)
    w2 = m.window(now_s=20.0, cpu_s=10.0, counts=s.counts)
    assert (w2.processed, w2.lost) == (1, 0) and not w2.overloaded and abs(w2.busy - 0.01) < 1e-12


def test_the_overload_limit_and_an_idle_window():
    s = EpochScheduler(P)
    m = LoadMeter(P, now_s=0.0, cpu_s=0.0, counts=s.counts)
    w = m.window(now_s=10.0, cpu_s=0.0, counts=s.counts)
    assert w.processed == 0 and math.isnan(w.median_ms) and not w.overloaded and "- ms median" in w.text()
    # a window that lost every epoch (a stalled robot) is an overload without an epoch time
    s.counts.dropped_late += 5
    w = m.window(now_s=12.0, cpu_s=0.0, counts=s.counts)
    assert w.overloaded and w.lost_fraction == 1.0 and "an epoch - ms at p95" in w.advice()
    # exactly at the limit is not an overload, one more lost epoch is
    n = round(1 / LOST_LIMIT)
    for lost, over in ((1, False), (2, True)):
        s.counts.dropped_late += lost
        for _ in range(n - lost):
            m.epoch(0.02)
        w = m.window(now_s=20.0, cpu_s=1.0, counts=s.counts)
        assert w.processed + w.lost == n and w.overloaded is over
    with pytest.raises(ValueError):
        LoadMeter(0, 0.0, 0.0, s.counts)


def test_margin_lines_read_back_from_a_log():
    ms = [Margin(10.02, 100.0, 98, 2, 0.634, 41.4, 77.6, 130.2), Margin(0.3, 12.5, 0, 0, 0.0, *[math.nan] * 3)]
    log = "\n".join(f"2026-12-24 06:00:0{i} robot:R1 INFO {m.text()}" for i, m in enumerate(ms)) + "\nnoise"
    back = margins_in(log)
    assert len(back) == 2
    assert (back[0].window_s, back[0].processed, back[0].lost, back[0].busy) == (10.0, 98, 2, 0.63)
    assert (back[0].median_ms, back[0].p95_ms, back[0].max_ms, back[0].period_ms) == (41.0, 78.0, 130.0, 100.0)
    assert back[0].overloaded and back[0].lost_fraction == 0.02
    assert back[1].period_ms == 12.5 and math.isnan(back[1].p95_ms) and not back[1].overloaded
