"""The site's shipped pulse sets (package data), designed once with ``uwb-design-pulses``.

Designing a set takes tens of seconds, so the anchors and the robot load the
sets stored in ``common/data/`` instead; ``python -m common.edge.pulse_library``
regenerates them.  Loading is I/O, so it lives here and not in the pure core.
"""

from __future__ import annotations

import json
import sys
from functools import lru_cache
from importlib import resources

import numpy as np

from common.pulses.masks import get_mask
from common.pulses.pulse_design import BasisSpec, PulseSet

__all__ = ["load_pulse_set", "SHIPPED", "pulse_set_to_dict", "pulse_set_from_dict"]

#: number of pulses -> file name in common/data
SHIPPED = {4: "pulses_L4.json", 8: "pulses_L8.json"}


def pulse_set_to_dict(ps: PulseSet) -> dict:
    return {"order": ps.basis.order, "n_basis": ps.basis.n_basis, "knot_s": ps.basis.knot_s,
            "mask": ps.mask.name, "f_max_hz": ps.f_max_hz, "method": ps.method,
            "coefficients": ps.coefficients.tolist(), "nesp": [float(x) for x in ps.nesp]}


def pulse_set_from_dict(d: dict) -> PulseSet:
    return PulseSet(BasisSpec(int(d["order"]), int(d["n_basis"]), float(d["knot_s"])),
                    np.asarray(d["coefficients"], float), get_mask(d["mask"]), float(d["f_max_hz"]),
                    np.asarray(d["nesp"], float), d.get("method", "slsqp"))


@lru_cache(maxsize=None)
def load_pulse_set(n_pulses: int = 4) -> PulseSet:
    """The shipped set with at least ``n_pulses`` pulses (unit energy ``c^T G c / T = 1``)."""
    for n, name in sorted(SHIPPED.items()):
        if n >= n_pulses:
            text = resources.files("common").joinpath("data", name).read_text()
            return pulse_set_from_dict(json.loads(text))
    raise ValueError(f"no shipped pulse set has {n_pulses} pulses (largest: {max(SHIPPED)}); "
                     "use TDMA mode to reuse pulses, or design a larger set")


def main(argv=None) -> int:
    from pathlib import Path

    from common.pulses.masks import fcc_indoor
    from common.edge.pulse_cli import progress_printer
    from common.pulses.pulse_design import design_pulses

    out = Path(__file__).parent / "data"
    for n, name in SHIPPED.items():
        ps = design_pulses(n, BasisSpec.for_duration(4, 30, 1.28e-9), fcc_indoor(),
                           rng=np.random.default_rng(2026), progress=progress_printer())
        (out / name).write_text(json.dumps(pulse_set_to_dict(ps), indent=1))
        print(f"{name}: NESP {np.round(ps.nesp, 4).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
