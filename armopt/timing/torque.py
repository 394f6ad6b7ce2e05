"""Torque-limited timing: TOPP-RA with the robot's inverse dynamics (pinocchio RNEA) along the spline path.

The geometric path is :func:`~armopt.timing.cubic_spline`'s curve through the waypoints (the one the
planner's ``"spline"`` timing validates); TOPP-RA (Pham & Pham 2018, the ``toppra`` package) finds
the time-optimal speed along it under |τ| ≤ effort, |q̇| ≤ vmax and |q̈| ≤ amax, with
τ = M(q) q̈ + C(q, q̇) q̇ + g(q) written along the path as a(s) s̈ + b(s) ṡ² + c(s) (pinocchio RNEA
at each grid point, the payload included). toppra is the reference implementation of exactly this
reachability analysis, so armopt calls it. Its constraints hold on its grid only; armopt joins the
grid's states (positions, velocities p′(s) ṡ, times from the speed profile) by cubic Hermite pieces
(C¹: the time-optimal acceleration jumps where a constraint switches), then checks the result
— velocity and acceleration exactly, torque by RNEA at 5 points of every piece, both ends included —
halves the grid intervals that fail and runs TOPP-RA again (at most REFINE_ROUNDS times), and as a
last resort slows the whole trajectory down until every check passes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from armopt._validate import as_float_array, positive_float
from armopt.errors import InvalidInputError, RobotModelError
from armopt.timing.jerk import TimingError
from armopt.timing.spline import cubic_spline
from armopt.timing.trajectory import TimedTrajectory, check_limits, check_waypoints

#: TOPP-RA keeps this fraction below every limit on its grid, so that the motion between grid
#: points (whose peaks fall between them) stays within the limits; the grid refinement does the rest.
#: Measured on random smooth and random-walk paths (benchmarks/timing.py): 1 % vs 2 % the same
#: violations (none) and ~1 % shorter.
DEFAULT_MARGIN = 0.01
#: Grid points per piece of the geometric path to start from (TOPP-RA: ~100 points for a 7×50 path).
GRID_PER_PIECE = 2
#: Grid points at least, however few the pieces (a coarse grid misses where the limits switch).
MIN_GRID = 100
#: TOPP-RA runs at most: after each, the grid intervals whose joined motion crosses a limit are halved.
REFINE_ROUNDS = 4
#: Torque checks per piece of the result (its ends and evenly between).
CHECKS_PER_PIECE = 4
#: Slow-down rounds at most (each stretches time by 2 %) before giving up.
MAX_STRETCH_ROUNDS = 30


@dataclass(frozen=True)
class Payload:
    """A rigid load carried by the arm: a point mass (and optional inertia) fixed to a frame.

    Attributes:
        mass: [kg], ≥ 0.
        com: centre of mass in ``frame`` [m], (3,).
        frame: a robot frame (``None``: the robot's tip link).
        inertia: (3, 3) rotational inertia about the centre of mass, in ``frame`` axes [kg·m²]
            (``None``: a point mass).
    """

    mass: float
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: str | None = None
    inertia: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]] | None = None


def dynamics_model(robot, payload: Payload | None = None) -> pin.Model:
    """The planning group's pinocchio model with ``payload`` added to the link it is fixed to.

    Raises:
        RobotModelError: the URDF gives a moving joint no inertia to move (no ``<inertial>``), or no
            ``effort`` limit.
        InvalidInputError: a bad payload.
        UnknownNameError: the payload's frame is not a robot frame.
    """
    model = pin.Model(robot.model)
    data = model.createData()
    pin.computeSubtreeMasses(model, data)
    massless = [robot.joint_names[i] for i in range(robot.n) if not data.mass[i + 1] > 0.0]
    if massless:
        raise RobotModelError(
            f"the URDF of {robot.name!r} gives no mass beyond joints {massless}: torque limits and tracking gains need every "
            "moving link's <inertial> (mass, origin, inertia)"
        )
    effort = np.asarray(model.effortLimit, dtype=float)
    if effort.shape != (robot.n,) or np.any(~(effort > 0)):
        bad = [robot.joint_names[i] for i in range(robot.n) if not (i < len(effort) and effort[i] > 0)]
        raise RobotModelError(f"joints {bad} of {robot.name!r} have no effort limit (<limit effort=...> in the URDF, [N·m] or [N])")
    if payload is not None:
        mass = positive_float(payload.mass, "payload.mass", allow_zero=True)
        com = as_float_array(payload.com, "payload.com", (3,))
        rot = np.zeros((3, 3)) if payload.inertia is None else as_float_array(payload.inertia, "payload.inertia", (3, 3))
        if np.any(np.linalg.eigvalsh((rot + rot.T) / 2) < -1e-12):
            raise InvalidInputError("payload.inertia must be symmetric positive semidefinite")
        frame = model.frames[robot.frame_id(payload.frame)]
        placement = frame.placement  # joint → frame
        inertia = pin.Inertia(mass, placement.act(com), placement.rotation @ rot @ placement.rotation.T)
        model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + inertia
    return model


def effort_limits(robot) -> np.ndarray:
    """The URDF's ``effort`` limits of the planning group [N·m] or [N], (n,)."""
    return np.asarray(robot.model.effortLimit, dtype=float).copy()


class _Dynamics:
    """Inverse dynamics of a robot model for joint vectors in armopt's order (continuous joints as angles)."""

    def __init__(self, robot, model: pin.Model):
        self.robot, self.model, self.data = robot, model, model.createData()
        self.plain = model.nq == model.nv

    def q(self, q: np.ndarray) -> np.ndarray:
        return q if self.plain else self.robot._pin_q(q)

    def rnea(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        return pin.rnea(self.model, self.data, self.q(q), v, a)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, self.q(q))

    def torques(self, Q: np.ndarray, Qd: np.ndarray, Qdd: np.ndarray) -> np.ndarray:
        """τ (k, n) for k states."""
        return np.array([self.rnea(q, v, a) for q, v, a in zip(Q, Qd, Qdd)])


def inverse_dynamics(robot, trajectory: TimedTrajectory, times: object, payload: Payload | None = None) -> np.ndarray:
    """Joint torques τ(t) = M q̈ + C q̇ + g (RNEA) of the trajectory at ``times`` [s], (k, n) [N·m]."""
    ts = as_float_array(np.atleast_1d(np.asarray(times, dtype=float)), "times", (None,))
    dyn = _Dynamics(robot, dynamics_model(robot, payload))
    q, qd, qdd = trajectory.sample(ts)
    return dyn.torques(q, qd, qdd)


def geometric_path(W: np.ndarray) -> TimedTrajectory:
    """The path TOPP-RA times: the C² cubic spline through the waypoints over their cumulative
    chord length s [rad] with natural ends (p″ = 0), so its tangent p′(s) never vanishes at the
    ends (a path at rest in s, like the clamped timing spline, is singular for TOPP: ṡ → ∞)."""
    from scipy.interpolate import CubicSpline

    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(W, axis=0), axis=1))])
    if len(W) == 2:
        c = np.zeros((1, 4, W.shape[1]))
        c[0, 0], c[0, 1] = W[0], (W[1] - W[0]) / s[1]
        return TimedTrajectory(s, c)
    cs = CubicSpline(s, W, bc_type="natural", axis=0)
    return TimedTrajectory(s, np.moveaxis(cs.c[::-1], 0, 1))


