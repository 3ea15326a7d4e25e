"""Generated sites: valid, reproducible from a seed, and true to their own rules."""

import numpy as np
import pytest

from common.edge.scenario import load_scenario, parse_scenario
from common.edge.site_generator import generate_site
from common.propagation.scene import Scene, paths_crossings

SEEDS = [1, 2, 3, 4, 5, 6, 7, 8]


@pytest.fixture(scope="module")
def sites():
    return {s: generate_site(s) for s in SEEDS}


def test_a_seed_gives_the_same_site(sites):
    assert generate_site(3).toml == sites[3].toml
    assert generate_site(4).toml != sites[3].toml


def test_the_text_is_a_valid_scenario_with_a_header(sites):
    for s, g in sites.items():
        assert g.toml.startswith(f"# Generated site {s}")
        sc = parse_scenario(g.toml)
        assert sc == g.scenario
        assert 4 <= len(sc.anchors) <= 8 and 1 <= len(sc.scene.bodies) <= 4 and 1 <= len(sc.robots) <= 3
        assert max(sc.room.size_m[:2]) <= 40


def _building(sc):
    walls = [s for s in sc.scene.slabs if s.height >= 2.5]
    xy = np.array([p for s in walls for p in (s.p0, s.p1)])
    return xy.min(axis=0), xy.max(axis=0)


def test_anchors_outside_the_walls_when_asked():
    for s in (11, 12, 13):
        g = generate_site(s, anchors_outside=True)
        lo, hi = _building(g.scenario)
        for a in g.scenario.anchors:
            e = g.scenario.anchor_enu(a)
            inside = np.all(e[:2] > lo) and np.all(e[:2] < hi)
            assert not inside, (s, a.id, e, lo, hi)
            assert 0.2 - 1e-6 <= e[2] <= 2.0 + 1e-6
        g = generate_site(s, anchors_outside=False)
        size = np.asarray(g.scenario.room.size_m)
        for a in g.scenario.anchors:
            e = g.scenario.anchor_enu(a)
            assert np.all(e >= -1e-6) and np.all(e <= size + 1e-6)


def test_victims_lie_on_the_floor_inside_the_building_and_off_the_paths(sites):
    for g in sites.values():
        sc = g.scenario
        lo, hi = (np.zeros(2), np.asarray(sc.room.size_m[:2])) if not g.labels["anchors_outside"] else _building(sc)
        for b in sc.scene.bodies:
            assert np.all(np.asarray(b.position) > lo) and np.all(np.asarray(b.position) < hi)
            for r in sc.robots:
                pts = np.asarray(r.path)
                d = np.min(np.linalg.norm(pts - np.asarray(b.position), axis=1))
                assert d > 0.3


def test_robot_paths_cross_no_wall_or_door(sites):
    # the robots drive through free doorways only: no leg of a path meets a slab
    for g in sites.values():
        sc = g.scenario
        walls = Scene(slabs=sc.scene.slabs)
        for r in sc.robots:
            pts = np.asarray(r.path + (r.path[0],), float)
            legs = np.c_[pts, np.full(len(pts), r.height_m)]
            hits = paths_crossings([legs], walls)[0]
            assert hits == [], (g.seed, r.id, [h[0].kind for h in hits])


def test_every_generated_site_has_a_workable_link_budget_or_says_so(sites):
    for g in sites.values():
        worst = min(b.fixable_fraction for b in g.scenario.budget().values())
        assert g.labels["workable"] == (worst >= 0.95)
        if not g.labels["workable"]:
            assert "NOT WORKABLE" in g.toml


def test_the_built_in_building_loads_by_name():
    sc = load_scenario("building")
    assert sc.site_id == "building" and len(sc.anchors) >= 5
    assert sc.radio.symbol_period_s > 60e-9            # a larger site: a longer period, derived


