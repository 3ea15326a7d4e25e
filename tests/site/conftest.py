"""Multi-process site fixtures: a real Zenoh router on a free loopback port, real node processes."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from common.edge import keys
from common.edge.bus import make_config
from common.edge.codec import DecodeError, decode, decode_map
from common.edge.messages import Fix
from common.edge.scenario import default_scenario

ROOT = Path(__file__).resolve().parents[2]
SITE = "demo"
SC = default_scenario()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout: float, every: float = 0.05):
    """Poll ``pred`` until it returns a truthy value or the deadline passes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(every)
    return pred()


class Procs:
    """Child processes that are always reaped."""

    def __init__(self, logdir: Path):
        self.logdir = logdir
        self.items: dict[str, subprocess.Popen] = {}

    def start(self, name: str, args: list[str], prefix: tuple[str, ...] = ()) -> subprocess.Popen:
        """``python *args`` (after ``prefix``: ``ip netns exec NS`` runs it on another host)."""
        log = open(self.logdir / f"{name}.log", "ab")
        # nodes' default records (a robot's journal) stay in the test's folder
        env = dict(os.environ, PYTHONPATH=str(ROOT), UWB_DATA_DIR=str(Path(self.logdir) / "data"))
        p = subprocess.Popen([*prefix, sys.executable, *args], stdout=log, stderr=subprocess.STDOUT, cwd=str(self.logdir),
                             env=env, start_new_session=True)
        log.close()
        self.items[name] = p
        return p

    def log(self, name: str) -> str:
        return (self.logdir / f"{name}.log").read_text(errors="replace")

    def stop_all(self):
        for p in self.items.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for p in self.items.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture
def router():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    session = zenoh.open(make_config(mode="router", listen=[ep]))
    yield ep
    session.close()


@pytest.fixture
def client(router):
    s = zenoh.open(make_config(mode="client", connect=[router]))
    yield s
    s.close()


@pytest.fixture
def procs(tmp_path):
    pr = Procs(tmp_path)
    yield pr
    pr.stop_all()


def anchor_args(a, ep, extra=()):
    return ["-m", "anchors", "--id", a.id, "--lat", repr(a.lat_deg), "--lon", repr(a.lon_deg),
            "--alt", repr(a.alt_m), "--pulse", str(a.pulse), "--connect", ep, *extra]


class FixWatch:
    """Collects the fixes published on the bus."""

    def __init__(self, session):
        self.fixes: list[Fix] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.fix(SITE), self._on)

    def _on(self, sample):
        try:
            f = decode(sample.payload.to_bytes(), Fix)
        except DecodeError:
            return                      # the garbage a test puts on the fix key
        with self.lock:
            self.fixes.append(f)

    def since(self, n: int) -> list[Fix]:
        with self.lock:
            return list(self.fixes[n:])

    def count(self) -> int:
        with self.lock:
            return len(self.fixes)

    def wait_without(self, anchor_id: str, count: int, timeout: float) -> bool:
        """At least ``count`` new fixes that do not use ``anchor_id`` within ``timeout`` s."""
        n = self.count()
        return bool(wait_for(lambda: len([f for f in self.since(n) if anchor_id not in f.anchors]) >= count,
                             timeout))


def query(client, what):
    """A command center queryable's answer (None if none answered)."""
    reps = [r for r in client.get(keys.cc(SITE, what), timeout=2.0) if r.ok is not None]
    return decode_map(reps[0].ok.payload.to_bytes()) if reps else None


@dataclass
class Site:
    """A running default site: router endpoint, a client session, the node processes, the fixes."""

    router: str
    client: object
    procs: Procs
    watch: FixWatch
    db: Path


@contextmanager
def running_site(logdir: Path):
    """The default site's command center, anchors and robot on a fresh loopback router,
    up once the robot has published ten fixes; every process is reaped at the end."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(make_config(mode="router", listen=[ep]))
    client = zenoh.open(make_config(mode="client", connect=[ep]))
    procs = Procs(logdir)
    try:
        watch = FixWatch(client)
        db = logdir / "cc.sqlite"
        procs.start("cc", ["-m", "command_center", "--db", str(db), "--connect", ep])
        for a in SC.anchors:
            procs.start(f"anchor-{a.id}", anchor_args(a, ep))
        procs.start("robot", ["-m", "robot", "--report-every", "2", "--connect", ep])
        assert wait_for(lambda: watch.count() >= 10, 30), procs.log("robot")
        yield Site(ep, client, procs, watch, db)
    finally:
        procs.stop_all()
        client.close()
        router.close()


@pytest.fixture(scope="module")
def shared_site(tmp_path_factory):
    """One running site for the tests that only observe it."""
    with running_site(tmp_path_factory.mktemp("shared_site")) as site:
        yield site


@pytest.fixture
def site(tmp_path):
    """A running site of its own, for a test that kills, stops or changes nodes."""
    with running_site(tmp_path) as s:
        yield s