class _CurvePath:
    """A piecewise cubic p(s) as a toppra geometric path."""

    def __init__(self, traj: TimedTrajectory):
        self.traj = traj

    def __call__(self, s, order: int = 0):
        q, qd, qdd = self.traj.sample(s)
        return (q, qd, qdd)[order]

    @property
    def dof(self) -> int:
        return self.traj.n_joints

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([0.0, self.traj.duration])


def _torque_constraint(dyn: _Dynamics, limit: np.ndarray):
    from toppra.constraint import DiscretizationType, LinearConstraint
    from toppra.constraint.linear_constraint import canlinear_colloc_to_interpolate

    n = len(limit)

    class TorqueConstraint(LinearConstraint):
        """|a(s) s̈ + b(s) ṡ² + c(s)| ≤ limit, a = M p′, b = M p″ + C(p, p′) p′, c = g (RNEA)."""

        def __init__(self):
            super().__init__()
            self.set_discretization_type(DiscretizationType.Interpolation)
            self.identical = True

        def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
            P, Ps, Pss = path.traj.sample(gridpoints)
            zero = np.zeros(n)
            c = np.array([dyn.gravity(q) for q in P])
            a = np.array([dyn.rnea(q, zero, qs) for q, qs in zip(P, Ps)]) - c
            b = np.array([dyn.rnea(q, qs, qss) for q, qs, qss in zip(P, Ps, Pss)]) - c
            F = np.vstack([np.eye(n), -np.eye(n)])
            g = np.concatenate([limit, limit])
            return canlinear_colloc_to_interpolate(a, b, c, F, g, None, None, gridpoints, identical=True)

    return TorqueConstraint()


