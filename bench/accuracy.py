"""Positioning accuracy against SNR: the paper's Figures 7-9, with the CRLB and PEB.

    python bench/accuracy.py [--quick] --json out/accuracy.json [--png FILE]

Room 6 x 6 x 3 m, anchors at the four upper corners (0.1 m inside), the robot's
antenna uniformly placed 0.1 m above the floor.  Each anchor's frame is
synthesized through its own channel (direct path with exact delay, first-order
reflections, IEEE 802.15.4a CM1 diffuse multipath longer than a symbol, front-end
band-pass, AWGN at Es/N0 per symbol, receiver clock offset and drift).

Chains:
  paper    plain non-data-aided dirty template -> Bancroft (3D, 4 coplanar anchors)
  ours     DA dirty template + leading edge -> known-height closed form + Gauss-Newton
  ours_3d  as ours, anchors at two heights, unconstrained 3D (Bancroft + Gauss-Newton)
Also: position error against the number of anchors at 10 and 20 dB, the number
of symbols needed at 0 dB, the cost of simultaneous (summed, orthogonal-pulse)
transmission, and speed figures (medians).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _progress import Bar  # noqa: E402  (bench/ is the script's folder)

from common.estimation.bounds import crlb_toa_s, effective_bandwidth_hz, peb_m  # noqa: E402
from common.propagation.channel import C_M_S, Clock, Link, Room, symbol_energy  # noqa: E402
from common.estimation.position import GeometryError, bancroft, locate  # noqa: E402
from common.edge.pulse_library import load_pulse_set  # noqa: E402
from common.propagation.radio import (AnchorPulse, RadioConfig, anchor_symbols, build_link, frame,  # noqa: E402
                          n0_for_snr, prefilter, toa_context)
from common.estimation.toa import dt_objective, get_estimator  # noqa: E402

ROOM = Room()
INSET = 0.1
H_ROBOT = 0.1
TOP = 3.0 - INSET
CORNERS = np.array([[INSET, INSET, TOP], [6 - INSET, INSET, TOP], [INSET, 6 - INSET, TOP],
                    [6 - INSET, 6 - INSET, TOP]])
EXTRA = np.array([[3.0, INSET, TOP], [3.0, 6 - INSET, TOP], [INSET, 3.0, TOP], [6 - INSET, 3.0, TOP]])
TWO_HEIGHTS = np.array([[INSET, INSET, TOP], [6 - INSET, INSET, 0.5], [INSET, 6 - INSET, 0.5],
                        [6 - INSET, 6 - INSET, TOP]])
BOUNDS = (ROOM.lo, ROOM.hi)
OUTLIER_M = 0.10
DRIFT_SIGMA = 1e-6          # receiver clock drift, 1 ppm (TCXO class)


class Setup:
    """Pulses, contexts and estimators shared by every trial."""

    def __init__(self, cfg: RadioConfig, n_anchors: int = 8):
        self.cfg = cfg
        self.ps = load_pulse_set(n_anchors)
        self.pulses = [AnchorPulse(self.ps, i) for i in range(n_anchors)]
        dur = self.ps.basis.duration_s
        self.coded = [anchor_symbols(cfg.n_symbols, 1000 + i) for i in range(n_anchors)]
        self.ctx = [toa_context(p, s, cfg, dur) for p, s in zip(self.pulses, self.coded)]
        self.ctx_sim = [toa_context(p, s, cfg, dur, prefiltered=True)
                        for p, s in zip(self.pulses, self.coded)]
        self.dt = get_estimator("dirty_template")
        self.le = get_estimator("dt_leading_edge")
        f = cfg.kept_band()                                  # what the receiver's samples hold
        e = np.abs(self.ps.spectrum(f)[0] * cfg.front_end.response(f)) ** 2
        self.beta_hz = effective_bandwidth_hz(f, e)

    def with_symbols(self, n_symbols: int) -> "Setup":
        return Setup(dataclasses.replace(self.cfg, n_symbols=n_symbols), len(self.pulses))


def trial_rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng([seed, *key])


def robot_and_clock(rng: np.random.Generator) -> tuple[np.ndarray, Clock]:
    p = np.r_[rng.uniform(0.3, 5.7, 2), H_ROBOT]
    return p, Clock(rng.uniform(0, 10e-9), rng.normal(0, DRIFT_SIGMA))


def isolated_frames(st: Setup, rng, anchors, robot, clock, snr_db):
    """Each anchor's frame alone (orthogonality assumed perfect), same epoch.

    Returns frames, true ToAs (mean symbol arrival in receiver time) and first-path SNRs.
    """
    cfg = st.cfg
    frames, truth, snr_fp = [], [], []
    t_mid = (cfg.n_symbols - 1) / 2 * cfg.symbol_period_s
    for i, a in enumerate(anchors):
        link = build_link(rng, a, robot, st.pulses[i], st.coded[i], cfg, ROOM)
        n0 = n0_for_snr(link, cfg, snr_db)
        frames.append(frame([link], cfg, clock, n0, rng))
        d = link.paths[0]
        truth.append(d.delay_s + clock.offset_s + clock.drift * t_mid)
        e1 = symbol_energy(Link(link.pulse_spectrum, [d], link.symbols), cfg.front_end, cfg.channel_span_s)
        snr_fp.append(e1 * cfg.n_symbols / n0)
    return frames, np.array(truth), np.array(snr_fp)


def summarize(toa_err, pos_err, timings=None) -> dict:
    toa = np.asarray(toa_err, float)
    pos = np.asarray(pos_err, float)
    ok = np.isfinite(pos)
    return {
        "toa_rmse_s": float(np.sqrt(np.mean(toa ** 2))),
        "toa_median_abs_s": float(np.median(np.abs(toa))),
        "range_rmse_m": float(np.sqrt(np.mean((toa * C_M_S) ** 2))),
        "pos_mean_m": float(np.mean(pos[ok])) if ok.any() else float("nan"),
        "pos_rmse_m": float(np.sqrt(np.mean(pos[ok] ** 2))) if ok.any() else float("nan"),
        "pos_median_m": float(np.median(pos[ok])) if ok.any() else float("nan"),
        "outlier_rate": float(np.mean(~ok | (pos > OUTLIER_M))),
        "failure_rate": float(np.mean(~ok)),
    }


def fix_error(anchors, rho, truth, known_height: bool, paper: bool) -> float:
    try:
        if paper:
            p, _ = bancroft(anchors, rho, BOUNDS)
        else:
            p = locate(anchors, rho, known_height_m=H_ROBOT if known_height else None, bounds=BOUNDS).position_m
    except GeometryError:
        return float("nan")
    return float(np.linalg.norm(p - truth))


def run_snr_sweep(st: Setup, snrs, trials, seed, bar) -> dict:
    chains = {k: {m: [] for m in ("toa_rmse_s", "toa_median_abs_s", "range_rmse_m", "pos_mean_m",
                                  "pos_rmse_m", "pos_median_m", "outlier_rate", "failure_rate")}
              for k in ("paper", "ours", "ours_3d")}
    crlb, peb, peb3 = [], [], []
    for si, snr in enumerate(snrs):
        errs = {k: ([], []) for k in chains}
        crlb_t, peb_t, peb3_t = [], [], []
        for t in range(trials):
            rng = trial_rng(seed, 1, si, t)
            robot, clock = robot_and_clock(rng)
            for geom, anchors in (("flat", CORNERS), ("3d", TWO_HEIGHTS)):
                frames, truth, snr_fp = isolated_frames(st, rng, anchors, robot, clock, snr)
                est_le = np.array([st.le.estimate(f, st.ctx[i]).toa_s for i, f in enumerate(frames)])
                rho = est_le * C_M_S
                if geom == "flat":
                    est_dt = np.array([st.dt.estimate(f, st.ctx[i]).toa_s for i, f in enumerate(frames)])
                    errs["paper"][0].extend(est_dt - truth)
                    errs["paper"][1].append(fix_error(anchors, est_dt * C_M_S, robot, False, True))
                    errs["ours"][0].extend(est_le - truth)
                    errs["ours"][1].append(fix_error(anchors, rho, robot, True, False))
                    crlb_t.extend(crlb_toa_s(st.beta_hz, snr_fp) ** 2)
                    peb_t.append(peb_m(anchors, robot, st.beta_hz, snr_fp, known_height=True) ** 2)
                else:
                    errs["ours_3d"][0].extend(est_le - truth)
                    errs["ours_3d"][1].append(fix_error(anchors, rho, robot, False, False))
                    peb3_t.append(peb_m(anchors, robot, st.beta_hz, snr_fp) ** 2)
            bar.step(f"SNR {snr:g} dB")
        for k, (te, pe) in errs.items():
            for m, v in summarize(te, pe).items():
                chains[k][m].append(v)
        crlb.append(float(np.sqrt(np.mean(crlb_t))))
        peb.append(float(np.sqrt(np.mean(peb_t))))
        peb3.append(float(np.sqrt(np.mean(peb3_t))))
    return {"chains": chains, "crlb_toa_s": crlb, "peb_m": peb, "peb_3d_m": peb3}


def run_anchor_count(st: Setup, snrs, counts, trials, seed, bar) -> dict:
    anchors = np.vstack([CORNERS, EXTRA])
    out = {}
    for si, snr in enumerate(snrs):
        errs = {n: [] for n in counts}
        for t in range(trials):
            rng = trial_rng(seed, 2, si, t)
            robot, clock = robot_and_clock(rng)
            frames, truth, _ = isolated_frames(st, rng, anchors[:max(counts)], robot, clock, snr)
            rho = np.array([st.le.estimate(f, st.ctx[i]).toa_s for i, f in enumerate(frames)]) * C_M_S
            for n in counts:
                errs[n].append(fix_error(anchors[:n], rho[:n], robot, True, False))
            bar.step(f"anchors @ {snr:g} dB")
        out[f"{snr:g}"] = {str(n): summarize(np.zeros(1), e) for n, e in errs.items()}
    return out


def run_symbols_at_0db(st: Setup, symbol_counts, trials, seed, bar) -> dict:
    rows = []
    for ki, k in enumerate(symbol_counts):
        sk = st.with_symbols(k)
        toa, pos = [], []
        for t in range(trials):
            rng = trial_rng(seed, 3, ki, t)
            robot, clock = robot_and_clock(rng)
            frames, truth, _ = isolated_frames(sk, rng, CORNERS, robot, clock, 0.0)
            est = np.array([sk.le.estimate(f, sk.ctx[i]).toa_s for i, f in enumerate(frames)])
            toa.extend(est - truth)
            pos.append(fix_error(CORNERS, est * C_M_S, robot, True, False))
            bar.step(f"0 dB, {k} symbols")
        rows.append({"n_symbols": k, **summarize(toa, pos)})
    ok = [r["n_symbols"] for r in rows if r["pos_mean_m"] <= 0.07 and r["failure_rate"] == 0]
    return {"rows": rows, "min_symbols_for_7cm": min(ok) if ok else None}


def run_simultaneous(st: Setup, snrs, trials, seed, bar) -> dict:
    """All four anchors in one frame, with pair cover codes, against isolated frames."""
    cfg = st.cfg
    out = {"snr_db": list(snrs), "simultaneous_joint": [], "simultaneous_prefilter": [], "isolated": [],
           "note": "simultaneous_joint separates the anchors by a joint LS over all anchors' codes; "
                   "simultaneous_prefilter relies on pulse orthogonality (matched filter) and code averaging"}
    dur = st.ps.basis.duration_s
    joint = [toa_context(st.pulses[i], st.coded[i], cfg, dur,
                         co_channel=[st.coded[j] for j in range(4) if j != i]) for i in range(4)]
    t_mid = (cfg.n_symbols - 1) / 2 * cfg.symbol_period_s
    for si, snr in enumerate(snrs):
        e_sim, e_iso, p_sim, p_iso, e_j, p_j = [], [], [], [], [], []
        for t in range(trials):
            rng = trial_rng(seed, 4, si, t)
            robot, clock = robot_and_clock(rng)
            links = [build_link(rng, a, robot, st.pulses[i], st.coded[i], cfg, ROOM)
                     for i, a in enumerate(CORNERS)]
            # N0 from the weakest link so that every link is at or above the SNR
            n0 = min(n0_for_snr(lk, cfg, snr) for lk in links)
            truth = np.array([lk.paths[0].delay_s for lk in links]) + clock.offset_s + clock.drift * t_mid
            fr = frame(links, cfg, clock, n0, rng)
            est = np.array([st.le.estimate(prefilter(fr, st.ctx_sim[i]), st.ctx_sim[i]).toa_s
                            for i in range(4)])
            e_sim.extend(est - truth)
            p_sim.append(fix_error(CORNERS, est * C_M_S, robot, True, False))
            est = np.array([st.le.estimate(fr, joint[i]).toa_s for i in range(4)])
            e_j.extend(est - truth)
            p_j.append(fix_error(CORNERS, est * C_M_S, robot, True, False))
            iso = []
            for i, lk in enumerate(links):
                f1 = frame([lk], cfg, clock, n0, rng)
                iso.append(st.le.estimate(f1, st.ctx[i]).toa_s)
            iso = np.array(iso)
            e_iso.extend(iso - truth)
            p_iso.append(fix_error(CORNERS, iso * C_M_S, robot, True, False))
            bar.step(f"simultaneous @ {snr:g} dB")
        out["simultaneous_prefilter"].append(summarize(e_sim, p_sim))
        out["simultaneous_joint"].append(summarize(e_j, p_j))
        out["isolated"].append(summarize(e_iso, p_iso))
    return out


def median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def run_timings(st: Setup, seed: int, repeats: int) -> dict:
    rng = trial_rng(seed, 9)
    cfg = st.cfg
    robot, clock = robot_and_clock(rng)
    link = build_link(rng, CORNERS[0], robot, st.pulses[0], st.coded[0], cfg, ROOM)
    n0 = n0_for_snr(link, cfg, 20.0)
    fr = frame([link], cfg, clock, n0, rng)
    frames, _, _ = isolated_frames(st, rng, CORNERS, robot, clock, 20.0)
    rho = np.array([st.le.estimate(f, st.ctx[i]).toa_s for i, f in enumerate(frames)]) * C_M_S
    ns = cfg.samples_per_symbol
    return {
        "frame_samples": int(fr.size),
        "dirty_template_s": median_time(lambda: dt_objective(fr, ns, ns, True, st.coded[0]), repeats),
        "toa_chain_s": median_time(lambda: st.le.estimate(fr, st.ctx[0]), repeats),
        "synthesize_frame_s": median_time(lambda: frame([link], cfg, clock, n0, rng), repeats),
        "fix_4_anchors_s": median_time(lambda: locate(CORNERS, rho, known_height_m=H_ROBOT, bounds=BOUNDS),
                                       repeats * 10),
        "bancroft_4_anchors_s": median_time(lambda: bancroft(CORNERS, rho, BOUNDS), repeats * 10),
        "repeats": repeats,
    }


def plot(out: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    snr = out["snr_db"]
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    styles = {"paper": "o-", "ours": "s-", "ours_3d": "^-"}
    for name, ch in out["chains"].items():
        ax[0, 0].semilogy(snr, np.array(ch["toa_rmse_s"]) * 1e12, styles[name], label=name)
        ax[0, 1].semilogy(snr, np.array(ch["range_rmse_m"]) * 100, styles[name], label=name)
        ax[1, 0].semilogy(snr, np.array(ch["pos_mean_m"]) * 100, styles[name], label=f"{name} mean")
    ax[0, 0].semilogy(snr, np.array(out["crlb_toa_s"]) * 1e12, "k--", label="CRLB")
    ax[0, 1].semilogy(snr, np.array(out["crlb_toa_s"]) * C_M_S * 100, "k--", label="c x CRLB")
    ax[1, 0].semilogy(snr, np.array(out["peb_m"]) * 100, "k--", label="PEB (floor)")
    ax[1, 0].semilogy(snr, np.array(out["peb_3d_m"]) * 100, "k:", label="PEB 3D")
    ax[1, 0].axhline(7, color="r", lw=0.8, label="paper: 7 cm")
    for a, t, u in ((ax[0, 0], "ToA RMSE (Fig. 7)", "ps"), (ax[0, 1], "range RMSE (Fig. 8)", "cm"),
                    (ax[1, 0], "position error (Fig. 9)", "cm")):
        a.set_title(t)
        a.set_xlabel("Es/N0 per symbol (dB)")
        a.set_ylabel(u)
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=7)
    for snr_key, rows in out["anchor_count"].items():
        n = [int(k) for k in rows]
        ax[1, 1].semilogy(n, [rows[k]["pos_mean_m"] * 1000 for k in rows], "o-", label=f"{snr_key} dB")
    ax[1, 1].set_title("ours: mean error vs number of anchors")
    ax[1, 1].set_xlabel("anchors")
    ax[1, 1].set_ylabel("mm")
    ax[1, 1].legend(fontsize=7)
    ax[1, 1].grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--png", type=Path)
    ap.add_argument("--quick", action="store_true", help="CI-sized run")
    ap.add_argument("--trials", type=int)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.quick:
        snrs, trials, sym_counts, sim_snrs, cnt_trials = [0, 10, 20, 40], args.trials or 8, [16, 64], [20], 6
    else:
        snrs, trials, sym_counts, sim_snrs, cnt_trials = list(range(0, 41, 5)), args.trials or 100, \
            [32, 64, 128, 256], [10, 20, 30], 100
    st = Setup(RadioConfig())
    counts = [4, 5, 6, 8]
    total = len(snrs) * trials + 2 * cnt_trials + len(sym_counts) * cnt_trials + len(sim_snrs) * cnt_trials // 2
    bar = Bar(total)
    out = {"snr_db": snrs, "trials": trials, "seed": args.seed,
           "snr_definition": "Es/N0 per symbol: energy of one received symbol waveform (all paths, after "
                             "the front-end band-pass) over the one-sided noise PSD",
           "crlb_definition": "sqrt(mean over links of 1/(8 pi^2 beta^2 SNR1)), SNR1 = E1 K / N0 of the "
                              "direct path over the K symbols of the frame (N0 one-sided)",
           "radio": {"fs_hz": st.cfg.fs_hz, "sampling": st.cfg.sampling, "carrier_hz": st.cfg.carrier_hz,
                     "response_fs_hz": st.cfg.response_fs_hz, "symbol_period_s": st.cfg.symbol_period_s,
                     "n_symbols": st.cfg.n_symbols, "channel_model": st.cfg.channel_model,
                     "diffuse_to_direct_db": st.cfg.diffuse_to_direct_db, "beta_hz": st.beta_hz,
                     "drift_sigma": DRIFT_SIGMA, "robot_height_m": H_ROBOT},
           "anchors_flat_m": CORNERS.tolist(), "anchors_3d_m": TWO_HEIGHTS.tolist()}
    out.update(run_snr_sweep(st, snrs, trials, args.seed, bar))
    out["anchor_count"] = run_anchor_count(st, [10, 20], counts, cnt_trials, args.seed, bar)
    out["symbols_at_0db"] = run_symbols_at_0db(st, sym_counts, cnt_trials, args.seed, bar)
    out["simultaneous_mode"] = run_simultaneous(st, sim_snrs, cnt_trials // 2, args.seed, bar)
    bar.close()
    out["timings_s"] = run_timings(st, args.seed, 5 if args.quick else 25)
    out["timings_s"]["benchmark_total_s"] = time.perf_counter() - t0
    for ch in out["chains"].values():
        ch["timings_s"] = out["timings_s"]
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    png = args.png or args.json.with_suffix(".png")
    plot(out, png)
    ours = out["chains"]["ours"]
    print("SNR dB      " + " ".join(f"{s:>7g}" for s in snrs))
    for name, ch in out["chains"].items():
        print(f"{name:<8} mm " + " ".join(f"{v * 1000:7.2f}" for v in ch["pos_mean_m"]))
    print("PEB     mm " + " ".join(f"{v * 1000:7.3f}" for v in out["peb_m"]))
    print("ToA ours ps " + " ".join(f"{v * 1e12:7.2f}" for v in ours["toa_rmse_s"]))
    print("CRLB     ps " + " ".join(f"{v * 1e12:7.3f}" for v in out["crlb_toa_s"]))
    print(f"timings {json.dumps({k: round(v, 6) for k, v in out['timings_s'].items()})}")
    print(f"wrote {args.json} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
