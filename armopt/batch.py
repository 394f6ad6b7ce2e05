"""Batch planning: many problem files planned in parallel, on local processes or on a Ray cluster.

:func:`plan_many` yields one :class:`BatchResult` per problem as each finishes (not in input order).
Every worker is warmed once before the first problem is handed out (kernels compiled, and then
each robot's geometry is cached by the worker on its first problem on that robot).

Two backends, one result:

- ``"processes"``: ``workers`` spawned processes on this machine, each fed through its own pipe. A
  process that dies is replaced, and the problems it held are handed out again.
- ``"ray"``: ``workers`` Ray actors (one CPU each) on a cluster (``address``: ``"auto"``, a
  ``host:port`` or ``ray://`` address; None starts a local cluster of ``workers`` CPUs, or uses the
  one this process already joined with ``ray.init``). An actor that dies (its node lost, its process
  killed) is replaced, and its unanswered problems are planned again by the others; each problem is
  reported once. Problem files and robot files are read by the actors, so on a multi-node cluster
  they must be at the same paths on every node (a shared file system).

Planning is deterministic: a problem gives bit-identical waypoints whichever backend, process or
worker plans it, and whatever was planned before (``tests/test_batch.py``).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import connection as mp_connection
from pathlib import Path
from typing import Any

from armopt import schema
from armopt.errors import ArmoptError, InvalidInputError

#: Problems handed to each worker ahead of its current one, hiding the dispatch round trip (one
#: is enough: the parent answers within a problem's time). Only while more problems are left than
#: there are workers: near the end a problem queued behind a long one would wait while another
#: worker sits idle. Simulated on the Panda dev problems' measured CPU times (twice each, 2 workers;
#: ``benchmarks/batch.py``), two measurements: 2 ahead to the end left 1.973x and 1.990x of 2x, this
#: 1.989x and 1.991x (the tail depends on how long the last problems happen to take).
AHEAD = 1
#: A pool that breaks this many times in a row without answering a problem gives up.
MAX_BREAKS = 3

BACKENDS = ("processes", "ray")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class BatchResult:
    """One problem's outcome.

    Attributes:
        problem: the problem's key: its file's resolved path (or ``"#<index>"`` for a dict).
        index: its position in the input.
        record: the JSON-ready line ``armopt batch`` writes: ``problem``, ``id``, ``goal``, the
            :class:`armopt.PlanResult`'s JSON fields (``armopt.schema.dump``: ``success``, ``status``, ``message``,
            ``waypoints``, ``trajectory``, ``duration``, ``diagnostics`` with its ``times``), and
            ``worker`` (pid and host) and ``attempts`` (times it was handed to a worker: more than 1
            when a worker died with it in hand, and it was planned again). A problem that could not be read has ``status`` ``"error"``
            and an ``error`` with the exception's type and message.
        elapsed: seconds from the start of dispatch (all workers warm) to this result [s].
    """

    problem: str
    index: int
    record: dict
    elapsed: float

    @property
    def success(self) -> bool:
        return bool(self.record.get("success"))

    @property
    def status(self) -> str:
        return str(self.record.get("status"))

    def plan_result(self):
        """The :class:`armopt.PlanResult` (None for a problem that could not be read)."""
        from armopt.planner import PlanResult

        return None if self.record.get("status") == "error" else schema.load(PlanResult, self.record)


def problem_key(problem: str | Path | dict, index: int) -> str:
    """The key results are reported (and batches resumed) under."""
    if isinstance(problem, dict):
        return f"#{index}"
    return str(Path(problem).resolve())


def plan_one(problem: str | Path | dict, goal: str = "joints", options=None, root: str | Path | None = None) -> dict:
    """Plan one problem (a bench-format file or dict) and return its JSON-ready record
    (see :attr:`BatchResult.record`); what a batch worker runs. Never raises: a problem that could
    not be planned (unreadable, or an error inside armopt) gets ``status`` ``"error"``, with the
    exception's type and message under ``error``."""
    import armopt
    from armopt.problem import load_problem, problem_from_dict

    worker = {"pid": os.getpid(), "host": socket.gethostname()}
    try:
        if isinstance(problem, dict):
            p = problem_from_dict(problem, root=root)
        else:
            p = load_problem(problem, root=root)
        g: object
        if goal == "joints":
            if p.goal_joints is None:
                raise InvalidInputError(f"problem {p.id} has no goal.joints; plan it with goal='pose'")
            g = armopt.JointGoal(p.goal_joints)
        elif goal == "pose":
            if p.goal_pose is None:
                raise InvalidInputError(f"problem {p.id} has no goal.pose; plan it with goal='joints'")
            g = p.goal_pose
        else:
            raise InvalidInputError(f"goal must be 'joints' or 'pose'; got {goal!r}")
        result = armopt.plan(p.robot, p.scene, p.start, g, options)
    except Exception as exc:  # an ArmoptError (a bad problem), or a bug: recorded, and the batch goes on
        if not isinstance(exc, ArmoptError):
            logging.getLogger("armopt.batch").exception(
                "planning %s failed inside armopt", problem if not isinstance(problem, dict) else "a problem"
            )
        ident = problem.get("id") if isinstance(problem, dict) else Path(problem).stem
        return {
            "id": ident,
            "goal": goal,
            "success": False,
            "status": "error",
            "message": str(exc),
            "error": {"type": type(exc).__name__, "message": str(exc)},
            "worker": worker,
        }
    return {"id": p.id, "goal": goal, **schema.dump(result), "worker": worker}


