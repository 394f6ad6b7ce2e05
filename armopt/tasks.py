"""The planner's task pieces: per-axis goal tolerances, path constraints (terms, line
initialization, the dense check of the timed motion) — kept out of :mod:`armopt.planner` so that
its pipeline stays one page."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from armopt._validate import positive_float
from armopt.constraints import INF, _axis_tolerances, _Line, _Pose, check_trajectory, configuration_errors, interpolate_poses
from armopt.constraints import resolve as _resolve
from armopt.errors import InvalidInputError
from armopt.ik.solvers import IKOptions, Method, PoseProblem
from armopt.ik.target import PoseTarget
from armopt.sco.path import PathPoseTerm

#: Fraction of a path constraint's tolerance the optimizer asks for at the waypoints: the rest is
#: room for the motion between them (measured on the dev problems' level carry, benchmarks/tasks.py).
WAYPOINT_TOLERANCE = 0.5
#: Penalty coefficients of the path constraint rows [1/m or 1/rad]. A LinearMotion's weigh 5x the
#: collision rows' (20), so that the line wins over d_safe, a preference (validation asks for no
#: contact): dev linear approaches 47/50 -> 49/50 (a grasp 15 mm from the table). A PoseConstraint's
#: weigh 10: at 100 the dev level carry (A, 66 tasks) fell from 62 to 60 successes and its plan time
#: ratio to unconstrained rose from 1.3 to 2.9 (benchmarks/tasks.py).
LINE_COEFF = 100.0
POSE_COEFF = 10.0
#: Largest slerp angle between line waypoints [rad].
LINE_ANGLE_STEP = 0.05
#: Waypoints a LinearMotion (or a densified plan) may have at most [1] (the service's n_waypoints bound).
MAX_WAYPOINTS = 256


def goal_tolerances(goal) -> tuple[np.ndarray | float, np.ndarray | float]:
    """A pose goal's (position, orientation) tolerances: each a positive float (a bound on the
    error's norm) or (3,) per-axis bounds in the goal frame (``inf`` frees an axis)."""
    out = []
    for name in ("position_tolerance", "orientation_tolerance"):
        v = getattr(goal, name)
        out.append(positive_float(v, f"goal.{name}") if np.ndim(v) == 0 else _axis_tolerances(v, f"goal.{name}"))
    return out[0], out[1]


def ik_weights(goals) -> list | None:
    """IK weights for pose goals: 0 on the components their tolerances free, else 1 (None: all 1)."""
    ws = []
    for g in goals:
        p, o = goal_tolerances(g)
        ws.append(np.r_[np.broadcast_to(np.isfinite(p), 3), np.broadcast_to(np.isfinite(o), 3)].astype(float))
        if not ws[-1].any():
            raise InvalidInputError(
                f"the pose goal of {g.frame!r} frees every axis (position_tolerance and orientation_tolerance all inf): "
                "it asks for nothing; give a finite tolerance to at least one axis, or use a JointGoal"
            )
    if all(np.all(w == 1.0) for w in ws):
        return None
    return ws[0] if len(ws) == 1 else ws


def goal_reached(goal, ep: np.ndarray, er: np.ndarray) -> bool:
    """Whether the goal-frame errors (ep [m], er [rad]) are within the goal's tolerances."""
    ok = True
    for e, tol in zip((ep, er), goal_tolerances(goal)):
        ok &= bool(np.linalg.norm(e) <= tol) if np.ndim(tol) == 0 else bool(np.all(np.abs(e) <= tol))
    return ok


