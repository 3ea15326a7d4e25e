"""What a compiled kernel's runtime would add to a robot process: memory and start-up.

The real-time work's yardstick targets would need the per-link work in compiled code, and
the only compiler of Python kernels with wheels on the registries this project installs
from is numba.  This bench measures, in fresh processes, a robot's 16-anchor emulator
(built, then 30 epochs of its path) without numba, with numba loaded and one trivial kernel
called from its on-disk cache (what every process using a numba kernel pays before any
kernel of its own), and with that kernel compiled in the process (a robot's first start
after an install, or a cache it cannot write): resident and private memory, peak memory,
and the time to import numba and get the kernel; medians over ``--repeat`` fresh processes
of each, interleaved.  numba is not a dependency of the project: ``pip install numba`` first.

    python bench/compiled_cost.py --json out/compiled_cost.json [--epochs 30] [--anchors 16] [--repeat 3]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_KERNEL = '''
import numpy as np
from numba import njit

@njit(cache={cache})
def total(x):
    s = 0.0
    for v in x:
        s += v
    return s
'''

#: a kernel of the shape the synthesis would need (a delay sum: each path's phasor ramp on a
#: uniform grid, accumulated); ``{i}`` makes each copy its own compiled function
_DELAY_SUM = '''

@njit(cache={cache})
def delay_sum_{i}(tau, g, f0, df, out):
    for p in range(tau.size):
        ph = g[p] * np.exp(-2j * np.pi * tau[p] * f0)
        step = np.exp(-2j * np.pi * tau[p] * df * {scale})
        for k in range(out.size):
            out[k] += ph
            ph *= step
    return out
'''


def kernel_source(cache: bool, kernels: int) -> str:
    """The kernel module: ``total`` and ``kernels - 1`` delay sums."""
    return textwrap.dedent(_KERNEL.format(cache=cache)) + "".join(
        textwrap.dedent(_DELAY_SUM.format(cache=cache, i=i, scale=1.0 + i / 8)) for i in range(kernels - 1))

_PROBE = '''
import json, re, resource, sys, time
sys.path[:0] = [{root!r}, {bench!r}, {kdir!r}]
import numpy as np

def memory():
    d = {{}}
    for line in open("/proc/self/smaps_rollup"):
        m = re.match(r"(\\w+):\\s+(\\d+) kB", line)
        if m:
            d[m[1]] = int(m[2])
    return {{"rss_mb": d["Rss"] / 1024, "private_mb": (d["Private_Dirty"] + d["Private_Clean"]) / 1024,
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}

out = {{"mode": {mode!r}}}

def load():
    t0 = time.perf_counter()
    import numba
    kernel = __import__({module!r})
    kernel.total(np.ones(3))
    for name in sorted(n for n in dir(kernel) if n.startswith("delay_sum_")):
        getattr(kernel, name)(np.linspace(0, 2e-8, 30), np.ones(30), 3.1e9, 1e6, np.zeros(2048, complex))
    out["numba_version"] = numba.__version__
    out["load_s"] = time.perf_counter() - t0
    out["after_load"] = memory()

if {mode!r} != "none" and not {late}:
    load()
import robot.node
from _siterun import scenario_text
from victims import anchor_views
from common.edge.detector_file import default_detector
from common.edge.scenario import parse_scenario
sc = parse_scenario(scenario_text({anchors}), "<bench>")
emu = sc.emulator(sc.robots[0], np.random.default_rng(7), default_detector())
views = anchor_views(sc)
for k in range({epochs}):
    emu.epoch(k / sc.timing.rate_hz, views, False)
if {late}:                          # numba after the emulator's build and first epochs
    load()
    for k in range({epochs}, 2 * {epochs}):
        emu.epoch(k / sc.timing.rate_hz, views, False)
out["after_epochs"] = memory()
print(json.dumps(out))
'''


def probe(mode: str, anchors: int, epochs: int, kdir: Path) -> dict:
    """One fresh process: ``mode`` "none" (no numba), or "cached_K" / "compiling_K" (K kernels
    called, from their on-disk cache or compiled in the process, before the emulator is built),
    or "late_K" (K kernels from their cache, loaded after the build and ``epochs`` epochs, then
    ``epochs`` more)."""
    late = mode.startswith("late_")
    module = f"kernel_cached_{mode.split('_')[1]}" if late else f"kernel_{mode}"
    code = _PROBE.format(root=str(ROOT), bench=str(ROOT / "bench"), kdir=str(kdir), mode=mode,
                         module=module, anchors=anchors, epochs=epochs, late=late)
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env={"OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    if run.returncode:
        raise SystemExit(f"probe failed:\n{run.stderr}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--anchors", type=int, default=16)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=3, help="fresh processes of each kind (medians)")
    ap.add_argument("--kernels", type=int, nargs="+", default=[1, 12],
                    help="kernels called in the process: a trivial one, then delay sums (each count a run)")
    args = ap.parse_args(argv)
    if args.anchors < 4 or args.epochs < 1 or args.repeat < 1 or min(args.kernels) < 1:
        ap.error("need --anchors >= 4, --epochs >= 1, --repeat >= 1, --kernels >= 1")
    if importlib.util.find_spec("numba") is None:
        print("numba is not installed: pip install numba", file=sys.stderr)
        return 2
    modes = ["none"] + [f"{how}_{k}" for k in args.kernels for how in ("cached", "compiling", "late")]
    runs = {m: [] for m in modes}
    with tempfile.TemporaryDirectory() as td:
        kdir = Path(td)
        for k in args.kernels:
            (kdir / f"kernel_cached_{k}.py").write_text(kernel_source(True, k))
            (kdir / f"kernel_compiling_{k}.py").write_text(kernel_source(False, k))
            probe(f"cached_{k}", 4, 0, kdir)           # compiles the cached kernels into their cache
        for _ in range(args.repeat):                   # interleaved
            for m in modes:
                runs[m].append(probe(m, args.anchors, args.epochs, kdir))

    def med(m, k):
        return float(statistics.median(r["after_epochs"][k] for r in runs[m]))
    summary = {m: {k: med(m, k) for k in ("rss_mb", "private_mb", "peak_mb")} for m in modes}
    for m in modes[1:]:
        summary[m]["load_s"] = float(statistics.median(r["load_s"] for r in runs[m]))
        summary[m]["added_rss_mb"] = summary[m]["rss_mb"] - summary["none"]["rss_mb"]
        summary[m]["added_peak_mb"] = summary[m]["peak_mb"] - summary["none"]["peak_mb"]
    res = {"anchors": args.anchors, "epochs": args.epochs, "repeat": args.repeat, "kernels": args.kernels,
           "numba_version": runs[modes[1]][0]["numba_version"], "summary": summary, "runs": runs,
           "robot_memory_target_mb": 300}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    print(f"{args.anchors} anchors, {args.epochs} epochs, medians of {args.repeat} processes each; "
          f"numba {res['numba_version']}; the target: under 300 MB")
    for m in modes:
        x = summary[m]
        how = {"cached": "from their cache", "compiling": "compiled in the process",
               "late": "from their cache, after the build"}
        what = "without numba" if m == "none" else f"{m.split('_')[1]} kernel(s) {how[m.split('_')[0]]}"
        load = f", numba and the kernels in {x['load_s']:.2f} s" if m != "none" else ""
        print(f"  {what:<48} {x['rss_mb']:5.0f} MB resident, peak {x['peak_mb']:5.0f} MB{load}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
