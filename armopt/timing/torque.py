"""Torque-limited timing: TOPP-RA with the robot's inverse dynamics (pinocchio RNEA) along a spline path.

The geometric path is the natural C² cubic spline through the waypoints over their chord length
(:func:`geometric_path`). TOPP-RA (Pham & Pham, "A New Approach to Time-Optimal Path
Parameterization Based on Reachability Analysis", IEEE T-RO 2018) finds the time-optimal speed
along it under |τ| ≤ effort, |q̇| ≤ vmax and |q̈| ≤ amax, with τ = M(q) q̈ + C(q, q̇) q̇ + g(q)
written along the path as a(s) s̈ + b(s) ṡ² + c(s) (pinocchio RNEA at each grid point, the payload
included; a compiled RNEA, :func:`rnea_passes`, over all grid points at once, tested equal to
pinocchio's — which costs ~2 µs a call from Python, the compiled one 0.6 µs a state): a backward
pass of controllable sets of ṡ², then a greedy forward pass, each stage a two-variable LP
(:func:`topp_ra`, compiled; each stage's interval of ṡ² by Newton's method on the convex gap
between its bounds on s̈, O(rows), where intersecting every pair of rows cost O(rows²) and 85 % of
the time). The ``toppra`` package implements the same algorithm and
is the reference in the tests and benchmarks/timing.py (equal durations on its grid); armopt carries
its own compiled loop because toppra's stages run in Python, ~35 µs each — 10–100 ms for a 7×50 path,
where the whole torque-limited timing has to fit in a few milliseconds.

TOPP-RA's constraints hold on its grid only; armopt joins the grid's states (positions, velocities
p′(s) ṡ, times from the speed profile) by cubic Hermite pieces (C¹: the time-optimal acceleration
jumps where a constraint switches), then checks the result — velocity and acceleration exactly,
torque by RNEA at 3 points of every piece, both ends included — splits the grid intervals that fail
and solves again (at most REFINE_ROUNDS times), and as a last resort slows the whole trajectory down
until every check passes. The first grid is denser where the path bends (:data:`GRID_DENSITY`), so
that the first solve usually passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
import pinocchio as pin
from numba import njit
from pydantic import Field

from armopt import schema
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
#: Grid points per piece of the geometric path at least.
GRID_PER_PIECE = 2
#: Grid points at least, however few the pieces: TOPP-RA's interpolated constraints are conservative
#: on a coarse grid. Duration over a 1000-point toppra on the same path (Panda, Franka limits, 7×50
#: random walks | smooth paths): 100 points 1.05–1.08 | 1.011, 200: 1.03 | 1.010, 300: 1.02 | 1.009,
#: 500: 1.014 | 1.009, each step costing ~+30 % time.
MIN_GRID = 300
#: Grid points per unit of ∫ √‖p″(s)‖ ds [rad^½] along the path, shared among the spline's pieces by
#: that integral (the joined motion's excess over the grid's limits grows as h² ‖p″‖): a path that
#: bends hard gets a grid fine enough that its first solve passes the checks. On the 7×50 paths of
#: benchmarks/timing.py (the integral ~47 on random walks, ~12 on smooth paths, ~3 on planner paths,
#: so those keep MIN_GRID): 0 (MIN_GRID, even) took 3.1 solves per walk, 20 took 1.8, 25 1.16, at
#: 1.6 % shorter durations than 300 even points refined.
GRID_DENSITY = 25.0
#: TOPP-RA runs at most: after each, the grid intervals whose joined motion crosses a limit are halved.
REFINE_ROUNDS = 4
#: Torque checks per piece of the result, plus one (its ends and evenly between): 2 (ends and middle)
#: gave 0 violations at 2 kHz on the benchmark paths, as 4 did, at 40 % fewer RNEA calls.
CHECKS_PER_PIECE = 2
#: The checks ask |τ| ≤ (1 − CHECK_MARGIN) effort, for the peaks between check points: on the 7×50
#: random walks of benchmarks/timing.py one peak inside a piece passed its checks (ends and middle)
#: by 6e-5 of the effort; 1e-3 covers that by an order of magnitude.
CHECK_MARGIN = 1e-3
#: A failing grid interval is split into ⌈√(excess / (SPLIT_TARGET · margin))⌉ parts (2 to MAX_SPLIT).
SPLIT_TARGET = 0.5
MAX_SPLIT = 4
#: The torque inside a piece is checked only where its ends come within this fraction of the effort
#: below the checks' limit: on the benchmark paths (7×50 random walks and smooth paths, planner paths
#: on the dev problems) the torque between a piece's ends (at 9 points) rose above the larger end by
#: at most 3e-3 of the effort; 2e-2 covers that sevenfold and skips most midpoints.
INNER_CHECK_SLACK = 0.02
#: Slow-down rounds at most before giving up (each stretches by the factor its checks ask for).
MAX_STRETCH_ROUNDS = 5


_Com = Annotated[float, Field(ge=-10, le=10)]
_Inertia = Annotated[float, Field(ge=-1e4, le=1e4)]
_Row = tuple[_Inertia, _Inertia, _Inertia]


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

    __pydantic_config__ = schema.STRICT  # the bounds below apply where it crosses a boundary (armopt.schema)

    mass: Annotated[float, Field(ge=0, le=1e4, description="[kg]")]
    com: Annotated[tuple[_Com, _Com, _Com], Field(description="centre of mass in the frame [m]")] = (0.0, 0.0, 0.0)
    frame: schema.Name | None = None
    inertia: Annotated[tuple[_Row, _Row, _Row], Field(description="about the centre of mass [kg m²]")] | None = None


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


_AXES = {"RX": (0, 1, 0, 0), "RY": (0, 0, 1, 0), "RZ": (0, 0, 0, 1), "PX": (1, 1, 0, 0), "PY": (1, 0, 1, 0), "PZ": (1, 0, 0, 1)}


def _chain_arrays(model: pin.Model):
    """The serial chain's placements, joint axes and link inertias for :func:`rnea_passes`, or None
    if the model is not one (a tree, continuous joints) — then pinocchio's own RNEA runs, per state."""
    n = model.nv
    if model.nq != n or list(model.parents)[1:] != list(range(n)):
        return None
    R, p, axis = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
    prismatic = np.zeros(n, dtype=np.bool_)
    mass, com, Ic = np.empty(n), np.empty((n, 3)), np.empty((n, 3, 3))
    for i in range(n):
        joint = model.joints[i + 1]
        kind = joint.shortname().replace("JointModel", "")
        if kind in _AXES:
            prismatic[i], axis[i] = bool(_AXES[kind][0]), _AXES[kind][1:]
        elif kind in ("RevoluteUnaligned", "PrismaticUnaligned"):
            prismatic[i], axis[i] = kind.startswith("Prismatic"), np.asarray(joint.extract().axis, dtype=float)
        else:
            return None
        placement, inertia = model.jointPlacements[i + 1], model.inertias[i + 1]
        R[i], p[i] = placement.rotation, placement.translation
        mass[i], com[i], Ic[i] = inertia.mass, inertia.lever, inertia.inertia
    return R, p, axis, prismatic, mass, com, Ic, np.asarray(model.gravity.linear, dtype=float).copy()


