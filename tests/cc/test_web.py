"""The site map's server (real HTTP on a free loopback port, a real database), its login
over TLS, the live hub, the exports, the runs' folders and the launcher's status."""

from __future__ import annotations

import csv
import io
import json
import os
import pty
import select
import socket
import ssl
import subprocess
import sys
import time
import urllib.error
import urllib.request
import xml.etree.ElementTree as ET
from datetime import datetime, timezone
from pathlib import Path

import geojson
import numpy as np
import pytest

from command_center.export import export
from command_center.node import State
from command_center.store import RunMismatch, Store
from command_center.view import LINK_CLASSES, SiteView, export_data, link_classes
from command_center.web import LiveHub, WebMap, load_users, parse_listen
from tests.site.conftest import wait_for
from common.edge.codec import encode
from common.edge.geodesy import enu_to_wgs84
from common.edge.messages import Detection, Fix
from common.edge.runs import find_run, new_run
from common.edge.scenario import default_scenario
from common.edge.secure import make_profile
from common.edge.status import plain_line, status_table

ROOT = Path(__file__).resolve().parents[2]
SC = default_scenario()
COV = ((1e-4, 0.0, 0.0), (0.0, 4e-4, 0.0), (0.0, 0.0, 1e-4))


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fix(epoch: int, enu=(1.0, 2.0, 0.1), **kw) -> Fix:
    lat, lon, alt = enu_to_wgs84(enu, SC.origin_())
    base = dict(robot_id="R1", t=1.8e9 + epoch / 10, epoch=epoch, t_tx_ns=epoch * 100_000_000, enu_m=enu,
                lat_deg=lat, lon_deg=lon, alt_m=alt, cov_m2=COV, bias_m=0.0, anchors=("A1", "A2", "A3"),
                residuals_m=(0.0, 0.0, 0.0), excluded=("A4",), excluded_why=("attenuated",), estimator="x",
                solver="y")
    base.update(kw)
    return Fix(**base)


def _det(epoch: int, aid: str, human: bool, judged: bool = True) -> Detection:
    return Detection(robot_id="R1", t=1.8e9 + epoch / 10, epoch=epoch, anchor_id=aid, anchor_enu_m=(0.1, 0.1, 2.9),
                     robot_enu_m=(1.0, 2.0, 0.1), robot_cov_m2=COV, excess_att_db=9.0, phase_nl_rad=0.2,
                     excess_delay_m=0.0, confidence=0.9 if human else 0.1, human=human, judged=judged)


class _Ep:
    def __init__(self, fix, dets):
        self.fix = (fix, encode(fix))
        self.detections = {d.anchor_id: (d, encode(d)) for d in dets}


@pytest.fixture
def served(tmp_path):
    store = Store(tmp_path / "cc.sqlite", "run-1")
    hub = LiveHub()
    state = State(SC, store, SiteView(SC, store.run_id, hub))
    web = WebMap(state, hub, f"127.0.0.1:{_port()}").start()
    yield state, web
    web.close()
    store.close()


def _get(url: str, **kw):
    with urllib.request.urlopen(url, timeout=5, **kw) as r:
        return r.status, r.headers, r.read()


def test_link_classes_follow_the_legend():
    f = _fix(1, anchors=("A1", "A2"), excluded=("A3", "A4", "A6"), excluded_why=("body", "inconsistent", "body"),
             held_out=("A5",), held_out_why=("moved",))
    got = link_classes(f, {"A1": _det(1, "A1", True), "A2": _det(1, "A2", False),
                           "A6": _det(1, "A6", False, judged=False)})
    assert got == {"A1": "body", "A2": "clear", "A3": "body", "A4": "left_out", "A5": "integrity",
                   "A6": "not_judged"}
    assert set(got.values()) <= set(LINK_CLASSES)


def test_the_hub_keeps_the_newest_event_of_each_key():
    hub = LiveHub()
    for k in range(100):
        hub.publish("robot/R1", "robot", {"epoch": k})
    hub.publish("victims", "victims", {"victims": []})
    seq, events = hub.since(0, 0)
    assert seq == 101 and len(events) == 2
    assert json.loads(events[0][1]) == {"epoch": 99} and events[1][0] == "victims"
    assert hub.since(seq, 0.01) == (seq, [])


