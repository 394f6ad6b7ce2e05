"""Cost and constraint terms of the trajectory problem: each is a small object with its exact value
at a trajectory and its convexification there.

A term is either a **cost** (its penalty is added to the objective with its own coefficient) or a
**constraint** (its penalty is multiplied by the SQP's penalty coefficient μ, which grows until the
constraint holds): :class:`Mode`. Non-convex terms are linearized as rows g(x) ≈ g₀ + G (x − x₀)
penalized as a hinge max(0, g) or an absolute value |g| (:class:`Penalty`), as in trajopt_sco.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum

import numpy as np
import scipy.sparse as sp

from armopt.collision.checker import Contacts, TrajectoryDistances, substep_configurations
from armopt.ik.solvers import IKOptions, PoseProblem
from armopt.ik.target import PoseTarget
from armopt.kernels.kinematics import normal_jacobians


class Penalty(str, Enum):
    """How a linearized row g enters the objective: HINGE max(0, g) or ABS |g|."""

    HINGE = "hinge"
    ABS = "abs"


class Mode(str, Enum):
    """COST: fixed coefficient. CONSTRAINT: coefficient × μ, and it must hold for feasibility."""

    COST = "cost"
    CONSTRAINT = "constraint"


@dataclass(frozen=True)
class Layout:
    """Variables x = vec(Q) for T waypoints of n joints: x[t·n + j] = Q[t, j]."""

    T: int
    n: int

    @property
    def size(self) -> int:
        return self.T * self.n

    def index(self, t: int | np.ndarray, j: int | np.ndarray = 0):
        return np.asarray(t) * self.n + np.asarray(j)


@dataclass(frozen=True)
class Quadratic:
    """½ xᵀ P x + qᵀ x + c (exact for quadratic costs)."""

    P: sp.csc_matrix
    q: np.ndarray
    c: float = 0.0


@dataclass(frozen=True)
class Rows:
    """Linearized rows g(x) ≈ g0 + G (x − x0), each penalized with ``penalty`` × ``coeff``."""

    G: sp.csr_matrix
    g0: np.ndarray
    coeff: np.ndarray
    penalty: Penalty

    def __len__(self) -> int:
        return len(self.g0)


def penalty_value(g: np.ndarray, penalty: Penalty) -> np.ndarray:
    return np.maximum(g, 0.0) if penalty is Penalty.HINGE else np.abs(g)


class QuadraticCost:
    """Base for exactly quadratic costs: value and convexification from one constant matrix."""

    name = "quadratic"
    mode = Mode.COST

    def __init__(self, layout: Layout, D: sp.csr_matrix, coeff: float):
        self.layout = layout
        self.coeff = coeff
        self.D = D  # residual D x; cost = coeff · ‖D x‖²
        self.P = (2.0 * coeff * (D.T @ D)).tocsc()

    def value(self, Q: np.ndarray) -> float:
        r = self.D @ Q.ravel()
        return float(self.coeff * (r @ r))

    def convex(self, Q: np.ndarray) -> Quadratic:
        return Quadratic(self.P, np.zeros(self.layout.size))


def _difference(layout: Layout, order: int) -> sp.csr_matrix:
    T, n = layout.T, layout.n
    d = sp.diags([-1.0, 1.0], [0, 1], shape=(T - 1, T)) if order == 1 else sp.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(T - 2, T))
    return sp.kron(d, sp.identity(n)).tocsr()


class JointVelocityCost(QuadraticCost):
    """coeff · Σₜ ‖qₜ₊₁ − qₜ‖² [rad²] (shortest joint-space path)."""

    name = "joint_velocity"

    def __init__(self, layout: Layout, coeff: float = 1.0):
        super().__init__(layout, _difference(layout, 1), coeff)


class JointAccelerationCost(QuadraticCost):
    """coeff · Σₜ ‖qₜ₊₁ − 2qₜ + qₜ₋₁‖² [rad²] (smoothness)."""

    name = "joint_acceleration"

    def __init__(self, layout: Layout, coeff: float = 1.0):
        super().__init__(layout, _difference(layout, 2), coeff)


class JointGoalTerm:
    """|q_T − q_goal| = 0 for the last waypoint, as an ABS penalty (a soft joint goal).

    The planner makes a joint goal hard through the variable bounds instead; this term is for
    goals that may be traded against other terms.
    """

    name = "joint_goal"

    def __init__(self, layout: Layout, goal: np.ndarray, coeff: float = 1.0, mode: Mode = Mode.CONSTRAINT):
        self.layout, self.goal, self.coeff, self.mode = layout, goal, coeff, mode
        cols = layout.index(layout.T - 1, np.arange(layout.n))
        self.G = sp.csr_matrix((np.ones(layout.n), (np.arange(layout.n), cols)), shape=(layout.n, layout.size))

    def violations(self, Q: np.ndarray) -> np.ndarray:
        return np.abs(Q[-1] - self.goal)

    def value(self, Q: np.ndarray) -> float:
        return float(self.coeff * self.violations(Q).sum())

    def convex(self, Q: np.ndarray) -> Rows:
        return Rows(self.G, Q[-1] - self.goal, np.full(self.layout.n, self.coeff), Penalty.ABS)


class PoseGoalTerm:
    """The last waypoint's frame within tolerance of a pose: |eᵢ| ≤ tolᵢ for the six components of the
    pose error (position, SO(3) log; target frame), linearized through the frame Jacobian.

    Per-component tolerances are the position and orientation tolerances divided by √3, so the
    error norms are within them when every component is; a tolerance of three numbers is per
    component already (``inf`` frees a component: its rows are left out).
    """

    name = "pose_goal"

    def __init__(
        self,
        layout: Layout,
        robot,
        frame: str | None,
        T_world_target: np.ndarray,
        position_tolerance: float,
        orientation_tolerance: float,
        coeff: float = 1.0,
        mode: Mode = Mode.CONSTRAINT,
    ):
        self.layout, self.coeff, self.mode = layout, coeff, mode
        self.problem = PoseProblem(robot, robot.frame_id(frame), PoseTarget(T_world_target, np.ones(6)), IKOptions())
        tol = [
            np.full(3, t / np.sqrt(3.0)) if np.ndim(t) == 0 else np.asarray(t, dtype=float)
            for t in (position_tolerance, orientation_tolerance)
        ]
        self.mask = np.isfinite(np.concatenate(tol))
        self.tol = np.concatenate(tol)[self.mask]
        self.cols = layout.index(layout.T - 1, np.arange(layout.n))

    def violations(self, Q: np.ndarray) -> np.ndarray:
        r = self.problem.evaluate(Q[-1], jacobian=False)[0][self.mask]
        return np.maximum(np.abs(r) - self.tol, 0.0)

    def value(self, Q: np.ndarray) -> float:
        return float(self.coeff * self.violations(Q).sum())

    def convex(self, Q: np.ndarray) -> Rows:
        r, J, _, _ = self.problem.evaluate(Q[-1])
        r, J = r[self.mask], J[self.mask]
        m = 2 * len(r)
        rows = np.repeat(np.arange(m), self.layout.n)
        cols = np.tile(self.cols, m)
        vals = np.vstack([J, -J]).ravel()
        G = sp.csr_matrix((vals, (rows, cols)), shape=(m, self.layout.size))
        return Rows(G, np.r_[r - self.tol, -r - self.tol], np.full(m, self.coeff), Penalty.HINGE)


_I0, _V0 = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
_NO_CONTACTS = Contacts(_I0, _I0, _I0, np.zeros(0, dtype=bool), np.zeros(0), _V0, _V0, _V0)


class CollisionTerm:
    """max(0, d_safe − sd) for every pair closer than ``d_check``: discrete at every waypoint
    (obstacles and self-collision) and continuous over every segment (swept hulls, obstacles),
    linearized as sd ≈ sd₀ + nᵀ J_p δq (swept: α to the hull's first pose, 1 − α to its second).

    The swept distance comes from each link's rounded reduced hull, which under-reports the true
    hull distance by up to the link's ``reduced_margin``; swept rows therefore ask for
    max(d_safe − margin, d_safe / 4), which still keeps the true swept hull at least that far away.

    Args:
        checker: an :class:`armopt.CollisionChecker`.
        d_safe: required clearance [m]; d_check: pairs farther than this are not linearized [m].
        coeff: penalty coefficient [1/m].
        swept: include the continuous (segment) rows.
        substeps: swept hulls per segment, between its configurations at u = i / substeps: the hull
            of a segment's two end poses misses the arc a rotating link bulges out by (measured:
            fingers 25 mm past it on a MotionBenchMaker Panda shelf problem; whether a dev one or
            one of 11-100 was not recorded); two halves quarter that bulge.
            A hull's gradient goes to both waypoints by where its poses are on the segment.
        self_substeps: also keep self-collision pairs apart at the segments' inner substep
            configurations (u = i / substeps, 0 < i < substeps), asking for ``d_safe / 2`` there
            (swept hulls are for obstacles only: without these rows the optimizer does not see two
            links of the robot meet between waypoints; measured on the MotionBenchMaker Fetch dev
            problems, where the gripper passes the base while the arm unfolds). A row's gradient
            goes to both waypoints of its segment, (1 − u) and u.
    """

    name = "collision"

    def __init__(
        self,
        layout: Layout,
        checker,
        d_safe: float = 0.02,
        d_check: float = 0.06,
        coeff: float = 20.0,
        mode: Mode = Mode.CONSTRAINT,
        swept: bool = True,
        substeps: int = 2,
        fixed: tuple[int, ...] = (),
        self_substeps: bool = False,
    ):
        self.layout, self.checker = layout, checker
        self.d_safe, self.d_check, self.coeff, self.mode, self.swept = d_safe, d_check, coeff, mode, swept
        self.substeps = substeps
        self.self_substeps = bool(self_substeps) and substeps > 1 and len(checker.model.self_pairs) > 0
        self.fixed = tuple(sorted({int(t) % layout.T for t in fixed}))
        self._fixed_mask = np.zeros(layout.T, dtype=bool)
        self._fixed_mask[list(self.fixed)] = True
        self.chain = checker.robot.chain
        self._link_joint = checker.model.joints
        margins = checker.model.reduced_margin
        self._swept_safe = np.maximum(d_safe - margins, d_safe / 4.0)
        self._cache: tuple[bytes, TrajectoryDistances, Contacts] | None = None

    def distances(self, Q: np.ndarray) -> TrajectoryDistances:
        return self._checked(Q)[1]

    def _checked(self, Q: np.ndarray) -> tuple[bytes, TrajectoryDistances, Contacts]:
        """(Q's bytes, its distances, its inner self contacts), computed once per Q."""
        key = Q.tobytes()
        if self._cache is None or self._cache[0] != key:
            td = self.checker.trajectory_distances(Q, self.d_check, swept=self.swept, substeps=self.substeps)
            self._cache = (key, td, self._inner_self_contacts(Q))
        return self._cache

    def inner_self_contacts(self, Q: np.ndarray) -> Contacts:
        """Self-collision pairs closer than ``d_check`` at the segments' inner substep
        configurations; ``waypoint`` indexes :func:`substep_configurations` (Q, substeps) (empty
        unless ``self_substeps``)."""
        return self._checked(Q)[2]

    def _inner_self_contacts(self, Q: np.ndarray) -> Contacts:
        k = self.substeps
        if not self.self_substeps or len(Q) < 2:
            return _NO_CONTACTS
        Qs = substep_configurations(Q, k)
        inner = np.flatnonzero(np.arange(len(Qs)) % k != 0)
        c = self.checker.trajectory_distances(Qs[inner], self.d_check, swept=False).discrete
        sel = np.flatnonzero(c.other_is_link)
        c = Contacts(*(getattr(c, f.name)[sel] for f in dataclasses.fields(Contacts)))
        return dataclasses.replace(c, waypoint=inner[c.waypoint])

    def _rows(self, Q: np.ndarray):
        """(distances, the discrete rows the variables can change, each swept row's target).

        A fixed waypoint's own distances are constants, so they are left out: a start 13 mm from
        the robot's base (Fetch's tucked arm, with d_safe 20 mm) would otherwise be a violation no
        step can reduce, kept in the merit and in the largest violation the penalty loop watches.
        Segments from a fixed waypoint keep their rows (their other end moves); capping their
        target at the fixed end's own clearance was measured worse (Fetch dev cage and
        bookshelf_small: 7/20 against 10/20)."""
        td = self.distances(Q)
        d_rows = np.flatnonzero(~self._fixed_mask[td.discrete.waypoint])
        return td, d_rows, self._swept_safe[td.swept.link]

    def violations(self, Q: np.ndarray) -> np.ndarray:
        td, d_rows, target = self._rows(Q)
        inner = self.inner_self_contacts(Q)
        g = [self.d_safe - td.discrete.distance[d_rows], target - td.swept.distance, self.d_safe / 2 - inner.distance]
        return np.maximum(np.concatenate(g), 0.0)

    def value(self, Q: np.ndarray) -> float:
        return float(self.coeff * self.violations(Q).sum())

    def _gradients(self, Tj: np.ndarray, t: np.ndarray, links: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """nᵀ J_p (m, n) for world points on ``links`` at waypoints ``t`` (one compiled pass,
        :func:`armopt.kernels.kinematics.normal_jacobians`; a link fixed to the world gets zeros)."""
        out = np.empty((len(t), self.layout.n))
        normal_jacobians(
            np.ascontiguousarray(Tj),
            self.chain.kernel_arrays,
            np.ascontiguousarray(t, dtype=np.int64),
            np.ascontiguousarray(self._link_joint[links], dtype=np.int64),
            np.ascontiguousarray(points, dtype=float),
            np.ascontiguousarray(normals, dtype=float),
            out,
        )
        return out

    def convex(self, Q: np.ndarray) -> Rows:
        L, n = self.layout, self.layout.n
        td, d_rows, target = self._rows(Q)
        steps = self.substeps
        Ts = self.chain.joint_poses(substep_configurations(Q, steps))  # the swept hulls' poses
        Tj = Ts[::steps]  # the waypoints'
        d, sw = td.discrete, td.swept
        if len(d_rows) < len(d):
            d = Contacts(*(getattr(d, f.name)[d_rows] for f in dataclasses.fields(Contacts)))
        rows, cols, vals, g0 = [], [], [], []
        m = len(d)
        if m:
            grad = self._gradients(Tj, d.waypoint, d.link, d.point, d.normal)
            self_rows = np.flatnonzero(d.other_is_link)
            if len(self_rows):  # the other link moves too: n points from it towards the first link
                grad[self_rows] -= self._gradients(
                    Tj, d.waypoint[self_rows], d.other[self_rows], d.other_point[self_rows], d.normal[self_rows]
                )
            r = np.repeat(np.arange(m), n)
            rows.append(r)
            cols.append(L.index(np.repeat(d.waypoint, n), np.tile(np.arange(n), m)))
            vals.append(-grad.ravel())  # g = d_safe − sd: ∂g = −∂sd
            g0.append(self.d_safe - d.distance)
        k = len(sw)
        if k:
            # The hull's poses are at u0, u1 of segment s: q(u) = (1 − u) q_s + u q_{s+1}.
            e = sw.segment * steps + np.rint(sw.u0 * steps).astype(np.int64)
            first = self._gradients(Ts, e, sw.link, sw.point0, sw.normal) * sw.alpha[:, None]
            second = self._gradients(Ts, e + 1, sw.link, sw.point1, sw.normal) * (1 - sw.alpha)[:, None]
            g_a = first * (1 - sw.u0)[:, None] + second * (1 - sw.u1)[:, None]
            g_b = first * sw.u0[:, None] + second * sw.u1[:, None]
            r = m + np.repeat(np.arange(k), 2 * n)
            c = np.concatenate(
                [L.index(sw.segment[:, None], np.arange(n)[None]), L.index(sw.segment[:, None] + 1, np.arange(n)[None])], axis=1
            )
            rows.append(r)
            cols.append(c.ravel())
            vals.append(-np.concatenate([g_a, g_b], axis=1).ravel())
            g0.append(target - sw.distance)
        inner = self.inner_self_contacts(Q)
        h = len(inner)
        if h:
            # An inner configuration e of segment s = e // steps at u = (e mod steps) / steps.
            grad = self._gradients(Ts, inner.waypoint, inner.link, inner.point, inner.normal)
            grad -= self._gradients(Ts, inner.waypoint, inner.other, inner.other_point, inner.normal)
            seg, sub = np.divmod(inner.waypoint, steps)
            u = (sub / steps)[:, None]
            rows.append(m + k + np.repeat(np.arange(h), 2 * n))
            c = np.concatenate([L.index(seg[:, None], np.arange(n)[None]), L.index(seg[:, None] + 1, np.arange(n)[None])], axis=1)
            cols.append(c.ravel())
            vals.append(-np.concatenate([grad * (1 - u), grad * u], axis=1).ravel())
            g0.append(self.d_safe / 2 - inner.distance)
        if not rows:
            return Rows(sp.csr_matrix((0, L.size)), np.zeros(0), np.zeros(0), Penalty.HINGE)
        G = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(m + k + h, L.size))
        g = np.concatenate(g0)
        return Rows(G, g, np.full(len(g), self.coeff), Penalty.HINGE)
