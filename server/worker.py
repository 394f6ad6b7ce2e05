"""What the solver processes run. Every function takes a request (validated once, by the service)
and returns plain data; an ArmoptError
comes back as ``{"error": {...}}`` (so it crosses the process boundary intact) and becomes a 4xx."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import threading
import time

import numpy as np
from armopt_server.limits import MAX_SAMPLES, ROUTE_TIME_LIMIT
from armopt_server.models import CheckRequest, IKReply, IKRequest, PlanRequest, TimingReply, TimingRequest, TimingSamples
from armopt_server.registry import RobotSpec

import armopt
from armopt import schema
from armopt.errors import ArmoptError, UnknownNameError
from armopt.problem import build_problem
from armopt.timing import cubic_spline, default_jerk_limits, inverse_dynamics, jerk_limited, point_to_point, torque_limited


class Deadline(BaseException):
    """Raised into a solve by :func:`deadline` (a BaseException: no ``except Exception`` inside the
    library swallows it)."""


#: What a plan's hard stop leaves for its reply to reach the client (building and encoding the
#: result, storing it, sending it) [fraction of the time limit, s].
REPLY_RESERVE = (0.03, 0.01)


@contextlib.contextmanager
def deadline(seconds: float):
    """Raise :class:`Deadline` in this (the solver process's main) thread after ``seconds`` [s].

    Python runs the signal handler between bytecodes, never inside a C call (PIQP, OSQP, coal, pinocchio)
    or compiled kernel, and the library's caches (the robot cache, the checker's per-robot data)
    are assigned only once complete, so an interrupted solve leaves nothing half-built behind and
    the process serves on.
    """

    def stop(signum, frame):
        raise Deadline

    previous = signal.signal(signal.SIGALRM, stop)
    signal.setitimer(signal.ITIMER_REAL, max(seconds, 1e-3))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def _over_time(route: str) -> dict:
    message = f"{route} did not finish within {ROUTE_TIME_LIMIT:.0f} s; ask for less (fewer waypoints, obstacles, attempts or solutions)"
    return {"error": {"type": "InvalidInputError", "kind": "invalid", "message": message}}


def _error(exc: ArmoptError) -> dict:
    kind = "not_found" if isinstance(exc, UnknownNameError) and exc.kind == "robot" else "invalid"
    return {"error": {"type": type(exc).__name__, "kind": kind, "message": str(exc)}}


def exit_with_parent(parent_pid: int) -> None:
    """Process initializer: leave as soon as the service that started this process is gone, so a
    killed server never leaves solver processes behind."""

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent_pid:
                os._exit(0)

    threading.Thread(target=watch, name="armopt-parent-watch", daemon=True).start()


#: Where live progress goes (the viewer's queue), set by :func:`send_progress_to` when the process starts.
_PROGRESS = None


def send_progress_to(queue) -> None:
    """Process initializer: plans asked for live progress put their iterates on ``queue``."""
    global _PROGRESS
    _PROGRESS = queue


def warm_up() -> bool:
    """Import everything and load the compiled kernels once (a solver process's initializer), so the
    first real request does not pay for it."""
    from armopt import kernels

    kernels.warm_up()
    return True


def _group_robot(spec: RobotSpec, joint_names: list[str] | None, fixed_joints: dict[str, float] | None) -> armopt.Robot:
    """The registered robot, or the same robot planning ``joint_names`` (another group) with
    ``fixed_joints`` held; names that only reorder the registered group keep the robot."""
    robot = spec.load()
    if fixed_joints or (joint_names is not None and sorted(joint_names) != sorted(robot.joint_names)):
        return spec.load(joints=joint_names, fixed_joints=fixed_joints)
    return robot


def plan(spec: RobotSpec, body: dict | PlanRequest, plan_id: str, live: bool = False, arrived: float | None = None) -> dict:
    """Plan; with ``live``, the iterates also go to the viewer (at most 20 a second).

    The planner checks its time limit between QP solves and validations, and one of those can take
    seconds on the largest problems the limits allow (measured: the first QP of 256 waypoints among
    256 obstacles, ~3 s here). So a plan still running when the request (which reached the service
    at ``arrived``, ``time.monotonic()``) has used its time limit less :data:`REPLY_RESERVE` is
    interrupted and answered ``status: "time_limit"``.
    """
    t0 = time.perf_counter()
    arrived = time.monotonic() if arrived is None else arrived
    progress = _PROGRESS if live else None
    try:
        req = body if isinstance(body, PlanRequest) else PlanRequest.model_validate(body)
        robot = _group_robot(spec, req.joint_names, req.fixed_joints)
        kind = req.goal.kind(req.goal_kind)
        # The request was validated once, at the service; here it is only put in the robot's joint order.
        problem = build_problem(req.id or plan_id, robot, req.start, req.goal, armopt.Scene.from_obstacles(req.obstacles), req.joint_names)
        goal = problem.goal(kind)
        options = req.options
        callback = None
        if progress is not None:
            last = [0.0]

            def callback(Q, record):
                now = time.monotonic()
                if now - last[0] >= 0.05:  # at most 20 updates a second
                    last[0] = now
                    message = {"plan_id": plan_id, "robot": spec.id, "iteration": record.iteration, "merit": record.new_merit}
                    message |= {"joint_names": req.joint_names, "fixed_joints": req.fixed_joints}  # the viewer's group
                    progress.put(("progress", {**message, "waypoints": Q.tolist()}))

        t_plan = time.perf_counter()
        try:
            frac, fixed = REPLY_RESERVE
            with deadline(arrived + options.time_limit * (1.0 - frac) - fixed - time.monotonic()):
                result = armopt.plan(
                    robot,
                    problem.scene,
                    problem.start,
                    goal,
                    options,
                    callback=callback,
                    constraints=list(req.constraints) or None,
                    attached=list(req.attached),
                    allowed_contacts=[tuple(p) for p in req.allowed_contacts],
                )
        except Deadline:
            elapsed = time.perf_counter() - t_plan
            diagnostics = armopt.planner.PlanDiagnostics(times={"total": elapsed})
            message = f"stopped at the time limit of {options.time_limit} s, in the middle of a solve: no motion found by then"
            result = armopt.PlanResult(False, armopt.PlanStatus.TIME_LIMIT, message, None, None, list(robot.joint_names), diagnostics)
        if progress is not None:
            progress.put(("progress", {"plan_id": plan_id, "robot": spec.id, "done": True}))
        # Encoded here, once (armopt.schema: the one encoding): the service sends these bytes as the
        # response and stores them.
        return {
            "success": result.success,
            "status": result.status.value,
            "json": schema.dump_json(result),
            "worker_time": time.perf_counter() - t0,
            "plan_time": result.diagnostics.times["total"],
        }
    except ArmoptError as exc:
        return _error(exc)


def ik(spec: RobotSpec, body: dict | IKRequest) -> dict:
    try:
        with deadline(ROUTE_TIME_LIMIT):
            return _ik(spec, body)
    except Deadline:
        return _over_time("the IK request")


def _ik(spec: RobotSpec, body: dict | IKRequest) -> dict:
    try:
        req = body if isinstance(body, IKRequest) else IKRequest.model_validate(body)
        robot = armopt.attached.robot_with(spec.load(), list(req.attached))
        scene = armopt.Scene.from_obstacles(req.obstacles or ()) if req.obstacles or req.attached else None
        t = req.target
        res = armopt.solve_ik(
            robot,
            (t.position, t.quaternion_wxyz),
            t.frame,
            req.method,
            req.q0,
            scene,
            n_solutions=req.n_solutions,
            weights=req.weights if req.weights is not None else armopt.tasks.ik_weights([t]),
            options=req.options,
        )
        reply = IKReply(
            **{f.name: getattr(res, f.name) for f in dataclasses.fields(res)},
            joint_names=robot.joint_names,
            frame=t.frame or robot.tip_link,
        )
        return schema.dump(reply)
    except ArmoptError as exc:
        return _error(exc)


def timing(spec: RobotSpec | None, body: dict | TimingRequest) -> dict:
    try:
        with deadline(ROUTE_TIME_LIMIT):
            return _timing(spec, body)
    except Deadline:
        return _over_time("the timing request")


def _timing(spec: RobotSpec | None, body: dict | TimingRequest) -> dict:
    try:
        req = body if isinstance(body, TimingRequest) else TimingRequest.model_validate(body)
        W = np.asarray(req.waypoints, dtype=float)
        names = None
        if spec is not None:
            robot = spec.load()
            W = robot.check_configuration(W, "waypoints")
            vmax = robot.velocity_limits if req.vmax is None else req.vmax
            amax = robot.acceleration_limits if req.amax is None else req.amax
            names = robot.joint_names
        else:
            if req.vmax is None or req.amax is None:
                raise armopt.InvalidInputError("give 'robot' (its limits are used) or both 'vmax' and 'amax'")
            vmax, amax = req.vmax, req.amax
        vmax = np.asarray(vmax, dtype=float) * req.velocity_scaling
        amax = np.asarray(amax, dtype=float) * req.acceleration_scaling
        jmax = payload = None
        if req.method == "jerk_limited":
            jmax = default_jerk_limits(amax, W.shape[1]) if req.jmax is None else np.asarray(req.jmax, dtype=float)
            limits = (robot.lower, robot.upper) if spec is not None else None
            traj = jerk_limited(W, vmax, amax, jmax, subdivisions=max(req.subdivisions, 2), position_limits=limits)
        elif req.method == "torque_limited":
            if spec is None:
                raise armopt.InvalidInputError("torque_limited needs 'robot' (its inertias and effort limits)")
            payload = req.payload
            traj = torque_limited(robot, W, vmax, amax, payload)
        elif req.method == "spline":
            limits = (robot.lower, robot.upper) if spec is not None else None  # stopped on a limit it would pass
            traj = cubic_spline(W, vmax, amax, subdivisions=req.subdivisions, position_limits=limits)
        else:
            traj = point_to_point(W, vmax, amax)
        traj.joint_names = names
        samples = None
        if req.sample_period is not None:
            if traj.duration / req.sample_period + 1 > MAX_SAMPLES:
                raise armopt.InvalidInputError(
                    f"sample_period {req.sample_period} s gives {traj.duration / req.sample_period + 1:.0f} samples over the "
                    f"{traj.duration:.3g} s trajectory; at most {MAX_SAMPLES} are allowed (choose sample_period >= "
                    f"{traj.duration / (MAX_SAMPLES - 1):.3g} s)"
                )
            t, q, qd, qdd = traj.resample(req.sample_period)
            efforts = inverse_dynamics(robot, traj, t, payload) if req.method == "torque_limited" else None
            samples = TimingSamples(times=t, positions=q, velocities=qd, accelerations=qdd, jerks=traj.sample_jerk(t), efforts=efforts)
        reply = TimingReply(
            method=req.method,
            duration=traj.duration,
            trajectory=traj,
            max_violation=traj.max_violation(vmax, amax, jmax),
            jmax=None if jmax is None else jmax if np.ndim(jmax) else float(jmax),
            samples=samples,
        )
        return reply.model_dump(mode="json", exclude_none=True)
    except ArmoptError as exc:
        return _error(exc)


def check(spec: RobotSpec, body: dict | CheckRequest) -> dict:
    try:
        with deadline(ROUTE_TIME_LIMIT):
            return _check(spec, body)
    except Deadline:
        return _over_time("the check request")


def _check(spec: RobotSpec, body: dict | CheckRequest) -> dict:
    try:
        req = body if isinstance(body, CheckRequest) else CheckRequest.model_validate(body)
        robot = armopt.attached.robot_with(spec.load(), list(req.attached))
        checker = armopt.CollisionChecker(robot, armopt.Scene.from_obstacles(req.obstacles))
        if req.q is not None:
            q = robot.check_configuration(req.q, "q")
            c = checker.distances(q, req.max_distance)
            names = checker.obstacle_names
            contacts = [
                {
                    "link": checker.link_names[a],
                    "other": checker.link_names[b] if s else names[b],
                    "self": bool(s),
                    "distance": float(d),
                    "point": p.tolist(),
                    "normal": nn.tolist(),
                }
                for a, b, s, d, p, nn in zip(c.link, c.other, c.other_is_link, c.distance, c.point, c.normal)
            ]
            md = checker.min_distance(q)
            return {
                "in_collision": checker.in_collision(q),
                "within_limits": bool(robot.within_limits(q)),
                "min_distance": md if np.isfinite(md) else None,
                "contacts": contacts,
            }
        Q = robot.check_configuration(req.path, "path")
        if Q.ndim != 2:
            raise armopt.InvalidInputError("path must be a list of configurations")
        return {**checker.check_path(Q).to_dict(), "within_limits": bool(np.all(robot.within_limits(Q)))}
    except ArmoptError as exc:
        return _error(exc)
