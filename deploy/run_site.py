#!/usr/bin/env python3
"""Launch a whole UWB rescue site, and change its membership at run time.

    python deploy/run_site.py [SCENARIO.toml] [--duration S] [--listen EP] [--zenohd PATH]
    python deploy/run_site.py add-anchor --id A5 --lat 48.39805 --lon -4.50296 --alt 52.9 [--pulse 4]
    python deploy/run_site.py remove-anchor --id A5

``run`` (the default) validates the scenario (the embedded default when none is
given), starts a Zenoh router (a Python session in router mode, or the zenohd
given with ``--zenohd``), then the command center, every anchor and every robot
as separate processes.  It prints the site's status every two seconds,
restarts a node that dies unexpectedly (with a backoff, and says so), and stops
everything on Ctrl-C or after ``--duration`` seconds, leaving no process behind.
Node logs go to ``--logdir``.

``add-anchor`` runs one more anchor in the foreground, connected to the running
site; ``remove-anchor`` tells an anchor to stop and waits until it has left.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from common.edge import keys  # noqa: E402
from common.edge.bus import LEASE_MS, Declarations, make_config, open_session, reports_unreachable  # noqa: E402
from common.edge.codec import DecodeError, decode, decode_map, encode  # noqa: E402
from common.edge.messages import Control, Fix, IntegrityWarning, Truth  # noqa: E402
from common.edge.detector_file import load_detector  # noqa: E402
from common.edge.node_util import DefaultsHelp, node_scenario, number_arg  # noqa: E402
from common.edge.scenario import BUILTIN, ScenarioError  # noqa: E402
from common.edge.runs import data_dir, new_run, resume_run  # noqa: E402
from common.edge.secure import make_profile, web_users  # noqa: E402
from common.edge.status import plain_line, status_table  # noqa: E402
from command_center.web import parse_listen  # noqa: E402

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_WEB = "127.0.0.1:8470"


class Child:
    """A supervised node process."""

    def __init__(self, name: str, cmd: list[str], logdir: Path):
        self.name, self.cmd, self.logdir = name, cmd, logdir
        self.proc: subprocess.Popen | None = None
        self.restarts = 0
        self.next_start = 0.0
        self.done = False

    def start(self) -> None:
        log = open(self.logdir / f"{self.name}.log", "ab")
        self.proc = subprocess.Popen(self.cmd, stdout=log, stderr=subprocess.STDOUT, cwd=str(ROOT),
                                     start_new_session=True)
        log.close()

    def poll(self, now: float, say) -> None:
        if self.done:
            return
        if self.proc is None:
            if now >= self.next_start:
                self.start()
            return
        rc = self.proc.poll()
        if rc is None:
            return
        if rc == 0:
            say(f"{self.name} exited cleanly; not restarting")
            self.done = True
            return
        delay = min(2.0 ** self.restarts, 30.0)
        self.restarts += 1
        say(f"{self.name} died (exit code {rc}); restarting in {delay:.0f} s (restart {self.restarts})")
        self.proc = None
        self.next_start = now + delay

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass

    def reap(self, deadline: float) -> None:
        if self.proc is None:
            return
        try:
            self.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait()


def node_commands(sc, scenario_path: Path | None, endpoint: str, db: Path,
                  detector_model: Path | None = None, secure: Path | None = None, run_id: str | None = None,
                  web: str | None = None, front_end: str | None = None) -> list[tuple[str, list[str]]]:
    py = [sys.executable, "-m"]
    scen = ["--scenario", str(scenario_path)] if scenario_path else []
    det = ["--detector-model", str(detector_model)] if detector_model else []

    def via(identity: str) -> list[str]:
        # the secured profile: each node its own credentials (and the TLS endpoint they name)
        return ["--config", str(secure / f"{identity}.json5")] if secure else ["--connect", endpoint]
    conn = via("cc")
    run = ["--run-id", run_id] if run_id else []
    site_map = [] if web is None else ["--web-listen", web] + (
        ["--web-tls", str(secure / "router.pem"), str(secure / "router.key"),
         "--web-users", str(secure / "web_users.txt")] if secure else [])
    out = [("cc", py + ["command_center", *scen, "--db", str(db), *run, *site_map, *conn])]
    for a in sc.anchors:
        out.append((f"anchor-{a.id}", py + ["anchors", *scen, "--id", a.id, "--lat", repr(a.lat_deg),
                                             "--lon", repr(a.lon_deg), "--alt", repr(a.alt_m),
                                             "--pulse", str(a.pulse), "--gps-sigma", repr(a.gps_sigma_m),
                                             *(["--slot", str(a.slot)] if a.slot is not None else []),
                                             *via(f"anchor-{a.id}")]))
    for r in sc.robots:
        out.append((f"robot-{r.id}", py + ["robot", *scen, "--id", r.id, "--publish-truth", *det,
                                           *(["--front-end", front_end] if front_end else []),
                                           "--journal", str(journal_path(db, r.id)), *via(f"robot-{r.id}")]))
    return out


def journal_path(db: Path, robot_id: str) -> Path:
    """Where a robot of this run keeps its journal: beside the command center's database."""
    return db.parent / f"{db.stem}.robot-{robot_id}.journal.sqlite"


