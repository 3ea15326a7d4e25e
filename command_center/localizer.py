"""Victim localization in a child process of the command center.

The command center's main process only validates, stores and serves; the
victim fusion (:mod:`common.detection.fusion`: 0.2 ms per new link, a few hundredths of a
second per pass at a few thousand links; more if a site configures the
least-squares method) runs here, in its own interpreter at a lower CPU priority.  So it never
holds the main process's GIL while a fix is being stored, and on a loaded
machine the robot and the ingest path get the cores first.

Protocol over a :func:`multiprocessing.Pipe`: the parent sends ``"run"``; the
worker reads the detections stored since its last pass (by SQLite rowid, from
its own read-only connection; WAL lets it read while the parent writes), adds
them to its grid, localizes, and answers ``("victims", [dict, ...], seconds,
n_links, evidence)`` (``evidence``: the floor image of :meth:`ShadowGrid.evidence`
as a dict for the site map).  ``"stop"``, or the parent's end of the pipe closing (the parent
died, even by SIGKILL), ends the worker.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import sqlite3
import time

import numpy as np

from common.edge.codec import DecodeError, decode
from common.detection.fusion import LinkObservation, ShadowGrid
from common.edge.messages import Detection

__all__ = ["Localizer", "victim_dicts"]

log = logging.getLogger("cc.localizer")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def victim_dicts(grid: ShadowGrid) -> list[dict]:
    """The grid's victims as plain dicts (ENU only; the parent adds WGS84)."""
    return [{"id": v.id, "enu_m": [float(x) for x in v.enu_m], "sigma_m": float(v.sigma_m),
             "detections": int(v.detections), "first_seen": float(v.first_seen), "last_seen": float(v.last_seen)}
            for v in grid.victims()]


def _read_new(db: sqlite3.Connection, grid: ShadowGrid, last_rowid: int) -> int:
    rows = db.execute("SELECT rowid, payload FROM detections WHERE rowid > ? ORDER BY rowid",
                      (last_rowid,)).fetchall()
    for rowid, payload in rows:
        last_rowid = max(last_rowid, int(rowid))
        try:
            d = decode(payload, Detection)
        except DecodeError as exc:          # the parent validated it; a damaged file row is skipped
            log.warning("detection row %d unreadable: %s", rowid, exc.reason)
            continue
        grid.add(LinkObservation(np.asarray(d.anchor_enu_m), np.asarray(d.robot_enu_m),
                                 np.asarray(d.robot_cov_m2), d.t, d.confidence))
    return last_rowid


def _worker(conn, db_path: str, lo: tuple, hi: tuple, nice: int, walls=None) -> None:
    try:
        os.nice(nice)
    except OSError:
        pass
    db = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    grid = ShadowGrid(lo, hi, walls=walls)
    last = 0
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return                           # the parent is gone
        if msg != "run":
            return
        t0 = time.monotonic()
        last = _read_new(db, grid, last)
        out = victim_dicts(grid)
        img, cell = grid.evidence()
        ev = {"lo_m": [float(x) for x in grid.lo_m], "cell_m": float(cell), "shape": list(img.shape),
              "logodds": np.round(img, 2).ravel().tolist()}
        try:
            conn.send(("victims", out, time.monotonic() - t0, len(grid._rows), ev))
        except (BrokenPipeError, OSError):
            return


class Localizer:
    """Handle on the worker: :meth:`request` starts a pass, :meth:`poll` collects it."""

    def __init__(self, db_path: str, lo, hi, nice: int = 10, walls=None):
        ctx = multiprocessing.get_context("spawn")      # no fork of a process running Zenoh threads
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, str(db_path), tuple(lo), tuple(hi), nice, walls),
                                daemon=True, name="cc-localizer")
        # one BLAS/OpenMP thread in the worker (a spawned child takes the environment
        # at start), so that its duty cycle is what bounds its share of the machine
        saved = {k: os.environ.get(k) for k in _THREAD_VARS}
        os.environ.update({k: "1" for k in _THREAD_VARS})
        try:
            self.proc.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        self.busy = False
        self.last_duration_s = 0.0
        self.n_links = 0
        self.evidence: dict | None = None

    def request(self) -> bool:
        """Start a pass unless one is running; False if the worker is gone."""
        if self.busy:
            return True
        try:
            self._conn.send("run")
        except (BrokenPipeError, OSError):
            return False
        self.busy = True
        return True

    def poll(self, timeout: float = 0.0) -> list[dict] | None:
        """The victims of a finished pass, or None if none finished."""
        if not self.busy or not self._conn.poll(timeout):
            return None
        try:
            _, victims, dt, n, ev = self._conn.recv()
        except (EOFError, OSError):
            self.busy = False
            return None
        self.busy = False
        self.last_duration_s, self.n_links, self.evidence = float(dt), int(n), ev
        return victims

    def alive(self) -> bool:
        return self.proc.is_alive()

    def close(self) -> None:
        try:
            self._conn.send("stop")
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(1.0)
        self._conn.close()
