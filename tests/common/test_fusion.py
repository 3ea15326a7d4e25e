"""Victim localization from synthetic link detections with a known truth."""

import itertools

import numpy as np
import pytest

from common.detection.fusion import FusionParams, LinkObservation, ShadowGrid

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


def test_footprint_known_answers():
    grid = ShadowGrid((0, 0), (6, 6), FusionParams())          # 5 cm cells, reach 0.25 m, bodies 1.75 m tall
    cells = grid._cells
    # a level link at 1 m (below a standing body's height) along y = 3.0 from x = 1 to 5
    w = grid._footprint(LinkObservation(np.array([5.0, 3.0, 1.0]), np.array([1.0, 3.0, 1.0]),
                                        np.zeros((3, 3)), 0.0, 0.9), 1.75)
    inside = (cells[..., 0] >= 1.0) & (cells[..., 0] <= 5.0)
    expect = np.clip(1 - np.abs(cells[..., 1] - 3.0) / 0.25, 0, 1)
    np.testing.assert_allclose(w[inside], expect[inside], atol=1e-12)
    assert w[cells[..., 0] < 0.7].max() == 0.0                  # nothing 0.3 m beyond the robot
    # the robot's position sigma widens the reach: 0.25 + 0.05 m
    w2 = grid._footprint(LinkObservation(np.array([5.0, 3.0, 1.0]), np.array([1.0, 3.0, 1.0]),
                                         np.diag([0.05 ** 2, 0.0, 0.0]), 0.0, 0.9), 1.75)
    np.testing.assert_allclose(w2[inside], np.clip(1 - np.abs(cells[..., 1] - 3.0) / 0.30, 0, 1)[inside],
                               atol=1e-12)
    # a link above every body casts nothing
    high = LinkObservation(np.array([5.0, 3.0, 2.5]), np.array([1.0, 3.0, 2.1]), np.zeros((3, 3)), 0.0, 0.9)
    assert grid._footprint(high, 1.75).max() == 0.0
    # rising from 0.1 m at x = 1 to 2.9 m at x = 5: it passes 1.75 m at x = 3.357; beyond, the
    # weight goes with the 3-D distance to a column's top, and the link counts up to 0.25 m
    # above the bodies (x = 3.714): a cell at x > 3.9 is over 0.25 m from that end
    rise = grid._footprint(LinkObservation(np.array([5.0, 3.0, 2.9]), np.array([1.0, 3.0, 0.1]),
                                           np.zeros((3, 3)), 0.0, 0.9), 1.75)
    on_line = np.isclose(cells[..., 1], 2.975) | np.isclose(cells[..., 1], 3.025)
    xs = cells[..., 0]
    assert rise[on_line & (xs > 3.9)].max() == 0.0
    assert rise[on_line & (xs < 3.3) & (xs > 1.0)].min() > 0.89
    x = 3.575                                                   # a cell centre past 3.357: 3-D distance
    s = (x - 1.0) / 4.0
    z = 0.1 + s * 2.8
    k = (np.isclose(xs, x) & np.isclose(cells[..., 1], 3.025))
    # exact distance from (x, 3.025, 1.75) to the line, minimized over the line (the point
    # nearest to it is slightly back along the link, towards the robot)
    d_line = np.linalg.norm(np.cross(np.array([4.0, 0.0, 2.8]), np.array([x - 1.0, 0.025, 1.65])) /
                            np.linalg.norm([4.0, 0.0, 2.8]))
    assert z > 1.75
    np.testing.assert_allclose(rise[k], 1 - d_line / 0.25, atol=1e-9)


def test_victim_seen_by_few_links_beside_a_well_seen_one_is_kept():
    # the robot explores the south of the room and only skirts the north: victim B is
    # seen by about a quarter as many links as victim A, and must not be dropped as a
    # remnant of A (a guard at 0.4 of the strongest victim's score dropped it)
    full = lawnmower()
    path = [p for p in full if p[1] < 2.5] + [p for p in full if 2.5 <= p[1] < 3.5][::3]
    truth = [(2.5, 1.5), (1.5, 3.6)]
    for seed in range(3):
        found = run(truth, path, seed=seed)
        assert len(found) == 2, (seed, [f.enu_m for f in found])
        for v in truth:
            assert min(np.hypot(*(f.enu_m[:2] - v)) for f in found) < 0.3, seed
        assert min(f.detections for f in found) < 0.4 * max(f.detections for f in found)