def open_records(args, sc, scenario_path) -> str:
    """Settle where this launch's records go (``args.db``, ``args.logdir``, absolute: nodes run
    from the project folder) and mark the database with the run's id; the run id, or ValueError."""
    from command_center.store import Store
    if args.db is not None:
        args.db = args.db.resolve()
        args.db.parent.mkdir(parents=True, exist_ok=True)
        if args.resume is not None:
            if not args.db.exists():
                raise ValueError(f"--resume: no database {args.db}")
            want = args.resume or None
        else:
            want = args.run_id or time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + f"-{sc.site_id}"
            if args.db.exists():
                probe = Store(args.db)
                have, n = probe.run_id, probe.counts()
                probe.close()
                if have != want and any(n):
                    raise ValueError(f"database {args.db} holds run {have!r} ({n[0]} fixes): give --resume to "
                                     f"go on with it, or another --db (or none: each run gets its own folder)")
        st = Store(args.db, want)
        run_id = st.run_id
        st.close()
        args.logdir = (args.logdir or args.db.parent / "logs").resolve()
    else:
        root = data_dir(args.data_dir)
        paths = (resume_run(root, args.resume or None, sc.site_id) if args.resume is not None
                 else new_run(root, sc.site_id, args.run_id, None if scenario_path is None else str(scenario_path)))
        run_id = paths.run_id
        args.db = paths.db
        args.logdir = (args.logdir or paths.logdir).resolve()
    args.logdir.mkdir(parents=True, exist_ok=True)
    return run_id


def web_address(listen: str, may_move: bool) -> str:
    """``HOST:PORT`` the command center will serve the map on: port 0 becomes a free port, and
    so does the default port when it is taken (another site running); a port the user chose
    that is taken is an error."""
    host, port = parse_listen(listen)
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as sk:
        try:
            sk.bind((host, port))
        except OSError as exc:
            if not may_move:
                raise ValueError(f"--web-listen {listen}: {exc.strerror}; give another HOST:PORT "
                                 f"(port 0: any free one) or --no-web") from None
            sk.bind((host, 0))
        port = sk.getsockname()[1]
    return f"[{host}]:{port}" if fam == socket.AF_INET6 else f"{host}:{port}"