def test_the_documents_and_the_stream(served):
    state, web = served
    state.anchors.clear()
    st, hd, body = _get(web.url + "api/site")
    site = json.loads(body)
    assert st == 200 and site["run_id"] == "run-1" and site["floor_m"] == list(SC.room.size_m)
    assert len(site["plan"]) == len(SC.scene.plan().slabs)
    assert "script-src 'self'" in hd["Content-Security-Policy"]
    # an epoch stored: on the state document, and pushed on the stream with its store time
    req = urllib.request.urlopen(web.url + "api/stream", timeout=5)
    assert req.headers["Content-Type"] == "text/event-stream"
    first = req.readline(), req.readline()
    assert first[0] == b"event: state\n" and json.loads(first[1][6:])["robots"] == []
    req.readline()
    t0 = time.time()
    state.add_epoch("R1", 7, _Ep(_fix(7), [_det(7, "A1", True)]))
    lines = [req.readline() for _ in range(2)]
    assert lines[0] == b"event: robot\n"
    ev = json.loads(lines[1][6:])
    assert ev["epoch"] == 7 and ev["track_tail"][-1][2:] == [1.0, 2.0]
    assert t0 * 1000 - 1 <= ev["stored_unix_ms"] <= time.time() * 1000 + 1
    assert ev["cov_en_m2"] == [[1e-4, 0.0], [0.0, 4e-4]]
    req.close()
    doc = json.loads(_get(web.url + "api/state")[2])
    assert doc["robots"][0]["epoch"] == 7 and len(doc["robots"][0]["track"]) == 1
    # an older epoch (fetched from a history) joins the store, not the newest position
    state.add_epoch("R1", 5, _Ep(_fix(5, enu=(3.0, 3.0, 0.1)), []))
    assert json.loads(_get(web.url + "api/state")[2])["robots"][0]["epoch"] == 7
    with pytest.raises(urllib.error.HTTPError) as e:
        _get(web.url + "nothing")
    assert e.value.code == 404 and "no such page" in json.loads(e.value.read())["error"]
    with pytest.raises(urllib.error.HTTPError) as e:
        _get(web.url + "api/export?format=shp")
    assert e.value.code == 400 and "geojson" in json.loads(e.value.read())["error"]
    assert _get(web.url)[2].startswith(b"<!doctype html>")
    ev = json.loads(_get(web.url + "api/evidence")[2])
    assert ev["version"] == 0 and ev["shape"] == [0, 0]


def test_login_over_tls(tmp_path):
    paths = make_profile(tmp_path / "p", SC, endpoint="tls/127.0.0.1:7447")
    users = load_users(tmp_path / "p" / "web_users.txt")
    creds = dict(line.split() for line in (tmp_path / "p" / "web_login.txt").read_text().splitlines())
    assert set(users) == {"rescuer", "operator"} and set(creds) == set(users)
    assert all(creds[u] not in users[u] for u in users)              # hashes, not passwords
    assert oct(os.stat(tmp_path / "p" / "web_login.txt").st_mode & 0o777) == "0o600"
    store = Store(tmp_path / "cc.sqlite", "run-1")
    hub = LiveHub()
    state = State(SC, store, SiteView(SC, "run-1", hub, secured=True))
    web = WebMap(state, hub, f"127.0.0.1:{_port()}", (tmp_path / "p" / "router.pem", tmp_path / "p" / "router.key"),
                 users).start()
    try:
        assert web.url.startswith("https://127.0.0.1:")
        ctx = ssl.create_default_context(cafile=str(tmp_path / "p" / "ca.pem"))   # the site CA vouches for it
        opener = urllib.request.build_opener(urllib.request.HTTPSHandler(context=ctx),
                                             _NoRedirect())
        with pytest.raises(urllib.error.HTTPError) as e:
            opener.open(web.url + "api/state", timeout=5)
        assert e.value.code == 401
        with pytest.raises(urllib.error.HTTPError) as e:
            opener.open(web.url, timeout=5)
        assert e.value.code == 303 and e.value.headers["Location"] == "/login"
        with pytest.raises(urllib.error.HTTPError) as e:
            opener.open(web.url + "login", data=b"user=rescuer&password=wrong", timeout=5)
        assert e.value.code == 401
        with pytest.raises(urllib.error.HTTPError) as e:
            opener.open(web.url + "login", data=f"user=rescuer&password={creds['rescuer']}".encode(), timeout=5)
        assert e.value.code == 303
        cookie = e.value.headers["Set-Cookie"]
        assert "HttpOnly" in cookie and "Secure" in cookie and "SameSite=Strict" in cookie
        req = urllib.request.Request(web.url + "api/state", headers={"Cookie": cookie.split(";")[0]})
        with opener.open(req, timeout=5) as r:
            assert r.status == 200 and json.loads(r.read())["run_id"] == "run-1"
        # plain HTTP to the TLS port is not served
        with pytest.raises((urllib.error.URLError, ConnectionError, OSError)):
            _get(web.url.replace("https", "http") + "api/state")
    finally:
        web.close()
        store.close()
    assert paths["rescuer"].exists()


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *a, **kw):
        return None


