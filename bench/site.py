"""End-to-end site benchmark: latency from transmission to stored fix, fix rate, CPU per process.

    python bench/site.py --json out/site.json [--duration S] [--anchors 4 16] [--repeat N]

For each anchor count, writes a scenario (the default room; 4 corner anchors, or
16 anchors around the ceiling edge with pulses reused in TDMA slots), runs
``deploy/run_site.py`` for ``--duration`` seconds at 10 Hz, and reads back from
the command center's database when each fix was stored (``stored_ns``) against
the GPS time of the epoch's first transmission (``t_tx_ns``).  CPU time of
every process comes from /proc (user + system) over the run.
"""

from __future__ import annotations

import argparse
import json
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pymap3d

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common.edge.node_util import gps_now_ns  # noqa: E402
from common.edge.scenario import default_scenario  # noqa: E402

TICK = 100.0  # /proc clock ticks per second on Linux


def anchors_toml(n: int) -> str:
    sc = default_scenario()
    o = sc.origin
    if n == 4:
        enu = [sc.anchor_enu(a) for a in sc.anchors]
    else:
        per = n // 4
        enu = []
        for side in range(4):
            for k in range(per):
                s = 0.1 + 5.8 * (k + 0.5) / per
                x, y = [(s, 0.1), (5.9, s), (6 - s, 5.9), (0.1, 6 - s)][side]
                enu.append(np.array([x, y, 2.9 - 0.3 * (k % 2)]))
    out = []
    for i, e in enumerate(enu):
        lat, lon, alt = (float(v) for v in pymap3d.enu2geodetic(*e, o.lat_deg, o.lon_deg, o.alt_m))
        out.append(f"[[anchors]]\nid = \"A{i + 1}\"\nlat_deg = {lat!r}\nlon_deg = {lon!r}\nalt_m = {alt!r}\n"
                   f"pulse = {i % 8}\nslot = {i}\n")
    return "\n".join(out)


def scenario_text(n: int) -> str:
    base = (ROOT / "common/data/default_site.toml").read_text()
    head, rest = base.split("[[anchors]]", 1)
    tail = rest[rest.index("[[robots]]"):]
    return head + anchors_toml(n) + "\n" + tail


def cpu_s(pid: int) -> float:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / TICK
    except (OSError, IndexError):
        return float("nan")


def stored_fixes(db: Path) -> int:
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1) as con:
            return int(con.execute("SELECT COUNT(*) FROM fixes").fetchone()[0])
    except sqlite3.Error:
        return 0


def children_of(port: int) -> dict[str, int]:
    out = subprocess.run(["pgrep", "-af", f"127.0.0.1:{port}"], capture_output=True, text=True).stdout
    procs = {}
    for line in out.splitlines():
        pid, cmd = line.split(" ", 1)
        if "run_site.py" in cmd:
            name = "launcher+router"
        elif "-m anchors" in cmd:
            name = "anchor " + cmd.split("--id ")[1].split()[0]
        elif "-m robot" in cmd:
            name = "robot"
        elif "-m command_center" in cmd:
            name = "command_center"
        else:
            continue
        procs[name] = int(pid)
    # the command center's localization worker (a spawned child without the port on its command line)
    if "command_center" in procs:
        kids = descendants(procs["command_center"])
        for i, k in enumerate(kids):
            procs[f"command_center child {i + 1}"] = k
    return procs


