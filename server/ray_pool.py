"""The service's solvers as Ray actors (``armopt serve --ray ADDRESS``): the same interface as
:class:`armopt_server.pool.ProcessPool` (``call``, ``broadcast``, ``shutdown``), the API process
dispatching each call to an idle actor on the cluster.

Each actor is warmed once when it starts (kernels compiled) and then caches every robot it loads.
Robots cross to the actors as data, not paths: a bundled robot is loaded from that node's own
installation, and a robot registered over HTTP is sent with its files (put in Ray's object store
once per robot) and written to a folder on the actor's node the first time that actor needs it.

A call that overruns its time limit gets :class:`~armopt_server.pool.SolveTimeout` and its actor is
replaced; an actor that dies mid-call (killed, node lost) is replaced and the call gets
:class:`~armopt_server.pool.WorkerDied`. Either way the pool keeps its size, until :meth:`RayPool.close`:
then the calls in flight or waiting get :class:`~armopt_server.pool.ShuttingDown` at once.
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from armopt_server.pool import SHUTTING_DOWN, ShuttingDown, SolveTimeout, WorkerDied
from armopt_server.registry import RobotSpec

from armopt.batch import planner_actor, ray_connect


@dataclass(frozen=True)
class ShippedRobot:
    """A registered robot on its way to an actor: its spec (paths relative to its folder) and a
    Ray reference to its files (relative path -> bytes)."""

    id: str
    meta: dict
    files: object  # ray.ObjectRef of dict[str, bytes]
    digest: str


def _localize(arg):
    """On the actor: a RobotSpec whose files are on this node."""
    if isinstance(arg, ShippedRobot):
        folder = Path(tempfile.gettempdir()) / "armopt-ray-robots" / f"{arg.id}-{arg.digest}"
        if not (folder / ".complete").is_file():
            import ray

            staging = folder.with_name(f".{folder.name}.{os.getpid()}.tmp")
            for rel, blob in ray.get(arg.files).items():
                target = staging / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(blob)
            (staging / ".complete").write_text("")
            try:
                staging.rename(folder)
            except OSError:  # another actor on this node wrote it first
                import shutil

                shutil.rmtree(staging, ignore_errors=True)
        m = arg.meta
        srdf = m.get("srdf")
        return RobotSpec(
            arg.id, str(folder / m["urdf"]), str(folder / srdf) if srdf else None, (str(folder),), m.get("base_link"), m.get("tip_link")
        )
    if isinstance(arg, RobotSpec) and arg.bundled:
        from armopt.assets import robot_paths

        urdf, srdf = robot_paths(arg.id)
        return RobotSpec(arg.id, str(urdf), str(srdf) if srdf.is_file() else None, (str(urdf.parent),), bundled=True)
    return arg


def run_localized(fn: Callable, *args):
    """What an actor runs: ``fn`` on the arguments with every robot made local to this node."""
    return fn(*(_localize(a) for a in args))


class RayPool:
    """``workers`` Ray actors (default: the cluster's CPUs) on the cluster at ``address``
    (``auto``, ``host:port``, ``ray://...``; ``local`` or None: a new local cluster, or the one
    this process joined already). Create it inside the running event loop that will call it."""

    #: Live progress (the viewer's queue) does not reach actors on other nodes.
    local = False

    def __init__(self, workers: int | None, address: str | None):
        self._ray, self._started = ray_connect(None if address == "local" else address, workers)
        from ray.exceptions import RayActorError, WorkerCrashedError

        self._lost = (RayActorError, WorkerCrashedError)
        self.workers = workers or max(1, int(self._ray.cluster_resources().get("CPU", 1)))
        self._actor_class = planner_actor(self._ray)
        self._all = [self._actor_class.remote() for _ in range(self.workers)]
        self._idle: asyncio.Queue = asyncio.Queue()
        for a in self._all:
            self._idle.put_nowait(a)
        self._shipped: dict[str, ShippedRobot] = {}
        self.replaced = 0  # actors replaced so far
        self.waiting = 0  # calls waiting for an idle actor
        self._loop = asyncio.get_running_loop()
        self._calls: set[asyncio.Future] = set()  # the calls in flight
        self._closed = False

    def state(self) -> dict:
        """As :meth:`ProcessPool.state`: actors, those that are busy, calls waiting, replacements.
        An actor that died is replaced when a call finds it dead, so every actor held counts as alive."""
        return {
            "workers": self.workers,
            "alive": len(self._all),
            "busy": self.workers - self._idle.qsize(),
            "queued": self.waiting,
            "replaced": self.replaced,
        }

    def _ship(self, arg):
        if not isinstance(arg, RobotSpec) or arg.bundled:
            return arg
        shipped = self._shipped.get(arg.id)
        if shipped is None:
            folder = Path(arg.urdf).parent
            files = {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
            digest = hashlib.sha256(b"".join(k.encode() + v for k, v in files.items())).hexdigest()[:16]
            meta = {
                "urdf": Path(arg.urdf).relative_to(folder).as_posix(),
                "srdf": Path(arg.srdf).relative_to(folder).as_posix() if arg.srdf else None,
                "base_link": arg.base_link,
                "tip_link": arg.tip_link,
            }
            shipped = self._shipped[arg.id] = ShippedRobot(arg.id, meta, self._ray.put(files), digest)
        return shipped

    async def call(self, fn: Callable, *args, timeout: float | None = None):
        """``fn(*args)`` on an idle actor; its exception is re-raised here.

        Raises:
            SolveTimeout: not done within ``timeout`` [s]; WorkerDied: the actor died first;
            ShuttingDown: the pool closed first.
        """
        if self._closed:
            raise ShuttingDown(SHUTTING_DOWN)
        self.waiting += 1
        try:
            actor = await self._idle.get()
        finally:
            self.waiting -= 1
        if self._closed:
            raise ShuttingDown(SHUTTING_DOWN)
        shipped = tuple(self._ship(a) for a in args)
        ref = actor.call.remote(run_localized, (fn, *shipped))
        fut = asyncio.wrap_future(ref.future())
        self._calls.add(fut)
        try:
            value = await asyncio.wait_for(fut, timeout)
        except asyncio.CancelledError:
            if self._closed and fut.cancelled():  # closed under it, not the caller cancelling
                raise ShuttingDown(SHUTTING_DOWN) from None
            self._replace(actor)
            raise
        except asyncio.TimeoutError:
            self._replace(actor)
            raise SolveTimeout(f"not finished within {timeout} s") from None
        except self._lost:
            self._replace(actor)
            raise WorkerDied("the solver actor ended before it replied; it has been replaced") from None
        except self._ray.exceptions.RayTaskError as exc:
            self._idle.put_nowait(actor)
            raise exc.as_instanceof_cause() from None
        except BaseException:
            self._replace(actor)
            raise
        finally:
            self._calls.discard(fut)
        self._idle.put_nowait(actor)
        return value

    async def broadcast(self, fn: Callable, *args, timeout: float | None = None) -> list:
        """``fn(*args)`` once on every actor, all at once (each holds its actor until it returns)."""
        return await asyncio.gather(*(self.call(fn, *args, timeout=timeout) for _ in range(self.workers)))

    def _replace(self, actor) -> None:
        self._ray.kill(actor)
        if self._closed:
            return
        self.replaced += 1
        fresh = self._actor_class.remote()
        self._all[self._all.index(actor)] = fresh
        self._idle.put_nowait(fresh)

    def close(self) -> None:
        """As :meth:`ProcessPool.close`: the calls in flight or waiting get ShuttingDown now, the
        actors are killed and none is started again (call it on the pool's event loop)."""
        if self._closed:
            return
        self._closed = True
        for fut in list(self._calls):
            fut.cancel()
        for _ in range(self.waiting):
            self._idle.put_nowait(self._all[0])
        for a in self._all:
            self._ray.kill(a)

    def close_soon(self) -> None:
        """:meth:`close` from any thread or a signal handler."""
        try:
            self._loop.call_soon_threadsafe(self.close)
        except RuntimeError:
            pass

    def shutdown(self) -> None:
        self._closed = True
        for a in self._all:
            self._ray.kill(a)
        if self._started:
            self._ray.shutdown()
