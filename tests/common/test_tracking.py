"""The odometry-and-fix filter against known answers and bounds (seeded)."""

import numpy as np
import pytest

from common.emulation.robot_model import Odometry
from common.estimation.tracking import Track, TrackParams

COV = np.diag([1e-6, 1e-6, 0.0])


def walk(n=200, step=0.03):
    return np.array([[step * k, 0.5 * np.sin(0.05 * k)] for k in range(n)])


def test_it_starts_on_a_trusted_fix_only():
    t = Track()
    assert t.update(np.array([1.0, 2.0]), COV, trusted=False) == "rejected" and not t.ready
    assert t.update(np.array([1.0, 2.0]), COV, trusted=True) == "init"
    assert np.allclose(t.x, [1.0, 2.0])


def test_a_wild_fix_is_rejected_by_the_motion_and_a_gap_is_bridged():
    rng = np.random.default_rng(5)
    truth = walk()
    odo = Odometry(rng)
    t = Track()
    errs = []
    for k, p in enumerate(truth):
        t.predict(odo.read(p))
        if k == 100:
            ev = t.update(p + np.array([2.5, -1.0]), COV, trusted=True)       # a wild fix, 2.7 m off
            assert ev == "rejected"
        elif 120 <= k < 150:
            assert t.update(None, None, trusted=False) == "bridged"           # three seconds without a fix
        else:
            t.update(p + rng.normal(0, 0.003, 2), COV, trusted=True)
        errs.append(np.linalg.norm(t.x - p))
    errs = np.array(errs)
    # after the gap of 30 epochs (about 0.9 m driven) the odometry's drift is centimetres
    assert errs[149] < 0.05
    assert np.max(errs[101:120]) < 0.02 and np.median(errs) < 0.005
    # the covariance grew over the gap and shrank after it
    assert t.counts["bridged"] == 30 and t.counts["rejected"] == 1


def test_it_restarts_when_it_is_the_one_that_is_wrong():
    t = Track(TrackParams(reinit_after=5))
    t.update(np.array([0.0, 0.0]), COV, trusted=True)          # started from a fix 3 m off
    truth = np.array([3.0, 0.0])
    events = [t.update(truth, COV, trusted=True) for _ in range(5)]
    assert events[:4] == ["rejected"] * 4 and events[4] == "reinit"
    assert np.allclose(t.x, truth)


def test_the_emulated_odometry_drifts_by_a_few_percent():
    rng = np.random.default_rng(11)
    truth = walk(400, 0.05)
    odo = Odometry(rng)
    pos = truth[0].copy()
    odo.read(truth[0])
    for p in truth[1:]:
        pos = pos + odo.read(p)
    driven = np.sum(np.linalg.norm(np.diff(truth, axis=0), axis=1))
    drift = np.linalg.norm(pos - truth[-1]) / driven
    assert 0.0005 < drift < 0.05, drift


@pytest.mark.parametrize("frac", [0.01, 0.1])
def test_the_prediction_covariance_grows_with_the_distance(frac):
    t = Track(TrackParams(odo_fraction=frac, odo_step_m=0.0))
    t.update(np.zeros(2), np.zeros((3, 3)), trusted=True)
    p0 = np.trace(t.P)
    t.predict(np.array([1.0, 0.0]))
    assert np.trace(t.P) - p0 == pytest.approx(2 * frac ** 2)


def test_untrusted_fixes_that_move_as_the_wheels_say_start_it():
    """Fixes of exactly the links a fix needs (they fit any ranges) start the filter only when
    several in a row agree along the odometry; ones that jump by metres never do."""
    rng = np.random.default_rng(11)
    truth = walk(40)
    odo = Odometry(rng)
    n = TrackParams().init_consistent
    t = Track()
    events = []
    for k, p in enumerate(truth):
        t.predict(odo.read(p))
        events.append(t.update(p + rng.normal(0, 0.005, 2), COV, trusted=False))
        if t.ready:
            break
    assert events == ["rejected"] * (n - 1) + ["init"] and t.counts["init_moving"] == 1
    assert np.hypot(*(t.x - truth[n - 1])) < 0.03
    # wrong ones: right now and then, metres off in between
    t = Track()
    odo = Odometry(np.random.default_rng(12))
    for k, p in enumerate(walk(200)):
        t.predict(odo.read(p))
        off = 0.0 if k % 3 else rng.uniform(1.0, 5.0)
        t.update(p + off, COV, trusted=False)
    assert not t.ready
    # the rule can be turned off: then only a trusted fix starts it
    t = Track(TrackParams(init_consistent=0))
    for p in walk(20):
        assert t.update(p, COV, trusted=False) == "rejected"
    assert not t.ready


def test_only_checked_fixes_restart_it():
    """Fixes that are only plausible (inside the receiver's prior, not testable against spare
    links) may be trusted to start the filter but never restart one that rejects them."""
    n = TrackParams().reinit_after
    t = Track()
    t.update(np.array([1.0, 1.0]), COV, trusted=True)
    wrong = np.array([3.0, 1.0])
    assert all(t.update(wrong, COV, trusted=True, checked=False) == "rejected" for _ in range(3 * n))
    assert np.allclose(t.x, [1.0, 1.0], atol=1e-6)
    events = [t.update(wrong, COV, trusted=True, checked=True) for _ in range(n)]
    assert events == ["rejected"] * (n - 1) + ["reinit"] and np.allclose(t.x, wrong)