def start_router(listen: str, zenohd: str | None, secure: Path | None = None):
    """A router: zenohd if given, else a Python session in router mode (returned to close later);
    in the secured profile, with its TLS listener, users and access control."""
    if zenohd:
        extra = ["--config", str(secure / "router.json5")] if secure else ["--listen", listen]
        proc = subprocess.Popen([zenohd, *extra, "--no-multicast-scouting"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        return proc, None
    if secure:
        conf = zenoh.Config.from_file(str(secure / "router.json5"))
        conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
        return None, zenoh.open(conf)
    return None, zenoh.open(make_config(mode="router", listen=[listen]))


def run(argv) -> int:
    ap = argparse.ArgumentParser(
        prog="run_site.py", description="Launch a UWB rescue site: a Zenoh router, the command center, "
        "every anchor and robot of the scenario as processes, and a live status.",
        formatter_class=DefaultsHelp,
        epilog="Change a running site: 'run_site.py add-anchor --id ID --lat DEG --lon DEG --alt M --pulse N' "
               "runs one more anchor in the foreground (see 'run_site.py add-anchor --help'); "
               "'run_site.py remove-anchor --id ID' stops one (see 'run_site.py remove-anchor --help'). "
               "Ask for the victims: 'python -m command_center query victims'.")
    ap.add_argument("scenario", nargs="?", type=Path, help="scenario TOML, or a built-in site: "
                    + ", ".join(sorted(BUILTIN)) + " (default: default, the paper's room)")
    ap.add_argument("--duration", type=number_arg(0, None, "--duration", open_lo=True), help="stop after this many seconds (default: until Ctrl-C)")
    ap.add_argument("--listen", default=DEFAULT_LISTEN, help="router endpoint")
    ap.add_argument("--zenohd", help="use this zenohd binary as the router (default: a Python router)")
    g = ap.add_argument_group("the run's records (each launch is a new run, in its own folder)")
    g.add_argument("--data-dir", type=Path, help="where runs live (default: $UWB_DATA_DIR, else "
                   "$XDG_STATE_HOME/uwb-rescue, else ~/.local/state/uwb-rescue)")
    g.add_argument("--run-id", help="the new run's id (default: UTC start time and site id)")
    g.add_argument("--resume", nargs="?", const="", metavar="RUN_ID",
                   help="resume a run (the newest of this site if no id is given): its database and journals")
    g.add_argument("--db", type=Path, help="this command-center database instead of the run folder's")
    g.add_argument("--logdir", type=Path, help="node logs here instead of the run folder's logs/")
    w = ap.add_argument_group("site map")
    w.add_argument("--web-listen", default=DEFAULT_WEB, metavar="HOST:PORT",
                   help="serve the live site map here (loopback by default; port 0: any free port)")
    w.add_argument("--no-web", action="store_true", help="no site map")
    ap.add_argument("--plain", action="store_true", help="status as plain lines even on a terminal")
    ap.add_argument("--status-every", type=number_arg(0, None, "--status-every", open_lo=True), default=2.0,
                    help="seconds between status lines")
    ap.add_argument("--detector-model", type=Path,
                    help="detector model JSON for every robot (bench/detection.py --write-model; "
                         "default: the shipped one)")
    ap.add_argument("--front-end", choices=("inline", "process"), default="inline",
                    help="where each robot's emulated radio synthesizes its captures: inline in the robot's "
                         "process (default) or in a process of its own beside it (robot --front-end)")
    ap.add_argument("--secure", type=Path, metavar="DIR",
                    help="the secured profile: TLS, a user and password per node and Zenoh access control, "
                         "from the profile in DIR (made there on first use, for --listen's port over TLS; "
                         "docs/integrity.md)")
    args = ap.parse_args(argv)
    try:
        sc = node_scenario(args.scenario)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return 2
    print(f"site {sc.site_id}: {sc.site_timing.describe()}", flush=True)
    for w in sc.warnings():
        print(f"warning: {w}", flush=True)
    if args.detector_model:
        try:                              # a bad model fails here, not in every robot
            load_detector(args.detector_model)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        args.detector_model = args.detector_model.resolve()
    scenario_path = None if args.scenario is None else (
        args.scenario if str(args.scenario) in BUILTIN and not args.scenario.exists() else args.scenario.resolve())
    try:
        run_id = open_records(args, sc, scenario_path)
        web_url = None if args.no_web else web_address(args.web_listen, args.web_listen == DEFAULT_WEB)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.resume is None:
        for r in sc.robots:
            # a new run: the robots start with empty journals (a robot the launcher restarts
            # within the run, or a resumed run, keeps its own)
            for suffix in ("", "-wal", "-shm"):
                Path(str(journal_path(args.db, r.id)) + suffix).unlink(missing_ok=True)
    print(f"run {run_id}: database {args.db}, logs {args.logdir}/", flush=True)
    site = sc.site_id
    stopping = {"flag": False}

    def on_signal(*_):
        stopping["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    def say(msg: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)

    if args.secure:
        args.secure = args.secure.resolve()
        if not (args.secure / "router.json5").exists():
            port = args.listen.rsplit(":", 1)[-1]
            try:
                make_profile(args.secure, sc, endpoint=f"tls/127.0.0.1:{port}")
            except (ValueError, OSError) as exc:
                print(f"error: cannot make the secured profile in {args.secure}: {exc}", file=sys.stderr)
                return 2
            print(f"secured profile written to {args.secure}/ (clients: --config {args.secure}/<identity>.json5; "
                  f"rescuers: {args.secure}/rescuer.json5)", flush=True)
        args.listen = json.loads(zenoh.Config.from_file(str(args.secure / "router.json5"))
                                 .get_json("listen/endpoints"))[0]
    try:
        router_proc, router = start_router(args.listen, args.zenohd, args.secure)
    except Exception as exc:
        print(f"error: cannot start the router on {args.listen}: {exc}", file=sys.stderr)
        return 2
    say(f"site {site}: router on {args.listen}; {len(sc.anchors)} anchors, {len(sc.robots)} robot(s), "
        f"{sc.timing.mode} at {sc.timing.rate_hz:g} Hz; logs in {args.logdir}/")
    if web_url is not None:
        if args.secure:
            web_users(args.secure)
        shown_url = f"{'https' if args.secure else 'http'}://{web_url}/"
        login = f" (log in as rescuer or operator: {args.secure}/web_login.txt)" if args.secure else ""
        if parse_listen(web_url)[0] not in ("127.0.0.1", "localhost", "::1"):
            reach = "  -- not loopback: reachable from other hosts"
        else:
            reach = "" if args.secure else "  (loopback only; --web-listen HOST:PORT to serve other hosts)"
        say(f"site map: {shown_url}{login}{reach}")
    else:
        shown_url = None
    children = [Child(n, c, args.logdir) for n, c in node_commands(sc, scenario_path, args.listen, args.db,
                                                                    args.detector_model, args.secure, run_id,
                                                                    web_url, args.front_end)]
    fixes: dict[str, list] = {r.id: [] for r in sc.robots}
    truths: dict[tuple[str, int], list] = {}
    errors: dict[str, list] = {r.id: [] for r in sc.robots}
    monitor = zenoh.open(zenoh.Config.from_file(str(args.secure / "operator.json5")) if args.secure
                         else make_config(mode="client", connect=[args.listen]))
    alive_anchors: set[str] = set()

    def on_fix(sample):
        try:
            f = decode(sample.payload.to_bytes(), Fix)
        except DecodeError:
            return
        fixes.setdefault(f.robot_id, []).append(time.monotonic())
        t = truths.pop((f.robot_id, f.epoch), None)
        if t is not None:
            errors.setdefault(f.robot_id, []).append(sum((a - b) ** 2 for a, b in zip(f.enu_m, t)) ** 0.5)

    def on_truth(sample):
        try:
            t = decode(sample.payload.to_bytes(), Truth)
        except DecodeError:
            return
        truths[(t.robot_id, t.epoch)] = list(t.enu_m)
        if len(truths) > 1000:
            truths.pop(next(iter(truths)))

    def on_alive(sample):
        try:
            aid = keys.parse_alive(str(sample.key_expr))[2]
        except ValueError:
            return
        (alive_anchors.discard if sample.kind == zenoh.SampleKind.DELETE else alive_anchors.add)(aid)

    held: dict[str, dict[str, str]] = {}         # robot -> anchor -> kind, from the integrity warnings
    recent_warnings: list[str] = []

    def on_warning(sample):
        try:
            w = decode(sample.payload.to_bytes(), IntegrityWarning)
        except DecodeError:
            return
        say(f"integrity warning from {w.robot_id}: anchor {w.anchor_id or '-'} {w.kind}: {w.detail}")
        recent_warnings.append(f"{time.strftime('%H:%M:%S')} {w.robot_id}: anchor {w.anchor_id or '-'} "
                               f"{w.kind}: {w.detail}")
        del recent_warnings[:-20]
        if w.anchor_id:
            (held.setdefault(w.robot_id, {}).__setitem__(w.anchor_id, w.kind) if w.excluded
             else held.setdefault(w.robot_id, {}).pop(w.anchor_id, None))

    realtime: dict[str, dict] = {}               # robot -> its last real-time status (the cc's robots reply)

    def realtime_from(rows: list) -> None:
        for r in rows:
            if not isinstance(r, dict) or r.get("busy") is None:
                continue
            was = realtime.get(r["robot_id"], {}).get("overloaded", False)
            realtime[r["robot_id"]] = {k: r[k] for k in ("busy", "lost_fraction", "overloaded")}
            if r["overloaded"] != was:
                what = (f"cannot keep up: lost {100 * r['lost_fraction']:.1f} % of its epochs, main thread busy "
                        f"{100 * r['busy']:.0f} % (its log says what to change)" if r["overloaded"]
                        else "keeps up again")
                say(f"robot {r['robot_id']} {what}")
                recent_warnings.append(f"{time.strftime('%H:%M:%S')} {r['robot_id']}: {what}")
                del recent_warnings[:-20]

    decl = Declarations()
    decl.add(monitor.declare_subscriber(keys.truth(site), on_truth))
    decl.add(monitor.declare_subscriber(keys.warning(site), on_warning))
    decl.add(monitor.declare_subscriber(keys.fix(site), on_fix))
    decl.add(monitor.liveliness().declare_subscriber(keys.alive_all(site, "anchor"), on_alive, history=True))
    t0 = time.monotonic()
    last_status = t0
    summary = {}
    known_anchors = {a.id for a in sc.anchors}
    live = None
    if sys.stdout.isatty() and not args.plain:
        # a table that redraws in place; the launcher's messages scroll above it
        from rich.console import Console
        from rich.live import Live
        console = Console()
        live = Live(console=console, auto_refresh=False, transient=False)
        live.start()

        def say(msg: str) -> None:          # noqa: F811  (on a terminal: above the table)
            console.print(f"[{time.strftime('%H:%M:%S')}] {msg}", markup=False, highlight=False)
    try:
        while not stopping["flag"]:
            now = time.monotonic()
            for ch in children:
                ch.poll(now, say)
            if args.duration and now - t0 >= args.duration:
                break
            if now - last_status >= args.status_every:
                last_status = now
                vic = []
                for rep in monitor.get(keys.cc(site, "victims"), timeout=0.5):
                    if rep.ok is not None:
                        try:
                            vic = decode_map(rep.ok.payload.to_bytes()).get("victims", [])
                        except DecodeError:
                            pass
                for rep in monitor.get(keys.cc(site, "robots"), timeout=0.5):
                    if rep.ok is not None:
                        try:
                            realtime_from(decode_map(rep.ok.payload.to_bytes()).get("robots", []))
                        except (DecodeError, KeyError, TypeError):
                            pass
                known_anchors |= alive_anchors
                robots = []
                for rid, ts in fixes.items():
                    err = errors.get(rid, [])[-20:]
                    robots.append({"id": rid, "fixes_per_s": len([x for x in ts if x > now - 5]) / 5,
                                   "error_mm": 1000 * sorted(err)[len(err) // 2] if err else None,
                                   "held_out": dict(held.get(rid, {})), "realtime": realtime.get(rid)})
                    del ts[:-200]                  # 20 s at 10 Hz: the window needs 5 s
                    del errors.get(rid, [])[:-200]
                snap = {"t_s": now - t0, "site": site, "run_id": run_id, "url": shown_url,
                        "anchors": {a: a in alive_anchors for a in sorted(known_anchors)}, "robots": robots,
                        "victims": vic, "warnings": list(recent_warnings)}
                summary = {"victims": vic, "alive_anchors": sorted(alive_anchors), "run_id": run_id,
                           "held_out": {r: dict(sorted(h.items())) for r, h in held.items() if h}}
                if live is not None:
                    live.update(status_table(snap, sc.timing.rate_hz), refresh=True)
                else:
                    say(plain_line(snap))
            time.sleep(0.05)
    finally:
        if live is not None:
            live.stop()
        say("stopping the site")
        for ch in children:
            ch.stop()
        deadline = time.monotonic() + 5
        for ch in children:
            ch.reap(deadline)
        decl.close()
        monitor.close()
        if router is not None:
            router.close()
        if router_proc is not None:
            router_proc.terminate()
            router_proc.wait(5)
    if summary:
        print(json.dumps({"final": summary}, indent=None))
    say("stopped")
    return 0


def add_anchor(argv) -> int:
    from anchors.node import main as anchor_main
    ap = argparse.ArgumentParser(prog="run_site.py add-anchor", add_help=False)
    ap.add_argument("--connect", action="append")
    known, rest = ap.parse_known_args(argv)
    # with --config (the secured profile's anchor-<id>.json5) the file names the endpoint
    conn = known.connect or ([] if any(a == "--config" or a.startswith("--config=") for a in rest)
                             else [DEFAULT_LISTEN])
    return anchor_main(rest + sum((["--connect", c] for c in conn), []), prog="run_site.py add-anchor",
                       hint="the anchor runs in the foreground: Ctrl-C here, or 'run_site.py remove-anchor "
                            "--id ID' from another terminal, stops it")


@reports_unreachable
def remove_anchor(argv) -> int:
    ap = argparse.ArgumentParser(prog="run_site.py remove-anchor", description="Stop an anchor of a running site.",
                                 formatter_class=DefaultsHelp)
    ap.add_argument("--id", required=True, help="the anchor's id")
    ap.add_argument("--site", help="site id (default: the scenario's)")
    ap.add_argument("--scenario", type=Path, help="site scenario (default: embedded)")
    ap.add_argument("--connect", action="append", help=f"router endpoint (default {DEFAULT_LISTEN})")
    ap.add_argument("--config", type=Path, help="a Zenoh client configuration (the secured profile's "
                                                "operator.json5: only the operator may stop an anchor)")
    ap.add_argument("--timeout", type=number_arg(0, None, "--timeout", open_lo=True), default=5.0,
                    help="seconds to wait for it to leave")
    args = ap.parse_args(argv)
    try:
        sc = node_scenario(args.scenario)
        site = args.site or sc.site_id
        alive_key = keys.alive(site, "anchor", args.id)
    except (ScenarioError, ValueError) as exc:
        print(exc, file=sys.stderr)
        return 2
    conf = zenoh.Config.from_file(str(args.config)) if args.config and not args.connect else \
        make_config(mode="client", connect=args.connect or [DEFAULT_LISTEN])
    with open_session(conf) as s:
        if not [r for r in s.liveliness().get(alive_key, timeout=1.0) if r.ok is not None]:
            print(f"error: no anchor {args.id!r} is alive on site {site!r}", file=sys.stderr)
            return 1
        s.put(keys.control(site, args.id), encode(Control(cmd="stop")))
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            if not [r for r in s.liveliness().get(alive_key, timeout=0.5) if r.ok is not None]:
                print(f"anchor {args.id} removed from site {site}")
                return 0
            time.sleep(0.1)
    print(f"error: anchor {args.id} did not leave within {args.timeout:g} s", file=sys.stderr)
    return 1


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "add-anchor":
        return add_anchor(argv[1:])
    if argv and argv[0] == "remove-anchor":
        return remove_anchor(argv[1:])
    if argv and argv[0] == "run":
        argv = argv[1:]
    return run(argv)


if __name__ == "__main__":
    sys.exit(main())
