"""Solver processes for the service, each on its own pipe.

A call pickles ``(fn, args)`` onto an idle process's pipe; that process's reader thread unpickles
the reply and hands it to the event loop: one wake-up each way. (The standard
``ProcessPoolExecutor`` passes every call through a queue-management thread and a feeder thread:
measured ~1.4 ms a call on this 2-core machine, against ~0.9 ms here, on a plan's request and reply.)

A call that overruns its time limit gets :class:`SolveTimeout` and its process is replaced (the
solve is abandoned, not left occupying a worker); a process that dies mid-call is replaced too and
the call gets :class:`WorkerDied`. Either way the pool keeps its size.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import pickle
import threading
from collections.abc import Callable
from multiprocessing.connection import Connection


class WorkerDied(RuntimeError):
    """The solver process ended (crashed or was killed) before it replied."""


class SolveTimeout(TimeoutError):
    """The call did not finish within its time limit; its process was replaced."""


def _serve(conn: Connection, initializers: list[tuple[Callable, tuple]]) -> None:
    """A solver process: run the initializers, then answer calls until the pipe closes."""
    for fn, args in initializers:
        fn(*args)
    while True:
        try:
            fn, args = pickle.loads(conn.recv_bytes())
        except (EOFError, OSError):
            return
        try:
            reply = (True, fn(*args))
        except Exception as exc:  # handed back to the caller, which re-raises it
            reply = (False, exc)
        try:
            data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # an unpicklable result or exception
            data = pickle.dumps((False, RuntimeError(f"the solver's reply could not be sent: {exc!r}")))
        conn.send_bytes(data)


class _Process:
    """One solver process, its pipe, and the thread that reads its replies."""

    def __init__(self, ctx, initializers, loop: asyncio.AbstractEventLoop):
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_serve, args=(child, initializers), daemon=True, name="armopt-solver")
        self.process.start()
        child.close()
        self.loop = loop
        self.pending: asyncio.Future | None = None
        threading.Thread(target=self._read, name="armopt-solver-reader", daemon=True).start()

    def _read(self) -> None:
        while True:
            try:
                reply = pickle.loads(self.conn.recv_bytes())
            except (EOFError, OSError):  # the process ended (or was killed)
                self.conn.close()
                self._post(None)
                return
            self._post(reply)

    def _post(self, reply) -> None:
        try:
            self.loop.call_soon_threadsafe(self._deliver, reply)
        except RuntimeError:  # the event loop is closed: nobody is waiting
            pass

    def _deliver(self, reply) -> None:
        fut, self.pending = self.pending, None
        if fut is None or fut.done():
            return
        if reply is None:
            fut.set_exception(WorkerDied("the solver process ended before it replied"))
        else:
            fut.set_result(reply)

    def kill(self) -> None:
        """End the process now (its reader thread sees the pipe close and exits)."""
        self.process.kill()
        self.process.join(1.0)

    def stop(self) -> None:
        self.process.terminate()
        self.process.join(2.0)
        if self.process.is_alive():
            self.kill()


class ProcessPool:
    """``workers`` spawned processes; :meth:`call` runs ``fn(*args)`` in an idle one. Create it
    inside the running event loop that will call it.

    Args:
        workers: processes (≥ 1).
        initializers: ``(fn, args)`` each process runs once at start (also when it is replaced).
    """

    def __init__(self, workers: int, initializers: list[tuple[Callable, tuple]] | None = None):
        if workers < 1:
            raise ValueError(f"workers must be >= 1; got {workers}")
        self._ctx = multiprocessing.get_context("spawn")
        self._initializers = list(initializers or [])
        self._loop = asyncio.get_running_loop()
        self._all: list[_Process] = [_Process(self._ctx, self._initializers, self._loop) for _ in range(workers)]
        self._idle: asyncio.Queue[_Process] = asyncio.Queue()
        for p in self._all:
            self._idle.put_nowait(p)
        self.workers = workers

    @property
    def pids(self) -> list[int]:
        return [p.process.pid for p in self._all]

    async def call(self, fn: Callable, *args, timeout: float | None = None):
        """``fn(*args)`` in a solver process (``fn`` and ``args`` must pickle); its exception is re-raised here.

        Raises:
            SolveTimeout: not done within ``timeout`` [s]; WorkerDied: the process ended first.
        """
        proc = await self._idle.get()
        while not proc.process.is_alive():  # died while idle (killed from outside): replace it first
            self._replace(proc)
            proc = await self._idle.get()
        reply = proc.pending = self._loop.create_future()
        try:
            proc.conn.send_bytes(pickle.dumps((fn, args), protocol=pickle.HIGHEST_PROTOCOL))
        except OSError:
            self._replace(proc)
            raise WorkerDied("the solver process had ended; it has been replaced") from None
        try:
            ok, value = await asyncio.wait_for(reply, timeout)
        except asyncio.TimeoutError:
            self._replace(proc)
            raise SolveTimeout(f"not finished within {timeout} s") from None
        except BaseException:  # died, or cancelled while the process may still compute: start afresh
            self._replace(proc)
            raise
        self._idle.put_nowait(proc)
        if not ok:
            raise value
        return value

    async def broadcast(self, fn: Callable, *args, timeout: float | None = None) -> list:
        """``fn(*args)`` once in every process (e.g. a warm-up), all at once."""
        return await asyncio.gather(*(self.call(fn, *args, timeout=timeout) for _ in range(self.workers)))

    def _replace(self, proc: _Process) -> None:
        proc.kill()
        fresh = _Process(self._ctx, self._initializers, self._loop)
        self._all[self._all.index(proc)] = fresh
        self._idle.put_nowait(fresh)

    def shutdown(self) -> None:
        """Stop every process (a running call is given 2 s, then killed)."""
        for p in self._all:
            p.stop()
