"""Human-body detection on links: ROC against SNR, confusion table, blocked-link robustness.

    python bench/detection.py [--quick] --json out/detection.json [--channel-model none --image-order 0]
        [--write-model out/model.json]

Each trial places the robot on the floor of the 6 x 6 x 3 m room, picks one of
the anchors (the four upper corners; ``--anchors 5`` adds one at the middle of
the north wall), and puts an obstruction on that link 0.4-1.2 m from
the robot: nothing, a wood door (4.5 cm), a brick wall (25 cm) (each at up to
30 degrees from normal incidence, ``--max-yaw-deg``), a standing
human, a human behind the door, or a human behind the wall (a draw whose
obstruction also crosses another link is redrawn); and other materials
(:data:`EXTRA_CASES`, :data:`HELD_OUT_CASES`).  The robot receives all
anchors (the others clear), runs its epoch (ToA, fix, link transfer
functions, features) on the received samples only, and the target link's
features are scored.  Half of the trials (one seed) fit the decision rule (a
Gaussian per case, trials from --fit-min-snr up; the likelihood ratio of the
human cases against the others; the offset for 0.1 % false alarms on those
training trials); the other half (another seed) measure it.  A logistic
regression on the same features is reported as a baseline.  ``--print-model``
prints the fitted model as the shipped file ``common/data/detector_default.json``
holds it (six significant digits); ``--write-model FILE`` writes it at full
precision as a model robots load with ``--detector-model``.

Also: with five anchors and one link blocked by a body, the robot's position
error against the same trials without the body.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _progress import Bar  # noqa: E402  (bench/ is the script's folder)

from common.propagation.channel import Clock, Room  # noqa: E402
from common.detection.detector import (FEATURE_HI, FEATURE_LO, DetectorParams, fit_classes,  # noqa: E402
                              log_likelihood_ratio)
from common.edge.detector_file import default_detector, save_detector  # noqa: E402
from common.edge.pulse_library import load_pulse_set  # noqa: E402
from common.propagation.radio import AnchorPulse, RadioConfig, anchor_symbols, toa_context  # noqa: E402
from common.emulation.frontend import simulate_epoch  # noqa: E402
from common.estimation.params import EpochGeometry  # noqa: E402
from common.estimation.receiver import process_epoch  # noqa: E402
from common.propagation.scene import Body, Scene, Slab, link_response  # noqa: E402
from common.estimation.toa import get_estimator  # noqa: E402

ROOM = Room()
BOUNDS = (ROOM.lo, ROOM.hi)
H = 0.1
ANCHORS = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [0.1, 5.9, 2.9], [5.9, 5.9, 2.9], [3.0, 5.9, 2.9]])
#: The issue's six cases: the headline ROC is human (the last three) against not human (the first three).
CASES = ["none", "wood_door", "brick_wall", "human", "human_behind_door", "human_behind_wall"]
#: Other building materials, in both halves.  The shipped rule is fitted on the issue's six cases
#: only; these test how it carries over, and fit a second rule (``fitted_all_materials``) that
#: knows them too.  It cannot be shipped: a thin concrete wall (8-17 dB, its path 7-14 cm late)
#: and a body whose diffracted path the receiver still finds (14-19 dB, 2-5 cm late) overlap in
#: every feature but the lateness, and learning the one cost the other (docs/detection.md).
EXTRA_CASES = ["concrete_wall", "brick_partition", "light_wall", "human_behind_concrete"]
#: Tested, never fitted: concrete so thick (15-25 cm) that the receiver loses the path through it
#: and locks on one that goes round, as behind a body.  What one link alone cannot tell.
HELD_OUT_CASES = ["thick_concrete"]
HUMAN = {"human", "human_behind_door", "human_behind_wall", "human_behind_concrete"}

#: The slab of each case: kind, materials (one drawn), thickness range (m), half-length along
#: the slab (m), height (m).  ITU-R P.2040 materials (common.propagation.materials).
SLABS = {
    "door": ("door", ("wood",), (0.045, 0.045), 0.45, 2.1),
    "wall": ("wall", ("brick",), (0.25, 0.25), 0.6, 2.8),
    "concrete": ("wall", ("concrete",), (0.05, 0.10), 0.6, 2.8),
    "partition": ("wall", ("brick",), (0.10, 0.20), 0.6, 2.8),
    "light": ("wall", ("plasterboard", "glass"), (0.006, 0.025), 0.6, 2.8),
    "thick_concrete": ("wall", ("concrete",), (0.15, 0.25), 0.6, 2.8),
}
#: The slab on each case's link (None: no slab).
CASE_SLAB = {"none": None, "wood_door": "door", "brick_wall": "wall", "human": None,
             "human_behind_door": "door", "human_behind_wall": "wall", "concrete_wall": "concrete",
             "brick_partition": "partition", "light_wall": "light", "human_behind_concrete": "concrete",
             "thick_concrete": "thick_concrete"}


#: Highest the link may pass over a standing body's floor point and still cross it (the
#: body is 1.75 m tall; above ~1.6 m a link clears the head).
BODY_TOP_M = 1.6


def obstruction(case: str, robot: np.ndarray, anchor: np.ndarray, rng, max_yaw_deg: float = 60.0,
                slab_draw: str = "centred") -> Scene | None:
    """The scene of one trial: the obstruction on the robot->anchor link (None: no
    body can stand on this link 0.4 m or more from the robot, draw again)."""
    slab = CASE_SLAB[case]
    if slab is None and case not in HUMAN:
        return Scene()
    u = anchor[:2] - robot[:2]
    dist = np.linalg.norm(u)
    u /= dist
    n = np.array([-u[1], u[0]])
    if case in HUMAN:
        # the link climbs towards the ceiling anchor: the body stands where it still
        # crosses the body (until this session about 1 % of the human trials had the
        # link pass over the head, labelled human with no body on the link)
        hi = min(1.2, (BODY_TOP_M - robot[2]) * dist / (anchor[2] - robot[2]))
        if hi <= 0.4:
            return None
        r = rng.uniform(0.4, hi)
    else:
        r = rng.uniform(0.4, 1.2)
    slabs, bodies = [], []
    if slab is not None:
        kind, materials, (t_lo, t_hi), w, height = SLABS[slab]
        at = robot[:2] + u * (r - (0.3 if case in HUMAN else 0.0))
        material = materials[int(rng.integers(0, len(materials)))] if len(materials) > 1 else materials[0]
        thickness = float(rng.uniform(t_lo, t_hi)) if t_hi > t_lo else t_lo
        # the slab meets the link at up to max_yaw_deg from normal incidence (a site's
        # walls stand at every angle to its links; at 60 degrees the chord is 2 t)
        yaw = np.radians(rng.uniform(-max_yaw_deg, max_yaw_deg))
        along = np.cos(yaw) * n + np.sin(yaw) * u
        centre = at
        if slab_draw == "anywhere":
            # the link meets the slab anywhere along it, up to 15 % of its half-length from
            # an end, and the slab is 2 m high or more (a partition, as on the default site):
            # links that pass a slab's end or its top edge, which a centred 2.8 m slab never shows
            centre = at + along * (rng.uniform(-0.85, 0.85) * w)
            # and the link still passes under its top (it climbs to the anchor)
            r_cross = float(np.dot(at - robot[:2], u))
            z_cross = robot[2] + (anchor[2] - robot[2]) * r_cross / dist
            height = float(rng.uniform(min(max(2.0, z_cross + 0.02), height), height))
        slabs.append(Slab(kind=kind, material=material, p0=tuple(centre - along * w),
                          p1=tuple(centre + along * w), thickness=thickness, height=height))
    if case in HUMAN:
        at = robot[:2] + u * r + n * rng.uniform(-0.08, 0.08)
        bodies.append(Body(id="v", position=tuple(at), posture="standing",
                           heading_deg=float(np.degrees(np.arctan2(n[1], n[0]))) + rng.uniform(-20, 20)))
    return Scene(slabs=tuple(slabs), bodies=tuple(bodies))


def draw_trial(rng, case: str, anchors: np.ndarray, max_yaw_deg: float = 60.0, tries: int = 50,
               slab_draw: str = "centred"):
    """Robot position, target link and scene of one trial: the obstruction on the
    target link and on no other (a wall beside a body can also cross a second
    link; such draws are redrawn, the trial is about one obstructed link)."""
    probe = np.linspace(3.5e9, 10e9, 8)
    for _ in range(tries):
        robot = np.r_[rng.uniform(1.0, 5.0, 2), H]
        k = int(rng.integers(0, len(anchors)))
        scene = obstruction(case, robot, anchors[k], rng, max_yaw_deg, slab_draw)
        if scene is None:
            continue
        others = [link_response(probe, a, robot, scene) for j, a in enumerate(anchors) if j != k]
        if all(h is None or np.mean(-20 * np.log10(np.abs(h))) < 3.0 for h in others):
            return robot, k, scene
    raise RuntimeError(f"no trial geometry with only the target link obstructed ({case})")


class Rig:
    def __init__(self, cfg: RadioConfig, n_anchors: int):
        ps = load_pulse_set(max(n_anchors, 4))
        self.cfg = cfg
        self.anchors = ANCHORS[:n_anchors]
        self.pulses = [AnchorPulse(ps, i) for i in range(n_anchors)]
        self.codes = [anchor_symbols(cfg.n_symbols, 1000 + i) for i in range(n_anchors)]
        self.ctx = [toa_context(p, c, cfg, ps.basis.duration_s) for p, c in zip(self.pulses, self.codes)]
        self.est = get_estimator("dt_leading_edge")
        self.geometry = EpochGeometry.of(self.anchors, np.zeros(n_anchors), cfg, H, BOUNDS)
        self.detector = default_detector()

    def epoch(self, rng, robot, scene, snr_db, diffuse_seed):
        clock = Clock(rng.uniform(0, 10e-9), 0.0)
        frames, _ = simulate_epoch(rng, robot, self.anchors, self.pulses, self.codes, self.cfg, ROOM, scene,
                                   clock, snr_db=snr_db, diffuse_seed=diffuse_seed)
        return process_epoch(frames, self.ctx, self.geometry, self.est, self.cfg, self.detector)


def diffuse_seed(seed: int, si: int, ci: int, t: int) -> int:
    """The diffuse-multipath realization of trial ``t`` of case ``ci`` (index in
    :data:`ALL_CASES`) at SNR index ``si``: one per trial (it was drawn from the trial
    index alone, so every case and SNR of trial t shared one, and one strong early ray
    made the same look-alike of a wall in all six cases).  The issue's six cases keep the
    realizations they had before the extra materials came; those take a range of their own."""
    if ci < 8:
        return ((seed * 16 + si) * 8 + ci) * 100_000 + t
    return 10 ** 12 + ((seed * 16 + si) * 8 + ci - 8) * 100_000 + t


#: Every case, in the order that numbers their random streams.
ALL_CASES = CASES + EXTRA_CASES + HELD_OUT_CASES


def collect(rig: Rig, snrs, trials, seed, bar, max_yaw_deg: float = 60.0, cases=None,
            slab_draw: str = "centred") -> list[dict]:
    rows = []
    for si, snr in enumerate(snrs):
        for case in cases or CASES + EXTRA_CASES:
            ci = ALL_CASES.index(case)
            for t in range(trials):
                rng = np.random.default_rng([seed, si, ci, t])
                robot, k, scene = draw_trial(rng, case, rig.anchors, max_yaw_deg, slab_draw=slab_draw)
                res = rig.epoch(rng, robot, scene, snr, diffuse_seed(seed, si, ci, t))
                ft = res.features[k]
                err = float(np.linalg.norm(res.fix.position_m - robot)) if res.fix is not None else float("nan")
                slab = scene.slabs[0] if scene.slabs else None
                rows.append({"snr_db": snr, "case": case, "human": case in HUMAN,
                             "slab": None if slab is None else f"{slab.material} {slab.thickness * 100:.1f} cm",
                             "att_db": None if ft is None else ft.excess_att_db,
                             "phase_rad": None if ft is None else ft.phase_nl_rad,
                             # None also when the robot could not observe it (NaN)
                             "delay_m": None if ft is None or np.isnan(ft.excess_delay_m) else ft.excess_delay_m,
                             "peak_db": None if ft is None else ft.peak_ratio_db,
                             "used": bool(res.used[k]), "pos_err_m": err})
                bar.step(f"{case} @ {snr} dB")
    return rows


FEATURES = ("att_db", "phase_rad", "delay_m", "peak_db")      # common.detection.detector.FEATURES, as rows name them


def feature_matrix(rows) -> tuple[np.ndarray, np.ndarray]:
    keep = [r for r in rows if r["att_db"] is not None]
    x = np.array([[np.nan if r[k] is None else r[k] for k in FEATURES] for r in keep], float)
    return x.reshape(-1, len(FEATURES)), np.array([r["human"] for r in keep])


def fit_params(rows, min_snr_db: float, pfa: float = 0.001) -> DetectorParams:
    """The likelihood test: a Gaussian per case on the training rows from ``min_snr_db``
    up, and the offset that puts a fraction ``pfa`` of their not-human rows of the
    issue's cases (:data:`CASES`) above 0 (a Neyman-Pearson operating point; the ROC
    does not depend on it).  Rows of other cases shape their classes, not the offset:
    concrete that hides the path through it reads like a body, and its rows would set
    the operating point alone."""
    keep = [r for r in rows if r["snr_db"] >= min_snr_db and r["att_db"] is not None]
    x, _ = feature_matrix(keep)
    classes = fit_classes(x, [r["case"] for r in keep], HUMAN)
    s, y = scores([r for r in keep if r["case"] in CASES], DetectorParams(classes=classes, offset=0.0))
    return DetectorParams(classes=classes, offset=-float(np.quantile(s[~y], 1 - pfa)))


def score_rows(rows, fn) -> tuple[np.ndarray, np.ndarray]:
    """``fn(feature matrix)`` for the rows with features, -inf for the others; and the truth."""
    s = np.full(len(rows), -np.inf)
    have = [i for i, r in enumerate(rows) if r["att_db"] is not None]
    if have:
        s[have] = fn(feature_matrix([rows[i] for i in have])[0])
    return s, np.array([r["human"] for r in rows])


def scores(rows, p: DetectorParams) -> tuple[np.ndarray, np.ndarray]:
    return score_rows(rows, lambda x: log_likelihood_ratio(x, p.classes) + p.offset)


def logistic_baseline(rows, min_snr_db: float, features=FEATURES):
    """Baseline: one linear boundary (logistic regression) on the same features."""
    keep = [r for r in rows if r["snr_db"] >= min_snr_db and r["att_db"] is not None]
    idx = [FEATURES.index(f) for f in features]
    lo, hi = np.array(FEATURE_LO)[idx], np.array(FEATURE_HI)[idx]
    x, y = feature_matrix(keep)
    x, y = np.nan_to_num(np.clip(x[:, idx], lo, hi)), y.astype(float)      # an unobserved delay reads 0
    mu, sd = x.mean(0), x.std(0) + 1e-9

    def loss(w):
        s = np.clip(w[0] + ((x - mu) / sd) @ w[1:], -40, 40)
        return np.mean(np.log1p(np.exp(s)) - y * s) + 1e-3 * np.sum(w[1:] ** 2)

    w = minimize(loss, np.zeros(len(idx) + 1), method="BFGS").x

    def baseline_scores(rs):
        return score_rows(rs, lambda xr: w[0] + ((np.nan_to_num(np.clip(xr[:, idx], lo, hi)) - mu) / sd) @ w[1:])
    return {"features": list(features), "weights_standardized": w.tolist()}, baseline_scores


def model_json(p: DetectorParams) -> str:
    """The model as the shipped ``common/data/detector_default.json`` holds it: every
    number to six significant digits (what :meth:`DetectorParams.from_dict` reads)."""
    def g6(v):
        return [g6(x) for x in v] if isinstance(v, list) else float(f"{v:.6g}") if isinstance(v, float) else v
    d = p.to_dict()
    d["offset"] = g6(d["offset"])
    for c in d["classes"]:
        c["mean"], c["cov"] = g6(c["mean"]), g6(c["cov"])
    return json.dumps(d, indent=1)


def roc(s, y) -> dict:
    thr = np.unique(np.r_[s[np.isfinite(s)], np.inf])
    pd = np.array([np.mean(s[y] >= t) for t in thr])
    pfa = np.array([np.mean(s[~y] >= t) for t in thr])
    ok = pfa <= 0.01
    order = np.argsort(pfa)
    auc = float(np.trapezoid(pd[order], pfa[order]))
    return {"pfa": pfa.tolist(), "pd": pd.tolist(), "pd_at_pfa_1pct": float(pd[ok].max()) if ok.any() else 0.0,
            "auc": auc}


def confusion(rows, declared) -> dict:
    """Per case: how many of its links the rule declared a body, out of how many."""
    cases = dict.fromkeys(r["case"] for r in rows)
    return {c: {"declared_human": int(sum(bool(d) for d, r in zip(declared, rows) if r["case"] == c)),
                "trials": int(sum(1 for r in rows if r["case"] == c))} for c in cases}


def blocked_fifth(seed, trials, snr, bar, cfg: RadioConfig = RadioConfig()) -> dict:
    rig = Rig(cfg, 5)
    with_body, without = [], []
    for t in range(trials):
        rng = np.random.default_rng([seed, 77, t])
        scene = None
        while scene is None:                 # a robot from which a body can stand on the link
            robot = np.r_[rng.uniform(1.0, 5.0, 2), H]
            scene = obstruction("human", robot, rig.anchors[0], rng)
        state = rng.bit_generator.state
        res_b = rig.epoch(rng, robot, scene, snr, seed * 7 + t)
        rng.bit_generator.state = state
        res_c = rig.epoch(rng, robot, Scene(), snr, seed * 7 + t)
        with_body.append(float(np.linalg.norm(res_b.fix.position_m - robot)))
        without.append(float(np.linalg.norm(res_c.fix.position_m - robot)))
        bar.step("5 anchors, one blocked")
    wb, wc = np.array(with_body), np.array(without)
    return {"snr_db": snr, "mean_err_blocked_m": float(wb.mean()), "mean_err_clear_m": float(wc.mean()),
            "ratio": float(wb.mean() / wc.mean()), "median_ratio": float(np.median(wb) / np.median(wc))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--trials", type=int, default=None,
                    help="trials per case and SNR and half (default 100: 300 not-human links per SNR, so that "
                         "Pfa <= 1 %% allows three false alarms rather than none; quick 4)")
    ap.add_argument("--fit-min-snr", type=float, default=10.0,
                    help="the rule is fitted on training trials from this SNR up (default %(default)s dB)")
    ap.add_argument("--max-yaw-deg", type=float, default=30.0,
                    help="walls and doors meet the link at up to this angle from normal incidence "
                         "(default %(default)s; 0 for normal incidence only)")
    ap.add_argument("--operating-pfa", type=float, default=0.001,
                    help="false-alarm rate on the training half that sets the rule's offset (its operating "
                         "point; the ROC does not depend on it; default %(default)s: on a site most links are "
                         "clear or cross slabs, and a false blocked link costs the victim fusion more than a "
                         "missed one, which later poses make up)")
    ap.add_argument("--slab-draw", choices=("centred", "anywhere"), default="centred",
                    help="centred: the link crosses each slab at its middle, slabs 2.1 / 2.8 m high (default); "
                         "anywhere: up to 15 %% of its half-length from an end, 2 m high or more")
    ap.add_argument("--anchors", type=int, default=4, choices=(4, 5),
                    help="anchors the robot receives (default 4, the corners; 5 adds one at the middle of a "
                         "wall): the leave-one-out references, hence the features, depend on it")
    ap.add_argument("--print-model", action="store_true",
                    help="print the fitted model as common/data/detector_default.json holds it")
    ap.add_argument("--write-model", type=Path,
                    help="write the rule fitted on the issue's six cases as a detector model (JSON) that "
                         "robots load with --detector-model")
    ap.add_argument("--write-model-all", type=Path,
                    help="the same for the rule fitted on every material (fitted_all_materials)")
    ap.add_argument("--channel-model", default=RadioConfig().channel_model,
                    help="diffuse multipath: CM1, CM2, CM3 or none (default %(default)s)")
    ap.add_argument("--image-order", type=int, default=RadioConfig().image_order,
                    help="specular reflections off the room: 0, 1 or 2 (default %(default)s)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    snrs = [0, 10, 20] if args.quick else [0, 5, 10, 15, 20, 25, 30]
    trials = args.trials or (4 if args.quick else 100)
    cfg = replace(RadioConfig(), channel_model=args.channel_model, image_order=args.image_order)
    rig = Rig(cfg, args.anchors)
    trained = CASES + EXTRA_CASES
    bar = Bar(len(snrs) * (2 * len(trained) + len(HELD_OUT_CASES)) * trials + (6 if args.quick else 40))
    train = collect(rig, snrs, trials, args.seed, bar, args.max_yaw_deg, trained, args.slab_draw)
    test = collect(rig, snrs, trials, args.seed + 1, bar, args.max_yaw_deg, ALL_CASES, args.slab_draw)
    # the rule is fitted on the issue's six cases, as shipped; the same fit with the other
    # materials' classes too shows what knowing them costs, on the same trials
    issue_rows = [r for r in train if r["case"] in CASES]
    fitted = fit_params(issue_rows, args.fit_min_snr, args.operating_pfa)
    fitted_all = fit_params(train, args.fit_min_snr, args.operating_pfa)
    base_info, base_scores = logistic_baseline(issue_rows, args.fit_min_snr)
    shipped = default_detector()
    rules = {"default": lambda rs: scores(rs, shipped),
             "fitted": lambda rs: scores(rs, fitted),
             "fitted_all_materials": lambda rs: scores(rs, fitted_all), "logistic": base_scores}
    out = {"snr_db": snrs, "trials_per_case": trials, "anchors": args.anchors, "slab_draw": args.slab_draw,
           "cases": CASES,
           "extra_cases": EXTRA_CASES,
           "held_out_cases": HELD_OUT_CASES, "human_cases": sorted(HUMAN),
           "slabs": {k: {"kind": v[0], "materials": list(v[1]), "thickness_m": list(v[2]), "half_length_m": v[3],
                         "height_m": v[4]} for k, v in SLABS.items()},
           "case_slab": CASE_SLAB, "seed": args.seed,
           "channel_model": cfg.channel_model, "image_order": cfg.image_order,
           "fit_min_snr_db": args.fit_min_snr, "max_yaw_deg": args.max_yaw_deg,
           "operating_pfa": args.operating_pfa,
           "fitted_params": {"offset": fitted.offset, "classes": [c.__dict__ for c in fitted.classes]},
           "fitted_all_materials_params": {"offset": fitted_all.offset,
                                           "classes": [c.__dict__ for c in fitted_all.classes]},
           "logistic_baseline": base_info, "per_snr": {}}
    for snr in snrs:
        every = [r for r in test if r["snr_db"] == snr]
        rows = [r for r in every if r["case"] in CASES]              # the issue's ROC: its six cases
        wider = [r for r in every if r["case"] in trained]           # and every fitted material
        entry = {"all_materials": {}}
        for label, fn in rules.items():
            s, y = fn(rows)
            entry[label] = roc(s, y)
            r_all = roc(*fn(wider))
            entry["all_materials"][label] = {"pd_at_pfa_1pct": r_all["pd_at_pfa_1pct"], "auc": r_all["auc"]}
            s, _ = fn(every)
            entry[label]["confusion"] = confusion(every, s >= 0)
        # medians of what was observed (an unobserved delay is None)
        entry["features"] = {c: {f"{k}_median": float(np.median([r[k] for r in every if r["case"] == c
                                                                  and r[k] is not None] or [np.nan]))
                                 for k in FEATURES} for c in ALL_CASES}
        for c in ALL_CASES:
            entry["features"][c]["link_kept_rate"] = float(np.mean([r["used"] for r in every if r["case"] == c]))
            entry["features"][c]["pos_err_mean_m"] = float(np.nanmean([r["pos_err_m"] for r in every
                                                                        if r["case"] == c]))
        out["per_snr"][str(snr)] = entry
    # all test trials from the fitting SNR up at once: 4-5 times the not-human trials of one SNR,
    # so the 1 % point of the ROC rests on more than one or two false alarms
    out["pooled_from_fit_min_snr"], out["pooled_all_materials"] = {}, {}
    for key, subset in (("pooled_from_fit_min_snr", CASES), ("pooled_all_materials", trained)):
        pooled = [r for r in test if r["snr_db"] >= args.fit_min_snr and r["case"] in subset]
        for label, fn in rules.items():
            s, y = fn(pooled)
            r = roc(s, y)
            dec = s >= 0
            r.pop("pfa"), r.pop("pd")
            r.update({"n_human": int(y.sum()), "n_not_human": int((~y).sum()),
                      "operating_point": {"pd": float(dec[y].mean()), "pfa": float(dec[~y].mean())}})
            out[key][label] = r
    held = [r for r in test if r["snr_db"] >= args.fit_min_snr and r["case"] in HELD_OUT_CASES]
    out["held_out_from_fit_min_snr"] = {label: confusion(held, fn(held)[0] >= 0) for label, fn in rules.items()}
    out["rows"] = {"train": train, "test": test}     # every trial's features, for other decision rules
    out["one_of_five_blocked"] = blocked_fifth(args.seed, 6 if args.quick else 40, 20, bar, cfg)
    bar.close()
    out["benchmark_total_s"] = time.perf_counter() - t0
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    for snr in snrs:
        e = out["per_snr"][str(snr)]
        print(f"{snr:>3} dB  Pd@Pfa<=1%: " + " ".join(f"{k} {e[k]['pd_at_pfa_1pct']:.2f}" for k in rules)
              + f"  AUC {e['fitted']['auc']:.3f}  "
              + " ".join(f"{c}:{e['features'][c]['att_db_median']:.0f}dB/{e['features'][c]['phase_rad_median']:.2f}"
                         f"/{e['features'][c]['delay_m_median']:.2f}m/{e['features'][c]['peak_db_median']:.0f}dB"
                         for c in ALL_CASES))
    for key in ("pooled_from_fit_min_snr", "pooled_all_materials"):
        for label, r in out[key].items():
            op = r["operating_point"]
            print(f"{key} ({args.fit_min_snr:g} dB up), {label}: Pd@Pfa<=1% {r['pd_at_pfa_1pct']:.3f} "
                  f"(AUC {r['auc']:.4f}; at its threshold Pd {op['pd']:.3f}, Pfa {op['pfa']:.3f}; "
                  f"{r['n_human']} human / {r['n_not_human']} not-human links)")
    for label, conf in out["held_out_from_fit_min_snr"].items():
        print(f"held out ({args.fit_min_snr:g} dB up), {label}: "
              + ", ".join(f"{c} {v['declared_human']}/{v['trials']} called a body" for c, v in conf.items()))
    b = out["one_of_five_blocked"]
    print(f"one of five blocked: mean error {b['mean_err_blocked_m'] * 1000:.2f} mm vs "
          f"{b['mean_err_clear_m'] * 1000:.2f} mm clear (ratio {b['ratio']:.2f})")
    if args.print_model:
        print(model_json(fitted))
    for path, params in ((args.write_model, fitted), (args.write_model_all, fitted_all)):
        if path is not None:
            save_detector(params, path)
            print(f"wrote detector model {path}")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
