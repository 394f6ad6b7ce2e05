"""Where one plan's time goes: per-stage medians of armopt.plan over a problem set, on one core.

    python benchmarks/profile_plan.py --problems ../shared/bench/mbm/ur5_dev [--limit N] [--match cage/0003]

Every stage is a wrapped function (the planner's own, the SQP's, the collision checker's, the QP backend's):
its *exclusive* time (its own, less the wrapped stages it called) is summed per plan under the
chain of stages that called it, e.g. ``plan > sqp > collision rows > jacobians``. The table prints,
per stage, the median over problems of its inclusive time per plan (its own and everything below
it), the mean, its share of the summed plan time, and the calls per plan. The stages of the plan
are: screen (start/goal), goals (IK), sqp (the optimization: FK, broad phase, narrow phase, the
collision rows' Jacobians, QP assembly, the PIQP or OSQP solve, merit), rrt, validate (the exact
check of the waypoint path) and timing (spline fits and the exact check of the timed motion).

A stage missing from the code being profiled is skipped, so the same script profiles another
checkout (``/work/main/.venv/bin/python benchmarks/profile_plan.py``): figures side by side. The
wrappers cost about a microsecond a call, so the plan times here are a little above mbm.py's.
The first line also gives the median CPU time per plan (the process's own): on this shared 2-core
machine it moves far less with the other processes' load than the wall clock does.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import time
from collections import defaultdict

import numpy as np
from _common import DEV_PROBLEMS, pin_to_one_core, selected_problems

import armopt
from armopt import planner

#: (module, attribute path, stage label). A stage called inside itself is one stage.
STAGES = [
    ("armopt.planner", "plan", "plan"),
    ("armopt.planner", "_screen_start", "screen"),
    ("armopt.planner", "_goals", "goals"),
    ("armopt.planner", "solve_ik", "ik"),
    ("armopt.planner", "rrt_connect", "rrt"),
    ("armopt.planner", "_optimize", "sqp"),
    ("armopt.planner", "_validate", "validate"),
    ("armopt.planner", "_time", "timing"),
    ("armopt.planner", "cubic_spline", "spline fit"),
    ("armopt.planner", "point_to_point", "trapezoid fit"),
    ("armopt.sco.optimizer", "TrajectoryProblem.merit", "merit"),
    ("armopt.sco.optimizer", "TrajectoryProblem.max_violations", "violations"),
    ("armopt.sco.optimizer", "TrajectoryProblem.__init__", "problem setup"),
    ("armopt.sco.terms", "CollisionTerm.convex", "collision rows"),
    ("armopt.sco.terms", "CollisionTerm._gradients", "jacobians"),
    ("armopt.sco.qp", "ConvexQP.__init__", "qp assembly"),
    ("armopt.sco.qp", "ConvexQP.solve", "qp solve"),
    ("armopt.sco.qp", "ConvexQP.model", "qp model"),
    ("armopt.sco.qp", "ConvexQP._solve_piqp", "piqp"),
    ("osqp.interface", "OSQP.setup", "osqp setup"),
    ("osqp.interface", "OSQP.update", "osqp update"),
    ("osqp.interface", "OSQP.solve", "osqp solve"),
    ("armopt.kinematics", "KinematicChain.joint_poses", "fk"),
    ("armopt.collision.model", "CollisionModel.link_poses", "fk"),
    ("armopt.collision.checker", "CollisionChecker.trajectory_distances", "distances"),
    ("armopt.collision.checker", "CollisionChecker.in_collision", "in_collision"),
    ("armopt.collision.checker", "CollisionChecker.check_path", "check path"),
    ("armopt.collision.checker", "CollisionChecker.check_trajectory", "check trajectory"),
    ("armopt.collision.narrow_phase", "sphere_bounds", "broad phase"),
    ("armopt.collision.narrow_phase", "swept_bounds", "broad phase"),
    ("armopt.collision.narrow_phase", "NarrowPhase.discrete", "narrow discrete"),
    ("armopt.collision.narrow_phase", "NarrowPhase.swept", "narrow swept"),
    ("armopt.collision.narrow_phase", "NarrowPhase.body_obstacle", "coal pieces"),
    ("armopt.collision.narrow_phase", "NarrowPhase.body_body", "coal pieces"),
    ("armopt.collision.narrow_phase", "NarrowPhase.exact", "exact geometry"),
    ("armopt.collision.path_check", "PathValidator.probe", "probe kernel"),
    ("armopt.collision.path_check", "PathValidator.refine", "refine"),
    ("armopt.collision.path_check", "PathValidator.confirm", "confirm"),
    ("armopt.collision.path_check", "ck.step_radii", "step radii"),
]


class Profile:
    """Exclusive time and calls per chain of stages, for the plan being run."""

    def __init__(self):
        self.stack: list[str] = []
        self.child = [0.0]  # per open frame: time spent in wrapped stages it called
        self.reset()

    def reset(self):
        self.excl: dict[tuple, float] = defaultdict(float)
        self.calls: dict[tuple, int] = defaultdict(int)

    def wrap(self, fn, label):
        prof = self

        @functools.wraps(fn)
        def wrapped(*args, **kwargs):
            if prof.stack and prof.stack[-1] == label:
                return fn(*args, **kwargs)  # recursion or an alias: one stage
            prof.stack.append(label)
            prof.child.append(0.0)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                key = tuple(prof.stack)
                prof.excl[key] += dt - prof.child.pop()
                prof.calls[key] += 1
                prof.stack.pop()
                prof.child[-1] += dt

        return wrapped


def install(prof: Profile) -> list[str]:
    """Wrap every stage the code has; the labels of those it lacks."""
    missing = []
    for mod_name, path, label in STAGES:
        try:
            owner = importlib.import_module(mod_name)
            *parents, attr = path.split(".")
            for p in parents:
                owner = getattr(owner, p)
            fn = owner.__dict__[attr] if isinstance(owner, type) else getattr(owner, attr)
        except (ImportError, AttributeError, KeyError):
            missing.append(f"{mod_name}:{path}")
            continue
        setattr(owner, attr, prof.wrap(fn, label))
    return missing


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", default=str(DEV_PROBLEMS))
    parser.add_argument("--goal", choices=["joints", "pose"], default="joints")
    parser.add_argument("--limit", type=int, default=0, help="first N problems per scene (0: all)")
    parser.add_argument("--match", action="append", default=[], help="only problems whose path contains this (repeatable)")
    parser.add_argument("--min-share", type=float, default=0.2, help="hide stages below this share of plan time [%%]")
    args = parser.parse_args()
    pin_to_one_core()
    prof = Profile()
    missing = install(prof)
    files = selected_problems(args.problems, args.match, args.limit)
    per_plan: list[tuple[dict, dict]] = []
    totals, cpu, ok, qps = [], [], 0, []
    for f in files:
        p = armopt.load_problem(f)
        checker = armopt.CollisionChecker(p.robot, p.scene)
        prof.reset()
        t0, c0 = time.perf_counter(), time.process_time()
        r = planner.plan(p.robot, p.scene, p.start, p.goal(args.goal), checker=checker)  # the wrapped one
        totals.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        ok += r.success
        qps.append(r.diagnostics.iterations)
        per_plan.append((dict(prof.excl), dict(prof.calls)))
    # Inclusive time per chain: its own and every chain below it.
    keys = sorted({k for e, _ in per_plan for k in e})
    incl = np.zeros((len(per_plan), len(keys)))
    calls = np.zeros((len(per_plan), len(keys)))
    for i, (e, c) in enumerate(per_plan):
        for j, k in enumerate(keys):
            incl[i, j] = sum(v for kk, v in e.items() if kk[: len(k)] == k)
            calls[i, j] = c.get(k, 0)
    total = float(np.sum(totals))
    print(f"armopt {armopt.__version__} at {armopt.__file__}")
    print(
        f"{len(files)} problems from {args.problems}: success {ok}/{len(files)}, plan time median {np.median(totals) * 1e3:.1f} ms, "
        f"mean {np.mean(totals) * 1e3:.1f} ms, QPs median {np.median(qps):.0f}; CPU time per plan median {np.median(cpu) * 1e3:.1f} ms "
        "(this process's own: less sensitive to the other processes on the core than the wall clock)"
    )
    if missing:
        print("not in this code (skipped):", ", ".join(missing))
    print(f"{'stage (inclusive, per plan)':58} {'median':>9} {'mean':>9} {'share':>6} {'calls':>7}")
    for j, k in enumerate(keys):
        share = incl[:, j].sum() / total * 100
        if share < args.min_share:
            continue
        name = "  " * (len(k) - 1) + k[-1]
        print(
            f"{name:58} {np.median(incl[:, j]) * 1e3:7.2f}ms {np.mean(incl[:, j]) * 1e3:7.2f}ms {share:5.1f}% {np.mean(calls[:, j]):7.1f}"
        )
    # Leaves summed over every chain they appear in (exclusive): what the time is spent doing.
    by_label: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(len(per_plan)))
    for i, (e, _) in enumerate(per_plan):
        for k, v in e.items():
            by_label[k[-1]][i] += v
    print(f"\n{'exclusive, wherever called':58} {'median':>9} {'mean':>9} {'share':>6}")
    for label, v in sorted(by_label.items(), key=lambda kv: -kv[1].sum()):
        share = v.sum() / total * 100
        if share >= args.min_share:
            print(f"{label:58} {np.median(v) * 1e3:7.2f}ms {np.mean(v) * 1e3:7.2f}ms {share:5.1f}%")


if __name__ == "__main__":
    main()
