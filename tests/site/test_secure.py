"""The secured profile (common/edge/secure.py, run_site.py --secure): TLS, a user and
password per node, Zenoh access control, on a real router."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from common.edge import keys
from common.edge.bus import BusUnreachable, open_session
from common.edge.codec import encode
from common.edge.messages import Control, TxEvent
from common.edge.secure import make_profile
from tests.site.conftest import ROOT, SC, SITE, free_port, wait_for


@pytest.fixture
def profile(tmp_path):
    port = free_port()
    files = make_profile(tmp_path / "secure", SC, endpoint=f"tls/127.0.0.1:{port}")
    router = zenoh.open(zenoh.Config.from_file(str(files["router"])))
    yield files
    router.close()


def _open(files, who):
    return open_session(zenoh.Config.from_file(str(files[who])))


def test_keys_and_passwords_are_private(profile):
    folder = profile["router"].parent
    for name in ("ca.key", "router.key", "users.txt", "cc.json5", "anchor-A1.json5"):
        assert oct(os.stat(folder / name).st_mode & 0o777) == "0o600", name
    users = (folder / "users.txt").read_text().split()
    assert {u.split(":")[0] for u in users} >= {"anchor-A1", "anchor-A5", "robot-R1", "cc", "operator", "rescuer"}


def test_a_client_without_credentials_is_refused(profile):
    conf = json.loads(profile["rescuer"].read_text())
    del conf["transport"]["auth"]
    anonymous = profile["router"].parent / "anonymous.json5"
    anonymous.write_text(json.dumps(conf))
    with pytest.raises(BusUnreachable):
        open_session(zenoh.Config.from_file(str(anonymous)))
    conf = json.loads(profile["rescuer"].read_text())
    conf["transport"]["auth"]["usrpwd"]["password"] = "wrong"
    anonymous.write_text(json.dumps(conf))
    with pytest.raises(BusUnreachable):
        open_session(zenoh.Config.from_file(str(anonymous)))
    # and a plain TCP client finds nothing at all
    port = json.loads(profile["rescuer"].read_text())["connect"]["endpoints"][0].rsplit(":", 1)[1]
    with pytest.raises(BusUnreachable):
        open_session(zenoh.Config.from_json5(json.dumps({"mode": "client",
                                                         "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]}})))


def test_forbidden_puts_are_dropped_before_they_reach_a_robot(profile):
    robot, a1, rescuer = _open(profile, "robot-R1"), _open(profile, "anchor-A1"), _open(profile, "rescuer")
    a2 = _open(profile, "anchor-A2")
    got = []
    sub = robot.declare_subscriber(keys.tx(SITE), lambda s: got.append(str(s.key_expr)))
    controls = []
    sub2 = a2.declare_subscriber(keys.control(SITE, "A2"), lambda s: controls.append(1))
    time.sleep(0.5)
    ev = encode(TxEvent(anchor_id="A1", seq=0, epoch=1, t_tx_ns=10**8))
    a1.put(keys.tx(SITE, "A1"), ev)                  # its own key: delivered
    a1.put(keys.tx(SITE, "A2"), ev)                  # another anchor's: dropped
    rescuer.put(keys.tx(SITE, "A3"), ev)             # a rescuer may only query
    a1.put(keys.control(SITE, "A2"), encode(Control(cmd="stop")))       # only the operator stops anchors
    robot.put(keys.control(SITE, "A2"), encode(Control(cmd="stop")))
    assert wait_for(lambda: got, 3)
    time.sleep(0.5)
    assert got == [keys.tx(SITE, "A1")]
    assert controls == []
    op = _open(profile, "operator")
    op.put(keys.control(SITE, "A2"), encode(Control(cmd="stop")))
    assert wait_for(lambda: controls, 3)
    for x in (sub, sub2):
        x.undeclare()
    for s in (robot, a1, a2, rescuer, op):
        s.close()


def _site_map_asks_for_a_login(url: str, profile: Path) -> bool:
    """The secured site map: TLS under the site CA, 401 without a session, the state with one."""
    import ssl
    import urllib.error
    import urllib.request
    ctx = ssl.create_default_context(cafile=str(profile / "ca.pem"))
    try:
        urllib.request.urlopen(url + "api/state", context=ctx, timeout=5)
        return False
    except urllib.error.HTTPError as e:
        if e.code != 401:
            return False
    except OSError:
        return False
    pw = dict(line.split() for line in (profile / "web_login.txt").read_text().splitlines())["rescuer"]

    class Keep(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *a, **kw):
            return None
    opener = urllib.request.build_opener(urllib.request.HTTPSHandler(context=ctx), Keep())
    try:
        opener.open(url + "login", data=f"user=rescuer&password={pw}".encode(), timeout=5)
        return False
    except urllib.error.HTTPError as e:
        cookie = e.headers.get("Set-Cookie", "").split(";")[0]
    req = urllib.request.Request(url + "api/state", headers={"Cookie": cookie})
    with opener.open(req, timeout=5) as r:
        return r.status == 200 and "robots" in json.loads(r.read())


def test_the_default_site_runs_secured_and_finds_its_victims(tmp_path):
    port, web = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, str(ROOT / "deploy/run_site.py"), "--duration", "80", "--listen",
                             f"tcp/127.0.0.1:{port}", "--secure", str(tmp_path / "secure"), "--db",
                             str(tmp_path / "cc.sqlite"), "--logdir", str(tmp_path / "logs"), "--status-every", "10",
                             "--web-listen", f"127.0.0.1:{web}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        # the site map, over TLS with a login (the launcher hands the command center the profile's files)
        assert wait_for(lambda: (tmp_path / "secure" / "web_login.txt").exists(), 30, 0.2)
        assert wait_for(lambda: _site_map_asks_for_a_login(f"https://127.0.0.1:{web}/", tmp_path / "secure"),
                        40, 1.0)
        stdout, _ = proc.communicate(timeout=200)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stdout
    assert f"site map: https://127.0.0.1:{web}/" in stdout
    assert f"router on tls/127.0.0.1:{port}" in stdout
    final = json.loads([ln for ln in stdout.splitlines() if ln.startswith('{"final"')][-1])["final"]
    truth = [b.position for b in SC.scene.bodies]
    found = [v["enu_m"][:2] for v in final["victims"]]
    assert len(found) == len(truth), final
    for t in truth:
        assert min(((f[0] - t[0]) ** 2 + (f[1] - t[1]) ** 2) ** 0.5 for f in found) < 0.3, final
    # the robot's real-time status passed the access control to the command center, whose robots
    # reply the launcher's status lines show
    assert re.search(r"R1: [\d.]+ fixes/s.*, (keeps up|OVERLOADED) \(busy \d+ %, lost [\d.]+ %\)", stdout), stdout
    # nothing was refused in the site's own traffic
    logs = "".join(p.read_text() for p in (tmp_path / "logs").glob("*.log"))
    assert "Unable to connect" not in logs
