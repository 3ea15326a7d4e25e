"""A function's A/B in one process: two twin emulators, one with functions swapped, epoch by epoch.

    python bench/swap_ab.py --swap common.propagation.channel._delay_sum=alt.py:_delay_sum \\
        [--swap MODULE.NAME=FILE:NAME ...] [--anchors 16] [--epochs 150] --json out/swap.json

Two emulators of the default room (``--anchors`` of them, the same seed) walk the robot's
path side by side.  Epoch by epoch, each runs its epoch in turn, the order alternating: A as
the tree has it, B with every ``--swap`` in place (``MODULE.NAME`` replaced by ``NAME`` from
the Python file ``FILE``, everywhere the original object is bound at module level, so that a
``from ... import`` of it is swapped too; put back after each of B's epochs).  So the machine's
drift, which moves tree-against-tree runs by more than a change of a few functions does, falls
on both alike.  A swap is for a change confined to a few functions: a compiled kernel against
its numpy form, a former version of a function (``git show REV:path > old.py``).

Printed and written: per stage (synthesis, estimation, the whole epoch) the mean CPU time of
each and the ratio B / A of the means and the median of the per-epoch ratios, over the epochs
after ``--warmup``; and whether B's fixes equal A's (the largest difference of the fixes'
positions and how many epochs differ at all: a swap meant to be exact must show none).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _siterun import scenario_text  # noqa: E402
from realtime import timed_stages  # noqa: E402
from victims import anchor_views  # noqa: E402
from common.edge.detector_file import default_detector  # noqa: E402
from common.edge.scenario import parse_scenario  # noqa: E402

STAGES = ("synthesis", "estimation", "epoch")


def parse_swap(text: str) -> tuple[str, str, Path, str]:
    """``MODULE.NAME=FILE:NAME`` -> (module, name, file, name in the file)."""
    try:
        target, source = text.split("=", 1)
        module, name = target.rsplit(".", 1)
        file, new_name = source.rsplit(":", 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--swap {text!r}: give MODULE.NAME=FILE:NAME") from None
    if not Path(file).is_file():
        raise argparse.ArgumentTypeError(f"--swap {text!r}: no file {file}")
    return module, name, Path(file), new_name


def load_swaps(specs) -> list[tuple[object, object]]:
    """(original, replacement) per swap; the replacement files are loaded as modules of their own."""
    out = []
    for i, (module, name, file, new_name) in enumerate(specs):
        mod = importlib.import_module(module)
        if not hasattr(mod, name):
            raise SystemExit(f"--swap: {module} has no {name}")
        spec = importlib.util.spec_from_file_location(f"_swap_{i}_{file.stem}", file)
        alt = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = alt
        spec.loader.exec_module(alt)
        if not hasattr(alt, new_name):
            raise SystemExit(f"--swap: {file} has no {new_name}")
        out.append((getattr(mod, name), getattr(alt, new_name)))
    return out


def bindings(originals) -> list[tuple[object, str, object]]:
    """Every module-level binding of each original object: (module, attribute, original)."""
    found = []
    for mod in list(sys.modules.values()):
        d = getattr(mod, "__dict__", None)
        if not d or getattr(mod, "__name__", "").startswith("_swap_"):
            continue
        for attr, value in list(d.items()):
            for orig in originals:
                if value is orig:
                    found.append((mod, attr, orig))
    return found


@contextmanager
def swapped(pairs, where):
    """The replacements bound where the originals were, for the block's duration."""
    repl = {id(o): r for o, r in pairs}
    for mod, attr, orig in where:
        setattr(mod, attr, repl[id(orig)])
    try:
        yield
    finally:
        for mod, attr, orig in where:
            setattr(mod, attr, orig)


