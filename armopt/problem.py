"""Planning problems in the bench format (``shared/bench/README.md``): robot, scene, start and goal."""

from __future__ import annotations

import functools
import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field

from armopt import schema
from armopt._validate import as_float_array
from armopt.errors import ArmoptError, InvalidInputError, ProblemFileError, UnknownNameError
from armopt.groups import JointOrderError
from armopt.planner import JointGoal, PoseGoal
from armopt.robot import Robot
from armopt.scene import Scene
from armopt.schema import JointVector

#: End effectors a pose goal may place at once (each arm of a multi-armed group its own pose).
MAX_GOAL_FRAMES = 8

_ROBOT_CACHE: dict[tuple, Robot] = {}
_RESOLVED: dict[tuple, tuple] = {}  # load_robot's arguments -> their resolved paths
_CACHE_LOCK = threading.Lock()


def load_robot(
    urdf: str | Path,
    srdf: str | Path | None = None,
    package_dirs=(),
    base_link=None,
    tip_link=None,
    *,
    joints=None,
    group=None,
    fixed_joints=None,
) -> Robot:
    """:meth:`Robot.from_urdf`, cached by resolved paths (and the files' modification times) and group."""
    if isinstance(package_dirs, (str, Path)):
        package_dirs = [package_dirs]
    group_key = (
        None if joints is None else tuple(joints) if not isinstance(joints, str) else joints,
        group,
        None if fixed_joints is None else tuple(sorted(dict(fixed_joints).items())) if isinstance(fixed_joints, dict) else fixed_joints,
    )
    args = (str(urdf), None if srdf is None else str(srdf), tuple(map(str, package_dirs)), base_link, tip_link)
    with _CACHE_LOCK:
        resolved = _RESOLVED.get(args)
    if resolved is None:  # resolving walks every path component: done once per spelling of the paths
        paths = tuple(str(Path(p).resolve()) for p in (urdf, srdf) if p)
        resolved = (paths, tuple(str(Path(p).resolve()) for p in package_dirs))
        with _CACHE_LOCK:
            _RESOLVED[args] = resolved
    try:
        stamp = tuple(os.stat(p).st_mtime_ns for p in resolved[0])
    except OSError:
        stamp = ()
    key = (resolved, stamp, base_link, tip_link, group_key)
    with _CACHE_LOCK:
        robot = _ROBOT_CACHE.get(key)
        if robot is None:
            robot = Robot.from_urdf(urdf, srdf, package_dirs, base_link, tip_link, joints=joints, group=group, fixed_joints=fixed_joints)
            _ROBOT_CACHE[key] = robot
    return robot


@dataclass(frozen=True)
class GoalSpec:
    """A goal in the bench format (problem files and the REST API's ``goal``): a joint goal
    (``joints``, within ``tolerance`` [rad]) and/or a pose goal (``pose``, or ``poses``: one per end
    effector of a multi-armed group; the first is also ``pose``). Where both are given, the
    caller's goal kind picks one (:meth:`resolve`)."""

    __pydantic_config__ = schema.STRICT

    joints: JointVector | None = None
    pose: PoseGoal | None = None
    poses: (
        Annotated[
            list[PoseGoal],
            Field(
                min_length=1,
                max_length=MAX_GOAL_FRAMES,
                description="one pose per end effector (multi-armed groups); the first is also 'pose'",
            ),
        ]
        | None
    ) = None
    tolerance: Annotated[float, Field(gt=0, le=1)] = 1e-3

    def __post_init__(self):
        if self.joints is None and self.pose is None and not self.poses:
            raise InvalidInputError("goal needs 'joints' (a joint vector), 'pose' ({frame, position, quaternion_wxyz}) or 'poses'")

    @property
    def pose_goals(self) -> tuple[PoseGoal, ...]:
        """Every end effector's pose goal (``poses``, else ``[pose]``)."""
        return tuple(self.poses) if self.poses else (self.pose,) if self.pose is not None else ()

    def kind(self, kind: str | None) -> str:
        """``kind`` checked against what the goal holds (None: ``"joints"`` if it has joints, else ``"pose"``)."""
        kind = kind or ("joints" if self.joints is not None else "pose")
        if kind == "joints" and self.joints is None:
            raise InvalidInputError("goal_kind is 'joints' but the goal has no 'joints'")
        if kind == "pose" and not self.pose_goals:
            raise InvalidInputError("goal_kind is 'pose' but the goal has no 'pose' or 'poses'")
        if kind not in ("joints", "pose"):
            raise InvalidInputError(f"kind must be 'joints' or 'pose'; got {kind!r}")
        return kind


@dataclass(frozen=True)
class Problem:
    """One planning problem.

    Attributes:
        id: the file's ``id``.
        robot: the robot (cached: problems on one robot share it).
        scene: the obstacles.
        start: (n,) start configuration, in ``robot.joint_names`` order.
        goal_joints: (n,) goal configuration, or None.
        goal_pose: the file's ``goal.pose`` (a :class:`PoseGoal`), or None.
        path: the file it was read from.
        goal_poses: every end effector's goal pose (``goal.poses``; ``[goal_pose]`` when the file
            gives one).
        goal_tolerance: the joint goal's tolerance [rad].
    """

    id: str
    robot: Robot
    scene: Scene
    start: np.ndarray
    goal_joints: np.ndarray | None
    goal_pose: PoseGoal | None
    path: Path | None = None
    goal_poses: tuple[PoseGoal, ...] = ()
    goal_tolerance: float = 1e-3

    def goal(self, kind: str = "joints"):
        """The problem's goal for :func:`armopt.plan`: ``"joints"`` (a :class:`JointGoal`) or
        ``"pose"`` (a :class:`PoseGoal`, or a list of them, one per end effector)."""
        if kind == "joints":
            if self.goal_joints is None:
                raise ProblemFileError(f"problem {self.id} has no goal.joints")
            return JointGoal(self.goal_joints, self.goal_tolerance)
        if kind == "pose":
            if not self.goal_poses:
                raise ProblemFileError(f"problem {self.id} has no goal.pose")
            return self.goal_poses[0] if len(self.goal_poses) == 1 else list(self.goal_poses)
        raise InvalidInputError(f"kind must be 'joints' or 'pose'; got {kind!r}")


