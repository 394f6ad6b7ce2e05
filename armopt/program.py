"""Motion programs: a list of segments (joint goals, pose goals, linear moves) planned as one timed
trajectory that stops between segments — the approach / grasp / retreat of a pick.

Each segment is planned with :func:`armopt.plan` from where the previous one ended, and every
segment's timed motion starts and ends at rest, so their concatenation is one continuous timed
trajectory (positions and velocities continuous; the acceleration may jump at a stop, within the
limits on both sides).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from armopt.errors import InvalidInputError
from armopt.planner import JointGoal, PlanOptions, PlanResult, PlanStatus, PoseGoal, plan
from armopt.timing import TimedTrajectory


@dataclass(frozen=True)
class Segment:
    """One move of a program.

    Attributes:
        goal: a :class:`armopt.JointGoal`, a :class:`armopt.PoseGoal` or a list of PoseGoals.
        constraints: path constraints of this move (e.g. ``[armopt.LinearMotion("panda_hand")]``).
        options: :class:`armopt.PlanOptions` of this move (None: the program's).
    """

    goal: JointGoal | PoseGoal | list[PoseGoal]
    constraints: tuple = ()
    options: PlanOptions | None = None


@dataclass
class ProgramResult:
    """Outcome of :func:`plan_program`.

    Attributes:
        success: every segment was planned, validated and timed.
        status: SUCCESS, or the first failing segment's :class:`armopt.PlanStatus`.
        message: what happened; failed_segment: index of the first failing segment (None on success).
        segments: each planned segment's :class:`armopt.PlanResult`, in order (up to the failing one).
        trajectory: the whole program's timed trajectory (None unless ``success`` and timed).
        stops: the times at which one segment ends and the next begins [s].
    """

    success: bool
    status: PlanStatus
    message: str
    segments: list[PlanResult] = field(default_factory=list)
    trajectory: TimedTrajectory | None = None
    failed_segment: int | None = None
    stops: list[float] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return self.trajectory.duration if self.trajectory is not None else 0.0


def plan_program(robot, scene, start, segments, options: PlanOptions | None = None, *, checker=None, **plan_args) -> ProgramResult:
    """Plan ``segments`` one after another from ``start`` as one timed trajectory stopping between them.

    Args:
        robot: an :class:`armopt.Robot`; scene: an :class:`armopt.Scene`; start: (n,) configuration.
        segments: a list of :class:`Segment` (a bare goal is a segment without constraints).
        options: :class:`armopt.PlanOptions` for every segment without its own.
        checker: a :class:`armopt.CollisionChecker` to reuse; plan_args: passed to every :func:`armopt.plan`.

    Returns:
        A :class:`ProgramResult`; a segment that cannot be planned ends the program with its status.

    Raises:
        InvalidInputError: an empty program or a segment that is not a goal or a Segment.
    """
    if not isinstance(segments, (list, tuple)) or not segments:
        raise InvalidInputError("segments must be a non-empty list of armopt.Segment (or goals)")
    segs = []
    for i, s in enumerate(segments):
        if isinstance(s, (JointGoal, PoseGoal)) or (isinstance(s, (list, tuple)) and s and all(isinstance(g, PoseGoal) for g in s)):
            s = Segment(s if isinstance(s, (JointGoal, PoseGoal)) else list(s))
        if not isinstance(s, Segment):
            raise InvalidInputError(f"segments[{i}] must be an armopt.Segment, a JointGoal or a PoseGoal; got {type(s).__name__}")
        segs.append(s)
    if checker is None:
        from armopt.collision import CollisionChecker

        checker = CollisionChecker(robot, scene)
    q = robot.check_configuration(start, "start")
    results: list[PlanResult] = []
    for i, s in enumerate(segs):
        r = plan(robot, scene, q, s.goal, s.options or options, checker=checker, constraints=list(s.constraints) or None, **plan_args)
        results.append(r)
        if not r.success or r.waypoints is None:
            return ProgramResult(False, r.status, f"segment {i} failed: {r.message}", results, None, i)
        q = r.waypoints[-1]
    trajs = [r.trajectory for r in results if r.trajectory is not None]
    if len(trajs) < len(results):
        return ProgramResult(True, PlanStatus.SUCCESS, f"{len(segs)} segments planned (not timed)", results)
    traj, stops = concatenate(trajs)
    traj.joint_names = list(robot.joint_names)
    return ProgramResult(True, PlanStatus.SUCCESS, f"{len(segs)} segments planned, {traj.duration:.2f} s", results, traj, None, stops)


def concatenate(trajectories: list[TimedTrajectory]) -> tuple[TimedTrajectory, list[float]]:
    """One trajectory running ``trajectories`` back to back (each from rest to rest), and the
    times [s] where one ends and the next begins."""
    breaks, coeffs, stops, offset = [np.zeros(1)], [], [], 0.0
    for t in trajectories:
        breaks.append(t.breaks[1:] - t.breaks[0] + offset)
        coeffs.append(t.coefficients)
        offset += t.duration
        stops.append(offset)
    return TimedTrajectory(np.concatenate(breaks), np.concatenate(coeffs)), stops[:-1]
