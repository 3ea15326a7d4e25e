"""The site map's benchmarks, in headless Chromium.

    python bench/webmap.py latency --json out/webmap.json [--anchors 16] [--robots 3] [--duration 60] [--repeat 3]
    python bench/webmap.py screenshot --out docs/results/webmap.png [--duration 45]

``latency``: a command center (a real process, with its map server) on a fresh
router is fed a replayed stream: ``--robots`` robots moving along the paths of
``bench/scenarios/eight_anchors_three_robots.toml`` at 10 Hz, each epoch a fix and one
detection per anchor of ``--anchors`` anchors (announced, with their liveliness
tokens), published by this script as the robots would.  So the page is measured
apart from the emulator's cost.  The page records, for every robot event, the time
from the command center's commit of that epoch (``stored_unix_ms``) to the animation
frame that drew it; the JSON gives the median, p95 and p99 over the run, the frames
drawn, the events received, and the CPU of the command center and of the browser.

``screenshot``: the default site through ``deploy/run_site.py`` for one loop of its
robot, then a screenshot of the map with both victims and the evidence layer on.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import zenoh  # noqa: E402

from _progress import Bar  # noqa: E402
from _siterun import anchors_toml, cpu_s  # noqa: E402
from anchors.node import announcement  # noqa: E402
from common.edge import keys  # noqa: E402
from common.edge.bus import make_config  # noqa: E402
from common.edge.codec import encode, encode_map  # noqa: E402
from common.edge.geodesy import enu_to_wgs84  # noqa: E402
from common.edge.messages import Detection, Fix  # noqa: E402
from common.edge.node_util import gps_now_ns  # noqa: E402
from common.edge.scenario import parse_scenario, robot_points  # noqa: E402
from common.edge.pulse_library import load_pulse_set  # noqa: E402
from tests.site.browser import chromium  # noqa: E402
from tests.site.conftest import free_port, wait_for  # noqa: E402


def replay_scenario(n_anchors: int, n_robots: int) -> str:
    """The default room with ``n_anchors`` around its ceiling edge and the robots of the
    three-robot scenario (its first ``n_robots``)."""
    base = (ROOT / "common/data/default_site.toml").read_text()
    head = base.split("[[anchors]]", 1)[0]
    three = (ROOT / "bench/scenarios/eight_anchors_three_robots.toml").read_text()
    robots = three[three.index("[[robots]]"):]
    parts = robots.split("[[robots]]")[1:]
    return head + anchors_toml(n_anchors) + "\n" + "".join("[[robots]]" + p for p in parts[:n_robots])


def _http_ok(url: str) -> bool:
    from urllib.request import urlopen
    try:
        with urlopen(url, timeout=2) as r:
            return r.status == 200
    except OSError:
        return False


def latency(args) -> dict:
    td = Path(tempfile.mkdtemp(prefix="uwb-webmap-"))
    text = replay_scenario(args.anchors, args.robots)
    scen = td / "site.toml"
    scen.write_text(text)
    sc = parse_scenario(text, str(scen))
    site = sc.site_id
    ep = f"tcp/127.0.0.1:{free_port()}"
    web = f"127.0.0.1:{free_port()}"
    router = zenoh.open(make_config(mode="router", listen=[ep]))
    pub = zenoh.open(make_config(mode="client", connect=[ep]))
    period_ns = int(round(1e9 / sc.timing.rate_hz))
    ps = load_pulse_set(8)
    anchors = {a.id: sc.anchor_enu(a) for a in sc.anchors}
    anns = {a.id: encode(announcement(sc, site, a.id, ps, a.pulse, anchors[a.id])) for a in sc.anchors}
    tokens = [pub.liveliness().declare_token(keys.alive(site, "anchor", a)) for a in anchors]
    tokens += [pub.liveliness().declare_token(keys.alive(site, "robot", r.id)) for r in sc.robots]

    def history(q):                     # nothing missed: an empty page of the journal
        since = int(dict(p.split("=", 1) for p in str(q.parameters).split("&") if "=" in p).get("since", -1))
        q.reply(str(q.key_expr), encode_map({"items": [], "last": since, "more": False}))
    qbls = [pub.declare_queryable(keys.history(site, r.id), history) for r in sc.robots]
    cc = subprocess.Popen([sys.executable, "-m", "command_center", "--scenario", str(scen), "--db",
                           str(td / "cc.sqlite"), "--web-listen", web, "--connect", ep], cwd=str(ROOT),
                          stdout=open(td / "cc.log", "wb"), stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://{web}/"
    paths = {r.id: robot_points(r, 0.01) for r in sc.robots}
    speeds = {r.id: r.speed_m_s for r in sc.robots}
    rng = np.random.default_rng(1)
    out: dict = {}
    try:
        assert wait_for(lambda: _http_ok(url + "api/site"), 30, 0.3), (td / "cc.log").read_text()
        for a, p in anns.items():
            pub.put(keys.announce(site, a), p)
        time.sleep(1.0)
        with chromium(1600, 1000) as drv:
            drv.get(url)
            wait_for(lambda: drv.execute_script("return document.getElementById('conn').textContent") == "live",
                     20, 0.2)
            t0 = time.monotonic()
            e0 = gps_now_ns() // period_ns
            prev = {r: -1 for r in paths}
            cc0, n_pub, bar = cpu_s(cc.pid), 0, Bar(int(args.duration * sc.timing.rate_hz))
            browser_pids = [int(x) for x in subprocess.run(["pgrep", "-f", "chromium"], capture_output=True,
                                                            text=True).stdout.split()]
            br0 = sum(cpu_s(p) for p in browser_pids)
            k = 0
            while time.monotonic() - t0 < args.duration:
                epoch = e0 + k
                wait = (epoch + 1) * period_ns - gps_now_ns()   # publish just after the epoch's end
                if wait > 0:
                    time.sleep(wait / 1e9)
                for rid, pts in paths.items():
                    d = (k / sc.timing.rate_hz) * speeds[rid]
                    pos = pts[int(d / 0.01) % len(pts)]
                    enu = (float(pos[0]), float(pos[1]), 0.1)
                    lat, lon, alt = enu_to_wgs84(enu, sc.origin_())
                    cov = ((1e-4, 0.0, 0.0), (0.0, 1e-4, 0.0), (0.0, 0.0, 1e-4))
                    t = gps_now_ns() / 1e9
                    for aid, a in anchors.items():
                        pub.put(keys.detection(site, rid), encode(Detection(
                            robot_id=rid, t=t, epoch=epoch, anchor_id=aid, anchor_enu_m=tuple(a), robot_enu_m=enu,
                            robot_cov_m2=cov, excess_att_db=float(rng.normal(0, 1)), phase_nl_rad=0.01,
                            excess_delay_m=0.0, confidence=0.05, human=False)))
                    pub.put(keys.fix(site, rid), encode(Fix(
                        robot_id=rid, t=t, epoch=epoch, t_tx_ns=epoch * period_ns, enu_m=enu, lat_deg=lat,
                        lon_deg=lon, alt_m=alt, cov_m2=cov, bias_m=0.0, anchors=tuple(anchors),
                        residuals_m=(0.0,) * len(anchors), estimator="replay", solver="replay",
                        n_detections=len(anchors), prev_fix_epoch=prev[rid])))
                    prev[rid] = epoch
                    n_pub += 1
                k += 1
                bar.step(f"epoch {k}")
            bar.close()
            time.sleep(1.0)
            st = drv.execute_script("return window.uwbMap.stats")
            cc_cpu = cpu_s(cc.pid) - cc0
            br_cpu = sum(cpu_s(p) for p in browser_pids) - br0
            wall = time.monotonic() - t0
        lat_ms = np.asarray(st["latencies"], float)
        out = {"anchors": args.anchors, "robots": args.robots, "duration_s": wall, "rate_hz": sc.timing.rate_hz,
               "fixes_published": n_pub, "events_received": st["events"], "frames_drawn": st["frames"],
               "robot_events_drawn": int(lat_ms.size), "page_errors": st["errors"],
               "latency_ms": {"median": float(np.median(lat_ms)), "p95": float(np.percentile(lat_ms, 95)),
                              "p99": float(np.percentile(lat_ms, 99)), "max": float(lat_ms.max())}
               if lat_ms.size else None,
               "cc_cpu_fraction": cc_cpu / wall, "browser_cpu_fraction": br_cpu / wall}
    finally:
        cc.send_signal(signal.SIGINT)
        try:
            cc.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(cc.pid, signal.SIGKILL)
        for q in qbls:
            q.undeclare()
        for t in tokens:
            t.undeclare()
        pub.close()
        router.close()
    return out


def screenshot(args) -> dict:
    td = Path(tempfile.mkdtemp(prefix="uwb-webmap-shot-"))
    port, web = free_port(), f"127.0.0.1:{free_port()}"
    env = dict(os.environ, UWB_DATA_DIR=str(td / "data"))
    proc = subprocess.Popen([sys.executable, str(ROOT / "deploy/run_site.py"), "--duration", str(args.duration + 60),
                             "--listen", f"tcp/127.0.0.1:{port}", "--web-listen", web], cwd=str(td), env=env,
                            stdout=open(td / "site.log", "wb"), stderr=subprocess.STDOUT, start_new_session=True)
    try:
        url = f"http://{web}/"
        assert wait_for(lambda: _http_ok(url + "api/site"), 40, 0.5), (td / "site.log").read_text()
        with chromium(1600, 860) as drv:
            drv.get(url)
            bar = Bar(int(args.duration))
            for i in range(int(args.duration)):
                time.sleep(1)
                bar.step(f"{i + 1} s of the loop")
            bar.close()
            drv.execute_script("document.getElementById('show-evidence').click()")
            time.sleep(2)
            n = drv.execute_script("return window.uwbMap.model.victims.length")
            args.out.parent.mkdir(parents=True, exist_ok=True)
            drv.save_screenshot(str(args.out))
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(30)
    return {"victims_on_page": n, "screenshot": str(args.out)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    lat = sub.add_parser("latency", help="store-to-frame latency of a replayed 10 Hz stream")
    lat.add_argument("--json", type=Path)
    lat.add_argument("--anchors", type=int, default=16)
    lat.add_argument("--robots", type=int, default=3, choices=[1, 2, 3])
    lat.add_argument("--duration", type=float, default=60.0)
    lat.add_argument("--repeat", type=int, default=3, help="runs (the summary takes medians over them)")
    shot = sub.add_parser("screenshot", help="the default site's map after one loop")
    shot.add_argument("--out", type=Path, required=True)
    shot.add_argument("--duration", type=float, default=45.0)
    args = ap.parse_args()
    if args.cmd == "latency":
        runs = []
        for k in range(args.repeat):
            print(f"run {k + 1} of {args.repeat}", file=sys.stderr)
            runs.append(latency(args))
        res = {"runs": runs, "median_of_runs": {
            key: float(np.median([r["latency_ms"][key] for r in runs])) for key in ("median", "p95", "p99", "max")},
            "events_drawn_fraction": float(np.median([r["robot_events_drawn"] / r["fixes_published"] for r in runs]))}
    else:
        res = screenshot(args)
    print(json.dumps(res, indent=1))
    if getattr(args, "json", None):
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
