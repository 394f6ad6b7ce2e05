"""The service's solver pool: results, exceptions, time limits and dead processes, with real
spawned processes (stdlib functions as the work, so nothing depends on this test module)."""

import asyncio
import math
import os
import time

import pytest
from armopt_server.pool import CallFailed, ProcessPool, SolveTimeout, WorkerDied


def _run(coro_fn):
    async def main():
        pool = ProcessPool(2)
        try:
            return await coro_fn(pool)
        finally:
            pool.shutdown()

    return asyncio.run(main())


def test_results_exceptions_and_every_process_used():
    async def body(pool):
        pids = await pool.broadcast(os.getpid)
        assert sorted(pids) == sorted(pool.pids) and os.getpid() not in pids
        assert await pool.call(math.hypot, 3.0, 4.0) == 5.0
        with pytest.raises(ValueError, match="math domain error"):
            await pool.call(math.sqrt, -1.0)
        assert await pool.call(math.hypot, 6.0, 8.0) == 10.0  # the raising process still serves

    _run(body)


def test_a_call_over_its_time_limit_is_abandoned_and_its_process_replaced():
    async def body(pool):
        before = set(pool.pids)
        t0 = time.monotonic()
        with pytest.raises(SolveTimeout):
            await pool.call(time.sleep, 30.0, timeout=0.5)
        assert time.monotonic() - t0 < 20.0  # did not wait for the sleep
        after = set(pool.pids)
        assert len(after) == 2 and len(after - before) == 1  # one fresh process, the other kept
        assert sorted(await pool.broadcast(os.getpid)) == sorted(after)

    _run(body)


def test_solver_processes_and_their_replacements_run_one_blas_thread(monkeypatch):
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(var, raising=False)

    async def body(pool):
        assert await pool.broadcast(os.getenv, "OPENBLAS_NUM_THREADS") == ["1", "1"]
        with pytest.raises(WorkerDied):
            await pool.call(os._exit, 3)
        assert await pool.broadcast(os.getenv, "OPENBLAS_NUM_THREADS") == ["1", "1"]  # the replacement too
        assert os.environ.get("OPENBLAS_NUM_THREADS") is None  # the service's own process is left as it was

    _run(body)


def test_a_process_that_dies_is_replaced():
    async def body(pool):
        with pytest.raises(WorkerDied):
            await pool.call(os._exit, 3)
        os.kill(pool.pids[0], 9)  # killed from outside while idle
        await asyncio.sleep(0.5)
        pids = await pool.broadcast(os.getpid)
        assert len(set(pids)) == 2 and set(pids) == set(pool.pids)

    _run(body)


def test_an_unpicklable_call_or_reply_costs_no_process():
    """Nesting too deep to pickle (a 600-deep request once wedged the service): CallFailed, and
    the same processes serve on."""

    def deep(n):
        v = []
        for _ in range(n):
            v = [v]
        return v

    async def body(pool):
        before = sorted(pool.pids)
        for _ in range(4):  # more than the pool's processes
            with pytest.raises(CallFailed, match="could not be passed"):
                await pool.call(len, deep(5_000))  # past pickle's recursion limit
        with pytest.raises(CallFailed, match="reply could not be sent"):
            await pool.call(eval, "[" * 50 + "lambda: 0" + "]" * 50)  # a lambda does not pickle
        assert await pool.call(math.hypot, 3.0, 4.0) == 5.0
        assert sorted(await pool.broadcast(os.getpid)) == before == sorted(pool.pids)
        assert pool.state() == {"workers": 2, "alive": 2, "busy": 0, "queued": 0, "replaced": 0}

    _run(body)


def test_a_process_killed_while_idle_is_replaced_at_once():
    async def body(pool):
        os.kill(pool.pids[0], 9)
        deadline = time.monotonic() + 30
        while pool.state()["replaced"] < 1 and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        state = pool.state()
        assert state["replaced"] == 1 and state["alive"] == 2
        assert len(set(await pool.broadcast(os.getpid))) == 2

    _run(body)
