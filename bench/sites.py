"""Generated sites: write them, or run the whole chain on held-out ones.

    python bench/sites.py --generate N --seed S --out DIR      # N scenario files, seeds S .. S+N-1
    python bench/sites.py --sites 30 --json FILE               # the benchmark (held-out seeds 1000..)
    python bench/sites.py --quick --json FILE                  # 5 sites
    python bench/sites.py --sites 5 --gps standalone --json F  # standalone-GPS anchors (2-5 m)
    python bench/sites.py --quick --links-out DIR --json FILE  # also save each site's fusion input
    python bench/sites.py --refuse DIR --json FILE             # only the fusion again, on those links
    python bench/sites.py --refuse DIR --fusion '{"evidence": "anchor_rate", "threshold": 5}' --json F
    python bench/sites.py --sites 30 --search sweep --json F   # the robots sweep every room in lanes

Each site (``common.edge.site_generator``) runs without the network, as
``bench/victims.py`` does: every robot drives one loop of its path (or
``--max-epochs``) at the site's epoch rate through the emulated front end and
the shipped receiver; its odometry and fixes are tracked
(``common.estimation.tracking``); all robots' detections, placed at the
tracked positions, fuse into one shadow grid, as at the command center.  The
fix error figures are the tracked estimate's over every epoch (``raw_*``: the
UWB fixes alone, over the epochs that had one).  Reported per site, pooled, and by category (anchors
outside / inside, concrete / none, standing / sitting / lying victims): fix
error median, p95 and the fraction over 0.5 m; victims found within 0.3 and
0.5 m, false victims per site; the detector's calls per link class (and how many of
its links the receiver did not judge: the plan put their direct path under the link
budget).  ``--refuse`` also counts the links not judged and the calls on the links
through the plan's walls with no body or rubble near them, by their planned first-path
E/N0 (``calls_by_planned_snr``).  Per victim
also the links that reached the fusion and that its body alone shadows by 3 dB or
more (``victim_links``), and the figures over the "observable" victims, those with
at least the fusion's ``min_detections`` of them.

Seeds: the benchmark's sites are drawn from seeds 1000 and up, which nothing
in the project was fitted on (the detector was fitted on the paper's six cases;
no threshold was fitted on a generated site).  Sites run two at a time (this
machine has two cores); the JSON holds the seeds and every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import common.edge.one_thread  # noqa: E402,F401  (one BLAS thread per process: sites run in parallel)
from bench._progress import Bar  # noqa: E402
from bench.victims import link_truth, match, shadowing_bodies  # noqa: E402
from common.detection.fusion import FusionParams, LinkObservation, ShadowGrid  # noqa: E402
from common.detection.detector import DetectorParams, fit_classes, log_likelihood_ratio  # noqa: E402
from common.edge.detector_file import load_detector, save_detector  # noqa: E402
from common.edge.pulse_library import load_pulse_set  # noqa: E402
from common.edge.site_generator import SEARCH_PATTERNS, SWEEP_LANE_M, generate_site  # noqa: E402
from common.emulation.robot_model import AnchorView, CoefficientPulse  # noqa: E402
from common.estimation.budget import first_path_snr_db  # noqa: E402
from common.estimation.params import EpochGeometry  # noqa: E402
from common.propagation.scene import Scene, link_response, segment_crossings  # noqa: E402

HELD_OUT_BASE = 1000


def anchor_views(sc, rng):
    """Anchors as the robot hears them: announced with their GPS error, placed at their truth."""
    ps = load_pulse_set(max(a.pulse for a in sc.anchors) + 1)
    out = []
    for a in sc.anchors:
        enu = sc.anchor_enu(a)
        told = enu + rng.normal(0, a.gps_sigma_m, 3) if a.gps_sigma_m > 0 else enu
        pulse = CoefficientPulse(ps.coefficients[a.pulse], ps.basis.order, ps.basis.knot_s)
        out.append(AnchorView(a.id, told, enu, pulse, 1000 + a.pulse))
    return out


def slab_class(anchor, robot, scene) -> str:
    """The link class of a link through slabs, for the per-material detector table:
    ``slab:<material>`` for the most attenuating material of the plan's walls and doors
    on it, or ``rubble:<material>`` when rubble attenuates it more."""
    f = np.linspace(3.5e9, 10e9, 8)
    best, loss_best = "slab:none", 0.0
    for kind, mat in sorted({("rubble" if s.kind == "rubble" else "slab", s.material) for s in scene.slabs}):
        part = tuple(s for s in scene.slabs if s.material == mat and (s.kind == "rubble") == (kind == "rubble"))
        h = link_response(f, anchor, robot, Scene(slabs=part))
        if h is not None:
            loss = float(np.mean(-20 * np.log10(np.abs(h) + 1e-30)))
            if loss > loss_best:
                best, loss_best = f"{kind}:{mat}", loss
    return best


def wrong_plan(scene: Scene, rng) -> Scene:
    """The plan after a collapse, as out of date as plans are: one wall or door (not an
    exterior one when there are partitions) missing, every other moved by up to 30 cm
    across itself."""
    plan = list(scene.plan().slabs)
    if plan:
        plan.pop(int(rng.integers(len(plan))))
    moved = []
    for s in plan:
        d = np.subtract(s.p1, s.p0)
        nrm = np.array([-d[1], d[0]]) / np.hypot(*d)
        off = nrm * rng.uniform(-0.3, 0.3)
        moved.append(s.model_copy(update={"p0": tuple(np.add(s.p0, off)), "p1": tuple(np.add(s.p1, off))}))
    return Scene(slabs=tuple(moved))


def run_site(seed: int, gps: str, max_epochs: int | None, plan: str = "known",
             detector_model: Path | None = None, keep_rows: bool = False, links_dir: Path | None = None,
             search: str = "tour") -> dict:
    g = generate_site(seed, gps=gps, search=search)
    sc = g.scenario
    robot_plan = {"known": sc.scene.plan(), "none": None,
                  "wrong": wrong_plan(sc.scene, np.random.default_rng([seed, 7]))}[plan]
    detector = load_detector(detector_model)
    rows = []
    t0 = time.perf_counter()
    truth = [np.asarray(b.position) for b in sc.scene.bodies]
    # the command center knows the plan the robots know
    grid = ShadowGrid((0, 0), sc.room.size_m[:2], walls=None if robot_plan is None else robot_plan.wall_rows())
    fix_err, track_err, epochs, no_fix, resets, realigned = [], [], 0, 0, 0, 0
    calls: dict[str, list[int]] = {}
    track_counts: dict[str, int] = {}
    kept: list[tuple] = []                   # the fusion's input, for --links-out
    # per victim, the links the fusion received that its body alone shadows by 3 dB or more
    revealing = {b.id: 0 for b in sc.scene.bodies}
    for k, r in enumerate(sc.robots):
        rng = np.random.default_rng([seed, k])
        emu = sc.emulator(r, rng, detector, plan=robot_plan)
        views = anchor_views(sc, np.random.default_rng([seed, 99]))
        pts = np.vstack([r.path, r.path[:1]])
        length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        n = int(length / r.speed_m_s * sc.timing.rate_hz)
        if max_epochs:
            n = min(n, max_epochs)
        for e in range(n):
            t = e / sc.timing.rate_hz
            out = emu.epoch(t, views, sc.timing.mode == "simultaneous")
            epochs += 1
            res = out.result
            track_err.append(float(np.linalg.norm(out.track_m[:2] - out.truth_m[:2])) if out.track_m is not None
                             else np.inf)
            if res.fix is None:
                no_fix += 1
                continue
            fix_err.append(float(np.linalg.norm(res.fix.position_m[:2] - out.truth_m[:2])))
            # detections are placed where the robot is tracked (the command center's input)
            where, cov = (out.track_m, out.track_cov_m2) if out.track_m is not None else (res.fix.position_m,
                                                                                          res.fix.cov_m2)
            for i, ft in enumerate(res.features):
                if ft is None:
                    continue
                grid.add(LinkObservation(views[i].enu_m, where, cov, t, ft.confidence))
                if links_dir is not None:
                    kept.append((views[i].enu_m, where, cov, t, ft.confidence, ft.judged))
                cls = link_truth(views[i].true_enu_m, out.truth_m, sc.scene)
                if cls == "body":
                    for bid in shadowing_bodies(views[i].true_enu_m, out.truth_m, sc.scene):
                        revealing[bid] += 1
                if cls == "slab":
                    cls = slab_class(views[i].true_enu_m, out.truth_m, sc.scene)
                c = calls.setdefault(cls, [0, 0, 0])
                c[0] += int(ft.reported_human)
                c[1] += 1
                c[2] += int(not ft.judged)
                if keep_rows:
                    rows.append({"site": seed, "case": cls, "human": cls == "body",
                                 "features": [ft.excess_att_db, ft.phase_nl_rad,
                                              None if np.isnan(ft.excess_delay_m) else ft.excess_delay_m,
                                              ft.peak_ratio_db]})
        resets += emu.resets
        realigned += emu.realigned
        for k_, v_ in emu.track.counts.items():
            track_counts[k_] = track_counts.get(k_, 0) + v_
    victims = grid.victims()
    errs, false = match(victims, truth)
    if links_dir is not None:
        save_links(links_dir / f"links_{seed}.npz", kept, [revealing[b.id] for b in sc.scene.bodies])
    fe = np.asarray(fix_err) if fix_err else np.array([np.inf])
    te = np.asarray(track_err) if track_err else np.array([np.inf])
    return {"seed": seed, "labels": g.labels, "symbol_period_s": sc.radio.symbol_period_s,
            "epochs": epochs, "epochs_without_fix": no_fix,
            # the tracked estimate (odometry and fixes) over every epoch: what the robot reports
            "fix_error_median_m": float(np.quantile(te, 0.5, method="higher")),
            "fix_error_p95_m": float(np.quantile(te, 0.95, method="higher")),
            "fraction_over_0_5_m": float(np.mean(te > 0.5)),
            # the UWB fixes alone, over the epochs that had one
            "raw_fix_error_median_m": float(np.median(fe)), "raw_fix_error_p95_m": float(np.percentile(fe, 95)),
            "raw_fraction_over_0_5_m": float((np.sum(fe > 0.5) + no_fix) / max(epochs, 1)),
            "victim_errors_m": errs, "victim_postures": [b.posture for b in sc.scene.bodies],
            "victim_places": [v["where"] for v in g.labels["victims"]],
            "victim_links": [revealing[b.id] for b in sc.scene.bodies],
            "false_victims": false, "detector_calls": {k: {"declared_human": v[0], "links": v[1],
                                                           "not_judged": v[2]}
                                                       for k, v in sorted(calls.items())},
            "rows": rows, "resets": resets, "realigned": realigned, "track": track_counts, "wall_time_s": time.perf_counter() - t0,
            "timing": sc.site_timing.describe()}


def save_links(path: Path, kept: list[tuple], victim_links: list[int]) -> None:
    """The fusion's input of a site (anchor, robot estimate, its covariance, time, p_human and
    whether it was judged per link; and per victim the links that its body shadows), so that a
    fusion can be run again on it (``--refuse``) without the radio chain."""
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = list(zip(*kept)) if kept else [[], [], [], [], [], []]
    np.savez_compressed(path, anchor_m=np.reshape(cols[0], (-1, 3)), robot_m=np.reshape(cols[1], (-1, 3)),
                        robot_cov_m2=np.reshape(cols[2], (-1, 3, 3)), t=np.asarray(cols[3], float),
                        p_human=np.asarray(cols[4], float), judged=np.asarray(cols[5], bool),
                        victim_links=np.asarray(victim_links, int))


def planned_snr_db(sc, anchors_m: np.ndarray, robots_m: np.ndarray) -> np.ndarray:
    """Per saved link, the first-path ``E / N0`` (dB) the site's plan and link budget predict at
    the saved robot position (inf where it crosses nothing on the plan): the receiver's rule
    (:mod:`common.estimation.judging`) judges a link over ``judge_min_snr_db``; it applies it at
    each link's leave-one-out fix, within the fix's noise of these positions."""
    cfg = sc.radio.config()
    params = sc.receiver_params()
    plan = sc.scene.plan()
    out = np.full(len(anchors_m), np.inf)
    if not plan.slabs:
        return out
    f = np.linspace(cfg.front_end.f_lo_hz, cfg.front_end.f_hi_hz, 64)
    for a in np.unique(np.round(anchors_m, 6), axis=0):
        rows = np.flatnonzero(np.all(np.isclose(anchors_m, a, atol=1e-5), axis=1))
        g = EpochGeometry(np.repeat(a[None], len(rows), axis=0), np.zeros(len(rows)), None, None, None,
                          cfg.path_loss_exponent, plan)
        _, loss = g.plan_link_view(f, robots_m[rows])
        d = np.maximum(np.linalg.norm(robots_m[rows] - a, axis=1), 1e-3)
        snr = first_path_snr_db(params.budget_1m_db, d ** (-cfg.path_loss_exponent / 2), loss)
        out[rows] = np.where(loss > 0, snr, np.inf)
    return out


#: the planned first-path E/N0 bins (dB) of ``--refuse``'s table of calls
SNR_BINS_DB = (-np.inf, 0, 10, 15, 20, 25, 30, 40, 50, np.inf)


def calls_by_planned_snr(sc, d, snr: np.ndarray) -> list[dict]:
    """Share of the saved links called a body per planned E/N0 bin, over the links through the
    plan's walls with no body within 0.8 m of them and no rubble on them (what the call
    should be: clear)."""
    a, r = d["anchor_m"], d["robot_m"]
    quiet = np.isfinite(snr)
    for b in sc.scene.bodies:
        quiet &= _segment_point_distance(a[:, :2], r[:, :2], np.asarray(b.position)) >= 0.8
    rubble = Scene(slabs=tuple(s for s in sc.scene.slabs if s.kind == "rubble"))
    if rubble.slabs:
        quiet &= ~np.array([bool(h) for h in segment_crossings(a, r, rubble)])
    out = []
    for lo, hi in zip(SNR_BINS_DB[:-1], SNR_BINS_DB[1:]):
        m = quiet & (snr >= lo) & (snr < hi)
        out.append({"snr_db": [lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None],
                    "links": int(m.sum()), "called_body": int((d["p_human"][m] > 0.5).sum())})
    return out


def off_report_cause(sc, q: np.ndarray, anchors_m: np.ndarray) -> str:
    """What is near a reported victim more than 0.5 m from every true one (a diagnosis, first
    match wins): "beside_victim" (a victim within 1 m: found, but 0.5-1 m off, or a second
    report of it), "rubble" (within 0.6 m of a rubble slab), "anchor" (within 1 m of an
    anchor), "wall" (within 0.6 m of a wall or door of the plan), else "open"."""
    def near(kind_ok, reach):
        return any(_segment_point_distance(np.array([s.p0]), np.array([s.p1]), q)[0] < reach
                   for s in sc.scene.slabs if kind_ok(s.kind))
    if any(np.hypot(*(q - np.asarray(b.position))) < 1.0 for b in sc.scene.bodies):
        return "beside_victim"
    if near(lambda k: k == "rubble", 0.6):
        return "rubble"
    if np.any(np.hypot(*(np.unique(anchors_m[:, :2], axis=0) - q).T) < 1.0):
        return "anchor"
    return "wall" if near(lambda k: k != "rubble", 0.6) else "open"


def _segment_point_distance(a: np.ndarray, b: np.ndarray, q: np.ndarray) -> np.ndarray:
    u = a - b
    s = np.clip(((q - b) * u).sum(axis=1) / np.maximum((u ** 2).sum(axis=1), 1e-12), 0, 1)
    return np.hypot(*(b + s[:, None] * u - q).T)


def refuse(path: Path, gps: str = "rtk", plan: str = "known", search: str = "tour",
           fusion: FusionParams = FusionParams()) -> dict:
    """The victims of the fusion ``fusion`` on a site's saved links (``links_<seed>.npz``), with
    the site's plan known to it (``plan``: "known" or "none"; the links were saved with
    whichever plan the robots had)."""
    seed = int(path.stem.split("_")[-1])
    g = generate_site(seed, gps=gps, search=search)
    sc = g.scenario
    d = np.load(path)
    grid = ShadowGrid((0, 0), sc.room.size_m[:2], fusion,
                      walls=sc.scene.plan().wall_rows() if plan == "known" else None)
    # which links the receiver judged (links saved before schema 4: its rule at the saved
    # positions); the fusion weighs every link's call against its group's (docs/detection.md)
    snr = planned_snr_db(sc, d["anchor_m"], d["robot_m"])
    if plan != "known":                   # a robot with no plan judges every link
        judged = np.ones(d["t"].size, bool)
    else:
        judged = d["judged"] if "judged" in d.files else snr >= sc.receiver_params().judge_min_snr_db
    for a, r, c, t, p in zip(d["anchor_m"], d["robot_m"], d["robot_cov_m2"], d["t"], d["p_human"]):
        grid.add(LinkObservation(a, r, c, float(t), float(p)))
    victims = grid.victims()
    errs, false = match(victims, [np.asarray(b.position) for b in sc.scene.bodies])
    out = {"seed": seed, "victim_errors_m": errs, "victim_postures": [b.posture for b in sc.scene.bodies],
           "victim_places": [v["where"] for v in g.labels["victims"]], "false_victims": false,
           "links": int(d["t"].size), "not_judged": int((~judged).sum()),
           "calls_by_planned_snr": calls_by_planned_snr(sc, d, snr),
           "off_reports": [off_report_cause(sc, v.enu_m[:2], d["anchor_m"]) for v in victims
                           if not any(np.hypot(*(v.enu_m[:2] - np.asarray(b.position))) <= 0.5
                                      for b in sc.scene.bodies)]}
    if "victim_links" in d.files:
        out["victim_links"] = d["victim_links"].tolist()
    return out


def fit_detector(rows: list[dict], pfa: float) -> DetectorParams:
    """The likelihood test fitted on generated sites' links: a Gaussian per link class
    (clear, each plan material, each rubble material, body; classes with too few rows
    pooled as ``slab:other``), and the offset that puts a fraction ``pfa`` of the
    not-human rows above 0."""
    from collections import Counter
    usable = [r for r in rows if r["features"][2] is not None]
    counts = Counter(r["case"] for r in usable)
    labels = [r["case"] if counts[r["case"]] >= 30 else "slab:other" for r in usable]
    x = np.array([r["features"] for r in usable], float)
    classes = fit_classes(x, labels, {"body"})
    s = log_likelihood_ratio(np.clip(x, -1e9, 1e9), classes)
    human = np.array([r["human"] for r in usable])
    return DetectorParams(classes=classes, offset=-float(np.quantile(s[~human], 1 - pfa)))


def victims_summary(runs: list[dict]) -> dict:
    """Victims found and false victims, pooled and by posture; and over the victims that the
    run let the links see ("observable": at least the fusion's ``min_detections`` links that
    the body alone shadows by 3 dB or more reached the fusion; a victim no link passes
    through cannot be found by any detector, and how many are is the robots' paths' doing)."""
    def pool(errs, rs):
        return {"victims": len(errs),
                "found_within_0_3_m": float(np.mean(np.asarray(errs) <= 0.3)) if errs else None,
                "found_within_0_5_m": float(np.mean(np.asarray(errs) <= 0.5)) if errs else None,
                **({"false_victims_per_site": float(np.mean([r["false_victims"] for r in rs]))} if rs else {})}

    def victims(rs, keep=lambda posture, links: True):
        return [e for r in rs for e, p, n in zip(r["victim_errors_m"], r["victim_postures"],
                                                 r.get("victim_links", [None] * len(r["victim_errors_m"])))
                if keep(p, n)]
    out = {"pooled": pool(victims(runs), runs)}
    for posture in ("standing", "sitting", "lying"):
        out[f"victims_{posture}"] = pool(victims(runs, lambda p, n, q=posture: p == q), [])
    if all("victim_places" in r for r in runs):
        # where the generator put them: in the open, behind a wall or door, against one, by
        # rubble, beside another victim
        placed = [(e, w) for r in runs for e, w in zip(r["victim_errors_m"], r["victim_places"])]
        out["victims_by_place"] = {w: pool([e for e, x in placed if x == w], [])
                                   for w in sorted({x for _, x in placed})}
    if all("victim_links" in r for r in runs):
        need = FusionParams().min_detections
        seen = victims(runs, lambda p, n: n >= need)
        out["observable"] = {"min_links": need, "fraction_of_victims": len(seen) / max(1, len(victims(runs))),
                             **pool(seen, [])}
        for posture in ("standing", "sitting", "lying"):
            out[f"observable_{posture}"] = {
                "fraction_of_victims": (len(victims(runs, lambda p, n, q=posture: p == q and n >= need))
                                        / max(1, len(victims(runs, lambda p, n, q=posture: p == q)))),
                **pool(victims(runs, lambda p, n, q=posture: p == q and n >= need), [])}
    return out


def summarize(runs: list[dict]) -> dict:
    def pool(rs):
        if not rs:
            return None
        errs = [e for r in rs for e in r["victim_errors_m"]]
        fe_med = float(np.median([r["fix_error_median_m"] for r in rs]))
        return {"sites": len(rs), "fix_error_median_of_sites_m": fe_med,
                "raw_fix_error_median_of_sites_m": float(np.median([r["raw_fix_error_median_m"] for r in rs])),
                "raw_fraction_over_0_5_m": float(np.sum([r["raw_fraction_over_0_5_m"] * r["epochs"] for r in rs])
                                                 / max(1, sum(r["epochs"] for r in rs))),
                "fix_error_p95_worst_site_m": float(max(r["fix_error_p95_m"] for r in rs)),
                "fraction_over_0_5_m": float(np.sum([r["fraction_over_0_5_m"] * r["epochs"] for r in rs])
                                             / max(1, sum(r["epochs"] for r in rs))),
                "victims": len(errs),
                "found_within_0_3_m": float(np.mean(np.asarray(errs) <= 0.3)) if errs else None,
                "found_within_0_5_m": float(np.mean(np.asarray(errs) <= 0.5)) if errs else None,
                "false_victims_per_site": float(np.mean([r["false_victims"] for r in rs])),
                "resets": int(sum(r["resets"] for r in rs)),
                "realigned": int(sum(r.get("realigned", 0) for r in rs))}

    out = {"pooled": pool(runs),
           "anchors_outside": pool([r for r in runs if r["labels"]["anchors_outside"]]),
           "anchors_inside": pool([r for r in runs if not r["labels"]["anchors_outside"]]),
           "with_concrete": pool([r for r in runs if r["labels"]["concrete"]]),
           "without_concrete": pool([r for r in runs if not r["labels"]["concrete"]])}
    out.update({k: v for k, v in victims_summary(runs).items() if k != "pooled"})
    calls: dict[str, list[int]] = {}
    for r in runs:
        for k, v in r["detector_calls"].items():
            c = calls.setdefault(k, [0, 0, 0])
            c[0] += v["declared_human"]
            c[1] += v["links"]
            c[2] += v.get("not_judged", 0)
    # "fraction": of the links of the class called a body (a link not judged is not); "of_judged":
    # of those judged
    out["detector_calls"] = {k: {"declared_human": v[0], "links": v[1], "not_judged": v[2],
                                 "fraction": v[0] / max(v[1], 1), "of_judged": v[0] / max(v[1] - v[2], 1)}
                             for k, v in sorted(calls.items())}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generate", type=int, metavar="N", help="write N scenario files and stop")
    ap.add_argument("--seed", type=int, default=HELD_OUT_BASE, help="first seed (default: the held-out %(default)s)")
    ap.add_argument("--out", type=Path, help="folder for --generate")
    ap.add_argument("--sites", type=int, default=30)
    ap.add_argument("--quick", action="store_true", help="5 sites, at most 300 epochs per robot")
    ap.add_argument("--max-epochs", type=int, help="epochs per robot at most (default: one loop)")
    ap.add_argument("--gps", choices=("rtk", "standalone", "mixed"), default="rtk")
    ap.add_argument("--plan", choices=("known", "none", "wrong"), default="known",
                    help="the site's walls and doors as the robots know them: exactly, not at all, or out of "
                         "date (one missing, the others moved by up to 30 cm)")
    ap.add_argument("--search", choices=SEARCH_PATTERNS, default="tour",
                    help="the robots' search pattern: a few random points per room, or lanes "
                         f"{SWEEP_LANE_M} m apart across every room")
    ap.add_argument("--detector-model", type=Path, help="detector model JSON (default: the shipped one)")
    ap.add_argument("--fit-detector", type=Path, metavar="MODEL",
                    help="fit the detector on these sites' links and write it (train on some seeds, then run "
                         "other seeds with --detector-model MODEL)")
    ap.add_argument("--fit-pfa", type=float, default=0.002, help="false-alarm rate of the fitted detector's offset")
    ap.add_argument("--links-out", type=Path, metavar="DIR",
                    help="save each site's fusion input (links_<seed>.npz) for --refuse")
    ap.add_argument("--refuse", type=Path, metavar="DIR",
                    help="run only the fusion again on the links saved by --links-out in DIR")
    ap.add_argument("--fusion", type=json.loads, default={}, metavar="JSON",
                    help="with --refuse: FusionParams fields, e.g. '{\"evidence\": \"anchor_rate\", \"threshold\": 5}'")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    if args.generate is not None:
        if args.out is None or args.generate < 1:
            ap.error("--generate N needs N >= 1 and --out DIR")
        args.out.mkdir(parents=True, exist_ok=True)
        for s in range(args.seed, args.seed + args.generate):
            g = generate_site(s, gps=args.gps, search=args.search)
            (args.out / f"site_{s}.toml").write_text(g.toml)
            print(f"{args.out / f'site_{s}.toml'}: {g.toml.splitlines()[1][2:]} {g.toml.splitlines()[2][2:]}")
        return 0
    if args.json is None:
        ap.error("give --json FILE (or --generate N --out DIR)")
    if args.refuse is not None:
        files = sorted(args.refuse.glob("links_*.npz"), key=lambda q: int(q.stem.split("_")[-1]))
        if not files:
            ap.error(f"no links_<seed>.npz in {args.refuse}")
        if args.plan == "wrong":
            ap.error("--refuse takes --plan known or none")
        try:
            fusion = FusionParams(**args.fusion)
        except (TypeError, ValueError) as e:
            ap.error(f"--fusion: {e}")
        runs = [refuse(q, args.gps, args.plan, args.search, fusion) for q in files]
        table = [{**b, "called_body": sum(r["calls_by_planned_snr"][k]["called_body"] for r in runs),
                  "links": sum(r["calls_by_planned_snr"][k]["links"] for r in runs)}
                 for k, b in enumerate(runs[0]["calls_by_planned_snr"])]
        out = {"refused": str(args.refuse), "fusion": args.fusion,
               "seeds": [r["seed"] for r in runs], "sites": runs,
               "summary": {**victims_summary(runs), "not_judged": sum(r["not_judged"] for r in runs),
                           "off_reports": {c: sum(r["off_reports"].count(c) for r in runs)
                                           for c in ("beside_victim", "rubble", "anchor", "wall", "open")},
                           "links": sum(r["links"] for r in runs), "calls_by_planned_snr": table}}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
        v = out["summary"]["pooled"]
        print(f"fusion again on {len(runs)} sites: victims within 0.3 m {v['found_within_0_3_m']:.0%}, within "
              f"0.5 m {v['found_within_0_5_m']:.0%}, {v['false_victims_per_site']:.1f} false victims per site; "
              f"wrote {args.json}")
        return 0
    n = 5 if args.quick else args.sites
    max_epochs = args.max_epochs or (300 if args.quick else None)
    seeds = list(range(args.seed, args.seed + n))
    bar = Bar(n)
    runs, t0 = [], time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = [pool.submit(run_site, s, args.gps, max_epochs, args.plan, args.detector_model,
                               args.fit_detector is not None, args.links_out, args.search) for s in seeds]
        for f in futures:
            r = f.result()
            runs.append(r)
            bar.step(f"site {r['seed']}")
    bar.close()
    if args.fit_detector is not None:
        model = fit_detector([row for r in runs for row in r["rows"]], args.fit_pfa)
        save_detector(model, args.fit_detector)
        print(f"fitted {len(model.classes)} classes on {sum(len(r['rows']) for r in runs)} links of seeds "
              f"{seeds[0]}-{seeds[-1]}; wrote {args.fit_detector}")
    for r in runs:
        r.pop("rows", None)
    out = {"seeds": seeds, "held_out": all(s >= HELD_OUT_BASE for s in seeds), "gps": args.gps, "plan": args.plan,
           "detector_model": str(args.detector_model) if args.detector_model else "shipped",
           "search": args.search, "max_epochs": max_epochs, "wall_time_s": time.perf_counter() - t0,
           "summary": summarize(runs), "sites": runs}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    p = out["summary"]["pooled"]
    print(f"{n} sites in {out['wall_time_s']:.0f} s: fix error median of sites {p['fix_error_median_of_sites_m'] * 100:.1f} cm, "
          f"worst site p95 {p['fix_error_p95_worst_site_m']:.2f} m, {p['fraction_over_0_5_m']:.1%} of epochs over 0.5 m; "
          f"victims within 0.3 m {p['found_within_0_3_m']:.0%}, within 0.5 m {p['found_within_0_5_m']:.0%}, "
          f"{p['false_victims_per_site']:.1f} false victims per site; {p['resets']} resets, {p['realigned']} captures "
          f"opened again on their code's period; wrote {args.json}")
    ob = out["summary"]["observable"]
    print(f"  observable victims (>= {ob['min_links']} links their body shadows): {ob['fraction_of_victims']:.0%} of "
          f"{p['victims']}; of them found within 0.3 m {ob['found_within_0_3_m'] or 0:.0%}, within 0.5 m "
          f"{ob['found_within_0_5_m'] or 0:.0%}")
    for r in runs:
        print(f"  site {r['seed']}: {r['labels']['rooms']} rooms, anchors {'out' if r['labels']['anchors_outside'] else 'in'}"
              f", Ts {r['symbol_period_s'] * 1e9:.0f} ns, fix median {r['fix_error_median_m'] * 100:.1f} cm p95 "
              f"{r['fix_error_p95_m'] * 100:.1f} cm, over 0.5 m {r['fraction_over_0_5_m']:.1%}, victims "
              f"{np.round(r['victim_errors_m'], 2).tolist()} (links {r['victim_links']}) false {r['false_victims']} "
              f"({r['wall_time_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
