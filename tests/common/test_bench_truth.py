"""The benchmarks' ground truth: which victims a link can reveal, and the observable-victim
figures built on it (bench/victims.py, bench/sites.py)."""

import numpy as np

from bench.sites import victims_summary
from bench.victims import link_truth, shadowing_bodies
from common.propagation.scene import Body, Scene


def test_only_the_body_on_the_link_is_counted_as_revealed():
    anchor, robot = np.array([0.0, 0.0, 1.0]), np.array([6.0, 0.0, 1.0])
    on = Body(id="on", position=(3.0, 0.0), posture="standing")
    off = Body(id="off", position=(3.0, 2.0), posture="standing")
    scene = Scene(bodies=(on, off))
    assert link_truth(anchor, robot, scene) == "body"
    assert shadowing_bodies(anchor, robot, scene) == ["on"]
    # a link high over a lying body does not reveal it
    lying = Scene(bodies=(Body(id="low", position=(3.0, 0.0), posture="lying"),))
    assert shadowing_bodies(anchor + [0, 0, 1.0], robot + [0, 0, 1.0], lying) == []


def test_observable_victims_are_those_with_enough_revealing_links():
    runs = [{"victim_errors_m": [0.1, float("inf"), 0.4], "victim_postures": ["standing", "lying", "sitting"],
             "victim_links": [30, 0, 8], "false_victims": 1},
            {"victim_errors_m": [float("inf")], "victim_postures": ["standing"], "victim_links": [7],
             "false_victims": 0}]
    s = victims_summary(runs)
    assert s["pooled"]["victims"] == 4 and s["pooled"]["found_within_0_5_m"] == 0.5
    ob = s["observable"]
    assert ob["min_links"] == 8 and ob["victims"] == 2 and ob["fraction_of_victims"] == 0.5
    assert ob["found_within_0_3_m"] == 0.5 and ob["found_within_0_5_m"] == 1.0
    assert s["observable_lying"]["victims"] == 0 and s["observable_standing"]["fraction_of_victims"] == 0.5


def test_a_report_off_every_victim_is_named_by_what_is_near_it():
    from types import SimpleNamespace
    from bench.sites import off_report_cause
    from common.propagation.scene import Slab
    scene = Scene(bodies=(Body(id="V1", position=(2.0, 2.0), posture="sitting"),),
                  slabs=(Slab(kind="rubble", material="concrete", p0=(6.0, 1.0), p1=(6.0, 3.0), thickness=0.15),
                         Slab(material="brick", p0=(0.0, 8.0), p1=(9.0, 8.0), thickness=0.2)))
    sc = SimpleNamespace(scene=scene)
    anchors = np.array([[12.0, 12.0, 0.5], [12.0, 12.0, 0.5], [-1.0, 4.0, 1.5]])
    cases = {(2.7, 2.0): "beside_victim", (6.4, 2.5): "rubble", (11.5, 11.6): "anchor", (4.0, 7.6): "wall",
             (9.5, 4.0): "open"}
    for q, want in cases.items():
        assert off_report_cause(sc, np.array(q), anchors) == want, q
