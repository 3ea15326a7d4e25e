"""Robot process (``python -m robot``): receives every live anchor, fixes, detects, publishes.

Discovery: liveliness tokens ``uwb/<site>/alive/anchor/*`` (with history) and the
anchors' announcements (a ``get`` at start, then the subscription).  Each epoch,
once every live announced anchor's transmit event is in (or 60 % of the period
has passed), the emulated front end synthesizes the frames through the channel
and scene and :class:`common.emulation.robot_model.RobotEmulator` estimates from them.
The robot runs in real time (:mod:`robot.schedule`): it reads every message
before it starts an epoch, starts only the newest ready epoch, drops and counts
the ones it cannot start in time, and bounds the work an epoch may spend on
acquisition.  Fixes and per-link detections are published, and kept in a
history that a restarted command center can fetch
(``uwb/<site>/robot/<id>/history?since=E``).
"""

from __future__ import annotations

import argparse
import re
import sqlite3
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from common.edge import keys
from common.edge.bus import Inbox, add_zenoh_args, node_session, reports_unreachable, serve_queries
from common.edge.codec import DecodeError, decode_keyed, encode, encode_map
from common.edge.detector_file import load_detector
from common.edge.geodesy import enu_to_wgs84
from common.edge.messages import AnchorTruth, Announce, Detection, Fix, IntegrityWarning, RobotStatus, Truth, TxEvent
from common.edge.node_util import StopFlag, gps_now_ns, node_scenario, number_arg, setup_logging
from common.emulation.robot_model import AnchorView, CoefficientPulse
from common.edge.scenario import ScenarioError
from common.estimation.integrity import AnchorIntegrity
from common.edge.runs import data_dir
from robot.front_end import FrontEndProcess
from robot.journal import Journal
from robot.schedule import EpochScheduler, LoadMeter

HISTORY_PAGE = 2000        # records per history reply at most
JOURNAL_RETENTION_S = 900  # the journal keeps 15 minutes of epochs
_INTEGER = re.compile(r"-?[0-9]{1,18}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uwb-robot", description="A rescue robot with an emulated UWB receiver.")
    p.add_argument("--scenario", type=Path, help="site scenario; default: embedded")
    p.add_argument("--id", help="robot id (default: the scenario's first robot)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--publish-truth", action="store_true", help="emulator only: publish the true pose")
    p.add_argument("--detector-model", type=Path,
                   help="detector model JSON (bench/detection.py --write-model); default: the shipped one")
    p.add_argument("--journal", type=Path,
                   help="the robot's record of what it published (SQLite; it survives a restart and answers "
                        "the history queryable); default: <data dir>/journals/<site>-robot-<id>.journal.sqlite "
                        "(the data dir: $UWB_DATA_DIR, else ~/.local/state/uwb-rescue)")
    p.add_argument("--front-end", choices=("inline", "process"), default="inline",
                   help="where the emulated radio front end synthesizes the captures: inline in the "
                        "robot's process, in its idle time (default), or in a process of its own beside "
                        "the receiver, as the hardware records while the processor works (takes the "
                        "synthesis off the receiver's core: for machines with cores to spare)")
    p.add_argument("--report-every", type=number_arg(0, 3600, "--report-every", open_lo=True), default=10.0,
                   help="seconds between the robot's reports in its log: what became of its epochs, and its "
                        "real-time margin (an epoch's processing time against the period, the share of the "
                        "time its main thread is on a core, the epochs lost); a window that lost over 1 %% of "
                        "its epochs is logged as a warning (default 10)")
    p.add_argument("-v", "--verbose", action="store_true")
    add_zenoh_args(p)
    return p


def history_params(params) -> tuple[int, int]:
    """``(since, limit)`` of a history query's parameters (a mapping of strings): ``since``
    an epoch (default -1: everything), ``limit`` 1..HISTORY_PAGE records; anything else
    falls back to the defaults (a query's text is another node's input)."""
    def number(name: str, default: int) -> int:
        try:
            text = params.get(name)
        except Exception:
            return default
        # ASCII digits only: str.isdigit() takes "³", and int() takes neither it nor control characters
        if not isinstance(text, str) or not _INTEGER.fullmatch(text):
            return default
        return int(text)
    since = max(number("since", -1), -1)
    return since, min(max(number("limit", HISTORY_PAGE), 1), HISTORY_PAGE)


