"""End-to-end: anchors, robot and command center as real processes on a loopback router."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import msgpack

from common.edge import keys
from common.edge.codec import DecodeError, decode, decode_map
from common.edge.messages import Fix
from common.edge.scenario import default_scenario

from .conftest import ROOT, free_port, wait_for

SITE = "demo"
SC = default_scenario()


def anchor_args(a, ep, extra=()):
    return ["-m", "anchors", "--id", a.id, "--lat", repr(a.lat_deg), "--lon", repr(a.lon_deg),
            "--alt", repr(a.alt_m), "--pulse", str(a.pulse), "--connect", ep, *extra]


class FixWatch:
    """Collects fixes published on the bus."""

    def __init__(self, session):
        self.fixes: list[Fix] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.fix(SITE), self._on)

    def _on(self, sample):
        try:
            f = decode(sample.payload.to_bytes(), Fix)
        except DecodeError:
            return                      # the garbage this test puts on the fix key
        with self.lock:
            self.fixes.append(f)

    def since(self, n: int) -> list[Fix]:
        with self.lock:
            return list(self.fixes[n:])

    def count(self) -> int:
        with self.lock:
            return len(self.fixes)


def start_site(procs, ep, db):
    procs.start("cc", ["-m", "command_center", "--db", str(db), "--connect", ep])
    for a in SC.anchors:
        procs.start(f"anchor-{a.id}", anchor_args(a, ep))
    procs.start("robot", ["-m", "robot", "--connect", ep])


def query(client, what):
    reps = [r for r in client.get(keys.cc(SITE, what), timeout=2.0) if r.ok is not None]
    return decode_map(reps[0].ok.payload.to_bytes()) if reps else None


def test_membership_garbage_and_command_center_restart(router, client, procs, tmp_path):
    db = tmp_path / "cc.sqlite"
    watch = FixWatch(client)
    start_site(procs, router, db)
    assert wait_for(lambda: watch.count() >= 10, 30), procs.log("robot")
    assert set(watch.since(watch.count() - 1)[0].anchors) == {"A1", "A2", "A3", "A4"}

    # garbage on every key the nodes listen to: they log it and carry on
    junk = [b"", b"\xff\xfe", msgpack.packb([1, 2, 3]), msgpack.packb({"v": 99}),
            msgpack.packb({"v": 1, "anchor_id": "A1", "seq": -5, "epoch": 1, "t_tx_ns": 1})]
    for key in (keys.tx(SITE, "A1"), keys.announce(SITE, "A2"), keys.fix(SITE, "R1"), keys.detection(SITE, "R1"),
                keys.control(SITE, "A3"), keys.tx(SITE, "ZZ"), keys.announce(SITE, "ZZ")):
        for j in junk:
            client.put(key, j)
    n = watch.count()
    assert wait_for(lambda: watch.count() >= n + 10, 10)
    assert all(p.poll() is None for p in procs.items.values())
    assert "dropped message on uwb/demo/anchor/A1/tx" in procs.log("robot")
    assert "dropped message on" in procs.log("cc")

    # an anchor added at run time (the launcher's add-anchor) is used by the robot
    a5 = ["-m", "anchors", "--id", "A5", "--lat", "48.398053058", "--lon", "-4.502959487", "--alt", "52.9",
          "--pulse", "4", "--connect", router]
    procs.start("anchor-A5", [str(ROOT / "deploy/run_site.py"), "add-anchor", *a5[2:]])
    assert wait_for(lambda: any("A5" in f.anchors for f in watch.since(n)), 15), procs.log("anchor-A5")
    # the same id again is refused with a clear error
    dup = subprocess.run([sys.executable, *a5], cwd=str(ROOT), env=dict(os.environ, PYTHONPATH=str(ROOT)),
                         capture_output=True, text=True, timeout=30)
    assert dup.returncode == 3 and "already on site" in dup.stderr

    # SIGKILL an anchor: it is dropped within 2 s and fixes continue without it
    os.kill(procs.items["anchor-A2"].pid, signal.SIGKILL)
    n = watch.count()
    late = wait_for(lambda: [f for f in watch.since(n) if "A2" not in f.anchors], 5)
    assert late
    m = watch.count()
    assert wait_for(lambda: len([f for f in watch.since(m) if "A2" not in f.anchors]) >= 10, 5)

    # SIGSTOP an anchor: the 1 s lease notices the hung node and fixes go on without it
    hung = procs.items["anchor-A3"]
    os.kill(hung.pid, signal.SIGSTOP)
    try:
        n = watch.count()
        assert wait_for(lambda: len([f for f in watch.since(n) if "A3" not in f.anchors]) >= 5, 6)
    finally:
        os.kill(hung.pid, signal.SIGCONT)

    # remove-anchor stops it; the robot stops using it
    rm = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "remove-anchor", "--id", "A5",
                         "--connect", router], capture_output=True, text=True, timeout=30)
    assert rm.returncode == 0 and "removed" in rm.stdout, rm.stderr
    assert procs.items["anchor-A5"].wait(10) == 0
    n = watch.count()
    assert wait_for(lambda: len([f for f in watch.since(n) if "A5" not in f.anchors]) >= 5, 5)

    # kill -9 the command center, restart it: nothing stored is lost, victims come back at once
    before = wait_for(lambda: query(client, "robots"), 5)
    assert before and before["robots"][0]["fixes"] > 0
    victims_before = query(client, "victims")
    cc_children = _children(procs.items["cc"].pid)
    assert cc_children, "the command center runs its localization in a child process"
    os.kill(procs.items["cc"].pid, signal.SIGKILL)
    procs.items["cc"].wait()
    # its localization worker does not outlive it
    assert wait_for(lambda: not any(Path(f"/proc/{c}").exists() for c in cc_children), 15)
    with sqlite3.connect(db) as con:
        stored = con.execute("SELECT COUNT(*) FROM fixes").fetchone()[0]
        stored_det = con.execute("SELECT COUNT(*) FROM detections").fetchone()[0]
    assert stored > 0 and stored_det > 0
    epoch_down = watch.since(watch.count() - 1)[0].epoch
    procs.start("cc2", ["-m", "command_center", "--db", str(db), "--connect", router])
    after = wait_for(lambda: query(client, "robots"), 10)
    assert after["robots"][0]["fixes"] >= stored
    victims_after = query(client, "victims")
    assert victims_after is not None and (victims_after["victims"] or not victims_before["victims"])
    # a localization worker that dies is replaced, and the command center goes on
    workers = wait_for(lambda: _children(procs.items["cc2"].pid), 10)
    for w in workers:
        os.kill(w, signal.SIGKILL)
    assert wait_for(lambda: set(_children(procs.items["cc2"].pid)) - set(workers), 15)
    assert procs.items["cc2"].poll() is None and query(client, "robots") is not None
    # what the robot published while the command center was down is fetched from its history
    assert wait_for(lambda: len(sqlite3.connect(db).execute(
        "SELECT epoch FROM fixes WHERE epoch = ?", (epoch_down,)).fetchall()) == 1, 10)
    anchors = query(client, "anchors")["anchors"]
    assert {a["anchor_id"] for a in anchors} >= {"A1", "A2", "A3", "A4", "A5"}
    assert not [a for a in anchors if a["anchor_id"] == "A2"][0]["alive"]

    # the query command prints JSON, or a table
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    q = subprocess.run([sys.executable, "-m", "command_center", "query", "robots", "--json", "--connect", router],
                       capture_output=True, text=True, timeout=30, cwd=str(ROOT), env=env)
    assert q.returncode == 0, q.stderr
    assert json.loads(q.stdout)["robots"][0]["robot_id"] == "R1"
    q = subprocess.run([sys.executable, "-m", "command_center", "query", "victims", "--connect", router],
                       capture_output=True, text=True, timeout=30, cwd=str(ROOT), env=env)
    assert q.returncode == 0 and "sigma m" in q.stdout


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def test_bad_scenario_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(open(ROOT / "common/data/default_site.toml").read().replace("lat_deg = 48.398000899",
                                                                              "lat_deg = 123.0", 1))
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), str(bad), "--duration", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "anchors.0.lat_deg" in r.stderr and "less than or equal to 90" in r.stderr
    bad.write_text(open(ROOT / "common/data/default_site.toml").read().replace(
        'estimator = "dt_leading_edge"', 'estimator = "nope"'))
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "radio.estimator" in r.stderr and "unknown ToA estimator" in r.stderr
    bad.write_text("site_id = [")
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not valid TOML" in r.stderr


def test_bad_detector_model_is_a_clear_error(tmp_path):
    bad = tmp_path / "model.json"
    bad.write_text('{"features": ["excess_att_db"], "offset": 0, "classes": []}')
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "--detector-model", str(bad),
                        "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and str(bad) in r.stderr and "features" in r.stderr
    r = subprocess.run([sys.executable, "-m", "robot", "--detector-model", str(tmp_path / "none.json")],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "cannot read detector model" in r.stderr


def test_default_site_finds_both_victims(tmp_path):
    # the robots score with a detector model loaded from a file (the shipped one, written
    # out): the --detector-model path from the launcher to every robot is the one used
    from common.edge.detector_file import default_detector, save_detector
    save_detector(default_detector(), tmp_path / "model.json")
    port = free_port()
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "--duration", "80",
                        "--listen", f"tcp/127.0.0.1:{port}", "--db", str(tmp_path / "cc.sqlite"),
                        "--logdir", str(tmp_path / "logs"), "--detector-model", str(tmp_path / "model.json")],
                       capture_output=True, text=True, timeout=200, cwd=str(tmp_path))
    assert r.returncode == 0, r.stderr
    final = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith('{"final"')][-1])["final"]
    assert "fixes/s" in r.stdout
    for spec in SC.robots:
        assert f"detector model {tmp_path / 'model.json'}" in (tmp_path / "logs" / f"robot-{spec.id}.log").read_text()
    # no node outlived the launcher
    ps = subprocess.run(["pgrep", "-f", f"tcp/127.0.0.1:{port}"], capture_output=True, text=True)
    assert ps.stdout.strip() == ""
    # the victims themselves: the target, both within 0.3 m and no false victim
    # (offline, docs/detection.md: met in all 18 seeds tried, after one and after
    # two loops, at most 0.17 m off)
    truth = [b.position for b in SC.scene.bodies]
    vic = final["victims"]
    errs = [min(((v["enu_m"][0] - t[0]) ** 2 + (v["enu_m"][1] - t[1]) ** 2) ** 0.5 for v in vic)
            if vic else float("inf") for t in truth]
    assert len(vic) == 2 and max(errs) < 0.3, (vic, errs)


def test_the_bench_scenarios_are_the_default_site_changed_as_they_say():
    import numpy as np
    from common.edge.scenario import load_scenario
    conc = load_scenario(ROOT / "bench/scenarios/concrete_partition.toml")
    assert [(s.material, s.thickness) for s in conc.scene.slabs] == [("wood", 0.045), ("concrete", 0.08)]
    assert conc.scene.bodies == SC.scene.bodies and conc.anchors == SC.anchors and conc.robots == SC.robots
    five = load_scenario(ROOT / "bench/scenarios/five_anchors.toml")
    assert five.anchors[:4] == SC.anchors and five.scene == SC.scene and five.robots == SC.robots
    assert np.allclose(five.anchor_enu(five.anchors[4]), [3.0, 5.9, 2.9], atol=0.01)   # 1 cm
    assert five.anchors[4].pulse not in {a.pulse for a in SC.anchors}