def descendants(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids = [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            continue
        for k in kids:
            out += [k, *descendants(k)]
    return out


def run_one(n: int, duration: float, port: int) -> dict:
    with tempfile.TemporaryDirectory() as td:
        scen = Path(td) / "site.toml"
        scen.write_text(scenario_text(n))
        db = Path(td) / "cc.sqlite"
        cmd = [sys.executable, str(ROOT / "deploy/run_site.py"), str(scen), "--duration", str(duration + 90),
               "--listen", f"tcp/127.0.0.1:{port}", "--db", str(db), "--logdir", str(Path(td) / "logs")]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=td)
        # start-up and acquisition: the window opens once the robot fixes (16 anchor
        # processes take several seconds to come up on two cores)
        t_up = time.monotonic()
        time.sleep(4)
        while time.monotonic() - t_up < 60 and stored_fixes(db) < 20:
            time.sleep(0.5)
        time.sleep(1)
        pids = children_of(port)
        c0 = {k: cpu_s(p) for k, p in pids.items()}
        t0 = time.monotonic()
        gps0 = gps_now_ns()
        time.sleep(duration)
        c1 = {k: cpu_s(p) for k, p in pids.items()}
        wall = time.monotonic() - t0
        gps1 = gps_now_ns()
        proc.send_signal(signal.SIGINT)           # the launcher's clean stop (Ctrl-C)
        out, _ = proc.communicate(timeout=120)
        # the measurement window only: start-up, acquisition and shutdown left out
        rows = sqlite3.connect(db).execute("SELECT epoch, t_tx_ns, stored_ns FROM fixes WHERE t_tx_ns >= ? AND "
                                           "t_tx_ns < ? ORDER BY epoch", (gps0, gps1)).fetchall()
    lat = np.array([(s - t) / 1e6 for _, t, s in rows if s and t])
    span = int(round((gps1 - gps0) / 1e8))          # epochs of 100 ms in the window
    cpu = {k: (c1[k] - c0[k]) / wall for k in c0}
    robot_cpu = cpu.get("robot", float("nan"))
    return {"anchors": n, "fixes": int(len(rows)), "epochs_spanned": int(span),
            "fix_rate_hz": float(len(rows) / (span / 10.0)) if span else 0.0,
            "fix_fraction": float(len(rows) / span) if span else 0.0,
            "latency_ms_median": float(np.median(lat)) if lat.size else None,
            "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
            "latency_ms_p90": float(np.percentile(lat, 90)) if lat.size else None,
            "cpu_fraction_per_process": cpu, "robot_cpu_fraction": robot_cpu,
            # keeping up: nearly every epoch fixed, and fixed within one epoch period
            # (a robot that falls behind still fixes every epoch, later and later)
            "robot_keeps_up": bool(span and len(rows) / span > 0.95 and lat.size and np.median(lat) < 100.0),
            "launcher_tail": out.strip().splitlines()[-3:]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--anchors", type=int, nargs="+", default=[4, 16])
    ap.add_argument("--port", type=int, default=17600)
    ap.add_argument("--repeat", type=int, default=3, help="runs per anchor count (the summary takes medians)")
    args = ap.parse_args(argv)
    out = {"duration_s": args.duration, "rate_hz": 10, "repeat": args.repeat, "runs": [], "summary": {}}
    for i, n in enumerate(args.anchors):
        mine = []
        for k in range(args.repeat):
            print(f"running the site with {n} anchors for {args.duration:g} s ({k + 1}/{args.repeat}) ...",
                  file=sys.stderr)
            r = run_one(n, args.duration, args.port + i * args.repeat + k)
            out["runs"].append(r)
            mine.append(r)
            print(f"{n:>2} anchors: {r['fix_rate_hz']:.2f} fixes/s ({100 * r['fix_fraction']:.0f} % of epochs), "
                  f"latency median {r['latency_ms_median']:.1f} ms p99 {r['latency_ms_p99']:.1f} ms, "
                  f"robot CPU {100 * r['robot_cpu_fraction']:.0f} % of a core")
        med = {key: float(np.median([r[key] for r in mine if r[key] is not None]))
               for key in ("latency_ms_median", "latency_ms_p99", "latency_ms_p90", "fix_fraction",
                           "robot_cpu_fraction")}
        med["robot_keeps_up_runs"] = sum(r["robot_keeps_up"] for r in mine)
        out["summary"][str(n)] = med
        print(f"{n:>2} anchors, median of {args.repeat} runs: latency median {med['latency_ms_median']:.1f} ms, "
              f"p99 {med['latency_ms_p99']:.1f} ms, fixes {100 * med['fix_fraction']:.0f} % of epochs, "
              f"robot CPU {100 * med['robot_cpu_fraction']:.0f} %")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
