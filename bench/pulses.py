"""Pulse-design benchmark: our design beside the paper's GA and the classic pulses.

    python bench/pulses.py --json out/pulses.json [--png out/pulses.png] [--sweep]

Writes the default design (L = 4, FCC indoor, 1.28 ns, N_s = 30, m = 4) with
its waveforms, the GA baseline, the Gaussian 5th derivative, modified Hermite
pulses, an L = 8 set, the single-pulse LP bound and (``--sweep``) a table of
NESP against m, N_s and duration.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.pulses.classic_pulses import best_gaussian_derivative, best_hermite_set  # noqa: E402
from common.pulses.masks import fcc_indoor  # noqa: E402
from common.edge.pulse_cli import progress_printer, pulse_report, timed_design  # noqa: E402
from common.pulses.pulse_design import BasisSpec, single_pulse_lp_bound  # noqa: E402
from common.pulses.spectrum import bin_grid  # noqa: E402


def summary(rep: dict) -> dict:
    keys = ("method", "n_pulses", "basis", "nesp", "nesp_min", "worst_mask_excess_db",
            "max_cross_correlation", "design_info")
    return {k: rep[k] for k in keys}


def plot(rep: dict, gauss: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.pulses.spectrum import dtft

    fs = rep["sample_rate_hz"]
    v = np.array(rep["waveforms"])
    t_ns = np.arange(v.shape[1]) / fs * 1e9
    f = np.linspace(0, 12e9, 2401)
    spec = np.abs(dtft(v, fs, f)) ** 2
    psd = 10 * np.log10(2 * rep["prf_hz"] * spec / rep["load_ohm"] * 1e6 / 1e-3 + 1e-30)
    mask = fcc_indoor()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 7))
    for i, w in enumerate(v):
        a1.plot(t_ns, w * 1e3, label=f"pulse {i + 1} (NESP {rep['nesp'][i]:.3f})")
        a2.plot(f / 1e9, psd[i], lw=1)
    a1.set_xlabel("time (ns)")
    a1.set_ylabel("amplitude (mV)")
    a1.legend(fontsize=8)
    a1.set_title(f"{rep['n_pulses']} orthogonal B-spline pulses, m={rep['basis']['order']}, "
                 f"N_s={rep['basis']['n_basis']}, {rep['basis']['duration_s'] * 1e9:.2f} ns")
    a2.step(f / 1e9, mask.limit_dbm(f), "k", where="post", lw=2, label="FCC indoor mask")
    a2.set_ylim(-100, -35)
    a2.set_xlabel("frequency (GHz)")
    a2.set_ylabel(f"EIRP PSD (dBm/MHz) at PRF {rep['prf_hz'] / 1e6:g} MHz")
    a2.legend(fontsize=8, loc="lower center")
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--png", type=Path, help="Figure 2 reproduction (default: next to --json)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sweep", action="store_true", help="also tabulate NESP over m, N_s, duration")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    mask = fcc_indoor()
    grid = bin_grid(mask)
    basis = BasisSpec.for_duration(4, 30, 1.28e-9)
    out: dict = {"seed": args.seed}

    print("designing L=4 (SLSQP, cutting-plane mask)", file=sys.stderr)
    ps = timed_design(4, basis, mask, rng=rng, progress=progress_printer())
    rep = pulse_report(ps)
    out.update(rep)
    out["single_pulse_lp_bound"] = single_pulse_lp_bound(basis, mask)

    print("paper baseline: genetic algorithm", file=sys.stderr)
    ga = timed_design(4, basis, mask, rng=rng, method="ga", progress=progress_printer())
    out["baselines"] = {"genetic_algorithm": summary(pulse_report(ga))}

    t0 = time.perf_counter()
    sigma, g5 = best_gaussian_derivative(grid, 5)
    out["baselines"]["gaussian_5th_derivative"] = {"sigma_s": sigma, "nesp": g5,
                                                   "time_s": time.perf_counter() - t0}
    tau, mhp = best_hermite_set(grid, (1, 2, 3, 4))
    out["baselines"]["modified_hermite_orders_1_4"] = {"tau_s": tau, "nesp": mhp.tolist()}
    out["baselines"]["brick_wall_3_1_10_6_ghz"] = {
        "nesp": float(grid.mask_mw[(grid.centers_hz > 3.1e9) & (grid.centers_hz < 10.6e9)].sum()
                      / grid.mask_mw.sum())}

    print("eight pulses", file=sys.stderr)
    eight = {}
    for label, b in (("ns30_1.28ns", basis), ("ns40_1.68ns", BasisSpec(4, 40, basis.knot_s))):
        p8 = timed_design(8, b, mask, rng=rng, n_starts=2, progress=progress_printer())
        eight[label] = summary(pulse_report(p8))
    out["eight_pulses"] = eight

    if args.sweep:
        rows = []
        for m, ns, dur in [(2, 30, 1.28), (3, 30, 1.28), (4, 30, 1.28), (5, 30, 1.28), (6, 30, 1.28),
                           (4, 15, 1.28), (4, 20, 1.28), (4, 40, 1.28),
                           (4, 30, 0.8), (4, 30, 1.0), (4, 30, 2.0), (4, 45, 2.0)]:
            b = BasisSpec.for_duration(m, ns, dur * 1e-9)
            print(f"sweep m={m} N_s={ns} {dur} ns", file=sys.stderr)
            p = timed_design(4, b, mask, rng=rng, n_starts=2)
            try:
                bound = single_pulse_lp_bound(b, mask)
            except RuntimeError:          # HiGHS occasionally gives up on these LPs
                bound = None
            rows.append({"order": m, "n_basis": ns, "duration_ns": dur, "knot_ps": b.knot_s * 1e12,
                         "nesp": p.nesp.tolist(), "nesp_min": float(p.nesp.min()),
                         "lp_bound": bound,
                         "design_time_s": p.info["design_time_s"]})
        out["sweep"] = rows

    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    png = args.png or args.json.with_suffix(".png")
    plot(rep, out["baselines"]["gaussian_5th_derivative"], png)
    print(f"NESP {np.round(rep['nesp'], 4).tolist()} (LP bound {out['single_pulse_lp_bound']:.4f}), "
          f"GA {np.round(out['baselines']['genetic_algorithm']['nesp'], 4).tolist()}, "
          f"Gauss-5 {g5:.4f}; excess {rep['worst_mask_excess_db']:+.4f} dB; "
          f"design {rep['design_info']['design_time_s']:.1f} s")
    print(f"wrote {args.json} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
