"""The PostgreSQL store: a real server (initdb + pg_ctl on a temporary directory), the store on its
own, and two real ``armopt serve`` instances sharing it."""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest

import armopt
from armopt.client import Client
from tests.conftest import DEV_PROBLEMS, PANDA_DIR, need_bench
from tests.postgres_server import postgres_server, unavailable_reason
from tests.test_service import running_server

psycopg = pytest.importorskip("psycopg", reason="psycopg is in the test extra: pip install -e '.[test]'")


@pytest.fixture(scope="module")
def pg_url():
    reason = unavailable_reason()
    if reason:  # CI installs the server (.ci/run): there a missing one is a failure, not a skip
        (pytest.fail if os.environ.get("CI") else pytest.skip)(f"cannot start a PostgreSQL server here: {reason}")
    with postgres_server() as url:
        yield url


def _fresh_db(url: str, name: str) -> str:
    with psycopg.connect(url, autocommit=True) as db:
        db.execute(f"DROP DATABASE IF EXISTS {name}")
        db.execute(f"CREATE DATABASE {name}")
    return url.rsplit("/", 1)[0] + f"/{name}"


def test_plans_and_robots_round_trip_and_two_stores_see_each_other(pg_url, tmp_path):
    from armopt_server.store import open_store
    from armopt_server.store_postgres import PostgresStore

    url = _fresh_db(pg_url, "roundtrip")
    a, b = open_store(tmp_path, url), PostgresStore(url)  # two instances, one database (the schema made once)
    assert isinstance(a, PostgresStore)
    result = {
        "success": True,
        "status": "success",
        "duration": 1.5,
        "waypoints": [[0.1, 1e-300], [2.0, -3.25]],
        "diagnostics": {"times": {"total": 0.04}},
    }
    a.put("p1", "iiwa14", {"start": [0.0]}, result, created=100.0)
    text = json.dumps({**result, "success": False, "status": "collision", "duration": 0.0})
    b.put("p2", "ur5e", json.dumps({"start": [1.0]}), text, success=False, status="collision", created=200.0)
    got = b.get("p1")
    assert got["waypoints"] == result["waypoints"] and got["request"] == {"start": [0.0]} and got["robot"] == "iiwa14"
    assert a.get("p2")["status"] == "collision" and a.get("nope") is None
    items, total = a.list(10, 0)
    assert total == 2 and [i["id"] for i in items] == ["p2", "p1"]
    assert items[1] == {
        "id": "p1",
        "created": 100.0,
        "robot": "iiwa14",
        "success": True,
        "status": "success",
        "duration": 1.5,
        "plan_time": 0.04,
    }
    assert b.latest_id() == "p2"
    with pytest.raises(psycopg.errors.UniqueViolation):
        a.put("p1", "iiwa14", {}, result)
    files = {"robot.urdf": b"<robot/>", "meshes/a.stl": bytes(range(256))}
    assert a.put_robot("r1", {"urdf": "robot.urdf", "srdf": None}, files)
    assert not b.put_robot("r1", {"urdf": "other.urdf"}, {})  # the first registration stays
    meta, back = b.get_robot("r1")
    assert meta["urdf"] == "robot.urdf" and back == files and b.robot_ids() == ["r1"] and b.get_robot("r2") is None
    a.close()
    b.close()


def test_a_store_that_cannot_be_reached_says_so(tmp_path):
    from armopt_server.store import open_store
    from armopt_server.store_postgres import StoreUnavailable

    from tests.test_service import _free_ports

    (port,) = _free_ports(1)
    with pytest.raises(StoreUnavailable, match=r"cannot connect to PostgreSQL at postgresql://u:\*\*\*@127.0.0.1"):
        open_store(tmp_path, f"postgresql://u:secret@127.0.0.1:{port}/x")
    with pytest.raises(armopt.InvalidInputError, match="postgresql://"):
        open_store(tmp_path, "mysql://db/x")


def test_two_services_share_one_store(pg_url, tmp_path):
    """A robot registered on one instance and a plan posted to it are read from the other; 40
    concurrent plans spread over both are all stored, each readable from either (100 in
    benchmarks/batch.py)."""
    need_bench()
    url = _fresh_db(pg_url, "shared")
    problem = json.loads((DEV_PROBLEMS / "box/0004.json").read_text())
    extra = ("--store", url)
    with running_server(tmp_path / "a", extra=extra) as (a, _), running_server(tmp_path / "b", extra=extra) as (b, _):
        with Client(a) as ca, Client(b) as cb:
            ca.register_robot("panda_mbm", PANDA_DIR / "panda.urdf", PANDA_DIR / "panda.srdf", PANDA_DIR)
            assert "panda_mbm" in [r["id"] for r in cb.robots()]
            first = cb.plan_problem(problem, "panda_mbm")  # B fetches the robot's files from the store
            assert first.success, first.message
            again = ca.get_plan(first.id)
            np.testing.assert_array_equal(again.waypoints, first.waypoints)

        def post(i: int) -> str:
            r = httpx.post((a, b)[i % 2] + "/v1/plan", json={**problem, "robot": "panda_mbm"}, timeout=120)
            assert r.status_code == 200, r.text
            return r.json()["id"]

        with ThreadPoolExecutor(16) as pool:
            ids = list(pool.map(post, range(40)))
        assert len(set(ids)) == 40
        for base in (a, b):
            listed = httpx.get(base + "/v1/plans", params={"limit": 500}).json()
            assert listed["total"] == 41
            assert set(ids) <= {item["id"] for item in listed["items"]}
        for i, pid in enumerate(ids[:10]):
            r = httpx.get((b, a)[i % 2] + f"/v1/plans/{pid}")  # each read from the instance it was not posted to
            assert r.status_code == 200 and r.json()["waypoints"] == first.waypoints.tolist()