def test_bad_web_settings_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_listen("8470")
    (tmp_path / "u.txt").write_text("rescuer:plaintext\n")
    with pytest.raises(ValueError, match="u.txt:1"):
        load_users(tmp_path / "u.txt")
    r = subprocess.run([sys.executable, "-m", "command_center", "--db", str(tmp_path / "x.sqlite"), "--web-users",
                        str(tmp_path / "u.txt"), "--connect", f"tcp/127.0.0.1:{_port()}"],
                       capture_output=True, text=True, timeout=60, cwd=str(ROOT))
    assert r.returncode == 2 and "u.txt:1" in r.stderr and "Traceback" not in r.stderr


def _stored_run(tmp_path) -> Path:
    db = tmp_path / "cc.sqlite"
    store = Store(db, "run-7")
    st = State(SC, store)
    for k, e in enumerate(np.linspace(0.5, 5.0, 10)):
        st.add_epoch("R1", 100 + k, _Ep(_fix(100 + k, enu=(float(e), 2.0, 0.1)), []))
    st._victims = {"victims": [{"id": 1, "enu_m": [4.9, 1.1, 0.0], "lat_deg": 48.39801, "lon_deg": -4.50293,
                                "alt_m": 50.0, "sigma_m": 0.08, "detections": 43, "first_seen": 1.8e9,
                                "last_seen": 1.8e9 + 9}]}
    from common.edge.codec import encode_map
    store.put_victims(encode_map(st._victims), time.time(), 43)
    store.close()
    return db


def test_exports_validate(tmp_path):
    db = _stored_run(tmp_path)
    store = Store(db)
    st = State(SC, store)
    data = export_data(store.fix_payloads_readonly(), store.run_id, st.victims()["victims"], [])
    store.close()
    body, ctype, name = export(data, "geojson")
    fc = geojson.loads(body.decode())
    assert fc.is_valid and name == "uwb-run-7.geojson" and ctype == "application/geo+json"
    victim = [f for f in fc["features"] if f["properties"]["kind"] == "victim"][0]
    lon, lat, alt = victim["geometry"]["coordinates"]                     # RFC 7946: lon, lat
    assert (lat, lon) == (48.39801, -4.50293)
    # the messages' GPS seconds as UTC (18 leap seconds behind)
    want = datetime.fromtimestamp(1.8e9 - 18, timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.000Z")
    assert victim["properties"]["first_seen_utc"] == want
    track = [f for f in fc["features"] if f["properties"]["kind"] == "track"][0]
    assert track["geometry"]["type"] == "LineString" and len(track["geometry"]["coordinates"]) == 10
    lons = [c[0] for c in track["geometry"]["coordinates"]]
    assert lons == sorted(lons)                     # east along the track: longitude grows, in epoch order
    for c in track["geometry"]["coordinates"]:
        assert -180 <= c[0] <= 180 and -90 <= c[1] <= 90
    kml = ET.fromstring(export(data, "kml")[0])
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    assert kml.tag == "{http://www.opengis.net/kml/2.2}kml"
    assert len(kml.findall(".//k:Placemark", ns)) == 2                   # a victim and a track
    coords = kml.find(".//k:Point/k:coordinates", ns).text.strip().split(",")
    assert [float(x) for x in coords[:2]] == [-4.50293, 48.39801]
    rows = list(csv.DictReader(io.StringIO(export(data, "csv")[0].decode())))
    assert [r["kind"] for r in rows].count("track") == 10 and rows[0]["kind"] == "victim"
    assert float(rows[0]["lat_deg"]) == pytest.approx(48.39801)
    # the command line, from the database, no site running
    out = tmp_path / "v.geojson"
    r = subprocess.run([sys.executable, "-m", "command_center", "export", "--format", "geojson", "--out", str(out),
                        "--db", str(db)], capture_output=True, text=True, timeout=60, cwd=str(ROOT))
    assert r.returncode == 0 and "run run-7" in r.stdout, r.stderr
    assert geojson.loads(out.read_text()).is_valid
    r = subprocess.run([sys.executable, "-m", "command_center", "export", "--format", "kml", "--out", "-",
                        "--data-dir", str(tmp_path / "empty")], capture_output=True, text=True, timeout=60,
                       cwd=str(ROOT))
    assert r.returncode == 2 and "no run to resume in" in r.stderr and "Traceback" not in r.stderr


def test_each_run_has_its_own_folder_and_database(tmp_path):
    a = new_run(tmp_path, "demo")
    b = new_run(tmp_path, "demo")
    assert a.run_id != b.run_id and a.db.parent != b.db.parent and a.logdir.is_dir()
    assert find_run(tmp_path).run_id == b.run_id and find_run(tmp_path, a.run_id) == a
    with pytest.raises(ValueError, match="already exists"):
        new_run(tmp_path, "demo", a.run_id)
    with pytest.raises(ValueError, match="invalid run id"):
        new_run(tmp_path, "demo", "../x")
    Store(a.db, a.run_id).close()
    with pytest.raises(RunMismatch, match=a.run_id):
        Store(a.db, "another")
    assert Store(a.db).run_id == a.run_id


def test_the_launcher_refuses_another_runs_database(tmp_path):
    db = _stored_run(tmp_path)
    r = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "--db", str(db), "--duration", "1",
                        "--no-web", "--listen", f"tcp/127.0.0.1:{_port()}"], capture_output=True, text=True,
                       timeout=60, cwd=str(tmp_path))
    assert r.returncode == 2 and "holds run 'run-7'" in r.stderr and "--resume" in r.stderr, r.stderr


