"""Faulty and hostile anchors and records on a running site (real processes, a real router)."""

from __future__ import annotations

import time

import numpy as np

import sqlite3
from pathlib import Path

from common.edge import keys
from common.edge.codec import encode
from common.edge.geodesy import enu_to_wgs84
from common.edge.messages import Announce, Detection, Fix
from common.edge.node_util import gps_now_ns
from common.edge.pulse_library import load_pulse_set
from robot.journal import Journal
from tests.site.conftest import SC, SITE, anchor_args, query, wait_for


def _forged_announce(a, offset_m):
    enu = SC.anchor_enu(a) + np.asarray(offset_m, float)
    lat, lon, alt = enu_to_wgs84(enu, SC.origin_())
    ps = load_pulse_set(4)
    return encode(Announce(site=SITE, anchor_id=a.id, lat_deg=lat, lon_deg=lon, alt_m=alt,
                           enu_m=tuple(float(x) for x in enu), pulse_index=a.pulse, pulse_order=ps.basis.order,
                           pulse_knot_s=ps.basis.knot_s,
                           pulse_coefficients=tuple(float(x) for x in ps.coefficients[a.pulse]),
                           code_seed=1000 + a.pulse, period_s=0.1, tx_energy_j=float(ps.energy_v2s()[a.pulse])))


def test_a_forged_announcement_is_refused_said_once_and_the_anchor_returns(site):
    a = SC.anchors[1]
    forged = _forged_announce(a, (3.0, 0.0, 0.0))
    for _ in range(6):                      # a forgery every 0.5 s for 3 s
        site.client.put(keys.announce(SITE, a.id), forged)
        time.sleep(0.5)
    got = wait_for(lambda: [w for w in (query(site.client, "warnings") or {}).get("warnings", [])
                            if w["anchor_id"] == a.id and w["kind"] == "moved"], 5)
    assert got and got[0]["excluded"] and got[0]["robot_id"] == SC.robots[0].id
    assert "3.00 m" in got[0]["detail"]
    # said once in the robot's log, however many forgeries came
    assert site.procs.log("robot").count(f"anchor {a.id} left out of the fixes") == 1
    # the fixes go on without it, the command center kept the true position
    assert site.watch.wait_without(a.id, 10, 10)
    anchors = {x["anchor_id"]: x for x in query(site.client, "anchors")["anchors"]}
    assert np.allclose(anchors[a.id]["enu_m"], SC.anchor_enu(a), atol=1e-6)
    assert "moved" in anchors[a.id]["warning"]
    assert "refused: it moves live anchor" in site.procs.log("cc")
    # 10 s after the last forgery it is used again, at its true position
    n = site.watch.count()
    assert wait_for(lambda: any(a.id in f.anchors for f in site.watch.since(n)), 20), site.procs.log("robot")
    assert "back in use" in site.procs.log("robot")


def test_an_anchor_announced_50_m_low_is_named_and_left_out_at_once(site):
    a = SC.anchors[2]
    site.procs.items[f"anchor-{a.id}"].terminate()
    assert wait_for(lambda: "anchor %s left" % a.id in site.procs.log("robot"), 10)
    site.procs.start("bad", anchor_args(a, site.router, ["--emulate-announce-offset", "0", "0", "-50"]))
    assert wait_for(lambda: "below the site's floor" in site.procs.log("robot"), 15), site.procs.log("robot")
    n = site.watch.count()
    assert wait_for(lambda: len(site.watch.since(n)) >= 10, 10)
    fixes = site.watch.since(n)
    assert all(a.id not in f.anchors for f in fixes)
    assert all(f.held_out == (a.id,) and f.held_out_why == ("outside_volume",) for f in fixes[1:])


