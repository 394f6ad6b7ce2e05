"""Beyond one machine: batch throughput on processes and on Ray, a Ray worker killed mid-batch, and
two services sharing one PostgreSQL store.

    python benchmarks/batch.py [--problems DIR] [--repeat R] [--rounds K] [--skip-store]

1. ``armopt.plan_many`` over the dev problems (each ``--repeat`` times) with 1 worker process,
   2 worker processes, and 2 Ray actors on a local 2-CPU cluster (started by ``plan_many`` for that
   run and shut down after it, so that the process runs do not share the 2 cores with an idle Ray
   cluster: measured 3.6 % of a core), in turn, ``--rounds`` times (the machine is shared: medians
   over rounds, and the speed-up of each round, whose runs are minutes apart at most). Throughput
   is problems / seconds from dispatch (all workers warm) to the last result; start-up (spawning,
   importing, warming) is printed apart. The results of all three must be identical bit for bit
   (waypoints and timed trajectory of every problem).
   The end of the batch is simulated apart from the machine: each problem's CPU time measured in
   one process, the dispatch of 2 workers replayed on those times (the tail it leaves).
   A peer in every round, what this machine gives a second process: a pure-Python loop that
   touches no memory, on 1 and on 2 processes started together. A second worker cannot be faster
   than the second core the machine gives, and on this shared machine that varies from minute to
   minute (a round's 1-worker rate with it).
2. The same Ray batch with one actor killed (SIGKILL) after the first results: every problem must
   still come back exactly once, identical.
3. Two ``armopt serve`` instances on one PostgreSQL store (a throwaway server: initdb + pg_ctl): a
   plan posted to one is read from the other; 100 concurrent plans spread over both, none lost.

The machine is shared: the load average (``os.getloadavg``) is printed beside every figure, and
so is the share of time the workers were runnable but waiting for a CPU (``/proc/PID/schedstat``).
A second worker can only be faster by the CPU the machine has free: the workers' CPU time per
problem shows whether they slow each other (they should not), the wait whether the machine had
the second core to give. What else a 2-worker run loses against 2x is printed beside it: the
parent's CPU time per problem (``plan_many`` and this loop: it competes with the workers for the
2 cores), the workers' idle time (neither running nor waiting for a CPU: starved of work), and the
tail (from the first worker's last result to the last result).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from _common import DEV_PROBLEMS, REPO, problem_files

from armopt.batch import AHEAD, plan_many, plan_one, warm_up

sys.path.insert(0, str(REPO))


def _load() -> str:
    a, b, c = os.getloadavg()
    return f"load {a:.2f} {b:.2f} {c:.2f}"


def _bytes(record: dict) -> bytes:
    traj = record["trajectory"] or {}
    parts = [np.asarray(record["waypoints"], dtype=np.float64).tobytes()]
    parts += [np.asarray(traj.get(k, []), dtype=np.float64).tobytes() for k in ("breaks", "coefficients")]
    return b"|".join(parts)


def _schedstat(pid: int) -> tuple[float, float] | None:
    """(seconds on a CPU, seconds runnable but waiting for one) of a process (Linux)."""
    try:
        run, wait, _ = open(f"/proc/{pid}/schedstat").read().split()
        return int(run) / 1e9, int(wait) / 1e9
    except (OSError, ValueError):
        return None


def _run(label: str, files: list[str], **kw) -> tuple[dict, float]:
    t0 = time.perf_counter()
    load0 = _load()
    out: dict[str, set] = {}
    last = 0.0
    ok = 0
    times = []
    first: dict[int, tuple] = {}  # pid -> (elapsed, schedstat) at its first result
    latest: dict[int, tuple] = {}  # pid -> (elapsed, schedstat) at its latest result
    cpu0 = None
    for r in plan_many(files, **kw):
        if cpu0 is None:
            cpu0 = time.process_time()
        pid = r.record["worker"]["pid"]
        stat = _schedstat(pid)
        if stat is not None:
            first.setdefault(pid, (r.elapsed, stat))
            latest[pid] = (r.elapsed, stat)
        out.setdefault(r.problem, set()).add(_bytes(r.record))
        last = max(last, r.elapsed)
        ok += r.success
        times.append(r.record["diagnostics"]["times"].get("total", np.nan) if r.record.get("diagnostics") else np.nan)
    parent = (time.process_time() - cpu0) / max(len(files) - 1, 1)
    wall = time.perf_counter() - t0
    rate = len(files) / last
    cpu = _cpu_per_problem(first, latest, len(files))
    idle = _idle(first, latest, last)
    tail = last - min(e for e, _ in latest.values())
    print(
        f"{label:30} {len(files)} problems, {ok} succeeded: {rate:6.1f} problems/s  (planning {last:5.2f} s, start-up {wall - last:4.1f} s, "
        f"median plan {np.nanmedian(times) * 1e3:.0f} ms; workers: {cpu * 1e3:.0f} ms on a CPU per problem, waited for one {_waited(first, latest):.0%} "
        f"of the time, idle {idle:.2f} s, tail {tail:.2f} s; parent {parent * 1e3:.2f} ms CPU per problem)  [{load0} -> {_load()}]",
        flush=True,
    )
    return out, rate


def _idle(first: dict, latest: dict, last: float) -> float:
    """Seconds the workers were neither on a CPU nor waiting for one between their first result and
    the last result of the run (waiting for work: the dispatch, or the tail), summed over workers."""
    total = 0.0
    for pid, (e0, s0) in first.items():
        _, s1 = latest[pid]
        total += (last - e0) - ((s1[0] - s0[0]) + (s1[1] - s0[1]))
    return total


def _waited(first: dict, latest: dict) -> float:
    """Share of the workers' runnable time spent waiting for a CPU (the machine's other load)."""
    run = sum(latest[p][1][0] - first[p][1][0] for p in first)
    wait = sum(latest[p][1][1] - first[p][1][1] for p in first)
    return wait / (run + wait) if run + wait > 0 else float("nan")


def _cpu_per_problem(first: dict, latest: dict, n: int) -> float:
    """Workers' CPU time per problem [s] (the same for 1 and 2 workers: they do not slow each other)."""
    return sum(latest[p][1][0] - first[p][1][0] for p in first) / max(n - len(first), 1)


