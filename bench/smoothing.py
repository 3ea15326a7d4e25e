"""How far the smoothed responses of links through a body are from the exact ones.

    python bench/smoothing.py --json out/smoothing.json [--links 300] [--seed 2] [--steps 32 16 8]

The synthesis evaluates what a path crosses on a coarse grid and interpolates the rest
(:func:`common.emulation.frontend.interpolated_responses`): a slab on every 8th bin unless
its echoes need less; a body on every ``BODY_STEP``-th bin, interpolating each edge's
diffracted wave with its delay taken out and putting the delay back exactly
(:func:`common.propagation.body.body_responses_smoothed`).  This draws ``--links`` random links of
the default 6 x 6 x 3 m room (an anchor at 0.2-2.9 m, the robot on the floor), each with a
standing, sitting or lying body near its line of sight, and compares the smoothed response
of the direct path with the exact one on the baseband synthesis grid (10 GSa/s around
6.85 GHz, 2 079 bins), inside 3.1-10.6 GHz, for the synthesis's own interpolation, for the
same with the body on every ``--steps``-th bin, and for the whole response interpolated at
those steps (magnitude and unwrapped phase, what the synthesis did before the edges' delays
were taken out):

- the largest error relative to the response's own peak (the share of links over 5e-3, the
  tolerance the slabs' steps are chosen for, and over 2e-2);
- the largest error in absolute terms, in dB of the unobstructed field;
- the band energy's error in dB (what an attenuation feature would see);
- the peak of the links over 2e-2 against the others' (how deep their shadow is).

And the cost (``--cost-epochs``, 0 to skip): the body crossings of the default room's
16-anchor robot walking its path (every 6th of its first epochs), each epoch's set evaluated
by the synthesis's interpolation; the CPU time per epoch, the median of 7 passes.  (The cost
against the code before, which interpolated the whole response, is an A/B of two trees:
``bench/epoch_ab.py``.)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common.emulation.frontend import BODY_STEP, interpolated_responses  # noqa: E402
from common.propagation.body import body_responses_smoothed  # noqa: E402
from common.propagation.scene import Body, Scene, path_crossings, path_response  # noqa: E402
from common.propagation.smooth import smooth_response  # noqa: E402


def random_links(rng: np.random.Generator, n: int):
    """``n`` (anchor, robot, scene) with a body near the line of sight that the path crosses."""
    out = []
    while len(out) < n:
        a = np.r_[rng.uniform(0, 6, 2), rng.uniform(0.2, 2.9)]
        r = np.r_[rng.uniform(0, 6, 2), 0.1]
        c = a + rng.uniform(0.2, 0.8) * (r - a)
        pos = c[:2] + rng.normal(0, 0.3, 2)
        body = Body(id="v", position=(float(pos[0]), float(pos[1])),
                    posture=str(rng.choice(["standing", "sitting", "lying"])),
                    heading_deg=float(rng.uniform(0, 360)))
        scene = Scene(bodies=(body,))
        f_probe = np.array([6.85e9])
        if path_response(f_probe, (a, r), scene) is not None:
            out.append((a, r, scene))
    return out


def _delays_out(step: int):
    """The body on every ``step``-th bin, its edges' delays put back exactly."""
    def fn(f, a, r, scene):
        screens = [w for _, w in path_crossings((a, r), scene)]
        return body_responses_smoothed(f, screens, step=step)[0]
    return fn


def _whole(step: int):
    """The whole response interpolated in magnitude and unwrapped phase."""
    return lambda f, a, r, scene: smooth_response(lambda g: path_response(g, (a, r), scene), f, step=step)


def _synthesis(f, a, r, scene):
    return interpolated_responses(f, [path_crossings((a, r), scene)])[0]


