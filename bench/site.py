"""End-to-end site benchmark: latency from transmission to stored fix, fix rate, CPU per process.

    python bench/site.py --json out/site.json [--duration S] [--anchors 4 16] [--repeat N]
                         [--profiles plain secure]

For each anchor count, writes a scenario (the default room; 4 corner anchors, or
16 anchors around the ceiling edge with pulses reused in TDMA slots), runs
``deploy/run_site.py`` for ``--duration`` seconds at 10 Hz, and reads back from
the command center's database when each fix was stored (``stored_ns``) against
the GPS time of the epoch's first transmission (``t_tx_ns``).  CPU time of
every process comes from /proc (user + system) over the run.  With
``--profiles plain secure`` each run is made in both profiles, one after the
other (the secured one over TLS with a user per node and access control), so
their latencies compare under the same machine load.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _progress import Bar  # noqa: E402  (bench/ is the script's folder)
from _siterun import run_one  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--anchors", type=int, nargs="+", default=[4, 16])
    ap.add_argument("--port", type=int, default=17600)
    ap.add_argument("--repeat", type=int, default=3, help="runs per anchor count (the summary takes medians)")
    ap.add_argument("--profiles", nargs="+", choices=["plain", "secure"], default=["plain"],
                    help="the bus profiles to run, side by side")
    args = ap.parse_args(argv)
    out = {"duration_s": args.duration, "rate_hz": 10, "repeat": args.repeat, "runs": [], "summary": {}}
    bar = Bar(len(args.anchors) * args.repeat * len(args.profiles))
    for i, n in enumerate(args.anchors):
        mine: dict[str, list] = {p: [] for p in args.profiles}
        for k in range(args.repeat):
            for j, prof in enumerate(args.profiles):
                print(f"running the site with {n} anchors ({prof}) for {args.duration:g} s ({k + 1}/{args.repeat}) ...",
                      file=sys.stderr)
                r = run_one(n, args.duration, args.port + (i * args.repeat + k) * len(args.profiles) + j,
                            secure=prof == "secure")
                out["runs"].append(r)
                mine[prof].append(r)
                print(f"{n:>2} anchors {prof}: {r['fix_rate_hz']:.2f} fixes/s ({100 * r['fix_fraction']:.0f} % of "
                      f"epochs), latency median {r['latency_ms_median']:.1f} ms p99 {r['latency_ms_p99']:.1f} ms, "
                      f"robot CPU {100 * r['robot_cpu_fraction']:.0f} % of a core")
                for rid, v in r["per_robot"].items():
                    if v["report"] is not None:          # the robot's own count of its whole run
                        print(f"   robot {rid}'s run: " + ", ".join(f"{k} {x}" for k, x in v["report"].items()),
                              file=sys.stderr)
                bar.step(f"{n} anchors {prof} {k + 1}")
        for prof, runs in mine.items():
            med = {key: float(np.median([r[key] for r in runs if r[key] is not None]))
                   for key in ("latency_ms_median", "latency_ms_p99", "latency_ms_p90", "fix_fraction",
                               "robot_cpu_fraction")}
            med["robot_keeps_up_runs"] = sum(r["robot_keeps_up"] for r in runs)
            out["summary"][str(n) if prof == "plain" else f"{n} {prof}"] = med
            print(f"{n:>2} anchors {prof}, median of {args.repeat} runs: latency median "
                  f"{med['latency_ms_median']:.1f} ms, p99 {med['latency_ms_p99']:.1f} ms, fixes "
                  f"{100 * med['fix_fraction']:.0f} % of epochs, robot CPU {100 * med['robot_cpu_fraction']:.0f} %")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
