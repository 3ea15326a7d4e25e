"""The site map in a real browser (headless Chromium) against the default site run by
``deploy/run_site.py``: the page loads without a console error, draws the anchors, the
robot and both victims where the command center's queryables say they are, greys a
killed anchor within 3 s, and its exports are valid files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest
import zenoh

from common.edge.bus import make_config
from tests.site.browser import center_px, chromium, console_errors, need_browser, to_screen
from tests.site.conftest import ROOT, SC, free_port, query, wait_for


def _pid_of_anchor(aid: str, port: int) -> int | None:
    out = subprocess.run(["pgrep", "-f", "--", f"-m anchors .*--id {aid} .*127.0.0.1:{port}"], capture_output=True,
                         text=True).stdout.split()
    return int(out[0]) if out else None


def _http(url: str) -> bytes:
    from urllib.request import urlopen
    with urlopen(url, timeout=10) as r:
        return r.read()


def test_site_map_in_a_browser(tmp_path):
    need_browser()
    port, web_port = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, UWB_DATA_DIR=str(tmp_path / "data"))
    launcher = subprocess.Popen([sys.executable, str(ROOT / "deploy" / "run_site.py"), "--duration", "200",
                                 "--listen", ep, "--web-listen", f"127.0.0.1:{web_port}", "--status-every", "5"],
                                stdout=open(tmp_path / "launcher.log", "wb"), stderr=subprocess.STDOUT, env=env,
                                cwd=str(tmp_path), start_new_session=True)
    url = f"http://127.0.0.1:{web_port}/"
    client = None
    try:
        def up():
            try:
                return json.loads(_http(url + "api/site"))
            except OSError:
                return None
        site = wait_for(up, 40, 0.5)
        assert site is not None, (tmp_path / "launcher.log").read_text()
        assert site["site_id"] == SC.site_id and len(site["plan"]) == len(SC.scene.plan().slabs)
        client = zenoh.open(make_config(mode="client", connect=[ep]))
        with chromium() as drv:
            drv.get(url)
            assert wait_for(lambda: drv.execute_script("return document.getElementById('conn').textContent") == "live",
                            30, 0.2)
            # anchors where the anchors query says, to a pixel
            assert wait_for(lambda: drv.execute_script("return document.querySelectorAll('#layer-anchors .anchor')"
                                                       ".length") == 4, 30, 0.2)
            anchors = query(client, "anchors")["anchors"]
            assert {a["anchor_id"] for a in anchors} == {a.id for a in SC.anchors}
            for a in anchors:
                got = center_px(drv, f"#anchor-{a['anchor_id']} .anchor-mark")
                want = to_screen(drv, a["enu_m"][0], a["enu_m"][1])
                assert got is not None and abs(got[0] - want[0]) < 1.0 and abs(got[1] - want[1]) < 1.0, (a, got, want)
            # the map's transform: north up, east right, the floor inside the view
            (x0, y0), (x1, y1) = to_screen(drv, 0, 0), to_screen(drv, 6, 6)
            assert x1 > x0 and y1 < y0
            # the robot where the robots query says (the page draws the tracked estimate, 10 times a
            # second: within the distance it drives between the two reads, 0.3 m/s)
            assert wait_for(lambda: center_px(drv, "#robot-R1 .robot-mark"), 20, 0.2)
            scale = drv.execute_script("return window.uwbMap.view.scale * window.uwbMap.view.zoom")
            for _ in range(5):
                r = query(client, "robots")["robots"][0]
                got = center_px(drv, "#robot-R1 .robot-mark")
                want = to_screen(drv, r["enu_m"][0], r["enu_m"][1])
                if abs(got[0] - want[0]) < 0.15 * scale and abs(got[1] - want[1]) < 0.15 * scale:
                    break
            else:
                pytest.fail(f"robot drawn at {got}, the query says {want} ({r['enu_m']})")
            # the victims, once the robot has passed both: each within 0.3 m of one found (the
            # first answers of a pass can hold an early estimate a metre off, or a transient)
            truth = [b.position for b in SC.scene.bodies]

            def both_found():
                v = query(client, "victims")
                ok = v and all(min([((x["enu_m"][0] - b[0]) ** 2 + (x["enu_m"][1] - b[1]) ** 2) ** 0.5
                                    for x in v["victims"]] or [9.9]) < 0.3 for b in truth)
                return v if ok else None
            vic = wait_for(both_found, 120, 1.0)
            assert vic is not None, f"no victim within 0.3 m of each of {truth} in 120 s: {query(client, 'victims')}"
            def drawn_as_queried():
                """The victims query's answer, if every victim of it is drawn where it says
                (within 1.5 px) with a row each; else None."""
                now = query(client, "victims")["victims"]
                for v in now:
                    got = center_px(drv, f"#victim-{v['id']} .victim-mark")
                    want = to_screen(drv, v["enu_m"][0], v["enu_m"][1])
                    if got is None or abs(got[0] - want[0]) >= 1.5 or abs(got[1] - want[1]) >= 1.5:
                        return None
                rows = drv.execute_script("return document.querySelectorAll('#victims tbody tr').length")
                return now if rows == len(now) else None
            vic = wait_for(drawn_as_queried, 7, 0.5)
            assert vic, f"victims drawn elsewhere than the victims query says: {query(client, 'victims')}"
            # WGS84 under the cursor: the page's ENU -> WGS84 agrees with the command center's
            v = vic[0]
            lat, lon, _ = drv.execute_script("return window.uwbMap.enuToWgs84(arguments[0], arguments[1], "
                                             "arguments[2], window.uwbMap.model.site.origin)", *v["enu_m"])
            assert abs(lat - v["lat_deg"]) < 1e-8 and abs(lon - v["lon_deg"]) < 1e-8
            # links of the last epoch, each of a legend class
            classes = drv.execute_script("return [...document.querySelectorAll('#layer-links line')]"
                                         ".map(l => l.getAttribute('class'))")
            assert classes and all(c.split()[1] in site["link_classes"] for c in classes)
            # a killed anchor greys within 3 s
            pid = _pid_of_anchor("A4", port)
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
            t_kill = time.monotonic()
            greyed = wait_for(lambda: "gone" in (drv.execute_script(
                "const e = document.getElementById('anchor-A4'); return e ? e.getAttribute('class') : ''")), 5, 0.05)
            dt = time.monotonic() - t_kill
            assert greyed and dt < 3.0, f"anchor A4 greyed after {dt:.2f} s"
            assert console_errors(drv) == []
            shot = tmp_path / "map.png"
            drv.save_screenshot(str(shot))
            assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        # the exports of the run, from the page's server, validate
        gj = json.loads(_http(url + "api/export?format=geojson"))
        assert gj["type"] == "FeatureCollection"
        kinds = {f["properties"]["kind"] for f in gj["features"]}
        assert kinds == {"victim", "anchor", "track"}
        for f in gj["features"]:
            coords = [f["geometry"]["coordinates"]] if f["geometry"]["type"] == "Point" else \
                f["geometry"]["coordinates"]
            for lon, lat, _ in coords:
                assert -180 <= lon <= 180 and -90 <= lat <= 90
                assert abs(lat - SC.origin.lat_deg) < 0.01 and abs(lon - SC.origin.lon_deg) < 0.01  # lon, lat order
        root = ET.fromstring(_http(url + "api/export?format=kml"))
        assert root.tag == "{http://www.opengis.net/kml/2.2}kml"
    finally:
        if client is not None:
            client.close()
        os.killpg(launcher.pid, signal.SIGINT)
        try:
            launcher.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
