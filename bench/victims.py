"""Victim localization on the default scenario, without the network.

    python bench/victims.py --json out/victims.json [--loops N] [--seeds 4 5 6 7 8] [--detector-model FILE]

The robot emulator traverses the default scenario's path at 10 epochs per
second of emulated time; every link's detection feeds the shadow-grid fusion
exactly as the command center does.  Reports the victims found against the
truth, the false victims, the fix error, and how the localization error falls
as the number of robot poses grows, and the same links through the
least-squares image (``fusion_methods``: errors and the time of one
``victims()`` call per method).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._progress import Bar  # noqa: E402
from common.detection.detector import DetectorParams  # noqa: E402
from common.edge.detector_file import load_detector  # noqa: E402
from common.detection.fusion import FusionParams, LinkObservation, ShadowGrid  # noqa: E402
from common.edge.pulse_library import load_pulse_set  # noqa: E402
from common.emulation.robot_model import AnchorView, CoefficientPulse, path_position  # noqa: E402
from common.edge.scenario import default_scenario, load_scenario  # noqa: E402
from common.propagation.scene import Scene, link_response  # noqa: E402


def emulator_for(sc, seed, detector: DetectorParams):
    return sc.emulator(sc.robots[0], np.random.default_rng(seed), detector)


def anchor_views(sc):
    ps = load_pulse_set(max(a.pulse for a in sc.anchors) + 1)
    out = []
    for a in sc.anchors:
        enu = sc.anchor_enu(a)
        pulse = CoefficientPulse(ps.coefficients[a.pulse], ps.basis.order, ps.basis.knot_s)
        out.append(AnchorView(a.id, enu, enu, pulse, 1000 + a.pulse))
    return out


def _loss_db(anchor, robot, part) -> float:
    """Mean shadowing loss (dB, 3.5-10 GHz) of the scene ``part`` on the direct path."""
    h = link_response(_TRUTH_F, anchor, robot, part)
    return 0.0 if h is None else float(np.mean(-20 * np.log10(np.abs(h) + 1e-30)))


_TRUTH_F = np.linspace(3.5e9, 10e9, 8)


def link_truth(anchor, robot, scene) -> str:
    """What really stands on a link: "body" (a body shadows it by 3 dB or more),
    "slab" (a wall or door, 1 dB or more, and no body) or "clear"."""
    if scene.bodies and _loss_db(anchor, robot, Scene(bodies=scene.bodies)) >= 3.0:
        return "body"
    if scene.slabs and _loss_db(anchor, robot, Scene(slabs=scene.slabs)) >= 1.0:
        return "slab"
    return "clear"


def shadowing_bodies(anchor, robot, scene) -> list[str]:
    """The ids of the bodies that alone shadow a link by 3 dB or more (on a "body" link:
    which victims it can reveal)."""
    return [b.id for b in scene.bodies if _loss_db(anchor, robot, Scene(bodies=(b,))) >= 3.0]


def match(victims, truth):
    """Greedy nearest matching: per-truth error (m) and the count of false victims."""
    errs, used = [], set()
    for t in truth:
        best = None
        for i, v in enumerate(victims):
            if i in used:
                continue
            d = float(np.hypot(*(np.asarray(v.enu_m[:2]) - t)))
            if best is None or d < best[0]:
                best = (d, i)
        if best is not None and best[0] < 1.0:
            used.add(best[1])
            errs.append(best[0])
        else:
            errs.append(float("inf"))
    return errs, len(victims) - len(used)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--scenario", type=Path)
    ap.add_argument("--loops", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--seeds", type=int, nargs="+", help="several runs; the JSON then holds one entry per seed")
    ap.add_argument("--detector-model", type=Path,
                    help="detector model JSON (bench/detection.py --write-model); default: the shipped one")
    ap.add_argument("--fusion", type=json.loads, default={}, metavar="JSON",
                    help="FusionParams fields, e.g. '{\"evidence\": \"anchor_rate\", \"threshold\": 5}'")
    args = ap.parse_args(argv)
    try:
        fusion = FusionParams(**args.fusion)
    except (TypeError, ValueError) as e:
        ap.error(f"--fusion: {e}")
    sc = load_scenario(args.scenario) if args.scenario else default_scenario()
    try:
        detector = load_detector(args.detector_model)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.seeds:
        runs = []
        for seed in args.seeds:
            r = run_once(sc, seed, args.loops, detector, fusion)
            runs.append({"seed": seed, **r})
            print(f"seed {seed}: victim errors {np.round(r['errors_m'], 3).tolist()} m, false victims "
                  f"{r['false_victims']}; after one loop {np.round(r['errors_after_one_loop_m'], 3).tolist()}; "
                  f"fix error mean {r['fix_error_mean_m'] * 1000:.1f} mm, max {r['fix_error_max_m']:.2f} m, "
                  f"{r['fixes_over_0_5_m']} over 0.5 m")
        ok = sum(max(r["errors_m"]) < 0.3 and r["false_victims"] == 0 for r in runs)
        out = {"scenario": sc.site_id, "loops": args.loops, "runs": runs, "all_within_0_3_m_no_false": ok}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
        print(f"{ok} of {len(runs)} runs with every victim within 0.3 m and no false victim; wrote {args.json}")
        return 0
    out = run_once(sc, args.seed, args.loops, detector, fusion)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    errs, false = out["errors_m"], out["false_victims"]
    det = out["detector_on_path"]
    print("detector along the path: " + ", ".join(f"{k} links called human {v['declared_human']}/{v['links']}"
                                                  for k, v in det.items()))
    print(f"victim errors {np.round(errs, 3).tolist()} m, false victims {false}, "
          f"fix error mean {out['fix_error_mean_m'] * 1000:.1f} mm (p95 {out['fix_error_p95_m'] * 1000:.1f} mm, "
          f"max {out['fix_error_max_m']:.2f} m, {out['fixes_over_0_5_m']} over 0.5 m), "
          f"{out['epochs']} epochs in {out['wall_time_s']:.1f} s")
    for method, m in out["fusion_methods"].items():
        print(f"fusion {method}: victim errors {np.round(m['errors_m'], 3).tolist()} m, false victims "
              f"{m['false_victims']}, victims() {m['victims_s']:.3f} s on {out['links']} links "
              f"(adding them {m['add_s']:.1f} s)")
    return 0


def run_once(sc, seed: int, loops: float, detector: DetectorParams, fusion: FusionParams = FusionParams()) -> dict:
    """One traversal: the fusion's victims against the truth, and the error curve."""
    emu = emulator_for(sc, seed, detector)
    views = anchor_views(sc)
    truth = [np.asarray(b.position) for b in sc.scene.bodies]
    r = sc.robots[0]
    pts = np.vstack([r.path, r.path[:1]]) if r.loop else np.asarray(r.path)
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    n_epochs = int(loops * length / r.speed_m_s * sc.timing.rate_hz)
    one_loop = int(length / r.speed_m_s * sc.timing.rate_hz)
    after_one = None
    grid = ShadowGrid((0, 0), sc.room.size_m[:2], fusion, walls=sc.scene.plan().wall_rows())     # the plan, as the robot
    observations, add_s = [], 0.0
    fix_err, curve, t0 = [], [], time.perf_counter()
    calls = {k: [0, 0] for k in ("body", "slab", "clear")}      # links of each truth: [declared human, all]
    bar = Bar(n_epochs)
    for e in range(n_epochs):
        bar.step(f"seed {seed} epoch {e + 1}")
        t = e / sc.timing.rate_hz
        out = emu.epoch(t, views, sc.timing.mode == "simultaneous")
        res = out.result
        if res.fix is None:
            continue
        fix_err.append(float(np.linalg.norm(res.fix.position_m - out.truth_m)))
        for i, ft in enumerate(res.features):
            if ft is not None:
                observations.append(LinkObservation(views[i].enu_m, res.fix.position_m, res.fix.cov_m2, t,
                                                    ft.confidence))
                t_add = time.perf_counter()
                grid.add(observations[-1])
                add_s += time.perf_counter() - t_add
                c = calls[link_truth(views[i].enu_m, out.truth_m, sc.scene)]
                c[0] += int(ft.reported_human)
                c[1] += 1
        if e + 1 == one_loop:
            after_one = match(grid.victims(), truth)
        if (e + 1) % 20 == 0 or e == n_epochs - 1:
            errs, false = match(grid.victims(), truth)
            curve.append({"poses": e + 1, "errors_m": errs, "false_victims": false})
            sys.stderr.write(f"\r{e + 1}/{n_epochs} poses, errors {np.round(errs, 3).tolist()}, "
                             f"false {false}   ")
    sys.stderr.write("\n")
    wall = time.perf_counter() - t0
    t1 = time.perf_counter()
    victims = grid.victims()
    errs, false = match(victims, truth)
    methods = {grid.params.method: {"errors_m": errs, "false_victims": false, "add_s": add_s,
                                    "victims_s": time.perf_counter() - t1}}
    # the same links through the other fusion method (the shipped one against the least-squares image)
    other = "tomography" if grid.params.method == "pursuit" else "pursuit"
    g = ShadowGrid((0, 0), sc.room.size_m[:2], replace(grid.params, method=other), walls=grid.walls)
    t1 = time.perf_counter()
    for o in observations:
        g.add(o)
    t2 = time.perf_counter()
    m_errs, m_false = match(g.victims(), truth)
    methods[other] = {"errors_m": m_errs, "false_victims": m_false, "add_s": t2 - t1,
                      "victims_s": time.perf_counter() - t2}
    return {"scenario": sc.site_id, "seed": seed, "epochs": n_epochs, "truth_m": [t.tolist() for t in truth],
            "victims": [{"enu_m": v.enu_m.tolist(), "sigma_m": v.sigma_m, "detections": v.detections,
                         "score": v.score} for v in victims],
            "errors_m": errs, "false_victims": false,
            "detector_on_path": {k: {"declared_human": v[0], "links": v[1]} for k, v in calls.items()},
            "errors_after_one_loop_m": None if after_one is None else after_one[0],
            "false_victims_after_one_loop": None if after_one is None else after_one[1],
            "fix_error_mean_m": float(np.mean(fix_err)), "fix_error_median_m": float(np.median(fix_err)),
            "fix_error_p95_m": float(np.percentile(fix_err, 95)),
            "fix_error_max_m": float(np.max(fix_err)),
            # a wild link that left the wrong link in: fixes metres off
            "fixes_over_0_5_m": int(np.sum(np.asarray(fix_err) > 0.5)),
            "error_vs_poses": curve, "wall_time_s": wall, "links": len(observations),
            "fusion_methods": methods,
            "path_m": [path_position(r.path, e / sc.timing.rate_hz, r.speed_m_s, r.loop).tolist()
                       for e in range(0, n_epochs, 10)]}


if __name__ == "__main__":
    sys.exit(main())