def _lying_victim_links(seed: int):
    """A victim lying at (3, 3): the links from a robot 0.2 m above the floor to anchors on the
    ground (0.2 m) that pass within 0.3 m of it are blocked; the links to anchors on masts
    (2.5 m) pass a metre or more above it and are clear, as are all the others."""
    rng = np.random.default_rng(seed)
    victim = np.array([3.0, 3.0])
    low = [np.array([0.1, 2.7, 0.2]), np.array([5.9, 3.4, 0.2]), np.array([3.3, 0.1, 0.2]), np.array([2.6, 5.9, 0.2])]
    high = [np.array([x, y, 2.5]) for x, y in ((0.1, 0.1), (5.9, 0.1), (5.9, 5.9), (0.1, 5.9),
                                               (3.0, 0.1), (5.9, 3.0), (3.0, 5.9), (0.1, 3.0))]
    out = []
    for _ in range(150):
        r = np.array([*rng.uniform(0.5, 5.5, 2), 0.2])
        for a in low + high:
            u, v = a[:2] - r[:2], victim - r[:2]
            d = abs(u[0] * v[1] - u[1] * v[0]) / np.linalg.norm(u)
            between = 0 < (victim - r[:2]) @ (a[:2] - r[:2]) < (a[:2] - r[:2]) @ (a[:2] - r[:2])
            blocked = a[2] < 1.0 and between and d < 0.3
            out.append(LinkObservation(a, r, np.eye(3) * 1e-4, 0.0, 0.95 if blocked else 0.05))
    return victim, out


@pytest.mark.parametrize("seed", [0, 1])
def test_a_lying_victim_is_found_under_the_clear_links_that_pass_over_it(seed):
    victim, links = _lying_victim_links(seed)
    grid = ShadowGrid((0, 0), (6, 6))
    for o in links:
        grid.add(o)
    found = grid.victims()
    assert len(found) == 1 and np.hypot(*(found[0].enu_m[:2] - victim)) < 0.15, [v.enu_m for v in found]
    # judged against standing bodies only, the clear links over it hide it
    tall = ShadowGrid((0, 0), (6, 6), FusionParams(body_heights_m=(1.75,)))
    for o in links:
        tall.add(o)
    assert not any(np.hypot(*(v.enu_m[:2] - victim)) < 0.5 for v in tall.victims())


def _links_past_the_wall(seed: int, victim: np.ndarray, blocked_if):
    """Anchors on the west side of a wall of the plan from (3, 0.5) to (3, 5.5), 0.2 m thick,
    and a robot driving on its east side; ``blocked_if(rng, y_wall, through, by_victim)`` says
    which links read blocked (``y_wall``: where the link crosses x = 3; ``through``: it crosses
    the wall; ``by_victim``: it passes within 0.25 m of the victim)."""
    rng = np.random.default_rng(seed)
    anchors = [np.array([0.2, y, 2.0]) for y in (0.5, 2.0, 3.5, 5.0)] + [np.array([5.8, 0.2, 2.0]),
                                                                         np.array([5.8, 5.8, 2.0])]
    out = []
    for _ in range(200):
        r = np.array([rng.uniform(3.6, 5.6), rng.uniform(0.4, 5.6), 0.2])
        for a in anchors:
            u = a[:2] - r[:2]
            s_wall = (3.0 - r[0]) / u[0] if abs(u[0]) > 1e-9 else -1.0
            y_wall = r[1] + s_wall * u[1]
            v = victim - r[:2]
            t = float(v @ u) / float(u @ u)
            by_victim = bool(0 < t < 1 and np.linalg.norm(r[:2] + t * u - victim) < 0.25)
            through = bool(0 < s_wall < 1 and 0.5 < y_wall < 5.5)
            blocked = blocked_if(rng, y_wall, through, by_victim)
            out.append(LinkObservation(a, r, np.eye(3) * 1e-4, 0.0, 0.95 if blocked else 0.05))
    return out