def _spin_main(ready, go, out) -> None:
    """A peer's process: wait for the start, then spin alone."""
    ready.put(os.getpid())
    go.wait()
    t0 = time.monotonic()
    s = 0
    for i in range(_SPIN):
        s += i * i % 7
    out.put((t0, time.monotonic()))


#: Iterations of the pure-Python peer loop (about 1 s on one core here).
_SPIN = 12_000_000


def _spin(workers: int) -> float:
    """Loops per second of ``workers`` processes spinning together."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    ready, out, go = ctx.Queue(), ctx.Queue(), ctx.Event()
    procs = [ctx.Process(target=_spin_main, args=(ready, go, out)) for _ in range(workers)]
    for p in procs:
        p.start()
    for _ in procs:
        ready.get(timeout=600)
    go.set()
    spans = [out.get(timeout=600) for _ in procs]
    for p in procs:
        p.join()
    return workers / (max(e for _, e in spans) - min(s for s, _ in spans))


def _peers(rates: dict[str, list[float]]) -> None:
    """One round of the loop peer (see the module docstring), appended to ``rates``."""
    for workers in (1, 2):
        _settle()
        load0 = _load()
        rate = _spin(workers)
        label = f"peer: loop, {workers} process{'es' if workers > 1 else ''}"
        rates.setdefault(label, []).append(rate)
        print(f"{label:30} {rate:6.2f} loops/s  [{load0} -> {_load()}]", flush=True)


def _throughput(files: list[str], rounds: int) -> None:
    print(f"== batch throughput over {len(files)} problems, {rounds} rounds (the three configurations in turn) ==")
    configs = {
        "processes, 1 worker": dict(workers=1, backend="processes"),
        "processes, 2 workers": dict(workers=2, backend="processes"),
        "ray (local, 2 CPUs), 2 actors": dict(workers=2, backend="ray"),  # its own cluster, shut down after
    }
    rates: dict[str, list[float]] = {k: [] for k in configs}
    results: dict[str, list[dict]] = {k: [] for k in configs}
    peers: dict[str, list[float]] = {}
    for _ in range(rounds):
        for label, kw in configs.items():
            _settle()
            out, rate = _run(label, files, **kw)
            rates[label].append(rate)
            results[label].append(out)
        _peers(peers)
    base = results["processes, 1 worker"][0]
    same = all(len(v) == 1 for v in base.values()) and all(out == base for outs in results.values() for out in outs)
    med = {k: float(np.median(v)) for k, v in rates.items()}
    for k, v in rates.items():
        print(f"{k:30} median {med[k]:5.1f} problems/s over {rounds} rounds ({', '.join(f'{x:.1f}' for x in v)})")
    one = rates["processes, 1 worker"]
    per_round = {k: [x / o for x, o in zip(rates[k], one)] for k in ("processes, 2 workers", "ray (local, 2 CPUs), 2 actors")}
    print(
        f"speed-up (medians): 2 processes {med['processes, 2 workers'] / med['processes, 1 worker']:.2f}x, "
        f"ray {med['ray (local, 2 CPUs), 2 actors'] / med['processes, 1 worker']:.2f}x the single worker; "
        + "; ".join(f"{k} round by round {', '.join(f'{x:.2f}' for x in v)} (median {np.median(v):.2f}x)" for k, v in per_round.items())
        + f"; every result identical across all runs and configurations: {same}  [{_load()}]"
    )
    loop = [b / a for a, b in zip(peers["peer: loop, 1 process"], peers["peer: loop, 2 processes"])]
    print(
        f"what the machine gave a second process, round by round: a pure-Python loop on 2 processes "
        f"{', '.join(f'{x:.2f}' for x in loop)}x (median {np.median(loop):.2f}x) the loop on 1  [{_load()}]"
    )


def _settle(timeout: float = 10.0) -> None:
    """Wait until the previous run's processes (workers, a Ray cluster's daemons) have exited."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            children = open(f"/proc/{os.getpid()}/task/{os.getpid()}/children").read().split()
        except OSError:
            return
        if not children:
            return
        time.sleep(0.1)


