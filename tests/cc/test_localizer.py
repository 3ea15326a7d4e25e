"""The command center's localization worker: a real child process on a real SQLite file."""

import numpy as np

from command_center.localizer import Localizer
from command_center.store import Store
from common.edge.codec import decode_map, encode, encode_map
from common.edge.messages import Detection
from tests.common.test_fusion import ANCHORS, lawnmower, seg_dist_to_column

TRUTH = np.array([2.5, 3.0])


def fill(store: Store, seed: int = 3) -> int:
    rng = np.random.default_rng(seed)
    n = 0
    for epoch, p in enumerate(lawnmower(0.5)):
        robot = np.array([*p, 0.1])
        for k, a in enumerate(ANCHORS):
            hit = seg_dist_to_column(a, robot, TRUTH) < 0.22
            conf = 0.97 if hit else 0.03
            if rng.random() < 0.02:
                conf = 1 - conf
            d = Detection(robot_id="R1", t=float(epoch), epoch=epoch, anchor_id=f"A{k + 1}",
                          anchor_enu_m=tuple(a), robot_enu_m=tuple(robot), robot_cov_m2=tuple(map(tuple, np.eye(3) * 1e-6)),
                          excess_att_db=20.0 if hit else 0.0, phase_nl_rad=0.5,
                          excess_delay_m=0.3 if hit else (None if k == 3 else 0.0),    # None: not observed
                          confidence=conf, human=conf > 0.5)
            n += store.add_detection("R1", epoch, f"A{k + 1}", float(epoch), encode(d))
    return n


def test_worker_localizes_from_the_database_and_exits_with_its_parent(tmp_path):
    db = tmp_path / "cc.sqlite"
    store = Store(db)
    n = fill(store)
    store.add_detection("R1", 10_000, "A1", 0.0, b"\xc1 not msgpack")     # a damaged row is skipped
    loc = Localizer(db, (0, 0), (6, 6))
    try:
        assert loc.request()
        vs = loc.poll(timeout=120)
        assert vs is not None and loc.n_links == n
        assert len(vs) == 1
        assert np.hypot(*(np.array(vs[0]["enu_m"][:2]) - TRUTH)) < 0.3
        assert vs[0]["detections"] >= 3 and vs[0]["sigma_m"] > 0
        # incremental: a second pass reads only new rows, and sees the same victim
        assert loc.request()
        again = loc.poll(timeout=120)
        assert again is not None and loc.n_links == n and len(again) == 1
    finally:
        # the parent's end of the pipe closing (as when the parent is SIGKILLed) ends the worker
        loc._conn.close()
        loc.proc.join(timeout=10)
        alive = loc.proc.is_alive()
        if alive:
            loc.proc.kill()
    assert not alive


def test_victims_snapshot_survives_a_reopen(tmp_path):
    db = tmp_path / "cc.sqlite"
    s = Store(db)
    assert s.victims() is None
    data = {"victims": [{"id": 1, "enu_m": [1.0, 2.0, 0.0], "sigma_m": 0.1}]}
    s.put_victims(encode_map(data), 123.0, 40)
    s.close()
    assert decode_map(Store(db).victims()) == data
