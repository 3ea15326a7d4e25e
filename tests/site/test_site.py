"""End-to-end: anchors, robot and command center as real processes on a loopback router.

Tests that kill, stop or change nodes get a site of their own (``site``); those
that only observe share one in ``test_site_shared.py``.
"""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest


from .conftest import ROOT, SC, free_port, query, wait_for

A5 = ["-m", "anchors", "--id", "A5", "--lat", "48.398053058", "--lon", "-4.502959487", "--alt", "52.9",
      "--pulse", "4"]
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def test_an_anchor_added_at_run_time_is_used_and_remove_anchor_stops_it(site):
    n = site.watch.count()
    site.procs.start("anchor-A5", [str(ROOT / "deploy/run_site.py"), "add-anchor", *A5[2:], "--connect", site.router])
    assert wait_for(lambda: any("A5" in f.anchors for f in site.watch.since(n)), 15), site.procs.log("anchor-A5")
    rm = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "remove-anchor", "--id", "A5",
                         "--connect", site.router], capture_output=True, text=True, timeout=30)
    assert rm.returncode == 0 and "removed" in rm.stdout, rm.stderr
    assert site.procs.items["anchor-A5"].wait(10) == 0
    assert site.watch.wait_without("A5", 5, 5)
    anchors = wait_for(lambda: query(site.client, "anchors"), 5)["anchors"]
    assert {a["anchor_id"] for a in anchors} >= {"A1", "A2", "A3", "A4", "A5"}
    assert wait_for(lambda: not [a for a in query(site.client, "anchors")["anchors"]
                                 if a["anchor_id"] == "A5"][0]["alive"], 5)


def test_a_killed_anchor_is_dropped_and_the_fixes_go_on(site):
    # with five anchors, one killed leaves four: the fix needs three at known height
    site.procs.start("anchor-A5", [*A5, "--connect", site.router])
    assert wait_for(lambda: any("A5" in f.anchors for f in site.watch.since(0)), 15)
    os.kill(site.procs.items["anchor-A2"].pid, signal.SIGKILL)
    assert site.watch.wait_without("A2", 1, 5)          # dropped within the lease
    assert site.watch.wait_without("A2", 10, 5)
    assert wait_for(lambda: not [a for a in query(site.client, "anchors")["anchors"]
                                 if a["anchor_id"] == "A2"][0]["alive"], 5)


def test_a_hung_anchor_is_dropped_by_its_lease(site):
    hung = site.procs.items["anchor-A3"]
    os.kill(hung.pid, signal.SIGSTOP)
    try:
        assert site.watch.wait_without("A3", 5, 6)
    finally:
        os.kill(hung.pid, signal.SIGCONT)
    # and once it runs again it is used again
    n = site.watch.count()
    assert wait_for(lambda: any("A3" in f.anchors for f in site.watch.since(n)), 10)


def test_a_killed_command_center_restarts_with_nothing_lost(site):
    before = wait_for(lambda: query(site.client, "robots"), 5)
    assert before and before["robots"][0]["fixes"] > 0
    victims_before = query(site.client, "victims")
    cc = site.procs.items["cc"]
    cc_children = _children(cc.pid)
    assert cc_children, "the command center runs its localization in a child process"
    os.kill(cc.pid, signal.SIGKILL)
    cc.wait()
    # its localization worker does not outlive it
    assert wait_for(lambda: not any(Path(f"/proc/{c}").exists() for c in cc_children), 15)
    with sqlite3.connect(site.db) as con:
        stored = con.execute("SELECT COUNT(*) FROM fixes").fetchone()[0]
        stored_det = con.execute("SELECT COUNT(*) FROM detections").fetchone()[0]
    assert stored > 0 and stored_det > 0
    epoch_down = site.watch.since(site.watch.count() - 1)[0].epoch
    site.procs.start("cc2", ["-m", "command_center", "--db", str(site.db), "--connect", site.router])
    after = wait_for(lambda: query(site.client, "robots"), 10)
    assert after["robots"][0]["fixes"] >= stored
    victims_after = query(site.client, "victims")
    assert victims_after is not None and (victims_after["victims"] or not victims_before["victims"])
    # what the robot published while the command center was down is fetched from its history
    assert wait_for(lambda: len(sqlite3.connect(site.db).execute(
        "SELECT epoch FROM fixes WHERE epoch = ?", (epoch_down,)).fetchall()) == 1, 10)


