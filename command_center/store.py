"""The command center's embedded SQLite database (WAL mode).

Fixes and detections are stored as their wire payloads (msgpack) with the
fields needed to query them; ``(robot_id, epoch[, anchor_id])`` is unique, so a
message received twice (live and again from a robot's history) is stored once.
An epoch's fix and its detections are written in one transaction
(:meth:`Store.add_epoch`).  Robots' integrity warnings are kept too.  A database belongs to one run
(:mod:`common.edge.runs`): its id is kept in the ``meta`` table, and a database of
another run is refused.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS fixes (
    robot_id TEXT NOT NULL, epoch INTEGER NOT NULL, t REAL NOT NULL, payload BLOB NOT NULL,
    t_tx_ns INTEGER, stored_ns INTEGER, PRIMARY KEY (robot_id, epoch));
CREATE TABLE IF NOT EXISTS detections (
    robot_id TEXT NOT NULL, epoch INTEGER NOT NULL, anchor_id TEXT NOT NULL, t REAL NOT NULL,
    payload BLOB NOT NULL, PRIMARY KEY (robot_id, epoch, anchor_id));
CREATE TABLE IF NOT EXISTS anchors (
    anchor_id TEXT PRIMARY KEY, payload BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS warnings (
    robot_id TEXT NOT NULL, t REAL NOT NULL, anchor_id TEXT NOT NULL, kind TEXT NOT NULL,
    payload BLOB NOT NULL, PRIMARY KEY (robot_id, t, anchor_id, kind));
CREATE TABLE IF NOT EXISTS meta (k TEXT PRIMARY KEY, v TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS victims_snapshot (
    k INTEGER PRIMARY KEY CHECK (k = 0), computed_at REAL NOT NULL, n_links INTEGER NOT NULL,
    payload BLOB NOT NULL);
"""


class RunMismatch(ValueError):
    """The database holds another run's records."""


class Store:
    def __init__(self, path: str | Path, run_id: str | None = None, new_run_id: str | None = None):
        """Open (or make) the database of run ``run_id``; a database that holds another run is
        refused (:class:`RunMismatch`).  With no ``run_id``, the database's own run is used, or
        ``new_run_id`` for an empty one."""
        self.path = str(path)
        self.db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(SCHEMA)
        row = self.db.execute("SELECT v FROM meta WHERE k = 'run_id'").fetchone()
        have = None if row is None else str(row[0])
        if have is not None and run_id is not None and have != run_id:
            self.db.close()
            raise RunMismatch(f"database {self.path} holds run {have!r}, not {run_id!r}: give its own run id, "
                              f"or another database")
        self.run_id = have or run_id or new_run_id or "unnamed"
        if have is None:
            self.db.execute("INSERT OR REPLACE INTO meta VALUES ('run_id', ?)", (self.run_id,))

    def add_detection(self, robot_id: str, epoch: int, anchor_id: str, t: float, payload: bytes) -> bool:
        cur = self.db.execute("INSERT OR IGNORE INTO detections VALUES (?, ?, ?, ?, ?)",
                              (robot_id, epoch, anchor_id, t, payload))
        return cur.rowcount > 0

    def add_epoch(self, robot_id: str, epoch: int, fix: tuple | None, detections) -> tuple[bool, int]:
        """An epoch's fix ``(t, payload, t_tx_ns, stored_ns)`` (or None) and its detections
        ``[(anchor_id, t, payload)]`` in one transaction: ``(fix stored, detections stored)``,
        each only once."""
        with self.db:
            self.db.execute("BEGIN IMMEDIATE")
            got_fix = False
            if fix is not None:
                t, payload, t_tx_ns, stored_ns = fix
                got_fix = self.db.execute("INSERT OR IGNORE INTO fixes VALUES (?, ?, ?, ?, ?, ?)",
                                          (robot_id, epoch, t, payload, t_tx_ns, stored_ns)).rowcount > 0
            n = 0
            for anchor_id, t, payload in detections:
                n += self.db.execute("INSERT OR IGNORE INTO detections VALUES (?, ?, ?, ?, ?)",
                                     (robot_id, epoch, anchor_id, t, payload)).rowcount
        return got_fix, n

    def add_warning(self, robot_id: str, t: float, anchor_id: str, kind: str, payload: bytes) -> bool:
        cur = self.db.execute("INSERT OR IGNORE INTO warnings VALUES (?, ?, ?, ?, ?)",
                              (robot_id, t, anchor_id, kind, payload))
        return cur.rowcount > 0

    def warnings(self):
        return self.db.execute("SELECT payload FROM warnings ORDER BY t").fetchall()

    def put_anchor(self, anchor_id: str, payload: bytes) -> None:
        self.db.execute("INSERT OR REPLACE INTO anchors VALUES (?, ?)", (anchor_id, payload))

    def put_victims(self, payload: bytes, computed_at: float, n_links: int) -> None:
        """The latest localization result (a msgpack map), served at once after a restart."""
        self.db.execute("INSERT OR REPLACE INTO victims_snapshot VALUES (0, ?, ?, ?)",
                        (computed_at, n_links, payload))

    def victims(self) -> bytes | None:
        row = self.db.execute("SELECT payload FROM victims_snapshot WHERE k = 0").fetchone()
        return None if row is None else bytes(row[0])

    def fixes(self):
        return self.db.execute("SELECT payload FROM fixes ORDER BY epoch").fetchall()

    def fix_payloads_readonly(self) -> list[bytes]:
        """Every stored fix's payload, read on a connection of its own (read-only: the
        writer and its lock are not held while a long run is read, e.g. for an export)."""
        con = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
        try:
            return [bytes(p) for (p,) in con.execute("SELECT payload FROM fixes ORDER BY epoch")]
        finally:
            con.close()

    def anchors(self):
        return self.db.execute("SELECT payload FROM anchors ORDER BY anchor_id").fetchall()

    def has_fix(self, robot_id: str, epoch: int) -> bool:
        return self.db.execute("SELECT 1 FROM fixes WHERE robot_id = ? AND epoch = ?",
                               (robot_id, int(epoch))).fetchone() is not None

    def last_epoch(self, robot_id: str, before_ns: int | None = None) -> int:
        """The newest stored fix epoch of a robot (-1 if none), of fixes transmitted before
        ``before_ns`` when given (a record from the future cannot move the fetch-back's start)."""
        row = self.db.execute("SELECT MAX(epoch) FROM fixes WHERE robot_id = ? AND t_tx_ns <= ?",
                              (robot_id, (1 << 62) if before_ns is None else before_ns)).fetchone()
        return -1 if row[0] is None else int(row[0])

    def last_epochs(self, before_ns: int | None = None) -> dict[str, int]:
        """The newest stored fix epoch of every robot (as :meth:`last_epoch`)."""
        rows = self.db.execute("SELECT robot_id, MAX(epoch) FROM fixes WHERE t_tx_ns <= ? GROUP BY robot_id",
                               ((1 << 62) if before_ns is None else before_ns,)).fetchall()
        return {str(r): int(e) for r, e in rows}

    def counts(self) -> tuple[int, int]:
        f = self.db.execute("SELECT COUNT(*) FROM fixes").fetchone()[0]
        d = self.db.execute("SELECT COUNT(*) FROM detections").fetchone()[0]
        return int(f), int(d)

    def close(self) -> None:
        self.db.close()
