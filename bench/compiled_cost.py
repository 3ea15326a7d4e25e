"""What a compiled kernel's runtime would add to a robot process: memory and start-up.

The real-time work's yardstick targets would need the per-link work in compiled code, and
the only compiler of Python kernels with wheels on the registries this project installs
from is numba.  This bench measures, in fresh processes, a robot's 16-anchor emulator
(built, then 30 epochs of its path) with and without numba loaded and one cached kernel
called (what every process using a numba kernel pays before any kernel of its own):
resident and private memory, peak memory, and the time to import numba and load the
kernel.  numba is not a dependency of the project: ``pip install numba`` first.

    python bench/compiled_cost.py --json out/compiled_cost.json [--epochs 30] [--anchors 16]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_KERNEL = '''
from numba import njit

@njit(cache=True)
def total(x):
    s = 0.0
    for v in x:
        s += v
    return s
'''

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

out = {{"numba": {numba}}}
if {numba}:
    t0 = time.perf_counter()
    import numba, kernel
    kernel.total(np.ones(3))
    out["numba_version"] = numba.__version__
    out["load_s"] = time.perf_counter() - t0
    out["after_load"] = memory()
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
out["after_epochs"] = memory()
print(json.dumps(out))
'''


def probe(numba: bool, anchors: int, epochs: int, kdir: Path) -> dict:
    code = _PROBE.format(root=str(ROOT), bench=str(ROOT / "bench"), kdir=str(kdir), numba=numba,
                         anchors=anchors, epochs=epochs)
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
    args = ap.parse_args(argv)
    if importlib.util.find_spec("numba") is None:
        print("numba is not installed: pip install numba", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as td:
        kdir = Path(td)
        (kdir / "kernel.py").write_text(textwrap.dedent(_KERNEL))
        probe(True, 4, 0, kdir)                        # compiles the kernel into its cache
        without = probe(False, args.anchors, args.epochs, kdir)
        with_numba = probe(True, args.anchors, args.epochs, kdir)
    added = {k: with_numba["after_epochs"][k] - without["after_epochs"][k] for k in without["after_epochs"]}
    res = {"anchors": args.anchors, "epochs": args.epochs, "without_numba": without, "with_numba": with_numba,
           "added_mb": added, "robot_memory_target_mb": 300}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    w, n = without["after_epochs"], with_numba["after_epochs"]
    print(f"{args.anchors} anchors, {args.epochs} epochs: without numba {w['rss_mb']:.0f} MB resident "
          f"(peak {w['peak_mb']:.0f}); with numba {with_numba['numba_version']} "
          f"and a cached kernel {n['rss_mb']:.0f} MB (peak {n['peak_mb']:.0f}), its load "
          f"{with_numba['load_s']:.2f} s; the target: under 300 MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
