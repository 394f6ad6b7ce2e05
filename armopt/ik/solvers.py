"""Levenberg–Marquardt, Gauss–Newton and gradient descent on one pose residual.

Each solver runs from one seed and reports whether it converged; :func:`armopt.solve_ik` adds
restarts, distinct solutions and collision rejection around them. Joint limits hold at every
iterate: each step is projected onto the limit box. The loops themselves are compiled
(:mod:`armopt.kernels`); this module holds their options and the per-target problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Annotated

import numpy as np
from pydantic import Field

from armopt import kernels, schema
from armopt.ik.target import PoseTarget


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

    __pydantic_config__ = schema.STRICT  # the bounds below apply where it crosses a boundary (armopt.schema)

    position_tolerance: Annotated[float, Field(gt=0, le=1)] = 1e-4
    orientation_tolerance: Annotated[float, Field(gt=0, le=math.pi)] = 1e-3
    max_iterations: Annotated[int, Field(ge=1, le=10_000)] | None = None
    max_attempts: Annotated[int, Field(ge=1, le=1000)] = 50
    lm_damping: Annotated[float, Field(gt=0, le=1e6)] = 1e-3
    max_step: Annotated[float, Field(gt=0, le=10)] = 0.5
    distinct: Annotated[float, Field(ge=0, le=10)] = 0.1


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
    """One target at one frame: its residual r(q), Jacobian J(q), and a solver run from a seed.

    The residual is :func:`armopt.ik.target.residual_and_jacobian`'s, evaluated by the compiled
    kernel for one configuration.
    """

    def __init__(self, robot, frame_id: int, target: PoseTarget, options: IKOptions):
        chain = robot.chain
        self.n = robot.n
        self.chain = chain.kernel_arrays
        self.fj = int(chain.frame_joint[frame_id])
        self.Fp = np.ascontiguousarray(chain.frame_placement[frame_id])
        self.RtT = np.ascontiguousarray(target.T_world_target[:3, :3].T)
        self.pt = target.T_world_target[:3, 3].copy()
        self.w = np.ascontiguousarray(target.weights, dtype=float)
        self.lower, self.upper = np.ascontiguousarray(robot.lower), np.ascontiguousarray(robot.upper)
        self.options = options
        self.max_iterations = options.max_iterations or 30
        self._R, self._p = np.empty((self.n, 3, 3)), np.empty((self.n, 3))
        self._none = np.empty(0)

    def evaluate(self, q: np.ndarray, jacobian: bool = True):
        """(r (6,), J (6, n) or None, position error (3,), orientation error (3,)) at q."""
        r, J, ep, er = np.empty(6), np.empty((6, self.n)), np.empty(3), np.empty(3)
        q = np.ascontiguousarray(q, dtype=float)
        kernels.evaluate(q, self.chain, self.fj, self.Fp, self.RtT, self.pt, self.w, jacobian, self._R, self._p, r, J, ep, er)
        return r, (J if jacobian else None), ep, er

    def solve(self, method: Method, q0: np.ndarray, trace: np.ndarray | None = None) -> SeedResult:
        """Run ``method`` from ``q0``; ``trace`` (length > max_iterations) gets every evaluation's rᵀr."""
        o = self.options
        q, ok, cost, pe, oe, it = kernels.solve_seed(
            _CODES[method],
            np.ascontiguousarray(q0, dtype=float),
            self.chain,
            self.fj,
            self.Fp,
            self.RtT,
            self.pt,
            self.w,
            self.lower,
            self.upper,
            o.position_tolerance,
            o.orientation_tolerance,
            o.lm_damping,
            o.max_step,
            self.max_iterations,
            self._none if trace is None else trace,
        )
        return SeedResult(q, bool(ok), float(cost), float(pe), float(oe), int(it))


_CODES = {Method.LM: kernels.LM, Method.GAUSS_NEWTON: kernels.GAUSS_NEWTON, Method.GRADIENT: kernels.GRADIENT}
