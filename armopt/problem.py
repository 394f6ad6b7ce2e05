"""Planning problems in the bench format (``shared/bench/README.md``): robot, scene, start and goal."""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armopt._validate import as_float_array
from armopt.errors import ArmoptError, ProblemFileError, UnknownNameError
from armopt.robot import Robot
from armopt.scene import Scene

_ROBOT_CACHE: dict[tuple, Robot] = {}
_RESOLVED: dict[tuple, tuple] = {}  # load_robot's arguments -> their resolved paths
_CACHE_LOCK = threading.Lock()


def load_robot(urdf: str | Path, srdf: str | Path | None = None, package_dirs=(), base_link=None, tip_link=None) -> Robot:
    """:meth:`Robot.from_urdf`, cached by resolved paths (and the files' modification times)."""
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
    key = (resolved, stamp, base_link, tip_link)
    with _CACHE_LOCK:
        robot = _ROBOT_CACHE.get(key)
        if robot is None:
            robot = Robot.from_urdf(urdf, srdf, package_dirs, base_link, tip_link)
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
    """

    id: str
    robot: Robot
    scene: Scene
    start: np.ndarray
    goal_joints: np.ndarray | None
    goal_pose: dict | None
    path: Path | None = None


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
        robot = load_robot(
            base / spec["urdf"],
            base / spec["srdf"] if spec.get("srdf") else None,
            [base / p for p in spec.get("package_dirs", [])],
        )
    try:
        start = _reorder(robot, data.get("joint_names"), data["start"], "start")
        goal = data["goal"]
        if not isinstance(goal, dict) or not ({"joints", "pose"} & set(goal)):
            raise ProblemFileError(f"{where}: 'goal' must hold 'joints' and/or 'pose'")
        goal_joints = _reorder(robot, data.get("joint_names"), goal["joints"], "goal.joints") if "joints" in goal else None
        goal_pose = goal.get("pose")
        if goal_pose is not None:
            if not isinstance(goal_pose, dict) or not {"position", "quaternion_wxyz"} <= set(goal_pose):
                raise ProblemFileError(f"{where}: goal.pose needs 'position' and 'quaternion_wxyz' (and 'frame')")
            robot.frame_id(goal_pose.get("frame"))
        scene = Scene.from_obstacles(data.get("obstacles", []))
    except ProblemFileError:
        raise
    except ArmoptError as exc:
        raise ProblemFileError(f"{where}: {exc}") from exc
    return Problem(str(data.get("id", source.stem if source else "problem")), robot, scene, start, goal_joints, goal_pose, source)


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