class AnchorTable:
    """Anchors known from announcements, which are alive, and which the integrity
    checks (:class:`common.estimation.integrity.AnchorIntegrity`) let the robot use."""

    def __init__(self, scenario, integrity: AnchorIntegrity):
        self.sc = scenario
        self.ann: dict[str, Announce] = {}
        self.alive: set[str] = set()
        self.integrity = integrity
        # the emulated physics: scenario anchors stand where the scenario puts them, an
        # anchor with an emulated fault where its AnchorTruth says, any other where it says
        self.truth = {a.id: scenario.anchor_enu(a) for a in scenario.anchors}
        self.fault_truth: dict[str, AnchorTruth] = {}
        self.slot_ns: dict[str, int] = {}

    def view(self, aid: str) -> AnchorView:
        a = self.ann[aid]
        pulse = CoefficientPulse(a.pulse_coefficients, a.pulse_order, a.pulse_knot_s)
        pinned = self.integrity.position(aid)
        enu = np.asarray(a.enu_m, float) if pinned is None else pinned
        ft = self.fault_truth.get(aid)
        true = np.asarray(ft.enu_m, float) if ft is not None else self.truth.get(aid, enu)
        return AnchorView(aid, enu, true, pulse, a.code_seed, a.tx_gain,
                          true_tx_offset_s=0.0 if ft is None else ft.clock_offset_ns * 1e-9,
                          slot=self.slot_ns.get(aid))

    def live(self) -> list[str]:
        return sorted(self.alive & set(self.ann))

    def usable(self, t_s: float) -> list[str]:
        return self.integrity.admitted(t_s, self.live())

    def held_out(self, t_s: float) -> list[tuple[str, str]]:
        """``(anchor, kind)`` of the live anchors the integrity checks hold out."""
        return [(a, r[0]) for a in self.live() if (r := self.integrity.reason(t_s, a)) is not None]