def _snapshot():
    return {"t_s": 12.0, "site": "demo", "run_id": "r1", "url": "http://127.0.0.1:8470/",
            "anchors": {"A1": True, "A2": False}, "robots": [{"id": "R1", "fixes_per_s": 9.8, "error_mm": 11.0,
                                                               "held_out": {"A2": "moved"}}],
            "victims": [{"id": 1, "enu_m": [4.9, 1.1, 0.0], "sigma_m": 0.08, "detections": 43}],
            "warnings": ["R1: anchor A2 moved"]}


def test_the_status_as_a_line_and_as_a_table():
    line = plain_line(_snapshot())
    assert line == ("t=   12s | anchors alive 1 [A1] | R1: 9.8 fixes/s, error 11.0 mm, holding out A2(moved) | "
                    "victims 1 #1(4.90,1.10)")
    from rich.console import Console
    con = Console(record=True, width=100, force_terminal=False)
    con.print(status_table(_snapshot()))
    text = con.export_text()
    for want in ("run r1", "http://127.0.0.1:8470/", "R1", "9.8", "A2 (moved)", "victims: 1", "4.90", "A2"):
        assert want in text, text


def test_the_launcher_draws_a_table_on_a_terminal(tmp_path):
    """On a terminal (a pseudo-terminal here) the status redraws in place; the plain lines are
    for pipes and files (the other site tests read them)."""
    pid, fd = pty.fork()
    if pid == 0:
        os.chdir(tmp_path)
        os.environ["UWB_DATA_DIR"] = str(tmp_path / "data")
        os.environ["COLUMNS"] = "120"
        os.execv(sys.executable, [sys.executable, str(ROOT / "deploy/run_site.py"), "--duration", "9",
                                  "--no-web", "--listen", f"tcp/127.0.0.1:{_port()}"])
    out, done = b"", (0, 0)
    try:
        out = _read_all(fd, time.monotonic() + 90)
    finally:
        done = _reap(pid, 15)
        if done == (0, 0):                   # still running: stop it (and its nodes), then kill it
            os.killpg(pid, 2)
            if _reap(pid, 5) == (0, 0):
                os.kill(pid, 9)
                os.waitpid(pid, 0)
    assert done[0] == pid and os.waitstatus_to_exitcode(done[1]) == 0
    text = out.decode(errors="replace")
    assert "robots" in text and "fixes/s" in text and "victims:" in text, text[-2000:]
    assert "\x1b[" in text                               # cursor movement: the table redraws in place
    assert "| anchors alive" not in text                 # not the plain line
    assert "Traceback" not in text, text[-3000:]


def _reap(pid: int, timeout: float) -> tuple[int, int]:
    """``os.waitpid(pid, WNOHANG)`` polled until the child exits or ``timeout`` s pass."""
    return wait_for(lambda: (lambda d: d if d != (0, 0) else None)(os.waitpid(pid, os.WNOHANG)), timeout,
                    0.1) or (0, 0)


def _read_all(fd: int, deadline: float) -> bytes:
    out = b""
    while time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 1.0)
        if r:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
    return out
