"""armopt.plan on MotionBenchMaker problems: validated success, plan time, path length, iterations.

    python benchmarks/mbm.py [--problems DIR] [--goal joints|pose] [--limit N] [--qp-solver NAME]

Success is armopt's own independent validation (exact continuous collision check of the waypoint
path and of the timed trajectory, joint limits, goal within 1e-3 rad or 5 mm / 0.05 rad), re-checked
here: the script runs ``check_path`` and ``check_trajectory`` again on every successful result and
counts a plan as a success only if both pass. One core; medians and p95 over problems.

Peer: Tesseract's TrajOpt via ``tesseract-robotics-nanobind`` when it imports. On Debian 12 it does
not: its libraries need GLIBCXX_3.4.31 (GCC 13's libstdc++; Debian 12 ships GCC 12's, and Debian 13's
needs glibc 2.38, this system has 2.36). The script says so and runs armopt alone.

Problems outside the dev sets: ``benchmarks/mbm_import.py`` writes MotionBenchMaker problems 11-100
of each scene (Baxter 11-600) to ``/tmp/armopt_mbm/<robot>_11-<last>``; pass one as ``--problems``.
The Panda's 630 informed several defaults, so they are not held out; the UR5's, Fetch's and Baxter's
are (README "Problem sets"): run them once, to report a figure.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from dataclasses import replace

import numpy as np
from _common import DEV_PROBLEMS, pin_to_one_core, selected_problems, verified

import armopt
from armopt.sco.qp import DEFAULT_SOLVER


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", default=str(DEV_PROBLEMS))
    parser.add_argument("--goal", choices=["joints", "pose"], default="joints")
    parser.add_argument("--limit", type=int, default=0, help="first N problems per scene (0: all)")
    parser.add_argument("--match", action="append", default=[], help="only problems whose path contains this (repeatable), e.g. cage/0003")
    parser.add_argument("--verbose", action="store_true", help="one line per problem")
    parser.add_argument(
        "--qp-solver", default=DEFAULT_SOLVER, help=f"the SQP's QP backend: {DEFAULT_SOLVER} (default), osqp, or another qpsolvers name"
    )
    args = parser.parse_args()
    pin_to_one_core()
    try:
        from tesseract_robotics import tesseract_environment  # noqa: F401  (the native part)

        print("tesseract-robotics-nanobind imports, but its TrajOpt comparison is not wired in this script yet")
    except Exception as exc:
        print(f"peer Tesseract TrajOpt (tesseract-robotics-nanobind): not available here ({type(exc).__name__}: {str(exc)[:120]})")
    files = selected_problems(args.problems, args.match, args.limit)
    rows = defaultdict(list)
    failures = []
    defaults = armopt.PlanOptions()
    options = replace(defaults, sqp=replace(defaults.sqp, qp_solver=args.qp_solver))
    for f in files:
        p = armopt.load_problem(f)
        checker = armopt.CollisionChecker(p.robot, p.scene)
        t0 = time.perf_counter()
        r = armopt.plan(p.robot, p.scene, p.start, p.goal(args.goal), options, checker=checker)
        dt = time.perf_counter() - t0
        ok = verified(checker, p, r, args.goal)  # re-checked independently of the planner's own verdict
        if not ok:
            failures.append((p.id, r.status.value, r.message))
        rows[f.parent.parent.name + "/" + f.parent.name].append(
            (ok, dt, r.diagnostics.path_length if ok else np.nan, r.diagnostics.iterations, len(r.diagnostics.attempts), r.duration)
        )
        if args.verbose:
            print(
                f"  {p.id:40} {r.status.value:18} {dt * 1e3:7.0f} ms  {r.diagnostics.iterations:3d} QPs  {len(r.diagnostics.attempts)} inits  "
                f"last: {r.diagnostics.attempts[-1].init if r.diagnostics.attempts else '-'}  {r.diagnostics.timing}"
            )
    print(f"armopt {armopt.__version__}: plan with {args.goal} goals, QP backend {args.qp_solver}, one core")
    print(f"{'scene':28} {'n':>3} {'success':>8} {'median':>8} {'p95':>8} {'path [rad]':>10} {'QPs':>5} {'inits':>5} {'duration':>8}")
    allr = []
    for scene, rs in sorted(rows.items()):
        a = np.array(rs, dtype=float)
        allr.append(a)
        print(
            f"{scene:28} {len(a):3d} {a[:, 0].mean() * 100:7.1f}% {np.median(a[:, 1]) * 1e3:6.0f}ms {np.percentile(a[:, 1], 95) * 1e3:6.0f}ms "
            f"{np.nanmean(a[:, 2]):10.2f} {np.median(a[:, 3]):5.0f} {np.mean(a[:, 4]):5.2f} {np.nanmedian(np.where(a[:, 0] > 0, a[:, 5], np.nan)):7.2f}s"
        )
    a = np.vstack(allr)
    print(
        f"{'ALL':28} {len(a):3d} {a[:, 0].mean() * 100:7.1f}% {np.median(a[:, 1]) * 1e3:6.0f}ms {np.percentile(a[:, 1], 95) * 1e3:6.0f}ms "
        f"{np.nanmean(a[:, 2]):10.2f} {np.median(a[:, 3]):5.0f} {np.mean(a[:, 4]):5.2f} {np.nanmedian(np.where(a[:, 0] > 0, a[:, 5], np.nan)):7.2f}s"
    )
    print("mean path length is over successful plans (VAMP's RRT-Connect after simplification: 5.18 rad on the full 700).")
    for pid, status, msg in failures:
        print(f"  FAILED {pid}: {status}: {msg}")


if __name__ == "__main__":
    main()
