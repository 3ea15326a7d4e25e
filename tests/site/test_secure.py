"""The secured profile (common/edge/secure.py, run_site.py --secure): TLS, a user and
password per node, Zenoh access control, on a real router."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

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


def test_the_default_site_runs_secured_and_finds_its_victims(tmp_path):
    port = free_port()
    out = subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "--duration", "80", "--listen",
                          f"tcp/127.0.0.1:{port}", "--secure", str(tmp_path / "secure"), "--db",
                          str(tmp_path / "cc.sqlite"), "--logdir", str(tmp_path / "logs"), "--status-every", "10"],
                         capture_output=True, text=True, timeout=200, cwd=tmp_path,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"router on tls/127.0.0.1:{port}" in out.stdout
    final = json.loads([ln for ln in out.stdout.splitlines() if ln.startswith('{"final"')][-1])["final"]
    truth = [b.position for b in SC.scene.bodies]
    found = [v["enu_m"][:2] for v in final["victims"]]
    assert len(found) == len(truth), final
    for t in truth:
        assert min(((f[0] - t[0]) ** 2 + (f[1] - t[1]) ** 2) ** 0.5 for f in found) < 0.3, final
    # nothing was refused in the site's own traffic
    logs = "".join(p.read_text() for p in (tmp_path / "logs").glob("*.log"))
    assert "Unable to connect" not in logs
