"""Solver processes for the service, each on its own pipe.

A call pickles ``(fn, args)`` onto an idle process's pipe; that process's reader thread unpickles
the reply and hands it to the event loop: one wake-up each way. (The standard
``ProcessPoolExecutor`` passes every call through a queue-management thread and a feeder thread:
measured ~1.4 ms a call on this 2-core machine, against ~0.9 ms here, on a plan's request and reply.)

A call that overruns its time limit gets :class:`SolveTimeout` and its process is replaced (the
solve is abandoned, not left occupying a worker); a process that dies mid-call is replaced too and
the call gets :class:`WorkerDied`; a call whose arguments or reply cannot be pickled gets
:class:`CallFailed` and its process serves on. Whatever a call does, the pool keeps its size,
until :meth:`ProcessPool.close`: then every call in flight or waiting gets :class:`ShuttingDown` at
once, and no process is started again (a SIGTERM answers the requests in flight and exits promptly,
instead of waiting out a long solve and then respawning a solver only to stop it).
"""

from __future__ import annotations

import asyncio
import multiprocessing
import pickle
import threading
from collections.abc import Callable
from multiprocessing.connection import Connection

from armopt.batch import single_threaded_blas


class WorkerDied(RuntimeError):
    """The solver process ended (crashed or was killed) before it replied."""


class ShuttingDown(WorkerDied):
    """The pool is closing (the service is stopping): the call was abandoned, or never started."""


#: What a call in flight or waiting gets when the pool closes.
SHUTTING_DOWN = "the service is shutting down; the request was not finished (retry it once the service is back, or on another instance)"


class SolveTimeout(TimeoutError):
    """The call did not finish within its time limit; its process was replaced."""


#: What a solver process sends once its initializers ran.
_READY = b"ready"


class CallFailed(RuntimeError):
    """The call's arguments or its reply could not be passed between the processes (e.g. nested too
    deep to pickle); the process serves on."""


def _serve(conn: Connection, initializers: list[tuple[Callable, tuple]]) -> None:
    """A solver process: run the initializers, then answer calls until the pipe closes."""
    for fn, args in initializers:
        fn(*args)
    conn.send_bytes(_READY)  # only now is the process handed calls
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        reply: tuple[bool, object]
        try:
            fn, args = pickle.loads(data)
        except Exception as exc:
            reply = (False, CallFailed(f"the request could not be unpickled in the solver process: {exc!r}"))
        else:
            try:
                reply = (True, fn(*args))
            except Exception as exc:  # handed back to the caller, which re-raises it
                reply = (False, exc)
        try:
            data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # an unpicklable result or exception
            data = pickle.dumps((False, CallFailed(f"the solver's reply could not be sent: {exc!r}")))
        conn.send_bytes(data)