def _simulate(costs: list[float], workers: int, held_limit) -> float:
    """Makespan [s] of problems of the given costs [s], in order, on ``workers`` workers that each
    hold at most ``held_limit(problems left)`` (running + queued), refilled as each finishes."""
    todo = list(range(len(costs)))
    held: list[list[int]] = [[] for _ in range(workers)]
    end = [0.0] * workers

    def fill(now: float) -> None:
        for w in range(workers):
            while todo and len(held[w]) < held_limit(len(todo)):
                i = todo.pop(0)
                if not held[w]:
                    end[w] = now + costs[i]
                held[w].append(i)

    fill(0.0)
    last = 0.0
    while any(held):
        w = min((w for w in range(workers) if held[w]), key=lambda k: end[k])
        now = end[w]
        held[w].pop(0)
        last = max(last, now)
        if held[w]:
            end[w] = now + costs[held[w][0]]
        fill(now)
    return last


def _tail(files: list[str], repeat: int) -> None:
    """The end-of-batch loss of the dispatch, apart from the machine: each problem's CPU time
    measured in one warmed process, then 2 workers simulated (no parent, no round trip)."""
    print("== the tail of a 2-worker batch, simulated on measured CPU times ==")
    warm_up(files[0])
    costs = []
    for f in files:
        c = time.process_time()
        plan_one(f)
        costs.append(time.process_time() - c)
    costs = costs * repeat
    ideal = sum(costs) / 2
    policies = {
        f"{AHEAD + 1} held to the end": lambda left: AHEAD + 1,
        f"plan_many: {AHEAD + 1} held, 1 in the last stretch": lambda left: AHEAD + 1 if left > 2 else 1,
        "3 held to the end (before)": lambda left: 3,
    }
    for name, limit in policies.items():
        m = _simulate(costs, 2, limit)
        print(f"{name:45} {sum(costs) / m:.3f}x the single worker (tail {m - ideal:.3f} s of {m:.2f} s; ideal 2x)")
    print(f"per-problem CPU: median {np.median(costs) * 1e3:.0f} ms, max {max(costs) * 1e3:.0f} ms  [{_load()}]")


