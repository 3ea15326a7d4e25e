"""Human-body detection on links: ROC against SNR, confusion table, blocked-link robustness.

    python bench/detection.py [--quick] --json out/detection.json [--channel-model none --image-order 0]

Each trial places the robot on the floor of the 6 x 6 x 3 m room, picks one of
the four corner anchors, and puts an obstruction on that link 0.4-1.2 m from
the robot: nothing, a wood door (4.5 cm), a brick wall (25 cm), a standing
human, a human behind the door, or a human behind the wall.  The robot
receives all four anchors (the others clear), runs its epoch (ToA, fix, link
transfer functions, features) on the received samples only, and the target
link's features are scored.  Half of the trials (one seed) fit the logistic
decision rule; the other half (another seed) measure it.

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

from common.channel import Clock, Room  # noqa: E402
from common.detection import DetectorParams, score  # noqa: E402
from common.pulse_library import load_pulse_set  # noqa: E402
from common.radio import AnchorPulse, RadioConfig, anchor_symbols, toa_context  # noqa: E402
from common.receiver import process_epoch, simulate_epoch  # noqa: E402
from common.scene import Body, Scene, Slab  # noqa: E402
from common.toa import get_estimator  # noqa: E402

ROOM = Room()
BOUNDS = (ROOM.lo, ROOM.hi)
H = 0.1
ANCHORS = np.array([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [0.1, 5.9, 2.9], [5.9, 5.9, 2.9], [3.0, 5.9, 2.9]])
CASES = ["none", "wood_door", "brick_wall", "human", "human_behind_door", "human_behind_wall"]
HUMAN = {"human", "human_behind_door", "human_behind_wall"}


def obstruction(case: str, robot: np.ndarray, anchor: np.ndarray, rng) -> Scene:
    """The scene of one trial: the obstruction on the robot->anchor link."""
    if case == "none":
        return Scene()
    u = anchor[:2] - robot[:2]
    dist = np.linalg.norm(u)
    u /= dist
    n = np.array([-u[1], u[0]])
    r = rng.uniform(0.4, 1.2)
    z_link = robot[2] + (anchor[2] - robot[2]) * r / dist
    slabs, bodies = [], []
    if case in ("wood_door", "brick_wall", "human_behind_door", "human_behind_wall"):
        at = robot[:2] + u * (r - (0.3 if case.startswith("human") else 0.0))
        wood = "door" in case
        w = 0.45 if wood else 0.6
        slabs.append(Slab(kind="door" if wood else "wall", material="wood" if wood else "brick",
                          p0=tuple(at - n * w), p1=tuple(at + n * w), thickness=0.045 if wood else 0.25,
                          height=2.1 if wood else 2.8))
    if case in HUMAN:
        at = robot[:2] + u * r + n * rng.uniform(-0.08, 0.08)
        posture = "standing" if z_link < 1.5 else "standing"
        bodies.append(Body(id="v", position=tuple(at), posture=posture,
                           heading_deg=float(np.degrees(np.arctan2(n[1], n[0]))) + rng.uniform(-20, 20)))
    return Scene(slabs=tuple(slabs), bodies=tuple(bodies))


class Rig:
    def __init__(self, cfg: RadioConfig, n_anchors: int):
        ps = load_pulse_set(max(n_anchors, 4))
        self.cfg = cfg
        self.anchors = ANCHORS[:n_anchors]
        self.pulses = [AnchorPulse(ps, i) for i in range(n_anchors)]
        self.codes = [anchor_symbols(cfg.n_symbols, 1000 + i) for i in range(n_anchors)]
        self.ctx = [toa_context(p, c, cfg, ps.basis.duration_s) for p, c in zip(self.pulses, self.codes)]
        self.est = get_estimator("dt_leading_edge")

    def epoch(self, rng, robot, scene, snr_db, diffuse_seed):
        clock = Clock(rng.uniform(0, 10e-9), 0.0)
        frames, _ = simulate_epoch(rng, robot, self.anchors, self.pulses, self.codes, self.cfg, ROOM, scene,
                                   clock, snr_db=snr_db, diffuse_seed=diffuse_seed)
        return process_epoch(frames, self.ctx, self.anchors, np.zeros(len(self.anchors)), self.est,
                             self.cfg, H, BOUNDS)


def collect(rig: Rig, snrs, trials, seed, bar) -> list[dict]:
    rows = []
    for si, snr in enumerate(snrs):
        for ci, case in enumerate(CASES):
            for t in range(trials):
                rng = np.random.default_rng([seed, si, ci, t])
                robot = np.r_[rng.uniform(1.0, 5.0, 2), H]
                k = int(rng.integers(0, 4))
                scene = obstruction(case, robot, rig.anchors[k], rng)
                res = rig.epoch(rng, robot, scene, snr, seed * 1000 + t)
                ft = res.features[k]
                err = float(np.linalg.norm(res.fix.position_m - robot)) if res.fix is not None else float("nan")
                rows.append({"snr_db": snr, "case": case, "human": case in HUMAN,
                             "att_db": None if ft is None else ft.excess_att_db,
                             "phase_rad": None if ft is None else ft.phase_nl_rad,
                             "delay_m": None if ft is None else ft.excess_delay_m,
                             "used": bool(res.used[k]), "pos_err_m": err})
                bar.step(f"{case} @ {snr} dB")
    return rows


FEATURES = ("att_db", "phase_rad", "delay_m")


def feature_matrix(rows) -> tuple[np.ndarray, np.ndarray]:
    keep = [r for r in rows if r["att_db"] is not None]
    x = np.array([[r[k] for k in FEATURES] for r in keep])
    return x, np.array([r["human"] for r in keep])


def fit_params(rows) -> DetectorParams:
    """Logistic regression of the three features (the decision rule's form)."""
    x, y = feature_matrix(rows)
    y = y.astype(float)
    x = np.clip(x, [-30, 0, -1], [80, 6, 5])        # robust to a wild window

    def loss(w):
        s = np.clip(w[0] + x @ w[1:], -40, 40)
        return np.mean(np.log1p(np.exp(s)) - y * s) + 1e-3 * np.sum(w[1:] ** 2)

    w = minimize(loss, np.array([-3.0, 0.2, 0.5, 2.0]), method="BFGS").x
    return DetectorParams(w0=float(w[0]), w_att=float(w[1]), w_phase=float(w[2]), w_delay=float(w[3]))


def calibrate(rows, p: DetectorParams, pfa: float = 0.05, min_snr_db: float = 10.0) -> DetectorParams:
    """The same weights with ``w0`` moved so that a fraction ``pfa`` of the not-human
    training trials from ``min_snr_db`` up score above 0 (a Neyman-Pearson
    operating point; the ROC does not change, only where on it the rule sits)."""
    keep = [r for r in rows if r["snr_db"] >= min_snr_db]
    s, y = scores(keep, p)
    thr = float(np.quantile(s[~y & np.isfinite(s)], 1 - pfa))
    return replace(p, w0=p.w0 - thr)


def scores(rows, p: DetectorParams) -> tuple[np.ndarray, np.ndarray]:
    s = np.array([-np.inf if r["att_db"] is None else
                  score(np.clip(r["att_db"], -30, 80), np.clip(r["phase_rad"], 0, 6), np.clip(r["delay_m"], -1, 5), p)
                  for r in rows])
    return s, np.array([r["human"] for r in rows])


def roc(s, y) -> dict:
    thr = np.unique(np.r_[s[np.isfinite(s)], np.inf])
    pd = np.array([np.mean(s[y] >= t) for t in thr])
    pfa = np.array([np.mean(s[~y] >= t) for t in thr])
    ok = pfa <= 0.01
    order = np.argsort(pfa)
    auc = float(np.trapezoid(pd[order], pfa[order]))
    return {"pfa": pfa.tolist(), "pd": pd.tolist(), "pd_at_pfa_1pct": float(pd[ok].max()) if ok.any() else 0.0,
            "auc": auc}


def blocked_fifth(seed, trials, snr, bar, cfg: RadioConfig = RadioConfig()) -> dict:
    rig = Rig(cfg, 5)
    with_body, without = [], []
    for t in range(trials):
        rng = np.random.default_rng([seed, 77, t])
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
    ap.add_argument("--channel-model", default=RadioConfig().channel_model,
                    help="diffuse multipath: CM1, CM2, CM3 or none (default %(default)s)")
    ap.add_argument("--image-order", type=int, default=RadioConfig().image_order,
                    help="specular reflections off the room: 0, 1 or 2 (default %(default)s)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    snrs = [0, 10, 20] if args.quick else [0, 5, 10, 15, 20, 25, 30]
    trials = 4 if args.quick else 30
    cfg = replace(RadioConfig(), channel_model=args.channel_model, image_order=args.image_order)
    rig = Rig(cfg, 4)
    bar = Bar(2 * len(snrs) * len(CASES) * trials + (6 if args.quick else 40))
    train = collect(rig, snrs, trials, args.seed, bar)
    test = collect(rig, snrs, trials, args.seed + 1, bar)
    fitted = fit_params(train)
    calibrated = calibrate(train, fitted)
    out = {"snr_db": snrs, "trials_per_case": trials, "cases": CASES, "seed": args.seed,
           "channel_model": cfg.channel_model, "image_order": cfg.image_order,
           "fitted_params": fitted.__dict__, "calibrated_pfa5_params": calibrated.__dict__,
           "default_params": DetectorParams().__dict__, "per_snr": {}}
    for snr in snrs:
        rows = [r for r in test if r["snr_db"] == snr]
        entry = {}
        for label, p in (("default", DetectorParams()), ("fitted", fitted), ("calibrated_pfa5", calibrated)):
            s, y = scores(rows, p)
            entry[label] = roc(s, y)
            dec = s >= 0
            entry[label]["confusion"] = {c: {"declared_human": int(sum(d for d, r in zip(dec, rows) if r["case"] == c)),
                                             "trials": int(sum(1 for r in rows if r["case"] == c))} for c in CASES}
        entry["features"] = {c: {"att_db_median": float(np.median([r["att_db"] for r in rows if r["case"] == c
                                                                   and r["att_db"] is not None])),
                                 "phase_rad_median": float(np.median([r["phase_rad"] for r in rows
                                                                      if r["case"] == c and r["att_db"] is not None])),
                                 "delay_m_median": float(np.median([r["delay_m"] for r in rows
                                                                    if r["case"] == c and r["att_db"] is not None])),
                                 "link_kept_rate": float(np.mean([r["used"] for r in rows if r["case"] == c])),
                                 "pos_err_mean_m": float(np.nanmean([r["pos_err_m"] for r in rows if r["case"] == c]))}
                             for c in CASES}
        out["per_snr"][str(snr)] = entry
    out["rows"] = {"train": train, "test": test}     # every trial's features, for other decision rules
    out["one_of_five_blocked"] = blocked_fifth(args.seed, 6 if args.quick else 40, 20, bar, cfg)
    bar.close()
    out["benchmark_total_s"] = time.perf_counter() - t0
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    for snr in snrs:
        e = out["per_snr"][str(snr)]
        print(f"{snr:>3} dB  Pd@Pfa<=1%: default {e['default']['pd_at_pfa_1pct']:.2f} fitted "
              f"{e['fitted']['pd_at_pfa_1pct']:.2f}  AUC {e['fitted']['auc']:.3f}  "
              + " ".join(f"{c}:{e['features'][c]['att_db_median']:.0f}dB/{e['features'][c]['phase_rad_median']:.2f}"
                         f"/{e['features'][c]['delay_m_median']:.2f}m"
                         for c in CASES))
    b = out["one_of_five_blocked"]
    print(f"one of five blocked: mean error {b['mean_err_blocked_m'] * 1000:.2f} mm vs "
          f"{b['mean_err_clear_m'] * 1000:.2f} mm clear (ratio {b['ratio']:.2f})")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