def resolve(robot, constraints, q_start, q_goal, pose_goals) -> list:
    """Resolved path constraints; a LinearMotion ends at the goal's pose of its frame (a joint
    goal's forward kinematics, or the one pose goal's target)."""
    if constraints is None or (isinstance(constraints, (list, tuple)) and not constraints):
        return []
    if not isinstance(constraints, (list, tuple)):
        raise InvalidInputError(
            f"constraints must be a list of armopt.PoseConstraint / armopt.LinearMotion; got {type(constraints).__name__}"
        )
    from armopt.constraints import LinearMotion

    frame, T_goal = None, None
    lines = [c for c in constraints if isinstance(c, LinearMotion)]
    if len(lines) > 1:
        raise InvalidInputError(f"at most one LinearMotion per plan; got {len(lines)}")
    if lines:
        if q_goal is not None:
            frame, T_goal = lines[0].frame, robot.fk(q_goal, lines[0].frame)
        elif len(pose_goals) == 1:
            g, T_goal = pose_goals[0]
            frame = g.frame
            if robot.frame_id(lines[0].frame) != robot.frame_id(frame):
                raise InvalidInputError(f"the LinearMotion's frame {lines[0].frame!r} must be the pose goal's frame {frame!r}")
            if any(np.ndim(t) != 0 for t in goal_tolerances(g)):
                raise InvalidInputError("a LinearMotion needs a pose goal with scalar tolerances (the line ends at one pose)")
        else:
            raise InvalidInputError("a LinearMotion needs one goal: a JointGoal or a single PoseGoal")
    return _resolve(
        robot, constraints, np.asarray(q_start, dtype=float), T_goal, frame if frame is not None else lines[0].frame if lines else None
    )


def endpoint_violation(robot, path, q_start, q_goal) -> str:
    """A message if the start (or a joint goal) violates a path constraint, else ''."""
    for name, q in (("start", q_start), ("goal", q_goal)):
        if q is None:
            continue
        ratio = configuration_errors(robot, [it for it in path if isinstance(it, _Pose)], q)[0]
        if ratio > 1.0:
            return f"the {name} violates a path constraint (error {ratio:.2f}x its tolerance)"
    return ""


def prepare(robot, path, q_start, q_goal, goals: list, opts, checker):
    """Options and a first trajectory for the path: with a LinearMotion, waypoints every
    ``spacing`` along the line, tracked by IK from the start (the first initialization, and its last
    configuration the first goal of a pose goal). Returns (options, Q_line or None)."""
    line = next((it for it in path if isinstance(it, _Line)), None)
    if line is None:
        return opts, None
    segs = max(opts.n_waypoints - 1, int(np.ceil(line.length / line.spacing)), int(np.ceil(line.angle / LINE_ANGLE_STEP)))
    if segs + 1 > MAX_WAYPOINTS:
        raise InvalidInputError(
            f"the LinearMotion needs {segs + 1} waypoints at spacing {line.spacing} m ({line.length:.3f} m, {line.angle:.2f} rad); "
            f"at most {MAX_WAYPOINTS}: raise its spacing"
        )
    opts = replace(opts, n_waypoints=segs + 1)
    targets = interpolate_poses(line.T0, line.T1, np.linspace(0.0, 1.0, segs + 1))
    tracked = [np.asarray(q_start, dtype=float)]
    ik = IKOptions(position_tolerance=1e-5, orientation_tolerance=1e-4)
    for T in targets[1:]:
        res = PoseProblem(robot, line.frame_id, PoseTarget(T, np.ones(6)), ik).solve(Method.LM, tracked[-1])
        if not res.converged or np.max(np.abs(res.q - tracked[-1])) > 0.5:
            return opts, None  # the line leaves the reachable set (or jumps a branch): plain initializations
        tracked.append(res.q)
    Q = np.array(tracked)
    if q_goal is not None:
        if np.max(np.abs(Q[-1] - q_goal)) > 1e-3:
            return opts, None  # the line reaches the goal pose in another configuration
        Q[-1] = q_goal
    elif not checker.in_collision(Q[-1]):
        goals.insert(0, Q[-1])
    return opts, Q