def torque_limited(
    robot,
    waypoints: object,
    vmax: object | None = None,
    amax: object | None = None,
    payload: Payload | None = None,
    *,
    margin: float = DEFAULT_MARGIN,
    stop_at_waypoints: bool = False,
) -> TimedTrajectory:
    """The time-optimal timing of the spline through the waypoints with |τ(t)| ≤ effort at every instant.

    Args:
        robot: an :class:`armopt.Robot` whose URDF has inertias and effort limits.
        waypoints: (T, n) joint positions.
        vmax, amax: (n,) or scalar limits [rad/s], [rad/s²] (``None``: the robot's).
        payload: a :class:`Payload` carried at a frame.
        margin: fraction kept below every limit on TOPP-RA's grid (see :data:`DEFAULT_MARGIN`).
        stop_at_waypoints: follow the waypoint polyline exactly, at rest at every waypoint (each
            straight segment timed on its own).

    Returns:
        A :class:`TimedTrajectory`, at rest at both ends, within vmax and amax exactly and within
        the effort limits at every knot and piece midpoint by RNEA.

    Raises:
        RobotModelError: no inertias or effort limits in the URDF.
        InvalidInputError: bad shapes, limits, payload or margin.
        TimingError: the path cannot be followed within the torque limits (e.g. gravity alone
            exceeds them somewhere), or TOPP-RA failed.
    """
    W = check_waypoints(waypoints)
    if W.shape[1] != robot.n:
        raise InvalidInputError(f"waypoints must have {robot.n} columns (the robot's joints); got {W.shape[1]}")
    v, a = check_limits(robot.velocity_limits if vmax is None else vmax, robot.acceleration_limits if amax is None else amax, robot.n)
    margin = float(margin)
    if not 0.0 <= margin < 0.5:
        raise InvalidInputError(f"margin must be in [0, 0.5); got {margin!r}")
    dyn = _Dynamics(robot, dynamics_model(robot, payload))
    limit = np.asarray(dyn.model.effortLimit, dtype=float)
    keep = np.concatenate([[True], np.any(np.diff(W, axis=0) != 0, axis=1)])
    W = W[keep]
    if len(W) == 1:
        tau = dyn.gravity(W[0])
        if np.any(np.abs(tau) > limit):
            raise TimingError(f"holding {W[0].tolist()} needs {tau.tolist()} N·m, beyond the effort limits {limit.tolist()}")
        return cubic_spline(W, v, a)
    if stop_at_waypoints:
        from armopt.timing.trapezoid import concatenate

        return concatenate([_topp(dyn, geometric_path(W[i : i + 2]), v, a, limit, margin) for i in range(len(W) - 1)])
    return _topp(dyn, geometric_path(W), v, a, limit, margin)


