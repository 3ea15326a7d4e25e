"""Real-time headroom: what one robot epoch costs against a yardstick of this machine,
and whether whole sites keep up at 10 Hz.

    python bench/realtime.py --json out/realtime.json [--quick] [--anchors 4 8 16 32]
                             [--walk 400] [--site-duration 30] [--no-sites]
                             [--generated 1 4 7 10] [--generated-epochs 60] [--profile]
                             [--front-end inline|process|both] [--site-repeat 1]

Measured in one run, so that the ratios hold on any machine of the kind:

- the yardstick: the median time of one 156 000-sample real FFT with numpy
  (``numpy.fft.rfft``), as in the issue that set the targets, in a fresh process whose
  allocator keeps its heap, so that the FFT takes no page faults, as a walking robot's epoch
  takes almost none (:func:`yardstick`); before the epochs and after each anchor count's,
  and the median of the readings.  The same FFT at the allocator's defaults (``fresh``: each
  call faults its scratch in again, 2 times as long on this machine) is measured beside it,
  and the epoch in its units too;
- the epoch cost of the default room with ``n`` anchors (the default site's door,
  wall and victims; 4 = the default site itself, more around the ceiling edge with
  pulses reused in TDMA slots): CPU time of the synthesis of the captured frames (the
  emulator's front end) and of the estimation (the receiver) separately, over ``--walk``
  epochs of the robot walking its path after acquisition, each epoch as the robot runs it
  (clock tracking, prior and recovery searches included): the mean (what the robot needs
  of a core; the targets are checked on it), the median and the 90th percentile, in ms and
  in yardsticks, and a least-squares line ``cost = a + b n`` over the anchor counts; and the
  Python-level function calls of every 25th epoch (``synthesis_calls``, ``estimation_calls``,
  their mean: a count the machine's load does not move, and most of an epoch's time, at
  about a microsecond each; those epochs are not timed);
- the epoch cost of generated sites (``--generated``, seeds of ``bench/sites.py``'s
  generator; by default training sites 1, 4, 7 and 10, anchors outside, 7-8 anchors,
  concrete or brick walls, rubble): the first ``--generated-epochs`` epochs of robot 1,
  acquisition included, their mean and median (the mean is what a ``bench/sites.py`` run
  pays), in ms and in yardsticks;
- with ``--profile``, the top entries of a profile (``cProfile``) of the timed epochs
  (per anchor count, and the generated sites'), per epoch, in the JSON (``profile``) and
  printed; the profiler's overhead is then in the timings too (time without it);
- sites through ``deploy/run_site.py`` (unless ``--no-sites``): the 16-anchor room
  and ``bench/scenarios/eight_anchors_three_robots.toml``, each for
  ``--site-duration`` s after every robot fixes: fraction of epochs fixed per
  robot, latency from transmission to stored fix, robot CPU and peak memory (the
  robot's front-end process, ``robot --front-end process``, counted on its own line);
  ``--front-end both`` runs each site again with the front-end process, for an A/B;
  ``--site-repeat N`` runs each N times, interleaved, and checks the targets on the
  medians (each run's figures under ``runs``).

Targets (the real-time issue): a 16-anchor epoch in at most 6 yardsticks and a
4-anchor one in at most 2; the 16-anchor site with at least 99.5 % of epochs fixed
and a median latency under 50 ms; every robot of the 8-anchor, 3-robot site at
least 99 %; a robot process under 300 MB at 16 anchors.  The JSON says which hold.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _progress import Bar  # noqa: E402  (bench/ is the script's folder)
from _siterun import ROOT, run_site, scenario_text  # noqa: E402

from sites import anchor_views as site_views  # noqa: E402  (the site benchmark's view of the anchors)
from victims import anchor_views  # noqa: E402

from common.edge.detector_file import default_detector, load_detector  # noqa: E402
from common.edge.scenario import parse_scenario  # noqa: E402
from common.edge.site_generator import generate_site  # noqa: E402

YARDSTICK_SAMPLES = 156_000
MULTI_ROBOT_SCENARIO = ROOT / "bench/scenarios/eight_anchors_three_robots.toml"
TARGETS = {"epoch_16_yardsticks_max": 6.0, "epoch_4_yardsticks_max": 2.0, "site_16_fix_fraction_min": 0.995,
           "site_16_latency_ms_median_max": 50.0, "site_multi_robot_fix_fraction_min": 0.99,
           "robot_rss_mb_16_max": 300.0}


#: the yardstick's process: ``numpy.fft.rfft`` of YARDSTICK_SAMPLES samples, after ``warm``
#: seconds of the same FFTs; the median of ``repeat`` timed ones and the page faults a call took
_YARDSTICK_CHILD = """
import json, resource, sys, time
import numpy as np
n, warm, repeat = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
x = np.random.default_rng(0).normal(size=n)
t_end = time.perf_counter() + warm
while time.perf_counter() < t_end:
    np.fft.rfft(x)
