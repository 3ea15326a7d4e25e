"""Victim localization from synthetic link detections with a known truth."""

import itertools

import numpy as np

from common.fusion import FusionParams, LinkObservation, ShadowGrid

ANCHORS = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [0.1, 5.9, 2.9], [5.9, 5.9, 2.9]])


def seg_dist_to_column(a, r, c, height=1.75):   # a standing victim
    s = np.linspace(0, 1, 200)
    pts = r + s[:, None] * (a - r)
    low = pts[:, 2] <= height
    if not low.any():
        return np.inf
    return np.min(np.hypot(*(pts[low, :2] - c).T))


def run(victims, path, seed=0):
    rng = np.random.default_rng(seed)
    grid = ShadowGrid((0, 0), (6, 6), FusionParams())
    for t, p in enumerate(path):
        robot = np.array([*p, 0.1])
        for a in ANCHORS:
            hit = any(seg_dist_to_column(a, robot, np.asarray(v)) < 0.22 for v in victims)
            prob = 0.97 if hit else 0.03
            if rng.random() < 0.02:          # a few detector errors
                prob = 1 - prob
            grid.add(LinkObservation(a, robot, np.eye(3) * 1e-6, float(t), prob))
    return grid.victims()


def lawnmower(step=0.25):
    pts = []
    for i, y in enumerate(np.arange(0.4, 5.7, 0.6)):
        xs = np.arange(0.4, 5.7, step)
        pts += [(x, y) for x in (xs if i % 2 == 0 else xs[::-1])]
    return pts


def test_two_victims_close_together_are_separated():
    truth = [(2.5, 3.0), (3.6, 3.2)]
    found = run(truth, lawnmower())
    assert len(found) == 2
    for v in truth:
        assert min(np.hypot(*(f.enu_m[:2] - v)) for f in found) < 0.3
    assert all(f.detections >= 3 and f.first_seen <= f.last_seen and f.sigma_m > 0 for f in found)


def test_victim_seen_from_one_side_only_and_no_false_victims():
    # the robot only drives along y = 1.6, south of the victim
    path = [(x, 1.6) for x in np.arange(0.5, 5.5, 0.1)]
    found = run([(3.0, 2.0)], path, seed=1)
    assert len(found) >= 1
    best = found[0]
    assert np.hypot(*(best.enu_m[:2] - (3.0, 2.0))) < 0.6     # elongated along the view: wider bound
    assert run([], lawnmower(), seed=2) == []


def test_false_alarms_beside_a_victim_do_not_hide_another_victim():
    # a wall beside victim A makes the detector flag half of the links that pass near
    # two points of it (0.5 m from A): the weak blobs they leave once A has claimed its
    # links must not stop the search before victim B, elsewhere, is found
    truth, decoys = [(1.2, 4.7), (4.6, 1.4)], [(1.55, 4.3), (0.8, 4.35)]
    for seed in range(4):
        rng = np.random.default_rng(seed)
        grid = ShadowGrid((0, 0), (6, 6), FusionParams())
        for t, p in enumerate(lawnmower()):
            robot = np.array([*p, 0.1])
            for a in ANCHORS:
                hit = any(seg_dist_to_column(a, robot, np.asarray(v)) < 0.22 for v in truth)
                decoy = any(seg_dist_to_column(a, robot, np.asarray(v)) < 0.15 for v in decoys)
                prob = 0.97 if hit else (0.9 if decoy and rng.random() < 0.5 else 0.03)
                grid.add(LinkObservation(a, robot, np.eye(3) * 1e-6, float(t), prob))
        found = grid.victims()
        assert len(found) == 2, (seed, [f.enu_m for f in found])
        for v in truth:
            assert min(np.hypot(*(f.enu_m[:2] - v)) for f in found) < 0.3, seed


def test_victim_seen_by_converging_fans_is_placed_where_they_cross():
    # the default site's door corner: the robot drives past the victim on two sides,
    # so one fan of blocked links converges on the south-east anchor and another
    # runs north-east; the victim is where the fans cross, not where one converges
    # (the least-squares image, method "tomography", put it 0.16-0.28 m off here)
    corners = np.array([[1.0, 1.0], [4.0, 0.45], [4.8, 0.35], [4.0, 0.7], [4.2, 1.8], [3.0, 3.0]])
    path = [a + (b - a) * i / n for a, b in itertools.pairwise(corners)
            for n in [int(np.linalg.norm(b - a) / 0.04)] for i in range(n)]
    victim = (4.9, 1.1)
    for seed in range(4):
        found = run([victim], path, seed=seed)
        assert len(found) == 1, (seed, [f.enu_m for f in found])
        assert np.hypot(*(found[0].enu_m[:2] - victim)) < 0.12, (seed, found[0].enu_m)