def _wall_links(seed: int):
    """Links that cross the wall within 0.3 m of (3, 3) read blocked (the wall still looks like
    a body there), and so do those that pass within 0.25 m of a victim standing at (4, 2); all
    the others read clear."""
    victim = np.array([4.0, 2.0])
    return victim, _links_past_the_wall(
        seed, victim, lambda rng, y_wall, through, by_victim: (through and abs(y_wall - 3.0) < 0.3) or by_victim)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_peak_inside_a_wall_of_the_plan_is_the_walls(seed):
    victim, links = _wall_links(seed)
    walls = np.array([[3.0, 0.5, 3.0, 5.5, 0.2]])
    plain, planned = ShadowGrid((0, 0), (6, 6)), ShadowGrid((0, 0), (6, 6), walls=walls)
    for o in links:
        plain.add(o)
        planned.add(o)
    in_wall = [v for v in plain.victims() if abs(v.enu_m[0] - 3.0) < 0.25]
    assert in_wall                                   # without the plan: a false victim in the wall
    found = planned.victims()
    assert not [v for v in found if abs(v.enu_m[0] - 3.0) < 0.25]
    assert any(np.hypot(*(v.enu_m[:2] - victim)) < 0.15 for v in found)


def test_the_two_anchor_option_sets_aside_what_piles_up_at_an_anchor():
    # anchors on tripods outside a 6 x 6 m floor; a slab south of the floor (not on any plan)
    # blocks every link of the south-west anchor that leaves it eastwards, so those
    # blocked links converge at that anchor; one victim stands in the middle
    site = np.array([[-1.5, -1.5, 0.5], [7.5, -1.5, 0.5], [-1.5, 7.5, 0.5], [7.5, 7.5, 0.5]])
    victim = np.array([3.0, 3.2])
    rng = np.random.default_rng(4)

    def grid(params):
        g = ShadowGrid((-2, -2), (8, 8), params)
        for t, p in enumerate(lawnmower()):
            robot = np.array([*p, 0.1])
            for i, a in enumerate(site):
                hit = seg_dist_to_column(a, robot, victim) < 0.22
                slab = i == 0 and robot[1] < 2.0            # the south-west anchor's low links
                prob = 0.97 if hit or slab else 0.03
                g.add(LinkObservation(a, robot, np.eye(3) * 1e-6, float(t), float(np.clip(prob + rng.normal(0, 0.01), 0, 1))))
        return g.victims()

    plain = grid(FusionParams(evidence="logit"))
    assert any(np.hypot(*(v.enu_m[:2] - site[0, :2])) < 1.0 for v in plain)     # a false victim at the anchor
    two = grid(FusionParams(min_anchors=2, max_peaks=60))
    assert not any(np.hypot(*(v.enu_m[:2] - site[0, :2])) < 1.0 for v in two)
    assert min(np.hypot(*(v.enu_m[:2] - victim)) for v in two) < 0.3


def test_an_anchor_whose_links_are_often_called_blocked_makes_no_victim_at_itself():
    # the south-west anchor's links are called blocked at random, 55 % of them (rubble, doors and
    # walls all round it); the others' read clear; nobody is on the floor
    site = np.array([[-1.5, -1.5, 0.5], [7.5, -1.5, 0.5], [-1.5, 7.5, 0.5], [7.5, 7.5, 0.5]])

    def grid(params):
        rng = np.random.default_rng(8)
        g = ShadowGrid((-2, -2), (8, 8), params)
        for t, p in enumerate(lawnmower()):
            for i, a in enumerate(site):
                prob = 0.97 if i == 0 and rng.random() < 0.55 else 0.03
                g.add(LinkObservation(a, np.array([*p, 0.1]), np.eye(3) * 1e-6, float(t), prob))
        return g

    def at_anchor(g):
        return [v for v in g.victims() if np.hypot(*(v.enu_m[:2] - site[0, :2])) < 1.0]

    assert at_anchor(grid(FusionParams(evidence="logit")))        # the log-odds pile up there
    rate = grid(FusionParams(evidence="anchor_rate", threshold=5.0))
    assert not rate.victims()
    img, cell = rate.evidence()
    k = np.floor((site[0, :2] - rate.lo_m) / cell).astype(int)
    assert img[k[0], k[1]] <= 0            # where every link of the anchor passes, nothing gathers


