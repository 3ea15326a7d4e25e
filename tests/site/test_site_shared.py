"""End-to-end on one shared running site: the tests that only observe it.

They share one site (``shared_site``, module scope), torn down when this module
ends so that it never runs beside another test's site.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import msgpack

from common.edge import keys
from common.edge.messages import SCHEMA_VERSION

from .conftest import ROOT, SC, SITE, query, wait_for

ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def test_the_robot_fixes_with_every_scenario_anchor(shared_site):
    last = shared_site.watch.since(shared_site.watch.count() - 1)[0]
    assert set(last.anchors) == {a.id for a in SC.anchors}


def test_garbage_on_every_key_is_logged_and_the_nodes_carry_on(shared_site):
    site = shared_site
    junk = [b"", b"\xff\xfe", msgpack.packb([1, 2, 3]), msgpack.packb({"v": 99}),
            msgpack.packb({"v": SCHEMA_VERSION, "anchor_id": "A1", "seq": -5, "epoch": 1, "t_tx_ns": 1})]
    for key in (keys.tx(SITE, "A1"), keys.announce(SITE, "A2"), keys.fix(SITE, "R1"), keys.detection(SITE, "R1"),
                keys.control(SITE, "A3"), keys.tx(SITE, "ZZ"), keys.announce(SITE, "ZZ"), keys.status(SITE, "R1"),
                f"uwb/{SITE}/alive/robot"):
        for j in junk:
            site.client.put(key, j)
    n = site.watch.count()
    assert wait_for(lambda: site.watch.count() >= n + 10, 10)
    assert all(p.poll() is None for p in site.procs.items.values())
    assert "dropped message on uwb/demo/anchor/A1/tx" in site.procs.log("robot")
    assert "dropped message on" in site.procs.log("cc")


def test_an_anchor_id_already_on_the_site_is_refused(shared_site):
    a1 = SC.anchors[0]
    dup = subprocess.run([sys.executable, "-m", "anchors", "--id", a1.id, "--lat", repr(a1.lat_deg),
                          "--lon", repr(a1.lon_deg), "--alt", repr(a1.alt_m), "--pulse", "5",
                          "--connect", shared_site.router],
                         cwd=str(ROOT), env=ENV, capture_output=True, text=True, timeout=30)
    assert dup.returncode == 3 and "already on site" in dup.stderr


def test_the_query_command_prints_json_or_a_table(shared_site):
    q = subprocess.run([sys.executable, "-m", "command_center", "query", "robots", "--json", "--connect",
                        shared_site.router], capture_output=True, text=True, timeout=30, cwd=str(ROOT), env=ENV)
    assert q.returncode == 0, q.stderr
    assert json.loads(q.stdout)["robots"][0]["robot_id"] == "R1"
    q = subprocess.run([sys.executable, "-m", "command_center", "query", "victims", "--connect",
                        shared_site.router], capture_output=True, text=True, timeout=30, cwd=str(ROOT), env=ENV)
    assert q.returncode == 0 and "sigma m" in q.stdout and "detections" in q.stdout and "(UTC)" in q.stdout
    q = subprocess.run([sys.executable, "-m", "command_center", "query", "robots", "--connect",
                        shared_site.router], capture_output=True, text=True, timeout=30, cwd=str(ROOT), env=ENV)
    assert q.returncode == 0 and "last fix (UTC)" in q.stdout and " s ago)" in q.stdout, q.stdout


def test_the_robot_reports_its_real_time_status_to_the_command_center(shared_site):
    def status():
        rep = query(shared_site.client, "robots")
        row = rep["robots"][0] if rep and rep["robots"] else {}
        return row if row.get("busy") is not None else None
    row = wait_for(status, 10)            # the robot reports every 2 s here
    assert row, shared_site.procs.log("robot")
    assert 0 < row["busy"] <= 1 and 0 <= row["lost_fraction"] <= 1 and row["epoch_ms_p95"] > 0
    assert isinstance(row["overloaded"], bool) and row["overloaded"] == (row["lost_fraction"] > 0.01)
    assert "real-time margin over" in shared_site.procs.log("robot")
    q = subprocess.run([sys.executable, "-m", "command_center", "query", "robots", "--connect",
                        shared_site.router], capture_output=True, text=True, timeout=30, cwd=str(ROOT), env=ENV)
    assert q.returncode == 0 and "real time" in q.stdout and "busy" in q.stdout, q.stdout