def test_a_dead_localization_worker_is_replaced(site):
    cc = site.procs.items["cc"]
    workers = wait_for(lambda: _children(cc.pid), 10)
    for w in workers:
        os.kill(w, signal.SIGKILL)
    assert wait_for(lambda: set(_children(cc.pid)) - set(workers), 15)
    assert cc.poll() is None and query(site.client, "robots") is not None
    assert "localization worker died" in site.procs.log("cc")


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


#: a fifth anchor over the middle of the default room
NEAR = ["--lat", "48.398027", "--lon", "-4.502960", "--alt", "52.9"]


def test_commands_with_no_site_running_say_so_in_one_line():
    nobody = f"tcp/127.0.0.1:{free_port()}"
    for cmd in (["-m", "command_center", "query", "victims", "--connect", nobody],
                [str(ROOT / "deploy/run_site.py"), "remove-anchor", "--id", "A5", "--connect", nobody],
                [str(ROOT / "deploy/run_site.py"), "add-anchor", "--id", "A5", *NEAR, "--pulse", "4",
                 "--connect", nobody]):
        r = subprocess.run([sys.executable, *cmd], capture_output=True, text=True, timeout=60, cwd=str(ROOT))
        assert r.returncode == 1, (cmd, r.stderr)
        assert "Traceback" not in r.stderr and "no Zenoh router answered" in r.stderr, r.stderr


def test_an_anchor_the_sites_symbol_period_cannot_hold_is_refused():
    # 250 m from the default room: its links would need a 900 ns symbol, the site runs 60 ns
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "add-anchor", "--id", "A5", "--lat",
                        "48.4", "--lon", "-4.5", "--alt", "52.9", "--pulse", "4",
                        "--connect", f"tcp/127.0.0.1:{free_port()}"],
                       capture_output=True, text=True, timeout=60, cwd=str(ROOT))
    assert r.returncode == 2, r.stderr
    assert "needs a symbol period of" in r.stderr and "the site runs 60 ns" in r.stderr, r.stderr


@pytest.mark.parametrize("value, message", [("--lat=200", "--lat must be in [-90, 90]"),
                                            ("--lon=-181", "--lon must be in [-180, 180]"),
                                            ("--gps-sigma=nan", "--gps-sigma must be finite"),
                                            ("--pulse=1.5", "--pulse must be an integer")])
def test_typed_values_are_checked_like_the_site_file(value, message):
    args = ["--id", "A5", *NEAR, "--pulse", "4"]
    key = value.split("=")[0]
    if key in args:
        i = args.index(key)
        del args[i:i + 2]
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "add-anchor", *args, value],
                       capture_output=True, text=True, timeout=60, cwd=str(ROOT))
    assert r.returncode == 2 and message in r.stderr, r.stderr


def test_help_shows_the_subcommands_and_defaults():
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "--help"], capture_output=True,
                       text=True, timeout=60, cwd=str(ROOT))
    assert r.returncode == 0 and "add-anchor" in r.stdout and "remove-anchor" in r.stdout
    assert "(default: tcp/127.0.0.1:7447)" in r.stdout
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "add-anchor", "--help"],
                       capture_output=True, text=True, timeout=60, cwd=str(ROOT))
    assert r.returncode == 0 and r.stdout.startswith("usage: run_site.py add-anchor") and "uwb-anchor" not in r.stdout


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
    # out): the --detector-model path from the launcher to every robot is the one used;
    # and they synthesize their captures in front-end processes of their own
    from common.edge.detector_file import default_detector, save_detector
    save_detector(default_detector(), tmp_path / "model.json")
    port = free_port()
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "--duration", "80",
                        "--listen", f"tcp/127.0.0.1:{port}", "--db", str(tmp_path / "cc.sqlite"),
                        "--logdir", str(tmp_path / "logs"), "--detector-model", str(tmp_path / "model.json"),
                        "--front-end", "process"],
                       capture_output=True, text=True, timeout=200, cwd=str(tmp_path))
    assert r.returncode == 0, r.stderr
    final = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith('{"final"')][-1])["final"]
    assert "fixes/s" in r.stdout
    for spec in SC.robots:
        log = (tmp_path / "logs" / f"robot-{spec.id}.log").read_text()
        assert f"detector model {tmp_path / 'model.json'}" in log
        assert "front end in process" in log and "front-end process is gone" not in log
        # the next capture is asked for right after each epoch: nearly every epoch finds it ready
        # (asked in idle time only, about half did on a 16-anchor site)
        last = re.findall(r"(\d+) fixes, .*captures prepared ahead used (\d+) missed (\d+)", log)[-1]
        fixes, used, missed = (int(x) for x in last)
        assert fixes > 100 and used >= 0.8 * fixes and missed <= 0.1 * used, last
    # no node outlived the launcher (nor a robot's front-end process: it has its command line)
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


