"""The robot's own record of what it published, on disk (SQLite, WAL).

Every epoch's records (its detections, then its fix) are written in one
transaction before they are published, so a record the robot published
survives the robot's own SIGKILL and restart: the history queryable
(``uwb/<site>/robot/<id>/history?since=E&limit=N``) answers from here, and a
command center that was away fetches what it missed, in pages.

Retention: ``retention_s`` of epochs (default 15 minutes; at 10 Hz with 16
anchors an epoch is one fix and up to 16 detections, about 6 kB, so about 55 MB).
It is also the soak benchmark's reference: what the robot produced, record by record.
"""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

__all__ = ["Journal"]

SCHEMA = """
CREATE TABLE IF NOT EXISTS records (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, epoch INTEGER NOT NULL, kind TEXT NOT NULL, payload BLOB NOT NULL);
CREATE INDEX IF NOT EXISTS records_epoch ON records (epoch);
"""


class Journal:
    def __init__(self, path: str | Path, retention_epochs: int = 9000):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.retention = int(retention_epochs)
        self.lock = threading.Lock()
        self.db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(SCHEMA)
        self._since_prune = 0

    def add_epoch(self, epoch: int, records: list[tuple[str, bytes]]) -> None:
        """One epoch's records, in publication order, in one transaction."""
        with self.lock, self.db:
            self.db.execute("BEGIN IMMEDIATE")
            self.db.executemany("INSERT INTO records (epoch, kind, payload) VALUES (?, ?, ?)",
                                [(int(epoch), k, p) for k, p in records])
            self._since_prune += 1
            if self._since_prune >= 100:
                self._since_prune = 0
                self.db.execute("DELETE FROM records WHERE epoch < ?", (int(epoch) - self.retention,))

    def since(self, epoch: int, limit: int = 2000) -> tuple[list[tuple[int, str, bytes]], bool]:
        """Records of the epochs after ``epoch``, whole epochs of at most about ``limit``
        records, oldest first; and whether more follow."""
        with self.lock:
            rows = self.db.execute("SELECT epoch, kind, payload FROM records WHERE epoch > ? ORDER BY seq LIMIT ?",
                                   (int(epoch), int(limit) + 1)).fetchall()
        more = len(rows) > limit
        if more:
            last = rows[limit][0]                   # the epoch cut in two goes to the next page
            rows = [r for r in rows[:limit] if r[0] != last] or rows[:limit]
        return [(int(e), str(k), bytes(p)) for e, k, p in rows], more

    def last_epoch(self) -> int:
        with self.lock:
            row = self.db.execute("SELECT MAX(epoch) FROM records").fetchone()
        return -1 if row[0] is None else int(row[0])

    def all(self) -> list[tuple[int, str, bytes]]:
        with self.lock:
            return [(int(e), str(k), bytes(p)) for e, k, p in
                    self.db.execute("SELECT epoch, kind, payload FROM records ORDER BY seq")]

    def close(self) -> None:
        with self.lock:
            self.db.close()
