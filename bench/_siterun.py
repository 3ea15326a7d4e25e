"""Running a whole site for a benchmark: scenarios of the default room with n anchors,
the site through ``deploy/run_site.py``, and what it did over a measurement window
(fix fraction per robot, latency from transmission to stored fix, CPU and peak
memory per process from /proc).  Shared by ``bench/site.py`` and ``bench/realtime.py``.
"""

from __future__ import annotations

import re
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
from common.edge.scenario import default_scenario, parse_scenario  # noqa: E402
from robot.schedule import margins_in  # noqa: E402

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
            name = "robot " + cmd.split("--id ")[1].split()[0] if "--id " in cmd else "robot"
        elif "-m command_center" in cmd:
            name = "command_center"
        else:
            continue
        if name.startswith("robot") and name in procs:
            # a robot's front-end process is a fork of it, with its command line: the child of the two
            a, b = procs[name], int(pid)
            parent, child = (a, b) if _ppid(b) == a else (b, a)
            procs[name], procs[name + " front end"] = parent, child
            continue
        procs[name] = int(pid)
    # the command center's localization worker (a spawned child without the port on its command line)
    if "command_center" in procs:
        kids = descendants(procs["command_center"])
        for i, k in enumerate(kids):
            procs[f"command_center child {i + 1}"] = k
    return procs


