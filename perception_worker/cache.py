"""Incremental world model: per (observation, classifier) results kept on disk.

An entry's key is ``<detector+config>/<robot>/<seq>/<payload digest>`` and an item name
(``detector(cup)``, ``geometry(cup,d1b1)``, ``color(cup,d1)``). The digest is a hash of
the stored observation's bytes, so when the robot's store changes (a frame re-recorded, a
new log under the same seq numbers) its entries simply stop matching: invalidation needs
no coordination with the store. The detector's identity and the pipeline configuration
are part of the key, so a new model or new thresholds never reuse stale results.

Nothing cached depends on the robot's pose: detections, geometry in the robot's base frame,
colours and masks. The map position of an object is computed from the frame's pose on every
build, so a pose revision of the frame (``shared/pose_revisions.py``: the robot's loop closure
moved it; the stored observation and so its digest are unchanged) reuses every entry and never
serves a stale position.

Storage is SQLite in WAL mode (several worker processes share one file); values are
msgpack. The cache survives a worker restart.
"""
from __future__ import annotations

import sqlite3
import threading
from pathlib import Path
from typing import Any, Protocol

import msgpack


class ResultCache(Protocol):
    def get(self, key: str, item: str) -> Any | None: ...
    def put(self, key: str, item: str, value: Any) -> None: ...


class NullCache:
    """No caching (every request recomputes)."""

    def get(self, key: str, item: str) -> Any | None:
        return None

    def put(self, key: str, item: str, value: Any) -> None:
        pass


class DiskCache:
    """SQLite-backed cache; safe to share between processes (each opens its own connection)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        with self._conn() as c:
            c.execute("CREATE TABLE IF NOT EXISTS results (key TEXT NOT NULL, item TEXT NOT NULL, "
                      "value BLOB NOT NULL, PRIMARY KEY (key, item))")

    def _conn(self) -> sqlite3.Connection:
        c = getattr(self._local, "conn", None)
        if c is None:
            c = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
            c.execute("PRAGMA journal_mode=WAL")
            c.execute("PRAGMA synchronous=NORMAL")
            self._local.conn = c
        return c

    def get(self, key: str, item: str) -> Any | None:
        row = self._conn().execute("SELECT value FROM results WHERE key=? AND item=?", (key, item)).fetchone()
        return None if row is None else msgpack.unpackb(row[0], raw=False)

    def put(self, key: str, item: str, value: Any) -> None:
        self._conn().execute("INSERT OR REPLACE INTO results (key, item, value) VALUES (?, ?, ?)",
                             (key, item, msgpack.packb(value, use_bin_type=True)))

    def __len__(self) -> int:
        return self._conn().execute("SELECT COUNT(*) FROM results").fetchone()[0]

    def clear(self) -> None:
        self._conn().execute("DELETE FROM results")
