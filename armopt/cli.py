"""The ``armopt`` command."""

from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np


def _demo(args: argparse.Namespace) -> int:
    """Load a bundled robot and scene and print collision figures."""
    from armopt import CollisionChecker, load_problem
    from armopt.assets import scene_path

    problem = load_problem(scene_path(args.scene))
    robot, scene = problem.robot, problem.scene
    checker = CollisionChecker(robot, scene)
    print(f"robot   {robot.name}: {robot.n} joints {robot.joint_names}")
    print(f"scene   {args.scene}: {len(scene)} obstacles {scene.names}")
    print(f"bodies  {len(checker.link_names)} links, {len(checker.self_pairs)} self-collision pairs")
    for label, q in (("start", problem.start), ("goal", problem.goal_joints)):
        print(f"{label:7} min distance {checker.min_distance(q) * 1000:7.1f} mm, in collision: {checker.in_collision(q)}")
    line = np.linspace(problem.start, problem.goal_joints, args.waypoints)
    check = checker.check_path(line)
    verdict = (
        "collision-free"
        if check.collision_free
        else f"collides on segment {check.segment} ({check.bodies[0]} – {check.bodies[1]})"
        if check.bodies
        else "undecided"
    )
    print(f"line    straight joint-space line start → goal: {verdict}")
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        dist = checker.trajectory_distances(line)
        times.append(time.perf_counter() - t0)
    print(
        f"eval    {args.waypoints} waypoints, discrete + swept: median {np.median(times) * 1e3:.2f} ms, "
        f"{dist.pairs_evaluated} narrow-phase pairs, {len(dist.discrete)} + {len(dist.swept)} within {checker.max_distance} m"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="armopt", description="armopt: trajectory optimization for robot arms")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level to stderr")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="load the bundled robot and scene and print collision figures")
    demo.add_argument("--scene", default="table", help="a bundled scene (table, shelf, ur5e_table)")
    demo.add_argument("--waypoints", type=int, default=30)
    demo.add_argument("--repeats", type=int, default=20)
    demo.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr)
    from armopt.errors import ArmoptError

    try:
        return int(args.func(args))
    except ArmoptError as exc:
        print(f"armopt: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
