"""Anchor integrity (common.estimation.integrity): each check on known evidence, and the
whole loop on emulated epochs of a five-anchor site with one faulty anchor."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from common.edge.detector_file import default_detector
from common.edge.scenario import default_scenario, load_scenario
from common.emulation.robot_model import AnchorView, CoefficientPulse
from common.estimation.integrity import AnchorIntegrity, IntegrityParams, SiteVolume, volume_fault
from common.edge.pulse_library import load_pulse_set

ROOT = Path(__file__).resolve().parents[2]
VOL = SiteVolume.of(0.0, 3.0, np.array([[1.0, 1.0, 0.3], [5.0, 5.0, 0.3]]), 10.0)
P = (0, 1000)


def _integrity(**kw) -> AnchorIntegrity:
    return AnchorIntegrity(VOL, need=3, range_sigma_m=0.003, params=IntegrityParams(**kw))


def test_volume_fault_names_heights_and_reach():
    assert volume_fault([0.1, 0.1, 2.9], 0.0, VOL) is None
    assert "below the site's floor" in volume_fault([0.1, 0.1, 2.9 - 50], 0.0, VOL)
    assert "above the site's top" in volume_fault([0.1, 0.1, 20.0], 0.0, VOL)
    assert "nearest point" in volume_fault([40.0, 0.0, 1.0], 0.0, VOL)
    # a GPS sigma of 5 m makes a 6 m depth plausible (three sigmas of slack)
    assert volume_fault([1.0, 1.0, -6.0], 0.0, VOL) is not None
    assert volume_fault([1.0, 1.0, -6.0], 5.0, VOL) is None
    assert "not a finite" in volume_fault([np.nan, 0, 0], 0.0, VOL)


def test_outside_volume_is_out_at_once_and_said_once():
    it = _integrity()
    ev = it.announce(0.0, "A1", [0.1, 0.1, -47.1], 0.0, P)
    assert [(w.anchor_id, w.kind, w.excluded) for w in ev] == [("A1", "outside_volume", True)]
    assert it.admitted(0.0, ["A1"]) == []
    assert it.announce(1.0, "A1", [0.1, 0.1, -47.1], 0.0, P) == []      # said once
    assert it.tick(100.0) == []


def test_moved_announcement_against_gps_sigma():
    it = _integrity()
    it.announce(0.0, "A1", [0.1, 0.1, 2.9], 0.02, P)
    ev = it.announce(1.0, "A1", [3.1, 0.1, 2.9], 0.02, P)            # a forgery 3 m off
    assert [(w.kind, w.excluded) for w in ev] == [("moved", True)]
    assert it.admitted(2.0, ["A1"]) == []
    assert np.allclose(it.position("A1"), [0.1, 0.1, 2.9])           # the first announcement stands
    it.announce(5.0, "A1", [3.1, 0.1, 2.9], 0.02, P)                  # the forgery goes on
    assert it.tick(14.0) == [] and it.admitted(14.0, ["A1"]) == []
    ev = it.tick(15.5)                                                 # 10 s after the last one
    assert [(w.kind, w.excluded) for w in ev] == [("cleared", False)]
    assert it.admitted(15.5, ["A1"]) == ["A1"]
    # an anchor that says its GPS is good to 5 m may move 3 m between announcements
    loose = _integrity()
    loose.announce(0.0, "A2", [0.1, 0.1, 2.9], 5.0, P)
    assert loose.announce(1.0, "A2", [3.1, 0.1, 2.9], 5.0, P) == []
    # one that leaves and rejoins is pinned afresh
    it.left(20.0, "A1")
    it.announce(21.0, "A1", [3.1, 0.1, 2.9], 0.02, P)
    assert it.admitted(21.0, ["A1"]) == ["A1"]


def test_duplicate_pulse_and_slot_puts_both_out_until_one_leaves():
    it = _integrity()
    it.announce(0.0, "A1", [0.1, 0.1, 2.9], 0.0, P)
    it.announce(0.0, "A9", [5.9, 5.9, 2.9], 0.0, P)
    it.slot(0.0, "A1", 0)
    ev = it.slot(0.0, "A9", 0)
    assert sorted((w.anchor_id, w.kind) for w in ev) == [("A1", "duplicate"), ("A9", "duplicate")]
    assert it.admitted(0.0, ["A1", "A9"]) == []
    # a different slot is no collision
    it2 = _integrity()
    it2.announce(0.0, "A1", [0.1, 0.1, 2.9], 0.0, P)
    it2.announce(0.0, "A9", [5.9, 5.9, 2.9], 0.0, P)
    it2.slot(0.0, "A1", 0)
    assert it2.slot(0.0, "A9", 7000) == []
    ev = it.left(1.0, "A9")
    assert [(w.anchor_id, w.kind) for w in ev] == [("A9", "cleared"), ("A1", "cleared")]
    assert it.admitted(1.0, ["A1"]) == ["A1"]


def _five(it, sigma=0.0):
    ids = ["A1", "A2", "A3", "A4", "A5"]
    for k, a in enumerate(ids):
        it.announce(0.0, a, [k, 0.1, 2.9], sigma, (k, 1000 + k))
    return ids


def _feed(it, ids, bad_residual, n, att=0.0, step_m=0.04, t0=0.0, used_bad=False):
    events = []
    for k in range(n):
        r = np.zeros(len(ids))
        r[0] = bad_residual
        used = np.ones(len(ids), bool)
        used[0] = used_bad
        a = np.zeros(len(ids))
        a[0] = att
        events += it.observe(t0 + 0.1 * k, ids, r, used, 1.0, a, [1.0 + step_m * k, 1.0])
    return events


def test_an_early_anchor_is_out_after_its_votes_and_tried_again_after_its_hold():
    it = _integrity()
    ids = _five(it)
    ev = _feed(it, ids, -3.0, 5)
    assert [(w.anchor_id, w.kind) for w in ev] == [("A1", "ranges")]
    assert it.admitted(0.5, ids) == ids[1:]
    assert [w.kind for w in it.tick(0.4 + 5.1)] == ["cleared"]        # tried again after 5 s
    ev = _feed(it, ids, -3.0, 5, t0=6.0)
    assert [w.kind for w in ev] == ["ranges"]
    assert "out for 10 s" in it.reason(6.5, "A1")[1]                  # the hold doubles


def test_late_links_need_travel_and_a_clear_signal():
    # a body: late by metres, and attenuated
    it = _integrity()
    ids = _five(it)
    assert _feed(it, ids, 2.0, 60, att=15.0) == []
    # late and clear, but the robot stands still
    it = _integrity()
    ids = _five(it)
    assert _feed(it, ids, 2.0, 60, step_m=0.0) == []
    # late and clear while the robot moves 1.5 m: a fault
    it = _integrity()
    ids = _five(it)
    ev = _feed(it, ids, 2.0, 60)
    assert [(w.anchor_id, w.kind) for w in ev] == [("A1", "ranges")]
    assert ev[0].t_s == pytest.approx(0.1 * 38, abs=0.11)              # 1.5 m at 4 cm an epoch


def test_an_anchor_is_judged_against_its_announced_gps_sigma():
    it = _integrity()
    ids = _five(it, sigma=1.0)            # 5 sigmas of about 1.4 m: 3 m is within
    assert _feed(it, ids, -3.0, 20) == []
    it = _integrity()
    ids = _five(it, sigma=0.02)
    assert [w.kind for w in _feed(it, ids, -3.0, 20)] == ["ranges"]


def test_a_residual_that_steps_while_the_robot_stands_is_a_clock_jump():
    it = _integrity()
    ids = _five(it)
    _feed(it, ids, 0.0, 3, used_bad=True)
    ev = _feed(it, ids, -12.0, 6, step_m=0.0, t0=1.0)
    assert [w.kind for w in ev] == ["clock_jump"]


def test_four_links_that_disagree_are_said_without_naming_an_anchor():
    it = _integrity()
    ids = ["A1", "A2", "A3", "A4"]
    for k, a in enumerate(ids):
        it.announce(0.0, a, [k, 0.1, 2.9], 0.0, (k, 1000 + k))
    ev = []
    used = np.array([False, True, True, True])
    for k in range(100):
        rms = 0.05 if k % 7 == 0 else 0.6           # mostly disagreeing, as with one anchor 3 m off
        ev += it.observe(0.1 * k, ids, np.zeros(4), used, rms, np.zeros(4), [1 + 0.04 * k, 1.0])
    assert [(w.anchor_id, w.kind, w.excluded) for w in ev] == [("", "unidentified", False)]
    assert ev[0].t_s == pytest.approx(0.1 * 68, abs=0.3)        # once 3 m are driven (0.9 of them)
    assert it.admitted(10.0, ids) == ids               # nobody named, nobody out
    ev = []
    for k in range(100, 200):
        ev += it.observe(0.1 * k, ids, np.zeros(4), np.ones(4, bool), 0.01, np.zeros(4), [1 + 0.04 * k, 1.0])
    assert [w.kind for w in ev] == ["cleared"]
    # a body's shadow (1 m of disagreement) is not a fault
    it = _integrity()
    for k, a in enumerate(ids):
        it.announce(0.0, a, [k, 0.1, 2.9], 0.0, (k, 1000 + k))
    ev = []
    for k in range(200):
        rms = 0.6 if 50 <= k < 75 else 0.02
        ev += it.observe(0.1 * k, ids, np.zeros(4), used, rms, np.zeros(4), [1 + 0.04 * k, 1.0])
    assert ev == []


# -- the loop on emulated epochs ----------------------------------------------------------------

def _views(sc, bad: str, offset_m=(0.0, 0.0, 0.0), clock_s=0.0):
    ps = load_pulse_set(max(a.pulse for a in sc.anchors) + 1)
    out = []
    for a in sc.anchors:
        enu = sc.anchor_enu(a)
        pulse = CoefficientPulse(ps.coefficients[a.pulse], ps.basis.order, ps.basis.knot_s)
        told = enu + (np.asarray(offset_m) if a.id == bad else 0.0)
        out.append(AnchorView(a.id, told, enu, pulse, 1000 + a.pulse,
                              true_tx_offset_s=clock_s if a.id == bad else 0.0))
    return out


def _run(sc, views, epochs=40, seed=5):
    emu = sc.emulator(sc.robots[0], np.random.default_rng(seed), default_detector())
    it = AnchorIntegrity(sc.site_volume(), emu.links_needed, emu.params.range_sigma_m)
    for v in views:
        it.announce(0.0, v.anchor_id, v.enu_m, 0.02, (v.code_seed,))
    events, errors = [], []
    for k in range(epochs):
        t = 0.1 * k
        use = [v for v in views if it.reason(t, v.anchor_id) is None]
        out = emu.epoch(t, use, sc.timing.mode == "simultaneous")
        res = out.result
        if res.fix is None:
            continue
        att = [np.nan if f is None else f.excess_att_db for f in res.features]
        events += it.observe(t, [v.anchor_id for v in use], res.range_residuals_m, res.used,
                             res.all_links_rms_m, att, res.fix.position_m[:2])
        errors.append((t, float(np.linalg.norm(res.fix.position_m[:2] - out.truth_m[:2]))))
    return events, errors


@pytest.mark.parametrize("fault", ["position_3m", "clock_1us"])
def test_five_anchor_site_excludes_a_faulty_anchor_and_fixes_on(fault):
    sc = load_scenario(ROOT / "bench" / "scenarios" / "five_anchors.toml")
    bad = sc.anchors[1].id
    views = _views(sc, bad, offset_m=(3.0, 0.0, 0.0)) if fault == "position_3m" else _views(sc, bad, clock_s=1e-6)
    events, errors = _run(sc, views, epochs=70)
    named = [w for w in events if w.excluded]
    assert named and {w.anchor_id for w in named} == {bad}, events
    t_out = named[0].t_s
    # early: 5 checked epochs; late: 1.5 m driven (3.75 s at 0.4 m/s)
    assert t_out <= 4.0
    after = [e for t, e in errors if t > t_out]
    assert len(after) >= 20 and np.median(after) < 0.02 and max(after) < 0.1


def test_four_anchors_with_one_link_out_keep_the_clock_tracked():
    """Four anchors, one of them announced 20 dB stronger than it transmits: its link reads
    attenuated (as through rubble) and leaves the fix, on time.  The fixes of the other three
    have no link to spare, but the fix of all four agrees, so they feed the clock tracking
    and the capture window follows an oscillator drifting by 49 ns a second (1.5 m an
    epoch; a window never moved loses the pulses within three seconds)."""
    sc = default_scenario()
    emu = sc.emulator(sc.robots[0], np.random.default_rng(3), default_detector())
    emu.clock = (8e-9, -4.9e-8)
    views = [replace(v, tx_gain=10.0) if k == 2 else v for k, v in enumerate(_views(sc, "none"))]
    errors, out_of_fix = [], 0
    for k in range(80):
        out = emu.epoch(0.1 * k, views, sc.timing.mode == "simultaneous")
        res = out.result
        errors.append(np.inf if res.fix is None else float(np.linalg.norm(res.fix.position_m[:2] - out.truth_m[:2])))
        out_of_fix += res.fix is not None and not res.used[2]
    assert out_of_fix >= 70                                  # the weak link is left out
    assert emu.bias_hist and emu.bias_hist[-1][0] > 7.0      # and the clock still fed at the end
    late = np.array(errors[30:])
    assert np.mean(late < 0.05) >= 0.95 and np.median(late) < 0.02


def test_the_default_site_clock_only_learns_from_checked_fixes():
    """An epoch with no link to spare never feeds the clock tracking."""
    sc = default_scenario()
    emu = sc.emulator(sc.robots[0], np.random.default_rng(2), default_detector())
    views = _views(sc, "none")
    fed = []
    for k in range(20):
        t = 0.1 * k
        before = list(emu.bias_hist)
        out = emu.epoch(t, views[:3], sc.timing.mode == "simultaneous")     # three links: just enough
        fed.append(emu.bias_hist != before)
        assert out.result.fix is None or int(out.result.used.sum()) == 3
    assert not any(fed)