def run(specs, anchors: int, epochs: int, warmup: int, seed: int = 7) -> dict:
    pairs = load_swaps(specs)
    where = bindings([o for o, _ in pairs])
    sc = parse_scenario(scenario_text(anchors), f"<{anchors} anchors>")
    views = anchor_views(sc)
    period = 1.0 / sc.timing.rate_hz
    emus, spent, times, fixes = {}, {}, {}, {}
    for side in "AB":
        emus[side] = sc.emulator(sc.robots[0], np.random.default_rng(seed), default_detector())
        spent[side] = {"synthesis": 0.0, "estimation": 0.0}
        timed_stages(emus[side], spent[side])
        times[side] = {s: [] for s in STAGES}
        fixes[side] = []
    for k in range(warmup + epochs):
        for side in ("AB" if k % 2 == 0 else "BA"):
            spent[side].update(synthesis=0.0, estimation=0.0)
            t0 = time.process_time()
            if side == "B":
                with swapped(pairs, where):
                    out = emus[side].epoch(k * period, views, False)
            else:
                out = emus[side].epoch(k * period, views, False)
            total = time.process_time() - t0
            fix = out.result.fix
            fixes[side].append(None if fix is None else np.asarray(fix.position_m, float))
            if k >= warmup:
                for s, v in (("synthesis", spent[side]["synthesis"]), ("estimation", spent[side]["estimation"]),
                             ("epoch", total)):
                    times[side][s].append(v)
    summary = {}
    for s in STAGES:
        a, b = np.array(times["A"][s]), np.array(times["B"][s])
        ok = a > 0
        summary[s] = {"a_mean_ms": 1e3 * float(a.mean()), "b_mean_ms": 1e3 * float(b.mean()),
                      "ratio_of_means": float(b.mean() / a.mean()) if a.mean() > 0 else None,
                      "median_ratio": float(np.median(b[ok] / a[ok])) if ok.any() else None}
    diffs, differ = [], 0
    for fa, fb in zip(fixes["A"], fixes["B"]):
        if (fa is None) != (fb is None):
            differ += 1
            continue
        if fa is not None:
            d = float(np.max(np.abs(fa - fb)))
            diffs.append(d)
            differ += d != 0.0
    return {"swaps": [f"{m}.{n}={f}:{nn}" for m, n, f, nn in specs], "bound_at": sorted(
        f"{mod.__name__}.{attr}" for mod, attr, _ in where), "anchors": anchors, "epochs": epochs,
        "warmup": warmup, "summary": summary,
        "fixes": {"epochs_differing": differ, "max_position_difference_m": max(diffs) if diffs else 0.0,
                  "fixed_a": sum(f is not None for f in fixes["A"]), "fixed_b": sum(f is not None for f in fixes["B"])},
        "times_ms": {side: {s: [1e3 * x for x in v] for s, v in times[side].items()} for side in "AB"}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--swap", type=parse_swap, action="append", required=True, metavar="MODULE.NAME=FILE:NAME")
    ap.add_argument("--anchors", type=int, default=16)
    ap.add_argument("--epochs", type=int, default=150, help="epochs timed on each side")
    ap.add_argument("--warmup", type=int, default=5, help="epochs run first and not timed (acquisition)")
    ap.add_argument("--json", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.anchors < 4 or args.epochs < 1 or args.warmup < 0:
        ap.error("need --anchors >= 4, --epochs >= 1, --warmup >= 0")
    res = run(args.swap, args.anchors, args.epochs, args.warmup)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    print(f"{args.anchors} anchors, {args.epochs} epochs each side, swapped at {', '.join(res['bound_at'])}")
    for s in STAGES:
        x = res["summary"][s]
        print(f"  {s:<11} A {x['a_mean_ms']:7.2f} ms  B {x['b_mean_ms']:7.2f} ms  B/A of means "
              f"{x['ratio_of_means']:.3f}, median per epoch {x['median_ratio']:.3f}")
    fx = res["fixes"]
    print(f"  fixes: {fx['epochs_differing']} epochs differ, largest position difference "
          f"{fx['max_position_difference_m']:.3g} m (fixed A {fx['fixed_a']}, B {fx['fixed_b']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