class _Dynamics:
    """Inverse dynamics of a robot model for joint vectors in armopt's order (continuous joints as angles)."""

    def __init__(self, robot, model: pin.Model):
        self.robot, self.model, self.data = robot, model, model.createData()
        self.plain = model.nq == model.nv
        self.chain = _chain_arrays(model)

    def q(self, q: np.ndarray) -> np.ndarray:
        return q if self.plain else self.robot._pin_q(q)

    def rnea(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        return pin.rnea(self.model, self.data, self.q(q), v, a)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, self.q(q))

    def torques(self, Q: np.ndarray, Qd: np.ndarray, Qdd: np.ndarray) -> np.ndarray:
        """τ (k, n) for k states (compiled, :func:`rnea_passes`, for a serial chain)."""
        if self.chain is not None:
            return self._passes(Q, np.asarray(Qd)[None], np.asarray(Qdd)[None], (True,))[0]
        return np.array([self.rnea(q, v, a) for q, v, a in zip(Q, Qd, Qdd)])

    def _passes(
        self, Q: np.ndarray, V: np.ndarray, A: np.ndarray, gravity: tuple[bool, ...], moving: tuple[bool, ...] | None = None
    ) -> np.ndarray:
        """:func:`rnea_passes` on the chain: out[j] = RNEA(Q, V[j], A[j]), with gravity where gravity[j]
        (``moving[j]`` False: V[j] is zero; ``None``: every pass may move)."""
        *arrays, g = self.chain
        base = np.array([-g if on else np.zeros(3) for on in gravity])
        moves = np.ones(len(gravity), dtype=np.bool_) if moving is None else np.array(moving, dtype=np.bool_)
        out = np.empty(V.shape)
        rnea_passes(np.ascontiguousarray(Q), np.ascontiguousarray(V), np.ascontiguousarray(A), base, moves, *arrays, out)
        return out

    def gravities(self, Q: np.ndarray) -> np.ndarray:
        zero = np.zeros_like(Q)
        return self.torques(Q, zero, zero)

    def path_terms(self, P: np.ndarray, Ps: np.ndarray, Pss: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At k path points (p, p′, p″) (k, n): g(p), M(p) p′ and M(p) p″ + C(p, p′) p′, each (k, n)
        (compiled: three passes of :func:`rnea_passes` on one set of joint placements, for a serial chain)."""
        if self.chain is not None:
            zero = np.zeros_like(P)
            G, Mps, bias = self._passes(
                P, np.stack([zero, zero, Ps]), np.stack([zero, Ps, Pss]), (True, False, False), (False, False, True)
            )
            return G, Mps, bias
        G = self.gravities(P)
        return G, self.torques(P, np.zeros_like(P), Ps) - G, self.torques(P, Ps, Pss) - G

    def piece_torque_ratios(self, c: np.ndarray, h: np.ndarray, limit: np.ndarray, fractions: np.ndarray) -> np.ndarray:
        """Per piece (K,) of the piecewise cubic with coefficients c (K, 4, n) on pieces of durations
        h (K,), the largest |τ| / limit at the times h · fractions into the piece (compiled,
        :func:`piece_points`, for a serial chain)."""
        c, fractions = np.ascontiguousarray(c), np.ascontiguousarray(fractions, dtype=float)
        q, qd, qdd = (np.empty((len(c) * len(fractions), c.shape[2])) for _ in range(3))
        piece_points(c, np.ascontiguousarray(h, dtype=float), fractions, q, qd, qdd)
        return np.max(np.abs(self.torques(q, qd, qdd)) / limit, axis=1).reshape(-1, len(fractions)).max(axis=1)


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
    grid = _initial_grid(curve)
    rows = _path_rows(dyn, curve, grid)
    keep = 1.0 - margin
    bounds = np.concatenate([a, limit]) * keep
    for _ in range(REFINE_ROUNDS):
        P, Ps, A, B, C = rows
        with np.errstate(divide="ignore", over="ignore"):
            xmax = np.min((v * keep / np.abs(Ps)) ** 2, axis=1)
        x = np.empty(len(grid))
        if not topp_ra(grid, A, B, C, bounds, np.minimum(xmax, 1e300), x):
            raise TimingError("no speed along this path keeps the torques within the effort limits (gravity alone may exceed them)")
        sd = np.sqrt(np.maximum(x, 0.0))
        with np.errstate(divide="ignore"):
            dt = 2.0 * np.diff(grid) / (sd[:-1] + sd[1:])
        if not np.all(np.isfinite(dt)):
            raise TimingError("the effort limits allow no motion somewhere along this path")
        traj = _hermite(np.concatenate([[0.0], np.cumsum(dt)]), P, Ps * sd[:, None])
        ratio = _piece_ratios(dyn, traj, v, a, limit)
        if not np.any(ratio > 1.0):
            return traj
        bad = ratio > 1.0
        # the joined motion's excess over the grid's limits shrinks as h²: split each failing
        # interval into enough parts to bring its excess to half the margin
        parts = np.ceil(np.sqrt((ratio[bad] - keep) / (SPLIT_TARGET * margin + 1e-12)))
        parts = np.clip(parts, 2, MAX_SPLIT).astype(np.int64)
        lo, width = grid[:-1][bad], np.diff(grid)[bad]
        reps = parts - 1
        idx = np.repeat(np.arange(len(parts)), reps)
        offs = np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps) + 1
        mids = lo[idx] + width[idx] * offs / parts[idx]
        new = _path_rows(dyn, curve, mids)
        order = np.argsort(np.concatenate([grid, mids]), kind="stable")
        grid = np.concatenate([grid, mids])[order]
        rows = tuple(np.concatenate([r, m])[order] for r, m in zip(rows, new))
    return _within_limits(dyn, traj, v, a, limit)


def _initial_grid(curve: TimedTrajectory) -> np.ndarray:
    """TOPP-RA's first grid on the path: every break of the spline and, in each piece, evenly spaced
    points, GRID_DENSITY per unit of ∫ √‖p″(s)‖ ds over the path (at least MIN_GRID in all, evenly in
    s if the integral is zero), shared among the pieces by their part of that integral."""
    h = np.diff(curve.breaks)
    c = curve.coefficients
    # p″ is linear on a piece: √‖p″‖ by Simpson's rule on its ends and middle
    start, middle, end = (np.linalg.norm(2 * c[:, 2] + f * c[:, 3] * h[:, None], axis=1) for f in (0.0, 3.0, 6.0))
    bend = h * (np.sqrt(start) + 4 * np.sqrt(middle) + np.sqrt(end)) / 6
    total = max(float(MIN_GRID), GRID_DENSITY * float(bend.sum()))
    share = bend / float(bend.sum()) if bend.sum() > 0 else h / curve.duration
    per_piece = np.maximum(GRID_PER_PIECE, np.ceil(total * share)).astype(np.int64)
    first = np.repeat(np.cumsum(per_piece) - per_piece, per_piece)
    piece = np.repeat(np.arange(len(h)), per_piece)
    frac = (np.arange(int(per_piece.sum())) - first) / per_piece[piece]
    return np.append(curve.breaks[piece] + h[piece] * frac, curve.duration)


def _path_rows(dyn: _Dynamics, curve: TimedTrajectory, s: np.ndarray):
    """At path points s: p, p′ and the constraint rows a u + b x + c (u = s̈, x = ṡ²) of the joint
    accelerations (a = p′, b = p″, c = 0) then the torques (a = M p′, b = M p″ + C(p, p′) p′, c = g)."""
    P, Ps, Pss = curve.sample(s)
    g, Mps, bias = dyn.path_terms(P, Ps, Pss)
    return P, Ps, np.hstack([Ps, Mps]), np.hstack([Pss, bias]), np.hstack([np.zeros_like(g), g])


def _piece_ratios(dyn: _Dynamics, traj: TimedTrajectory, v: np.ndarray, a: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Per piece (K,), the largest ratio to its limit of the exact velocity and acceleration peaks
    and of the torque (over (1 − CHECK_MARGIN) effort) at both ends and, where the ends come within
    INNER_CHECK_SLACK of it, at CHECKS_PER_PIECE − 1 even points between: > 1 fails."""
    c, h = traj.coefficients, np.diff(traj.breaks)[:, None]
    acc = np.maximum(np.abs(2 * c[:, 2]), np.abs(2 * c[:, 2] + 6 * c[:, 3] * h))
    vel = np.maximum(np.abs(c[:, 1]), np.abs(c[:, 1] + 2 * c[:, 2] * h + 3 * c[:, 3] * h * h))
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(c[:, 3] != 0, -c[:, 2] / (3 * c[:, 3]), -1.0)
    inside = (tau > 0) & (tau < h)
    vel = np.where(inside, np.maximum(vel, np.abs(c[:, 1] + 2 * c[:, 2] * tau + 3 * c[:, 3] * tau * tau)), vel)
    ratio = np.maximum(np.max(vel / v, axis=1), np.max(acc / a, axis=1))
    c, h = traj.coefficients, np.diff(traj.breaks)
    tau = dyn.piece_torque_ratios(c, h, limit, np.array([0.0, 1.0]))
    near = tau > 1.0 - CHECK_MARGIN - INNER_CHECK_SLACK
    if near.any():  # the points inside the pieces, where the ends come near the limits
        inner = np.arange(1, CHECKS_PER_PIECE) / CHECKS_PER_PIECE
        tau[near] = np.maximum(tau[near], dyn.piece_torque_ratios(c[near], h[near], limit, inner))
    return np.maximum(ratio, tau / (1.0 - CHECK_MARGIN))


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
    """Slow the whole trajectory down by the least factor λ that brings |q̇| ≤ v, |q̈| ≤ a (exactly)
    and |τ| ≤ limit at the points of :func:`_piece_states`: a stretch keeps g and divides the rest of
    τ, d = τ − g, by λ², so each point needs λ² ≥ d / (±limit − g)."""
    limit = limit * (1.0 - CHECK_MARGIN)
    for _ in range(MAX_STRETCH_ROUNDS):
        ratio = max(float(np.max(traj.peak_velocity() / v)), float(np.sqrt(np.max(traj.peak_acceleration() / a))))
        q, qd, qdd = _piece_states(traj)
        tau = dyn.torques(q, qd, qdd)
        if ratio <= 1.0 and np.all(np.abs(tau) <= limit):
            return traj
        g = dyn.gravities(q)
        if np.any(np.abs(g) >= limit):
            break
        d = tau - g
        need = np.where(d > 0, d / (limit - g), -d / (limit + g))
        factor = max(ratio, float(np.sqrt(max(np.max(need), 1.0))))
        traj = _stretch(traj, factor * (1.0 + 1e-9) if factor > 1.0 else 1.001)
    raise TimingError(f"no timing of this path within the effort limits {limit.tolist()} (gravity alone may exceed them)")


def _stretch(traj: TimedTrajectory, factor: float) -> TimedTrajectory:
    """The same curve, ``factor`` times slower: v/λ, a/λ², jerk/λ³."""
    scale = factor ** -np.arange(4)
    return TimedTrajectory(traj.breaks * factor, traj.coefficients * scale[None, :, None], traj.joint_names)


# ----------------------------------------------------------------------------- compiled TOPP-RA
_JIT: dict[str, Any] = dict(cache=True, nogil=True)


@njit(**_JIT)
def _gap_root(lines, n_lo, n_up, x, direction):
    """The first x' from x along ``direction`` (−1: down, +1: up) where the gap f(x') = max_l (pl +
    ql x') − min_k (pk + qk x') ≤ 0 (lines[0:2, :n_lo] = pl, ql; lines[2:4, :n_up] = pk, qk), x
    itself if f(x) ≤ 0 there; NaN if f stays > 0 that way (f is convex: its slope there points away).
    Each Newton step lands on the root of one (lower, upper) pair's lines; should they take more than
    4 (n_lo + n_up) steps, every pair's bound is taken instead (the exact O(n_lo · n_up) answer)."""
    x0 = x
    for _ in range(4 * (n_lo + n_up)):
        f_lo, s_lo = -np.inf, 0.0
        for l in range(n_lo):
            val = lines[0, l] + lines[1, l] * x
            if val > f_lo or (val == f_lo and lines[1, l] * direction > s_lo * direction):
                f_lo, s_lo = val, lines[1, l]
        f_up, s_up = np.inf, 0.0
        for k in range(n_up):
            val = lines[2, k] + lines[3, k] * x
            if val < f_up or (val == f_up and lines[3, k] * direction < s_up * direction):
                f_up, s_up = val, lines[3, k]
        f = f_lo - f_up
        if f <= 1e-12 * (1.0 + abs(f_lo) + abs(f_up)):
            return x
        slope = (s_lo - s_up) * direction  # f's rate along the direction
        if slope >= 0.0:
            return np.nan
        step = -f / slope
        x_new = x + direction * step
        if x_new == x:
            return x
        x = x_new
    lo, hi = -np.inf, np.inf  # every pair: ql x + pl ≤ qk x + pk
    for l in range(n_lo):
        for k in range(n_up):
            dq, dp = lines[1, l] - lines[3, k], lines[2, k] - lines[0, l]
            if dq > 0.0:
                hi = min(hi, dp / dq)
            elif dq < 0.0:
                lo = max(lo, dp / dq)
            elif dp < -1e-12:
                return np.nan
    if direction < 0.0:
        hi = min(hi, x0)
        return hi if hi >= lo - 1e-12 else np.nan
    lo = max(lo, x0)
    return lo if lo <= hi + 1e-12 else np.nan


@njit(**_JIT)
def _x_range(i, grid, A, B, C, bounds, xmax, u_row, lines, k_lo, k_hi, out):
    """The interval of x = ṡ² at stage i for which some u = s̈ satisfies every row at s_i and,
    interpolated (x + 2Δu at s_{i+1}), at s_{i+1}, with x + 2Δu in [k_lo, k_hi]; out = (x_lo, x_hi).
    Rows α u + β x ≤ γ: each with α < 0 bounds u below, α > 0 above; a pair (lower, upper) is a
    linear condition on x. Returns False if empty."""
    m = A.shape[1]
    last = i == grid.shape[0] - 1
    delta = 0.0 if last else grid[i + 1] - grid[i]
    n_rows = 0
    # half-planes: alpha, beta, gamma
    for side in range(2 if not last else 1):
        j = i + side
        for r in range(m):
            a_ = A[j, r] + (2.0 * delta * B[j, r] if side == 1 else 0.0)
            b_ = B[j, r]
            hi = bounds[r] - C[j, r]
            lo = -bounds[r] - C[j, r]
            u_row[n_rows, 0], u_row[n_rows, 1], u_row[n_rows, 2] = a_, b_, hi
            u_row[n_rows + 1, 0], u_row[n_rows + 1, 1], u_row[n_rows + 1, 2] = -a_, -b_, -lo
            n_rows += 2
    x_lo, x_hi = 0.0, xmax[i]
    if not last:
        # velocity at s_{i+1}: x + 2Δu ≤ xmax_{i+1}; controllable next: k_lo ≤ x + 2Δu ≤ k_hi
        u_row[n_rows, 0], u_row[n_rows, 1], u_row[n_rows, 2] = 2.0 * delta, 1.0, min(xmax[i + 1], k_hi)
        u_row[n_rows + 1, 0], u_row[n_rows + 1, 1], u_row[n_rows + 1, 2] = -2.0 * delta, -1.0, -k_lo
        n_rows += 2
    for r in range(n_rows):
        al, be, ga = u_row[r, 0], u_row[r, 1], u_row[r, 2]
        if abs(al) <= 1e-12 * (abs(be) + 1e-300) or al == 0.0:
            if be > 0.0:
                x_hi = min(x_hi, ga / be)
            elif be < 0.0:
                x_lo = max(x_lo, ga / be)
            elif ga < -1e-12:
                return False
    # u ≥ pl + ql x (rows with α < 0) and u ≤ pk + qk x (α > 0): x is feasible where the gap
    # f(x) = max_l (pl + ql x) − min_k (pk + qk x) ≤ 0, f convex piecewise linear, so the interval's
    # ends are f's roots, found by Newton from x_hi down and from x_lo up (exact in finitely many
    # steps: each lands on the root of one pair's lines, as the pairwise intersection would)
    n_lo = n_up = 0
    for r in range(n_rows):
        al, be, ga = u_row[r, 0], u_row[r, 1], u_row[r, 2]
        if abs(al) <= 1e-12 * (abs(be) + 1e-300):
            continue
        if al < 0.0:
            lines[0, n_lo], lines[1, n_lo] = ga / al, -be / al
            n_lo += 1
        else:
            lines[2, n_up], lines[3, n_up] = ga / al, -be / al
            n_up += 1
    if n_lo > 0 and n_up > 0:
        if x_hi < x_lo - 1e-12:
            return False
        hi = _gap_root(lines, n_lo, n_up, x_hi, -1.0)
        if math.isnan(hi) or hi < x_lo - 1e-12:
            return False
        lo = _gap_root(lines, n_lo, n_up, x_lo, 1.0)
        if math.isnan(lo):
            return False
        x_lo, x_hi = max(x_lo, lo), min(x_hi, hi)
    out[0], out[1] = x_lo, x_hi
    return x_hi >= x_lo - 1e-12


@njit(**_JIT)
def _u_max(i, grid, A, B, C, bounds, xmax, u_row, k_lo, k_hi, x):
    """The largest u = s̈ at stage i and x (the forward pass's greedy step); NaN if none."""
    m = A.shape[1]
    delta = grid[i + 1] - grid[i]
    u_lo, u_hi = -np.inf, np.inf
    for side in range(2):
        j = i + side
        for r in range(m):
            a_ = A[j, r] + (2.0 * delta * B[j, r] if side == 1 else 0.0)
            b_ = B[j, r]
            for sign in (1.0, -1.0):
                al = sign * a_
                rhs = (bounds[r] - sign * C[j, r]) - sign * b_ * x
                if al > 1e-300:
                    u_hi = min(u_hi, rhs / al)
                elif al < -1e-300:
                    u_lo = max(u_lo, rhs / al)
    u_hi = min(u_hi, (min(k_hi, xmax[i + 1]) - x) / (2.0 * delta))
    u_lo = max(u_lo, (k_lo - x) / (2.0 * delta))
    if u_hi < u_lo:
        return u_lo  # rounding at the edge of the controllable set: the least-bad step
    return u_hi


@njit(**_JIT)
def topp_ra(grid, A, B, C, bounds, xmax, x):
    """Time-optimal ṡ² profile x (N+1,) on the grid from rest to rest (Pham & Pham 2018, TOPP-RA):
    backward pass of controllable sets, then the greedy forward pass. Constraints |a u + b x + c| ≤
    bounds per row, at each grid point and (first-order interpolation) at the next; x ≤ xmax.
    Returns False if the start is not controllable (no feasible profile)."""
    N = grid.shape[0] - 1
    m = A.shape[1]
    u_row = np.empty((4 * m + 2, 3))
    lines = np.empty((4, 4 * m + 2))
    K = np.empty((N + 1, 2))
    K[N, 0], K[N, 1] = 0.0, 0.0
    out = np.empty(2)
    for i in range(N - 1, -1, -1):
        if not _x_range(i, grid, A, B, C, bounds, xmax, u_row, lines, K[i + 1, 0], K[i + 1, 1], out):
            return False
        K[i, 0], K[i, 1] = out[0], out[1]
    if K[0, 0] > 1e-12:
        return False
    x[0] = 0.0
    for i in range(N):
        u = _u_max(i, grid, A, B, C, bounds, xmax, u_row, K[i + 1, 0], K[i + 1, 1], x[i])
        x[i + 1] = min(max(x[i] + 2.0 * (grid[i + 1] - grid[i]) * u, K[i + 1, 0]), K[i + 1, 1])
        x[i + 1] = max(x[i + 1], 0.0)
    return True


@njit(inline="always", **_JIT)
def _cross(ax, ay, az, bx, by, bz):
    """a × b of 3-vectors given by their components."""
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(inline="always", **_JIT)
def _mul(M, x, y, z):
    """M (3, 3) @ (x, y, z)."""
    return (
        M[0, 0] * x + M[0, 1] * y + M[0, 2] * z,
        M[1, 0] * x + M[1, 1] * y + M[1, 2] * z,
        M[2, 0] * x + M[2, 1] * y + M[2, 2] * z,
    )


@njit(inline="always", **_JIT)
def _mul_t(M, x, y, z):
    """Mᵀ (3, 3) @ (x, y, z)."""
    return (
        M[0, 0] * x + M[1, 0] * y + M[2, 0] * z,
        M[0, 1] * x + M[1, 1] * y + M[2, 1] * z,
        M[0, 2] * x + M[1, 2] * y + M[2, 2] * z,
    )


@njit(**_JIT)
def rnea_passes(Q, V, A, base, moving, R0, p0, axis, prismatic, mass, com, Ic, out):
    """Joint torques out[j] (k, n) = RNEA(q, q̇[j], q̈[j]) for k positions Q (k, n) of a serial chain,
    each with passes j of velocities V[j] and accelerations A[j] (J, k, n), the base accelerating by
    base[j] (J, 3): −gravity, or 0 for none; moving[j] (J,) False where V[j] is all zero (a shorter
    recursion) (Featherstone's recursive Newton–Euler in each joint's
    frame, pinocchio's conventions: joint i sits at placement (R0[i], p0[i]) in joint i − 1's frame
    and turns (slides) about (along) ``axis[i]``; link i has ``mass``, centre of mass ``com`` and
    rotational inertia ``Ic`` about it, in joint i's frame). The joint placements are computed once
    per position for all passes. Tested equal to ``pinocchio.rnea``."""
    k, n = Q.shape
    fl, fm = np.empty((n, 3)), np.empty((n, 3))
    Rs, ps = np.empty((n, 3, 3)), np.empty((n, 3))
    for s in range(k):
        for j in range(V.shape[0]):
            # the spatial velocity (ω, v) and acceleration (ω̇, a) of the link so far, in its frame
            # (scalars, not arrays, so that the compiled loop keeps them in registers); the base's first
            wx = wy = wz = vx = vy = vz = dwx = dwy = dwz = 0.0
            ax_, ay_, az_ = base[j, 0], base[j, 1], base[j, 2]
            for i in range(n):
                ax = axis[i]
                R, p = Rs[i], ps[i]
                if j == 0:  # joint i's placement at Q[s], for every pass
                    if prismatic[i]:
                        for r in range(3):
                            p[r] = p0[i, r] + (R0[i, r, 0] * ax[0] + R0[i, r, 1] * ax[1] + R0[i, r, 2] * ax[2]) * Q[s, i]
                            for c in range(3):
                                R[r, c] = R0[i, r, c]
                    else:
                        cq, sq = math.cos(Q[s, i]), math.sin(Q[s, i])
                        x, y, z = ax[0], ax[1], ax[2]
                        C = 1.0 - cq
                        # Rodrigues: rotation by q about the unit axis
                        J00, J01, J02 = cq + x * x * C, x * y * C - z * sq, x * z * C + y * sq
                        J10, J11, J12 = y * x * C + z * sq, cq + y * y * C, y * z * C - x * sq
                        J20, J21, J22 = z * x * C - y * sq, z * y * C + x * sq, cq + z * z * C
                        for r in range(3):
                            a0, a1, a2 = R0[i, r, 0], R0[i, r, 1], R0[i, r, 2]
                            R[r, 0] = a0 * J00 + a1 * J10 + a2 * J20
                            R[r, 1] = a0 * J01 + a1 * J11 + a2 * J21
                            R[r, 2] = a0 * J02 + a1 * J12 + a2 * J22
                            p[r] = p0[i, r]
                px, py, pz = p[0], p[1], p[2]
                sx, sy, sz = ax[0], ax[1], ax[2]
                cx, cy, cz = com[i, 0], com[i, 1], com[i, 2]
                m, I = mass[i], Ic[i]
                if not moving[j]:  # at rest (V[j] = 0): no velocity terms, f = I a only
                    t2x, t2y, t2z = _cross(dwx, dwy, dwz, px, py, pz)
                    dwx, dwy, dwz = _mul_t(R, dwx, dwy, dwz)
                    ax_, ay_, az_ = _mul_t(R, ax_ + t2x, ay_ + t2y, az_ + t2z)
                    qdd = A[j, s, i]
                    if prismatic[i]:
                        ax_, ay_, az_ = ax_ + qdd * sx, ay_ + qdd * sy, az_ + qdd * sz
                    else:
                        dwx, dwy, dwz = dwx + qdd * sx, dwy + qdd * sy, dwz + qdd * sz
                    t2x, t2y, t2z = _cross(dwx, dwy, dwz, cx, cy, cz)
                    gx, gy, gz = m * (ax_ + t2x), m * (ay_ + t2y), m * (az_ + t2z)
                    cgx, cgy, cgz = _cross(cx, cy, cz, gx, gy, gz)
                    Idx, Idy, Idz = _mul(I, dwx, dwy, dwz)
                    fl[i, 0], fl[i, 1], fl[i, 2] = gx, gy, gz
                    fm[i, 0], fm[i, 1], fm[i, 2] = Idx + cgx, Idy + cgy, Idz + cgz
                    continue
                # parent motion carried to this frame: ω = Rᵀ ω_p, v = Rᵀ (v_p + ω_p × p) (and their rates)
                t1x, t1y, t1z = _cross(wx, wy, wz, px, py, pz)
                t2x, t2y, t2z = _cross(dwx, dwy, dwz, px, py, pz)
                wx, wy, wz = _mul_t(R, wx, wy, wz)
                dwx, dwy, dwz = _mul_t(R, dwx, dwy, dwz)
                vx, vy, vz = _mul_t(R, vx + t1x, vy + t1y, vz + t1z)
                ax_, ay_, az_ = _mul_t(R, ax_ + t2x, ay_ + t2y, az_ + t2z)
                qd, qdd = V[j, s, i], A[j, s, i]
                ux, uy, uz = qd * sx, qd * sy, qd * sz  # S q̇
                if prismatic[i]:
                    t1x, t1y, t1z = _cross(wx, wy, wz, ux, uy, uz)
                    ax_, ay_, az_ = ax_ + qdd * sx + t1x, ay_ + qdd * sy + t1y, az_ + qdd * sz + t1z
                    vx, vy, vz = vx + ux, vy + uy, vz + uz
                else:
                    t1x, t1y, t1z = _cross(vx, vy, vz, ux, uy, uz)
                    t2x, t2y, t2z = _cross(wx, wy, wz, ux, uy, uz)
                    ax_, ay_, az_ = ax_ + t1x, ay_ + t1y, az_ + t1z
                    dwx, dwy, dwz = dwx + qdd * sx + t2x, dwy + qdd * sy + t2y, dwz + qdd * sz + t2z
                    wx, wy, wz = wx + ux, wy + uy, wz + uz
                # f = I a + v ×* (I v): momentum h of the velocity, g of the acceleration
                t1x, t1y, t1z = _cross(wx, wy, wz, cx, cy, cz)
                t2x, t2y, t2z = _cross(dwx, dwy, dwz, cx, cy, cz)
                hx, hy, hz = m * (vx + t1x), m * (vy + t1y), m * (vz + t1z)
                gx, gy, gz = m * (ax_ + t2x), m * (ay_ + t2y), m * (az_ + t2z)
                chx, chy, chz = _cross(cx, cy, cz, hx, hy, hz)
                cgx, cgy, cgz = _cross(cx, cy, cz, gx, gy, gz)
                Iwx, Iwy, Iwz = _mul(I, wx, wy, wz)
                Idx, Idy, Idz = _mul(I, dwx, dwy, dwz)
                hax, hay, haz = Iwx + chx, Iwy + chy, Iwz + chz
                t1x, t1y, t1z = _cross(wx, wy, wz, hx, hy, hz)
                fl[i, 0], fl[i, 1], fl[i, 2] = gx + t1x, gy + t1y, gz + t1z
                t1x, t1y, t1z = _cross(wx, wy, wz, hax, hay, haz)
                t2x, t2y, t2z = _cross(vx, vy, vz, hx, hy, hz)
                fm[i, 0], fm[i, 1], fm[i, 2] = Idx + cgx + t1x + t2x, Idy + cgy + t1y + t2y, Idz + cgz + t1z + t2z
            # forces back to the base: each link's wrench carried into its parent's frame
            flx, fly, flz = fl[n - 1, 0], fl[n - 1, 1], fl[n - 1, 2]
            fmx, fmy, fmz = fm[n - 1, 0], fm[n - 1, 1], fm[n - 1, 2]
            for i in range(n - 1, -1, -1):
                ax = axis[i]
                if prismatic[i]:
                    out[j, s, i] = ax[0] * flx + ax[1] * fly + ax[2] * flz
                else:
                    out[j, s, i] = ax[0] * fmx + ax[1] * fmy + ax[2] * fmz
                if i > 0:
                    R, p = Rs[i], ps[i]
                    t1x, t1y, t1z = _mul(R, flx, fly, flz)
                    t2x, t2y, t2z = _mul(R, fmx, fmy, fmz)
                    t3x, t3y, t3z = _cross(p[0], p[1], p[2], t1x, t1y, t1z)
                    flx, fly, flz = fl[i - 1, 0] + t1x, fl[i - 1, 1] + t1y, fl[i - 1, 2] + t1z
                    fmx, fmy, fmz = fm[i - 1, 0] + t2x + t3x, fm[i - 1, 1] + t2y + t3y, fm[i - 1, 2] + t2z + t3z


@njit(**_JIT)
def piece_points(c, h, fractions, q, qd, qdd):
    """(q, q̇, q̈) into (K·F, n) at the times h · fractions (F,) into every piece of the piecewise cubic
    with coefficients c (K, 4, n) on pieces of durations h (K,), each from its piece's own polynomial
    (both sides of a break, where q̈ may jump)."""
    K, n, F = c.shape[0], c.shape[2], fractions.shape[0]
    for k in range(K):
        for j in range(F):
            t = h[k] * fractions[j]
            row = k * F + j
            for i in range(n):
                c0, c1, c2, c3 = c[k, 0, i], c[k, 1, i], c[k, 2, i], c[k, 3, i]
                q[row, i] = c0 + t * (c1 + t * (c2 + t * c3))
                qd[row, i] = c1 + t * (2.0 * c2 + 3.0 * t * c3)
                qdd[row, i] = 2.0 * c2 + 6.0 * t * c3
