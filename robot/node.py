"""Robot process (``python -m robot``): receives every live anchor, fixes, detects, publishes.

Discovery: liveliness tokens ``uwb/<site>/alive/anchor/*`` (with history) and the
anchors' announcements (a ``get`` at start, then the subscription).  Each epoch,
once every live announced anchor's transmit event is in (or 60 % of the period
has passed), the emulated front end synthesizes the frames through the channel
and scene and :class:`common.emulation.robot_model.RobotEmulator` estimates from them.
Fixes and per-link detections are published, and kept in a history that a
restarted command center can fetch (``uwb/<site>/robot/<id>/history?since=E``).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import zenoh

from common.edge import keys
from common.edge.bus import Inbox, add_zenoh_args, node_session, serve_queries
from common.edge.codec import DecodeError, decode_keyed, encode, encode_map
from common.edge.detector_file import load_detector
from common.edge.geodesy import enu_to_wgs84
from common.edge.messages import Announce, Detection, Fix, Truth, TxEvent
from common.edge.node_util import StopFlag, gps_now_ns, node_scenario, setup_logging
from common.emulation.robot_model import AnchorView, CoefficientPulse
from common.edge.scenario import ScenarioError

HISTORY = 20000


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uwb-robot", description="A rescue robot with an emulated UWB receiver.")
    p.add_argument("--scenario", type=Path, help="site scenario; default: embedded")
    p.add_argument("--id", help="robot id (default: the scenario's first robot)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--publish-truth", action="store_true", help="emulator only: publish the true pose")
    p.add_argument("--detector-model", type=Path,
                   help="detector model JSON (bench/detection.py --write-model); default: the shipped one")
    p.add_argument("-v", "--verbose", action="store_true")
    add_zenoh_args(p)
    return p


class AnchorTable:
    """Anchors known from announcements, and which are alive."""

    def __init__(self, scenario):
        self.sc = scenario
        self.ann: dict[str, Announce] = {}
        self.alive: set[str] = set()
        self.truth = {a.id: scenario.anchor_enu(a) for a in scenario.anchors}

    def view(self, aid: str) -> AnchorView:
        a = self.ann[aid]
        pulse = CoefficientPulse(a.pulse_coefficients, a.pulse_order, a.pulse_knot_s)
        enu = np.asarray(a.enu_m, float)
        # the front end places scenario anchors at their true position; an anchor
        # added at run time is where it says it is
        return AnchorView(aid, enu, self.truth.get(aid, enu), pulse, a.code_seed, a.tx_gain)

    def usable(self) -> list[str]:
        return sorted(self.alive & set(self.ann))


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
    site = sc.site_id
    emu = sc.emulator(spec, np.random.default_rng(args.seed), detector)
    origin = sc.origin_()
    simultaneous = sc.timing.mode == "simultaneous"
    table = AnchorTable(sc)
    pending: dict[int, dict[str, TxEvent]] = {}
    hist: deque = deque(maxlen=HISTORY)        # (epoch, kind, payload)
    hist_lock = threading.Lock()
    stop = StopFlag()
    inbox = Inbox(20000)
    t_start_ns = None
    need = 3

    with node_session(args) as (session, decl):
        decl.add(session.liveliness().declare_token(keys.alive(site, "robot", spec.id)))
        decl.add(session.liveliness().declare_subscriber(keys.alive_all(site, "anchor"), inbox.callback("alive"),
                                                         history=True))
        decl.add(session.declare_subscriber(keys.announce(site), inbox.callback("announce")))
        decl.add(session.declare_subscriber(keys.tx(site), inbox.callback("tx")))
        pub_fix = decl.add(session.declare_publisher(keys.fix(site, spec.id)))
        pub_det = decl.add(session.declare_publisher(keys.detection(site, spec.id)))
        pub_truth = decl.add(session.declare_publisher(keys.truth(site, spec.id))) if args.publish_truth else None
        qbl = decl.add(session.declare_queryable(keys.history(site, spec.id),
                                                 handler=zenoh.handlers.FifoChannel(32)))

        def answer_history(q):
            try:
                since = int(q.parameters.get("since") or -1)
            except (ValueError, TypeError):
                since = -1
            with hist_lock:
                items = [[k, p] for e, k, p in hist if e > since]
            q.reply(keys.history(site, spec.id), encode_map({"items": items}))

        threading.Thread(target=serve_queries, args=(qbl, stop, answer_history, 0.02), daemon=True,
                         name="history").start()
        for rep in session.get(keys.announce(site), timeout=2.0):
            if rep.ok is not None:
                inbox.callback("announce")(rep.ok)
        log.info("up on site %s, %s mode; path of %d points", site, sc.timing.mode, len(spec.path))
        n_fix, last_report = 0, time.monotonic()
        prepared_epoch, last_epoch = None, -1
        period_ns = int(round(1e9 / sc.timing.rate_hz))
        while not stop.is_set():
            item = inbox.get(0.02)
            while item is not None:
                tag, key, data, kind = item
                if tag == "alive":
                    try:
                        aid = keys.parse_alive(key)[2]
                    except ValueError as exc:
                        log.warning("dropped message on %s: %s", key, exc)
                        item = inbox.get(0.0)
                        continue
                    if kind == zenoh.SampleKind.DELETE:
                        if aid in table.alive:
                            log.info("anchor %s left", aid)
                        table.alive.discard(aid)
                    else:
                        if aid not in table.alive:
                            log.info("anchor %s alive", aid)
                        table.alive.add(aid)
                elif tag == "announce":
                    try:
                        ann = decode_keyed(data, Announce, key, "anchor_id")
                        if ann.site != site:
                            raise DecodeError("Announce", f"site {ann.site!r} is not {site!r}")
                    except (DecodeError, ValueError) as exc:
                        log.warning("dropped message on %s: %s", key, getattr(exc, "reason", exc))
                    else:
                        if ann.anchor_id not in table.ann:
                            log.info("anchor %s announced at ENU %s", ann.anchor_id, np.round(ann.enu_m, 3))
                        table.ann[ann.anchor_id] = ann
                elif tag == "tx":
                    try:
                        ev = decode_keyed(data, TxEvent, key, "anchor_id")
                    except (DecodeError, ValueError) as exc:
                        log.warning("dropped message on %s: %s", key, getattr(exc, "reason", exc))
                    else:
                        pending.setdefault(ev.epoch, {})[ev.anchor_id] = ev
                item = inbox.get(0.0)
            # process complete or overdue epochs, oldest first
            now = gps_now_ns()
            for epoch in sorted(pending):
                evs = pending[epoch]
                usable = [a for a in table.usable() if a in evs]
                complete = set(table.usable()) <= set(evs)
                overdue = now > epoch * period_ns + 0.6 * period_ns
                if not (complete or overdue):
                    break
                del pending[epoch]
                last_epoch = max(last_epoch, epoch)
                if len(usable) < need:
                    continue
                if t_start_ns is None:
                    t_start_ns = epoch * period_ns
                t_s = (epoch * period_ns - t_start_ns) / 1e9
                views = [table.view(a) for a in usable]
                t_proc = time.perf_counter()
                out = emu.epoch(t_s, views, simultaneous)
                res = out.result
                if res.fix is None:
                    log.debug("epoch %d: no fix (%s)", epoch, res.error)
                    continue
                enu = res.fix.position_m
                lat, lon, alt = enu_to_wgs84(enu, origin)
                cov = tuple(tuple(float(x) for x in row) for row in res.fix.cov_m2)
                t_now = gps_now_ns() / 1e9
                used_ids = tuple(a for a, u in zip(usable, res.used) if u)
                fix = Fix(robot_id=spec.id, t=t_now, epoch=int(epoch), t_tx_ns=int(evs[usable[0]].t_tx_ns),
                          enu_m=tuple(float(x) for x in enu), lat_deg=lat, lon_deg=lon, alt_m=alt, cov_m2=cov,
                          bias_m=float(res.fix.bias_m), anchors=used_ids,
                          residuals_m=tuple(float(x) for x in res.fix.residuals_m),
                          excluded=tuple(a for a, u in zip(usable, res.used) if not u),
                          estimator=emu.estimator_name, solver=res.fix.method)
                payload = encode(fix)
                pub_fix.put(payload)
                records = [(int(epoch), "fix", payload)]
                for v, ft in zip(views, res.features):
                    if ft is None:
                        continue
                    det = Detection(robot_id=spec.id, t=t_now, epoch=int(epoch), anchor_id=v.anchor_id,
                                    anchor_enu_m=tuple(float(x) for x in v.enu_m),
                                    robot_enu_m=tuple(float(x) for x in enu), robot_cov_m2=cov,
                                    excess_att_db=ft.excess_att_db, phase_nl_rad=ft.phase_nl_rad,
                                    excess_delay_m=None if np.isnan(ft.excess_delay_m) else ft.excess_delay_m, peak_ratio_db=ft.peak_ratio_db,
                                    confidence=ft.confidence, human=ft.human)
                    dp = encode(det)
                    pub_det.put(dp)
                    records.append((int(epoch), "detection", dp))
                with hist_lock:
                    hist.extend(records)
                if pub_truth is not None:
                    pub_truth.put(encode(Truth(robot_id=spec.id, epoch=int(epoch),
                                               enu_m=tuple(float(x) for x in out.truth_m))))
                n_fix += 1
                log.debug("epoch %d: %.1f ms after the first transmission, %.1f ms of processing", epoch,
                          (gps_now_ns() - evs[usable[0]].t_tx_ns) / 1e6, 1e3 * (time.perf_counter() - t_proc))
            # idle: synthesize the next epoch's capture now (emulator time, not receiver latency)
            if t_start_ns is not None and not pending:
                # the epoch after the last one processed; one whose start has passed
                # and whose transmissions are still in flight comes first
                nxt = max(last_epoch + 1, gps_now_ns() // period_ns)
                if nxt != prepared_epoch and len(table.usable()) >= need:
                    emu.prepare((nxt * period_ns - t_start_ns) / 1e9, [table.view(a) for a in table.usable()],
                                simultaneous)
                    prepared_epoch = nxt
            if time.monotonic() - last_report > 10:
                log.info("%d fixes so far; anchors in use %s", n_fix, table.usable())
                last_report = time.monotonic()
    log.info("down after %d fixes", n_fix)
    return 0


if __name__ == "__main__":
    sys.exit(main())
