"""The benchmarks' one progress bar (stderr), with the time left.

On a terminal it redraws one line in place, at most four times a second; into a
file or a pipe (CI, a log) it writes a plain line at most every 10 s, and at the end.
"""

from __future__ import annotations

import sys
import time


class Bar:
    """``[#####     ]  42.0% label  12s eta 17s``."""

    def __init__(self, total: int, width: int = 30, stream=None):
        self.total, self.done, self.width, self.t0 = max(int(total), 1), 0, width, time.perf_counter()
        self.out = stream or sys.stderr
        self.tty = bool(getattr(self.out, "isatty", lambda: False)())
        self._last = -1e9
        self._ended = False

    def _text(self, label: str) -> str:
        f = min(self.done / self.total, 1.0)
        el = time.perf_counter() - self.t0
        eta = el / f - el if f > 0 else float("nan")
        left = f"{max(eta, 0.0):4.0f}s" if eta == eta else "   ?"
        return (f"[{'#' * int(self.width * f):<{self.width}}] {100 * f:5.1f}% {label:<26} "
                f"{el:6.0f}s eta {left}")

    def step(self, label: str = "", n: int = 1) -> None:
        if self._ended:
            return
        self.done += n
        now = time.perf_counter()
        final = self.done >= self.total
        if now - self._last < (0.25 if self.tty else 10.0) and not final:
            return
        self._last = now
        self.out.write(("\r" if self.tty else "") + self._text(label) + ("\n" if final or not self.tty else ""))
        self.out.flush()
        self._ended = final

    def close(self) -> None:
        if self.tty and not self._ended:
            self.out.write("\n")
            self.out.flush()
