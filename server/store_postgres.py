"""Plans and registered robots in PostgreSQL (``armopt serve --store postgresql://...``), so that
several API instances behind a load balancer share one store: a plan posted to one is read from
any other, and a robot registered on one is known to all (its files are kept in the database and
written to each instance's data directory when it first needs them).

The same interface as :class:`armopt_server.store.PlanStore`, plus the robot methods
:class:`armopt_server.registry.RobotRegistry` uses. Needs ``pip install 'armopt[postgres]'`` (psycopg 3).
"""

from __future__ import annotations

import builtins
import re
import threading
import time

import orjson

from armopt.errors import ArmoptError, InvalidInputError

_SCHEMA = """
CREATE TABLE IF NOT EXISTS plans (
    id TEXT PRIMARY KEY,
    created DOUBLE PRECISION NOT NULL,
    robot TEXT NOT NULL,
    success BOOLEAN NOT NULL,
    status TEXT NOT NULL,
    duration DOUBLE PRECISION,
    plan_time DOUBLE PRECISION,
    request TEXT NOT NULL,
    result TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS plans_created ON plans (created);
CREATE TABLE IF NOT EXISTS robots (
    id TEXT PRIMARY KEY,
    created DOUBLE PRECISION NOT NULL,
    meta TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS robot_files (
    robot TEXT NOT NULL REFERENCES robots (id) ON DELETE CASCADE,
    path TEXT NOT NULL,
    data BYTEA NOT NULL,
    PRIMARY KEY (robot, path)
);
"""
#: Key of the advisory lock under which instances create the schema (two at once would collide).
_SCHEMA_LOCK = 0x61726D6F


class StoreUnavailable(ArmoptError):
    """The PostgreSQL server cannot be reached, or refused the connection."""


def redact(url: str) -> str:
    """``url`` without its password (for messages and logs)."""
    return re.sub(r"(://[^:/@]*):[^@/]*@", r"\1:***@", url)


class PostgresStore:
    """A plan table and a robot table in the PostgreSQL database at ``url``; safe to share between threads.

    Args:
        url: a libpq connection URI, e.g. ``postgresql://armopt:secret@db:5432/armopt``.

    Raises:
        InvalidInputError: psycopg is not installed; StoreUnavailable: the server cannot be reached.
    """

    #: Other instances read this store: a plan is stored before its reply is sent (so it can be
    #: read from any instance once the client has the reply).
    shared = True
    #: Robots are shared through this store (the registry keeps their files here too).
    shares_robots = True

    def __init__(self, url: str):
        try:
            import psycopg
        except ImportError:
            raise InvalidInputError("a postgresql:// store needs psycopg: pip install 'armopt[postgres]'") from None
        self._psycopg = psycopg
        self.url = url
        self._lock = threading.Lock()
        self._db = self._connect()
        with self._lock, self._db.transaction():
            self._db.execute("SELECT pg_advisory_xact_lock(%s)", (_SCHEMA_LOCK,))
            self._db.execute(_SCHEMA)

    def _connect(self):
        try:
            return self._psycopg.connect(self.url, autocommit=True, connect_timeout=10)
        except self._psycopg.Error as exc:
            raise StoreUnavailable(f"cannot connect to PostgreSQL at {redact(self.url)}: {str(exc).strip()}") from None

    def _run(self, fn):
        """``fn(connection)`` under the lock; once more on a fresh connection if the server dropped it."""
        with self._lock:
            try:
                return fn(self._db)
            except self._psycopg.OperationalError:
                if not self._db.closed:
                    raise
                self._db = self._connect()
                return fn(self._db)

    # ------------------------------------------------------------------ plans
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
        """Store a plan; the arguments are those of :meth:`armopt_server.store.PlanStore.put`."""
        created = time.time() if created is None else created
        parsed = result if isinstance(result, dict) else orjson.loads(result)
        if isinstance(result, dict):
            success, status = result["success"], result["status"]
        if success is None or status is None:
            raise ValueError("put() with a JSON result needs success= and status=")
        req = request if isinstance(request, str) else orjson.dumps(request).decode()
        res = result if isinstance(result, str) else orjson.dumps(result, option=orjson.OPT_SERIALIZE_NUMPY).decode()
        plan_time = (parsed.get("diagnostics") or {}).get("times", {}).get("total")
        self._run(
            lambda db: db.execute(
                "INSERT INTO plans (id, created, robot, success, status, duration, plan_time, request, result) "
                "VALUES (%s, %s, %s, %s, %s, %s, %s, %s, %s)",
                (plan_id, created, robot, bool(success), status, parsed.get("duration"), plan_time, req, res),
            )
        )
        return created

    def get(self, plan_id: str) -> dict | None:
        row = self._run(lambda db: db.execute("SELECT id, created, robot, request, result FROM plans WHERE id = %s", (plan_id,)).fetchone())
        if row is None:
            return None
        return {"id": row[0], "created": row[1], "robot": row[2], "request": orjson.loads(row[3]), **orjson.loads(row[4])}

    def list(self, limit: int, offset: int) -> tuple[list[dict], int]:
        def query(db):
            total = db.execute("SELECT COUNT(*) FROM plans").fetchone()[0]
            rows = db.execute(
                "SELECT id, created, robot, success, status, duration, plan_time FROM plans ORDER BY created DESC, id LIMIT %s OFFSET %s",
                (limit, offset),
            ).fetchall()
            return rows, total

        rows, total = self._run(query)
        items = [
            {"id": r[0], "created": r[1], "robot": r[2], "success": bool(r[3]), "status": r[4], "duration": r[5], "plan_time": r[6]}
            for r in rows
        ]
        return items, total

    def latest_id(self) -> str | None:
        row = self._run(lambda db: db.execute("SELECT id FROM plans ORDER BY created DESC, id LIMIT 1").fetchone())
        return row[0] if row else None

    # ------------------------------------------------------------------ robots
    def put_robot(self, robot_id: str, meta: dict, files: dict[str, bytes]) -> bool:
        """Keep a registered robot: ``meta`` (its spec, paths relative to its folder) and its files
        (relative path -> bytes). False if a robot with this id is stored already (nothing changes)."""

        def insert(db) -> bool:
            with db.transaction():
                row = db.execute(
                    "INSERT INTO robots (id, created, meta) VALUES (%s, %s, %s) ON CONFLICT (id) DO NOTHING RETURNING id",
                    (robot_id, time.time(), orjson.dumps(meta).decode()),
                ).fetchone()
                if row is None:
                    return False
                with db.cursor() as cur:
                    cur.executemany(
                        "INSERT INTO robot_files (robot, path, data) VALUES (%s, %s, %s)", [(robot_id, p, d) for p, d in files.items()]
                    )
            return True

        return self._run(insert)

    def get_robot(self, robot_id: str) -> tuple[dict, dict[str, bytes]] | None:
        """A stored robot's ``(meta, files)``, or None."""

        def query(db):
            row = db.execute("SELECT meta FROM robots WHERE id = %s", (robot_id,)).fetchone()
            if row is None:
                return None
            files = db.execute("SELECT path, data FROM robot_files WHERE robot = %s", (robot_id,)).fetchall()
            return orjson.loads(row[0]), {p: bytes(d) for p, d in files}

        return self._run(query)

    def robot_ids(self) -> builtins.list[str]:  # builtins: this class defines list()
        return [r[0] for r in self._run(lambda db: db.execute("SELECT id FROM robots ORDER BY created, id").fetchall())]

    def close(self) -> None:
        with self._lock:
            self._db.close()
