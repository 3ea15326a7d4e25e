"""Where an epoch's CPU goes at the machine level: interpreter, numpy's dispatch, copies and
arithmetic; so what compiling the per-link code could at best buy.

    python bench/native_split.py --json out/native_split.json [--anchors 4 16] [--walk 200]
                                 [--frequency 1999]

A profile of Python functions (``cProfile``) cannot say how much of an epoch is the
arithmetic itself: a numpy call's time is its dispatch and its loop together.  This bench
samples the robot's walk with Linux ``perf`` (package ``linux-perf`` on Debian; it needs
``kernel.perf_event_paranoid`` at 2 or less, or root) and sorts every sample by the native
function it fell in:

- ``interpreter``: CPython's own code (``libpython``): bytecode, frames, attribute and
  dictionary lookups, Python objects;
- ``dispatch``: numpy's and scipy's C machinery around a loop (argument parsing, type
  resolution, array creation and freeing, iterators, indexing) and the C library's
  allocator;
- ``copies``: moving array data without arithmetic: ``memmove``/``memcpy``/``memset``,
  numpy's strided, contiguous and casting copy loops;
- ``arithmetic``: the loops that compute: numpy's ufunc inner loops (``DOUBLE_add``,
  ``CDOUBLE_multiply_X86_V3`` and the like), the maths library (``sin``, ``cexp``, ...),
  pocketfft, OpenBLAS, scipy.special, numpy's random generators.

Code compiled from the same algorithms keeps the arithmetic, may keep some copies and drops
the rest; so ``arithmetic`` is a floor under any compilation of today's algorithms, and
``arithmetic + copies`` about where a straightforward one would land.  The child process
walks the robot's path as ``bench/realtime.py`` does (the default room with ``n`` anchors,
after 3 epochs of acquisition), stamps the start and end of each epoch's synthesis and
estimation on ``CLOCK_MONOTONIC``, and ``perf record -k mono`` stamps the samples on the same
clock, so each sample is given to its stage.  The yardstick (a 156 000-sample real FFT,
``bench/realtime.py``'s, which also measures it at the allocator's defaults) is measured right
after the walk.  The JSON gives, per anchor count and stage, the
CPU time (mean ms an epoch), the share of each class, and the floors in ms and yardsticks.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

CLASSES = ("interpreter", "dispatch", "copies", "arithmetic")
STAGES = ("synthesis", "estimation")

#: numpy's and the C library's bookkeeping whose names look like the classes below
_BOOKKEEPING = re.compile(r"^fetestexcept|^__strcmp|^strcmp|resolve_descriptors|^define_cast|_cast_safety|"
                          r"_reshape_with_copy|_(set|get)item$")
_COPIES = re.compile(r"^(__)?mem(move|cpy|set|pcpy)|^_(aligned_)?(contig|strided)_(to|cast)|^_aligned_|"
                     r"^_(contig_)?cast_|_copyswap|^npyiter_copy_(to|from)_buffers")
#: numpy's ufunc loops are named by their type (``DOUBLE_add``, ``CDOUBLE_multiply_X86_V3``,
#: ``npy_cexp``); the maths library's, pocketfft's, OpenBLAS's and the RNGs' are theirs by library
_LOOP = re.compile(r"^(BOOL|BYTE|UBYTE|SHORT|USHORT|INT|UINT|LONG|ULONG|LONGLONG|ULONGLONG|HALF|FLOAT|DOUBLE|"
                   r"LONGDOUBLE|CFLOAT|CDOUBLE|CLONGDOUBLE)_|_X86_V[234]$|_AVX512_?[A-Z]*$|^npy_c?(exp|log|sqrt|pow|"
                   r"sin|cos|hypot|atan2)|^nc_|^simd_|^(random|legacy)_|^pcg64|^xsf::|^sf_")
_ARITH_DSO = re.compile(r"libm\.so|libmvec|openblas|pocketfft|_special_ufuncs|_ufuncs|_generator|_pcg64|_mt19937|"
                        r"_philox|_sfc64|_bounded_integers|cython_special", re.I)
_INTERP_DSO = re.compile(r"libpython|/python3(\.\d+)?$|/python$", re.I)


def classify(sym: str, dso: str) -> str:
    """The class (:data:`CLASSES`) of a sample in native function ``sym`` of library ``dso``."""
    if _INTERP_DSO.search(dso):
        return "interpreter"
    if _BOOKKEEPING.search(sym):
        return "dispatch"
    if _COPIES.search(sym):
        return "copies"
    if _LOOP.search(sym) or _ARITH_DSO.search(dso):
        return "arithmetic"
    return "dispatch"


_SAMPLE = re.compile(r"^\s*(\d+\.\d+):\s+[0-9a-f]+\s+(.*?)\s+\((.*)\)\s*$")


def parse_samples(lines) -> list[tuple[float, str, str]]:
    """``perf script -F time,ip,sym,dso`` lines as (time s, symbol, library); a sample whose
    symbol perf could not resolve is kept as ``[unknown]``."""
    out = []
    for line in lines:
        m = _SAMPLE.match(line)
        if m:
            out.append((float(m[1]), m[2].split("+0x")[0], m[3]))
    return out


def stage_of(samples, intervals: dict) -> list[str]:
    """Each sample's stage.  ``intervals``: stage -> list of (start, end) in seconds on the
    samples' clock; a sample outside every interval is ``other``."""
    bounds = sorted((a, b, stage) for stage, iv in intervals.items() for a, b in iv)
    starts = [a for a, _, _ in bounds]
    out = []
    for t, _, _ in samples:
        i = bisect.bisect_right(starts, t) - 1
        out.append(bounds[i][2] if i >= 0 and t <= bounds[i][1] else "other")
    return out


