"""The SQP's QP backends side by side: the same problems planned with each, alternating per problem.

    python benchmarks/qp_backends.py [--problems ../shared/bench/mbm/ur5_dev] [--backends piqp,osqp] [--limit N]

Each problem is planned once per backend, one right after the other, so the machine's load moves
both alike. Per backend it prints: verified successes (the exact check of the waypoints and of the
timed trajectory, as benchmarks/mbm.py), the QP solves and their CPU time (the process's own,
``ConvexQP.solve``), the median plan (wall clock and CPU), and, over the problems every backend
solved, the mean path length [rad] and mean timed duration [s] — then each figure's ratio to the
first backend's.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from _common import DEV_PROBLEMS, pin_to_one_core, selected_problems, verified

import armopt
from armopt.sco import qp as qp_module


class _SolveClock:
    """CPU time and count of ConvexQP.solve calls (wrapped once, read per plan)."""

    def __init__(self) -> None:
        self.seconds, self.calls = 0.0, 0
        solve = qp_module.ConvexQP.solve

        def timed(qp, trust):
            t = time.process_time()
            try:
                return solve(qp, trust)
            finally:
                self.seconds += time.process_time() - t
                self.calls += 1

        qp_module.ConvexQP.solve = timed  # type: ignore[method-assign]

    def take(self) -> tuple[float, int]:
        out = (self.seconds, self.calls)
        self.seconds, self.calls = 0.0, 0
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", default=str(DEV_PROBLEMS))
    parser.add_argument("--backends", default="piqp,osqp", help="comma-separated qp_solver names; ratios are to the first")
    parser.add_argument("--limit", type=int, default=0, help="first N problems per scene (0: all)")
    parser.add_argument("--match", action="append", default=[], help="only problems whose path contains this (repeatable)")
    parser.add_argument("--verbose", action="store_true", help="one line per problem and backend")
    args = parser.parse_args()
    pin_to_one_core()
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    for b in backends:
        qp_module.check_solver(b)
    clock = _SolveClock()
    defaults = armopt.PlanOptions()
    options = {b: replace(defaults, sqp=replace(defaults.sqp, qp_solver=b)) for b in backends}
    files = selected_problems(args.problems, args.match, args.limit)
    rows: dict[str, list[tuple]] = {b: [] for b in backends}
    warm = armopt.load_problem(files[0])
    for b in backends:  # compile and load once before anything is timed
        armopt.plan(warm.robot, warm.scene, warm.start, warm.goal("joints"), options[b])
    for f in files:
        p = armopt.load_problem(f)
        checker = armopt.CollisionChecker(p.robot, p.scene)
        for b in backends:
            clock.take()
            w, c = time.perf_counter(), time.process_time()
            r = armopt.plan(p.robot, p.scene, p.start, p.goal("joints"), options[b], checker=checker)
            wall, cpu = time.perf_counter() - w, time.process_time() - c
            qp_cpu, solves = clock.take()
            ok = verified(checker, p, r)
            duration = r.trajectory.duration if ok else np.nan
            rows[b].append((ok, wall, cpu, qp_cpu, solves, r.diagnostics.path_length if ok else np.nan, duration))
            if args.verbose:
                print(
                    f"  {p.id:40} {b:8} {r.status.value:12} {'verified' if ok else 'FAILED':8} {wall * 1e3:7.0f} ms (CPU {cpu * 1e3:.0f}) {solves:4d} QPs {len(r.diagnostics.attempts):3d} inits",
                    flush=True,
                )
    print(
        f"armopt {armopt.__version__}: {len(files)} problems from {args.problems}, joint goals, one core, backends alternating per problem"
    )
    both = np.all([[row[0] for row in rows[b]] for b in backends], axis=0)
    header = f"{'backend':10} {'success':>9} {'QP solves':>9} {'ms/QP':>6} {'QP share':>8} {'median plan':>11} {'median CPU':>10} {'path*':>7} {'duration*':>9}"
    print(header)
    figures = {}
    for b in backends:
        a = np.array(rows[b], dtype=float)
        ok, wall, cpu, qp_cpu, solves, length, duration = a.T
        figures[b] = (
            ok.sum(),
            solves.sum(),
            1e3 * qp_cpu.sum() / max(solves.sum(), 1),
            qp_cpu.sum() / cpu.sum(),
            1e3 * np.median(wall),
            1e3 * np.median(cpu),
            np.mean(length[both]),
            np.mean(duration[both]),
        )
        f_ = figures[b]
        print(
            f"{b:10} {int(f_[0]):>4}/{len(files):<4} {int(f_[1]):>9} {f_[2]:6.2f} {100 * f_[3]:7.1f}% {f_[4]:9.0f}ms {f_[5]:8.0f}ms {f_[6]:7.3f} {f_[7]:8.3f}s"
        )
    first = figures[backends[0]]
    for b in backends[1:]:
        ratio = [x / y if y else np.nan for x, y in zip(figures[b], first)]
        print(
            f"{b}/{backends[0]}: QP solves {ratio[1]:.2f}, ms per QP {ratio[2]:.2f}, median plan {ratio[4]:.2f}, "
            f"median CPU {ratio[5]:.2f}, path {ratio[6]:.3f}, duration {ratio[7]:.3f}"
        )
    print(f"* path [rad] and duration [s]: means over the {int(both.sum())} problems every backend solved")


if __name__ == "__main__":
    main()
