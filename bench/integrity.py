"""Faulty and hostile anchors on a running site: detection, time to exclude, and the fixes meanwhile.

    python bench/integrity.py --json out/integrity.json [--cases altitude_50m ...]
                              [--scenario default five_anchors] [--fault-s 20]

Each case runs a whole site through ``deploy/run_site.py`` (real processes, a real
Zenoh router on a free loopback port), waits until the robot fixes, measures a
clean window, then makes one anchor faulty and watches the robot's fixes, the
true pose it publishes (emulator only) and its integrity warnings:

- ``altitude_50m``: the anchor restarted announcing its height 50 m low (a height
  above sea level typed for one above the ellipsoid, near Brest);
- ``horizontal_3m``: restarted announcing a position 3 m east of where it stands;
- ``spoof_3m``: a stranger publishes announcements for the live anchor's id, 3 m
  off, every 0.5 s, while the real anchor goes on;
- ``clock_1us``: restarted with its clock 1 us off (it transmits 1 us after the
  time it stamps);
- ``duplicate``: a second anchor joins on the first anchor's pulse and slot;
- ``removed`` (the control): the anchor is only removed: what the site does with
  one anchor fewer, which is the best a robot that excludes the faulty one can do.

Reported per case and scenario: whether the robot named the faulty anchor
(``detected``) or said the links disagree without naming one (``unidentified``),
the seconds from the fault to that warning, the fix rate and the fix error
(median, p95, max) before and during the fault.  The default site has four
anchors: at a known height one fault there can be detected by the ranges but
not named (five links are needed), unless a plausibility check names it.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._progress import Bar  # noqa: E402
from bench._siterun import stored_fixes  # noqa: E402
from common.edge import keys  # noqa: E402
from common.edge.bus import make_config  # noqa: E402
from common.edge.codec import DecodeError, decode, encode  # noqa: E402
from common.edge.geodesy import enu_to_wgs84  # noqa: E402
from common.edge.messages import Announce, Fix, IntegrityWarning, Truth  # noqa: E402
from common.edge.scenario import load_scenario  # noqa: E402

CASES = ("removed", "altitude_50m", "horizontal_3m", "spoof_3m", "clock_1us", "duplicate")
SCENARIOS = {"default": ROOT / "common/data/default_site.toml",
             "five_anchors": ROOT / "bench/scenarios/five_anchors.toml"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Watch:
    """The robot's fixes (with their true pose) and warnings, as a rescuer's client hears them."""

    def __init__(self, session, site: str):
        self.lock = threading.Lock()
        self.fixes: list[tuple[float, int, np.ndarray]] = []      # (monotonic time, epoch, enu)
        self.truth: dict[int, np.ndarray] = {}
        self.warnings: list[tuple[float, IntegrityWarning]] = []
        self.subs = [session.declare_subscriber(keys.fix(site), self._fix),
                     session.declare_subscriber(keys.truth(site), self._truth),
                     session.declare_subscriber(keys.warning(site), self._warn)]

    def _fix(self, s):
        try:
            f = decode(s.payload.to_bytes(), Fix)
        except DecodeError:
            return
        with self.lock:
            self.fixes.append((time.monotonic(), f.epoch, np.asarray(f.enu_m)))

    def _truth(self, s):
        try:
            t = decode(s.payload.to_bytes(), Truth)
        except DecodeError:
            return
        with self.lock:
            self.truth[t.epoch] = np.asarray(t.enu_m)

    def _warn(self, s):
        try:
            w = decode(s.payload.to_bytes(), IntegrityWarning)
        except DecodeError:
            return
        with self.lock:
            self.warnings.append((time.monotonic(), w))

    def window(self, t0: float, t1: float) -> dict:
        with self.lock:
            rows = [(t, e, p) for t, e, p in self.fixes if t0 <= t < t1]
            timed = [(t - t0, float(np.linalg.norm(p[:2] - self.truth[e][:2]))) for t, e, p in rows if e in self.truth]
        err = np.array([e for _, e in timed])
        secs = int(np.ceil(t1 - t0))
        per_s = [[e for t, e in timed if k <= t < k + 1] for k in range(secs)]
        span = t1 - t0
        return {"fix_rate_hz": len(rows) / span if span > 0 else 0.0, "fixes": len(rows),
                "error_m_median": float(np.median(err)) if err.size else None,
                "error_m_p95": float(np.percentile(err, 95)) if err.size else None,
                "error_m_max": float(err.max()) if err.size else None,
                "over_0_5_m": int((err > 0.5).sum()),
                # each second's worst fix (m; None without one): when the fix suffered
                "error_m_max_by_s": [round(max(e), 3) if e else None for e in per_s]}


def _anchor_cmd(sc_path: Path, a, port: int, extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "anchors", "--scenario", str(sc_path), "--id", a.id, "--lat", repr(a.lat_deg),
            "--lon", repr(a.lon_deg), "--alt", repr(a.alt_m), "--pulse", str(a.pulse),
            *(["--slot", str(a.slot)] if a.slot is not None else []), "--connect", f"tcp/127.0.0.1:{port}", *extra]


def _remove(sc_path: Path, aid: str, port: int) -> None:
    subprocess.run([sys.executable, str(ROOT / "deploy/run_site.py"), "remove-anchor", "--id", aid, "--scenario",
                    str(sc_path), "--connect", f"tcp/127.0.0.1:{port}"], cwd=ROOT, capture_output=True, timeout=30)


def run_case(case: str, scen: str, fault_s: float, clean_s: float = 5.0, keep_logs: Path | None = None) -> dict:
    import zenoh
    sc_path = SCENARIOS[scen]
    sc = load_scenario(sc_path)
    bad = sc.anchors[1]
    port = free_port()
    procs = []
    stop_spoof = threading.Event()
    with tempfile.TemporaryDirectory() as td:
        db = Path(td) / "cc.sqlite"
        logdir = keep_logs / f"{scen}-{case}" if keep_logs else Path(td) / "logs"
        site = subprocess.Popen([sys.executable, str(ROOT / "deploy/run_site.py"), str(sc_path), "--duration",
                                 str(clean_s + fault_s + 120), "--listen", f"tcp/127.0.0.1:{port}", "--db", str(db),
                                 "--logdir", str(logdir)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, cwd=td)
        session = None
        try:
            t_up = time.monotonic()
            while time.monotonic() - t_up < 90 and stored_fixes(db) < 30:
                time.sleep(0.5)
            session = zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
            watch = Watch(session, sc.site_id)
            time.sleep(clean_s)
            t_clean1 = time.monotonic()
            clean = watch.window(t_clean1 - clean_s, t_clean1)
            if case == "removed":
                _remove(sc_path, bad.id, port)
            elif case in ("altitude_50m", "horizontal_3m", "clock_1us"):
                _remove(sc_path, bad.id, port)
                extra = {"altitude_50m": ["--emulate-announce-offset", "0", "0", "-50"],
                         "horizontal_3m": ["--emulate-announce-offset", "3", "0", "0"],
                         "clock_1us": ["--emulate-clock-offset-ns", "1000"]}[case]
                procs.append(subprocess.Popen(_anchor_cmd(sc_path, bad, port, extra), cwd=ROOT,
                                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            elif case == "spoof_3m":
                enu = sc.anchor_enu(bad) + np.array([3.0, 0.0, 0.0])
                lat, lon, alt = enu_to_wgs84(enu, sc.origin_())
                from common.edge.pulse_library import load_pulse_set
                ps = load_pulse_set(max(a.pulse for a in sc.anchors) + 1)
                forged = encode(Announce(site=sc.site_id, anchor_id=bad.id, lat_deg=lat, lon_deg=lon, alt_m=alt,
                                         enu_m=tuple(float(x) for x in enu), pulse_index=bad.pulse,
                                         pulse_order=ps.basis.order, pulse_knot_s=ps.basis.knot_s,
                                         pulse_coefficients=tuple(float(x) for x in ps.coefficients[bad.pulse]),
                                         code_seed=1000 + bad.pulse, period_s=1 / sc.timing.rate_hz,
                                         tx_energy_j=float(ps.energy_v2s()[bad.pulse])))

                def spoof():
                    while not stop_spoof.wait(0.5):
                        session.put(keys.announce(sc.site_id, bad.id), forged)
                session.put(keys.announce(sc.site_id, bad.id), forged)
                threading.Thread(target=spoof, daemon=True).start()
            elif case == "duplicate":
                other = sc.anchors[0]
                centre = np.array([sc.room.size_m[0] / 2, sc.room.size_m[1] / 2, sc.room.size_m[2] - 0.1])
                lat, lon, alt = enu_to_wgs84(centre, sc.origin_())
                slot = other.pulse if other.slot is None else other.slot
                dup = other.model_copy(update={"id": "DUP", "lat_deg": lat, "lon_deg": lon, "alt_m": alt,
                                               "slot": slot})
                procs.append(subprocess.Popen(_anchor_cmd(sc_path, dup, port, []), cwd=ROOT,
                                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            t_fault = time.monotonic()
            time.sleep(fault_s)
            t_end = time.monotonic()
            during = watch.window(t_fault, t_end)
            with watch.lock:
                ws = [(t, w) for t, w in watch.warnings if t >= t_fault - 0.5]
            names = {"removed": set(), "duplicate": {sc.anchors[0].id, "DUP"}}.get(case, {bad.id})
            named = [t - t_fault for t, w in ws if w.excluded and w.anchor_id in names]
            wrong = sorted({w.anchor_id for _, w in ws if w.excluded and w.anchor_id and w.anchor_id not in names})
            unid = [t - t_fault for t, w in ws if w.kind == "unidentified"]
            out = {"case": case, "scenario": scen, "anchors": len(sc.anchors), "faulty": sorted(names),
                   "detected": bool(named), "time_to_exclude_s": min(named) if named else None,
                   "unidentified": bool(unid), "time_to_unidentified_s": min(unid) if unid else None,
                   "wrongly_excluded": wrong,
                   "kinds": sorted({w.kind for _, w in ws if w.anchor_id in names or not w.anchor_id}),
                   "warnings": [f"{t - t_fault:+.1f} s {w.anchor_id or '-'} {w.kind}: {w.detail}" for t, w in ws][:12],
                   "clean": clean, "during": during}
        finally:
            stop_spoof.set()
            for p in procs:
                p.send_signal(signal.SIGINT)
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
            if session is not None:
                session.close()
            site.send_signal(signal.SIGINT)
            try:
                site.wait(60)
            except subprocess.TimeoutExpired:
                site.kill()
    return out


def _r(x, nd):
    return None if x is None else round(x, nd)


def _median(xs):
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/integrity.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    ap.add_argument("--scenario", nargs="+", choices=list(SCENARIOS), default=list(SCENARIOS))
    ap.add_argument("--fault-s", type=float, default=20.0, help="seconds watched after the fault")
    ap.add_argument("--keep-logs", type=Path, help="keep each case's node logs under this folder")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs per case and scenario, the fault 5, 12, 19 ... s after the robot fixes (it then "
                         "meets the robot at another point of its path)")
    args = ap.parse_args(argv)
    results, summary = [], []
    bar = Bar(len(args.scenario) * len(args.cases) * args.repeat)
    for scen in args.scenario:
        for case in args.cases:
            runs = []
            for k in range(args.repeat):
                t = time.monotonic()
                r = run_case(case, scen, args.fault_s, clean_s=5.0 + 7.0 * k,
                             keep_logs=None if args.keep_logs is None else args.keep_logs / f"run{k}")
                r["run"] = k
                d, c = r["during"], r["clean"]
                print(f"{scen:12s} {case:14s} run {k}: detected {str(r['detected']):5s} "
                      f"({'-' if r['time_to_exclude_s'] is None else format(r['time_to_exclude_s'], '.1f')} s) "
                      f"unidentified {str(r['unidentified']):5s} fixes {c['fix_rate_hz']:.1f} -> "
                      f"{d['fix_rate_hz']:.1f}/s, error median {_r(d['error_m_median'], 4)} m p95 "
                      f"{_r(d['error_m_p95'], 3)} m, {d['over_0_5_m']} over 0.5 m; wrongly excluded "
                      f"{r['wrongly_excluded']} [{time.monotonic() - t:.0f} s]", flush=True)
                bar.step(f"{scen} {case} {k + 1}")
                runs.append(r)
                results.append(r)
            times = [r["time_to_exclude_s"] for r in runs if r["detected"]]
            med = lambda key: _median([r["during"][key] for r in runs])      # noqa: E731
            summary.append({"scenario": scen, "case": case, "runs": len(runs),
                            "detected": sum(r["detected"] for r in runs),
                            "unidentified": sum(r["unidentified"] for r in runs),
                            "time_to_exclude_s_median": _median(times),
                            "wrongly_excluded_runs": sum(bool(r["wrongly_excluded"]) for r in runs),
                            "fix_rate_hz_median": med("fix_rate_hz"), "error_m_median": med("error_m_median"),
                            "error_m_p95_median": med("error_m_p95"),
                            "over_0_5_m_per_run": [r["during"]["over_0_5_m"] for r in runs]})
    print("\nscenario     case           detected unidentified exclude_s  fixes/s  error median  p95 (medians of runs)")
    for row in summary:
        print(f"{row['scenario']:12s} {row['case']:14s} {row['detected']}/{row['runs']}      "
              f"{row['unidentified']}/{row['runs']}          {_r(row['time_to_exclude_s_median'], 1)!s:8s} "
              f"{_r(row['fix_rate_hz_median'], 1)!s:8s} {_r(row['error_m_median'], 4)!s:12s} "
              f"{_r(row['error_m_p95_median'], 3)}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"fault_s": args.fault_s, "repeat": args.repeat, "summary": summary,
                                         "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
