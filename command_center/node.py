"""Command-center process (``python -m command_center``) and its query client.

    python -m command_center [--run-id ID | --resume [ID] | --db FILE] [--web] [zenoh options]
    python -m command_center query victims|robots|anchors|warnings [--json]
    python -m command_center export --format geojson|kml|csv --out FILE [--run ID | --db FILE]

Subscribes to every robot's fixes and detections and to the anchors'
announcements, stores them in SQLite (WAL), fuses detections into victims
(:mod:`common.detection.fusion`), and answers the queryables ``uwb/<site>/cc/victims``,
``.../robots`` and ``.../anchors`` with msgpack maps.  On start it rebuilds its
state from the database, then asks each live robot for what it missed.  Its
records belong to one run (:mod:`common.edge.runs`); with ``--web`` it serves the
live site map (:mod:`command_center.web`).
"""

from __future__ import annotations

import argparse
import json
import logging
import ssl
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import zenoh

from command_center.intake import Intake, Limits, refusal
from command_center.localizer import Localizer
from common.estimation.integrity import moved
from command_center.export import FORMATS, export
from command_center.store import RunMismatch, Store
from command_center.view import SiteView, export_data, status_fields
from command_center.web import LiveHub, WebMap, load_users, parse_listen
from common.edge.runs import check_run_id, data_dir, find_run, new_run, resume_run
from common.edge import keys
from common.edge.bus import Inbox, add_zenoh_args, BusUnreachable, node_session, reports_unreachable
from common.edge.codec import DecodeError, decode, decode_keyed, decode_map, encode_map
from common.edge.geodesy import enu_to_wgs84
from common.edge.messages import (AnchorOut, Announce, Detection, Fix, IntegrityWarning, RobotOut, RobotStatus,
                                  VictimOut, WarningOut)
from common.edge.status import realtime_words
from common.edge.node_util import (GPS_MINUS_UTC_S, DefaultsHelp, StopFlag, gps_now_ns, node_scenario, number_arg,
                                   setup_logging)
from common.edge.scenario import ScenarioError


def _reply(model) -> dict:
    """One entry of a query reply: the validated model's fields (the map itself carries no version)."""
    return model.model_dump(mode="json", exclude={"v"})