def test_records_the_command_center_cannot_believe_are_refused(site):
    """A fix from the future, one from a robot that is not on the site, detections of an
    unknown robot: refused with a reason, and the real records keep coming."""
    rid = SC.robots[0].id
    now = gps_now_ns()
    base = dict(t=now / 1e9, enu_m=(1.0, 1.0, 0.3), lat_deg=48.0, lon_deg=-4.0, alt_m=50.0,
                cov_m2=((1e-4, 0, 0), (0, 1e-4, 0), (0, 0, 1e-4)), bias_m=0.0, anchors=("A1", "A2", "A3"),
                residuals_m=(0.0, 0.0, 0.0), estimator="x", solver="x")
    future = 10**9 * 3600 + now
    site.client.put(keys.fix(SITE, rid), encode(Fix(robot_id=rid, epoch=future // 10**8, t_tx_ns=future, **base)))
    site.client.put(keys.fix(SITE, "R9"), encode(Fix(robot_id="R9", epoch=now // 10**8, t_tx_ns=now, **base)))
    for k in range(50):
        site.client.put(keys.detection(SITE, "R9"), encode(Detection(
            robot_id="R9", t=now / 1e9, epoch=now // 10**8 + k, anchor_id="A1", anchor_enu_m=(0.1, 0.1, 2.9),
            robot_enu_m=(3.0, 3.0, 0.3), robot_cov_m2=base["cov_m2"], excess_att_db=20.0, phase_nl_rad=1.0,
            excess_delay_m=0.5, confidence=1.0, human=True)))
    assert wait_for(lambda: "in the future" in site.procs.log("cc") and "R9" in site.procs.log("cc"), 10)
    log = site.procs.log("cc")
    assert "robot 'R9' is not a live member of the site" in log
    robots = {r["robot_id"] for r in query(site.client, "robots")["robots"]}
    assert robots == {rid}
    # the fetch-back start is not moved by the record from the future, and real fixes are stored
    with sqlite3.connect(site.db) as con:
        assert con.execute("SELECT COUNT(*) FROM fixes WHERE t_tx_ns > ?", (now + 10**10,)).fetchone()[0] == 0
        assert con.execute("SELECT COUNT(*) FROM detections WHERE robot_id = 'R9'").fetchone()[0] == 0
        n0 = con.execute("SELECT COUNT(*) FROM fixes").fetchone()[0]
    assert wait_for(lambda: sqlite3.connect(site.db).execute("SELECT COUNT(*) FROM fixes").fetchone()[0] > n0 + 5, 10)


def test_records_survive_the_robots_own_kill_and_reach_the_database_once(site):
    """The command center is down; the robot publishes, is SIGKILLed and restarted; the
    command center comes back: every record of the robot's journal is in the database,
    once, and the fix and detections of each epoch went in together."""
    import os
    import signal
    cc = site.procs.items["cc"]
    os.kill(cc.pid, signal.SIGKILL)
    cc.wait()
    n = site.watch.count()
    assert wait_for(lambda: site.watch.count() >= n + 20, 10)
    robot = site.procs.items["robot"]
    os.kill(robot.pid, signal.SIGKILL)
    robot.wait()
    site.procs.start("robot2", ["-m", "robot", "--connect", site.router])
    n = site.watch.count()
    assert wait_for(lambda: site.watch.count() >= n + 10, 30), site.procs.log("robot2")
    site.procs.start("cc2", ["-m", "command_center", "--db", str(site.db), "--connect", site.router])
    _assert_journal_stored(site, "cc2")


def _assert_journal_stored(site, cc_log: str) -> None:
    """Every fix and detection epoch of the robot's journal (but the newest five) reaches
    the database, each fix once."""
    jpath = Path(site.procs.logdir) / "data" / "journals" / f"{SC.site_id}-robot-{SC.robots[0].id}.journal.sqlite"

    def compare():
        j = Journal(jpath)
        try:
            rows = j.all()
        finally:
            j.close()
        last = max(e for e, _, _ in rows) - 5          # the newest epochs may still be in flight
        want_fix = {e for e, k, _ in rows if k == "fix" and e <= last}
        want_det = {e for e, k, _ in rows if k == "detection" and e <= last}
        with sqlite3.connect(site.db) as con:
            got_fix = [e for (e,) in con.execute("SELECT epoch FROM fixes WHERE epoch <= ?", (last,))]
            got_det = {e for (e,) in con.execute("SELECT DISTINCT epoch FROM detections WHERE epoch <= ?", (last,))}
        return want_fix, want_det, got_fix, got_det

    def complete():
        want_fix, want_det, got_fix, got_det = compare()
        return want_fix <= set(got_fix) and want_det <= got_det

    assert wait_for(complete, 30), site.procs.log(cc_log)
    want_fix, _, got_fix, _ = compare()
    assert len(got_fix) == len(set(got_fix))                  # stored once
    assert len(want_fix) > 30


def test_a_stopped_command_center_fetches_what_it_missed(site):
    """SIGSTOP the command center for 4 s (its session lapses and what was sent meanwhile
    is gone from the bus), SIGCONT: the first live fix points back at a fix it never got,
    and it fetches the gap from the robot's journal."""
    import os
    import signal
    n = site.watch.count()
    assert wait_for(lambda: site.watch.count() >= n + 10, 10)
    cc = site.procs.items["cc"]
    os.kill(cc.pid, signal.SIGSTOP)
    time.sleep(4)
    os.kill(cc.pid, signal.SIGCONT)
    n = site.watch.count()
    assert wait_for(lambda: site.watch.count() >= n + 20, 10)
    _assert_journal_stored(site, "cc")
