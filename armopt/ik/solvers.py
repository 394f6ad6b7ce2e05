"""Levenberg–Marquardt, Gauss–Newton and gradient descent on one pose residual.

Each solver runs from one seed and reports whether it converged; :func:`armopt.solve_ik` adds
restarts, distinct solutions and collision rejection around them. Joint limits hold at every
iterate: each step is projected onto the limit box.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from enum import Enum

import numpy as np
import pinocchio as pin

from armopt.ik.target import PoseTarget

_LOCAL = threading.local()


def _thread_data(robot) -> pin.Data:
    """A pinocchio Data for this robot and this thread (Data is scratch space, not shareable)."""
    cache = _LOCAL.__dict__.setdefault("data", {})
    key = id(robot.model)
    if key not in cache:
        cache[key] = (robot.model, robot.model.createData())
    return cache[key][1]


class Method(str, Enum):
    """IK methods: ``"lm"`` (Levenberg–Marquardt), ``"gauss_newton"``, ``"gradient"``."""

    LM = "lm"
    GAUSS_NEWTON = "gauss_newton"
    GRADIENT = "gradient"


@dataclass(frozen=True)
class IKOptions:
    """Solver parameters (one object for every method).

    Attributes:
        position_tolerance: converged when the position error is below this [m].
        orientation_tolerance: ... and the orientation error below this [rad].
        max_iterations: per seed (function evaluations); None: 30 for LM and Gauss–Newton (from a
            near seed they converge in a handful, so a slow seed is better replaced), 3000 for gradient.
        max_attempts: seeds tried at most (the first is ``q0``, the rest uniform in the limits).
        lm_damping: initial λ [1] of (JᵀJ + λI) Δq = −Jᵀr; divided by 3 on success, times 4 on failure.
        max_step: Gauss–Newton / gradient step cap [rad] (the step-size safeguard).
        distinct: two solutions are distinct when they differ by more than this in some joint [rad].
    """

    position_tolerance: float = 1e-4
    orientation_tolerance: float = 1e-3
    max_iterations: int | None = None
    max_attempts: int = 50
    lm_damping: float = 1e-3
    max_step: float = 0.5
    distinct: float = 0.1


DEFAULT_ITERATIONS = {"lm": 30, "gauss_newton": 30, "gradient": 3000}


@dataclass
class SeedResult:
    q: np.ndarray
    converged: bool
    cost: float
    position_error: float
    orientation_error: float
    iterations: int


class PoseProblem:
    """Evaluates r(q) and J(q) for one target at one frame with pinocchio (fast for single solves)."""

    def __init__(self, robot, frame_id: int, target: PoseTarget, options: IKOptions):
        self.robot, self.model, self.data = robot, robot.model, _thread_data(robot)
        self.fid = frame_id
        self.Rt_T = target.T_world_target[:3, :3].T.copy()
        self.pt = target.T_world_target[:3, 3].copy()
        self.w = target.weights
        w = self.w.tolist()
        self.weighted = any(x != 1.0 for x in w)
        self.masked = any(x == 0.0 for x in w)
        self.mask_p = (target.weights[:3] > 0).astype(float)
        self.mask_r = (target.weights[3:] > 0).astype(float)
        self.lower, self.upper = robot.lower, robot.upper
        self.options = options
        self.tol_p2, self.tol_r2 = options.position_tolerance**2, options.orientation_tolerance**2
        self.max_iterations = options.max_iterations or 30
        self.direct = robot.chain.direct_q
        self.n = robot.n

    def evaluate(self, q: np.ndarray, jacobian: bool = True):
        qp = q if self.direct else self.robot._pin_q(q)
        if jacobian:
            # The frame Jacobian in the frame itself: [v; ω] = [Rᵀ J_v; Rᵀ J_ω] (world-aligned J = R·this).
            pin.computeJointJacobians(self.model, self.data, qp)  # also the forward kinematics
            M = pin.updateFramePlacement(self.model, self.data, self.fid)
            Jl = pin.getFrameJacobian(self.model, self.data, self.fid, pin.LOCAL)
        else:
            pin.forwardKinematics(self.model, self.data, qp)
            M = pin.updateFramePlacement(self.model, self.data, self.fid)
        E = self.Rt_T @ M.rotation
        ep = self.Rt_T @ (M.translation - self.pt)
        er = pin.log3(E)
        r = np.empty(6)
        r[:3], r[3:] = ep, er
        if not jacobian:
            return (r * self.w if self.weighted else r), None, ep, er
        # d ep = R_tᵀ J_v dq = E (Rᵀ J_v) dq; left perturbation of E by R_tᵀω is a right one by
        # Rᵀω, so d log E = Jr⁻¹(e) Rᵀ J_ω dq (Jlog3 is that right-Jacobian inverse).
        J = np.empty((6, self.n))
        np.matmul(E, Jl[:3], out=J[:3])
        np.matmul(pin.Jlog3(E), Jl[3:], out=J[3:])
        if self.weighted:
            return r * self.w, J * self.w[:, None], ep, er
        return r, J, ep, er

    def errors(self, ep: np.ndarray, er: np.ndarray) -> tuple[float, float]:
        return math.sqrt(float(ep @ (ep * self.mask_p))), math.sqrt(float(er @ (er * self.mask_r)))

    def converged(self, ep, er) -> bool:
        if self.masked:
            pe, oe = self.errors(ep, er)
            return pe <= self.options.position_tolerance and oe <= self.options.orientation_tolerance
        return float(ep @ ep) <= self.tol_p2 and float(er @ er) <= self.tol_r2

    def result(self, q, r, ep, er, iterations, converged) -> SeedResult:
        pe, oe = self.errors(ep, er)
        return SeedResult(q, converged, float(r @ r), pe, oe, iterations)


def levenberg_marquardt(problem: PoseProblem, q0: np.ndarray) -> SeedResult:
    """(JᵀJ + λI) Δq = −Jᵀr with adaptive λ; a step is kept only if the cost falls."""
    opt = problem.options
    lower, upper = problem.lower, problem.upper
    q = np.clip(q0, lower, upper)
    r, J, ep, er = problem.evaluate(q)
    cost, lam, it = float(r @ r), opt.lm_damping, 0
    eye = np.eye(len(q))
    while it < problem.max_iterations:
        if problem.converged(ep, er):
            return problem.result(q, r, ep, er, it, True)
        dq = _bounded_lm_step(J, r, lam, eye, q, lower, upper)
        q_new = np.clip(q + dq, lower, upper)
        r_new, J_new, ep_new, er_new = problem.evaluate(q_new)
        it += 1
        cost_new = float(r_new @ r_new)
        if cost_new < cost:
            q, r, J, ep, er, cost = q_new, r_new, J_new, ep_new, er_new, cost_new
            lam = max(lam / 3.0, 1e-12)
        else:
            lam *= 4.0
            if lam > 1e6:  # no descent direction left from here: a local minimum or a limit corner
                break
    return problem.result(q, r, ep, er, it, problem.converged(ep, er))


def _bounded_lm_step(J, r, lam, eye, q, lower, upper) -> np.ndarray:
    """LM step with one active-set pass: joints on a limit that the step would push further out are
    held (their columns dropped) and the step is solved again for the rest, so a joint resting on its
    limit does not stall the others."""
    JT = J.T
    dq = np.linalg.solve(JT @ J + lam * eye, JT @ r)
    dq *= -1.0
    at_lower, at_upper = q <= lower + 1e-12, q >= upper - 1e-12
    if not (at_lower.any() or at_upper.any()):
        return dq
    blocked = (at_lower & (dq < 0)) | (at_upper & (dq > 0))
    if blocked.any():
        Jf = J * ~blocked
        dq = -np.linalg.solve(Jf.T @ Jf + lam * eye, Jf.T @ r)
        dq[blocked] = 0.0
    return dq


def gauss_newton(problem: PoseProblem, q0: np.ndarray) -> SeedResult:
    """Δq = −J⁺r (minimum-norm), capped at ``max_step`` and halved until the cost falls."""
    opt = problem.options
    q = np.clip(q0, problem.lower, problem.upper)
    r, J, ep, er = problem.evaluate(q)
    cost, it = float(r @ r), 0
    while it < problem.max_iterations:
        if problem.converged(ep, er):
            return problem.result(q, r, ep, er, it, True)
        try:
            dq = -J.T @ np.linalg.solve(J @ J.T + 1e-12 * np.eye(J.shape[0]), r)
        except np.linalg.LinAlgError:
            break
        norm = np.linalg.norm(dq)
        if norm > opt.max_step:
            dq *= opt.max_step / norm
        step, accepted = 1.0, False
        for _ in range(10):
            q_new = np.clip(q + step * dq, problem.lower, problem.upper)
            r_new, J_new, ep_new, er_new = problem.evaluate(q_new)
            it += 1
            if float(r_new @ r_new) < cost:
                q, r, J, ep, er, cost = q_new, r_new, J_new, ep_new, er_new, float(r_new @ r_new)
                accepted = True
                break
            step /= 2
        if not accepted:
            break
    return problem.result(q, r, ep, er, it, problem.converged(ep, er))


def gradient_descent(problem: PoseProblem, q0: np.ndarray) -> SeedResult:
    """Δq = −α Jᵀr with an Armijo backtracking line search (α grows after each success)."""
    opt = problem.options
    q = np.clip(q0, problem.lower, problem.upper)
    r, J, ep, er = problem.evaluate(q)
    cost, it, alpha = float(r @ r), 0, 1.0
    while it < problem.max_iterations:
        if problem.converged(ep, er):
            return problem.result(q, r, ep, er, it, True)
        g = J.T @ r
        gg = float(g @ g)
        if gg < 1e-30:
            break
        accepted = False
        for _ in range(30):
            dq = -alpha * g
            norm = np.linalg.norm(dq)
            if norm > opt.max_step:
                dq *= opt.max_step / norm
            q_new = np.clip(q + dq, problem.lower, problem.upper)
            r_new, J_new, ep_new, er_new = problem.evaluate(q_new)
            it += 1
            cost_new = float(r_new @ r_new)
            # Armijo on f = rᵀr (∇f = 2Jᵀr = 2g), along the projected step.
            if cost_new <= cost + 2e-4 * float(g @ (q_new - q)) and cost_new < cost:
                q, r, J, ep, er, cost = q_new, r_new, J_new, ep_new, er_new, cost_new
                alpha = min(alpha * 2.0, 1e6)
                accepted = True
                break
            alpha /= 2.0
        if not accepted:
            break
    return problem.result(q, r, ep, er, it, problem.converged(ep, er))


SOLVERS = {Method.LM: levenberg_marquardt, Method.GAUSS_NEWTON: gauss_newton, Method.GRADIENT: gradient_descent}
