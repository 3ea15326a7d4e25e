"""A robot that cannot keep up with its site's rate: it stays in step, and says so.

The site runs at 100 Hz (a 10 ms period), beyond what an emulated epoch costs on any
machine this runs on (20-30 ms for the default room's four anchors): the robot must drop
and count what it cannot start in time, keep publishing fixes no older than a few
periods, and log the overload with its margin, not fall further and further behind.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from common.edge.scenario import parse_scenario
from robot.schedule import margins_in

from .conftest import ROOT, FixWatch, anchor_args, query, wait_for

TEXT = (ROOT / "common/data/default_site.toml").read_text().replace("rate_hz = 10.0", "rate_hz = 100.0")


def test_an_overloaded_robot_stays_in_step_counts_what_it_drops_and_warns(router, client, procs, tmp_path):
    """... and the command center knows: its robots reply says the robot is overloaded."""
    assert "rate_hz = 100.0" in TEXT
    sc = parse_scenario(TEXT)
    path = tmp_path / "fast.toml"
    path.write_text(TEXT)
    watch = FixWatch(client)
    procs.start("cc", ["-m", "command_center", "--scenario", str(path), "--db", str(tmp_path / "cc.sqlite"),
                       "--connect", router])
    for a in sc.anchors:
        procs.start(f"anchor-{a.id}", anchor_args(a, router, ["--scenario", str(path)]))
    procs.start("robot", ["-m", "robot", "--scenario", str(path), "--report-every", "2", "--connect", router])
    assert wait_for(lambda: watch.count() >= 10, 60), procs.log("robot")
    n = watch.count()

    def full_windows():                           # its 2 s windows (not the one cut by the end)
        return [m for m in margins_in(procs.log("robot")) if m.window_s > 1.5]
    w0 = len(full_windows())
    # watched until three more full windows have passed (about 6 s) and 20 fixes are in
    assert wait_for(lambda: len(full_windows()) >= w0 + 3 and watch.count() - n >= 20, 30, 0.2), \
        procs.log("robot")
    fixes = watch.since(n)
    # it keeps fixing, and what it publishes is recent: latency bounded, not growing
    assert len(fixes) >= 20, procs.log("robot")
    lat = np.array([f.t - f.t_tx_ns / 1e9 for f in fixes])
    assert np.median(lat) < 0.3 and np.median(lat[-len(lat) // 3:]) < 0.3, lat
    epochs = [f.epoch for f in fixes]
    assert epochs == sorted(epochs) and epochs[-1] - epochs[0] > len(fixes), epochs   # epochs were skipped
    log = procs.log("robot")
    # the last three full windows: all in the stretch watched
    windows = full_windows()[-3:]
    for m in windows:
        assert m.period_ms == 10.0 and 85 <= (m.processed + m.lost) / m.window_s <= 115, m   # 100 Hz
        assert m.lost > m.processed / 10 and m.overloaded and 0 < m.busy <= 1 and m.median_ms <= m.p95_ms <= m.max_ms
        assert m.median_ms > 10, m                # an epoch costs more than the 10 ms period
    assert "WARNING" in log and "this robot cannot keep up with its site" in log
    assert procs.items["robot"].poll() is None, log          # still running
    row = wait_for(lambda: (query(client, "robots") or {"robots": [{}]})["robots"][0].get("overloaded"), 5)
    assert row is True, query(client, "robots")
    rep = query(client, "robots")["robots"][0]
    assert rep["lost_fraction"] > 0.1 and rep["busy"] > 0.5 and rep["epoch_ms_p95"] > 10
    assert "robot R1 cannot keep up with the site" in procs.log("cc")


def test_a_bad_report_interval_is_a_clear_error():
    for value, message in (("0", "must be in (0, 3600], got 0"), ("nan", "must be finite"),
                           ("abc", "must be a number, got 'abc'")):
        r = subprocess.run([sys.executable, "-m", "robot", f"--report-every={value}", "--connect",
                            "tcp/127.0.0.1:1"], capture_output=True, text=True, timeout=60, cwd=str(ROOT))
        assert r.returncode == 2 and f"--report-every {message}" in r.stderr and "Traceback" not in r.stderr, r.stderr
