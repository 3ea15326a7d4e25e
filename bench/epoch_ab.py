"""An epoch's cost on two trees of the project, interleaved in one run: the A/B of a change.

    python bench/epoch_ab.py --base REV [--head DIR] [--rounds 6] [--walk 150] --json out/ab.json

``--base`` is a commit (checked out with ``git worktree`` into a temporary folder, removed
afterwards) or a folder holding a tree; ``--head`` is this tree by default.  Each round runs
one child process per tree, the order alternating, so the machine's drift falls on both.
A child measures, with the project it runs in (its ``common``, its ``bench/_siterun.py``,
``victims.py`` and ``sites.py``):

- the default room with 4 and 16 anchors: the CPU time of synthesis (the emulator's front
  end) and of estimation (the receiver), medians over 12 epochs after 3 of acquisition,
  and the Python-level calls of one epoch of each (a count the load does not move);
- the 16-anchor robot walking its path (``--walk`` epochs after 3 of acquisition, each as the
  robot runs it, :meth:`RobotEmulator.epoch`): the mean CPU time of an epoch, the figure
  ``bench/realtime.py`` checks its targets on;
- generated sites 1 and 10: the median CPU time of epochs 5-19 of robot 1;
- the yardstick of ``bench/realtime.py`` (one 156 000-sample ``numpy.fft.rfft``).

Printed and written: per figure the median over the rounds on each tree and the median of
the per-round ratios head / base, and the least of each tree's rounds and their ratio (the
steadier figure when the machine's speed swings within a round).  Nothing is timed in the
parent.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from realtime import counted_calls  # noqa: E402  (bench/ is the script's folder)

CHILD = r'''
import json, sys, time
sys.path.insert(0, "bench")
import numpy as np
from _siterun import scenario_text
from victims import anchor_views
from sites import anchor_views as site_views
from common.edge.detector_file import default_detector, load_detector
from common.edge.scenario import parse_scenario
from common.edge.site_generator import generate_site

# COUNTER


out = {}
for n in (4, 16):
    sc = parse_scenario(scenario_text(n), f"<{n} anchors>")
    emu = sc.emulator(sc.robots[0], np.random.default_rng(7), default_detector())
    views = anchor_views(sc)
    period = 1.0 / sc.timing.rate_hz
    for k in range(3):
        emu.epoch(k * period, views, False)
    synth, est = [], []
    for k in range(3, 15):
        t = k * period
        b = emu.bias_estimate(t)
        t0 = time.process_time()
        frames = emu._capture(t, views, False, b)
        t1 = time.process_time()
        emu._estimate(frames, views, False, b, t)
        synth.append(t1 - t0)
        est.append(time.process_time() - t1)
    t = 15 * period
    b = emu.bias_estimate(t)
    frames, calls_s = counted_calls(lambda: emu._capture(t, views, False, b))
    _, calls_e = counted_calls(lambda: emu._estimate(frames, views, False, b, t))
    out[f"synthesis_{n}_ms"] = 1e3 * float(np.median(synth))
    out[f"estimation_{n}_ms"] = 1e3 * float(np.median(est))
    out[f"calls_{n}"] = calls_s + calls_e
# the 16-anchor robot walking its path, each epoch as it runs it (clock tracking, prior,
# recovery searches: the path's costly stretches included), as bench/realtime.py times it;
# the walk's length is the child's argument
WALK = int(sys.argv[1])
sc = parse_scenario(scenario_text(16), "<16 anchors>")
emu = sc.emulator(sc.robots[0], np.random.default_rng(7), default_detector())
views = anchor_views(sc)
ts = []
for k in range(3 + WALK):
    t0 = time.process_time()
    emu.epoch(k / sc.timing.rate_hz, views, False)
    ts.append(time.process_time() - t0)
out["walk_16_mean_ms"] = 1e3 * float(np.mean(ts[3:]))
for seed in (1, 10):
    sc = generate_site(seed).scenario
    emu = sc.emulator(sc.robots[0], np.random.default_rng([seed, 0]), load_detector(None), plan=sc.scene.plan())
    views = site_views(sc, np.random.default_rng([seed, 99]))
    ts = []
    for e in range(20):
        t0 = time.process_time()
        emu.epoch(e / sc.timing.rate_hz, views, sc.timing.mode == "simultaneous")
        ts.append(time.process_time() - t0)
    out[f"generated_{seed}_ms"] = 1e3 * float(np.median(ts[5:]))
x = np.random.default_rng(0).normal(size=156000)
t_end = time.perf_counter() + 1.0
while time.perf_counter() < t_end:
    np.fft.rfft(x)
ys = []
for _ in range(51):
    t0 = time.perf_counter()
    np.fft.rfft(x)
    ys.append(time.perf_counter() - t0)
out["yardstick_ms"] = 1e3 * float(np.median(ys))
print(json.dumps(out))
'''


def measure(tree: Path, walk: int) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    # the call counter of this tree's bench/realtime.py, whatever the other tree's has
    code = CHILD.replace("# COUNTER", inspect.getsource(counted_calls))
    p = subprocess.run([sys.executable, "-c", code, str(int(walk))], cwd=tree, capture_output=True, text=True,
                       env=env)
    if p.returncode:
        raise RuntimeError(f"the child in {tree} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def summarize(runs: dict) -> dict:
    """Per figure: the medians over the rounds on each tree and the median of the per-round
    ratios head / base; and the least of each tree's rounds and their ratio (the least
    disturbed round: on a machine whose speed swings within a round, the steadier figure)."""
    out = {}
    for key in runs["head"][0]:
        if key not in runs["base"][0]:
            continue
        base, head = [r[key] for r in runs["base"]], [r[key] for r in runs["head"]]
        out[key] = {"base": statistics.median(base), "head": statistics.median(head),
                    "ratio": statistics.median(h / b for b, h in zip(base, head)),
                    "min_base": min(base), "min_head": min(head), "min_ratio": min(head) / min(base)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="a commit, or a folder holding a tree of the project")
    ap.add_argument("--head", type=Path, default=ROOT, help="the tree to compare (default: this one)")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--walk", type=int, default=150, help="epochs of the 16-anchor robot's walk timed (default 150)")
    ap.add_argument("--json", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.walk < 1:
        ap.error("--rounds and --walk must be >= 1")
    with tempfile.TemporaryDirectory() as td:
        base = Path(args.base)
        worktree = None
        if not base.is_dir():
            worktree = Path(td) / "base"
            r = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(worktree), args.base],
                               capture_output=True, text=True)
            if r.returncode:
                ap.error(f"--base {args.base}: neither a folder nor a commit git can check out ({r.stderr.strip()})")
            base = worktree
        try:
            runs = {"base": [], "head": []}
            for k in range(args.rounds):
                order = (("base", base), ("head", args.head)) if k % 2 == 0 else (("head", args.head), ("base", base))
                for tag, tree in order:
                    runs[tag].append(measure(tree, args.walk))
                print(f"round {k + 1} of {args.rounds} done", file=sys.stderr)
        finally:
            if worktree is not None:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)],
                               capture_output=True)
    summary = summarize(runs)
    print(f"{'':22} {'base':>9} {'head':>9} {'ratio':>7} {'min base':>9} {'min head':>9} {'ratio':>7}")
    for key, v in summary.items():
        print(f"{key:22} {v['base']:9.2f} {v['head']:9.2f} {v['ratio']:7.3f} {v['min_base']:9.2f} "
              f"{v['min_head']:9.2f} {v['min_ratio']:7.3f}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"base": str(args.base), "head": str(args.head), "rounds": args.rounds,
                                     "summary": summary, "runs": runs}, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
