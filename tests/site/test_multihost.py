"""The site across hosts: network namespaces made by the test (one for the anchors, one for
the robot, one for the command center), joined by veth links to a bridge, a router on each
host meshed with the others (deploy/router.py).  The command center's link is cut for 20 s
and healed: the robot goes on fixing with its anchors meanwhile, both sides notice, and
after the heal every fix the robot produced is in the database (fetched from its journal).
Skipped, saying why, where namespaces cannot be made (no root, no ``ip``)."""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import pytest

from robot.journal import Journal
from tests.site.conftest import ROOT, SC, Procs, wait_for

HOSTS = {"a": "10.77.0.1", "r": "10.77.0.2", "c": "10.77.0.3"}


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


@contextmanager
def namespaces():
    tag = uuid.uuid4().hex[:5]
    ns = {h: f"uwb{tag}{h}" for h in HOSTS}
    br = f"br{tag}"
    made = []
    try:
        _ip("link", "add", br, "type", "bridge")
        made.append(("link", br))
        _ip("link", "set", br, "up")
        for h, name in ns.items():
            _ip("netns", "add", name)
            made.append(("netns", name))
            host_end, ns_end = f"v{tag}{h}", f"e{tag}{h}"
            _ip("link", "add", host_end, "type", "veth", "peer", "name", ns_end)
            made.append(("link", host_end))
            _ip("link", "set", ns_end, "netns", name)
            _ip("link", "set", host_end, "master", br)
            _ip("link", "set", host_end, "up")
            _ip("-n", name, "addr", "add", f"{HOSTS[h]}/24", "dev", ns_end)
            _ip("-n", name, "link", "set", ns_end, "up")
            _ip("-n", name, "link", "set", "lo", "up")
        yield ns, {h: f"v{tag}{h}" for h in HOSTS}
    finally:
        for kind, name in reversed(made):
            _ip(kind, "del", name, check=False)


def _can_make_namespaces() -> str | None:
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    probe = f"uwbprobe{uuid.uuid4().hex[:4]}"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"ip netns add failed: {r.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


WHY = _can_make_namespaces()


def on(ns: str) -> tuple[str, ...]:
    """The prefix that runs a process on host ``ns``."""
    return ("ip", "netns", "exec", ns)


def _journal_len(path: Path) -> int:
    j = Journal(path)
    try:
        return len(j.all())
    finally:
        j.close()


@pytest.mark.skipif(WHY is not None, reason=f"no network namespaces here: {WHY}")
def test_a_site_over_three_hosts_survives_a_cut_link(tmp_path):
    with namespaces() as (ns, veth):
        hosts = Procs(tmp_path)

        def run_on(host: str, name: str, args: list[str]):
            return hosts.start(name, args, on(ns[host]))
        try:
            ep = {h: f"tcp/{ip}:7447" for h, ip in HOSTS.items()}
            for h in HOSTS:
                others = sum((["--connect", ep[o]] for o in HOSTS if o != h), [])
                run_on(h, f"router-{h}", [str(ROOT / "deploy/router.py"), "--listen", ep[h], *others])
            assert wait_for(lambda: all("router up" in hosts.log(f"router-{h}") for h in HOSTS), 15)
            db = tmp_path / "cc.sqlite"
            jpath = tmp_path / "robot.journal.sqlite"
            run_on("c", "cc", ["-m", "command_center", "--db", str(db), "--connect", ep["c"]])
            for a in SC.anchors:
                run_on("a", f"anchor-{a.id}", ["-m", "anchors", "--id", a.id, "--lat", repr(a.lat_deg),
                                                        "--lon", repr(a.lon_deg), "--alt", repr(a.alt_m),
                                                        "--pulse", str(a.pulse), "--connect", ep["a"]])
            run_on("r", "robot", ["-m", "robot", "--journal", str(jpath), "--connect", ep["r"]])

            def stored() -> int:
                try:
                    with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=2) as con:
                        return int(con.execute("SELECT COUNT(*) FROM fixes").fetchone()[0])
                except sqlite3.Error:
                    return 0
            assert wait_for(lambda: stored() > 30, 60), hosts.log("robot") + hosts.log("cc")
            # cut the command center's host off for 20 s
            n_journal = _journal_len(jpath)
            _ip("link", "set", veth["c"], "down")
            t_cut = time.monotonic()
            time.sleep(20)
            during = stored()
            _ip("link", "set", veth["c"], "up")
            t_heal = time.monotonic()
            assert wait_for(lambda: stored() > during, 30), hosts.log("cc")
            first = time.monotonic() - t_heal
            # the robot went on with its anchors while the command center was away
            assert _journal_len(jpath) > n_journal + 150
            # fixes stored again, the 20 s fetched from the robot's journal
            assert wait_for(lambda: stored() > during + 150, 40), hosts.log("cc")
            recovery = time.monotonic() - t_heal
            # the fetch stores page by page and logs once its last page is in
            assert wait_for(lambda: "fetched" in hosts.log("cc"), 30), hosts.log("cc")
            j = Journal(jpath)
            try:
                rows = j.all()
            finally:
                j.close()
            last = max(e for e, _, _ in rows) - 5

            def complete():
                want = {e for e, k, _ in rows if k == "fix" and e <= last}
                with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=2) as con:
                    got = {e for (e,) in con.execute("SELECT epoch FROM fixes")}
                return want <= got
            assert wait_for(complete, 30), hosts.log("cc")
            print(f"link cut {t_heal - t_cut:.0f} s; the first fix stored {first:.1f} s after the heal, the "
                  f"20 s of the outage fetched by {recovery:.1f} s")
        finally:
            hosts.stop_all()