class State:
    """Latest robot fixes and anchors, and the victims, rebuilt from the store on start.

    Victim localization runs in a :class:`~command_center.localizer.Localizer`
    child process that reads the stored detections itself; this process only
    stores, asks for a pass, and swaps in the answer.  The last answer is kept
    in the database too, so that a restarted command center serves victims at
    once, before its first pass over the restored detections finishes.
    """

    def __init__(self, scenario, store: Store, view: SiteView | None = None):
        self.sc = scenario
        self.view = view or SiteView(scenario, store.run_id)
        self.origin = scenario.origin_()
        self.store = store
        self.robots: dict[str, tuple[Fix, int]] = {}
        self.anchors: dict[str, Announce] = {}
        self.lock = threading.Lock()
        self._victims: dict = {"victims": []}
        self._dirty = True
        self.localizer: Localizer | None = None
        self.pinned: set[str] = set()           # live anchors whose first announcement stands
        self._heard: set[str] = set()           # anchors announced on the bus in this run (not restored)
        self.warnings: list[IntegrityWarning] = []
        self.anchor_warning: dict[str, str] = {}
        self.status: dict[str, RobotStatus] = {}    # each robot's last real-time status (not stored)
        self._alive_anchors: set[str] = set()
        for (p,) in store.warnings():
            self._warning(decode(p, IntegrityWarning))
        for (p,) in store.anchors():
            a = decode(p, Announce)
            self.anchors[a.anchor_id] = a
        for (p,) in store.fixes():
            self._fix(decode(p, Fix), live=False)
        snap = store.victims()
        if snap is not None:
            try:
                self._victims = decode_map(snap)
            except DecodeError as exc:      # recomputed by the first localization pass
                logging.getLogger("cc").warning("stored victims unreadable (%s); waiting for a pass", exc)

    def _fix(self, f: Fix, detections: dict | None = None, live: bool = True) -> None:
        prev = self.robots.get(f.robot_id)
        n = (prev[1] if prev else 0) + 1
        if prev is None or f.epoch >= prev[0].epoch:
            self.robots[f.robot_id] = (f, n)
        else:
            self.robots[f.robot_id] = (prev[0], n)
        # a fix restored from the store says nothing of whether its robot is alive: the
        # liveliness tokens do (a live fix does)
        self.view.fix(f, detections or {}, {a: a_.enu_m for a, a_ in self.anchors.items()}, n, live,
                      time.time() if live else None, live=live)

    def add_epoch(self, robot_id: str, epoch: int, ep) -> tuple[bool, int]:
        """An epoch from the intake (:class:`command_center.intake.Epoch`): its fix and detections
        stored in one transaction."""
        fix = None if ep.fix is None else (ep.fix[0].t, ep.fix[1], ep.fix[0].t_tx_ns, gps_now_ns())
        dets = [(aid, d.t, payload) for aid, (d, payload) in sorted(ep.detections.items())]
        with self.lock:
            got_fix, n = self.store.add_epoch(robot_id, epoch, fix, dets)
            if got_fix:
                self._fix(ep.fix[0], {aid: d for aid, (d, _) in ep.detections.items()})
        if n:
            self._dirty = True
        return got_fix, n

    def add_anchor(self, a: Announce, payload: bytes, alive: bool) -> str | None:
        """An announcement; while the anchor is alive the first one stands, and one that moves
        it (a forgery, or a second node on its id) is refused: returns why."""
        with self.lock:
            known = self.anchors.get(a.anchor_id)
            if alive and known is not None and known.anchor_id in self.pinned:
                off = moved(known.enu_m, known.gps_sigma_m, a.enu_m, a.gps_sigma_m)
                if off is not None:
                    return (f"it moves live anchor {a.anchor_id} by {off[0]:.2f} m (its GPS sigmas allow "
                            f"{off[1]:.2f} m); the first announcement stands")
                if a.pulse_index != known.pulse_index:
                    return f"it changes live anchor {a.anchor_id}'s pulse; the first announcement stands"
                return None
            self.anchors[a.anchor_id] = a
            self._heard.add(a.anchor_id)
            if alive:
                self.pinned.add(a.anchor_id)
            self.store.put_anchor(a.anchor_id, payload)
        return None

    def anchor_alive(self, aid: str) -> None:
        """The anchor's liveliness token came: an announcement heard on the bus before it (its
        first one often is) stands from now on, as one heard after it does; one restored
        from the store does not (it may be a previous run's)."""
        with self.lock:
            if aid in self._heard and aid in self.anchors:
                self.pinned.add(aid)

    def anchor_left(self, aid: str) -> None:
        with self.lock:
            self.pinned.discard(aid)
            self._heard.discard(aid)

    def add_warning(self, w: IntegrityWarning, payload: bytes) -> bool:
        with self.lock:
            if not self.store.add_warning(w.robot_id, w.t, w.anchor_id, w.kind, payload):
                return False
            self._warning(w)
        self.view.warnings(self.warnings_map()["warnings"])
        return True

    def _warning(self, w: IntegrityWarning) -> None:
        self.warnings.append(w)
        del self.warnings[:-500]
        if w.anchor_id:
            self.anchor_warning[w.anchor_id] = "" if w.kind == "cleared" else f"{w.robot_id}: {w.kind}: {w.detail}"

    def warnings_map(self) -> dict:
        with self.lock:
            return {"warnings": [_reply(WarningOut(robot_id=w.robot_id, t=w.t, anchor_id=w.anchor_id, kind=w.kind,
                                                   excluded=w.excluded, detail=w.detail))
                                 for w in self.warnings]}

    def victims(self) -> dict:
        """The latest victim estimates (queries answer at once, from the last pass)."""
        with self.lock:
            return self._victims

    @property
    def last_duration_s(self) -> float:
        return 0.0 if self.localizer is None else self.localizer.last_duration_s

    def start_localizer(self, lo, hi) -> None:
        """A fresh worker (at start, or after one died): it reads every stored detection.  It
        knows the site's plan (its walls and doors), as the robots and the map do."""
        self.localizer = Localizer(self.store.path, lo, hi, walls=self.sc.scene.plan().wall_rows())
        self._dirty = True

    def refresh(self) -> bool:
        """Ask for a localization pass if detections arrived since the last one."""
        if self.localizer is None or not self._dirty or self.localizer.busy:
            return False
        self._dirty = False
        if not self.localizer.request():
            self._dirty = True
            return False
        return True

    def collect(self, timeout: float = 0.0) -> bool:
        """Swap in the result of a finished pass; True if there was one."""
        if self.localizer is None:
            return False
        vs = self.localizer.poll(timeout)
        if vs is None:
            return False
        out = []
        for v in vs:
            lat, lon, alt = enu_to_wgs84(np.asarray(v["enu_m"]), self.origin)
            out.append(_reply(VictimOut(lat_deg=lat, lon_deg=lon, alt_m=alt, **v)))
        data = {"victims": out}
        with self.lock:
            self._victims = data
            self.store.put_victims(encode_map(data), time.time(), self.localizer.n_links)
        self.view.victims(out)
        self.view.set_evidence(self.localizer.evidence)
        return True

    # --- the site map's documents (command_center.web) ---
    def web_site(self) -> dict:
        return self.view.site()

    def web_state(self) -> dict:
        return self.view.state(self.victims()["victims"], self.warnings_map()["warnings"])

    def web_evidence(self) -> dict:
        return self.view.evidence_doc()

    def web_export(self, fmt: str) -> tuple[bytes, str, str]:
        anchors = self.anchors_map(self.alive_anchors())["anchors"]
        victims = self.victims()["victims"]
        # the fixes on a read-only connection of the web thread's own: ingest goes on meanwhile
        return export(export_data(self.store.fix_payloads_readonly(), self.store.run_id, victims, anchors), fmt)

    def alive_anchors(self) -> set[str]:
        return set(self._alive_anchors)

    def push_anchors(self, alive_anchors: set[str]) -> None:
        """Tell the map about every anchor (it sends only what changed)."""
        self._alive_anchors = set(alive_anchors)
        for a in self.anchors_map(alive_anchors)["anchors"]:
            self.view.anchor(a, a["alive"])

    def add_status(self, st: RobotStatus) -> bool:
        """A robot's real-time status; True if it changed whether the robot keeps up (the
        first status of a robot counts as a change only when it is an overload)."""
        with self.lock:
            prev = self.status.get(st.robot_id)
            if prev is not None and st.t < prev.t:
                return False                    # an older one, late
            self.status[st.robot_id] = st
        self.view.robot_status(st.robot_id, status_fields(st))
        return st.overloaded != (False if prev is None else prev.overloaded)

    def robots_map(self, alive_robots: set[str]) -> dict:
        with self.lock:
            return {"robots": [_reply(RobotOut(robot_id=rid, epoch=f.epoch, t=f.t, enu_m=f.enu_m,
                                               lat_deg=f.lat_deg, lon_deg=f.lon_deg, alt_m=f.alt_m, fixes=n,
                                               anchors=f.anchors, alive=rid in alive_robots,
                                               **status_fields(self.status.get(rid))))
                               for rid, (f, n) in sorted(self.robots.items())]}

    def anchors_map(self, alive_anchors: set[str]) -> dict:
        with self.lock:
            return {"anchors": [_reply(AnchorOut(anchor_id=a.anchor_id, lat_deg=a.lat_deg, lon_deg=a.lon_deg,
                                                 alt_m=a.alt_m, enu_m=a.enu_m, pulse_index=a.pulse_index,
                                                 alive=a.anchor_id in alive_anchors,
                                                 warning=self.anchor_warning.get(a.anchor_id, "")))
                                for a in sorted(self.anchors.values(), key=lambda a: a.anchor_id)]}


