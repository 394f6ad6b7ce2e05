"""The planning pipeline: initializations → SCO → independent validation → time parameterization.

``armopt.plan(robot, scene, start, goal)`` returns a :class:`PlanResult` whose ``success`` is True
only when an exact continuous collision check of the motion (the joint-space path through the
waypoints *and* the timed trajectory the controller will execute), the joint limits and the goal
all pass — independently of the optimizer's own linearized model.
"""

from __future__ import annotations

import functools
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import TYPE_CHECKING, Annotated

import numpy as np
from pydantic import Field, computed_field

from armopt import schema, tasks
from armopt._validate import as_positive_vector, check_robot, positive_float
from armopt.attached import robot_with
from armopt.collision import CONTACT_TOLERANCE, CollisionChecker, PathCheck
from armopt.errors import InvalidInputError
from armopt.ik import IKOptions, solve_ik
from armopt.ik.target import pose_errors
from armopt.rrt import resample, rrt_connect
from armopt.schema import Clearance, JointVector, Matrix, Measured, Name, OrientationTolerance, PositionTolerance, Quaternion, Vec3
from armopt.sco import (
    CollisionTerm,
    JointAccelerationCost,
    JointVelocityCost,
    Layout,
    OptResult,
    OptStatus,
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

if TYPE_CHECKING:
    from armopt.robot import Robot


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


#: IK seeds a pose goal may use to find a collision-free solution. Chosen on the MotionBenchMaker
#: Panda problems 11-100 (630, outside the dev set, so no longer held out for the Panda: README
#: "Problem sets"): three goals there needed 61–141 (their arm sits in a narrow pocket of the scene).
IK_ATTEMPTS = 250
#: How far [rad or m] a start may sit outside its joint limits and still be planned from (as given:
#: the motion must begin exactly there), and how far any waypoint or the timed motion may stray:
#: MotionBenchMaker's Fetch starts and goals at ±π sit 2.7e-6 rad outside its ±3.14159 roll limits.
#: A joint goal may be outside by its own tolerance; it is then clamped.
LIMIT_TOLERANCE = 1e-5
#: A start or goal apart from everything by a gap below the contact tolerance is planned from, the
#: motion then validated with this fraction of the gap as its contact tolerance.
ENDPOINT_TOLERANCE_FRACTION = 0.5
#: Wall-clock budget of the sampled initialization [s] (at most half the plan's remaining time;
#: chosen by hand on Fetch dev problems, where its RRT mostly finds no path within 10 s in a cage).
RRT_TIME_LIMIT = 2.0
#: Fraction of the time limit after which the sampled initialization is tried next, if the lines
#: before it have not all been tried (they can take longer than the whole limit in clutter: a UR3
#: of example-robot-data, 16 lines in ~20 s, its RRT path found in ~1 s). Chosen by hand; on the
#: Fetch dev problems, the only dev set whose plans run that long, the same success within
#: run-to-run noise (94.0 % both, side by side at load ~1.5).
SAMPLED_AFTER = 0.4
#: Deepest penetration [m] along a result that is still repaired: deeper, its optimizer failed to
#: push the path out (a hull that misses a rotating link's arc misses it by less), and another
#: initialization is a better use of the time. Measured on the MotionBenchMaker Fetch dev problems,
#: together with the inner self-collision rows: 62.7 % → 80.6 % (not measured apart).
REPAIR_DEPTH = 0.01
#: Times the waypoints are densified (every segment's midpoint added) when the spline through
#: them leaves the limits or cuts a corner into a contact, before falling back to stops at every
#: waypoint. On the Fetch dev problems nearly every plan fell back: its 8 waypoints are far apart
#: and the spline through them cuts corners by 16–65 mm (box/0003–0006, table_pick/0002–0003);
#: densified it stays collision-free, 5–20 % shorter than stopping at every waypoint. Measured on
#: the Fetch dev set: plans timed by the spline 3 of 45 successes → 16 of 48 (the rest overshoot
#: a waypoint on a limit, mostly the torso at its upper one, by 0.1–7 mm); on the Panda dev set
#: one plan more is splined, and the median plan time is unchanged (235 vs 240 ms side by side).
#: Since the spline stops a joint on a limit it would pass (``position_limits``), the dev sets'
#: successes timed by stops at every waypoint: Fetch 36 of 55 → 2 of 64 (mean duration 9.3 →
#: 7.9 s), UR5 10 → 0, Baxter 9 → 0, Panda 2 → 0 (benchmarks/mbm.py --verbose).
SPLINE_DENSIFY = 2
#: Contact repairs per initialization: each inserts the configuration where the exact check found a
#: contact as a waypoint and optimizes again.
REPAIRS = 3


class TimeParameterization(str, Enum):
    SPLINE = "spline"  # C² cubic through the waypoints, a joint stopped on a limit it would pass (validated; refit through densified ones, then falls back to TRAPEZOID, if it cuts a corner)
    TRAPEZOID = "trapezoid"  # stop at every waypoint, phase-synchronized: exactly the validated polyline
    JERK_LIMITED = "jerk_limited"  # jerk-limited spline, stops at corners and where it would pass a limit (validated; falls back to jerk-limited stops at every waypoint)
    TORQUE_LIMITED = "torque_limited"  # TOPP-RA under the URDF's effort limits (validated; falls back to stops at every waypoint)
    NONE = "none"


@dataclass(frozen=True)
class PlanOptions:
    """Everything the planner can be told (each field has a default).

    Attributes:
        n_waypoints: T, waypoints including start and goal (TrajOpt used 11 for 7-DOF arms). 8:
            measured against 10 on the MotionBenchMaker Panda problems (the dev set and problems
            11-100, joint and pose goals; the 630 are therefore not held out for the Panda), the
            same or higher success (problems 11-100, joint goals 99.8 → 100 %), 1 % shorter paths, up to 9 % fewer QP solves and smaller QPs; contact repairs add waypoints where needed.
        d_safe: clearance the optimizer asks for [m]; d_check: pairs closer than this are linearized [m].
        collision_coeff: collision penalty coefficient [1/m].
        swept_substeps: swept hulls per segment in the optimizer's continuous term (2: measured on
            the MotionBenchMaker Panda problems 11-100, outside the dev set and chosen on them, so
            not held out: 99.0 % → 99.8 % success; a hull of a segment's two end poses misses the
            arc of a rotating link).
        velocity_cost, acceleration_cost: weights of Σ‖Δq‖² and Σ‖Δ²q‖² [1/rad²].
        max_initializations: straight line + via-point (+ IK-goal) initializations tried at most
            (at each number of waypoints).
        refine_waypoints: once every initialization at ``n_waypoints`` has failed, the same lines
            again with twice as many waypoints (shorter segments: a rotating link's swept hull
            hugs its arc, and the optimizer can thread a narrower gap). Measured on the
            MotionBenchMaker Fetch dev problems: 79.1 → 95.5 % success (bookshelves and the cage),
            median plan time 532 → 545 ms (benchmarks/mbm.py, one run each); tried before the sampled path, which rarely finds one
            there within its budget. The Panda, UR5 and Baxter dev problems never reach it.
        sampled_initialization: after the straight lines and via points, an RRT-Connect path (:mod:`armopt.rrt`)
            as an initialization, and as it is when its optimization does not validate (on the
            MotionBenchMaker dev problems: 1 Fetch problem of 67 solved by it, table_pick/0010;
            never reached on the Panda's).
        ik_solutions: distinct IK solutions used as goals for a pose goal: the first (LM from the
            start) at once, the others only once the straight line to it has failed.
        pose_goal: a :class:`PoseGoalMode`: ``"fixed_ik"`` (default; measured on the Panda dev problems,
            99 %+ vs 89 % with ``"constraint"``, whose free last waypoint loses to the collision terms
            in tight cages) or ``"constraint"``.
        sqp: the optimizer's :class:`SQPParameters` (TrajOpt's defaults, except that it stops once
            the model promises less than 1 % improvement: measured on the Panda dev problems, same
            success and path length within 2 %, a third fewer QP solves; and it stops raising μ once
            a level cut the largest violation by less than 1 %: chosen on the Panda problems 11-100
            (630, so not held out for the Panda), 21 % fewer QP solves, the same success and path length; typically a goal closer than d_safe to an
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
    refine_waypoints: bool = True
    sampled_initialization: bool = True
    ik_solutions: Annotated[int, Field(ge=1, le=32)] = 4
    pose_goal: PoseGoalMode = PoseGoalMode.FIXED_IK
    sqp: SQPParameters = field(default_factory=SQPParameters)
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
    """One initialization's run: its kind, the optimizer's status, and the validation verdict.

    Attributes:
        init: the initialization, with ``+repaired`` / ``+densified`` for each repair run after it.
        opt_status, iterations: the last optimization's status and QP solves.
        status: the verdict on its result; min_clearance: the exact check's minimum distance [m].
        time: wall-clock time of the whole attempt [s]: every optimization, validation, timing
            and repair of this initialization.
    """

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

    @computed_field  # type: ignore[prop-decorator]  # pydantic's documented form; mypy cannot type it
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

    Stages: screen the start and goal (:func:`_screen_start`, :func:`_goals`), make initializations
    (:func:`_initializations`), and for each in turn optimize (:func:`_optimize`), validate
    (:func:`_validate`) and time (:func:`_time`) it, repairing contacts (:func:`_attempt`), until one
    is a success.

    Args:
        robot: an :class:`armopt.Robot`; scene: an :class:`armopt.Scene`.
        start: (n,) start configuration.
        goal: a :class:`JointGoal`, a :class:`PoseGoal`, or a list of PoseGoals for several frames
            at once (each arm of a two-armed group its own pose).
        options: :class:`PlanOptions`.
        checker: a :class:`CollisionChecker` to reuse (must be for this robot and scene; used by
            one thread at a time; reset first, :meth:`CollisionChecker.reset`).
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
    check_robot(robot)
    opts = options or PlanOptions()
    _check_options(opts)
    robot = robot_with(robot, attached, opts.link_padding, allowed_contacts)
    if checker is not None and checker.robot is not robot:
        checker = None  # built for the robot without the attached objects / padding
    if checker is not None:
        checker.reset()  # the same plan whatever the checker was asked before
    q_start = robot.check_configuration(start, "start")
    if TimeParameterization(opts.time_parameterization) is TimeParameterization.TORQUE_LIMITED:
        dynamics_model(robot, opts.payload)  # no inertias or efforts: say so before planning
    if opts.jerk_limits is not None:
        as_positive_vector(opts.jerk_limits, "jerk_limits", robot.n)
    if q_start.ndim != 1:
        raise InvalidInputError(f"start must be one configuration of shape ({robot.n},)")
    run = _Run(robot, checker or CollisionChecker(robot, scene), q_start, goal, opts, callback, t_start)

    refusal = _screen_start(run)
    goals = refusal or _goals(run, goal)
    if isinstance(goals, _Refusal):
        return _finish(run, goals.status, goals.message)
    run.T_check = goals.pose_targets
    run.pose_term_args = goals.pose_term_args

    joint_goal = goals.joints[0] if isinstance(goal, JointGoal) else None
    run.path = tasks.resolve(robot, constraints, q_start, joint_goal, goals.pose_targets)
    Q_line = None
    if run.path:
        why = tasks.endpoint_violation(robot, run.path, q_start, joint_goal)
        if why:
            return _finish(run, PlanStatus.CONSTRAINT_VIOLATED, why)
        run.opts, Q_line = tasks.prepare(robot, run.path, q_start, joint_goal, goals.joints, run.opts, run.checker)

    best: _Outcome | None = None
    for init in _all_initializations(run, goals, Q_line):
        if run.out_of_time():
            break
        t_attempt = time.perf_counter()
        outcome = _attempt(run, init)
        run.diag.attempts.append(outcome.attempt(time.perf_counter() - t_attempt))
        if outcome.status is PlanStatus.SUCCESS:
            return _finish_success(run, outcome)
        if best is None or outcome.score > best.score:
            best = outcome
    if best is None:
        return _finish(run, PlanStatus.TIME_LIMIT, f"no initialization finished within the time limit of {run.opts.time_limit} s")
    status = best.status
    if run.out_of_time() and status is PlanStatus.COLLISION:
        status = PlanStatus.TIME_LIMIT
    last = run.diag.attempts[-1]
    detail = f"; closest approach {last.min_clearance * 1000:.1f} mm" if np.isfinite(last.min_clearance) else ""
    message = f"no valid motion after {len(run.diag.attempts)} initialization(s): {status.value}{detail}"
    return _finish(run, status, message, best.opt.Q, None, best.opt)


# ------------------------------------------------------------------------------------------- #
# Stage results


@dataclass(frozen=True)
class _Refusal:
    """A problem refused before any optimization (start or goal out of limits, in collision, ...)."""

    status: PlanStatus
    message: str


@dataclass
class _Goals:
    """The goal stage's result: joint goals to plan to, in order of preference.

    Attributes:
        joints: collision-free goal configurations (a joint goal's one, or IK solutions); grows by
            ``more()`` once the first has been tried.
        more: further goals (other IK solutions), computed only when asked.
        pose_targets: ``[(PoseGoal, T_goal (4, 4))]`` for a pose goal (None for a joint goal).
        pose_term_args: the pose terms of ``"constraint"`` pose goals (None: the goal is a hard bound).
    """

    joints: list[np.ndarray]
    more: Callable[[], list[np.ndarray]] = list
    pose_targets: list | None = None
    pose_term_args: list | None = None


@dataclass(frozen=True)
class Initialization:
    """One starting trajectory for the optimizer.

    Attributes:
        name: how it was made ("straight", "via1", ..., with "+repaired" / "+densified" suffixes).
        Q: (T, n) waypoints from the start to ``q_goal``.
        q_goal: (n,) the goal configuration it ends at (for a pose goal, one IK solution).
        as_is: validate and time Q as it is, without optimizing it (a sampled path).
    """

    name: str
    Q: np.ndarray
    q_goal: np.ndarray
    as_is: bool = False


@dataclass(frozen=True)
class Validation:
    """The validation stage's verdict on a waypoint path (independent of the optimizer).

    Attributes:
        status: SUCCESS, JOINT_LIMITS, START_NOT_MATCHED, GOAL_NOT_REACHED or COLLISION.
        check: the exact continuous check of the polyline (an empty one when an earlier check failed).
    """

    status: PlanStatus
    check: PathCheck


@dataclass(frozen=True)
class Timing:
    """The timing stage's result for a validated path.

    Attributes:
        status: SUCCESS, TORQUE_LIMITS (no torque-limited motion exists), CONSTRAINT_VIOLATED, or
            COLLISION (the stops at every waypoint touched where the polyline's check had passed).
        trajectory: the timed motion (None when none was asked for or none was found).
        method: the :class:`TimeParameterization` of ``trajectory`` (NONE: no trajectory).
        fallback: why the requested smooth timing was replaced by stops at every waypoint ("": it was not).
        check: the exact continuous check of the trajectory that was kept (None without one).
    """

    status: PlanStatus
    trajectory: TimedTrajectory | None
    method: TimeParameterization
    fallback: str = ""
    check: PathCheck | None = None

    @property
    def label(self) -> str:
        """What :attr:`PlanDiagnostics.timing` says, e.g. ``"spline"`` or ``"trapezoid (the spline ...)"``."""
        return f"{self.method.value} ({self.fallback})" if self.fallback else self.method.value


_NO_TIMING = Timing(PlanStatus.SUCCESS, None, TimeParameterization.NONE)


@dataclass
class _Outcome:
    """One initialization optimized, validated and timed (after its repairs)."""

    init: str
    opt: OptResult
    validation: Validation
    timing: Timing | None  # None unless the path was validated

    @property
    def status(self) -> PlanStatus:
        if self.validation.status is not PlanStatus.SUCCESS or self.timing is None:
            return self.validation.status
        return self.timing.status

    @property
    def check(self) -> PathCheck:
        """The narrower of the polyline's and the timed motion's exact checks."""
        c, t = self.validation.check, self.timing.check if self.timing is not None else None
        return t if t is not None and t.min_distance < c.min_distance else c

    @property
    def score(self) -> float:
        """Best failure to report: the collision with the largest clearance, then any other."""
        return self.check.min_distance if self.status is PlanStatus.COLLISION else -np.inf

    def attempt(self, seconds: float) -> Attempt:
        return Attempt(self.init, self.opt.status.value, self.opt.iterations, self.status, float(self.check.min_distance), seconds)


@dataclass
class _Run:
    """What every stage of one :func:`plan` call shares: the problem, the options, the clock and
    the diagnostics being filled."""

    robot: Robot
    checker: CollisionChecker
    q_start: np.ndarray
    goal: JointGoal | PoseGoal | list[PoseGoal]
    opts: PlanOptions
    callback: Callable | None
    t_start: float
    tolerance: float = CONTACT_TOLERANCE  # [m] clearance below which the validator calls a contact
    self_substeps: bool = False  # self-collision rows between waypoints: on once a self contact was found
    path: list = field(default_factory=list)
    T_check: list | None = None
    pose_term_args: list | None = None
    diag: PlanDiagnostics = field(default_factory=PlanDiagnostics)
    times: dict[str, float] = field(default_factory=lambda: {"ik": 0.0, "optimize": 0.0, "validate": 0.0, "timing": 0.0})

    def elapsed(self) -> float:
        return time.perf_counter() - self.t_start

    def out_of_time(self) -> bool:
        return self.elapsed() > self.opts.time_limit


# ------------------------------------------------------------------------------------------- #
# Stages


def _finish(run: _Run, status: PlanStatus, message: str, Q=None, traj=None, best: OptResult | None = None) -> PlanResult:
    run.times["total"] = run.elapsed()
    diag = run.diag
    diag.times = run.times
    if Q is not None:
        diag.path_length = float(np.sum(np.linalg.norm(np.diff(Q, axis=0), axis=1)))
    if best is not None:
        diag.costs, diag.violations = best.costs, best.violations
    return PlanResult(status is PlanStatus.SUCCESS, status, message, Q, traj, list(run.robot.joint_names), diag)


def _finish_success(run: _Run, outcome: _Outcome) -> PlanResult:
    timing = outcome.timing or _NO_TIMING
    run.diag.min_clearance = float(outcome.check.min_distance)
    run.diag.timing = timing.label
    message = f"validated after {len(run.diag.attempts)} initialization(s) ({outcome.init}); timing: {timing.label}"
    if run.tolerance < CONTACT_TOLERANCE:
        message += f"; contact tolerance {run.tolerance * 1000:.4f} mm (an endpoint is closer than {CONTACT_TOLERANCE * 1000:.1f} mm)"
    return _finish(run, PlanStatus.SUCCESS, message, outcome.opt.Q, timing.trajectory, outcome.opt)


def _screen_start(run: _Run) -> _Refusal | None:
    robot, q = run.robot, run.q_start
    if not robot.within_limits(q, LIMIT_TOLERANCE):
        return _Refusal(PlanStatus.START_OUT_OF_LIMITS, f"start is outside the joint limits: {_limit_report(robot, q)}")
    if not _admit_endpoint(run, q):
        return _Refusal(PlanStatus.START_IN_COLLISION, f"start is in collision: {_contact_report(run.checker, q)}")
    return None


def _admit_endpoint(run: _Run, q: np.ndarray) -> bool:
    """False if the start or goal q touches or penetrates something on the exact geometry. One
    closer than the contact tolerance but apart (Baxter's MotionBenchMaker goal with its elbow
    0.027 mm from its torso) is admitted, and the whole motion is then validated with
    :data:`ENDPOINT_TOLERANCE_FRACTION` of that gap as its contact tolerance (still > 0: every
    point of the motion is proven apart)."""
    checker = run.checker
    if not checker.in_collision(q, tolerance=CONTACT_TOLERANCE):
        return True
    gap = exact_gap(checker, q)
    if gap <= 0.0:
        return False
    run.tolerance = min(run.tolerance, ENDPOINT_TOLERANCE_FRACTION * gap)
    return True


def exact_gap(checker: CollisionChecker, q: np.ndarray) -> float:
    """Smallest exact surface distance [m] at q over the pairs within the contact tolerance
    (0.0 if any touches or penetrates; ``inf`` with none that close)."""
    c = checker.distances(q, CONTACT_TOLERANCE)
    gap = float("inf")
    for a, b, s in set(zip(c.link.tolist(), c.other.tolist(), c.other_is_link.tolist())):
        other = checker.link_names[b] if s else checker.obstacle_names[b]
        if checker.exact_clearance(q, checker.link_names[a], other, CONTACT_TOLERANCE) <= CONTACT_TOLERANCE:
            gap = min(gap, checker.exact_clearance(q, checker.link_names[a], other, 0.0))
    return gap


def _goals(run: _Run, goal) -> _Goals | _Refusal:
    """The goal stage: a joint goal checked and clamped into the limits, or IK solutions of a pose goal."""
    robot, checker, opts = run.robot, run.checker, run.opts
    if isinstance(goal, JointGoal):
        q_goal = robot.check_configuration(goal.q, "goal.q")
        if q_goal.ndim != 1:
            raise InvalidInputError(f"goal.q must be one configuration of shape ({robot.n},)")
        positive_float(goal.tolerance, "goal.tolerance")
        if not robot.within_limits(q_goal, goal.tolerance):
            return _Refusal(PlanStatus.GOAL_OUT_OF_LIMITS, f"goal is outside the joint limits: {_limit_report(robot, q_goal)}")
        q_goal = np.clip(q_goal, robot.lower, robot.upper)  # outside by less than its tolerance: the nearest goal inside
        if not _admit_endpoint(run, q_goal):
            return _Refusal(PlanStatus.GOAL_IN_COLLISION, f"goal is in collision: {_contact_report(checker, q_goal)}")
        return _Goals([q_goal])
    if not (isinstance(goal, PoseGoal) or _is_pose_list(goal)):
        raise InvalidInputError(
            f"goal must be an armopt.JointGoal, an armopt.PoseGoal or a list of PoseGoals (one per frame); got {type(goal).__name__}"
        )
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
            q0=run.q_start,
            scene=checker,
            n_solutions=n,
            options=IKOptions(max_attempts=IK_ATTEMPTS),
            weights=tasks.ik_weights(pose_goals),
            rng=opts.seed,
        )
        run.times["ik"] += time.perf_counter() - t_ik
        return ik

    # One solution first (LM from the start: usually the nearest); the others only if the
    # straight line to it fails (most plans never need them).
    ik = goal_ik(1)
    if not ik.success:
        why = "every IK solution is in collision" if ik.status.value == "in_collision" else "IK found no solution"
        return _Refusal(
            PlanStatus.GOAL_UNREACHABLE, f"pose goal unreachable: {why} (best position error {ik.position_error * 1000:.1f} mm)"
        )
    first = ik.solutions[0]

    def more() -> list[np.ndarray]:
        if opts.ik_solutions <= 1:
            return []
        extra = [q for q in goal_ik(opts.ik_solutions).solutions if np.max(np.abs(q - first)) > IKOptions.distinct]
        return sorted(extra, key=lambda q: float(np.sum(np.abs(q - run.q_start))))[: opts.ik_solutions - 1]

    term_args = None
    if PoseGoalMode(opts.pose_goal) is PoseGoalMode.CONSTRAINT:
        term_args = [(g.frame, T, g.position_tolerance, g.orientation_tolerance) for g, T in zip(pose_goals, T_goals)]
    return _Goals([first], more, list(zip(pose_goals, T_goals)), term_args)


def _all_initializations(run: _Run, goals: _Goals, Q_line):
    """Every initialization in the order tried: a path constraint's line first, then
    :func:`_initializations` (each also projected onto a pose path constraint)."""
    rng = np.random.default_rng(run.opts.seed)
    inits = _initializations(run, goals, rng)
    if Q_line is not None:
        inits = itertools.chain([Initialization("line", Q_line, Q_line[-1])], inits)
    if run.path:
        inits = (Initialization(*it) for it in tasks.projected(run.robot, run.path, ((i.name, i.Q, i.q_goal) for i in inits)))
    return inits


def _attempt(run: _Run, init: Initialization) -> _Outcome:
    """Optimize, validate and time one initialization; then up to :data:`REPAIRS` repairs: a path
    constraint violated between waypoints doubles the waypoints, a contact the exact check found
    becomes a waypoint (the swept hull of a segment can miss a rotating link's arc)."""
    outcome = _run_stages(run, init)
    for _ in range(REPAIRS):
        Q, check = outcome.opt.Q, outcome.check
        if (
            outcome.status is PlanStatus.CONSTRAINT_VIOLATED
            and 2 * len(Q) - 1 <= tasks.MAX_WAYPOINTS
            and run.elapsed() < run.opts.time_limit
        ):
            outcome = _run_stages(run, Initialization(outcome.init + "+densified", tasks.densify(Q), Q[-1]))
            continue
        if outcome.status is not PlanStatus.COLLISION or check.segment is None or check.fraction is None or run.out_of_time():
            break
        if check.min_distance < -REPAIR_DEPTH:
            break  # a deep penetration is the optimizer's own failure, not a contact its model missed
        Q0 = _insert_waypoint(Q, check.segment, check.fraction)
        outcome = _run_stages(run, Initialization(outcome.init + "+repaired", Q0, init.q_goal))
    return outcome


def _run_stages(run: _Run, init: Initialization) -> _Outcome:
    """Optimize → validate → time (→ prove path constraints on the timed motion) for one initialization."""
    t0 = time.perf_counter()
    res = _as_is(init.Q) if init.as_is else _optimize(run, init.Q, init.q_goal)
    t1, timed = time.perf_counter(), run.times["timing"]
    run.times["optimize"] += t1 - t0
    run.diag.iterations += res.iterations
    run.diag.convexifications += res.convexifications
    validation = _validate(run, res.Q)
    bodies = validation.check.bodies
    if validation.status is PlanStatus.COLLISION and bodies is not None and bodies[1] in run.checker.link_names:
        # Two links met between waypoints, where the optimizer's swept hulls (obstacles only) do not
        # look: from now on it keeps self pairs apart at the segments' inner substeps too. Not from
        # the start: on the Panda dev problems the rows cost 18 % in median plan time, for no success.
        run.self_substeps = True
    timing = None
    if validation.status is PlanStatus.SUCCESS:
        timing = _time(run, res.Q)
        if run.path and timing.status is PlanStatus.SUCCESS:
            timing = _enforce_path(run, res.Q, timing)
    run.times["validate"] += time.perf_counter() - t1 - (run.times["timing"] - timed)
    return _Outcome(init.name, res, validation, timing)


def _check_options(o: PlanOptions) -> None:
    if not isinstance(o, PlanOptions):
        raise InvalidInputError(f"options must be armopt.PlanOptions; got {type(o).__name__}")
    if not isinstance(o.n_waypoints, int) or not 3 <= o.n_waypoints <= schema.MAX_PLAN_WAYPOINTS:
        raise InvalidInputError(f"n_waypoints must be an integer in [3, {schema.MAX_PLAN_WAYPOINTS}]; got {o.n_waypoints!r}")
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
    """The pairs in contact at q, each with what the exact geometry says: its surfaces touch or
    penetrate, or they are apart by less than the contact tolerance (the convex pieces' distance,
    a lower bound, can be several mm below: Baxter's torso pieces against its elbow cylinder)."""
    c = checker.distances(q, CONTACT_TOLERANCE)
    out, seen = [], set()
    for a, b, s, d in zip(c.link, c.other, c.other_is_link, c.distance):
        pair = (checker.link_names[a], checker.link_names[b] if s else checker.obstacle_names[b])
        if pair in seen:
            continue
        seen.add(pair)
        exact = checker.exact_clearance(q, *pair, CONTACT_TOLERANCE)
        if exact > CONTACT_TOLERANCE:
            continue  # the pieces touch, the exact geometry does not
        apart = checker.exact_clearance(q, *pair, 0.0)
        what = (
            f"exact surfaces {apart * 1000:.3f} mm apart, within the {CONTACT_TOLERANCE * 1000:.1f} mm contact tolerance"
            if apart > 0.0
            else "exact surfaces touch or penetrate"
        )
        out.append(f"{pair[0]}–{pair[1]} ({what}; convex pieces {d * 1000:.1f} mm)")
    return ", ".join(out[:5])


def _initializations(run: _Run, goals: _Goals, rng):
    """The lines of :func:`_lines`, then a sampled path (:func:`_sampled`) — or earlier, once
    :data:`SAMPLED_AFTER` of the time limit has gone, so that it is tried within the limit
    whatever the lines cost (its RRT draws from its own generator: the lines are the same either
    way)."""
    sampled = run.opts.sampled_initialization and not run.path
    for init in _lines(run, goals, rng):
        if sampled and run.elapsed() >= SAMPLED_AFTER * run.opts.time_limit:
            sampled = False
            yield from _sampled(run, goals.joints[0], np.random.default_rng([run.opts.seed, 1]))
        yield init
    if sampled:
        yield from _sampled(run, goals.joints[0], np.random.default_rng([run.opts.seed, 1]))


def _lines(run: _Run, goals: _Goals, rng):
    """Straight lines to every goal first, then lines through collision-free via points; if all
    fail, the same lines again with twice the waypoints (``refine_waypoints``). Each is made
    lazily: most plans never need them. Further goals (other IK solutions) are asked for once the
    first goal's straight line has been tried; ``goals.joints`` grows by them."""
    q_start, opts = run.q_start, run.opts
    T, joints = opts.n_waypoints, goals.joints
    yield Initialization("straight", np.linspace(q_start, joints[0], T), joints[0])
    joints.extend(goals.more())
    for g in joints[1:]:
        yield Initialization("straight", np.linspace(q_start, g, T), g)
    vias = []
    for via, g in _via_points(run, joints, rng):
        vias.append((via, g))
        yield Initialization(f"via{len(vias)}", _through(q_start, via, g, T), g)
    T2 = min(2 * T, schema.MAX_PLAN_WAYPOINTS)
    if opts.refine_waypoints and T2 > T:
        for g in joints:
            yield Initialization(f"straight@{T2}", np.linspace(q_start, g, T2), g)
        for i, (via, g) in enumerate(vias):
            yield Initialization(f"via{i + 1}@{T2}", _through(q_start, via, g, T2), g)


def _via_points(run: _Run, joints: list[np.ndarray], rng):
    """Collision-free via points ``(via, goal)`` near the middle of each straight line, the goals
    taken in turn, until ``max_initializations`` lines have been made (the straight ones count)."""
    robot, opts = run.robot, run.opts
    span = robot.upper - robot.lower
    made, tries = len(joints), 0
    while made < opts.max_initializations and tries < 50 * opts.max_initializations:
        tries += 1
        g = joints[(made - len(joints)) % len(joints)]
        scale = 0.15 + 0.35 * rng.random()  # [fraction of each joint's range]
        via = np.clip((run.q_start + g) / 2 + rng.normal(size=robot.n) * scale * span / 2, robot.lower, robot.upper)
        if run.checker.in_collision(via):
            continue
        yield via, g
        made += 1


def _through(q_start: np.ndarray, via: np.ndarray, q_goal: np.ndarray, T: int) -> np.ndarray:
    """T waypoints on the polyline start → via → goal, the via point the ⌊T/2⌋-th."""
    k = T // 2
    return np.vstack([np.linspace(q_start, via, k + 1)[:-1], np.linspace(via, q_goal, T - k)])


def _sampled(run: _Run, q_goal: np.ndarray, rng):
    """The sampling stage: an RRT-Connect path to ``q_goal`` (:func:`armopt.rrt.rrt_connect`,
    within :data:`RRT_TIME_LIMIT` and half the remaining time), resampled to at least
    ``n_waypoints`` as the optimizer's start; if the optimized path does not validate, the sampled
    path itself as it is (``as_is``: validated and timed, not optimized)."""
    budget = min(RRT_TIME_LIMIT, 0.5 * (run.opts.time_limit - run.elapsed()))
    if budget <= 0:
        return
    t0 = time.perf_counter()
    found = rrt_connect(run.checker, run.q_start, q_goal, rng, time_limit=budget)
    run.times["sample"] = run.times.get("sample", 0.0) + time.perf_counter() - t0
    if found.path is None:
        return
    P = found.path
    P[0], P[-1] = run.q_start, q_goal
    yield Initialization("rrt", resample(P, run.opts.n_waypoints), q_goal)
    yield Initialization("rrt (as sampled)", resample(P, 2), q_goal, as_is=True)


def _as_is(Q: np.ndarray) -> OptResult:
    """An initialization taken as the result, without optimizing it."""
    return OptResult(Q, OptStatus.NOT_OPTIMIZED, 0, 0, {}, {}, 0.0)


def _optimize(run: _Run, Q0: np.ndarray, q_goal: np.ndarray) -> OptResult:
    """The optimize stage: SCO from ``Q0`` (T, n), the start (and a joint goal) as hard bounds."""
    robot, opts = run.robot, run.opts
    T, n = Q0.shape
    layout = Layout(T, n)
    lower, upper = np.tile(robot.lower, (T, 1)), np.tile(robot.upper, (T, 1))
    lower[0] = upper[0] = run.q_start
    terms: list = [JointVelocityCost(layout, opts.velocity_cost)]
    if opts.acceleration_cost > 0:
        terms.append(JointAccelerationCost(layout, opts.acceleration_cost))
    pose_term_args = run.pose_term_args
    fixed = (0, T - 1) if pose_term_args is None else (0,)
    terms.append(
        CollisionTerm(
            layout,
            run.checker,
            opts.d_safe,
            opts.d_check,
            opts.collision_coeff,
            substeps=opts.swept_substeps,
            fixed=fixed,
            self_substeps=run.self_substeps,
        )
    )
    if pose_term_args is None:
        lower[-1] = upper[-1] = q_goal  # a joint goal is a hard bound
    else:
        for frame, T_goal, ptol, otol in pose_term_args:
            terms.append(PoseGoalTerm(layout, robot, frame, T_goal, np.multiply(ptol, 0.5), np.multiply(otol, 0.5)))
    terms += tasks.path_terms(layout, robot, run.path)
    problem = TrajectoryProblem(layout, lower, upper, terms)
    budget = max(opts.time_limit - run.elapsed(), 1e-3)
    params = replace(opts.sqp, max_time=budget if opts.sqp.max_time is None else min(opts.sqp.max_time, budget))
    return optimize(problem, Q0, params, run.callback)


def _validate(run: _Run, Q: np.ndarray) -> Validation:
    """The validation stage, independent of the optimizer's model: joint limits, start, goal, and
    the exact continuous collision check of the polyline through the waypoints."""
    robot, goal = run.robot, run.goal
    empty = PathCheck(False)
    if not np.all(robot.within_limits(Q, LIMIT_TOLERANCE)):
        return Validation(PlanStatus.JOINT_LIMITS, empty)
    if np.max(np.abs(Q[0] - run.q_start)) > 1e-6:
        return Validation(PlanStatus.START_NOT_MATCHED, empty)
    if isinstance(goal, JointGoal):
        if np.max(np.abs(Q[-1] - np.asarray(goal.q, dtype=float))) > goal.tolerance:
            return Validation(PlanStatus.GOAL_NOT_REACHED, empty)
    else:
        for g, T in run.T_check or ():
            if not tasks.goal_reached(g, *pose_errors(robot.fk(Q[-1], g.frame), T)):
                return Validation(PlanStatus.GOAL_NOT_REACHED, empty)
    check = run.checker.check_path(Q, tolerance=run.tolerance)
    return Validation(PlanStatus.SUCCESS if check.collision_free else PlanStatus.COLLISION, check)


def _time(run: _Run, Q: np.ndarray) -> Timing:
    """The timing stage for a validated polyline Q.

    Both motions must be valid (the bench's definition of success): the polyline, validated
    before, and the timed trajectory the controller executes. A smooth timing is kept only if its
    exact position extremes stay within the limits and its own exact continuous check passes;
    otherwise the polyline is timed with stops at every waypoint, which follow it exactly.
    """
    robot, opts = run.robot, run.opts
    method = TimeParameterization(opts.time_parameterization)
    if method is TimeParameterization.NONE:
        return _NO_TIMING
    if method in (TimeParameterization.JERK_LIMITED, TimeParameterization.TORQUE_LIMITED):
        return _time_limited(run, Q, method)
    v = robot.velocity_limits * opts.velocity_scaling
    a = robot.acceleration_limits * opts.acceleration_scaling
    if method is TimeParameterization.SPLINE:
        limits = (robot.lower, robot.upper)
        smooth = _smooth(run, Q, method, lambda W: functools.partial(cubic_spline, W, v, a, position_limits=limits))
        if smooth is not None:
            return smooth
    traj = _timed(run, lambda: point_to_point(Q, v, a))  # phase-synchronized: the polyline just validated
    fallback = "" if method is TimeParameterization.TRAPEZOID else "the spline left the limits or cut a corner"
    return _checked_stops(run, traj, TimeParameterization.TRAPEZOID, fallback)


def _checked_stops(run: _Run, traj: TimedTrajectory, method: TimeParameterization, fallback: str) -> Timing:
    """A timing that stops at every waypoint, checked like any other: it follows the validated
    polyline, but the check's probes fall elsewhere on it, and between probes a motion is only
    known to keep ``path_check.KEEP`` of the tolerance (a UR5 plan's stops read a contact its
    polyline's check had passed between two probes). COLLISION if it touches."""
    checked = run.checker.check_trajectory(traj, tolerance=run.tolerance)
    if not checked.collision_free:
        return Timing(PlanStatus.COLLISION, None, TimeParameterization.NONE, fallback)
    return Timing(PlanStatus.SUCCESS, traj, method, fallback, check=checked)


def _timed(run: _Run, make: Callable[[], TimedTrajectory]) -> TimedTrajectory:
    """``make()``'s trajectory with the robot's joint names, its time counted as timing."""
    t0 = time.perf_counter()
    try:
        traj = make()
    finally:
        run.times["timing"] += time.perf_counter() - t0
    traj.joint_names = list(run.robot.joint_names)
    return traj


def _smooth(run: _Run, Q: np.ndarray, method: TimeParameterization, make) -> Timing | None:
    """The smooth timing ``make(W)()`` of Q, kept if :func:`_smooth_check` passes it, else fitted
    again through densified waypoints (the polyline's midpoints as knots: it hugs its corners
    closer), :data:`SPLINE_DENSIFY` times; None if none is kept (the caller stops at every
    waypoint). A :class:`TimingError` on Q itself is raised; on a refit, it ends the refits."""
    Qs = Q
    for attempt in range(SPLINE_DENSIFY + 1):
        try:
            traj = _timed(run, make(Qs))
        except TimingError:
            if attempt == 0:
                raise
            return None
        checked = _smooth_check(run, traj)
        if checked is not None:
            return Timing(PlanStatus.SUCCESS, traj, method, check=checked)
        Qs = tasks.densify(Qs)
    return None


def _smooth_check(run: _Run, traj: TimedTrajectory) -> PathCheck | None:
    """The exact check of a smooth trajectory that stays within the limits and is collision-free
    (None if it is not: the caller then stops at every waypoint)."""
    robot = run.robot
    lo, hi = traj.position_bounds()
    if not (np.all(lo >= robot.lower - LIMIT_TOLERANCE) and np.all(hi <= robot.upper + LIMIT_TOLERANCE)):
        return None
    checked = run.checker.check_trajectory(traj, tolerance=run.tolerance)
    return checked if checked.collision_free else None


def _time_limited(run: _Run, Q: np.ndarray, method: TimeParameterization) -> Timing:
    """Jerk- or torque-limited timing, kept if within the joint limits and collision-free (refit
    through densified waypoints, as the spline is, if it cuts a corner), else the same timing
    stopping at every waypoint (exactly the validated polyline)."""
    robot, opts = run.robot, run.opts
    v = robot.velocity_limits * opts.velocity_scaling
    a = robot.acceleration_limits * opts.acceleration_scaling

    def make(W: np.ndarray, stop: bool) -> Callable[[], TimedTrajectory]:
        if method is TimeParameterization.JERK_LIMITED:
            j = default_jerk_limits(a, robot.n) if opts.jerk_limits is None else opts.jerk_limits
            return lambda: jerk_limited(W, v, a, j, stop_at_waypoints=stop, position_limits=(robot.lower, robot.upper))
        return lambda: torque_limited(robot, W, v, a, opts.payload, stop_at_waypoints=stop)

    try:
        smooth = _smooth(run, Q, method, lambda W: make(W, False))
        if smooth is not None:
            return smooth
        stops = _timed(run, make(Q, True))
    except TimingError:
        return Timing(PlanStatus.TORQUE_LIMITS, None, TimeParameterization.NONE)
    return _checked_stops(run, stops, method, "stops at every waypoint: the smooth timing left the limits or cut a corner")


def _enforce_path(run: _Run, Q: np.ndarray, timing: Timing) -> Timing:
    """Path constraints proven on the timed motion; a smooth timing that leaves them is replaced
    by stops at every waypoint (:func:`armopt.tasks.enforce`)."""
    status, traj, _ = tasks.enforce(run.robot, run.path, Q, timing.trajectory, timing.label, run.opts)
    if status is not PlanStatus.SUCCESS:
        return Timing(status, None, TimeParameterization.NONE)
    if traj is timing.trajectory:
        return timing
    return _checked_stops(run, traj, TimeParameterization.TRAPEZOID, "the smooth timing left a path constraint")


def _insert_waypoint(Q: np.ndarray, segment: int, fraction: float) -> np.ndarray:
    """Q with the configuration at ``fraction`` of ``segment`` inserted as a waypoint."""
    q = Q[segment] + fraction * (Q[segment + 1] - Q[segment])
    return np.insert(Q, segment + 1, q, axis=0)
