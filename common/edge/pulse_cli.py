"""Command line for the pulse design: ``uwb-design-pulses`` / ``python -m common.edge.pulse_cli``.

Designs a set of orthogonal B-spline pulses and writes a JSON report whose
figures (NESP, mask excess, orthogonality) can be recomputed from the sampled
``waveforms`` alone.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from common.pulses.masks import MASKS, get_mask
from common.pulses.pulse_design import BasisSpec, PulseSet, design_pulses, single_pulse_lp_bound
from common.pulses.spectrum import CONVENTION, bin_grid

log = logging.getLogger("uwb.pulses")

DEFAULT_PRF_HZ = 10e6
DEFAULT_SAMPLES_PER_KNOT = 8


def progress_printer(stream=sys.stderr, width: int = 30):
    """A ``progress(stage, done, total)`` callback drawing a bar on ``stream``."""
    t0 = time.perf_counter()

    def show(stage: str, done: int, total: int) -> None:
        frac = done / max(total, 1)
        bar = "#" * int(width * frac)
        stream.write(f"\r[{bar:<{width}}] {done}/{total} {stage:<22} {time.perf_counter() - t0:6.1f}s")
        if done >= total:
            stream.write("\n")
        stream.flush()

    return show


def pulse_report(ps: PulseSet, prf_hz: float = DEFAULT_PRF_HZ,
                 samples_per_knot: int = DEFAULT_SAMPLES_PER_KNOT,
                 load_ohm: float = 50.0) -> dict:
    """JSON-ready description of a pulse set, scaled to the mask at ``prf_hz``.

    ``waveforms`` are volts on ``t = n / sample_rate_hz`` into ``load_ohm``; the PSD
    of a random-polarity train at ``prf_hz`` is ``2 prf |P(f)|^2 / load_ohm``.
    """
    grid = bin_grid(ps.mask, ps.f_max_hz)
    scaled = ps.scaled_to_mask(prf_hz, load_ohm, grid)
    fs = samples_per_knot / ps.basis.knot_s
    t, v = scaled.waveforms(fs)
    excess = scaled.mask_excess_db(grid, prf_hz, load_ohm)
    orth = scaled.orthogonality()
    return {
        "convention": CONVENTION.format(fmax=ps.f_max_hz / 1e9, low=float(ps.mask.levels_dbm[0])),
        "method": ps.method,
        "mask": ps.mask.name,
        "f_max_hz": ps.f_max_hz,
        "rbw_hz": grid.rbw_hz,
        "n_pulses": ps.n_pulses,
        "basis": {"order": ps.basis.order, "n_basis": ps.basis.n_basis,
                  "knot_s": ps.basis.knot_s, "duration_s": ps.basis.duration_s},
        "prf_hz": prf_hz,
        "load_ohm": load_ohm,
        "sample_rate_hz": fs,
        "coefficients": scaled.coefficients.tolist(),
        "energy_v2s": scaled.energy_v2s().tolist(),
        "waveforms": v.tolist(),
        "nesp": [float(x) for x in ps.nesp],
        "nesp_min": float(np.min(ps.nesp)),
        "mask_excess_db": [float(x) for x in excess],
        "worst_mask_excess_db": float(excess.max()),
        "orthogonality": orth.tolist(),
        "max_cross_correlation": float(np.max(np.abs(orth - np.eye(ps.n_pulses)))),
        "dc_v_s": [float(x) for x in scaled.coefficients.sum(axis=1) * ps.basis.knot_s],
        "design_info": {k: v for k, v in ps.info.items() if isinstance(v, (int, float, str))},
    }


def timed_design(*args, **kwargs) -> PulseSet:
    """:func:`design_pulses` with its wall-clock time recorded in ``info["design_time_s"]``."""
    t0 = time.perf_counter()
    ps = design_pulses(*args, **kwargs)
    ps.info["design_time_s"] = time.perf_counter() - t0
    return ps


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uwb-design-pulses", description=__doc__.splitlines()[0])
    p.add_argument("-L", "--pulses", type=int, default=4, help="number of orthogonal pulses (default 4)")
    p.add_argument("-m", "--order", type=int, default=4, help="B-spline order (default 4, cubic)")
    p.add_argument("--ns", type=int, default=30, help="number of shifted B-splines N_s (default 30)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--duration-ns", type=float, default=1.28, help="pulse support (default 1.28 ns)")
    g.add_argument("--knot-ps", type=float, help="knot spacing T in ps (instead of --duration-ns)")
    p.add_argument("--mask", choices=sorted(MASKS), default="fcc_indoor")
    p.add_argument("--fmax-ghz", type=float, default=12.0, help="upper end of the NESP band")
    p.add_argument("--method", choices=["slsqp", "ga"], default="slsqp")
    p.add_argument("--starts", type=int, default=3, help="random starts per pulse")
    p.add_argument("--prf-hz", type=float, default=DEFAULT_PRF_HZ,
                   help="repetition rate at which the waveforms are scaled to the mask")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--bound", action="store_true", help="also compute the single-pulse LP bound")
    p.add_argument("--json", type=Path, help="write the report here")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    return p


def basis_from_args(args) -> BasisSpec:
    if args.knot_ps is not None:
        return BasisSpec(args.order, args.ns, args.knot_ps * 1e-12)
    return BasisSpec.for_duration(args.order, args.ns, args.duration_ns * 1e-9)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        basis = basis_from_args(args)
        mask = get_mask(args.mask)
        ps = timed_design(args.pulses, basis, mask, rng=np.random.default_rng(args.seed),
                          f_max_hz=args.fmax_ghz * 1e9, method=args.method, n_starts=args.starts,
                          progress=None if args.quiet else progress_printer())
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report = pulse_report(ps, args.prf_hz)
    if args.bound:
        report["single_pulse_lp_bound"] = single_pulse_lp_bound(basis, mask, ps.f_max_hz)
    print(f"{report['convention']}")
    print(f"L={ps.n_pulses} m={basis.order} N_s={basis.n_basis} T={basis.knot_s * 1e12:.2f} ps "
          f"duration={basis.duration_s * 1e9:.3f} ns mask={mask.name} method={ps.method}")
    print("NESP per pulse: " + " ".join(f"{x:.4f}" for x in ps.nesp))
    print(f"worst mask excess {report['worst_mask_excess_db']:+.4f} dB, "
          f"max |<psi_l,psi_p>|/Es {report['max_cross_correlation']:.2e}, "
          f"design {ps.info['design_time_s']:.1f} s")
    if args.bound:
        print(f"single-pulse LP bound {report['single_pulse_lp_bound']:.4f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
