"""Path constraints: where a frame must stay during the whole timed motion, not only at waypoints.

Two kinds:

- :class:`PoseConstraint`: per-axis tolerances in a target frame (MoveIt's rotation-vector
  parameterization): the position error R_t⁻¹(p − p_t) and the orientation error log(R_t⁻¹ R)
  must each be within its tolerance component by component (``inf`` frees a component). A level
  carry is ``PoseConstraint("tool", quaternion_wxyz=q_start, orientation_tolerance=(0.1, 0.1, inf))``.
- :class:`LinearMotion`: the frame travels the straight segment from its start pose to the goal
  pose (orientation by slerp) within ``tolerance`` [m] of the line.

The planner optimizes them as rows at every waypoint (:class:`armopt.sco.PathPoseTerm`) and then
verifies them on the **timed** trajectory with :func:`check_trajectory`: the trajectory is sampled
at 100 Hz and every interval is bisected until a bound proves the constraint between its samples
(or a sample violates it). The bound: over an interval of length h, joint j moves at most
s_j h (s_j the exact peak |q̇_j| of the interval's polynomial piece), so the frame's origin moves at
most Σ_j s_j lever_j h and its orientation turns at most Σ_j s_j h (revolute joints), lever_j a
configuration-independent bound on the frame's distance from joint j's axis. A position error
component changes at most as fast as the origin moves; a rotation-vector component at most π/2 times
as fast as the frame turns (‖J_l⁻¹(e)‖ ≤ θ / (2 sin(θ/2)) ≤ π/2 for θ ≤ π). So with errors e_a, e_b at
an interval's ends and rate bound r, the error inside is at most (e_a + e_b + r h) / 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from pydantic import Discriminator, Field, Tag

from armopt import schema
from armopt._validate import as_float_array, positive_float
from armopt.errors import InvalidInputError
from armopt.ik.target import pose_errors
from armopt.transforms import matrix_to_quat_wxyz, quat_wxyz_to_matrix, so3_log

INF = float("inf")
#: First sampling rate of :func:`check_trajectory` [Hz]; intervals are then bisected as needed.
CHECK_RATE = 100.0
#: Bisection levels at most: an interval still unproven at 100 Hz / 2²⁴ (0.6 ns) counts as violated.
MAX_DEPTH = 24


@dataclass(frozen=True)
class PoseConstraint:
    """Keep ``frame`` within per-axis tolerances of a target pose during the whole motion.

    Attributes:
        frame: the constrained frame (None: the robot's tip link).
        position: (3,) target position [m] (None: position free).
        quaternion_wxyz: (4,) target orientation (None: orientation free, errors in world axes).
        position_tolerance: (3,) per-axis tolerances of R_t⁻¹(p − p_t) [m]; ``inf`` frees an axis.
        orientation_tolerance: (3,) per-axis tolerances of log(R_t⁻¹ R) [rad]; ``inf`` frees an axis.
    """

    __pydantic_config__ = schema.STRICT

    frame: schema.Name | None = None
    position: schema.Vec3 | None = None
    quaternion_wxyz: schema.Quaternion | None = None
    position_tolerance: schema.AxisTolerances = (INF, INF, INF)
    orientation_tolerance: schema.AxisTolerances = (INF, INF, INF)
    kind: Literal["pose"] = field(default="pose", repr=False)  # its tag at a boundary (a path constraint's kind)


@dataclass(frozen=True)
class LinearMotion:
    """Move ``frame`` along the straight line from its start pose to the goal pose.

    Attributes:
        frame: the frame (None: the robot's tip link); with a pose goal, the goal's frame.
        tolerance: largest distance of the frame's origin from the segment at any instant [m].
        orientation_tolerance: largest angle between the frame and the slerp of the start and goal
            orientations at the origin's nearest point on the segment [rad].
        spacing: waypoint spacing along the line [m] (and 0.05 rad of the slerp at most).
    """

    __pydantic_config__ = schema.STRICT

    frame: schema.Name | None = None
    tolerance: Annotated[float, Field(gt=0, le=1)] = 0.001
    orientation_tolerance: Annotated[float, Field(gt=0, le=np.pi)] = 0.01
    spacing: Annotated[float, Field(ge=1e-3, le=10)] = 0.01
    kind: Literal["linear"] = field(default="linear", repr=False)  # its tag at a boundary


def _kind(v) -> str:
    if isinstance(v, dict):
        return v.get("kind", "pose")
    return getattr(v, "kind", "pose")


#: A path constraint at a boundary: ``kind`` ``"pose"`` (the default) or ``"linear"``.
PathConstraint = Annotated[
    Annotated[PoseConstraint, Tag("pose")] | Annotated[LinearMotion, Tag("linear")],
    Discriminator(_kind, custom_error_type="invalid_kind", custom_error_message="kind must be 'pose' or 'linear'"),
]


def _axis_tolerances(value: object, name: str) -> np.ndarray:
    try:
        tol = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be 3 positive numbers (inf frees an axis); got {value!r:.80}") from exc
    if tol.shape != (3,) or np.any(np.isnan(tol)) or np.any(tol <= 0):
        raise InvalidInputError(f"{name} must be 3 positive numbers (inf frees an axis); got {tol.tolist()}")
    return tol


def frame_levers(robot, frame_id: int) -> tuple[np.ndarray, np.ndarray]:
    """(lever (n,) [m/rad or m/m], turn (n,) [1]): the frame's origin moves at most Σ lever_j |Δq_j|
    and the frame turns at most Σ turn_j |Δq_j| for any joint motion (configuration-independent)."""
    chain = robot.chain
    lever, turn = np.zeros(chain.n), np.zeros(chain.n)
    k = int(chain.frame_joint[frame_id])
    if k < 0:
        return lever, turn
    trans = [np.linalg.norm(jt.placement[:3, 3]) for jt in chain.joints]
    slide = [0.0 if jt.revolute else max(abs(lo), abs(hi)) for jt, lo, hi in zip(chain.joints, robot.lower, robot.upper)]
    reach = float(np.linalg.norm(chain.frame_placement[frame_id][:3, 3]))
    anc = np.flatnonzero(chain.ancestors[k])
    for j in anc:
        if not chain.joints[j].revolute:
            lever[j] = 1.0
            continue
        turn[j] = 1.0
        lever[j] = reach + sum(trans[i] + slide[i] for i in anc if i > j)
    return lever * (1.0 + 1e-9), turn


class _Item:
    """A resolved constraint: its frame, per-sample error magnitudes, tolerances and rate bounds."""

    frame_id: int
    tol: np.ndarray  # (C,)

    def errors(self, T: np.ndarray) -> np.ndarray:  # (m, 4, 4) -> (m, C)
        raise NotImplementedError

    def rates(self, V: np.ndarray, W: np.ndarray) -> np.ndarray:  # (k,), (k,) -> (k, C)
        raise NotImplementedError


class _Pose(_Item):
    def __init__(self, frame_id: int, T_target: np.ndarray, tol6: np.ndarray):
        self.frame_id, self.T_target, self.tol6 = frame_id, T_target, tol6
        self.mask = np.isfinite(tol6)
        self.tol = tol6[self.mask]

    def errors(self, T):
        ep, er = pose_errors(T, self.T_target)
        return np.abs(np.concatenate([ep, er], axis=-1))[:, self.mask]

    def rates(self, V, W):
        return np.stack([V] * 3 + [W * (np.pi / 2)] * 3, axis=1)[:, self.mask]


class _Line(_Item):
    def __init__(self, frame_id: int, T0: np.ndarray, T1: np.ndarray, tolerance: float, orientation_tolerance: float, spacing: float):
        self.frame_id, self.T0, self.T1 = frame_id, T0, T1
        self.spacing = spacing  # [m] between the waypoints that track the line (armopt.tasks.prepare)
        self.p0, self.d = T0[:3, 3], T1[:3, 3] - T0[:3, 3]
        self.length = float(np.linalg.norm(self.d))
        self.angle = float(np.linalg.norm(so3_log(T0[:3, :3].T @ T1[:3, :3])))
        self.tol = np.array([tolerance, orientation_tolerance])

    def parameter(self, p: np.ndarray) -> np.ndarray:
        if self.length < 1e-12:
            return np.zeros(len(p))
        return np.clip((p - self.p0) @ self.d / self.length**2, 0.0, 1.0)

    def errors(self, T):
        p = T[:, :3, 3]
        s = self.parameter(p)
        dist = np.linalg.norm(p - (self.p0 + s[:, None] * self.d), axis=1)
        R_line = interpolate_poses(self.T0, self.T1, s)[:, :3, :3]
        ang = np.linalg.norm(so3_log(np.swapaxes(R_line, 1, 2) @ T[:, :3, :3]), axis=1)
        return np.stack([dist, ang], axis=1)

    def rates(self, V, W):
        slerp_rate = self.angle / self.length if self.length > 1e-12 else 0.0
        return np.stack([V, W + slerp_rate * V], axis=1)


def interpolate_poses(T0: np.ndarray, T1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Poses (k, 4, 4) at fractions s (k,) of the way from T0 to T1: position by lerp, orientation by slerp."""
    s = np.asarray(s, dtype=float)
    out = np.zeros((len(s), 4, 4))
    out[:, 3, 3] = 1.0
    out[:, :3, 3] = T0[:3, 3] + s[:, None] * (T1[:3, 3] - T0[:3, 3])
    w = so3_log(T0[:3, :3].T @ T1[:3, :3])
    out[:, :3, :3] = T0[:3, :3] @ _exp(s[:, None] * w)
    return out


def _exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (k, 3, 3) of rotation vectors (k, 3) (Rodrigues)."""
    theta = np.linalg.norm(w, axis=1)
    safe = np.where(theta < 1e-12, 1.0, theta)
    k = w / safe[:, None]
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], (1 - np.cos(theta))[:, None, None]
    return np.eye(3) + s * K + c * (K @ K)


def resolve(robot, constraints, q_start: np.ndarray, T_goal: np.ndarray | None, goal_frame: str | None) -> list[_Item]:
    """Check ``constraints`` and turn them into resolved items (LinearMotion from the start's pose to
    ``T_goal``, the goal's pose of its frame).

    Raises:
        InvalidInputError: not a list of PoseConstraint / LinearMotion, bad tolerances, or a
            LinearMotion without a single goal pose of its frame.
    """
    if constraints is None:
        return []
    if not isinstance(constraints, (list, tuple)):
        raise InvalidInputError(
            f"constraints must be a list of armopt.PoseConstraint / armopt.LinearMotion; got {type(constraints).__name__}"
        )
    items: list[_Item] = []
    for i, c in enumerate(constraints):
        name = f"constraints[{i}]"
        if isinstance(c, PoseConstraint):
            fid = robot.frame_id(c.frame)
            ptol = _axis_tolerances(c.position_tolerance, f"{name}.position_tolerance")
            otol = _axis_tolerances(c.orientation_tolerance, f"{name}.orientation_tolerance")
            if c.position is None and np.any(np.isfinite(ptol)):
                raise InvalidInputError(f"{name}: a finite position_tolerance needs a position")
            if c.quaternion_wxyz is None and np.any(np.isfinite(otol)):
                raise InvalidInputError(f"{name}: a finite orientation_tolerance needs a quaternion_wxyz")
            if not np.any(np.isfinite(np.r_[ptol, otol])):
                raise InvalidInputError(f"{name} constrains nothing: give a finite position or orientation tolerance")
            T = np.eye(4)
            if c.position is not None:
                T[:3, 3] = as_float_array(c.position, f"{name}.position", (3,))
            if c.quaternion_wxyz is not None:
                T[:3, :3] = quat_wxyz_to_matrix(c.quaternion_wxyz, name=f"{name}.quaternion_wxyz")
            items.append(_Pose(fid, T, np.r_[ptol, otol]))
        elif isinstance(c, LinearMotion):
            fid = robot.frame_id(c.frame)
            positive_float(c.tolerance, f"{name}.tolerance")
            positive_float(c.orientation_tolerance, f"{name}.orientation_tolerance")
            positive_float(c.spacing, f"{name}.spacing")
            if T_goal is None or robot.frame_id(goal_frame) != fid:
                raise InvalidInputError(
                    f"{name}: a LinearMotion of frame {c.frame!r} needs a goal of that frame (one PoseGoal or a JointGoal)"
                )
            items.append(
                _Line(fid, robot.fk(q_start, c.frame), T_goal, float(c.tolerance), float(c.orientation_tolerance), float(c.spacing))
            )
        else:
            raise InvalidInputError(f"{name} must be an armopt.PoseConstraint or armopt.LinearMotion; got {type(c).__name__}")
    return items


def configuration_errors(robot, items: list[_Item], Q: np.ndarray) -> np.ndarray:
    """Largest error / tolerance ratio of every configuration Q (k, n) (≤ 1: satisfied)."""
    Q = np.atleast_2d(Q)
    if not items:
        return np.zeros(len(Q))
    fids = np.array([it.frame_id for it in items])
    T = robot.chain.frame_poses(Q, fids)
    return np.max(np.concatenate([it.errors(T[:, i]) / it.tol for i, it in enumerate(items)], axis=1), axis=1)


@dataclass
class ConstraintCheck:
    """Verdict of :func:`check_trajectory`.

    Attributes:
        satisfied: every constraint holds at every instant (proven by the bound).
        time: the first instant found violating (or left unproven) [s], None if satisfied.
        worst: largest error / tolerance ratio seen at a sample [1].
        samples: configurations evaluated.
    """

    satisfied: bool
    time: float | None
    worst: float
    samples: int


def check_trajectory(robot, trajectory, items: list[_Item], max_samples: int = 2_000_000) -> ConstraintCheck:
    """Prove every constraint on the whole timed trajectory (sampled at :data:`CHECK_RATE`, intervals
    bisected until the between-samples bound in the module docstring proves them), or find a violation.
    """
    if not items:
        return ConstraintCheck(True, None, 0.0, 0)
    breaks = trajectory.breaks
    fids = np.array([it.frame_id for it in items])
    tol = np.concatenate([it.tol for it in items])
    levers = [frame_levers(robot, it.frame_id) for it in items]
    # Per piece: the exact peak joint speeds, then each frame's speed bounds V [m/s], W [rad/s].
    h = np.diff(breaks)
    speed = trajectory.piece_peak_velocity()
    rate_piece = np.concatenate([it.rates(speed @ lv, speed @ tn) for it, (lv, tn) in zip(items, levers)], axis=1)  # (P, C)

    def errors(t: np.ndarray) -> np.ndarray:
        T = robot.chain.frame_poses(trajectory.sample(t)[0], fids)
        return np.concatenate([it.errors(T[:, i]) for i, it in enumerate(items)], axis=1)

    # Initial intervals: each piece cut at CHECK_RATE.
    starts, ends, piece = [], [], []
    for k in range(len(h)):
        m = max(1, int(np.ceil(h[k] * CHECK_RATE)))
        g = np.linspace(breaks[k], breaks[k + 1], m + 1)
        starts.append(g[:-1])
        ends.append(g[1:])
        piece.append(np.full(m, k))
    a, b, pc = np.concatenate(starts), np.concatenate(ends), np.concatenate(piece)
    ea, eb = errors(a), errors(b)
    samples, worst = 2 * len(a), 0.0
    for _depth in range(MAX_DEPTH + 1):
        ratio = np.maximum(ea, eb) / tol
        worst = max(worst, float(ratio.max(initial=0.0)))
        bad = np.flatnonzero(np.any(ratio > 1.0, axis=1))
        if len(bad):
            i = bad[np.argmin(a[bad])]
            return ConstraintCheck(False, float(a[i] if np.any(ea[i] > tol) else b[i]), worst, samples)
        bound = (ea + eb + rate_piece[pc] * (b - a)[:, None]) / 2
        open_ = np.flatnonzero(np.any(bound > tol, axis=1))
        if not len(open_):
            return ConstraintCheck(True, None, worst, samples)
        if samples + len(open_) > max_samples or _depth == MAX_DEPTH:
            break
        a, b, pc, ea, eb = a[open_], b[open_], pc[open_], ea[open_], eb[open_]
        mid = (a + b) / 2
        em = errors(mid)
        samples += len(mid)
        a, b, pc = np.r_[a, mid], np.r_[mid, b], np.r_[pc, pc]
        ea, eb = np.vstack([ea, em]), np.vstack([em, eb])
    return ConstraintCheck(False, float(a.min()), worst, samples)


def quaternion_of(T: np.ndarray) -> np.ndarray:
    """The wxyz quaternion of a pose (a level-carry constraint's target: the start orientation)."""
    return matrix_to_quat_wxyz(T[:3, :3])
