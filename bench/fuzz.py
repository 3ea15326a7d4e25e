"""Fuzz every decoder and queryable parser of the site with hostile input (hypothesis).

    python bench/fuzz.py --json out/fuzz.json [--inputs 100000] [--seed 0]

The targets and their inputs are in ``bench/_fuzz_cases.py``: raw bytes, random
msgpack values, each valid message with one field replaced by anything, valid
payloads with a byte flipped or cut; the history query's parameters; key
expressions.  A crash is any exception other than the one the target documents.
Writes the inputs tried and the crashes (with an example each) per target.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hypothesis import HealthCheck, given, settings  # noqa: E402

from bench._fuzz_cases import TARGETS  # noqa: E402
from bench._progress import Bar  # noqa: E402


def fuzz(name: str, n: int, seed: int) -> dict:
    strategy, fn = TARGETS[name]
    tried, crashes = [0], []

    @settings(max_examples=n, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def run(x):
        tried[0] += 1
        try:
            fn(x)
        except Exception as exc:        # a crash: recorded, and the run goes on
            crashes.append({"input": repr(x)[:300], "error": f"{type(exc).__name__}: {exc}"[:300],
                            "where": traceback.format_exc().splitlines()[-3][:200]})

    import random
    random.seed(seed)
    t = time.perf_counter()
    run()
    return {"target": name, "inputs": tried[0], "crashes": len(crashes), "examples": crashes[:5],
            "seconds": round(time.perf_counter() - t, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/fuzz.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--inputs", type=int, default=100_000, help="inputs in all, shared among the targets")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    per = max(1, args.inputs // len(TARGETS))
    rows = []
    bar = Bar(len(TARGETS))
    for name in sorted(TARGETS):
        r = fuzz(name, per, args.seed)
        bar.step(name)
        print(f"{name:28s} {r['inputs']:7d} inputs, {r['crashes']} crashes ({r['seconds']} s)", flush=True)
        rows.append(r)
    total = {"inputs": sum(r["inputs"] for r in rows), "crashes": sum(r["crashes"] for r in rows)}
    print(f"total: {total['inputs']} inputs, {total['crashes']} crashes")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"seed": args.seed, **total, "targets": rows}, indent=1))
    return 1 if total["crashes"] else 0


if __name__ == "__main__":
    sys.exit(main())