def _topp(dyn: _Dynamics, curve: TimedTrajectory, v: np.ndarray, a: np.ndarray, limit: np.ndarray, margin: float) -> TimedTrajectory:
    """TOPP-RA on ``curve``, its grid refined where the joined result crosses a limit, then checked."""
    per_piece = max(GRID_PER_PIECE, -(-MIN_GRID // len(curve.coefficients)))
    fractions = np.arange(per_piece) / per_piece
    grid = np.append((curve.breaks[:-1, None] + np.diff(curve.breaks)[:, None] * fractions).ravel(), curve.duration)
    for _ in range(REFINE_ROUNDS):
        traj = _topp_on_grid(dyn, curve, grid, v, a, limit, margin)
        bad = _violating_pieces(dyn, traj, v, a, limit)
        if not bad.any():
            return traj
        grid = np.sort(np.concatenate([grid, (grid[:-1][bad] + grid[1:][bad]) / 2]))
    return _within_limits(dyn, traj, v, a, limit)


def _topp_on_grid(dyn, curve, grid, v, a, limit, margin) -> TimedTrajectory:
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    logging.getLogger("toppra").setLevel(logging.ERROR)
    keep = 1.0 - margin
    cons = [
        constraint.JointVelocityConstraint(np.stack([-v * keep, v * keep], axis=1)),
        constraint.JointAccelerationConstraint(np.stack([-a * keep, a * keep], axis=1)),
        _torque_constraint(dyn, limit * keep),
    ]
    inst = algo.TOPPRA(cons, _CurvePath(curve), gridpoints=grid, solver_wrapper="seidel")
    inst.compute_parameterization(0.0, 0.0)
    sd = inst.problem_data.sd_vec
    if sd is None or not np.all(np.isfinite(sd)):
        raise TimingError("TOPP-RA found no speed profile within the torque limits along this path (gravity alone may exceed them)")
    sd = np.maximum(sd, 0.0)
    with np.errstate(divide="ignore"):
        dt = 2.0 * np.diff(grid) / (sd[:-1] + sd[1:])
    if not np.all(np.isfinite(dt)):
        raise TimingError("TOPP-RA's speed profile stops inside the path: the torque limits allow no motion there")
    Q, Qs, _ = curve.sample(grid)
    return _hermite(np.concatenate([[0.0], np.cumsum(dt)]), Q, Qs * sd[:, None])


def _violating_pieces(dyn: _Dynamics, traj: TimedTrajectory, v: np.ndarray, a: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Pieces (K,) whose exact velocity or acceleration peak, or torque at CHECKS_PER_PIECE points, crosses a limit."""
    c, h = traj.coefficients, np.diff(traj.breaks)[:, None]
    acc = np.maximum(np.abs(2 * c[:, 2]), np.abs(2 * c[:, 2] + 6 * c[:, 3] * h))
    vel = np.maximum(np.abs(c[:, 1]), np.abs(c[:, 1] + 2 * c[:, 2] * h + 3 * c[:, 3] * h * h))
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(c[:, 3] != 0, -c[:, 2] / (3 * c[:, 3]), -1.0)
    inside = (tau > 0) & (tau < h)
    vel = np.where(inside, np.maximum(vel, np.abs(c[:, 1] + 2 * c[:, 2] * tau + 3 * c[:, 3] * tau * tau)), vel)
    bad = np.any((vel > v) | (acc > a), axis=1)
    q, qd, qdd = _piece_states(traj)
    over = np.max(np.abs(dyn.torques(q, qd, qdd)) / limit, axis=1).reshape(-1, CHECKS_PER_PIECE + 1)
    return bad | np.any(over > 1.0, axis=1)


def _piece_states(traj: TimedTrajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, q̇, q̈), each (K·(CHECKS_PER_PIECE + 1), n), at CHECKS_PER_PIECE + 1 even points of every
    piece from each piece's own polynomial: both sides of a break, where q̈ may jump."""
    c = traj.coefficients
    tau = (np.diff(traj.breaks)[:, None] * (np.arange(CHECKS_PER_PIECE + 1) / CHECKS_PER_PIECE))[:, :, None]  # (K, m, 1)
    c0, c1, c2, c3 = (c[:, None, i] for i in range(4))
    q = c0 + tau * (c1 + tau * (c2 + tau * c3))
    qd = c1 + tau * (2 * c2 + 3 * tau * c3)
    qdd = 2 * c2 + 6 * tau * c3
    n = c.shape[2]
    return q.reshape(-1, n), qd.reshape(-1, n), qdd.reshape(-1, n)


def _hermite(times: np.ndarray, Q: np.ndarray, Qd: np.ndarray) -> TimedTrajectory:
    """The C¹ piecewise cubic through positions Q and velocities Qd (k, n) at ``times``: TOPP-RA's
    motion q(t) = p(s(t)) between its grid points, to O(h⁴) in position."""
    h = np.diff(times)[:, None]
    dq = np.diff(Q, axis=0)
    c = np.empty((len(h), 4, Q.shape[1]))
    c[:, 0], c[:, 1] = Q[:-1], Qd[:-1]
    c[:, 2] = (3 * dq / h - 2 * Qd[:-1] - Qd[1:]) / h
    c[:, 3] = (Qd[:-1] + Qd[1:] - 2 * dq / h) / h**2
    return TimedTrajectory(times, c)


def _within_limits(dyn: _Dynamics, traj: TimedTrajectory, v: np.ndarray, a: np.ndarray, limit: np.ndarray) -> TimedTrajectory:
    """Stretch time until |q̇| ≤ v, |q̈| ≤ a exactly and |τ| ≤ limit at the points of :func:`_piece_states`."""
    for _ in range(MAX_STRETCH_ROUNDS):
        ratio = max(float(np.max(traj.peak_velocity() / v)), float(np.sqrt(np.max(traj.peak_acceleration() / a))))
        if ratio > 1.0:
            traj = _stretch(traj, ratio * (1.0 + 1e-9))
            continue
        q, qd, qdd = _piece_states(traj)
        over = float(np.max(np.abs(dyn.torques(q, qd, qdd)) / limit))
        if over <= 1.0:
            return traj
        traj = _stretch(traj, 1.02)
    raise TimingError(f"no timing of this path within the effort limits {limit.tolist()} (gravity alone may exceed them)")


def _stretch(traj: TimedTrajectory, factor: float) -> TimedTrajectory:
    """The same curve, ``factor`` times slower: v/λ, a/λ², jerk/λ³."""
    scale = factor ** -np.arange(4)
    return TimedTrajectory(traj.breaks * factor, traj.coefficients * scale[None, :, None], traj.joint_names)