def plan_many(
    problems: Iterable[str | Path | dict],
    *,
    workers: int | None = None,
    backend: str = "processes",
    goal: str = "joints",
    options=None,
    root: str | Path | None = None,
    address: str | None = None,
) -> Iterator[BatchResult]:
    """Plan every problem in parallel, yielding each result as it completes.

    Args:
        problems: bench-format problem files (paths) or dicts.
        workers: parallel workers (default: this machine's cores; with Ray and an ``address``, the
            cluster's CPUs).
        backend: ``"processes"`` (this machine) or ``"ray"``.
        goal: ``"joints"`` or ``"pose"``: which of the problem's goals to plan to.
        options: :class:`armopt.PlanOptions` for every problem (default: the defaults).
        root: the bench folder robot paths are resolved against (default: found from each file).
        address: Ray only: the cluster (``"auto"``, ``host:port``, ``ray://host:port``; None: local).

    Yields:
        :class:`BatchResult`, one per problem, as each finishes. Closing the generator (or an
        interrupt) stops the workers; problems not yet yielded are simply not planned.

    Raises:
        InvalidInputError: an unknown backend or goal, or workers < 1.
        ArmoptError: Ray is not installed or the cluster cannot be reached.
    """
    if backend not in BACKENDS:
        raise InvalidInputError(f"backend must be one of {list(BACKENDS)}; got {backend!r}")
    if goal not in ("joints", "pose"):
        raise InvalidInputError(f"goal must be 'joints' or 'pose'; got {goal!r}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise InvalidInputError(f"workers must be an integer >= 1; got {workers!r}")
    if address is not None and backend != "ray":
        raise InvalidInputError("address= is a Ray cluster address: pass backend='ray' with it")
    items = [[i, problem_key(p, i), p, 0] for i, p in enumerate(problems)]  # index, key, problem, attempts
    if not items:
        return
    root = None if root is None else str(root)
    if backend == "processes":
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        yield from _run_processes(items, min(workers or cores, len(items)), goal, options, root)
    else:
        yield from _run_ray(items, workers and min(workers, len(items)), goal, options, root, address)


# ----------------------------------------------------------------------------------- processes


def warm_up(problem=None, root: str | None = None) -> None:
    """Compile the kernels and, given a problem, load its robot and cache its collision geometry, so
    that the first problem a worker plans costs what every other does."""
    from armopt import kernels

    kernels.warm_up()
    if problem is not None:
        from armopt.collision import CollisionChecker
        from armopt.problem import load_problem, problem_from_dict

        try:
            p = problem_from_dict(problem, root=root) if isinstance(problem, dict) else load_problem(problem, root=root)
        except ArmoptError:
            return  # reported when the problem itself is planned
        CollisionChecker(p.robot, p.scene)


def _process_main(conn, problem, root, goal, options) -> None:
    """A batch process: warm up, say so, then plan what comes down the pipe until it closes. Ctrl-C
    is the parent's to handle (it stops the workers): a worker interrupted mid-problem would die."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warm_up(problem, root)
    conn.send(("ready", os.getpid()))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        index, prob = msg
        conn.send((index, plan_one(prob, goal, options, root)))


@contextmanager
def single_threaded_blas():
    """Processes spawned inside inherit one BLAS thread each (unless the environment already says
    otherwise), as there is one process a core: two processes with two spinning OpenBLAS threads
    each on two cores ran slower than one, and even alone a plan's small products gain nothing
    from a second thread (the Baxter dev problems, two runs each on this 2-core machine: median
    plan 295 and 301 ms with one BLAS thread, 275 and 310 ms with two, for a third more CPU time)."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class _Worker:
    """One batch process, its pipe, and the problems handed to it and not yet answered (in order)."""

    def __init__(self, ctx, args):
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_process_main, args=(child, *args), daemon=True, name="armopt-batch")
        with single_threaded_blas():
            self.process.start()
        child.close()
        self.ready = False
        self.held: deque = deque()

    def send(self, item) -> None:
        try:
            self.conn.send((item[0], item[2]))
        except OSError:  # it died: its pipe reports the end at the next wait
            pass
        self.held.append(item)

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except OSError:
            pass
        self.process.join(2.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(1.0)
        self.conn.close()


def _run_processes(items, workers: int, goal, options, root) -> Iterator[BatchResult]:
    """Each process has its own pipe holding its next problems (no feeder threads, one wake-up
    each way), and a process that dies is replaced alone: the problems it held go to the others.
    (With concurrent.futures, one dead process breaks the whole pool and every running problem.)"""
    ctx = multiprocessing.get_context("spawn")
    args = (items[0][2], root, goal, options)
    pool = [_Worker(ctx, args) for _ in range(workers)]
    todo = deque(items)
    deaths = 0
    t0 = 0.0
    started = False
    try:
        while todo or any(w.held for w in pool) or not started:
            if not started and all(w.ready for w in pool):
                t0, started = time.perf_counter(), True  # every process warm: dispatch starts
            if started:
                for w in pool:
                    while w.ready and todo and len(w.held) < (1 + AHEAD if len(todo) > workers else 1):
                        item = todo.popleft()
                        item[3] += 1
                        w.send(item)
            by_conn = {w.conn: w for w in pool}
            for conn in mp_connection.wait(list(by_conn)):
                w = by_conn[conn]
                try:
                    msg = w.conn.recv()
                except (EOFError, OSError):  # the process died: its problems go to the others, and a new one starts
                    todo.extendleft(reversed(w.held))
                    w.held.clear()
                    w.stop()
                    deaths += 1
                    if deaths >= MAX_BREAKS * workers:
                        raise ArmoptError(
                            f"batch worker processes died {deaths} times without finishing a problem ({len(todo)} problems left)"
                        ) from None
                    pool[pool.index(w)] = _Worker(ctx, args)
                    continue
                if msg[0] == "ready":
                    w.ready = True
                    continue
                item = w.held.popleft()
                deaths = 0
                record: dict = msg[1]
                yield BatchResult(item[1], item[0], {"problem": item[1], **record, "attempts": item[3]}, time.perf_counter() - t0)
    finally:
        for w in pool:
            w.stop()


# ----------------------------------------------------------------------------------- ray


def ray_connect(address: str | None, cpus: int | None):
    """Import Ray and join (or start) a cluster; returns ``(ray, started)`` where ``started`` says
    this call started a local cluster (to be shut down after)."""
    try:
        import ray
    except ImportError:
        raise ArmoptError("the Ray backend needs Ray: pip install 'armopt[ray]'") from None
    if ray.is_initialized():
        return ray, False
    kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    # ray.init replaces the SIGTERM handler with one that exits at once; keep the caller's (the
    # service's shuts down gracefully through uvicorn).
    main = threading.current_thread() is threading.main_thread()
    saved = signal.getsignal(signal.SIGTERM) if main else None
    try:
        if address in (None, "local"):
            ray.init(num_cpus=cpus or os.cpu_count() or 1, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise ArmoptError(f"cannot reach the Ray cluster at {address!r}: {exc}") from exc
    finally:
        if main and saved is not None:
            signal.signal(signal.SIGTERM, saved)
    return ray, True


def _cluster_cpus(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


_ACTOR_CLASS = None


def planner_actor(ray):
    """The Ray actor class (defined once Ray is imported): warms up in its constructor and runs
    :func:`plan_one` or any picklable function."""
    global _ACTOR_CLASS
    if _ACTOR_CLASS is None:

        class Planner:
            def __init__(self, problem=None, root=None):
                warm_up(problem, root)

            def ready(self) -> int:
                return os.getpid()

            def plan(self, problem, goal, options, root) -> dict:
                return plan_one(problem, goal, options, root)

            def call(self, fn, args):
                return fn(*args)

        _ACTOR_CLASS = ray.remote(num_cpus=1, max_restarts=0)(Planner)
    return _ACTOR_CLASS


def _run_ray(items, workers: int | None, goal, options, root, address) -> Iterator[BatchResult]:
    ray, started = ray_connect(address, workers)
    from ray.exceptions import RayActorError, WorkerCrashedError

    lost = (RayActorError, WorkerCrashedError)
    Planner = planner_actor(ray)
    try:
        n = workers or _cluster_cpus(ray)
        actors = [Planner.remote(items[0][2], root) for _ in range(n)]
        for actor in list(actors):  # every actor warm before the first problem
            try:
                ray.get(actor.ready.remote())
            except lost:
                actors[actors.index(actor)] = Planner.remote(items[0][2], root)
        todo = deque(items)
        running: dict = {}  # ObjectRef -> (item, actor)
        load = {id(a): 0 for a in actors}
        breaks = 0
        t0 = time.perf_counter()
        while todo or running:
            for actor in actors:
                while todo and load[id(actor)] < (1 + AHEAD if len(todo) > len(actors) else 1):
                    item = todo.popleft()
                    item[3] += 1
                    running[actor.plan.remote(item[2], goal, options, root)] = (item, actor)
                    load[id(actor)] += 1
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                item, actor = running.pop(ref)
                load[id(actor)] -= 1
                try:
                    record = ray.get(ref)
                except lost:
                    todo.appendleft(item)  # planned again, by another (or the replacement) actor
                    if actor in actors:
                        breaks += 1
                        if breaks > MAX_BREAKS * n:
                            raise ArmoptError(f"Ray actors died {breaks} times in a row without finishing a problem") from None
                        fresh = Planner.remote(items[0][2], root)
                        actors[actors.index(actor)] = fresh
                        load[id(fresh)] = 0
                    continue
                breaks = 0
                yield BatchResult(item[1], item[0], {"problem": item[1], **record, "attempts": item[3]}, time.perf_counter() - t0)
    finally:
        for actor in locals().get("actors", []):
            ray.kill(actor)
        if started:
            ray.shutdown()