def project(robot, path, Q: np.ndarray) -> np.ndarray:
    """An initialization with its interior waypoints moved onto a single pose constraint: each
    waypoint violating it gets a few LM steps on the constrained components only (the freed ones
    weigh 0), from where it was; the SQP then mostly deals with collisions. Other paths: Q as is."""
    if len(path) != 1 or not isinstance(path[0], _Pose):
        return Q
    it = path[0]
    ratio = configuration_errors(robot, path, Q[1:-1])
    if not np.any(ratio > WAYPOINT_TOLERANCE):
        return Q
    problem = PoseProblem(robot, it.frame_id, PoseTarget(it.T_target, it.mask.astype(float)), IKOptions(max_iterations=15))
    out = Q.copy()
    for k in np.flatnonzero(ratio > WAYPOINT_TOLERANCE):
        res = problem.solve(Method.LM, Q[k + 1])
        if configuration_errors(robot, path, res.q)[0] < ratio[k]:
            out[k + 1] = res.q
    return out


def projected(robot, path, inits):
    """Each initialization moved onto the path constraint (:func:`project`) and, when that changed
    it, also as it was (a projection can swing the arm into an obstacle). Dev level carry A (66
    tasks): 62 -> 64 successes with the unprojected ones tried too, plan time ratio to unconstrained
    1.33 -> 1.20 (benchmarks/tasks.py)."""
    for name, Q0, g in inits:
        P = project(robot, path, Q0)
        if P is Q0:
            yield name, Q0, g
            continue
        yield f"{name}+projected", P, g
        yield name, Q0, g


def path_terms(layout, robot, path) -> list:
    """SQP terms for resolved path constraints: a pose constraint at every waypoint but the start,
    a LinearMotion's interpolated pose at each waypoint (within tolerance / (2√3) per component)."""
    terms = []
    free = range(1, layout.T)
    for k, it in enumerate(path):
        if isinstance(it, _Pose):
            tol = np.where(np.isfinite(it.tol6), it.tol6 * WAYPOINT_TOLERANCE, INF)
            terms.append(PathPoseTerm(layout, robot, it.frame_id, it.T_target, tol, free, POSE_COEFF, name=f"path_pose{k}"))
        else:
            s = np.arange(1, layout.T) / (layout.T - 1)
            tol = np.r_[np.full(3, it.tol[0]), np.full(3, it.tol[1])] * WAYPOINT_TOLERANCE / np.sqrt(3.0)
            terms.append(
                PathPoseTerm(layout, robot, it.frame_id, interpolate_poses(it.T0, it.T1, s), tol, free, LINE_COEFF, name=f"linear{k}")
            )
    return terms


def enforce(robot, path, Q: np.ndarray, traj, method: str, opts):
    """(status, trajectory, method) after proving the path constraints on the timed motion; a
    smooth timing that leaves them is replaced by stops at every waypoint (the polyline)."""
    from armopt.planner import PlanStatus

    if traj is not None and check_trajectory(robot, traj, path).satisfied:
        return PlanStatus.SUCCESS, traj, method
    poly = polyline_timing(robot, Q, opts)
    if not check_trajectory(robot, poly, path).satisfied:
        return PlanStatus.CONSTRAINT_VIOLATED, None, "none"
    if traj is None and method == "none":
        return PlanStatus.SUCCESS, None, "none"  # no timing asked: the polyline itself is proven
    return PlanStatus.SUCCESS, poly, "trapezoid (the smooth timing left a path constraint)"


def polyline_timing(robot, Q: np.ndarray, opts):
    """The waypoints' polyline timed with phase-synchronized stops (exactly the validated path)."""
    from armopt.timing import point_to_point

    traj = point_to_point(Q, robot.velocity_limits * opts.velocity_scaling, robot.acceleration_limits * opts.acceleration_scaling)
    traj.joint_names = list(robot.joint_names)
    return traj


def densify(Q: np.ndarray) -> np.ndarray:
    """Q with the midpoint of every segment inserted (2T − 1 waypoints)."""
    out = np.empty((2 * len(Q) - 1, Q.shape[1]))
    out[::2] = Q
    out[1::2] = (Q[:-1] + Q[1:]) / 2
    return out