ts = []
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(repeat):
    t0 = time.perf_counter()
    np.fft.rfft(x)
    ts.append(time.perf_counter() - t0)
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
print(json.dumps({"s": float(np.median(ts)), "faults_per_call": faults / repeat}))
"""

#: what the yardstick's process asks of glibc's allocator: keep 64 MB at the top of its heap,
#: so that the FFT's scratch is not given back and faulted in again on every call
_TOP_PAD = str(64 << 20)


def yardstick(repeat: int = 51, warm_s: float = 1.0) -> dict:
    """The yardstick: the median time of one real FFT of :data:`YARDSTICK_SAMPLES` samples
    (numpy), in a fresh process, after ``warm_s`` of the same FFTs.

    Measured twice.  ``s``: with the allocator keeping its heap (``MALLOC_TOP_PAD_``), so a
    call takes no page faults: the FFT's own time, and the state a walking robot's process is
    in (an epoch of the walk takes 1-25 faults at 4-16 anchors).  ``fresh_s``: with the
    allocator's defaults, where each call's 1.2 MB scratch is returned to the kernel and
    faulted in again (about 580 faults a call on this machine): 2 times as long here, and what
    a plain timing of one FFT in a new process gives.  The targets are checked on ``s``; both go in the JSON, with the
    faults a call took."""
    out = {}
    for key, pad in (("", _TOP_PAD), ("fresh_", None)):
        env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
        if pad is not None:
            env["MALLOC_TOP_PAD_"] = pad
        p = subprocess.run([sys.executable, "-c", _YARDSTICK_CHILD, str(YARDSTICK_SAMPLES), str(warm_s),
                            str(repeat)], capture_output=True, text=True, env=env, check=True)
        got = json.loads(p.stdout)
        out[f"{key}s"], out[f"{key}faults_per_call"] = got["s"], got["faults_per_call"]
    return out


def walking_emulator(n: int, warmup: int = 3) -> tuple:
    """The ``n``-anchor room's robot emulator (seed 7), ``warmup`` epochs into its path
    (acquisition and clock tracking): (scenario, emulator, anchor views, period s)."""
    sc = parse_scenario(scenario_text(n), f"<{n} anchors>")
    emu = sc.emulator(sc.robots[0], np.random.default_rng(7), default_detector())
    views = anchor_views(sc)
    period = 1.0 / sc.timing.rate_hz
    for k in range(warmup):
        emu.epoch(k * period, views, False)
    return sc, emu, views, period


def timed_stages(emu, spent: dict, intervals: dict | None = None) -> None:
    """Wrap the emulator's two stages (``synthesis``: its capture, ``estimation``) so that
    their CPU time adds up in ``spent[stage]``; with ``intervals``, each call's start and end
    on CLOCK_MONOTONIC are appended to ``intervals[stage]``."""
    def wrap(stage, fn):
        def run(*args):
            t0, c0 = time.monotonic(), time.process_time()
            try:
                return fn(*args)
            finally:
                spent[stage] += time.process_time() - c0
                if intervals is not None:
                    intervals[stage].append((t0, time.monotonic()))
        return run
    emu._capture, emu._estimate = wrap("synthesis", emu._capture), wrap("estimation", emu._estimate)


def epoch_cost(n: int, epochs: int, bar: Bar, warmup: int = 3, prof: cProfile.Profile | None = None,
               count_every: int = 25) -> dict:
    """CPU time of synthesis and estimation (s) over ``epochs`` epochs of the ``n``-anchor
    room's robot walking its path (after ``warmup`` epochs of acquisition), each epoch as
    the robot runs it (:meth:`RobotEmulator.epoch`: its clock tracking, prior and recovery
    searches included): mean, median and 90th percentile.  The mean is what the robot
    needs of a core at one epoch a period; the path's costly stretches (links through the
    bodies, the subset searches they start) are in it.  Every ``count_every``-th epoch's
    Python-level calls are counted (mean per epoch); ``prof`` profiles the timed epochs."""
    sc, emu, views, period = walking_emulator(n, warmup)
    spent = {"synthesis": 0.0, "estimation": 0.0}
    calls = {"synthesis": [], "estimation": [], "on": False}

    def timed(stage, fn):
        def run(*args):
            t0 = time.process_time()
            if calls["on"]:
                out, c = counted_calls(lambda: fn(*args))
                calls[stage].append(c)
            else:
                out = fn(*args)
            spent[stage] += time.process_time() - t0
            return out
        return run
    emu._capture, emu._estimate = timed("synthesis", emu._capture), timed("estimation", emu._estimate)
    synth, est, fixed = [], [], 0
    for k in range(warmup, warmup + epochs):
        spent.update(synthesis=0.0, estimation=0.0)
        calls["on"] = (k - warmup) % count_every == count_every - 1
        if prof is not None and not calls["on"]:
            prof.enable()
        out = emu.epoch(k * period, views, False)
        if prof is not None:
            prof.disable()
        if not calls["on"]:                # the counter's own overhead is not an epoch's time
            synth.append(spent["synthesis"])
            est.append(spent["estimation"])
        fixed += out.result.fix is not None
        bar.step(f"{n} anchors")
    total = np.add(synth, est)
    return {"anchors": n, "synthesis_s": float(np.mean(synth)), "estimation_s": float(np.mean(est)),
            "total_s": float(np.mean(total)), "total_median_s": float(np.median(total)),
            "total_p90_s": float(np.percentile(total, 90)), "synthesis_median_s": float(np.median(synth)),
            "estimation_median_s": float(np.median(est)), "epochs": epochs, "timed_epochs": int(total.size),
            "fixed": fixed, "frame_samples": sc.radio.config().frame_samples,
            "synthesis_calls": float(np.mean(calls["synthesis"])) if calls["synthesis"] else None,
            "estimation_calls": float(np.mean(calls["estimation"])) if calls["estimation"] else None,
            "counted_epochs": len(calls["synthesis"])}


def counted_calls(fn) -> tuple:
    """``fn()`` and the number of Python-level function calls it made (Python functions and
    builtins, numpy's included): a count that does not move with the machine's load, and
    where an epoch's time goes when its arrays are small (each call costs about a
    microsecond before any arithmetic)."""
    n = 0

    def count(frame, event, arg):
        nonlocal n
        if event == "call" or event == "c_call":
            n += 1
    sys.setprofile(count)
    try:
        out = fn()
    finally:
        sys.setprofile(None)
    return out, n


def generated_cost(seed: int, epochs: int, bar: Bar, prof: cProfile.Profile | None = None) -> dict:
    """CPU time of the first ``epochs`` epochs of a generated site's first robot (s each);
    ``prof`` profiles them (the epochs only, not the site's set-up)."""
    sc = generate_site(seed).scenario
    emu = sc.emulator(sc.robots[0], np.random.default_rng([seed, 0]), load_detector(None), plan=sc.scene.plan())
    views = site_views(sc, np.random.default_rng([seed, 99]))
    ts, fixed = [], 0
    for e in range(epochs):
        if prof is not None:
            prof.enable()
        t0 = time.process_time()
        out = emu.epoch(e / sc.timing.rate_hz, views, sc.timing.mode == "simultaneous")
        ts.append(time.process_time() - t0)
        if prof is not None:
            prof.disable()
        fixed += out.result.fix is not None
        bar.step(f"site {seed}")
    return {"seed": seed, "anchors": len(sc.anchors), "epochs": epochs, "fixed": fixed,
            "mean_s": float(np.mean(ts)), "median_s": float(np.median(ts))}


def top_entries(prof: cProfile.Profile, epochs: int, n: int = 30) -> list[dict]:
    """The ``n`` entries of the profile with the most cumulative time, per epoch (ms), this
    repository's functions only (numpy's own calls are inside them)."""
    st = pstats.Stats(prof)
    rows = []
    for (file, line, name), (_, calls, own, cum, _) in st.stats.items():
        if str(ROOT) not in file:
            continue
        rows.append({"function": f"{Path(file).relative_to(ROOT)}:{line}({name})", "calls_per_epoch": calls / epochs,
                     "own_ms": 1e3 * own / epochs, "cumulative_ms": 1e3 * cum / epochs})
    return sorted(rows, key=lambda r: -r["cumulative_ms"])[:n]


def site_medians(runs: list[dict]) -> dict:
    """What the targets are checked on: the median over a site's runs of its first robot's
    fix fraction and latency median, each robot's fix fraction, and the largest peak memory of
    any robot process (the runs' own figures listed beside them)."""
    def med(xs):
        xs = [x for x in xs if x is not None]
        return float(np.median(xs)) if xs else None
    robots = runs[0]["per_robot"].keys()
    return {"fix_fraction": med([r["fix_fraction"] for r in runs]),
            "fix_fraction_runs": [r["fix_fraction"] for r in runs],
            "latency_ms_median": med([r["latency_ms_median"] for r in runs]),
            "latency_ms_median_runs": [r["latency_ms_median"] for r in runs],
            "per_robot_fix_fraction": {k: med([r["per_robot"][k]["fix_fraction"] for r in runs]) for k in robots},
            "robot_cpu_fraction": med([r["robot_cpu_fraction"] for r in runs]),
            "robot_peak_rss_mb_max": max(v for r in runs for v in r["robot_peak_rss_mb"].values())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="fewer epochs, short site runs")
    ap.add_argument("--anchors", type=int, nargs="+", default=[4, 8, 16, 32])
    ap.add_argument("--walk", "--repeat", type=int, dest="walk",
                    help="epochs of the robot's path timed per anchor count (default 400, its whole loop; quick 40)")
    ap.add_argument("--site-duration", type=float, help="measurement window of each site run (s; default 30, quick 10)")
    ap.add_argument("--no-sites", action="store_true", help="offline epoch costs only")
    ap.add_argument("--generated", type=int, nargs="*", default=[1, 4, 7, 10],
                    help="generated sites (seeds) whose epochs are timed; none: skip")
    ap.add_argument("--generated-epochs", type=int, help="epochs timed per generated site (default 60, quick 20)")
    ap.add_argument("--profile", action="store_true",
                    help="profile the timed epochs (per anchor count and the generated sites'; top entries)")
    ap.add_argument("--front-end", choices=("inline", "process", "both"), default="inline",
                    help="the robots' front end in the site runs (robot --front-end); both: each site run "
                         "inline, then with the front-end process (named <site>_process), for an A/B in one run")
    ap.add_argument("--site-repeat", type=int, default=1,
                    help="runs of each site (interleaved); the targets are checked on the medians")
    ap.add_argument("--port", type=int, default=17800)
    args = ap.parse_args(argv)
    if any(n < 4 or n % 4 for n in args.anchors):
        ap.error("--anchors: multiples of 4, at least 4 (anchors go around the ceiling edge)")
    walk = args.walk or (40 if args.quick else 400)
    gen_epochs = args.generated_epochs if args.generated_epochs is not None else (20 if args.quick else 60)
    if any(seed < 0 for seed in args.generated):
        ap.error("--generated: site seeds are >= 0")
    duration = args.site_duration or (10.0 if args.quick else 30.0)
    if walk < 1 or duration <= 0 or gen_epochs < 1 or args.site_repeat < 1:
        ap.error("--walk, --site-duration, --generated-epochs and --site-repeat must be positive")

    ys = [yardstick()]                  # before, between and after the epochs: the machine drifts
    bar = Bar(walk * len(args.anchors) + gen_epochs * len(args.generated))
    profs = {n: cProfile.Profile() for n in args.anchors} if args.profile else {}
    costs = []
    for n in sorted(args.anchors):
        costs.append(epoch_cost(n, walk, bar, prof=profs.get(n)))
        ys.append(yardstick())
    prof = cProfile.Profile() if args.profile else None
    generated = [generated_cost(seed, gen_epochs, bar, prof) for seed in args.generated]
    bar.close()
    if generated:
        ys.append(yardstick())
    yard = float(np.median([y["s"] for y in ys]))
    if max(y["faults_per_call"] for y in ys) >= 1.0:       # an allocator that ignores MALLOC_TOP_PAD_
        print("warning: the yardstick's FFT took page faults with the heap kept "
              f"({max(y['faults_per_call'] for y in ys):.0f} a call): it is not the FFT's own time here",
              file=sys.stderr)
    yard_fresh = float(np.median([y["fresh_s"] for y in ys]))
    for c in costs:
        for k in ("synthesis", "estimation", "total", "total_median", "total_p90"):
            c[f"{k}_yardsticks"] = c[f"{k}_s"] / yard
        c["total_fresh_yardsticks"] = c["total_s"] / yard_fresh
    for g in generated:
        for k in ("mean", "median"):
            g[f"{k}_yardsticks"] = g[f"{k}_s"] / yard
    ns = np.array([c["anchors"] for c in costs], float)
    fit = {}
    if len(ns) >= 2:
        for k in ("synthesis_s", "estimation_s", "total_s"):
            b, a = np.polyfit(ns, [c[k] for c in costs], 1)
            fit[k] = {"a_s": float(a), "b_s_per_anchor": float(b)}
        if all(c["synthesis_calls"] is not None for c in costs):
            b, a = np.polyfit(ns, [c["synthesis_calls"] + c["estimation_calls"] for c in costs], 1)
            fit["calls"] = {"a": float(a), "b_per_anchor": float(b)}
    out = {"yardstick": {"what": f"median numpy.fft.rfft of {YARDSTICK_SAMPLES} samples, its process's heap kept "
                                 "(no page faults); fresh_s: at the allocator's defaults", "s": yard,
                         "fresh_s": yard_fresh, "readings": ys},
           "epoch_cost": costs, "cost_fit_linear": fit, "generated_sites": generated,
           "targets": TARGETS, "sites": {}}
    by_n = {c["anchors"]: c for c in costs}
    checks = {}
    if 16 in by_n:
        checks["epoch_16_yardsticks"] = by_n[16]["total_yardsticks"] <= TARGETS["epoch_16_yardsticks_max"]
    if 4 in by_n:
        checks["epoch_4_yardsticks"] = by_n[4]["total_yardsticks"] <= TARGETS["epoch_4_yardsticks_max"]
    # the same two targets against the fresh process's FFT (its page faults in), for the record
    out["targets_met_fresh_yardstick"] = {
        f"epoch_{n}_yardsticks": by_n[n]["total_fresh_yardsticks"] <= TARGETS[f"epoch_{n}_yardsticks_max"]
        for n in (16, 4) if n in by_n}
    for c in costs:
        print(f"{c['anchors']:>2} anchors: synthesis {1e3 * c['synthesis_s']:6.1f} ms, estimation "
              f"{1e3 * c['estimation_s']:6.1f} ms on average over {c['timed_epochs']} epochs of the walk, total "
              f"{c['total_yardsticks']:5.1f} yardsticks ({1e3 * yard:.2f} ms each; median "
              f"{c['total_median_yardsticks']:.1f}, p90 {c['total_p90_yardsticks']:.1f}; "
              f"{c['total_fresh_yardsticks']:.1f} of a fresh process's {1e3 * yard_fresh:.2f} ms); calls "
              f"{c['synthesis_calls'] or 0:.0f} + {c['estimation_calls'] or 0:.0f}")
    for g in generated:
        print(f"generated site {g['seed']} ({g['anchors']} anchors): {1e3 * g['mean_s']:6.1f} ms an epoch on average "
              f"({g['mean_yardsticks']:5.1f} yardsticks), median {1e3 * g['median_s']:6.1f} ms, {g['fixed']}/{g['epochs']} fixed")
    if generated:
        out["generated_mean_yardsticks"] = float(np.mean([g["mean_yardsticks"] for g in generated]))
    if args.profile:
        timed = {c["anchors"]: c["timed_epochs"] for c in costs}
        out["profile"] = {f"anchors_{n}": top_entries(p, timed[n]) for n, p in sorted(profs.items())}
        if generated:
            out["profile"]["generated"] = top_entries(prof, len(generated) * gen_epochs)
        for name, entries in out["profile"].items():
            print(f"profile, {name} (ms per epoch: own, cumulative):")
            for e in entries[:15]:
                print(f"  {e['own_ms']:7.2f} {e['cumulative_ms']:7.2f}  {e['function']}")

    if not args.no_sites:
        runs = {"16_anchors": scenario_text(16), "8_anchors_3_robots": MULTI_ROBOT_SCENARIO.read_text()}
        modes = ["inline", "process"] if args.front_end == "both" else [args.front_end]
        # repeats interleaved (every site and mode once, then again): the machine's load drifts
        plan = [(rep, name, text, mode) for rep in range(args.site_repeat)
                for name, text in runs.items() for mode in modes]
        for i, (rep, name, text, mode) in enumerate(plan):
            label = name if mode == modes[0] else f"{name}_{mode}"
            print(f"running the site {label} (front end {mode}, run {rep + 1} of {args.site_repeat}) "
                  f"for {duration:g} s ...", file=sys.stderr)
            r = run_site(text, duration, args.port + i, front_end=mode)
            out["sites"].setdefault(label, {"runs": []})["runs"].append(r)
            fr = {rid: round(v["fix_fraction"], 4) for rid, v in r["per_robot"].items()}
            fe = "" if r["front_end_cpu_fraction"] is None else f", its front end {r['front_end_cpu_fraction']:.2f}"
            print(f"site {label}: fix fraction {fr}, latency median {r['latency_ms_median']} ms, "
                  f"robot peak RSS {r['robot_peak_rss_mb']} MB, robot CPU {r['robot_cpu_fraction']:.2f}{fe}")
        for label, site in out["sites"].items():
            site.update(site_medians(site["runs"]))
        s16 = out["sites"]["16_anchors"]
        checks["site_16_fix_fraction"] = s16["fix_fraction"] >= TARGETS["site_16_fix_fraction_min"]
        checks["site_16_latency"] = (s16["latency_ms_median"] or np.inf) < TARGETS["site_16_latency_ms_median_max"]
        checks["robot_rss_16"] = s16["robot_peak_rss_mb_max"] < TARGETS["robot_rss_mb_16_max"]
        multi = out["sites"]["8_anchors_3_robots"]["per_robot_fix_fraction"]
        checks["site_multi_robot_fix_fraction"] = min(multi.values()) >= TARGETS["site_multi_robot_fix_fraction_min"]
        if args.site_repeat > 1:
            for label, site in out["sites"].items():
                print(f"site {label}, median of {len(site['runs'])} runs: fix fraction {site['fix_fraction']:.3f} "
                      f"(runs {[round(f, 3) for f in site['fix_fraction_runs']]}), per robot "
                      f"{ {k: round(v, 3) for k, v in site['per_robot_fix_fraction'].items()} }, latency median "
                      f"{site['latency_ms_median']:.0f} ms (runs {[round(x) for x in site['latency_ms_median_runs']]})")
    out["targets_met"] = checks
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    print("targets: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in checks.items()))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