def errors(links, f: np.ndarray, band: np.ndarray, method: str, step: int, approx_fn) -> dict:
    rel, abs_db, peak_db, energy_db = [], [], [], []
    for a, r, scene in links:
        exact = path_response(f, (a, r), scene)
        approx = approx_fn(f, a, r, scene)
        e = np.abs(approx[band] - exact[band])
        peak = float(np.abs(exact[band]).max())
        rel.append(float(e.max()) / peak)
        abs_db.append(20 * np.log10(max(float(e.max()), 1e-300)))
        peak_db.append(20 * np.log10(peak))
        energy_db.append(10 * np.log10(np.mean(np.abs(approx[band]) ** 2) / np.mean(np.abs(exact[band]) ** 2)))
    rel, abs_db, peak_db, energy_db = map(np.array, (rel, abs_db, peak_db, energy_db))
    bad = rel > 2e-2
    return {"method": method, "step": step, "links": len(links),
            "share_over_5e-3_of_peak": float(np.mean(rel > 5e-3)), "share_over_2e-2_of_peak": float(np.mean(bad)),
            "relative_p99": float(np.percentile(rel, 99)), "relative_max": float(rel.max()),
            "absolute_db_median": float(np.median(abs_db)), "absolute_db_p90": float(np.percentile(abs_db, 90)),
            "absolute_db_max": float(abs_db.max()),
            "energy_db_abs_p99": float(np.percentile(np.abs(energy_db), 99)),
            "energy_db_abs_max": float(np.abs(energy_db).max()),
            "peak_db_median_over_2e-2": float(np.median(peak_db[bad])) if bad.any() else None,
            "peak_db_median_others": float(np.median(peak_db[~bad])) if (~bad).any() else None}


def epoch_screens(epochs: int) -> list:
    """Per epoch, (grid, body screens) the synthesis asks for, along the 16-anchor walk."""
    from _siterun import scenario_text
    from victims import anchor_views

    import common.emulation.frontend as fe
    from common.edge.detector_file import default_detector
    from common.edge.scenario import parse_scenario
    sets = []
    original = fe.body_responses_smoothed

    def spy(f, screens, **kw):
        sets.append((f, list(screens)))
        return original(f, screens, **kw)

    fe.body_responses_smoothed = spy
    try:
        sc = parse_scenario(scenario_text(16), "cost")
        emu = sc.emulator(sc.robots[0], np.random.default_rng(7), default_detector())
        views = anchor_views(sc)
        for k in range(epochs):
            emu.epoch(k / sc.timing.rate_hz, views, False)
    finally:
        fe.body_responses_smoothed = original
    return sets[::6]


def cost(sets: list) -> dict:
    import time

    def per_epoch(fn) -> float:
        passes = []
        for _ in range(7):
            t0 = time.process_time()
            for f, screens in sets:
                fn(f, screens)
            passes.append((time.process_time() - t0) / len(sets))
        return 1e3 * float(np.median(passes))

    return {"epochs": len(sets), "screens_per_epoch": float(np.mean([len(s) for _, s in sets])),
            "synthesis_ms": per_epoch(lambda f, s: body_responses_smoothed(f, s, step=BODY_STEP))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--links", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--steps", type=int, nargs="+", default=[32, 16, 8])
    ap.add_argument("--cost-epochs", type=int, default=120)
    args = ap.parse_args(argv)
    if args.links < 1 or any(s < 1 for s in args.steps) or args.cost_epochs < 0:
        ap.error("--links and --steps must be >= 1, --cost-epochs >= 0")
    f = np.sort(6.85e9 + np.fft.fftfreq(2079, 1 / 10e9))
    band = (f >= 3.1e9) & (f <= 10.6e9)
    links = random_links(np.random.default_rng(args.seed), args.links)
    rows = [errors(links, f, band, "synthesis", BODY_STEP, _synthesis)]
    rows += [errors(links, f, band, "delays out", s, _delays_out(s)) for s in args.steps]
    rows += [errors(links, f, band, "whole response", s, _whole(s)) for s in args.steps]
    for r in rows:
        print(f"{r['method']}, step {r['step']}: {100 * r['share_over_5e-3_of_peak']:.1f} % of {r['links']} "
              f"body links over 5e-3 of "
              f"their peak, {100 * r['share_over_2e-2_of_peak']:.1f} % over 2e-2 (max {r['relative_max']:.2g}); "
              f"absolute error median {r['absolute_db_median']:.1f} dB, p90 {r['absolute_db_p90']:.1f} dB, "
              f"max {r['absolute_db_max']:.1f} dB of the unobstructed field; band energy within "
              f"{r['energy_db_abs_max']:.2g} dB (p99 {r['energy_db_abs_p99']:.2g})")
    out = {"seed": args.seed, "grid": "baseband, 10 GSa/s around 6.85 GHz, 2079 bins",
           "band_hz": [3.1e9, 10.6e9], "rows": rows}
    if args.cost_epochs:
        c = out["cost"] = cost(epoch_screens(args.cost_epochs))
        print(f"cost over {c['epochs']} epochs' body crossings ({c['screens_per_epoch']:.1f} screens each): "
              f"{c['synthesis_ms']:.2f} ms an epoch")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