def test_a_victim_only_one_anchor_sees_is_kept_by_the_anchor_rate_evidence():
    # the robot keeps to the north-east of the floor: only the south-west anchor's links
    # pass the victim in the south-west corner (as the default room's V2 behind its partition)
    site = np.array([[-1.5, -1.5, 0.5], [7.5, -1.5, 0.5], [-1.5, 7.5, 0.5], [7.5, 7.5, 0.5]])
    victim = np.array([1.0, 1.0])
    rng = np.random.default_rng(6)
    path = [p for p in lawnmower() if min(p) > 1.6]

    def grid(params):
        g = ShadowGrid((-2, -2), (8, 8), params)
        for t, p in enumerate(path):
            robot = np.array([*p, 0.1])
            for a in site:
                prob = 0.97 if seg_dist_to_column(a, robot, victim) < 0.22 else 0.03
                g.add(LinkObservation(a, robot, np.eye(3) * 1e-6, float(t), float(np.clip(prob + rng.normal(0, 0.01), 0, 1))))
        return g.victims()

    rate = grid(FusionParams(evidence="anchor_rate", threshold=5.0))
    # one anchor's view fixes the victim's bearing, not where it is along it (no other
    # anchor's link cuts that fan): kept, on the fan between the anchor and the robots
    assert len(rate) == 1
    u = (victim - site[0, :2]) / np.hypot(*(victim - site[0, :2]))
    off = rate[0].enu_m[:2] - victim
    assert abs(off[0] * u[1] - off[1] * u[0]) < 0.15 and -np.hypot(*(victim - site[0, :2])) < off @ u < 0.6
    two = grid(FusionParams(min_anchors=2, max_peaks=60))              # the two-anchor rule loses it
    assert not any(np.hypot(*(v.enu_m[:2] - victim)) < 1.0 for v in two)


def _victim_against_wall_links(seed: int, victim: np.ndarray):
    """Every link through the wall has a 15 % chance of reading blocked (a wall the detector
    sometimes takes for a body, all along its length), and the links that pass within 0.25 m
    of a victim standing against the wall's east face read blocked."""
    return _links_past_the_wall(seed, victim,
                                lambda rng, y_wall, through, by_victim: by_victim or (through and rng.random() < 0.15))


@pytest.mark.parametrize("seed", [0, 1])
def test_a_compact_peak_beside_a_wall_is_a_body_against_it(seed):
    # a victim 0.1 m from the wall's face: its peak lies in the band where a peak is the wall's;
    # the wall's own calls run all along it, the victim's shadow falls off within 0.5 m
    victim = np.array([3.2, 3.0])
    walls = np.array([[3.0, 0.5, 3.0, 5.5, 0.2]])
    links = _victim_against_wall_links(seed, victim)

    def found(params):
        g = ShadowGrid((0, 0), (6, 6), params, walls=walls)
        for o in links:
            g.add(o)
        return g.victims()
    old = found(FusionParams(wall_ridge_m=0.0))         # every peak in the band is the wall's
    assert not any(np.hypot(*(v.enu_m[:2] - victim)) < 0.3 for v in old)
    new = found(FusionParams())
    assert any(np.hypot(*(v.enu_m[:2] - victim)) < 0.15 for v in new)
    assert all(np.hypot(*(v.enu_m[:2] - victim)) < 0.3 for v in new)       # and the wall makes none


def _lying_body_links(seed: int, heading_deg: float):
    """A body lying at (3, 3), 1.75 m long and 0.45 m wide along ``heading_deg``: the low links
    (robot 0.2 m up, anchors on the ground) that pass over its box are blocked, the links to
    anchors on masts and all the others clear."""
    rng = np.random.default_rng(seed)
    centre = np.array([3.0, 3.0])
    u = np.array([np.cos(np.radians(heading_deg)), np.sin(np.radians(heading_deg))])

    def gap(r, a):                     # the segment's distance from the body's box (sampled)
        q = r + np.linspace(0, 1, 40)[:, None] * (a - r) - centre
        along, across = q @ u, q @ np.array([-u[1], u[0]])
        return float(np.min(np.hypot(np.maximum(np.abs(along) - 0.875, 0), np.maximum(np.abs(across) - 0.225, 0))))

    low = [np.array([0.1, 2.7, 0.2]), np.array([5.9, 3.4, 0.2]), np.array([3.3, 0.1, 0.2]), np.array([2.6, 5.9, 0.2])]
    high = [np.array([x, y, 2.5]) for x, y in ((0.1, 0.1), (5.9, 0.1), (5.9, 5.9), (0.1, 5.9))]
    out = []
    for _ in range(150):
        r = np.array([*rng.uniform(0.5, 5.5, 2), 0.2])
        if gap(r[:2], r[:2]) < 0.2:                      # the robot does not drive over the body
            continue
        for a in low + high:
            blocked = a[2] < 1.0 and gap(r[:2], a[:2]) < 0.05
            out.append(LinkObservation(a, r, np.eye(3) * 1e-4, 0.0, 0.95 if blocked else 0.05))
    return centre, out


