"""Anchor process: one reference node of the site (``python -m anchors``).

Announces its identity, WGS84 and site-ENU position and pulse (published at
start and every ``--announce-every`` seconds, and answered to ``get`` on the same
key so that late joiners get it at once), holds a liveliness token, and
publishes a transmit event for every frame on the GPS-time epoch grid.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import zenoh

from common.edge import keys
from common.edge.bus import Inbox, add_zenoh_args, node_session, reports_unreachable, serve_queries
from common.edge.codec import DecodeError, decode, encode
from common.edge.geodesy import enu_to_wgs84, wgs84_to_enu
from common.edge.messages import AnchorTruth, Announce, Control, TxEvent
from common.edge.node_util import DefaultsHelp, StopFlag, gps_now_ns, node_scenario, number_arg, setup_logging
from common.edge.pulse_library import load_pulse_set
from common.edge.scenario import ScenarioError, robot_points, tdma_slot_s

CODE_SEED_BASE = 1000


def build_parser(prog: str = "uwb-anchor") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="A UWB reference node (anchor): announces its GPS "
                                "position and pulse, and transmits on the site's epoch grid until stopped "
                                "(Ctrl-C, or remove-anchor).",
                                formatter_class=DefaultsHelp)
    p.add_argument("--scenario", type=Path, help="site scenario (origin, radio, timing); default: embedded")
    p.add_argument("--site", help="site id (default: the scenario's)")
    p.add_argument("--id", required=True, help="anchor id: 1-64 characters of A-Z a-z 0-9 _ . -")
    p.add_argument("--lat", type=number_arg(-90, 90, "--lat"), required=True, help="WGS84 latitude (deg)")
    p.add_argument("--lon", type=number_arg(-180, 180, "--lon"), required=True, help="WGS84 longitude (deg)")
    p.add_argument("--alt", type=number_arg(-500, 9000, "--alt"), required=True,
                   help="height above the WGS84 ellipsoid (m), not above sea level (near Brest the two "
                        "differ by about 50 m)")
    p.add_argument("--gps-sigma", type=number_arg(0, 10, "--gps-sigma"), default=0.0,
                   help="GPS error sigma (m) of the announced position")
    p.add_argument("--pulse", type=number_arg(0, 7, "--pulse", integer=True), default=0,
                   help="pulse index in the site's orthogonal set")
    p.add_argument("--slot", type=number_arg(0, 1000, "--slot", integer=True),
                   help="TDMA slot (default: the pulse index)")
    p.add_argument("--period", type=number_arg(0, 10, "--period", open_lo=True),
                   help="transmission period (s; default: 1 / scenario rate)")
    p.add_argument("--announce-every", type=number_arg(0, 3600, "--announce-every", open_lo=True), default=2.0,
                   help="seconds between announcements")
    em = p.add_argument_group("emulated faults (the emulator's physics; a real anchor has none of these)")
    em.add_argument("--emulate-announce-offset", nargs=3, metavar=("EAST", "NORTH", "UP"),
                    type=number_arg(-10000, 10000, "--emulate-announce-offset"),
                    help="announce a position this far (m) from where the anchor really stands (--lat/--lon/--alt): "
                         "a survey or datum mistake")
    em.add_argument("--emulate-clock-offset-ns", type=number_arg(-1e6, 1e6, "--emulate-clock-offset-ns"),
                    default=0.0, help="transmit this late (ns) against the times the anchor stamps: a clock fault")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    add_zenoh_args(p)
    return p


def announcement(sc, site: str, anchor_id: str, ps, pulse: int, enu_m, gps_sigma_m: float = 0.0,
                 period_s: float | None = None) -> Announce:
    """What an anchor announces: its id, its position as its GPS receiver measured it (ENU at
    the site's origin, and WGS84), and its pulse (``ps``: the site's pulse set)."""
    lat, lon, alt = enu_to_wgs84(enu_m, sc.origin_())
    b = ps.basis
    return Announce(site=site, anchor_id=anchor_id, lat_deg=lat, lon_deg=lon, alt_m=alt,
                    enu_m=tuple(float(x) for x in enu_m), gps_sigma_m=gps_sigma_m, pulse_index=pulse,
                    pulse_order=b.order, pulse_knot_s=b.knot_s,
                    pulse_coefficients=tuple(float(x) for x in ps.coefficients[pulse]),
                    code_seed=CODE_SEED_BASE + pulse, period_s=period_s or 1.0 / sc.timing.rate_hz, tx_gain=1.0,
                    tx_energy_j=float(ps.energy_v2s()[pulse]))


@reports_unreachable
def main(argv: list[str] | None = None, prog: str = "uwb-anchor", hint: str | None = None) -> int:
    args = build_parser(prog).parse_args(argv)
    if hint:
        print(hint, file=sys.stderr)
    log = setup_logging(f"anchor:{args.id}", args.verbose)
    try:
        sc = node_scenario(args.scenario)
        site = keys.check_id(args.site or sc.site_id, "site id")
        keys.check_id(args.id, "anchor id")
        ps = load_pulse_set(args.pulse + 1)
    except (ScenarioError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    period = args.period or 1.0 / sc.timing.rate_hz
    period_ns = int(round(period * 1e9))
    slot_ns = round(tdma_slot_s(sc.radio.n_symbols, sc.radio.symbol_period_s) * 1e9) if sc.timing.mode == "tdma" else 0
    slot = args.pulse if args.slot is None else args.slot
    if slot < 0 or slot_ns * (slot + 1) >= period_ns:
        log.error("TDMA slot %d does not fit in the %.3f s period", slot, period)
        return 2
    rng = np.random.default_rng(zlib.crc32(args.id.encode()))      # a GPS error stable per anchor id
    lat, lon, alt = args.lat, args.lon, args.alt
    origin = sc.origin_()
    enu_true = wgs84_to_enu(lat, lon, alt, origin)
    need = sc.timing_for(sc.radio.symbol_period_s, extra_anchors_m=enu_true).min_symbol_period_s
    if need > sc.radio.symbol_period_s + 1e-12:
        far = float(np.max(np.linalg.norm(np.vstack([robot_points(r) for r in sc.robots]) - enu_true, axis=1)))
        log.error("anchor %s at %.1f m from the robots' farthest point needs a symbol period of %.1f ns; "
                  "the site runs %.0f ns (its links would wrap and read short): place it nearer, or give the "
                  "site a longer radio.symbol_period_s", args.id, far, need * 1e9, sc.radio.symbol_period_s * 1e9)
        return 2
    enu_meas = enu_true + rng.normal(0, args.gps_sigma, 3) if args.gps_sigma > 0 else enu_true
    faulty = args.emulate_announce_offset is not None or args.emulate_clock_offset_ns != 0
    if args.emulate_announce_offset is not None:
        enu_meas = enu_meas + np.asarray(args.emulate_announce_offset, float)
    truth = encode(AnchorTruth(anchor_id=args.id, enu_m=tuple(float(x) for x in enu_true),
                               clock_offset_ns=args.emulate_clock_offset_ns)) if faulty else None
    ann = announcement(sc, site, args.id, ps, args.pulse, enu_meas, args.gps_sigma, period)
    payload = encode(ann)
    stop = StopFlag()
    with node_session(args) as (session, decl):
        alive_key = keys.alive(site, "anchor", args.id)
        taken = [r for r in session.liveliness().get(alive_key, timeout=1.0) if r.ok is not None]
        if taken:
            log.error("anchor id %r is already on site %r; choose another id", args.id, site)
            return 3
        decl.add(session.liveliness().declare_token(alive_key))
        inbox = Inbox(64)
        decl.add(session.declare_subscriber(keys.control(site, args.id), inbox.callback("control")))
        qbl = decl.add(session.declare_queryable(keys.announce(site, args.id),
                                                 handler=zenoh.handlers.FifoChannel(64)))
        pub_ann = decl.add(session.declare_publisher(keys.announce(site, args.id)))
        pub_tx = decl.add(session.declare_publisher(keys.tx(site, args.id)))
        pub_truth = decl.add(session.declare_publisher(keys.anchor_truth(site, args.id))) if faulty else None

        def announce():
            if pub_truth is not None:          # the physics first, so that no frame is synthesized without it
                pub_truth.put(truth)
            pub_ann.put(payload)

        threading.Thread(target=serve_queries, daemon=True, name="announce-queryable",
                         args=(qbl, stop, lambda q: q.reply(keys.announce(site, args.id), payload))).start()
        announce()
        if faulty:
            log.warning("emulated fault: announcing %s m off where it stands, clock %+g ns",
                        np.round(enu_meas - enu_true, 3), args.emulate_clock_offset_ns)
        log.info("up: site %s, ENU %s m, pulse %d, %s mode, period %.3f s", site, np.round(enu_meas, 3),
                 args.pulse, sc.timing.mode, period)
        seq, last_ann = 0, time.monotonic()
        code = 0
        while not stop.is_set():
            now = gps_now_ns()
            epoch = now // period_ns + 1
            wait = (epoch * period_ns - now) / 1e9
            if stop.wait(max(wait, 0.0)):
                break
            pub_tx.put(encode(TxEvent(anchor_id=args.id, seq=seq, epoch=int(epoch),
                                      t_tx_ns=int(epoch * period_ns + slot_ns * slot))))
            seq += 1
            if time.monotonic() - last_ann > args.announce_every:
                announce()
                last_ann = time.monotonic()
            while (item := inbox.get(0.0)) is not None:
                _, key, data, _ = item
                try:
                    cmd = decode(data, Control)
                except DecodeError as exc:
                    log.warning("dropped message on %s: %s", key, exc.reason)
                    continue
                if cmd.cmd == "stop":
                    log.info("stop command received")
                    stop.set()
    log.info("down after %d transmissions", seq)
    return code


if __name__ == "__main__":
    sys.exit(main())
