"""Multipath bias of the leading-edge ToA against the joint path fit.

    python bench/toa_bias.py --json out/toa_bias.json [--trials 30]

One anchor 0.1 m inside an upper corner, the robot at 0.1 m height placed
uniformly on the floor, CM1 diffuse multipath and first-order reflections,
64 symbols; noise-free and at 30 and 40 dB Es/N0 per symbol.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.propagation.channel import Clock, Room  # noqa: E402
from common.edge.pulse_library import load_pulse_set  # noqa: E402
from common.propagation.radio import (AnchorPulse, RadioConfig, anchor_symbols, build_link, frame,  # noqa: E402
                          n0_for_snr, toa_context)
from common.estimation.toa import get_estimator  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args(argv)
    ps = load_pulse_set(4)
    cfg = RadioConfig()
    pulse = AnchorPulse(ps, 0)
    syms = anchor_symbols(cfg.n_symbols, 1000)
    ctx = toa_context(pulse, syms, cfg, ps.basis.duration_s)
    anchor = np.array([0.1, 0.1, 2.9])
    out = {"trials": args.trials, "seed": args.seed, "results": []}
    for name in ("dt_leading_edge", "dt_leading_edge_ml"):
        est = get_estimator(name)
        for snr in (None, 30.0, 40.0):
            rng = np.random.default_rng(args.seed)
            errs, ts = [], []
            for _ in range(args.trials):
                rx = np.r_[rng.uniform(0.3, 5.7, 2), 0.1]
                link = build_link(rng, anchor, rx, pulse, syms, cfg, Room())
                n0 = 0.0 if snr is None else n0_for_snr(link, cfg, snr)
                fr = frame([link], cfg, Clock(3e-9, 0.0), n0, rng)
                t0 = time.perf_counter()
                e = est.estimate(fr, ctx)
                ts.append(time.perf_counter() - t0)
                errs.append(e.toa_s - link.paths[0].delay_s - 3e-9)
            v = np.array(errs)
            row = {"estimator": name, "snr_db": snr, "rmse_s": float(np.sqrt(np.mean(v ** 2))),
                   "max_abs_s": float(np.abs(v).max()), "median_time_s": float(np.median(ts))}
            out["results"].append(row)
            print(f"{name:<20} {'noise-free' if snr is None else f'{snr:g} dB':>10}: RMSE {row['rmse_s'] * 1e12:.2f} ps, "
                  f"max {row['max_abs_s'] * 1e12:.2f} ps, {row['median_time_s'] * 1e3:.1f} ms")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