DEFAULT_WEB = "127.0.0.1:8470"


def _run_args(p: argparse.ArgumentParser, verb: str) -> None:
    g = p.add_argument_group("which run (default: a new run in the data dir)" if verb == "serve" else "which run")
    g.add_argument("--data-dir", type=Path, help="where runs live (default: $UWB_DATA_DIR, else "
                   "$XDG_STATE_HOME/uwb-rescue, else ~/.local/state/uwb-rescue)")
    g.add_argument("--run-id", "--run", dest="run_id", help="the run: " + (
        "a new run of this id, or this run resumed if it exists" if verb == "serve" else
        "its id (default: the newest run)"))
    if verb == "serve":
        g.add_argument("--resume", nargs="?", const="", metavar="RUN_ID",
                       help="resume a run (the newest if no id is given) instead of starting a new one")
    g.add_argument("--db", type=Path, help="this database file instead of a run folder")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m command_center", formatter_class=DefaultsHelp,
                                description="The site's command center: stores what the robots publish, fuses "
                                            "their detections into victims, answers queries, serves the site map.")
    sub = p.add_subparsers(dest="cmd", metavar="{query,export}")
    q = sub.add_parser("query", help="ask a running command center", formatter_class=DefaultsHelp,
                       description="Ask a running command center (victims, robots, anchors or warnings).")
    q.add_argument("what", choices=list(keys.CC_QUERIES))
    q.add_argument("--json", action="store_true", help="print JSON instead of a table")
    q.add_argument("--site", default=None, help="site id (default: the scenario's)")
    q.add_argument("--scenario", type=Path, help="site scenario (default: embedded)")
    q.add_argument("--timeout", type=number_arg(0, None, "--timeout", open_lo=True), default=3.0,
                   help="seconds to wait for an answer")
    add_zenoh_args(q)
    e = sub.add_parser("export", help="write a run's victims, tracks and anchors for GIS tools",
                       formatter_class=DefaultsHelp,
                       description="Write a run's victims, robot tracks and anchors (WGS84) as GeoJSON, KML or "
                                   "CSV, from its database (no site needs to run).")
    e.add_argument("--format", required=True, choices=list(FORMATS), help="file format")
    e.add_argument("--out", required=True, type=Path, help="the file to write ('-': standard output)")
    e.add_argument("--scenario", type=Path, help="site scenario (default: embedded)")
    _run_args(e, "export")
    p.add_argument("--scenario", type=Path, help="site scenario (default: embedded)")
    _run_args(p, "serve")
    w = p.add_argument_group("site map")
    w.add_argument("--web", action="store_true", help=f"serve the live site map on {DEFAULT_WEB}")
    w.add_argument("--web-listen", metavar="HOST:PORT", help="serve the site map here (implies --web; "
                   "loopback unless you give another address)")
    w.add_argument("--web-tls", nargs=2, type=Path, metavar=("CERT", "KEY"), help="serve it over TLS")
    w.add_argument("--web-users", type=Path, metavar="FILE", help="ask for a login: 'user:pbkdf2_sha256$...' "
                   "lines (the secured profile's web_users.txt)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    add_zenoh_args(p)
    return p


def open_run(args, site: str, scenario: str | None = None) -> Store:
    """The database the arguments name (a new run by default): a :class:`Store`, or ValueError
    saying why not."""
    if args.db is not None:
        args.db.parent.mkdir(parents=True, exist_ok=True)
        rid = check_run_id(args.run_id) if args.run_id else None
        new_id = f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{site}"
        return Store(args.db, rid, new_run_id=new_id)
    root = data_dir(args.data_dir)
    resume = getattr(args, "resume", None)
    if resume is not None:
        paths = resume_run(root, resume or None, site)
    elif args.run_id and (root / "runs" / check_run_id(args.run_id)).is_dir():
        paths = resume_run(root, args.run_id)
    else:
        paths = new_run(root, site, args.run_id, scenario)
    return Store(paths.db, paths.run_id)


def export_cmd(args) -> int:
    try:
        sc = node_scenario(args.scenario)
        if args.db is None:
            paths = find_run(data_dir(args.data_dir), args.run_id)
            db = paths.db
        else:
            db = args.db
        if not Path(db).exists():
            raise ValueError(f"no database {db}")
        store = Store(db, args.run_id if args.db is not None else None)
    except (ScenarioError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        view = SiteView(sc, store.run_id)
        state = State(sc, store, view)
        anchors = state.anchors_map(set())["anchors"]
        for a in anchors:
            a.pop("alive")
        body, _, _ = export(export_data([bytes(p) for (p,) in store.fixes()], store.run_id,
                                        state.victims()["victims"], anchors), args.format)
    finally:
        store.close()
    if str(args.out) == "-":
        sys.stdout.write(body.decode())
    else:
        args.out.write_bytes(body)
        print(f"run {store.run_id}: wrote {args.out} ({args.format})")
    return 0


def _utc(t_gps: float) -> str:
    """A message's time (GPS seconds: the nodes' clock) as UTC ISO 8601, to the second."""
    return datetime.fromtimestamp(t_gps - GPS_MINUS_UTC_S, timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _ago(dt: float) -> str:
    """An age a person reads: "12 s ago", "3 min ago", "2 h ago"."""
    if dt < 0:
        return "in the future"
    if dt < 120:
        return f"{dt:.0f} s ago"
    if dt < 7200:
        return f"{dt / 60:.0f} min ago"
    return f"{dt / 3600:.0f} h ago"


def query(args) -> int:
    try:
        sc = node_scenario(args.scenario)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return 2
    site = args.site or sc.site_id
    try:
        with node_session(args) as (session, _):
            replies = [r for r in session.get(keys.cc(site, args.what), timeout=args.timeout) if r.ok is not None]
    except BusUnreachable as exc:
        print(f"error: no command center answered: {exc}", file=sys.stderr)
        return 1
    if not replies:
        print(f"error: no command center answered on {keys.cc(site, args.what)} within {args.timeout:g} s",
              file=sys.stderr)
        return 1
    try:
        data = decode_map(replies[0].ok.payload.to_bytes())
    except DecodeError as exc:
        print(f"error: bad reply: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(data, indent=1))
        return 0
    rows = data.get(args.what, [])
    now = gps_now_ns() / 1e9
    print(f"site {site}, run {data.get('run_id', '?')}: {len(rows)} {args.what}")
    if args.what == "victims":
        print(f"{'id':>3} {'east m':>8} {'north m':>8} {'lat':>12} {'lon':>12} {'sigma m':>8} {'detections':>10} "
              f"{'first seen (UTC)':>20} {'last seen (UTC)':>28}")
        for v in rows:
            print(f"{v['id']:>3} {v['enu_m'][0]:8.2f} {v['enu_m'][1]:8.2f} {v['lat_deg']:12.7f} {v['lon_deg']:12.7f} "
                  f"{v['sigma_m']:8.3f} {v['detections']:10d} {_utc(v['first_seen']):>20} "
                  f"{_utc(v['last_seen']) + ' (' + _ago(now - v['last_seen']) + ')':>28}")
    elif args.what == "robots":
        print(f"{'robot':<8} {'alive':<6} {'last fix (UTC)':>28} {'east m':>8} {'north m':>8} {'fixes':>7} "
              f"{'real time':<32} anchors")
        for r in rows:
            print(f"{r['robot_id']:<8} {str(r['alive']):<6} {_utc(r['t']) + ' (' + _ago(now - r['t']) + ')':>28} "
                  f"{r['enu_m'][0]:8.3f} {r['enu_m'][1]:8.3f} {r['fixes']:7d} {realtime_words(r if r.get('busy') is not None else None):<32} "
                  f"{','.join(r['anchors'])}")
    elif args.what == "warnings":
        print(f"{'time (UTC)':>28} {'robot':<8} {'anchor':<8} {'kind':<15} {'out':<5} detail")
        for w in rows:
            print(f"{_utc(w['t']) + ' (' + _ago(now - w['t']) + ')':>28} {w['robot_id']:<8} {w['anchor_id'] or '-':<8} "
                  f"{w['kind']:<15} {str(w['excluded']):<5} {w['detail']}")
    else:
        print(f"{'anchor':<8} {'alive':<6} {'lat':>12} {'lon':>12} {'alt m':>8} {'pulse':>5} warning")
        for a in rows:
            print(f"{a['anchor_id']:<8} {str(a['alive']):<6} {a['lat_deg']:12.7f} {a['lon_deg']:12.7f} "
                  f"{a['alt_m']:8.2f} {a['pulse_index']:5d} {a.get('warning', '')}")
    return 0


@reports_unreachable
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.cmd == "query":
        return query(args)
    if args.cmd == "export":
        return export_cmd(args)
    log = setup_logging("cc", args.verbose)
    try:
        sc = node_scenario(args.scenario)
        store = open_run(args, sc.site_id, None if args.scenario is None else str(args.scenario))
        web_listen = args.web_listen or (DEFAULT_WEB if args.web or args.web_tls or args.web_users else None)
        if web_listen:
            parse_listen(web_listen)
        users = load_users(args.web_users) if args.web_users else None
        if users is not None and not args.web_tls:
            raise ValueError("--web-users needs --web-tls: a login over plain HTTP would send the password "
                             "in the clear")
    except (ScenarioError, RunMismatch, ValueError, OSError) as exc:
        log.error("%s", exc)
        return 2
    site = sc.site_id
    hub = LiveHub()
    state = State(sc, store, SiteView(sc, store.run_id, hub, secured=users is not None))
    state.start_localizer((0, 0), sc.room.size_m[:2])
    f0, d0 = store.counts()
    log.info("run %s, database %s: restored %d fixes, %d detections, %d victims", store.run_id, store.path, f0,
             d0, len(state.victims()["victims"]))
    web = None
    if web_listen:
        try:
            web = WebMap(state, hub, web_listen, tuple(args.web_tls) if args.web_tls else None, users).start()
            host = parse_listen(web_listen)[0]
            log.info("site map on %s%s", web.url, "" if host in ("127.0.0.1", "localhost", "::1")
                     else " (reachable from other hosts: this address is not loopback)")
        except (OSError, ssl.SSLError) as exc:
            log.error("cannot serve the site map on %s: %s (the command center goes on without it)",
                      web_listen, exc)
    stop = StopFlag()
    inbox = Inbox(50000)
    alive = {"robot": set(), "anchor": set()}
    with node_session(args) as (session, decl):
        decl.add(session.liveliness().declare_token(keys.alive(site, "cc", "cc")))
        decl.add(session.declare_subscriber(keys.fix(site), inbox.callback("fix")))
        decl.add(session.declare_subscriber(keys.detection(site), inbox.callback("detection")))
        decl.add(session.declare_subscriber(keys.announce(site), inbox.callback("announce")))
        decl.add(session.declare_subscriber(keys.warning(site), inbox.callback("warning")))
        decl.add(session.declare_subscriber(keys.status(site), inbox.callback("status")))
        decl.add(session.liveliness().declare_subscriber(keys.alive_all(site), inbox.callback("alive"),
                                                         history=True))
        qbls = {w: decl.add(session.declare_queryable(keys.cc(site, w), handler=zenoh.handlers.FifoChannel(64)))
                for w in keys.CC_QUERIES}

        def serve():
            while not stop.is_set():
                idle = True
                for what, q in qbls.items():
                    try:
                        query_ = q.try_recv()
                    except Exception:
                        return
                    if query_ is None:
                        continue
                    idle = False
                    if what == "victims":
                        data = state.victims()
                    elif what == "robots":
                        data = state.robots_map(set(alive["robot"]))
                    elif what == "warnings":
                        data = state.warnings_map()
                    else:
                        data = state.anchors_map(set(alive["anchor"]))
                    query_.reply(keys.cc(site, what), encode_map(dict(data, run_id=store.run_id)))
                if idle:
                    time.sleep(0.005)

        threading.Thread(target=serve, daemon=True, name="queryables").start()
        for rep in session.get(keys.announce(site), timeout=1.0):
            if rep.ok is not None:
                inbox.callback("announce")(rep.ok)
        backfilled: set[str] = set()
        # the history is fetched from the last epoch stored before the live stream began: live fixes
        # that arrive before the fetch must not move its start past the gap (nor can a record from
        # the future: only fixes transmitted before now count)
        resume = store.last_epochs(gps_now_ns())
        intake = Intake()
        limits = Limits(int(round(1e9 / sc.timing.rate_hz)), (0.0, 0.0, 0.0), tuple(sc.room.size_m))
        n_msgs = 0
        last_refresh = time.monotonic()

        refused_fix: set[tuple[str, int]] = set()      # epochs whose fix was refused: never fetched again
        before_token: dict[str, int] = {}             # robot -> first epoch refused as "not a member"

        def take(rid: str, epoch: int, ep, complete: bool, source: str) -> None:
            state.add_epoch(rid, epoch, ep)
            if not complete and rid in alive["robot"] and (rid, epoch) not in refused_fix:
                # part of the epoch is missing: its history has it
                resume[rid] = min(resume.get(rid, epoch - 1), epoch - 1)
                backfilled.discard(rid)
                log.info("epoch %d of robot %s incomplete (%s); fetching it from its history", epoch, rid, source)

        def offer(tag: str, rec, payload: bytes, members: set[str], source: str) -> None:
            why = refusal(rec, gps_now_ns(), limits, members, set(state.anchors) | set(alive["anchor"]))
            if why is None and tag == "detection" and (rec.robot_id, rec.epoch) in refused_fix:
                why = "its epoch's fix was refused"
            if why is not None:
                if source == "live" and rec.robot_id not in members:
                    # perhaps a robot whose token has not reached us yet: if it turns out to be
                    # a member, what it sent meanwhile is fetched from its journal
                    before_token[rec.robot_id] = min(before_token.get(rec.robot_id, rec.epoch), rec.epoch)
                    if len(before_token) > 1000:
                        before_token.clear()
                if tag == "fix" and rec.robot_id in members:
                    refused_fix.add((rec.robot_id, rec.epoch))
                    if len(refused_fix) > 100000:
                        refused_fix.clear()
                    intake.pending.pop((rec.robot_id, rec.epoch), None)
                raise ValueError(f"refused: {why}")
            now = gps_now_ns()
            ready = intake.offer_fix(rec, payload, now) if tag == "fix" else intake.offer_detection(rec, payload, now)
            if tag == "fix" and source == "live" and rec.prev_fix_epoch >= 0 \
                    and (rec.robot_id, rec.prev_fix_epoch) not in intake.pending \
                    and not store.has_fix(rec.robot_id, rec.prev_fix_epoch):
                # a fix in the chain never came (dropped on the way, or sent while we were
                # stopped): the robot's journal has it
                rid = rec.robot_id
                resume[rid] = min(resume.get(rid, rec.prev_fix_epoch - 1), store.last_epoch(rid, rec.t_tx_ns),
                                  rec.prev_fix_epoch - 1)
                if rid in backfilled:
                    backfilled.discard(rid)
                    log.info("robot %s: the fix of epoch %d never came; fetching from its history", rid,
                             rec.prev_fix_epoch)
            for rid, epoch, ep, complete in ready:
                take(rid, epoch, ep, complete, source)

        while not stop.is_set():
            # localization starts at most every three times its last run time: a third of a core
            if state.collect():
                log.debug("localization: %d victims from %d links in %.2f s", len(state.victims()["victims"]),
                          state.localizer.n_links, state.last_duration_s)
            if not state.localizer.alive():
                log.error("the localization worker died; restarting it")
                state.start_localizer((0, 0), sc.room.size_m[:2])
            # a pass starts at most every three times the last one took: a third of a core
            if time.monotonic() - last_refresh > max(3.0, 3 * state.last_duration_s) and state.refresh():
                last_refresh = time.monotonic()
            for rid, epoch, ep, complete in intake.expire(gps_now_ns()):
                take(rid, epoch, ep, complete, "its fix did not come")
            item = inbox.get(0.05)
            while item is not None:
                tag, key, data, kind = item
                try:
                    if tag == "fix":
                        offer(tag, decode_keyed(data, Fix, key, "robot_id"), data, alive["robot"], "live")
                    elif tag == "detection":
                        offer(tag, decode_keyed(data, Detection, key, "robot_id"), data, alive["robot"], "live")
                    elif tag == "announce":
                        ann = decode_keyed(data, Announce, key, "anchor_id")
                        why = state.add_anchor(ann, data, ann.anchor_id in alive["anchor"])
                        if why is not None:
                            raise ValueError(f"refused: {why}")
                        state.push_anchors(alive["anchor"])
                    elif tag == "warning":
                        w = decode_keyed(data, IntegrityWarning, key, "robot_id")
                        if w.robot_id not in alive["robot"]:
                            raise ValueError(f"refused: robot {w.robot_id!r} is not a live member of the site")
                        if state.add_warning(w, data):
                            (log.info if w.kind == "cleared" else log.warning)(
                                "robot %s: anchor %s %s: %s", w.robot_id, w.anchor_id or "-", w.kind, w.detail)
                            state.push_anchors(alive["anchor"])
                    elif tag == "status":
                        st = decode_keyed(data, RobotStatus, key, "robot_id")
                        if st.robot_id not in alive["robot"]:
                            raise ValueError(f"refused: robot {st.robot_id!r} is not a live member of the site")
                        if state.add_status(st):
                            (log.warning if st.overloaded else log.info)(
                                "robot %s %s: %d of %d epochs lost in %.0f s, an epoch %s ms at p95 of its %.0f ms "
                                "period, main thread busy %.0f %%", st.robot_id,
                                "cannot keep up with the site" if st.overloaded else "keeps up again",
                                st.lost, st.lost + st.processed, st.window_s,
                                "-" if st.epoch_ms_p95 is None else f"{st.epoch_ms_p95:.0f}", 1e3 * st.period_s,
                                100 * st.busy)
                    elif tag == "alive":
                        _, role, nid = keys.parse_alive(key)
                        if role in alive:
                            (alive[role].discard if kind == zenoh.SampleKind.DELETE else alive[role].add)(nid)
                        if role == "anchor" and kind == zenoh.SampleKind.DELETE:
                            state.anchor_left(nid)
                        elif role == "anchor":
                            state.anchor_alive(nid)
                        if role == "anchor":
                            state.push_anchors(alive["anchor"])
                        if role == "robot":
                            state.view.robot_alive(nid, kind != zenoh.SampleKind.DELETE)
                        if role == "robot" and kind == zenoh.SampleKind.DELETE:
                            # what it publishes while out of reach is fetched when it comes back
                            resume[nid] = store.last_epoch(nid, gps_now_ns())
                            backfilled.discard(nid)
                        if role == "robot" and kind != zenoh.SampleKind.DELETE and nid in before_token:
                            # records it sent before its token reached us were refused: fetch them
                            resume[nid] = min(resume.get(nid, 1 << 62), before_token.pop(nid) - 1)
                            backfilled.discard(nid)
                    n_msgs += 1
                except (DecodeError, ValueError) as exc:
                    log.warning("dropped message on %s: %s", key, getattr(exc, "reason", exc))
                item = inbox.get(0.0)
            # fetch what each newly seen robot published while we were away
            for rid in sorted(alive["robot"] - backfilled):
                backfilled.add(rid)
                since = resume.pop(rid, -1)
                got, start, more = 0, since, True
                while more and not stop.is_set():
                    # page by page (the robot's journal answers whole epochs, about 2000 records a page)
                    more = False
                    for rep in session.get(f"{keys.history(site, rid)}?since={start}", timeout=5.0):
                        if rep.ok is None:
                            continue
                        try:
                            if keys.parse_id(str(rep.ok.key_expr)) != rid:
                                raise ValueError(f"a reply on {rep.ok.key_expr} is not robot {rid}'s history")
                            page = decode_map(rep.ok.payload.to_bytes())
                            items = page.get("items", [])
                            last = int(page.get("last", start))
                        except (DecodeError, ValueError, TypeError) as exc:
                            log.warning("bad history reply from %s: %s", rid, exc)
                            continue
                        for item_ in items:
                            try:
                                kind_, payload = item_
                                model = {"fix": Fix, "detection": Detection}.get(kind_)
                                if model is None:
                                    raise ValueError(f"unknown record kind {kind_!r}")
                                rec = decode(payload, model)
                                if rec.robot_id != rid:
                                    raise ValueError(f"a record of robot {rec.robot_id!r} in robot {rid}'s history")
                                offer(kind_, rec, payload, {rid}, "history")
                                got += 1
                            except (DecodeError, ValueError, TypeError) as exc:
                                log.warning("bad history record from %s: %s", rid, getattr(exc, "reason", exc))
                        more = bool(page.get("more")) and last > start
                        start = last
                        break
                if got:
                    log.info("fetched %d messages robot %s published since epoch %d", got, rid, since)
    if web is not None:
        web.close()
    state.localizer.close()
    f1, d1 = store.counts()
    store.close()
    log.info("down: %d fixes, %d detections stored", f1, d1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