def load_problem(path: str | Path, root: str | Path | None = None) -> Problem:
    """Read a problem file; robot paths are resolved against ``root`` (default: the bench root,
    found as the nearest ancestor of the file that holds the robot's URDF path).

    Raises:
        ProblemFileError: unreadable JSON, missing fields, or joint names that do not match the robot.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ProblemFileError(f"cannot read problem {path}: {exc}") from exc
    return problem_from_dict(data, root=root, source=path)


def problem_from_dict(data: dict, root: str | Path | None = None, source: Path | None = None, robot: Robot | None = None) -> Problem:
    """A :class:`Problem` from a bench-format dict (``robot`` overrides the file's robot entry)."""
    where = str(source) if source else "problem"
    if not isinstance(data, dict):
        raise ProblemFileError(f"{where}: a problem must be a JSON object")
    for key in ("start", "goal"):
        if key not in data:
            raise ProblemFileError(f"{where}: missing {key!r} (see shared/bench/README.md for the format)")
    if robot is None:
        spec = data.get("robot")
        if not isinstance(spec, dict) or "urdf" not in spec:
            raise ProblemFileError(f"{where}: 'robot' must be an object with 'urdf' (and optionally 'srdf', 'package_dirs')")
        base = Path(root) if root is not None else _find_root(source, spec["urdf"])
        names, fixed = data.get("joint_names"), data.get("fixed_joints")
        if names is not None and (not isinstance(names, list) or not all(isinstance(n, str) for n in names)):
            raise ProblemFileError(f"{where}: 'joint_names' must be a list of joint names")
        if fixed is not None and not isinstance(fixed, dict):
            raise ProblemFileError(f"{where}: 'fixed_joints' must be an object {{joint name: value}}")
        load = functools.partial(
            load_robot,
            base / spec["urdf"],
            base / spec["srdf"] if spec.get("srdf") else None,
            [base / p for p in spec.get("package_dirs", [])],
            base_link=spec.get("base_link"),
            tip_link=spec.get("tip_link"),
            fixed_joints=fixed,
        )
        group = names if names is not None and not (spec.get("base_link") or spec.get("tip_link")) else None
        try:
            try:
                robot = load(joints=group)
            except JointOrderError as exc:  # the file's order is only the order of its vectors
                robot = load(joints=exc.tree_order)
        except ArmoptError as exc:
            raise ProblemFileError(f"{where}: {exc}") from exc
    goal = data["goal"]
    if not isinstance(goal, dict) or not ({"joints", "pose", "poses"} & set(goal)):
        raise ProblemFileError(f"{where}: 'goal' must hold 'joints' and/or 'pose' (or 'poses')")
    try:
        goal = schema.load(GoalSpec, goal)
    except InvalidInputError as exc:
        raise ProblemFileError(f"{where}: goal: {exc}") from None
    pid = str(data.get("id", source.stem if source else "problem"))
    try:
        return build_problem(
            pid, robot, data["start"], goal, Scene.from_obstacles(data.get("obstacles", [])), data.get("joint_names"), source
        )
    except ProblemFileError:
        raise
    except ArmoptError as exc:
        raise ProblemFileError(f"{where}: {exc}") from exc


def build_problem(
    pid: str, robot: Robot, start, goal: GoalSpec, scene: Scene, joint_names: list[str] | None = None, source: Path | None = None
) -> Problem:
    """A :class:`Problem` from an already validated goal: ``start`` and ``goal.joints`` (in
    ``joint_names`` order, default the robot's) reordered to the robot's joints, every pose goal's
    frame checked on the robot."""
    start = _reorder(robot, joint_names, start, "start")
    goal_joints = _reorder(robot, joint_names, goal.joints, "goal.joints") if goal.joints is not None else None
    poses = goal.pose_goals
    for pose in poses:
        robot.frame_id(pose.frame)
    goal_pose = goal.pose if goal.pose is not None else (poses[0] if poses else None)
    return Problem(pid, robot, scene, start, goal_joints, goal_pose, source, poses, goal.tolerance)


def _reorder(robot: Robot, names, values, what: str) -> np.ndarray:
    q = as_float_array(values, what, (None,))
    if names is None:
        return robot.check_configuration(q, what)
    if len(names) != len(q):
        raise ProblemFileError(f"{what} has {len(q)} values for {len(names)} joint_names")
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in robot.joint_names if n not in index]
    if missing:
        raise UnknownNameError("joint", missing[0], names)
    return np.array([q[index[n]] for n in robot.joint_names])


def _find_root(source: Path | None, urdf: str) -> Path:
    if source is not None:
        for parent in source.resolve().parents:
            if (parent / urdf).is_file():
                return parent
    raise ProblemFileError(f"cannot find the robot {urdf!r} above {source}; pass root= (the bench folder; armopt plan/view/batch --root)")
