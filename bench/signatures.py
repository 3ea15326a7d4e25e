"""Link signatures of doors, walls and bodies: the paper's Figure 4.

    python bench/signatures.py --json out/signatures.json [--png FILE]

Five cases, each a transfer function relative to free space, from the models
in common.propagation.materials (ITU-R P.2040 slabs) and common.propagation.body (Cole-Cole tissue,
Fresnel-Kirchhoff screen with creeping-wave sides).  Geometry (assumed; the
paper does not give it): antennas 0.35 m either side of the obstacle, as in a
close-range bench measurement; a 4.5 cm solid wood door, a 25 cm brick wall;
a standing adult (torso 0.45 m wide, 0.28 m deep) whose centre is offset from
the line of sight by 0 to 6 cm (seven positions; the figures are medians over
them); the door or wall 0.1 m in front of the body.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.propagation.body import BodyScreen, body_response  # noqa: E402
from common.propagation.materials import slab_transmission  # noqa: E402

D_M = 0.35
OFFSETS_M = np.linspace(-0.06, 0.06, 7)
WOOD = ("wood", 0.045)
BRICK = ("brick", 0.25)


def human(f, offset):
    return body_response(f, BodyScreen(D_M, D_M, -0.225 - offset, 0.225 - offset, -np.inf, 0.95,
                                       0.28, 0.14, "x"))


def cases(f):
    out = {"wood_door": [slab_transmission(f, *WOOD)], "brick_wall": [slab_transmission(f, *BRICK)]}
    out["human"] = [human(f, o) for o in OFFSETS_M]
    out["human_behind_door"] = [h * slab_transmission(f, *WOOD) for h in out["human"]]
    out["human_behind_wall"] = [h * slab_transmission(f, *BRICK) for h in out["human"]]
    return out


def metrics(f, h):
    att = float(np.mean(-20 * np.log10(np.abs(h))))
    ph = np.unwrap(np.angle(h))
    coef = np.polyfit(f - f.mean(), ph, 1)
    res = float(np.sqrt(np.mean((ph - np.polyval(coef, f - f.mean())) ** 2)))
    return att, res, float(-coef[0] / (2 * np.pi))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--png", type=Path)
    args = ap.parse_args(argv)
    f_full = np.linspace(3.0e9, 11.0e9, 3201)      # the issue: at least 3 to 11 GHz
    f_zoom = np.linspace(6.0e9, 6.2e9, 401)
    out = {"band_hz": [f_full[0], f_full[-1]], "zoom_hz": [f_zoom[0], f_zoom[-1]],
           "geometry": {"antenna_distance_m": D_M, "wood_door_m": WOOD[1], "brick_wall_m": BRICK[1],
                        "body_offsets_m": OFFSETS_M.tolist()},
           "cases": {}}
    full, zoom = cases(f_full), cases(f_zoom)
    for name in full:
        m_full = np.array([metrics(f_full, h) for h in full[name]])
        m_zoom = np.array([metrics(f_zoom, h) for h in zoom[name]])
        out["cases"][name] = {
            "attenuation_db": float(np.median(m_full[:, 0])),
            "phase_residual_rad": float(np.median(m_full[:, 1])),
            "excess_delay_s": float(np.median(m_full[:, 2])),
            "attenuation_db_each": m_full[:, 0].tolist(),
            "phase_residual_rad_each": m_full[:, 1].tolist(),
            "zoom_attenuation_db": float(np.median(m_zoom[:, 0])),
            "zoom_phase_residual_rad": float(np.median(m_zoom[:, 1])),
        }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    png = args.png or args.json.with_suffix(".png")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    for name in full:
        i = len(full[name]) // 2 + 1 if len(full[name]) > 1 else 0
        for col, (f, hs) in enumerate(((f_zoom, zoom[name]), (f_full, full[name]))):
            h = hs[i]
            ax[0, col].plot(f / 1e9, 20 * np.log10(np.abs(h)), label=name)
            ph = np.unwrap(np.angle(h))
            ax[1, col].plot(f / 1e9, ph - ph[0], label=name)
    for col, t in enumerate(("200 MHz zoom (Fig. 4)", "full band")):
        ax[0, col].set_title(f"attenuation, {t}")
        ax[0, col].set_ylabel("|H| (dB)")
        ax[1, col].set_title(f"unwrapped phase, {t}")
        ax[1, col].set_ylabel("rad")
        for r in range(2):
            ax[r, col].set_xlabel("GHz")
            ax[r, col].grid(alpha=0.3)
    ax[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    for name, c in out["cases"].items():
        print(f"{name:<18} {c['attenuation_db']:6.1f} dB  phase residual {c['phase_residual_rad']:.3f} rad")
    print(f"wrote {args.json} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