def split(samples, intervals: dict) -> dict:
    """Counts of samples per stage (:func:`stage_of`) and class."""
    counts: dict = {}
    for (_, sym, dso), stage in zip(samples, stage_of(samples, intervals)):
        counts.setdefault(stage, dict.fromkeys(CLASSES, 0))[classify(sym, dso)] += 1
    return counts


def top_symbols(samples, intervals: dict, n: int = 15) -> dict:
    """Per stage, its ``n`` native functions with the most samples: (share of the stage's
    samples, class, function)."""
    by: dict = {}
    for (_, sym, dso), stage in zip(samples, stage_of(samples, intervals)):
        key = (classify(sym, dso), sym)
        by.setdefault(stage, collections.Counter())[key] += 1
    return {stage: [[c / sum(cnt.values()), cls, sym] for (cls, sym), c in cnt.most_common(n)]
            for stage, cnt in by.items() if stage in STAGES}


def summarize(counts: dict, cpu_ms: dict, yardstick_ms: float) -> dict:
    """Per stage: its CPU (ms an epoch), the classes' shares of its samples, and the floors
    (``arithmetic``, and ``arithmetic + copies``) in ms and yardsticks; and the same for the
    whole epoch (synthesis plus estimation)."""
    out = {}
    for stage in (*STAGES, "epoch"):
        row = ({c: sum(counts.get(s, {}).get(c, 0) for s in STAGES) for c in CLASSES} if stage == "epoch"
               else counts.get(stage, dict.fromkeys(CLASSES, 0)))
        n = sum(row.values())
        ms = cpu_ms["synthesis"] + cpu_ms["estimation"] if stage == "epoch" else cpu_ms[stage]
        shares = {c: row[c] / n if n else None for c in CLASSES}
        floor = ms * shares["arithmetic"] if n else None
        floor_c = ms * (shares["arithmetic"] + shares["copies"]) if n else None
        out[stage] = {"cpu_ms": ms, "samples": n, "shares": shares,
                      "arithmetic_ms": floor, "arithmetic_and_copies_ms": floor_c,
                      "yardsticks": ms / yardstick_ms,
                      "arithmetic_yardsticks": None if floor is None else floor / yardstick_ms,
                      "arithmetic_and_copies_yardsticks": None if floor_c is None else floor_c / yardstick_ms}
    return out