def test_the_lying_extent_option_finds_a_lying_body_at_its_centre_once():
    # the evidence of a lying body runs along it: without the option the pursuit reports it
    # as two or three victims at its head, middle and feet; with it, once, near its centre
    split = 0
    for seed in range(3):
        for heading in (0.0, 30.0, 60.0, 90.0):
            centre, links = _lying_body_links(seed, heading)
            plain = ShadowGrid((0, 0), (6, 6))
            extent = ShadowGrid((0, 0), (6, 6), FusionParams(lying_extent=True))
            for o in links:
                plain.add(o)
                extent.add(o)
            found = extent.victims()
            assert len(found) == 1 and np.hypot(*(found[0].enu_m[:2] - centre)) < 0.3, (seed, heading)
            split += len(plain.victims()) > 1
    assert split >= 6



def test_the_place_rate_option_judges_a_victim_against_its_anchors_other_links():
    # a victim blocks a good part of the links the south-west anchor has called blocked: the
    # anchor's rate is raised by them, and the victim's own links are judged against it; the
    # place rate counts the anchor's rate without the links that pass near the victim, and
    # keeps the anchor's own rate at the anchor (where all of its links pass)
    site = np.array([[-1.5, -1.5, 0.5], [7.5, -1.5, 0.5], [-1.5, 7.5, 0.5], [7.5, 7.5, 0.5]])
    victim = np.array([2.2, 2.8])
    rng = np.random.default_rng(11)

    def grid(params):
        g = ShadowGrid((-2, -2), (8, 8), params)
        for t, p in enumerate(lawnmower()):
            robot = np.array([*p, 0.1])
            for a in site:
                prob = 0.97 if seg_dist_to_column(a, robot, victim) < 0.22 else 0.03
                g.add(LinkObservation(a, robot, np.eye(3) * 1e-6, float(t), float(np.clip(prob + rng.normal(0, 0.01), 0, 1))))
        return g

    g = grid(FusionParams(evidence="place_rate"))
    W = g._system(0)[0]
    rates, block_of = g._place_rates(W)
    sw = g._group_of[0]                                   # the first link is the south-west anchor's
    mine = np.asarray(g._group_of) == sw
    share = float(np.mean((np.array([r[1] for r in g._rows])[mine] + 1) / 2 > 0.5))
    assert 0.08 < share < 0.6                            # the victim blocks a good part of its links
    cell = np.floor((victim - g.lo_m) / g.params.cell_m).astype(int)
    at_victim = rates[sw, block_of[cell[0] * g.shape[1] + cell[1]]]
    assert at_victim < 0.5 * share                       # counted without the victim's links
    cell = np.clip(np.floor((site[0, :2] - g.lo_m) / g.params.cell_m).astype(int), 0, np.array(g.shape) - 1)
    at_anchor = rates[sw, block_of[cell[0] * g.shape[1] + cell[1]]]
    assert abs(at_anchor - share) < 0.1                  # the anchor's own rate where all pass
    img, step = g.evidence()
    k = np.clip(np.floor((site[0, :2] - g.lo_m) / step).astype(int), 0, np.array(img.shape) - 1)
    assert img[k[0], k[1]] <= 0                          # nothing gathers at the anchor
    found = g.victims()
    assert found and np.hypot(*(found[0].enu_m[:2] - victim)) < 0.3
    base = grid(FusionParams(evidence="anchor_rate"))
    b_img, _ = base.evidence()
    v = np.floor((victim - g.lo_m) / step).astype(int)
    assert img[v[0], v[1]] > b_img[v[0], v[1]]         # the victim's evidence is the stronger
