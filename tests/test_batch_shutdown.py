"""Stopping: a SIGTERM during a long solve answers the request in flight with a JSON 503 and the
service exits promptly; the solver pool, closed, fails its calls at once and starts no process."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path

import httpx
import pytest
from armopt_server.pool import ProcessPool, ShuttingDown

from armopt.assets import scene_path
from tests.test_attack import _plan_body, _start
from tests.test_service import _children, _free_ports


def test_a_closed_pool_fails_the_call_in_flight_and_those_waiting_at_once_and_starts_nothing():
    async def main():
        pool = ProcessPool(1)
        try:
            await pool.broadcast(int)  # ready
            pids = pool.pids
            running = asyncio.ensure_future(pool.call(time.sleep, 60.0))
            waiting = asyncio.ensure_future(pool.call(time.sleep, 60.0))
            while pool.busy < 1 or pool.waiting < 1:
                await asyncio.sleep(0.01)
            t0 = time.monotonic()
            pool.close()
            for fut in (running, waiting):
                with pytest.raises(ShuttingDown, match="shutting down"):
                    await fut
            assert time.monotonic() - t0 < 3.0  # not the 60 s sleep
            with pytest.raises(ShuttingDown):
                await pool.call(int)
            assert pool.pids == pids and pool.replaced == 0  # nothing respawned
            assert not [pid for pid in pids if Path(f"/proc/{pid}").exists()]  # killed and reaped
        finally:
            pool.shutdown()

    asyncio.run(main())


def test_sigterm_during_a_long_solve_answers_503_json_and_exits_within_5_s(tmp_path):
    (port,) = _free_ports(1)
    base = f"http://127.0.0.1:{port}"
    proc = _start(tmp_path / "data", port)  # 2 solver processes
    children = _children(proc.pid)
    try:
        slow = _plan_body(n_waypoints=200, max_initializations=64, time_limit=120)
        slow["goal"]["joints"] = [0.7, -0.6, 0.0, 1.5, 0.0, -1.0, 0.0]
        slow["obstacles"] = json.loads(scene_path("table").read_text())["obstacles"]
        replies: list = []

        def post() -> None:
            try:
                replies.append(httpx.post(base + "/v1/plan", json=slow, timeout=60))
            except httpx.HTTPError as exc:
                replies.append(exc)

        # Ten requests on two solvers: however fast a solve is, several are still waiting for a
        # solver when the SIGTERM comes, and those must be answered 503 at once.
        threads = [threading.Thread(target=post) for _ in range(10)]
        for t in threads:
            t.start()
        deadline, state = time.monotonic() + 30, {}
        while time.monotonic() < deadline:
            state = httpx.get(base + "/v1/health").json()
            if state["busy"] == 2 and state["queued"] >= 6:
                break
            time.sleep(0.02)
        assert state["busy"] == 2 and state["queued"] >= 6, state
        t0 = time.monotonic()
        proc.terminate()
        code = proc.wait(timeout=30)
        took = time.monotonic() - t0
        for t in threads:
            t.join(30)
        assert code in (0, 128 + 15, -15)
        # uvicorn's graceful timeout is 5 s: waiting it out (and then cancelling the requests into a
        # plain-text 500) is what this replaces.
        assert took < 5.0, f"the service took {took:.1f} s to stop"
        assert len(replies) == 10
        refused = 0
        for r in replies:
            assert isinstance(r, httpx.Response), r
            assert r.headers["content-type"].startswith("application/json"), r.text
            if r.status_code == 200:  # a solve that finished before the SIGTERM reached the pool
                assert r.json()["success"], r.text
                continue
            assert r.status_code == 503, (r.status_code, r.text)
            assert "shutting down" in r.json()["detail"]
            refused += 1
        # At most the two in flight and two more could finish between the last look and the stop.
        assert refused >= state["queued"] - 2, (refused, state)
        deadline = time.monotonic() + 5
        while any(Path(f"/proc/{c}").exists() for c in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [c for c in children if Path(f"/proc/{c}").exists()], "solver processes left behind"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_closed_ray_pool_fails_its_calls_at_once_and_starts_no_actor():
    ray = pytest.importorskip("ray", reason="Ray is in the test extra: pip install -e '.[test]'")
    from armopt_server.ray_pool import RayPool

    if ray.is_initialized():
        ray.shutdown()

    async def main():
        pool = RayPool(1, "local")  # starts a local 1-CPU cluster, stopped by shutdown()
        try:
            assert await pool.call(abs, -3) == 3
            running = asyncio.ensure_future(pool.call(time.sleep, 60.0))
            waiting = asyncio.ensure_future(pool.call(time.sleep, 60.0))
            while pool.state()["busy"] < 1 or pool.waiting < 1:
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.5)  # the sleep has reached the actor
            t0 = time.monotonic()
            pool.close()
            for fut in (running, waiting):
                with pytest.raises(ShuttingDown, match="shutting down"):
                    await fut
            assert time.monotonic() - t0 < 3.0
            with pytest.raises(ShuttingDown):
                await pool.call(abs, -1)
            assert pool.replaced == 0
        finally:
            pool.shutdown()

    asyncio.run(main())
