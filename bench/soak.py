"""Fault-injection soak: kill, stop and restart every kind of node while a site runs, then
compare what the robot produced with what the command center stored, record by record.

    python bench/soak.py --minutes 10 --json out/soak.json [--seed 1] [--scenario FILE]

The soak runs its own router process (so that the router, too, can be killed), the
command center, the scenario's anchors and robots, each as a real process on a free
loopback port. Every ``--every`` seconds (random, mean 20 s) it picks a fault: SIGKILL
(the node is restarted 1-8 s later), SIGSTOP then SIGCONT after 1-8 s, or a clean
restart, of a random anchor, robot, the command center or the router. After the
last fault and a quiet ``--settle`` seconds it stops everything and compares each
robot's journal (its own record of every fix and detection it published, kept on
disk) with the command center's database:

- ``lost``: journal records (fixes by epoch, detections by epoch and anchor) not in
  the database (target 0); a fix the command center refused by its rules (and its
  detections) is counted apart, with the reason, as ``refused_by_the_command_center``;
- ``duplicated``: records stored more than once (target 0);
- ``longest_fix_gap_s``: the longest the robot went without a fix (its journal), and
  ``longest_storage_gap_s``: the longest the command center went without storing one
  (what was made meanwhile is fetched afterwards);
- per fault, ``recovery_s``: from the node being back (or gone, for an anchor) to the
  next fix of every robot stored by the command center (target 2 s);
- ``integrity_check``: ``PRAGMA integrity_check`` of the database after every kill
  of the command center.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._progress import Bar  # noqa: E402
from common.edge.codec import decode  # noqa: E402
from command_center.intake import Limits, refusal  # noqa: E402
from common.edge.messages import Detection, Fix  # noqa: E402
from common.edge.scenario import load_scenario  # noqa: E402



def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Node:
    def __init__(self, name: str, cmd: list[str], logdir: Path):
        self.name, self.cmd, self.logdir = name, cmd, logdir
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        log = open(self.logdir / f"{self.name}.log", "ab")
        self.proc = subprocess.Popen(self.cmd, stdout=log, stderr=subprocess.STDOUT, cwd=str(self.logdir),
                                     env=dict(os.environ, PYTHONPATH=str(ROOT)), start_new_session=True)
        log.close()

    def send(self, sig) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, sig=signal.SIGTERM, wait: float = 10.0) -> None:
        if self.proc is None:
            return
        self.send(signal.SIGCONT)
        self.send(sig)
        try:
            self.proc.wait(wait)
        except subprocess.TimeoutExpired:
            self.send(signal.SIGKILL)
            self.proc.wait()


def integrity_ok(db: Path) -> bool:
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as con:
            return con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    except sqlite3.Error:
        return False


def stored_fix_times(db: Path) -> dict[str, list[int]]:
    """``robot -> [stored_ns, ...]`` of every fix stored (sorted)."""
    out: dict[str, list[int]] = {}
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as con:
        for rid, s in con.execute("SELECT robot_id, stored_ns FROM fixes ORDER BY stored_ns"):
            out.setdefault(rid, []).append(int(s))
    return out


def compare(db: Path, journals: dict[str, Path], limits: Limits) -> dict:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as con:
        fixes = con.execute("SELECT robot_id, epoch FROM fixes").fetchall()
        dets = con.execute("SELECT robot_id, epoch, anchor_id FROM detections").fetchall()
    got_fix, got_det = set(fixes), set(dets)
    out = {"duplicated": (len(fixes) - len(got_fix)) + (len(dets) - len(got_det)), "per_robot": {}}
    lost_total = produced_total = refused_total = 0
    for rid, path in journals.items():
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5) as con:
            rows = con.execute("SELECT epoch, kind, payload FROM records").fetchall()
        want_fix = {(rid, int(e)) for e, k, _ in rows if k == "fix"}
        want_det = {(rid, int(e), decode(bytes(p), Detection).anchor_id) for e, k, p in rows if k == "detection"}
        journal_dup = len([1 for _, k, _ in rows if k == "fix"]) - len(want_fix)
        epochs = np.array(sorted(e for _, e in want_fix), float)
        gap_s = float(np.max(np.diff(epochs)) * limits.period_ns / 1e9) if epochs.size > 1 else None
        lost_f, lost_d = want_fix - got_fix, want_det - got_det
        # a record the command center refused by its rules (a fix outside the site, say) is
        # not lost: it was judged; say which and why
        refused = {}
        for e, k, p in rows:
            if k == "fix" and (rid, int(e)) in lost_f:
                f = decode(bytes(p), Fix)
                why = refusal(f, f.t_tx_ns + 10**9, limits, {rid}, None)
                if why is not None:
                    refused[int(e)] = why
        lost_f = {x for x in lost_f if x[1] not in refused}
        lost_d = {x for x in lost_d if x[1] not in refused}
        refused_total += len(refused)
        lost_total += len(lost_f) + len(lost_d)
        produced_total += len(want_fix) + len(want_det)
        out["per_robot"][rid] = {"fixes_produced": len(want_fix), "detections_produced": len(want_det),
                                 "fixes_lost": len(lost_f), "detections_lost": len(lost_d),
                                 "journal_duplicates": journal_dup, "refused": refused,
                                 "longest_gap_between_fixes_s": gap_s,
                                 "lost_examples": sorted(lost_f)[:5] + sorted(lost_d)[:5]}
    out["produced"] = produced_total
    out["lost"] = lost_total
    out["refused"] = refused_total
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/soak.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scenario", type=Path, default=ROOT / "common/data/default_site.toml")
    ap.add_argument("--every", type=float, default=20.0, help="mean seconds between faults")
    ap.add_argument("--settle", type=float, default=20.0, help="quiet seconds after the last fault")
    ap.add_argument("--keep", type=Path, help="keep the logs and databases here")
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    sc = load_scenario(args.scenario)
    td = Path(tempfile.mkdtemp()) if args.keep is None else args.keep
    td.mkdir(parents=True, exist_ok=True)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    db = td / "cc.sqlite"
    py = [sys.executable]
    scen = ["--scenario", str(args.scenario)]
    nodes: dict[str, Node] = {"router": Node("router", py + [str(ROOT / "deploy/router.py"), "--listen", ep], td)}
    nodes["cc"] = Node("cc", py + ["-m", "command_center", *scen, "--db", str(db), "--connect", ep], td)
    for a in sc.anchors:
        nodes[f"anchor-{a.id}"] = Node(f"anchor-{a.id}", py + [
            "-m", "anchors", *scen, "--id", a.id, "--lat", repr(a.lat_deg), "--lon", repr(a.lon_deg),
            "--alt", repr(a.alt_m), "--pulse", str(a.pulse), "--gps-sigma", repr(a.gps_sigma_m),
            *(["--slot", str(a.slot)] if a.slot is not None else []), "--connect", ep], td)
    journals = {r.id: td / f"robot-{r.id}.journal.sqlite" for r in sc.robots}
    for r in sc.robots:
        nodes[f"robot-{r.id}"] = Node(f"robot-{r.id}", py + ["-m", "robot", *scen, "--id", r.id,
                                                              "--journal", str(journals[r.id]), "--connect", ep], td)
    faults, checks = [], []
    t_start = time.monotonic()
    try:
        nodes["router"].start()
        time.sleep(1.0)
        for n in nodes.values():
            if n.name != "router":
                n.start()
        time.sleep(15.0)                          # up and fixing
        end = t_start + 60 * args.minutes - args.settle
        bar = Bar(int(60 * args.minutes))
        shown = 0
        next_fault = time.monotonic() + rng.expovariate(1 / args.every)
        while time.monotonic() < end:
            now_s = int(time.monotonic() - t_start)
            if now_s > shown:
                bar.step(f"{len(faults)} faults", now_s - shown)
                shown = now_s
            if time.monotonic() < next_fault:
                time.sleep(0.2)
                continue
            name = rng.choice(sorted(nodes))
            kind = rng.choice(["kill", "stop", "restart"])
            down = rng.uniform(1.0, 8.0)
            node = nodes[name]
            t0 = time.monotonic()
            if kind == "kill":
                node.send(signal.SIGKILL)
                node.proc.wait()
                if name == "cc":
                    checks.append({"t_s": round(t0 - t_start, 1), "integrity_check": integrity_ok(db)})
                time.sleep(down)
                node.start()
            elif kind == "stop":
                node.send(signal.SIGSTOP)
                time.sleep(down)
                node.send(signal.SIGCONT)
            else:
                node.stop()
                time.sleep(down)
                node.start()
            back_ns = time.time_ns()
            faults.append({"t_s": round(t0 - t_start, 1), "node": name, "kind": kind, "down_s": round(down, 1),
                           "back_unix_ns": back_ns})
            next_fault = time.monotonic() + max(rng.expovariate(1 / args.every), down + 3.0)
        time.sleep(max(0.0, t_start + 60 * args.minutes - time.monotonic()))
        bar.close()
    finally:
        # the robots first, then a few seconds for the command center to store their last
        # records (what they make after it stops would read as lost), then the rest
        for name in [n for n in nodes if n.startswith("robot")]:
            nodes[name].stop(signal.SIGINT)
        time.sleep(5.0)
        for name in sorted((n for n in nodes if not n.startswith("robot")), key=lambda n: (n == "router", n)):
            nodes[name].stop(signal.SIGINT)
    from common.edge.node_util import GPS_MINUS_UTC_S
    stored = stored_fix_times(db)
    # recovery: from the node back to the next stored fix of every robot
    for f in faults:
        back_gps = f["back_unix_ns"] + GPS_MINUS_UTC_S * 10**9
        nxt = []
        for rid in journals:
            after = [s for s in stored.get(rid, []) if s >= back_gps]
            nxt.append((after[0] - back_gps) / 1e9 if after else None)
        f["recovery_s"] = None if None in nxt else round(max(nxt), 2)
        del f["back_unix_ns"]
    gaps = []
    for rid, ts in stored.items():
        t = np.asarray(ts, float) / 1e9
        gaps.append(float(np.max(np.diff(t))) if t.size > 1 else float("inf"))
    cmp = compare(db, journals, Limits(int(round(1e9 / sc.timing.rate_hz)), (0.0, 0.0, 0.0), tuple(sc.room.size_m)))
    rec = [f["recovery_s"] for f in faults if f["recovery_s"] is not None]
    by_kind: dict[str, list] = {}
    for f in faults:
        by_kind.setdefault(f"{f['node'].split('-')[0]} {f['kind']}", []).append(f["recovery_s"])
    out = {"minutes": args.minutes, "seed": args.seed, "scenario": str(args.scenario.name), "faults": len(faults),
           "lost": cmp["lost"], "duplicated": cmp["duplicated"], "produced": cmp["produced"],
           "refused_by_the_command_center": cmp["refused"],
           # the robot's own (no fix made: its anchors out of reach) and the command center's
           # (no fix stored: it or the router down; filled in afterwards from the journal)
           "longest_fix_gap_s": max((r["longest_gap_between_fixes_s"] or 0.0) for r in cmp["per_robot"].values()),
           "longest_storage_gap_s": max(gaps) if gaps else None,
           "recovery_s_median": float(np.median(rec)) if rec else None,
           "recovery_s_max": float(np.max(rec)) if rec else None,
           "recovery_over_2_s": int(sum(r > 2.0 for r in rec)),
           "recovery_unmeasured": int(sum(f["recovery_s"] is None for f in faults)),
           "recovery_s_by_fault": {k: v for k, v in sorted(by_kind.items())},
           "integrity_checks": checks, "all_integrity_ok": all(c["integrity_check"] for c in checks) and
           integrity_ok(db), "per_robot": cmp["per_robot"], "fault_log": faults, "workdir": str(td)}
    print(json.dumps({k: v for k, v in out.items() if k not in ("fault_log", "per_robot")}, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