def _floor_near_path(sc, outside, robot, reach_m):
    """Share of the building's floor (a 0.25 m grid, 0.6 m in from its outline) within
    ``reach_m`` of the robot's path."""
    lo, hi = _building(sc) if outside else (np.zeros(2), np.asarray(sc.room.size_m[:2]))
    xs, ys = np.arange(lo[0] + 0.6, hi[0] - 0.6, 0.25), np.arange(lo[1] + 0.6, hi[1] - 0.6, 0.25)
    grid = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    pts = np.asarray(robot.path + (robot.path[0],), float)
    d = np.full(len(grid), np.inf)
    for a, b in zip(pts[:-1], pts[1:]):
        ab = b - a
        t = np.clip((grid - a) @ ab / max(ab @ ab, 1e-12), 0, 1)
        d = np.minimum(d, np.linalg.norm(grid - (a + t[:, None] * ab), axis=1))
    return float(np.mean(d <= reach_m))


def test_sweeping_robots_cover_every_room_and_keep_the_site_and_its_rules():
    from common.edge.site_generator import SWEEP_LANE_M
    covered = {"tour": [], "sweep": []}
    for s in (1, 2, 3, 4, 6):
        tour, sweep = generate_site(s), generate_site(s, search="sweep")
        assert "sweeping every room" in sweep.toml.splitlines()[2]
        sc = sweep.scenario
        if "(draw 0)" in tour.toml.splitlines()[0] and "(draw 0)" in sweep.toml.splitlines()[0]:
            assert sc.scene == tour.scenario.scene               # same building, rubble and victims
        walls = Scene(slabs=sc.scene.slabs)
        for r in sc.robots:
            pts = np.asarray(r.path + (r.path[0],), float)
            assert paths_crossings([np.c_[pts, np.full(len(pts), r.height_m)]], walls)[0] == []
            for b in sc.scene.bodies:
                assert np.min(np.linalg.norm(pts - np.asarray(b.position), axis=1)) > 0.3
            covered["sweep"].append(_floor_near_path(sc, sweep.labels["anchors_outside"], r, SWEEP_LANE_M))
        covered["tour"] += [_floor_near_path(tour.scenario, tour.labels["anchors_outside"], r, SWEEP_LANE_M)
                            for r in tour.scenario.robots]
    # rubble and the clearance kept round the victims leave some floor unswept
    assert min(covered["sweep"]) >= 0.6 and np.mean(covered["sweep"]) >= 0.85, covered
    assert np.mean(covered["sweep"]) > np.mean(covered["tour"]) + 0.15, covered
    with pytest.raises(ValueError, match="search must be one of"):
        generate_site(1, search="spiral")


def _box_corners(body):
    c, along, across, _ = body.box()
    return np.array([c[:2] + sa * along + sc * across for sa in (-1, 1) for sc in (-1, 1)])


def _distance_to_wall_line(p, slab):
    a, b = np.asarray(slab.p0, float), np.asarray(slab.p1, float)
    t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    return float(np.hypot(*(p - a - t * (b - a))))


def test_victims_against_a_wall_touch_its_face_and_no_wall_passes_through_them():
    seen = 0
    for seed in range(1000, 1012):
        g = generate_site(seed)
        sc = g.scenario
        plan = [s for s in sc.scene.slabs if s.kind != "rubble"]
        for b, lab in zip(sc.scene.bodies, g.labels["victims"]):
            if lab["where"] != "against":
                continue
            seen += 1
            p = np.asarray(b.position, float)
            corners = _box_corners(b)
            # the face of some wall or door within 3-15 cm of the body's box
            gaps = [min(_distance_to_wall_line(q, s) for q in corners) - s.thickness / 2 for s in plan]
            assert 0.02 <= min(gaps) <= 0.16, (seed, b.id, min(gaps))
            # no wall, door or rubble slab passes through the body's box (its outline and centre)
            ring = np.vstack([corners[[0, 1, 3, 2, 0]], p])
            for s in sc.scene.slabs:
                assert min(_distance_to_wall_line(q, s) for q in ring) > s.thickness / 2 - 1e-9, (seed, b.id, s.kind)
            hits = paths_crossings([np.c_[corners[[0, 1, 3, 2, 0]], np.full(5, 0.1)]], Scene(slabs=sc.scene.slabs))[0]
            assert hits == [], (seed, b.id, [h[0].kind for h in hits])
    assert seen >= 3          # seeds 1000-1011 hold some (the share is AGAINST_SHARE of "behind")