def _kill(files: list[str]) -> None:
    print("== kill -9 of a Ray actor mid-batch ==")
    import ray

    reference, _ = _run("processes, 2 workers (reference)", files, workers=2, backend="processes")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        seen: dict[str, list] = {}
        retried = 0
        killed = None
        for i, r in enumerate(plan_many(files, workers=2, backend="ray")):
            seen.setdefault(r.problem, []).append(_bytes(r.record))
            retried += r.record["attempts"] > 1
            if i == 5:
                killed = r.record["worker"]["pid"]
                os.kill(killed, signal.SIGKILL)
                print(f"killed actor pid {killed} after 6 results", flush=True)
    finally:
        ray.shutdown()
    once = all(len(v) == 1 for v in seen.values()) and set(seen) == set(reference)
    same = all({v[0]} == reference[k] for k, v in seen.items())
    print(
        f"{len(seen)} problems back, each exactly once: {once}; planned again after the kill: {retried}; identical to the reference: {same}"
    )


def _store() -> None:
    print("== two services on one PostgreSQL store ==")
    import tempfile

    import httpx

    from armopt.client import Client
    from tests.conftest import PANDA_DIR
    from tests.postgres_server import postgres_server
    from tests.test_service import running_server

    problem = json.loads((DEV_PROBLEMS / "box/0004.json").read_text())
    tmp = Path(tempfile.mkdtemp(prefix="armopt-bench-store-"))
    with postgres_server() as url:
        extra = ("--store", url)
        with running_server(tmp / "a", extra=extra) as (a, _), running_server(tmp / "b", extra=extra) as (b, _):
            with Client(a) as ca, Client(b) as cb:
                ca.register_robot("panda_mbm", PANDA_DIR / "panda.urdf", PANDA_DIR / "panda.srdf", PANDA_DIR)
                first = ca.plan_problem(problem, "panda_mbm")
                back = cb.get_plan(first.id)
                print(
                    f"plan {first.id} posted to A, read from B: same waypoints {np.array_equal(back.waypoints, first.waypoints)}; "
                    f"robot registered on A listed by B: {'panda_mbm' in [r['id'] for r in cb.robots()]}"
                )

            def post(i: int) -> tuple[str, int]:
                r = httpx.post((a, b)[i % 2] + "/v1/plan", json={**problem, "robot": "panda_mbm"}, timeout=120)
                return (r.json()["id"] if r.status_code == 200 else ""), r.status_code

            t0 = time.perf_counter()
            load0 = _load()
            with ThreadPoolExecutor(16) as pool:
                replies = list(pool.map(post, range(100)))
            dt = time.perf_counter() - t0
            ids = [i for i, code in replies if code == 200]
            found = {base: {item["id"] for item in httpx.get(base + "/v1/plans", params={"limit": 500}).json()["items"]} for base in (a, b)}
            cross = sum(httpx.get((b, a)[i % 2] + f"/v1/plans/{pid}").status_code == 200 for i, pid in enumerate(ids))
            print(
                f"100 concurrent plans (16 clients) over A and B in {dt:.1f} s ({100 / dt:.1f} plans/s) [{load0} -> {_load()}]: "
                f"{len(ids)} answered 200, {len(set(ids))} distinct ids; listed by A {len(set(ids) & found[a])}, "
                f"by B {len(set(ids) & found[b])}; read from the other instance {cross}/100; lost {100 - len(set(ids) & found[a] & found[b])}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", default=str(DEV_PROBLEMS))
    parser.add_argument("--repeat", type=int, default=2, help="plan every problem this many times (more work per start-up)")
    parser.add_argument("--rounds", type=int, default=3, help="run the three configurations in turn this many times (medians)")
    parser.add_argument("--skip-store", action="store_true", help="leave out the PostgreSQL part")
    args = parser.parse_args()
    files = [str(f) for f in problem_files(Path(args.problems))] * args.repeat
    print(f"machine: {os.cpu_count()} cores, shared; {_load()}")
    _tail(files[: len(files) // args.repeat], args.repeat)
    _throughput(files, args.rounds)
    _kill(files[: len(files) // args.repeat])
    if not args.skip_store:
        _store()


if __name__ == "__main__":
    main()