def test_a_generated_site_runs_end_to_end(tmp_path):
    # a site written by the generator, run by the launcher, its victims queried from the
    # command center (their accuracy on generated sites is bench/sites.py's, not asserted here)
    subprocess.run([sys.executable, str(ROOT / "bench/sites.py"), "--generate", "1", "--seed", "2001",
                    "--out", str(tmp_path)], check=True, capture_output=True, timeout=120, cwd=str(ROOT))
    site_file = tmp_path / "site_2001.toml"
    from common.edge.scenario import load_scenario
    sc = load_scenario(site_file)
    port = free_port()
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), str(site_file), "--duration", "25",
                        "--listen", f"tcp/127.0.0.1:{port}", "--db", str(tmp_path / "cc.sqlite"),
                        "--logdir", str(tmp_path / "logs")],
                       capture_output=True, text=True, timeout=150, cwd=str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert f"site {sc.site_id}: symbol period {sc.radio.symbol_period_s * 1e9:.0f} ns" in r.stdout
    final = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith('{"final"')][-1])["final"]
    assert sorted(final["alive_anchors"]) == sorted(a.id for a in sc.anchors)
    rates = [float(x) for x in re.findall(r"R1: ([0-9.]+) fixes/s", r.stdout)]
    assert rates and max(rates) > 1.0, r.stdout[-2000:]
    assert isinstance(final["victims"], list)
    for v in final["victims"]:
        assert 0 <= v["enu_m"][0] <= sc.room.size_m[0] and 0 <= v["enu_m"][1] <= sc.room.size_m[1]


def test_the_victims_bench_runs_an_old_scenario_file(tmp_path):
    # a file written before the derived timing, the plan and the rubble kind (explicit
    # 60 ns, no plan field) still validates and runs (new fields take their defaults)
    old = tmp_path / "old.toml"
    old.write_text((ROOT / "bench/scenarios/five_anchors.toml").read_text())
    assert "symbol_period_s = 60e-9" in old.read_text() and "plan" not in old.read_text()
    out = tmp_path / "v.json"
    r = subprocess.run([sys.executable, str(ROOT / "bench/victims.py"), "--scenario", str(old), "--loops", "0.06",
                        "--json", str(out)], capture_output=True, text=True, timeout=300, cwd=str(ROOT))
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["epochs"] >= 20 and res["fix_error_median_m"] < 0.05


def test_each_launch_is_a_new_run_unless_resumed(tmp_path):
    """A second launch starts a run of its own (its own folder and database: nothing of the
    first shows); ``--resume`` goes on with the newest run, its records kept."""
    env = dict(os.environ, UWB_DATA_DIR=str(tmp_path / "data"))

    def launch(*extra):
        r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "--duration", "12", "--no-web",
                            "--listen", f"tcp/127.0.0.1:{free_port()}", *extra], capture_output=True, text=True,
                           timeout=120, cwd=str(tmp_path), env=env)
        assert r.returncode == 0, r.stdout + r.stderr
        run = re.search(r"^run (\S+): database (\S+),", r.stdout, re.M)
        assert run, r.stdout
        with sqlite3.connect(run.group(2)) as con:
            n = con.execute("SELECT COUNT(*) FROM fixes").fetchone()[0]
        return run.group(1), Path(run.group(2)), n

    first, db1, n1 = launch()
    second, db2, n2 = launch()
    assert second != first and db2 != db1 and db1.parent.parent == db2.parent.parent == tmp_path / "data" / "runs"
    assert n1 > 0 and n2 > 0
    again, db3, n3 = launch("--resume")
    assert again == second and db3 == db2 and n3 > n2          # the resumed run keeps its fixes and adds more
    assert not list(tmp_path.glob("*.sqlite")) and not (tmp_path / "uwb_logs").exists()   # nothing in the cwd
