"""The benchmarks' progress bar (stderr)."""

from __future__ import annotations

import sys
import time


class Bar:
    """``[#####     ]  42.0% label  12s eta 17s`` on one stderr line."""

    def __init__(self, total: int, width: int = 30):
        self.total, self.done, self.width, self.t0 = total, 0, width, time.perf_counter()

    def step(self, label: str, n: int = 1) -> None:
        self.done += n
        f = self.done / self.total
        el = time.perf_counter() - self.t0
        eta = el / f - el if f > 0 else 0
        sys.stderr.write(f"\r[{'#' * int(self.width * f):<{self.width}}] {100 * f:5.1f}% {label:<26} "
                         f"{el:6.0f}s eta {eta:4.0f}s")
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")
