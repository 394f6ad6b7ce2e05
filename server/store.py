"""Plans in SQLite (WAL mode): a stored plan can be fetched and replayed after a restart."""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path

import orjson

_SCHEMA = """
CREATE TABLE IF NOT EXISTS plans (
    id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    robot TEXT NOT NULL,
    success INTEGER NOT NULL,
    status TEXT NOT NULL,
    request TEXT NOT NULL,
    result TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS plans_created ON plans (created);
"""


class PlanStore:
    """A plan table in ``<data_dir>/armopt.sqlite3``; safe to share between threads."""

    def __init__(self, data_dir: Path):
        data_dir.mkdir(parents=True, exist_ok=True)
        self.path = data_dir / "armopt.sqlite3"
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)
        self._lock = threading.Lock()

    def put(
        self,
        plan_id: str,
        robot: str,
        request: dict | str,
        result: dict | str,
        *,
        success: bool | None = None,
        status: str | None = None,
        created: float | None = None,
    ) -> float:
        """Store a plan (``created``: its Unix time, default now). ``request`` and ``result`` are dicts
        or their JSON text; with text, pass ``success`` and ``status`` too (they are columns, for
        listing without parsing)."""
        created = time.time() if created is None else created
        if isinstance(result, dict):
            success, status = result["success"], result["status"]
        if success is None or status is None:
            raise ValueError("put() with a JSON result needs success= and status=")
        req = request if isinstance(request, str) else json.dumps(request, allow_nan=False)
        res = result if isinstance(result, str) else json.dumps(result, allow_nan=False)
        with self._lock:
            self._db.execute(
                "INSERT INTO plans (id, created, robot, success, status, request, result) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (plan_id, created, robot, int(success), status, req, res),
            )
        return created

    def get(self, plan_id: str) -> dict | None:
        with self._lock:
            row = self._db.execute("SELECT id, created, robot, request, result FROM plans WHERE id = ?", (plan_id,)).fetchone()
        if row is None:
            return None
        return {"id": row[0], "created": row[1], "robot": row[2], "request": orjson.loads(row[3]), **orjson.loads(row[4])}

    def list(self, limit: int, offset: int) -> tuple[list[dict], int]:
        with self._lock:
            total = self._db.execute("SELECT COUNT(*) FROM plans").fetchone()[0]
            rows = self._db.execute(
                "SELECT id, created, robot, success, status, json_extract(result, '$.duration'), json_extract(result, '$.diagnostics.times.total') "
                "FROM plans ORDER BY created DESC LIMIT ? OFFSET ?",
                (limit, offset),
            ).fetchall()
        items = [
            {"id": r[0], "created": r[1], "robot": r[2], "success": bool(r[3]), "status": r[4], "duration": r[5], "plan_time": r[6]}
            for r in rows
        ]
        return items, total

    def latest_id(self) -> str | None:
        with self._lock:
            row = self._db.execute("SELECT id FROM plans ORDER BY created DESC LIMIT 1").fetchone()
        return row[0] if row else None

    def close(self) -> None:
        with self._lock:
            self._db.close()


def open_store(data_dir: Path, url: str | None = None):
    """The plan store: SQLite under ``data_dir`` (``url`` None, the default), or PostgreSQL at a
    ``postgresql://`` URL (:class:`armopt_server.store_postgres.PostgresStore`), shared by every
    instance given the same URL.

    Raises:
        InvalidInputError: a URL of another kind.
    """
    if url is None:
        return PlanStore(Path(data_dir))
    if url.startswith(("postgresql://", "postgres://")):
        from armopt_server.store_postgres import PostgresStore

        return PostgresStore(url)
    from armopt.errors import InvalidInputError

    raise InvalidInputError(f"--store must be a postgresql://user:password@host:port/database URL; got {url.split('://')[0]}://...")