class RobotNode:
    """One robot process's state: what it knows of the anchors, its epochs, what it published."""

    def __init__(self, sc, spec, emu, log, session, decl, publish_truth: bool, journal: Journal):
        self.sc, self.spec, self.emu, self.log = sc, spec, emu, log
        self.site = sc.site_id
        self.origin = sc.origin_()
        self.simultaneous = sc.timing.mode == "simultaneous"
        self.integrity = AnchorIntegrity(sc.site_volume(), emu.links_needed, emu.params.range_sigma_m)
        self.table = AnchorTable(sc, self.integrity)
        self.n_warnings = 0
        self.period_ns = int(round(1e9 / sc.timing.rate_hz))
        self.schedule = EpochScheduler(self.period_ns)
        self.meter = LoadMeter(self.period_ns, time.monotonic(), time.thread_time(), self.schedule.counts)
        self.need = 3                                   # the robot knows its antenna height
        self.journal = journal
        self.prev_fix_epoch = journal.last_epoch()      # the chain goes on across restarts
        self.t_start_ns: int | None = None
        self.n_fix = self.n_nofix = 0
        self.prepared_epoch, self.last_epoch = None, -1
        k = keys
        self.pub_fix = decl.add(session.declare_publisher(k.fix(self.site, spec.id)))
        self.pub_det = decl.add(session.declare_publisher(k.detection(self.site, spec.id)))
        self.pub_warn = decl.add(session.declare_publisher(k.warning(self.site, spec.id)))
        self.pub_status = decl.add(session.declare_publisher(k.status(self.site, spec.id)))
        self.pub_truth = decl.add(session.declare_publisher(k.truth(self.site, spec.id))) if publish_truth else None

    # -- messages ---------------------------------------------------------------------------
    def on_message(self, tag: str, key: str, data: bytes, kind) -> None:
        """One inbox item; a bad one is logged with its key and dropped."""
        now = gps_now_ns() / 1e9
        try:
            if tag == "alive":
                self._on_alive(keys.parse_alive(key)[2], kind == zenoh.SampleKind.DELETE)
            elif tag == "announce":
                ann = decode_keyed(data, Announce, key, "anchor_id")
                if ann.site != self.site:
                    raise DecodeError("Announce", f"site {ann.site!r} is not {self.site!r}")
                if ann.anchor_id not in self.table.ann:
                    self.log.info("anchor %s announced at ENU %s", ann.anchor_id, np.round(ann.enu_m, 3))
                if ann.anchor_id not in self.table.alive or self.integrity.position(ann.anchor_id) is None:
                    self.table.ann[ann.anchor_id] = ann        # pinned once the anchor is alive
                if ann.anchor_id in self.table.alive:
                    self.warn(self.integrity.announce(now, ann.anchor_id, ann.enu_m, ann.gps_sigma_m,
                                                      (ann.pulse_index, ann.code_seed)))
            elif tag == "tx":
                ev = decode_keyed(data, TxEvent, key, "anchor_id")
                slot = ev.t_tx_ns - ev.epoch * self.period_ns
                if not 0 <= slot < self.period_ns:
                    raise DecodeError("TxEvent", f"transmit time {ev.t_tx_ns} ns is not in epoch {ev.epoch}")
                self.table.slot_ns[ev.anchor_id] = int(slot)
                self.warn(self.integrity.slot(now, ev.anchor_id, int(slot)))
                self.schedule.add(ev.epoch, ev.anchor_id, ev)
            elif tag == "anchor_truth":
                tr = decode_keyed(data, AnchorTruth, key, "anchor_id")
                self.table.fault_truth[tr.anchor_id] = tr
        except (DecodeError, ValueError) as exc:
            self.log.warning("dropped message on %s: %s", key, getattr(exc, "reason", exc))

    def warn(self, events) -> None:
        """Integrity events: each said once in the log and published to the command center."""
        for w in events:
            self.n_warnings += 1
            what = (f"anchor {w.anchor_id}" if w.anchor_id else "anchors") + (" left out of the fixes: "
                                                                              if w.excluded else ": ")
            (self.log.warning if w.kind != "cleared" else self.log.info)("integrity: %s%s (%s)", what, w.detail,
                                                                          w.kind)
            self.pub_warn.put(encode(IntegrityWarning(robot_id=self.spec.id, t=gps_now_ns() / 1e9,
                                                      anchor_id=w.anchor_id, kind=w.kind, excluded=w.excluded,
                                                      detail=w.detail[:500])))

    def _on_alive(self, aid: str, gone: bool) -> None:
        if gone:
            if aid in self.table.alive:
                self.log.info("anchor %s left", aid)
            self.table.alive.discard(aid)
            # a node that comes back on the id is judged afresh: its next announcement is pinned
            self.table.ann.pop(aid, None)
            self.table.fault_truth.pop(aid, None)
            self.table.slot_ns.pop(aid, None)
            self.warn(self.integrity.left(gps_now_ns() / 1e9, aid))
        else:
            if aid not in self.table.alive:
                self.log.info("anchor %s alive", aid)
            self.table.alive.add(aid)
            ann = self.table.ann.get(aid)
            if ann is not None and self.integrity.position(aid) is None:
                self.warn(self.integrity.announce(gps_now_ns() / 1e9, aid, ann.enu_m, ann.gps_sigma_m,
                                                  (ann.pulse_index, ann.code_seed)))

    def answer_history(self, q) -> None:
        """``?since=E&limit=N``: the journal's records after epoch E, whole epochs of at most
        about N records (default and cap: HISTORY_PAGE), and whether more follow."""
        since, limit = history_params(q.parameters)
        rows, more = self.journal.since(since, limit)
        q.reply(keys.history(self.site, self.spec.id),
                encode_map({"items": [[k, p] for _, k, p in rows], "more": more,
                            "last": rows[-1][0] if rows else since}))

    # -- epochs -----------------------------------------------------------------------------
    def step(self) -> bool:
        """Process the newest ready epoch, if any (True if one was processed)."""
        now_s = gps_now_ns() / 1e9
        self.warn(self.integrity.tick(now_s))
        usable = self.table.usable(now_s)
        got = self.schedule.next_epoch(gps_now_ns(), set(usable), self.need)
        if got is None:
            return False
        epoch, evs = got
        self.last_epoch = max(self.last_epoch, epoch)
        ids = [a for a in usable if a in evs]
        if self.t_start_ns is None:
            self.t_start_ns = epoch * self.period_ns
        t_s = (epoch * self.period_ns - self.t_start_ns) / 1e9
        views = [self.table.view(a) for a in ids]
        t_proc = time.perf_counter()
        deadline = self.schedule.work_deadline_ns(epoch)
        out = self.emu.epoch(t_s, views, self.simultaneous, out_of_time=lambda: gps_now_ns() > deadline)
        self.meter.epoch(time.perf_counter() - t_proc)
        if self.emu.front_end is not None:
            self.prepare_next()         # the front-end process makes it while this epoch is published
        res = out.result
        if res.fix is None:
            self.warn(self.integrity.observe(now_s, ids, np.full(len(ids), np.nan), np.zeros(len(ids), bool),
                                             res.all_links_rms_m))
            self.n_nofix += 1
            self.log.debug("epoch %d: no fix (%s)", epoch, res.error)
            return True
        att = [np.nan if ft is None else ft.excess_att_db for ft in res.features]
        self.warn(self.integrity.observe(now_s, ids, res.range_residuals_m, res.used, res.all_links_rms_m, att,
                                         res.fix.position_m[:2]))
        self.publish(epoch, evs[ids[0]].t_tx_ns, ids, views, out)
        self.log.debug("epoch %d: %.1f ms after the first transmission, %.1f ms of processing", epoch,
                       (gps_now_ns() - evs[ids[0]].t_tx_ns) / 1e6, 1e3 * (time.perf_counter() - t_proc))
        return True

    def publish(self, epoch: int, t_tx_ns: int, ids: list[str], views, out) -> None:
        res, spec = out.result, self.spec
        enu = res.fix.position_m
        lat, lon, alt = enu_to_wgs84(enu, self.origin)
        cov = tuple(tuple(float(x) for x in row) for row in res.fix.cov_m2)
        track = None if out.track_m is None else tuple(float(x) for x in out.track_m)
        track_cov = None if out.track_cov_m2 is None else tuple(tuple(float(x) for x in row)
                                                                for row in out.track_cov_m2)
        t_now = gps_now_ns() / 1e9
        records = []                # (kind, payload) in publication order
        for v, ft in zip(views, res.features):
            if ft is None:
                continue
            det = Detection(robot_id=spec.id, t=t_now, epoch=int(epoch), anchor_id=v.anchor_id,
                            anchor_enu_m=tuple(float(x) for x in v.enu_m),
                            # where the robot is tracked (odometry and fixes), else the fix
                            robot_enu_m=track or tuple(float(x) for x in enu), robot_cov_m2=track_cov or cov,
                            excess_att_db=ft.excess_att_db, phase_nl_rad=ft.phase_nl_rad,
                            excess_delay_m=None if np.isnan(ft.excess_delay_m) else ft.excess_delay_m,
                            peak_ratio_db=ft.peak_ratio_db, confidence=ft.confidence,
                            human=ft.reported_human, judged=ft.judged)
            records.append(("detection", encode(det)))
        # the fix last, with the number of detections before it: the command center stores
        # an epoch's fix and detections in one transaction, once the fix is in
        held = self.table.held_out(t_now)
        fix = Fix(robot_id=spec.id, t=t_now, epoch=int(epoch), t_tx_ns=int(t_tx_ns),
                  enu_m=tuple(float(x) for x in enu), lat_deg=lat, lon_deg=lon, alt_m=alt, cov_m2=cov,
                  bias_m=float(res.fix.bias_m), anchors=tuple(a for a, u in zip(ids, res.used) if u),
                  residuals_m=tuple(float(x) for x in res.fix.residuals_m),
                  excluded=tuple(a for a, u in zip(ids, res.used) if not u),
                  excluded_why=tuple(w for w, u in zip(res.why, res.used) if not u) if res.why else (),
                  estimator=self.emu.estimator_name, solver=res.fix.method,
                  track_enu_m=track, track_cov_m2=track_cov, track_event=out.track_event,
                  held_out=tuple(a for a, _ in held), held_out_why=tuple(k for _, k in held),
                  n_detections=len(records), prev_fix_epoch=self.prev_fix_epoch)
        self.prev_fix_epoch = int(epoch)
        records.append(("fix", encode(fix)))
        # on disk first: what is published survives the robot's own SIGKILL
        self.journal.add_epoch(int(epoch), records)
        for k, p in records:
            (self.pub_fix if k == "fix" else self.pub_det).put(p)
        if self.pub_truth is not None:
            self.pub_truth.put(encode(Truth(robot_id=spec.id, epoch=int(epoch),
                                            enu_m=tuple(float(x) for x in out.truth_m))))
        self.n_fix += 1

    def prepare_next(self) -> None:
        """Synthesize the next epoch's capture now (emulator time, not receiver latency): in
        idle time with the front end inline; with the front-end process it is only asked
        for, so also right after each epoch and while other epochs are pending."""
        if self.t_start_ns is None or (self.schedule.pending and self.emu.front_end is None):
            return
        # the epoch after the last one processed; one whose start has passed and whose
        # transmissions are still in flight comes first
        nxt = max(self.last_epoch + 1, gps_now_ns() // self.period_ns)
        usable = self.table.usable(gps_now_ns() / 1e9)
        if nxt != self.prepared_epoch and len(usable) >= self.need:
            self.emu.prepare((nxt * self.period_ns - self.t_start_ns) / 1e9, [self.table.view(a) for a in usable],
                             self.simultaneous)
            self.prepared_epoch = nxt

    def log_margin(self) -> None:
        """Close the real-time margin's window: its line in the log, a warning if the robot
        lost more of its epochs than it may, and its :class:`RobotStatus` on the bus (the main
        thread's CPU time: this is the thread that runs the epochs)."""
        m = self.meter.window(time.monotonic(), time.thread_time(), self.schedule.counts)
        if m.overloaded:
            self.log.warning("%s", m.advice())
        self.log.info("%s", m.text())
        if m.window_s <= 0:
            return
        self.pub_status.put(encode(RobotStatus(robot_id=self.spec.id, t=gps_now_ns() / 1e9,
                                               period_s=m.period_ms / 1e3, **m.fields())))

    def report(self) -> str:
        c = self.schedule.counts
        return (f"{self.n_fix} fixes, {self.n_nofix} epochs without a fix, {c.dropped_late} dropped late, "
                f"{c.dropped_superseded} superseded, {c.too_few_anchors} with too few anchors, "
                f"{self.emu.budget_stops} acquisition searches cut at their deadline, "
                f"{self.emu.clock_refused} fixes kept out of the clock tracking, {self.emu.realigned} captures "
                f"opened again on their code's period, captures prepared ahead used {self.emu.prepared_used} "
                f"missed {self.emu.prepared_missed}; anchors in use "
                f"{self.table.usable(gps_now_ns() / 1e9)}, held out {self.table.held_out(gps_now_ns() / 1e9)}")


@reports_unreachable
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        sc = node_scenario(args.scenario)
    except ScenarioError as exc:
        print(exc, file=sys.stderr)
        return 2
    spec = next((r for r in sc.robots if r.id == args.id), None) if args.id else sc.robots[0]
    if spec is None:
        print(f"error: robot {args.id!r} is not in the scenario", file=sys.stderr)
        return 2
    try:
        detector = load_detector(args.detector_model)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    log = setup_logging(f"robot:{spec.id}", args.verbose)
    if args.detector_model:
        log.info("detector model %s: %d classes, offset %.4g", args.detector_model, len(detector.classes),
                 detector.offset)
    emu = sc.emulator(spec, np.random.default_rng(args.seed), detector)
    # forked before any session or file is opened: the worker holds a copy of the emulator only
    front = FrontEndProcess(emu, log) if args.front_end == "process" else None
    emu.front_end = front
    try:
        return _run(args, sc, spec, emu, log)
    finally:
        if front is not None:
            front.close()


def _run(args, sc, spec, emu, log) -> int:
    site = sc.site_id
    jpath = args.journal or data_dir() / "journals" / f"{site}-robot-{spec.id}.journal.sqlite"
    try:
        jpath.parent.mkdir(parents=True, exist_ok=True)
        journal = Journal(jpath, retention_epochs=int(JOURNAL_RETENTION_S * sc.timing.rate_hz))
    except (OSError, sqlite3.Error) as exc:
        print(f"error: cannot open the journal {jpath}: {exc}", file=sys.stderr)
        return 2
    stop = StopFlag()
    inbox = Inbox(20000)
    with node_session(args) as (session, decl):
        decl.add(session.liveliness().declare_token(keys.alive(site, "robot", spec.id)))
        node = RobotNode(sc, spec, emu, log, session, decl, args.publish_truth, journal)
        log.info("journal %s (last epoch recorded before: %d)", jpath, journal.last_epoch())
        decl.add(session.liveliness().declare_subscriber(keys.alive_all(site, "anchor"), inbox.callback("alive"),
                                                         history=True))
        decl.add(session.declare_subscriber(keys.announce(site), inbox.callback("announce")))
        decl.add(session.declare_subscriber(keys.tx(site), inbox.callback("tx")))
        decl.add(session.declare_subscriber(keys.anchor_truth(site), inbox.callback("anchor_truth")))
        qbl = decl.add(session.declare_queryable(keys.history(site, spec.id),
                                                 handler=zenoh.handlers.FifoChannel(32)))
        threading.Thread(target=serve_queries, args=(qbl, stop, node.answer_history, 0.02), daemon=True,
                         name="history").start()
        for rep in session.get(keys.announce(site), timeout=2.0):
            if rep.ok is not None:
                inbox.callback("announce")(rep.ok)
        log.info("up on site %s, %s mode; path of %d points; front end %s", site, sc.timing.mode, len(spec.path),
                 f"in process {emu.front_end.pid}" if emu.front_end is not None else "inline")
        last_report = time.monotonic()
        while not stop.is_set():
            # every message (membership included) is read before the next epoch starts
            item = inbox.get(0.005)
            while item is not None:
                node.on_message(*item)
                item = inbox.get(0.0)
            if not node.step():
                node.prepare_next()
            if time.monotonic() - last_report > args.report_every:
                log.info("%s", node.report())
                node.log_margin()
                last_report = time.monotonic()
        log.info("down: %s", node.report())
        node.log_margin()
    journal.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