def child(n: int, walk: int, out_path: str) -> int:
    """The walk, in the process ``perf`` samples: waits for a line on stdin after its warm-up."""
    from realtime import timed_stages, walking_emulator, yardstick

    _, emu, views, period = walking_emulator(n, warmup=3)
    intervals = {s: [] for s in STAGES}
    cpu = dict.fromkeys(STAGES, 0.0)
    timed_stages(emu, cpu, intervals)
    print("ready", flush=True)
    sys.stdin.readline()
    for k in range(3, 3 + walk):
        emu.epoch(k * period, views, False)
    yard = yardstick()
    Path(out_path).write_text(json.dumps({"intervals": intervals, "cpu_ms": {s: cpu[s] / walk * 1e3 for s in STAGES},
                                          "yardstick_ms": yard["s"] * 1e3,
                                          "yardstick_fresh_ms": yard["fresh_s"] * 1e3, "epochs": walk}))
    return 0


def measure(n: int, walk: int, frequency: int, perf: str) -> dict:
    """One anchor count: the child's walk under ``perf record``, its samples split."""
    with tempfile.TemporaryDirectory() as tmp:
        data, res = Path(tmp) / "perf.data", Path(tmp) / "child.json"
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        kid = subprocess.Popen([sys.executable, __file__, "--child", str(n), "--walk", str(walk), "--out", str(res)],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        if kid.stdout.readline().strip() != "ready":
            kid.kill()
            raise RuntimeError(f"the {n}-anchor walk did not start")
        rec = subprocess.Popen([perf, "record", "-k", "mono", "-F", str(frequency), "-o", str(data),
                                "-p", str(kid.pid)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        time.sleep(1.0)                                  # perf attaches before the walk starts
        if rec.poll() is not None:
            kid.kill()
            raise RuntimeError(f"perf record failed: {rec.stderr.read().strip()}")
        kid.stdin.write("go\n")
        kid.stdin.flush()
        if kid.wait() != 0:
            raise RuntimeError(f"the {n}-anchor walk failed (exit {kid.returncode})")
        rec.wait(timeout=60)
        script = subprocess.run([perf, "script", "-i", str(data), "-F", "time,ip,sym,dso"],
                                capture_output=True, text=True, check=True)
        info = json.loads(res.read_text())
    samples = parse_samples(script.stdout.splitlines())
    counts = split(samples, info["intervals"])
    return {"anchors": n, "epochs": info["epochs"], "yardstick_ms": info["yardstick_ms"],
            "yardstick_fresh_ms": info["yardstick_fresh_ms"],
            "samples": len(samples), "counts": counts, "top": top_symbols(samples, info["intervals"]),
            "stages": summarize(counts, info["cpu_ms"], info["yardstick_ms"])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--anchors", type=int, nargs="+", default=[4, 16])
    ap.add_argument("--walk", type=int, default=200, help="epochs sampled per anchor count")
    ap.add_argument("--frequency", type=int, default=1999, help="perf's samples a second")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        return child(args.child, args.walk, args.out)
    if args.walk < 1 or args.frequency < 1 or any(n < 3 for n in args.anchors):
        ap.error("--walk and --frequency must be at least 1, --anchors at least 3")
    perf = shutil.which("perf")
    if perf is None:
        print("native_split: needs Linux perf (Debian: apt-get install linux-perf)", file=sys.stderr)
        return 2
    runs = []
    for n in args.anchors:
        r = measure(n, args.walk, args.frequency, perf)
        runs.append(r)
        e = r["stages"]["epoch"]
        print(f"{n:3d} anchors: epoch {e['cpu_ms']:.1f} ms = {e['yardsticks']:.1f} yardsticks "
              f"({r['yardstick_ms']:.2f} ms); " + ", ".join(f"{c} {100 * e['shares'][c]:.0f} %" for c in CLASSES)
              + f"; floor {e['arithmetic_yardsticks']:.1f} yardsticks, with the copies "
              f"{e['arithmetic_and_copies_yardsticks']:.1f}")
        for s in STAGES:
            st = r["stages"][s]
            print(f"      {s:10s} {st['cpu_ms']:6.1f} ms: " + ", ".join(f"{c} {100 * st['shares'][c]:.0f} %"
                                                                       for c in CLASSES))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"bench": "native_split", "runs": runs, "frequency": args.frequency,
                                         "walk": args.walk, "classes": list(CLASSES)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
