"""Time per full-trajectory collision evaluation (discrete + swept) on the MotionBenchMaker dev scenes.

    python benchmarks/collision.py [--problems DIR] [--waypoints 30] [--repeats 15]

For every problem, three 30-waypoint trajectories are evaluated: the straight joint-space line from
start to goal (it crosses obstacles, so many pairs are close: the worst case), a short clear motion
around the start, and the planner's own validated result resampled to 30 waypoints along its path
(what the optimizer evaluates near convergence: close to obstacles, ~2 cm). Printed per scene: median time of
``trajectory_distances`` (discrete + swept), of discrete alone, pairs sent to the narrow phase, time
per pair, the same with two swept hulls per segment (``substeps=2``, what the optimizer evaluates),
and the exact continuous check (``check_path``).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numpy as np
from _common import DEV_PROBLEMS, pin_to_one_core, problem_files

import armopt


def _median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", default=str(DEV_PROBLEMS))
    parser.add_argument("--waypoints", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    pin_to_one_core()
    rows = defaultdict(list)
    for f in problem_files(args.problems):
        p = armopt.load_problem(f)
        checker = armopt.CollisionChecker(p.robot, p.scene)
        scene = f.parent.name
        line = np.linspace(p.start, p.goal_joints, args.waypoints)
        rng = np.random.default_rng(0)
        wiggle = p.start + 0.05 * np.sin(np.linspace(0, np.pi, args.waypoints))[:, None] * rng.normal(size=p.robot.n)
        cases = [("line", line), ("near-start", wiggle)]
        plan = armopt.plan(p.robot, p.scene, p.start, armopt.JointGoal(p.goal_joints), checker=checker)
        if plan.success:
            W = plan.waypoints
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(W, axis=0), axis=1))])
            u = np.linspace(0.0, s[-1], args.waypoints)
            cases.append(("planned", np.stack([np.interp(u, s, W[:, j]) for j in range(W.shape[1])], axis=1)))
        for kind, Q in cases:
            td = checker.trajectory_distances(Q)
            full = _median_time(lambda Q=Q, checker=checker: checker.trajectory_distances(Q), args.repeats)
            disc = _median_time(lambda Q=Q, checker=checker: checker.trajectory_distances(Q, swept=False), args.repeats)
            exact = _median_time(lambda Q=Q, checker=checker: checker.check_path(Q), max(3, args.repeats // 3))
            halves = _median_time(lambda Q=Q, checker=checker: checker.trajectory_distances(Q, substeps=2), args.repeats)
            rows[(scene, kind)].append((full, disc, td.pairs_evaluated, exact, len(checker.obstacle_names), halves))
    print(f"armopt {armopt.__version__}: {args.waypoints}-waypoint Panda trajectories, one core, medians over problems")
    print(
        f"{'scene':18} {'trajectory':11} {'disc+swept':>11} {'discrete':>9} {'pairs':>6} {'µs/pair':>8} {'2 hulls':>9} {'exact path':>11} {'obst':>5}"
    )
    for kind in ("line", "near-start", "planned"):
        allrows = []
        for (scene, k), rs in sorted(rows.items()):
            if k != kind:
                continue
            a = np.array(rs)
            allrows.append(a)
            full, disc, pairs, exact, obs, halves = np.median(a, axis=0)
            per_pair = full / max(pairs, 1) * 1e6
            print(
                f"{scene:18} {kind:11} {full * 1e3:9.2f}ms {disc * 1e3:7.2f}ms {pairs:6.0f} {per_pair:8.1f} {halves * 1e3:7.2f}ms "
                f"{exact * 1e3:9.2f}ms {obs:5.0f}"
            )
        if not allrows:
            continue
        a = np.vstack(allrows)
        print(
            f"{'ALL':18} {kind:11} {np.median(a[:, 0]) * 1e3:9.2f}ms {np.median(a[:, 1]) * 1e3:7.2f}ms {np.median(a[:, 2]):6.0f} "
            f"{np.median(a[:, 0] / np.maximum(a[:, 2], 1)) * 1e6:8.1f} {np.median(a[:, 5]) * 1e3:7.2f}ms {np.median(a[:, 3]) * 1e3:9.2f}ms"
            f"   (max disc+swept {a[:, 0].max() * 1e3:.2f} ms)"
        )


if __name__ == "__main__":
    main()