def _ppid(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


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


def peak_rss_mb(pid: int) -> float:
    """Peak resident memory of a process (VmHWM, MB)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


#: the robot's report (``robot/node.py``, every 10 s and at its end): what became of its epochs
_REPORT = re.compile(
    r"(?P<fixes>\d+) fixes, (?P<no_fix>\d+) epochs without a fix, (?P<dropped_late>\d+) dropped late, "
    r"(?P<superseded>\d+) superseded, (?P<too_few_anchors>\d+) with too few anchors, "
    r"(?P<searches_cut>\d+) acquisition searches cut at their deadline, .*?"
    r"captures prepared ahead used (?P<prepared_used>\d+) missed (?P<prepared_missed>\d+)")


def robot_log(log_path: Path) -> tuple[dict | None, list[dict]]:
    """What a robot's log says of its run: its last report and its real-time margins."""
    try:
        text = log_path.read_text(errors="replace")
    except OSError:
        text = ""
    return robot_report(text), robot_margins(text)


def robot_report(text: str) -> dict | None:
    """The counts of a robot's last report in its log's ``text`` (its whole run, start-up and
    acquisition included, not only the measurement window): fixes, epochs without a fix,
    dropped late or superseded, with too few anchors, acquisition searches cut, captures
    prepared ahead used and missed; None if the log holds no report."""
    found = list(_REPORT.finditer(text))
    return {k: int(v) for k, v in found[-1].groupdict().items()} if found else None


def robot_margins(text: str) -> list[dict]:
    """The robot's real-time margin window by window (every 10 s of its run, start-up
    included; :class:`robot.schedule.Margin`), as its log's ``text`` gives them."""
    return [m.fields() for m in margins_in(text)]


def run_one(n: int, duration: float, port: int, secure: bool = False) -> dict:
    """The default room with ``n`` anchors (:func:`scenario_text`) for ``duration`` s
    (in the secured profile with ``secure``)."""
    return {"anchors": n, "profile": "secure" if secure else "plain",
            **run_site(scenario_text(n), duration, port, secure)}


def run_site(text: str, duration: float, port: int, secure: bool = False, front_end: str = "inline") -> dict:
    """Run the site of scenario ``text`` through ``deploy/run_site.py`` and measure a
    window of ``duration`` s after every robot has started fixing; with ``secure``, in
    the secured profile (TLS, users, access control; ``run_site.py --secure``);
    ``front_end``: the robots' ``--front-end``."""
    sc = parse_scenario(text)
    robots = [r.id for r in sc.robots]
    period_ns = int(round(1e9 / sc.timing.rate_hz))
    with tempfile.TemporaryDirectory() as td:
        scen = Path(td) / "site.toml"
        scen.write_text(text)
        db = Path(td) / "cc.sqlite"
        cmd = [sys.executable, str(ROOT / "deploy/run_site.py"), str(scen), "--duration", str(duration + 90),
               "--listen", f"tcp/127.0.0.1:{port}", "--db", str(db), "--logdir", str(Path(td) / "logs"),
               "--front-end", front_end, *(["--secure", str(Path(td) / "secure")] if secure else [])]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=td)
        # start-up and acquisition: the window opens once the robot fixes (16 anchor
        # processes take several seconds to come up on two cores)
        t_up = time.monotonic()
        time.sleep(4)
        while time.monotonic() - t_up < 90 and stored_fixes(db) < 20 * len(robots):
            time.sleep(0.5)
        time.sleep(1)
        pids = children_of(port)
        c0 = {k: cpu_s(p) for k, p in pids.items()}
        t0 = time.monotonic()
        gps0 = gps_now_ns()
        time.sleep(duration)
        c1 = {k: cpu_s(p) for k, p in pids.items()}
        rss = {k: peak_rss_mb(p) for k, p in pids.items() if k.startswith("robot")}
        wall = time.monotonic() - t0
        gps1 = gps_now_ns()
        proc.send_signal(signal.SIGINT)           # the launcher's clean stop (Ctrl-C)
        out, _ = proc.communicate(timeout=120)
        logs = {rid: robot_log(Path(td) / "logs" / f"robot-{rid}.log") for rid in robots}
        # the measurement window only (start-up, acquisition and shutdown left out): the
        # epochs whose start lies in it, by their number (a fix's epoch starts at epoch x period)
        e0, e1 = -(-gps0 // period_ns), -(-gps1 // period_ns)
        all_rows = sqlite3.connect(db).execute(
            "SELECT robot_id, epoch, t_tx_ns, stored_ns FROM fixes WHERE epoch >= ? AND epoch < ? "
            "ORDER BY epoch", (e0, e1)).fetchall()
    span = int(e1 - e0)
    per_robot = {}
    for rid in robots:
        mine = [r for r in all_rows if r[0] == rid]
        lat_r = np.array([(s - t) / 1e6 for _, _, t, s in mine if s and t])
        per_robot[rid] = {"fixes": len(mine), "fix_fraction": float(len(mine) / span) if span else 0.0,
                          "latency_ms_median": float(np.median(lat_r)) if lat_r.size else None,
                          "report": logs[rid][0], "margins": logs[rid][1]}
    rows = [r for r in all_rows if r[0] == robots[0]]
    lat = np.array([(s - t) / 1e6 for _, _, t, s in rows if s and t])
    cpu = {k: (c1[k] - c0[k]) / wall for k in c0}
    robot_cpu = cpu.get("robot " + robots[0], cpu.get("robot", float("nan")))
    front_cpu = cpu.get("robot " + robots[0] + " front end")
    return {"robots": robots, "fixes": int(len(rows)), "epochs_spanned": int(span),
            "fix_rate_hz": float(len(rows) / (span * period_ns / 1e9)) if span else 0.0,
            "fix_fraction": float(len(rows) / span) if span else 0.0, "per_robot": per_robot,
            "robot_peak_rss_mb": rss,
            "latency_ms_median": float(np.median(lat)) if lat.size else None,
            "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
            "latency_ms_p90": float(np.percentile(lat, 90)) if lat.size else None,
            "cpu_fraction_per_process": cpu, "robot_cpu_fraction": robot_cpu,
            # the robot's emulated radio (robot --front-end process), None when inline
            "front_end_cpu_fraction": front_cpu, "front_end": front_end,
            # keeping up: nearly every epoch fixed, and fixed within one epoch period
            # (a robot that falls behind still fixes every epoch, later and later)
            "robot_keeps_up": bool(span and len(rows) / span > 0.95 and lat.size and np.median(lat) < 100.0),
            "launcher_tail": out.strip().splitlines()[-3:]}


