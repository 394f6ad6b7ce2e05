"""Planning problems in the bench format (``shared/bench/README.md``): robot, scene, start and goal."""

from __future__ import annotations

import functools
import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armopt._validate import as_float_array
from armopt.errors import ArmoptError, InvalidInputError, ProblemFileError, UnknownNameError
from armopt.groups import JointOrderError
from armopt.robot import Robot
from armopt.scene import Scene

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
class Problem:
    """One planning problem.

    Attributes:
        id: the file's ``id``.
        robot: the robot (cached: problems on one robot share it).
        scene: the obstacles.
        start: (n,) start configuration, in ``robot.joint_names`` order.
        goal_joints: (n,) goal configuration, or None.
        goal_pose: the file's ``goal.pose`` dict (``frame``, ``position``, ``quaternion_wxyz``), or None.
        path: the file it was read from.
        goal_poses: every end effector's goal pose (``goal.poses``; ``[goal_pose]`` when the file
            gives one), as dicts like ``goal_pose``.
    """

    id: str
    robot: Robot
    scene: Scene
    start: np.ndarray
    goal_joints: np.ndarray | None
    goal_pose: dict | None
    path: Path | None = None
    goal_poses: tuple[dict, ...] = ()

    def goal(self, kind: str = "joints"):
        """The problem's goal for :func:`armopt.plan`: ``"joints"`` (a :class:`JointGoal`) or
        ``"pose"`` (a :class:`PoseGoal`, or a list of them, one per end effector)."""
        from armopt.planner import JointGoal, PoseGoal

        if kind == "joints":
            if self.goal_joints is None:
                raise ProblemFileError(f"problem {self.id} has no goal.joints")
            return JointGoal(self.goal_joints)
        if kind == "pose":
            if not self.goal_poses:
                raise ProblemFileError(f"problem {self.id} has no goal.pose")
            goals = [PoseGoal(g.get("frame"), g["position"], g["quaternion_wxyz"]) for g in self.goal_poses]
            return goals[0] if len(goals) == 1 else goals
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
    try:
        start = _reorder(robot, data.get("joint_names"), data["start"], "start")
        goal = data["goal"]
        if not isinstance(goal, dict) or not ({"joints", "pose", "poses"} & set(goal)):
            raise ProblemFileError(f"{where}: 'goal' must hold 'joints' and/or 'pose' (or 'poses')")
        goal_joints = _reorder(robot, data.get("joint_names"), goal["joints"], "goal.joints") if "joints" in goal else None
        poses = goal.get("poses")
        if poses is None:
            poses = [goal["pose"]] if goal.get("pose") is not None else []
        if not isinstance(poses, list):
            raise ProblemFileError(f"{where}: goal.poses must be a list of poses")
        for pose in poses:
            if not isinstance(pose, dict) or not {"position", "quaternion_wxyz"} <= set(pose):
                raise ProblemFileError(f"{where}: goal.pose needs 'position' and 'quaternion_wxyz' (and 'frame')")
            robot.frame_id(pose.get("frame"))
        goal_pose = goal.get("pose", poses[0] if poses else None)
        scene = Scene.from_obstacles(data.get("obstacles", []))
    except ProblemFileError:
        raise
    except ArmoptError as exc:
        raise ProblemFileError(f"{where}: {exc}") from exc
    pid = str(data.get("id", source.stem if source else "problem"))
    return Problem(pid, robot, scene, start, goal_joints, goal_pose, source, tuple(poses))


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
    raise ProblemFileError(f"cannot find the robot {urdf!r} above {source}; pass root= (the bench folder)")