class _Process:
    """One solver process, its pipe, and the thread that reads its replies."""

    def __init__(self, ctx, initializers, loop: asyncio.AbstractEventLoop, on_ready: Callable, on_exit: Callable):
        self.on_ready = on_ready  # called on the loop once the process ran its initializers
        self.on_exit = on_exit  # called on the loop when the process ends while no call waits on it
        self.retired = False  # replaced: skipped if still in the idle queue
        self.ready = asyncio.Event()  # set once it ran its initializers
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_serve, args=(child, initializers), daemon=True, name="armopt-solver")
        with single_threaded_blas():  # a solver plans one request at a time, one core each
            self.process.start()
        child.close()
        self.loop = loop
        self.pending: asyncio.Future | None = None
        threading.Thread(target=self._read, name="armopt-solver-reader", daemon=True).start()

    def _read(self) -> None:
        try:
            ready = self.conn.recv_bytes() == _READY
        except (EOFError, OSError):
            ready = False
        if not ready:  # died while starting
            self.conn.close()
            self._post(None)
            return
        self.loop.call_soon_threadsafe(self.on_ready, self)
        while True:
            try:
                data = self.conn.recv_bytes()
            except (EOFError, OSError):  # the process ended (or was killed)
                self.conn.close()
                self._post(None)
                return
            try:
                reply = pickle.loads(data)
            except Exception as exc:  # the call still gets an answer: this thread must not end
                reply = (False, CallFailed(f"the solver's reply could not be read: {exc!r}"))
            self._post(reply)

    def _post(self, reply) -> None:
        try:
            self.loop.call_soon_threadsafe(self._deliver, reply)
        except RuntimeError:  # the event loop is closed: nobody is waiting
            pass

    def _deliver(self, reply) -> None:
        fut, self.pending = self.pending, None
        if reply is None and (fut is None or fut.done()):
            self.on_exit(self)
            return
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
        self._all: list[_Process] = [
            _Process(self._ctx, self._initializers, self._loop, self._on_ready, self._on_exit) for _ in range(workers)
        ]
        self._idle: asyncio.Queue[_Process] = asyncio.Queue()  # each process joins once it is ready
        self.workers = workers
        self.busy = 0  # calls holding a process
        self.waiting = 0  # calls waiting for one
        self.replaced = 0  # processes replaced since the start
        self._closed = False

    @property
    def pids(self) -> list[int]:
        return [p.process.pid for p in self._all]

    def state(self) -> dict:
        """Processes alive, busy with a call, calls waiting for one, processes replaced so far."""
        return {
            "workers": self.workers,
            "alive": sum(p.process.is_alive() for p in self._all),
            "busy": self.busy,
            "queued": self.waiting,
            "replaced": self.replaced,
        }

    async def call(self, fn: Callable, *args, timeout: float | None = None):
        """``fn(*args)`` in a solver process (``fn`` and ``args`` must pickle); its exception is re-raised here.

        Every path out of here gives the process back to the pool or replaces it.

        Raises:
            SolveTimeout: not done within ``timeout`` [s]; WorkerDied: the process ended first;
            CallFailed: the arguments or the reply could not be pickled; ShuttingDown: the pool
            closed first.
        """
        if self._closed:
            raise ShuttingDown(SHUTTING_DOWN)
        try:  # pickled here, before a process is taken: a failure costs nothing
            data = pickle.dumps((fn, args), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:
            raise CallFailed(f"the request could not be passed to a solver process: {type(exc).__name__}: {exc}") from None
        self.waiting += 1
        try:
            proc = await self._idle.get()
            while self._closed or proc.retired or not proc.process.is_alive():  # replaced while it sat in the queue, or died there
                if self._closed:
                    raise ShuttingDown(SHUTTING_DOWN)
                if not proc.retired:
                    self._replace(proc)
                proc = await self._idle.get()
        finally:
            self.waiting -= 1
        self.busy += 1
        try:
            return await self._call_on(proc, data, timeout)
        finally:
            self.busy -= 1

    async def _call_on(self, proc: _Process, data: bytes, timeout: float | None):
        try:
            reply = proc.pending = self._loop.create_future()
            proc.conn.send_bytes(data)
        except OSError:  # died while idle, before the pool noticed
            self._replace(proc)
            raise WorkerDied("the solver process had ended; it has been replaced, so the request can be retried") from None
        try:
            ok, value = await asyncio.wait_for(reply, None if timeout is None else max(timeout, 0.0))
        except asyncio.TimeoutError:
            self._replace(proc)
            raise SolveTimeout(f"not finished within {timeout} s") from None
        except BaseException:  # died, closed, or cancelled while the process may still compute: start afresh
            self._replace(proc)
            raise
        self._idle.put_nowait(proc)
        if not ok:
            raise value
        return value

    async def broadcast(self, fn: Callable, *args, timeout: float | None = None) -> list:
        """``fn(*args)`` once in every process (e.g. a warm-up), all at once, once all are ready."""
        await asyncio.gather(*(p.ready.wait() for p in self._all))
        return await asyncio.gather(*(self.call(fn, *args, timeout=timeout) for _ in range(self.workers)))

    def _replace(self, proc: _Process) -> None:
        """Kill ``proc`` and start a fresh process in its place; it joins the idle queue once it
        has run its initializers (a call never waits on a process still warming up). Once the
        pool is closed nothing is started."""
        proc.retired = True
        proc.kill()
        if self._closed:
            return
        self.replaced += 1
        fresh = _Process(self._ctx, self._initializers, self._loop, self._on_ready, self._on_exit)
        self._all[self._all.index(proc)] = fresh

    def _on_ready(self, proc: _Process) -> None:
        proc.ready.set()
        if not proc.retired and not self._closed:
            self._idle.put_nowait(proc)

    def _on_exit(self, proc: _Process) -> None:
        """A process ended with no call on it (killed from outside while idle): replace it now,
        so the pool (and /v1/health) is whole again before the next call."""
        if not self._closed and not proc.retired and proc in self._all:
            self._replace(proc)

    def close(self) -> None:
        """Stop at once (call it on the pool's event loop): every call in flight or waiting for a
        process gets :class:`ShuttingDown`, every process is killed, none is started again."""
        if self._closed:
            return
        self._closed = True
        for p in self._all:
            p.retired = True
            if p.pending is not None and not p.pending.done():
                p.pending.set_exception(ShuttingDown(SHUTTING_DOWN))
            p.process.kill()
        for _ in range(self.waiting):  # wake the calls waiting for a process: they see the pool closed
            self._idle.put_nowait(self._all[0])
        for p in self._all:
            p.process.join(1.0)

    def close_soon(self) -> None:
        """:meth:`close` from any thread or a signal handler (the service's SIGTERM)."""
        try:
            self._loop.call_soon_threadsafe(self.close)
        except RuntimeError:  # the loop is closed already
            pass

    def shutdown(self) -> None:
        """Stop every process (a running call is given 2 s, then killed)."""
        self._closed = True
        for p in self._all:
            p.stop()
