"""The planning pipeline: initializations → SCO → independent validation → time parameterization.

``armopt.plan(robot, scene, start, goal)`` returns a :class:`PlanResult` whose ``success`` is True
only when an exact continuous collision check of the motion (the joint-space path through the
waypoints *and* the timed trajectory the controller will execute), the joint limits and the goal
all pass — independently of the optimizer's own linearized model.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Annotated

import numpy as np
from pydantic import Field, computed_field

from armopt import schema, tasks
from armopt._validate import as_positive_vector, positive_float
from armopt.attached import robot_with
from armopt.collision import CONTACT_TOLERANCE, CollisionChecker, PathCheck
from armopt.errors import InvalidInputError
from armopt.ik import IKOptions, solve_ik
from armopt.ik.target import pose_errors
from armopt.schema import Clearance, JointVector, Matrix, Measured, Name, OrientationTolerance, PositionTolerance, Quaternion, Vec3
from armopt.sco import (
    CollisionTerm,
    JointAccelerationCost,
    JointVelocityCost,
    Layout,
    OptResult,
    PoseGoalTerm,
    SQPParameters,
    TrajectoryProblem,
    optimize,
)
from armopt.sco.qp import check_solver
from armopt.timing import (
    Payload,
    TimedTrajectory,
    TimingError,
    cubic_spline,
    default_jerk_limits,
    dynamics_model,
    jerk_limited,
    point_to_point,
    torque_limited,
)
from armopt.transforms import pose_to_matrix


@dataclass(frozen=True)
class JointGoal:
    """Reach the configuration ``q`` (within ``tolerance`` [rad] per joint)."""

    __pydantic_config__ = schema.STRICT

    q: JointVector
    tolerance: Annotated[float, Field(gt=0, le=1)] = 1e-3


@dataclass(frozen=True)
class PoseGoal:
    """Bring ``frame`` to a pose, within ``position_tolerance`` [m] and ``orientation_tolerance`` [rad].

    A scalar tolerance bounds the error's norm; three numbers bound each axis of the goal frame
    (R_goal⁻¹(p − p_goal) and log(R_goal⁻¹ R), as :class:`armopt.PoseConstraint`), ``inf`` freeing
    one: ``orientation_tolerance=(0.05, 0.05, inf)`` leaves the yaw about the tool axis free (IK
    then solves with that component's weight 0).
    """

    __pydantic_config__ = schema.STRICT

    frame: Annotated[Name | None, Field(default=None, description="a robot frame (null: the tip link)")]
    position: Vec3
    quaternion_wxyz: Quaternion = (1.0, 0.0, 0.0, 0.0)
    position_tolerance: PositionTolerance = 0.005
    orientation_tolerance: OrientationTolerance = 0.05


class PoseGoalMode(str, Enum):
    FIXED_IK = "fixed_ik"  # each collision-free IK solution in turn is a hard joint goal
    CONSTRAINT = "constraint"  # the last waypoint is free; the pose error is an ℓ1 constraint with tolerance


#: IK seeds a pose goal may use to find a collision-free solution (in 630 MotionBenchMaker problems
#: outside the dev set, three goals needed 61–141: their arm sits in a narrow pocket of the scene).
IK_ATTEMPTS = 250
#: How far [rad or m] a start may sit outside its joint limits and still be planned from (as given:
#: the motion must begin exactly there), and how far any waypoint or the timed motion may stray:
#: MotionBenchMaker's Fetch starts and goals at ±π sit 2.7e-6 rad outside its ±3.14159 roll limits.
#: A joint goal may be outside by its own tolerance; it is then clamped.
LIMIT_TOLERANCE = 1e-5
#: Contact repairs per initialization: each inserts the configuration where the exact check found a
#: contact as a waypoint and optimizes again.
REPAIRS = 3


class TimeParameterization(str, Enum):
    SPLINE = "spline"  # C² cubic through the waypoints (validated; falls back to TRAPEZOID if it cuts a corner)
    TRAPEZOID = "trapezoid"  # stop at every waypoint, phase-synchronized: exactly the validated polyline
    JERK_LIMITED = "jerk_limited"  # jerk-limited spline, stops at corners (validated; falls back to jerk-limited stops at every waypoint)
    TORQUE_LIMITED = "torque_limited"  # TOPP-RA under the URDF's effort limits (validated; falls back to stops at every waypoint)
    NONE = "none"


@dataclass(frozen=True)
class PlanOptions:
    """Everything the planner can be told (each field has a default).

    Attributes:
        n_waypoints: T, waypoints including start and goal (TrajOpt used 11 for 7-DOF arms). 8:
            measured against 10 on the MotionBenchMaker problems (dev and 630 held out, joint and
            pose goals), the same or higher success (held-out joint goals 99.8 → 100 %), 1 % shorter
            paths, up to 9 % fewer QP solves and smaller QPs; contact repairs add waypoints where needed.
        d_safe: clearance the optimizer asks for [m]; d_check: pairs closer than this are linearized [m].
        collision_coeff: collision penalty coefficient [1/m].
        swept_substeps: swept hulls per segment in the optimizer's continuous term (2: measured on
            630 MotionBenchMaker problems outside the dev set, 99.0 % → 99.8 % success; a hull of a
            segment's two end poses misses the arc of a rotating link).
        velocity_cost, acceleration_cost: weights of Σ‖Δq‖² and Σ‖Δ²q‖² [1/rad²].
        max_initializations: straight line + via-point (+ IK-goal) initializations tried at most.
        ik_solutions: distinct IK solutions used as goals for a pose goal: the first (LM from the
            start) at once, the others only once the straight line to it has failed.
        pose_goal: a :class:`PoseGoalMode`: ``"fixed_ik"`` (default; measured on the dev problems,
            99 %+ vs 89 % with ``"constraint"``, whose free last waypoint loses to the collision terms
            in tight cages) or ``"constraint"``.
        sqp: the optimizer's :class:`SQPParameters` (TrajOpt's defaults, except that it stops once
            the model promises less than 1 % improvement: measured on the dev problems, same success
            and path length within 2 %, a third fewer QP solves; and it stops raising μ once a level
            cut the largest violation by less than 1 %: on 630 held-out problems, 21 % fewer QP
            solves, the same success and path length; typically a goal closer than d_safe to an
            obstacle, whose violation no μ can remove).
        time_parameterization: a :class:`TimeParameterization`.
        velocity_scaling, acceleration_scaling: fractions (0, 1] of the robot's limits for timing.
        jerk_limits: (n,) or scalar jerk limits for ``"jerk_limited"`` [rad/s³] (``None``:
            :func:`armopt.timing.default_jerk_limits` of the scaled acceleration limits).
        payload: an :class:`armopt.Payload` the arm carries, for ``"torque_limited"``.
        link_padding: ``{link: padding [m]}``: extra clearance those links keep from everything
            (their convex pieces grown by it, :func:`armopt.attached.robot_with`).
        time_limit: wall-clock budget for the whole plan [s].
        seed: seed of the random via points and IK restarts.
    """

    __pydantic_config__ = schema.STRICT

    n_waypoints: Annotated[int, Field(ge=3, le=schema.MAX_PLAN_WAYPOINTS)] = 8
    d_safe: Annotated[float, Field(gt=0, le=1.0)] = 0.02
    d_check: Annotated[float, Field(gt=0, le=2.0)] = 0.06
    collision_coeff: Annotated[float, Field(gt=0, le=1e6)] = 20.0
    swept_substeps: Annotated[int, Field(ge=1, le=16)] = 2
    velocity_cost: Annotated[float, Field(ge=0, le=1e6)] = 1.0
    acceleration_cost: Annotated[float, Field(ge=0, le=1e6)] = 0.0
    max_initializations: Annotated[int, Field(ge=1, le=64)] = 8
    ik_solutions: Annotated[int, Field(ge=1, le=32)] = 4
    pose_goal: PoseGoalMode = PoseGoalMode.FIXED_IK
    sqp: SQPParameters = field(default_factory=lambda: SQPParameters(min_approx_improve_frac=0.01, min_violation_decrease=0.01))
    time_parameterization: TimeParameterization = TimeParameterization.SPLINE
    velocity_scaling: Annotated[float, Field(gt=0, le=1)] = 1.0
    acceleration_scaling: Annotated[float, Field(gt=0, le=1)] = 1.0
    jerk_limits: Annotated[
        Annotated[float, Field(ge=schema.MIN_RATE, le=schema.MAX_RATE)]
        | Annotated[tuple[Annotated[float, Field(ge=schema.MIN_RATE, le=schema.MAX_RATE)], ...], Field(max_length=schema.MAX_JOINTS)]
        | None,
        Field(description="[rad/s³], one or one per joint"),
    ] = None
    payload: Payload | None = None
    link_padding: Annotated[dict[Name, Annotated[float, Field(ge=0, le=1)]], Field(max_length=schema.MAX_LINKS)] = field(
        default_factory=dict
    )
    time_limit: Annotated[
        float, Field(ge=schema.MIN_TIME_LIMIT, le=schema.MAX_TIME_LIMIT, description="wall-clock budget of the plan [s]")
    ] = 10.0
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0


class PlanStatus(str, Enum):
    SUCCESS = "success"
    COLLISION = "collision"  # every initialization's result collides somewhere along the motion
    JOINT_LIMITS = "joint_limits"
    GOAL_NOT_REACHED = "goal_not_reached"
    START_NOT_MATCHED = "start_not_matched"  # the optimized path does not begin at the start (1e-6 rad)
    START_IN_COLLISION = "start_in_collision"
    GOAL_IN_COLLISION = "goal_in_collision"
    START_OUT_OF_LIMITS = "start_out_of_limits"
    GOAL_OUT_OF_LIMITS = "goal_out_of_limits"
    GOAL_UNREACHABLE = "goal_unreachable"  # a pose goal with no collision-free IK solution
    TIME_LIMIT = "time_limit"
    TORQUE_LIMITS = "torque_limits"  # "torque_limited" timing found no motion within the effort limits
    CONSTRAINT_VIOLATED = "constraint_violated"  # a path constraint fails somewhere on the timed motion (or at the start/goal)


@dataclass
class Attempt:
    """One initialization's run: its kind, the optimizer's status, and the validation verdict."""

    __pydantic_config__ = schema.LENIENT

    init: str
    opt_status: str
    iterations: int
    status: PlanStatus
    min_clearance: Clearance
    time: float


@dataclass
class PlanDiagnostics:
    """Numbers that explain a plan.

    Attributes:
        attempts: every initialization tried, in order.
        iterations: QP solves over all attempts; convexifications: linearizations.
        costs: each cost term of the returned trajectory; violations: each constraint's max violation.
        path_length: Σ‖Δq‖ over the waypoints [rad]; min_clearance: exact minimum distance along the motion [m].
        timing: the time parameterization used ("spline", "trapezoid" or "none").
        times: seconds spent in "ik", "optimize", "validate", "timing", "total".
    """

    __pydantic_config__ = schema.LENIENT

    attempts: list[Attempt] = field(default_factory=list)
    iterations: int = 0
    convexifications: int = 0
    costs: dict[str, Measured] = field(default_factory=dict)
    violations: dict[str, Measured] = field(default_factory=dict)
    path_length: float = 0.0
    min_clearance: Clearance = float("nan")
    timing: str = "none"
    times: dict[str, float] = field(default_factory=dict)


@dataclass
class PlanResult:
    """Outcome of :func:`plan`.

    Attributes:
        success: the motion was validated (collision, limits, goal) and timed.
        status: a :class:`PlanStatus`; message: what happened, in words.
        waypoints: (T, n) optimized joint waypoints (the best found, also on failure; None if none).
        trajectory: the timed :class:`armopt.TimedTrajectory` (None unless ``success``).
        joint_names: the order of every joint vector.
        diagnostics: a :class:`PlanDiagnostics`.

    JSON (the REST API's reply, batch output, the stores): ``armopt.schema.dump_json(result)``;
    ``armopt.schema.load(PlanResult, data)`` reads it back. Arrays are lists of floats; a
    non-finite clearance is ``null``.
    """

    __pydantic_config__ = schema.LENIENT

    success: bool
    status: PlanStatus
    message: str
    waypoints: Matrix | None
    trajectory: TimedTrajectory | None
    joint_names: list[str]
    diagnostics: PlanDiagnostics

    @computed_field
    @property
    def duration(self) -> float:
        """The timed trajectory's duration [s] (0 without one)."""
        return self.trajectory.duration if self.trajectory is not None else 0.0


def plan(
    robot,
    scene,
    start,
    goal: JointGoal | PoseGoal | list[PoseGoal],
    options: PlanOptions | None = None,
    *,
    checker: CollisionChecker | None = None,
    callback: Callable | None = None,
    constraints: list | None = None,
    attached: list | None = None,
    allowed_contacts: list | None = None,
) -> PlanResult:
    """Plan a collision-free, timed motion from ``start`` to ``goal``.

    Args:
        robot: an :class:`armopt.Robot`; scene: an :class:`armopt.Scene`.
        start: (n,) start configuration.
        goal: a :class:`JointGoal`, a :class:`PoseGoal`, or a list of PoseGoals for several frames
            at once (each arm of a two-armed group its own pose).
        options: :class:`PlanOptions`.
        checker: a :class:`CollisionChecker` to reuse (must be for this robot and scene).
        callback: ``callback(Q, record)`` after every QP solve, Q the (T, n) iterate (live progress).
        constraints: :class:`armopt.PoseConstraint` / :class:`armopt.LinearMotion` path constraints,
            optimized at every waypoint and proven on the timed trajectory (:mod:`armopt.constraints`).
        attached: :class:`armopt.AttachedObject` list: objects moving with links, checked against
            the scene and the robot (but their touch links) everywhere a link is (a ``checker`` for
            the robot without them is replaced).
        allowed_contacts: ``(a, b)`` pairs of links / attached objects that may touch.

    Returns:
        A :class:`PlanResult`; impossible problems give ``success=False`` and a status, not an exception.

    Raises:
        InvalidInputError: malformed start, goal or options.
    """
    t_start = time.perf_counter()
    opts = options or PlanOptions()
    _check_options(opts)
    robot = robot_with(robot, attached, opts.link_padding, allowed_contacts)
    if checker is not None and checker.robot is not robot:
        checker = None  # built for the robot without the attached objects / padding
    q_start = robot.check_configuration(start, "start")
    if TimeParameterization(opts.time_parameterization) is TimeParameterization.TORQUE_LIMITED:
        dynamics_model(robot, opts.payload)  # no inertias or efforts: say so before planning
    if opts.jerk_limits is not None:
        as_positive_vector(opts.jerk_limits, "jerk_limits", robot.n)
    if q_start.ndim != 1:
        raise InvalidInputError(f"start must be one configuration of shape ({robot.n},)")
    checker = checker or CollisionChecker(robot, scene)
    diag = PlanDiagnostics()
    times = {"ik": 0.0, "optimize": 0.0, "validate": 0.0, "timing": 0.0}

    def finish(status, message, Q=None, traj=None, best: OptResult | None = None) -> PlanResult:
        times["total"] = time.perf_counter() - t_start
        diag.times = times
        if Q is not None:
            diag.path_length = float(np.sum(np.linalg.norm(np.diff(Q, axis=0), axis=1)))
        if best is not None:
            diag.costs, diag.violations = best.costs, best.violations
        return PlanResult(status is PlanStatus.SUCCESS, status, message, Q, traj, list(robot.joint_names), diag)

    if not robot.within_limits(q_start, LIMIT_TOLERANCE):
        return finish(PlanStatus.START_OUT_OF_LIMITS, f"start is outside the joint limits: {_limit_report(robot, q_start)}")
    if checker.in_collision(q_start, tolerance=CONTACT_TOLERANCE):
        return finish(PlanStatus.START_IN_COLLISION, f"start is in collision: {_contact_report(checker, q_start)}")

    # Goals: one joint configuration, or IK solutions for a pose.
    pose_term_args = None
    more_goals = list  # a joint goal has no other solutions
    if isinstance(goal, JointGoal):
        q_goal = robot.check_configuration(goal.q, "goal.q")
        if q_goal.ndim != 1:
            raise InvalidInputError(f"goal.q must be one configuration of shape ({robot.n},)")
        positive_float(goal.tolerance, "goal.tolerance")
        if not robot.within_limits(q_goal, goal.tolerance):
            return finish(PlanStatus.GOAL_OUT_OF_LIMITS, f"goal is outside the joint limits: {_limit_report(robot, q_goal)}")
        q_goal = np.clip(q_goal, robot.lower, robot.upper)  # outside by less than its tolerance: the nearest goal inside
        if checker.in_collision(q_goal, tolerance=CONTACT_TOLERANCE):
            return finish(PlanStatus.GOAL_IN_COLLISION, f"goal is in collision: {_contact_report(checker, q_goal)}")
        goals = [q_goal]
    elif isinstance(goal, PoseGoal) or _is_pose_list(goal):
        pose_goals = [goal] if isinstance(goal, PoseGoal) else list(goal)
        T_goals = [pose_to_matrix(g.position, g.quaternion_wxyz) for g in pose_goals]
        for g in pose_goals:
            robot.frame_id(g.frame)
            tasks.goal_tolerances(g)
        frames = [g.frame for g in pose_goals]
        if len(set(f or robot.tip_link for f in frames)) < len(frames):
            raise InvalidInputError(f"each pose goal must name a different frame; got {frames}")
        single = len(pose_goals) == 1

        def goal_ik(n: int):
            t_ik = time.perf_counter()
            ik = solve_ik(
                robot,
                T_goals[0] if single else T_goals,
                frames[0] if single else frames,
                q0=q_start,
                scene=checker,
                n_solutions=n,
                options=IKOptions(max_attempts=IK_ATTEMPTS),
                weights=tasks.ik_weights(pose_goals),
                rng=opts.seed,
            )
            times["ik"] += time.perf_counter() - t_ik
            return ik

        # One solution first (LM from the start: usually the nearest); the others only if the
        # straight line to it fails (most plans never need them).
        ik = goal_ik(1)
        if not ik.success:
            why = "every IK solution is in collision" if ik.status.value == "in_collision" else "IK found no solution"
            return finish(
                PlanStatus.GOAL_UNREACHABLE, f"pose goal unreachable: {why} (best position error {ik.position_error * 1000:.1f} mm)"
            )
        goals = [ik.solutions[0]]

        def more_goals() -> list[np.ndarray]:
            if opts.ik_solutions <= 1:
                return []
            distinct = IKOptions.distinct
            extra = [q for q in goal_ik(opts.ik_solutions).solutions if np.max(np.abs(q - goals[0])) > distinct]
            return sorted(extra, key=lambda q: float(np.sum(np.abs(q - q_start))))[: opts.ik_solutions - 1]

        if PoseGoalMode(opts.pose_goal) is PoseGoalMode.CONSTRAINT:
            pose_term_args = [(g.frame, T, g.position_tolerance, g.orientation_tolerance) for g, T in zip(pose_goals, T_goals)]
    else:
        raise InvalidInputError(
            f"goal must be an armopt.JointGoal, an armopt.PoseGoal or a list of PoseGoals (one per frame); got {type(goal).__name__}"
        )

    joint_goal = goals[0] if isinstance(goal, JointGoal) else None
    path = tasks.resolve(robot, constraints, q_start, joint_goal, None if joint_goal is not None else list(zip(pose_goals, T_goals)))
    Q_line = None
    if path:
        why = tasks.endpoint_violation(robot, path, q_start, joint_goal)
        if why:
            return finish(PlanStatus.CONSTRAINT_VIOLATED, why)
        opts, Q_line = tasks.prepare(robot, path, q_start, joint_goal, goals, opts, checker)
    rng = np.random.default_rng(opts.seed)
    best: tuple[float, np.ndarray, OptResult, PlanStatus] | None = None
    inits = _initializations(robot, checker, q_start, goals, opts, rng, more_goals)
    if Q_line is not None:
        inits = itertools.chain([("line", Q_line, Q_line[-1])], inits)
    if path:
        inits = tasks.projected(robot, path, inits)
    T_check = None if isinstance(goal, JointGoal) else list(zip(pose_goals, T_goals))

    def attempt(Q0: np.ndarray, q_goal: np.ndarray):
        t0 = time.perf_counter()
        res = _optimize(robot, checker, q_start, q_goal, Q0, opts, pose_term_args, callback, opts.time_limit - (t0 - t_start), path)
        t1, timed = time.perf_counter(), times["timing"]
        status, check, traj, method = _validate_and_time(robot, checker, res.Q, q_start, goal, T_check, opts, times)
        if path and status is PlanStatus.SUCCESS:
            status, traj, method = tasks.enforce(robot, path, res.Q, traj, method, opts)
        times["optimize"] += t1 - t0
        times["validate"] += time.perf_counter() - t1 - (times["timing"] - timed)
        diag.iterations += res.iterations
        diag.convexifications += res.convexifications
        return res, status, check, traj, method

    for init_name, Q0, q_goal in inits:
        if time.perf_counter() - t_start > opts.time_limit:
            break
        res, status, check, traj, method = attempt(Q0, q_goal)
        for _ in range(REPAIRS):
            if (
                status is PlanStatus.CONSTRAINT_VIOLATED
                and 2 * len(res.Q) - 1 <= tasks.MAX_WAYPOINTS
                and time.perf_counter() - t_start < opts.time_limit
            ):
                res, status, check, traj, method = attempt(tasks.densify(res.Q), res.Q[-1])  # twice the waypoints
                init_name += "+densified"
                continue
            if status is not PlanStatus.COLLISION or check.segment is None or time.perf_counter() - t_start > opts.time_limit:
                break
            # Repair: the swept hull of a segment can miss a rotating link's arc. The exact check
            # found where: make that configuration a waypoint, so the optimizer sees the contact.
            res, status, check, traj, method = attempt(_insert_waypoint(res.Q, check.segment, check.fraction), q_goal)
            init_name += "+repaired"
        diag.attempts.append(Attempt(init_name, res.status.value, res.iterations, status, float(check.min_distance), res.time))
        score = check.min_distance if status is PlanStatus.COLLISION else -np.inf
        if best is None or status is PlanStatus.SUCCESS or score > best[0]:
            best = (score, res.Q, res, status)
        if status is PlanStatus.SUCCESS:
            diag.min_clearance = float(check.min_distance)
            diag.timing = method
            return finish(
                PlanStatus.SUCCESS,
                f"validated after {len(diag.attempts)} initialization(s) ({init_name}); timing: {method}",
                res.Q,
                traj,
                res,
            )
    if best is None:
        return finish(PlanStatus.TIME_LIMIT, f"no initialization finished within the time limit of {opts.time_limit} s")
    _, Q, res, status = best
    if time.perf_counter() - t_start > opts.time_limit and status is PlanStatus.COLLISION:
        status = PlanStatus.TIME_LIMIT
    last = diag.attempts[-1] if diag.attempts else None
    detail = f"; closest approach {last.min_clearance * 1000:.1f} mm" if last is not None and np.isfinite(last.min_clearance) else ""
    return finish(status, f"no valid motion after {len(diag.attempts)} initialization(s): {status.value}{detail}", Q, None, res)


# ------------------------------------------------------------------------------------------- #


def _check_options(o: PlanOptions) -> None:
    if not isinstance(o, PlanOptions):
        raise InvalidInputError(f"options must be armopt.PlanOptions; got {type(o).__name__}")
    if not isinstance(o.n_waypoints, int) or o.n_waypoints < 3:
        raise InvalidInputError(f"n_waypoints must be an integer >= 3; got {o.n_waypoints!r}")
    if not isinstance(o.swept_substeps, int) or not 1 <= o.swept_substeps <= 16:
        raise InvalidInputError(f"swept_substeps must be an integer in [1, 16]; got {o.swept_substeps!r}")
    for name in ("d_safe", "collision_coeff", "time_limit"):
        positive_float(getattr(o, name), name)
    if o.d_check < o.d_safe:
        raise InvalidInputError(f"d_check ({o.d_check}) must be >= d_safe ({o.d_safe})")
    for name in ("velocity_scaling", "acceleration_scaling"):
        v = positive_float(getattr(o, name), name)
        if v > 1.0:
            raise InvalidInputError(f"{name} must be in (0, 1]; got {v}")
    if not isinstance(o.sqp, SQPParameters):
        raise InvalidInputError(f"sqp must be armopt.sco.SQPParameters; got {type(o.sqp).__name__}")
    check_solver(o.sqp.qp_solver)
    if o.payload is not None and not isinstance(o.payload, Payload):
        raise InvalidInputError(f"payload must be armopt.Payload; got {type(o.payload).__name__}")
    for enum, name in ((TimeParameterization, "time_parameterization"), (PoseGoalMode, "pose_goal")):
        try:
            enum(getattr(o, name))
        except ValueError:
            raise InvalidInputError(f"{name} must be one of {[t.value for t in enum]}; got {getattr(o, name)!r}") from None


def _is_pose_list(goal) -> bool:
    return isinstance(goal, (list, tuple)) and len(goal) > 0 and all(isinstance(g, PoseGoal) for g in goal)


def _limit_report(robot, q: np.ndarray) -> str:
    bad = [
        f"{n}={v:.4f} not in [{lo:.4f}, {hi:.4f}]"
        for n, v, lo, hi in zip(robot.joint_names, q, robot.lower, robot.upper)
        if not lo <= v <= hi
    ]
    return "; ".join(bad)


def _contact_report(checker: CollisionChecker, q: np.ndarray) -> str:
    c = checker.distances(q, 0.0)
    names = [
        f"{checker.link_names[a]}–{(checker.link_names[b] if s else checker.obstacle_names[b])} ({d * 1000:.1f} mm)"
        for a, b, s, d in zip(c.link, c.other, c.other_is_link, c.distance)
    ]
    return ", ".join(names[:5])


def _initializations(robot, checker, q_start, goals: list, opts: PlanOptions, rng, more_goals):
    """Straight lines to every goal first, then lines through collision-free via points (made
    lazily: most plans never need them). ``more_goals()`` supplies further goals (other IK
    solutions) once the first goal's straight line has been tried; ``goals`` grows by them."""
    T = opts.n_waypoints
    yield "straight", np.linspace(q_start, goals[0], T), goals[0]
    extra = more_goals()
    goals.extend(extra)
    for g in extra:
        yield "straight", np.linspace(q_start, g, T), g
    span = robot.upper - robot.lower
    made, tries = len(goals), 0
    while made < opts.max_initializations and tries < 50 * opts.max_initializations:
        tries += 1
        g = goals[(made - len(goals)) % len(goals)]
        scale = 0.15 + 0.35 * rng.random()  # [fraction of each joint's range]
        via = np.clip((q_start + g) / 2 + rng.normal(size=robot.n) * scale * span / 2, robot.lower, robot.upper)
        if checker.in_collision(via):
            continue
        k = T // 2
        Q = np.vstack([np.linspace(q_start, via, k + 1)[:-1], np.linspace(via, g, T - k)])
        yield f"via{made - len(goals) + 1}", Q, g
        made += 1


def _optimize(robot, checker, q_start, q_goal, Q0, opts: PlanOptions, pose_term_args, callback, budget: float, path=()) -> OptResult:
    T, n = Q0.shape
    layout = Layout(T, n)
    lower, upper = np.tile(robot.lower, (T, 1)), np.tile(robot.upper, (T, 1))
    lower[0] = upper[0] = q_start
    terms: list = [JointVelocityCost(layout, opts.velocity_cost)]
    if opts.acceleration_cost > 0:
        terms.append(JointAccelerationCost(layout, opts.acceleration_cost))
    fixed = (0, T - 1) if pose_term_args is None else (0,)
    terms.append(CollisionTerm(layout, checker, opts.d_safe, opts.d_check, opts.collision_coeff, substeps=opts.swept_substeps, fixed=fixed))
    if pose_term_args is None:
        lower[-1] = upper[-1] = q_goal  # a joint goal is a hard bound
    else:
        for frame, T_goal, ptol, otol in pose_term_args:
            terms.append(PoseGoalTerm(layout, robot, frame, T_goal, np.multiply(ptol, 0.5), np.multiply(otol, 0.5)))
    terms += tasks.path_terms(layout, robot, path)
    problem = TrajectoryProblem(layout, lower, upper, terms)
    params = replace(opts.sqp, max_time=max(budget, 1e-3) if opts.sqp.max_time is None else min(opts.sqp.max_time, budget))
    return optimize(problem, Q0, params, callback)


def _validate_and_time(robot, checker, Q, q_start, goal, T_goal, opts: PlanOptions, times: dict):
    """Independent checks of the optimizer's output, then its timing.

    Both motions must be valid (the bench's definition of success): the joint-space polyline
    through the waypoints (limits, start, goal, exact continuous collision check), and the timed
    trajectory the controller executes. A spline is kept only if its exact position extremes stay
    within the limits and its own exact continuous check passes; otherwise the polyline is timed
    with phase-synchronized stops, which follow it exactly. Returns (status, the collision check of
    the polyline — or of the spline when it is narrower — trajectory or None, timing method).
    """
    none = PathCheck(False)
    if not np.all(robot.within_limits(Q, LIMIT_TOLERANCE)):
        return PlanStatus.JOINT_LIMITS, none, None, "none"
    if np.max(np.abs(Q[0] - q_start)) > 1e-6:
        return PlanStatus.START_NOT_MATCHED, none, None, "none"
    if isinstance(goal, JointGoal):
        if np.max(np.abs(Q[-1] - np.asarray(goal.q, dtype=float))) > goal.tolerance:
            return PlanStatus.GOAL_NOT_REACHED, none, None, "none"
    else:
        for g, T in T_goal:
            if not tasks.goal_reached(g, *pose_errors(robot.fk(Q[-1], g.frame), T)):
                return PlanStatus.GOAL_NOT_REACHED, none, None, "none"
    check = checker.check_path(Q, tolerance=CONTACT_TOLERANCE)
    if not check.collision_free:
        return PlanStatus.COLLISION, check, None, "none"
    method = TimeParameterization(opts.time_parameterization)
    if method is TimeParameterization.NONE:
        return PlanStatus.SUCCESS, check, None, "none"
    v = robot.velocity_limits * opts.velocity_scaling
    a = robot.acceleration_limits * opts.acceleration_scaling
    t0 = time.perf_counter()
    if method in (TimeParameterization.JERK_LIMITED, TimeParameterization.TORQUE_LIMITED):
        return _time_limited(robot, checker, check, Q, v, a, opts, method, times)
    if method is TimeParameterization.SPLINE:
        traj = cubic_spline(Q, v, a)
        traj.joint_names = list(robot.joint_names)
        times["timing"] += time.perf_counter() - t0
        lo, hi = traj.position_bounds()
        if np.all(lo >= robot.lower - LIMIT_TOLERANCE) and np.all(hi <= robot.upper + LIMIT_TOLERANCE):
            timed = checker.check_trajectory(traj, tolerance=CONTACT_TOLERANCE)
            if timed.collision_free:
                return PlanStatus.SUCCESS, timed if timed.min_distance < check.min_distance else check, traj, "spline"
        t0 = time.perf_counter()
    traj = point_to_point(Q, v, a)  # phase-synchronized: exactly the polyline just validated
    traj.joint_names = list(robot.joint_names)
    times["timing"] += time.perf_counter() - t0
    return (
        PlanStatus.SUCCESS,
        check,
        traj,
        "trapezoid" if method is TimeParameterization.TRAPEZOID else "trapezoid (the spline left the limits or cut a corner)",
    )


def _time_limited(robot, checker, check, Q, v, a, opts: PlanOptions, method, times: dict):
    """Jerk- or torque-limited timing, kept if within the joint limits and collision-free, else the
    same timing stopping at every waypoint (exactly the validated polyline)."""
    name = method.value

    def timed(stop: bool) -> TimedTrajectory:
        t0 = time.perf_counter()
        try:
            if method is TimeParameterization.JERK_LIMITED:
                j = default_jerk_limits(a, robot.n) if opts.jerk_limits is None else opts.jerk_limits
                traj = jerk_limited(Q, v, a, j, stop_at_waypoints=stop)
            else:
                traj = torque_limited(robot, Q, v, a, opts.payload, stop_at_waypoints=stop)
        finally:
            times["timing"] += time.perf_counter() - t0
        traj.joint_names = list(robot.joint_names)
        return traj

    try:
        traj = timed(False)
        lo, hi = traj.position_bounds()
        if np.all(lo >= robot.lower - LIMIT_TOLERANCE) and np.all(hi <= robot.upper + LIMIT_TOLERANCE):
            checked = checker.check_trajectory(traj, tolerance=CONTACT_TOLERANCE)
            if checked.collision_free:
                return PlanStatus.SUCCESS, checked if checked.min_distance < check.min_distance else check, traj, name
        return (
            PlanStatus.SUCCESS,
            check,
            timed(True),
            f"{name} (stops at every waypoint: the smooth timing left the limits or cut a corner)",
        )
    except TimingError:
        return PlanStatus.TORQUE_LIMITS, check, None, "none"


def _insert_waypoint(Q: np.ndarray, segment: int, fraction: float) -> np.ndarray:
    """Q with the configuration at ``fraction`` of ``segment`` inserted as a waypoint."""
    q = Q[segment] + fraction * (Q[segment + 1] - Q[segment])
    return np.insert(Q, segment + 1, q, axis=0)
