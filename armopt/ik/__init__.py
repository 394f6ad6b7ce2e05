"""Inverse kinematics: Levenberg–Marquardt, Gauss–Newton and gradient descent; multi-seed,
collision-aware, and batched across targets.

>>> result = armopt.solve_ik(robot, T_world_target, frame="panda_grasptarget", method="lm")
>>> result.success, result.q
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from armopt import schema
from armopt._validate import check_robot
from armopt.errors import InvalidInputError
from armopt.ik import multi
from armopt.ik.batch import BatchIKResult, solve_batch
from armopt.ik.seeds import seed_table
from armopt.ik.solvers import DEFAULT_ITERATIONS, IKOptions, Method, PoseProblem, SeedResult
from armopt.ik.target import PoseTarget, left_jacobian_inverse, pose_errors, residual_and_jacobian
from armopt.schema import Vector

#: Stored configurations tried as seeds (nearest first) before random ones.
NEAREST_SEEDS = 4


class IKStatus(str, Enum):
    """Why an IK solve ended."""

    SUCCESS = "success"
    NOT_CONVERGED = "not_converged"  # no seed reached the tolerances: unreachable, or budget too small
    IN_COLLISION = "in_collision"  # seeds converged, but every solution was in collision


@dataclass
class IKResult:
    """Outcome of :func:`solve_ik`.

    Attributes:
        success: a solution within the tolerances (and collision-free, with a scene) was found.
        q: the first solution, or the best configuration found when ``success`` is False.
        position_error: [m] of ``q``; orientation_error: [rad] of ``q`` (free components excluded).
        iterations: solver iterations over all seeds; attempts: seeds tried.
        method: the method used; status: an :class:`IKStatus`.
        solutions: up to ``n_solutions`` distinct solutions (``q`` is the first).
        time: wall time [s].
    """

    __pydantic_config__ = schema.LENIENT  # JSON: armopt.schema.dump_json / load (arrays as lists of floats)

    success: bool
    q: Vector
    position_error: float
    orientation_error: float
    iterations: int
    method: str
    status: IKStatus
    attempts: int = 1
    solutions: list[Vector] = field(default_factory=list)
    time: float = 0.0


def solve_ik(
    robot,
    target,
    frame: str | list[str | None] | None = None,
    method: Method | str = Method.LM,
    q0=None,
    scene=None,
    *,
    n_solutions: int = 1,
    weights=None,
    options: IKOptions | None = None,
    rng: np.random.Generator | int | None = 0,
) -> IKResult:
    """Joint configurations that put ``frame`` at ``target``.

    Args:
        robot: an :class:`armopt.Robot`.
        target: ``T_world_target`` (4×4) or ``(position, quaternion_wxyz)``; a quaternion within
            1 % of unit norm is normalized, any other is rejected.
        frame: the frame to place (default: the robot's tip link); a list of frames places each
            at its own target at once (``target`` then a list of as many targets; see
            :mod:`armopt.ik.multi`), e.g. both grippers of a two-armed group.
        method: ``"lm"``, ``"gauss_newton"`` or ``"gradient"``.
        q0: the first seed (default: the stored configuration whose pose is nearest the target);
            later seeds are the next-nearest stored ones, then random.
        scene: if given, solutions in collision with it (or self-colliding) are rejected.
        n_solutions: how many distinct solutions to collect.
        weights: (6,) weights of position and orientation error components in the target frame
            (see :class:`armopt.ik.PoseTarget`); e.g. ``[1, 1, 1, 0, 0, 0]`` for position only,
            ``[1, 1, 1, 1, 1, 0]`` for a free yaw about the target's z axis; with a list of frames,
            a list of one (6,) per frame may be given.
        options: :class:`IKOptions` (tolerances, budgets).
        rng: seed or generator for the random restarts.

    Returns:
        An :class:`IKResult`; an unreachable target gives ``success=False`` with the best
        configuration found, never an exception.

    Raises:
        InvalidInputError: malformed target, weights or q0; unknown method.
        UnknownNameError: unknown frame.
    """
    t0 = time.perf_counter()
    check_robot(robot)
    opts = options or IKOptions()
    try:
        meth = Method(method)
    except ValueError:
        raise InvalidInputError(f"method must be one of {[m.value for m in Method]}; got {method!r}") from None
    if not isinstance(n_solutions, int) or n_solutions < 1:
        raise InvalidInputError(f"n_solutions must be a positive integer; got {n_solutions!r}")
    several = isinstance(frame, (list, tuple))
    if isinstance(frame, (list, tuple)):
        if not isinstance(target, (list, tuple)) or len(target) != len(frame) or not frame:
            raise InvalidInputError(f"with a list of {len(frame)} frames, target must be a list of as many targets")
        per_frame = isinstance(weights, (list, tuple)) and len(weights) == len(frame) and all(np.ndim(w) == 1 for w in weights)
        poses = [PoseTarget.make(t, w) for t, w in zip(target, weights if per_frame else [weights] * len(target))]
        fids = [robot.frame_id(f) for f in frame]
        if len(set(fids)) < len(fids):
            raise InvalidInputError(f"frames must be distinct; got {list(frame)}")
        pose, fid = poses[0], fids[0]
    else:
        pose = PoseTarget.make(target, weights)
        fid = robot.frame_id(frame)
    near = seed_table(robot, fid).nearest(pose.T_world_target, k=NEAREST_SEEDS)
    if q0 is not None:
        first = robot.check_configuration(q0, "q0")
        if first.ndim != 1:
            raise InvalidInputError(f"q0 must be one configuration of shape ({robot.n},)")
        near = np.vstack([first, near])
    checker = None
    if scene is not None:
        from armopt.collision import CollisionChecker

        checker = scene if isinstance(scene, CollisionChecker) else CollisionChecker(robot, scene)
    problem = PoseProblem(robot, fid, pose, opts)
    problem.max_iterations = opts.max_iterations or DEFAULT_ITERATIONS[meth.value]
    if several:
        problems = [problem] + [PoseProblem(robot, f, p, opts) for f, p in zip(fids[1:], poses[1:])]
        for p in problems[1:]:
            p.max_iterations = problem.max_iterations
    gen = np.random.default_rng(rng)
    best: SeedResult | None = None
    solutions: list[np.ndarray] = []
    iterations, collided = 0, 0
    attempts = 0
    for attempts in range(1, opts.max_attempts + 1):
        seed = near[attempts - 1] if attempts <= len(near) else gen.uniform(robot.lower, robot.upper)
        if several:
            q, ok, cost, pe, oe, it = multi.polish(robot, problems, multi.combine(robot, problems, fids, meth, seed), opts)
            res = SeedResult(q, ok, cost, pe, oe, it)
        else:
            res = problem.solve(meth, seed)
        iterations += res.iterations
        if best is None or res.cost < best.cost:
            best = res
        if not res.converged:
            continue
        if checker is not None and checker.in_collision(res.q):
            collided += 1
            continue
        if all(np.max(np.abs(res.q - s)) > opts.distinct for s in solutions):
            solutions.append(res.q)
            if len(solutions) == 1:
                first = res
            if len(solutions) >= n_solutions:
                break
    if solutions:
        return IKResult(
            True,
            solutions[0],
            first.position_error,
            first.orientation_error,
            iterations,
            meth.value,
            IKStatus.SUCCESS,
            attempts,
            solutions,
            time.perf_counter() - t0,
        )
    if best is None:
        raise InvalidInputError(f"options.max_attempts must be an integer >= 1; got {opts.max_attempts!r}")
    status = IKStatus.IN_COLLISION if collided else IKStatus.NOT_CONVERGED
    return IKResult(
        False, best.q, best.position_error, best.orientation_error, iterations, meth.value, status, attempts, [], time.perf_counter() - t0
    )


__all__ = [
    "BatchIKResult",
    "IKOptions",
    "IKResult",
    "IKStatus",
    "Method",
    "PoseTarget",
    "left_jacobian_inverse",
    "pose_errors",
    "residual_and_jacobian",
    "solve_batch",
    "solve_ik",
]
