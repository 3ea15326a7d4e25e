"""Small helpers every node process shares: the scenario, logging, signals, wall clock (the edge)."""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from pathlib import Path

from common.edge.scenario import Scenario, default_scenario, load_scenario

__all__ = ["node_scenario", "setup_logging", "StopFlag", "gps_now_ns", "DefaultsHelp", "number_arg"]

#: GPS time runs ahead of UTC by the leap seconds since 1980 (18 s since 2017).
GPS_MINUS_UTC_S = 18


class DefaultsHelp(argparse.ArgumentDefaultsHelpFormatter):
    """Help that shows each option's default, except where there is none to show."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def number_arg(lo: float | None = None, hi: float | None = None, what: str = "value", integer: bool = False,
            open_lo: bool = False):
    """An argparse type: a finite number in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``), checked as
    strictly as the scenario file checks the same field."""
    def parse(text: str):
        try:
            v = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a{'n integer' if integer else ' number'}, "
                                             f"got {text!r}") from None
        if v != v or v in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"{what} must be finite")
        if lo is not None and (v <= lo if open_lo else v < lo) or hi is not None and v > hi:
            rng = f"in {'(' if open_lo else '['}{lo}, {hi}]" if hi is not None else f"{'>' if open_lo else '>='} {lo}"
            raise argparse.ArgumentTypeError(f"{what} must be {rng}, got {text}")
        return v
    return parse


def node_scenario(path: str | Path | None) -> Scenario:
    """The scenario a node runs: the file given (``--scenario``), or the embedded default.
    ``ScenarioError`` names the file, the field and the reason."""
    return load_scenario(path) if path else default_scenario()


def setup_logging(name: str, verbose: bool = False) -> logging.Logger:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")
    return logging.getLogger(name)


class StopFlag:
    """Set on SIGINT/SIGTERM (or by a command); nodes poll it."""

    def __init__(self):
        self.event = threading.Event()
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                signal.signal(s, lambda *_: self.event.set())
            except ValueError:           # not the main thread (tests)
                pass

    def set(self):
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float) -> bool:
        return self.event.wait(timeout)


def gps_now_ns() -> int:
    """Emulated GPS time (ns): the host's UTC clock plus the GPS-UTC offset."""
    return time.time_ns() + GPS_MINUS_UTC_S * 1_000_000_000
