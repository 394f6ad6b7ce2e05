"""Solver processes for the service, each on its own pipe.

A call pickles ``(fn, args)`` onto an idle process's pipe; that process's reader thread unpickles
the reply and hands it to the event loop: one wake-up each way. (The standard
``ProcessPoolExecutor`` passes every call through a queue-management thread and a feeder thread:
measured ~1.4 ms a call on this 2-core machine, against ~0.9 ms here, on a plan's request and reply.)

A call that overruns its time limit gets :class:`SolveTimeout` and its process is replaced (the
solve is abandoned, not left occupying a worker); a process that dies mid-call is replaced too and
the call gets :class:`WorkerDied`; a call whose arguments or reply cannot be pickled gets
:class:`CallFailed` and its process serves on. Whatever a call does, the pool keeps its size.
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


class CallFailed(RuntimeError):
    """The call's arguments or its reply could not be passed between the processes (e.g. nested too
    deep to pickle); the process serves on."""


#: Set (in a solver process) by :func:`retire_after_reply`.
_RETIRE = False


def retire_after_reply() -> None:
    """Called in a solver process during a call: once the reply is sent, this process ends and the
    pool starts a fresh one in its place (e.g. after a solve was interrupted half-way, whose state
    is not to be trusted)."""
    global _RETIRE
    _RETIRE = True


def _serve(conn: Connection, initializers: list[tuple[Callable, tuple]]) -> None:
    """A solver process: run the initializers, then answer calls until the pipe closes."""
    for fn, args in initializers:
        fn(*args)
    while not _RETIRE:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        try:
            fn, args = pickle.loads(data)
        except Exception as exc:
            reply = (False, CallFailed(f"the request could not be unpickled in the solver process: {exc!r}"))
        else:
            try:
                reply = (True, fn(*args))
            except Exception as exc:  # handed back to the caller, which re-raises it
                reply = (False, exc)
        reply += (_RETIRE,)
        try:
            data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # an unpicklable result or exception
            data = pickle.dumps((False, CallFailed(f"the solver's reply could not be sent: {exc!r}"), _RETIRE))
        conn.send_bytes(data)


class _Process:
    """One solver process, its pipe, and the thread that reads its replies."""

    def __init__(self, ctx, initializers, loop: asyncio.AbstractEventLoop, on_exit: Callable[[_Process], None]):
        self.on_exit = on_exit  # called on the loop when the process ends while no call waits on it
        self.retired = False  # replaced: skipped if still in the idle queue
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
                data = self.conn.recv_bytes()
            except (EOFError, OSError):  # the process ended (or was killed)
                self.conn.close()
                self._post(None)
                return
            try:
                reply = pickle.loads(data)
            except Exception as exc:  # the call still gets an answer: this thread must not end
                reply = (False, CallFailed(f"the solver's reply could not be read: {exc!r}"), False)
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
        self._all: list[_Process] = [_Process(self._ctx, self._initializers, self._loop, self._on_exit) for _ in range(workers)]
        self._idle: asyncio.Queue[_Process] = asyncio.Queue()
        for p in self._all:
            self._idle.put_nowait(p)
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
            CallFailed: the arguments or the reply could not be pickled.
        """
        if self._closed:
            raise WorkerDied("the solver pool is shutting down")
        try:  # pickled here, before a process is taken: a failure costs nothing
            data = pickle.dumps((fn, args), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:
            raise CallFailed(f"the request could not be passed to a solver process: {type(exc).__name__}: {exc}") from None
        self.waiting += 1
        try:
            proc = await self._idle.get()
            while proc.retired:  # replaced while it sat in the queue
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
            while not proc.process.is_alive():  # died while idle (killed from outside): replace it first
                proc = self._replace(proc, hand_back=False)
            reply = proc.pending = self._loop.create_future()
            proc.conn.send_bytes(data)
        except OSError:
            self._replace(proc)
            raise WorkerDied("the solver process had ended; it has been replaced") from None
        except BaseException:
            self._idle.put_nowait(proc)
            raise
        try:
            ok, value, retire = await asyncio.wait_for(reply, None if timeout is None else max(timeout, 0.0))
        except asyncio.TimeoutError:
            self._replace(proc)
            raise SolveTimeout(f"not finished within {timeout} s") from None
        except BaseException:  # died, or cancelled while the process may still compute: start afresh
            self._replace(proc)
            raise
        if retire:  # the process ends after this reply (retire_after_reply)
            self._replace(proc)
        else:
            self._idle.put_nowait(proc)
        if not ok:
            raise value
        return value

    async def broadcast(self, fn: Callable, *args, timeout: float | None = None) -> list:
        """``fn(*args)`` once in every process (e.g. a warm-up), all at once."""
        return await asyncio.gather(*(self.call(fn, *args, timeout=timeout) for _ in range(self.workers)))

    def _replace(self, proc: _Process, hand_back: bool = True) -> _Process:
        """Kill ``proc`` and start a fresh process in its place: back in the idle queue, or (with
        ``hand_back=False``) returned to the caller, who holds it."""
        proc.retired = True
        proc.kill()
        self.replaced += 1
        fresh = _Process(self._ctx, self._initializers, self._loop, self._on_exit)
        self._all[self._all.index(proc)] = fresh
        if hand_back:
            self._idle.put_nowait(fresh)
        return fresh

    def _on_exit(self, proc: _Process) -> None:
        """A process ended with no call on it (killed from outside while idle): replace it now,
        so the pool (and /v1/health) is whole again before the next call."""
        if not self._closed and not proc.retired and proc in self._all:
            self._replace(proc)

    def shutdown(self) -> None:
        """Stop every process (a running call is given 2 s, then killed)."""
        self._closed = True
        for p in self._all:
            p.stop()
