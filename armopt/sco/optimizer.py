"""Trust-region penalty SQP (TrajOpt, Schulman et al. IJRR 2014, Algorithm 1).

The merit function is f(x) + μ Σ |gᵢ(x)|⁺ + μ Σ |hⱼ(x)| over the constraint terms (cost terms
enter with their own coefficients). Each outer iteration convexifies every term at x, then solves
the QP inside a trust box of size Δ: a step is accepted when the true merit improvement is at least
``improve_ratio_threshold`` × the model's, and Δ grows; otherwise Δ shrinks and the same QP is
solved again. When the model predicts no more improvement, constraints that still fail raise μ.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING, Annotated

import numpy as np
import scipy.sparse as sp
from pydantic import Field

from armopt import schema
from armopt.schema import NonFinite
from armopt.sco.qp import DEFAULT_SOLVER, ConvexQP, check_solver
from armopt.sco.terms import Layout, Mode, Quadratic

if TYPE_CHECKING:
    _Fraction = float  # what NonFinite(-1, 1) validates: a float in [-1, 1], -inf (disabled), or None (the default, 0.01)
else:
    _Fraction = NonFinite(-1, 1)


@dataclass(frozen=True)
class SQPParameters:
    """TrajOpt's / Tesseract's defaults (``BasicTrustRegionSQPParameters``), except two measured
    stopping rules (``min_approx_improve_frac`` and ``min_violation_decrease``, both 0.01, where
    TrajOpt's −inf disables them); :meth:`trajopt` gives TrajOpt's exactly.

    Attributes:
        improve_ratio_threshold: accept a step when true/model improvement exceeds this [1].
        min_trust_box_size: stop shrinking below this [rad].
        min_approx_improve: converged when the model improves the merit by less than this [merit].
        min_approx_improve_frac: ... or by less than this fraction of the current merit. 0.01
            measured on the Panda dev problems: the same success and path length within 2 % as
            TrajOpt's −inf (disabled), a third fewer QP solves.
        max_iterations: QP solves at most.
        trust_shrink_ratio, trust_expand_ratio: Δ ← Δ·ratio on rejection / acceptance [1].
        cnt_tolerance: a constraint holds when its violation is at most this.
        max_merit_coeff_increases: times μ may be raised; merit_coeff_increase_ratio: by this factor.
        min_violation_decrease: stop raising μ once a level has cut the largest constraint violation
            by less than this fraction of the previous level's (TrajOpt's −inf: never). With the
            relative convergence test, a violation the model cannot reduce stays exactly where it
            is at every higher μ: each level then costs a convexification and a QP for nothing.
            0.01 chosen on the Panda problems 11-100 (630, so not held out for the Panda): 21 %
            fewer QP solves, the same success and path length; typically a goal closer than
            d_safe to an obstacle, whose violation no μ can remove.
        initial_trust_box_size: Δ₀ [rad]; initial_merit_error_coeff: μ₀.
        max_time: wall-clock limit [s] (None: none).
        qp_solver: "piqp" (the default, :data:`armopt.sco.qp.DEFAULT_SOLVER`, with where it was
            measured), "osqp", or another ``qpsolvers`` backend name (see :mod:`armopt.sco.qp`).
    """

    __pydantic_config__ = schema.STRICT  # the bounds below apply where it crosses a boundary (armopt.schema)

    improve_ratio_threshold: Annotated[float, Field(ge=0, le=1)] = 0.25
    min_trust_box_size: Annotated[float, Field(gt=0, le=10)] = 1e-4
    min_approx_improve: Annotated[float, Field(ge=0, le=schema.MAX_FLOAT)] = 1e-4
    min_approx_improve_frac: _Fraction = 0.01
    max_iterations: Annotated[int, Field(ge=1, le=1000)] = 50
    trust_shrink_ratio: Annotated[float, Field(gt=0, lt=1)] = 0.1
    trust_expand_ratio: Annotated[float, Field(ge=1, le=100)] = 1.5
    cnt_tolerance: Annotated[float, Field(gt=0, le=1)] = 1e-4
    max_merit_coeff_increases: Annotated[int, Field(ge=0, le=20)] = 5
    merit_coeff_increase_ratio: Annotated[float, Field(gt=1, le=1000)] = 10.0
    min_violation_decrease: _Fraction = 0.01
    initial_trust_box_size: Annotated[float, Field(gt=0, le=100)] = 0.1
    initial_merit_error_coeff: Annotated[float, Field(gt=0, le=1e6)] = 10.0
    max_time: Annotated[float, Field(gt=0, le=schema.MAX_TIME_LIMIT)] | None = None
    qp_solver: Annotated[str, Field(max_length=schema.MAX_NAME)] = DEFAULT_SOLVER

    @classmethod
    def trajopt(cls, **changes) -> SQPParameters:
        """TrajOpt's defaults exactly (both measured stopping rules disabled), with ``changes``."""
        return cls(**{"min_approx_improve_frac": -np.inf, "min_violation_decrease": -np.inf, **changes})


class OptStatus(str, Enum):
    CONVERGED = "converged"  # the model predicts no improvement and every constraint holds
    PENALTY_LIMIT = "penalty_limit"  # μ was raised the maximum number of times; constraints still fail
    ITERATION_LIMIT = "iteration_limit"
    TIME_LIMIT = "time_limit"
    FAILED = "failed"  # a QP could not be solved (its solver's status is the last history record's qp_status)
    NOT_OPTIMIZED = "not_optimized"  # no optimization ran: the initialization was validated as it was (the planner's sampled path)


@dataclass(frozen=True)
class IterationRecord:
    """One QP solve: the merit before, the model's and the true merit after, the trust box, accepted?"""

    iteration: int
    merit: float
    model_merit: float
    new_merit: float
    trust: float
    accepted: bool
    merit_coeff: float
    qp_status: str
    qp_iterations: int


@dataclass
class OptResult:
    """Outcome of :func:`optimize`.

    Attributes:
        Q: (T, n) final trajectory.
        status: an :class:`OptStatus`.
        iterations: QP solves; convexifications: linearizations.
        costs: each cost term's value by name; violations: each constraint's max violation by name.
        merit_coeff: final μ; history: one :class:`IterationRecord` per QP solve; time: [s].
    """

    Q: np.ndarray
    status: OptStatus
    iterations: int
    convexifications: int
    costs: dict[str, float]
    violations: dict[str, float]
    merit_coeff: float
    history: list[IterationRecord] = field(default_factory=list)
    time: float = 0.0
    cnt_tolerance: float = SQPParameters.cnt_tolerance

    @property
    def feasible(self) -> bool:
        """Every constraint within the run's ``cnt_tolerance``."""
        return all(v <= self.cnt_tolerance for v in self.violations.values())


class TrajectoryProblem:
    """Variables, bounds and terms of one trajectory optimization.

    Args:
        layout: the (T, n) variable layout.
        lower, upper: (T, n) bounds (joint limits; equal for fixed waypoints such as the start).
        terms: cost and constraint terms (each has ``name``, ``mode``, ``value(Q)``, ``convex(Q)``).
    """

    def __init__(self, layout: Layout, lower: np.ndarray, upper: np.ndarray, terms: list):
        self.layout = layout
        self.lower, self.upper = lower.ravel().copy(), upper.ravel().copy()
        self.terms = terms
        quads = [t for t in terms if hasattr(t, "P")]  # exactly quadratic: one convexification serves
        parts = [t.convex(np.zeros((layout.T, layout.n))) for t in quads]
        P = sum((c.P for c in parts), sp.csc_matrix((layout.size, layout.size)))
        q = sum((c.q for c in parts), np.zeros(layout.size))
        self.quadratic = Quadratic(sp.csc_matrix(P), q, float(sum(c.c for c in parts)))
        self.quadratic_upper = sp.triu(self.quadratic.P, format="coo")  # the QP's P block, built once
        self.quadratic_terms = quads
        self.row_terms = [t for t in terms if not hasattr(t, "P")]

    def merit(self, Q: np.ndarray, mu: float) -> float:
        total = sum(t.value(Q) for t in self.quadratic_terms)
        for t in self.row_terms:
            total += t.value(Q) * (mu if t.mode is Mode.CONSTRAINT else 1.0)
        return float(total)

    def max_violations(self, Q: np.ndarray) -> dict[str, float]:
        out = {}
        for t in self.row_terms:
            if t.mode is Mode.CONSTRAINT:
                v = t.violations(Q)
                out[t.name] = float(v.max()) if len(v) else 0.0
        return out

    def cost_values(self, Q: np.ndarray) -> dict[str, float]:
        out = {t.name: t.value(Q) for t in self.quadratic_terms}
        out.update({t.name: t.value(Q) for t in self.row_terms if t.mode is Mode.COST})
        return out


def optimize(
    problem: TrajectoryProblem,
    Q0: np.ndarray,
    params: SQPParameters | None = None,
    callback: Callable[[np.ndarray, IterationRecord], None] | None = None,
) -> OptResult:
    """Run the penalty SQP from Q0 (T, n); every iterate stays within the bounds."""
    p = params or SQPParameters()
    check_solver(p.qp_solver)
    t0 = time.perf_counter()
    L = problem.layout
    x = np.clip(Q0.ravel().astype(float), problem.lower, problem.upper)
    mu = p.initial_merit_error_coeff
    trust = p.initial_trust_box_size
    history: list[IterationRecord] = []
    iterations = convexifications = 0
    status = OptStatus.ITERATION_LIMIT
    previous = np.inf  # the largest violation at the end of the previous μ level
    for increase in range(p.max_merit_coeff_increases + 1):
        converged = False
        while iterations < p.max_iterations:
            if p.max_time is not None and time.perf_counter() - t0 > p.max_time:
                status = OptStatus.TIME_LIMIT
                break
            Q = x.reshape(L.T, L.n)
            rows = [(t.convex(Q), mu if t.mode is Mode.CONSTRAINT else 1.0) for t in problem.row_terms]
            qp = ConvexQP(x, problem.quadratic, rows, problem.lower, problem.upper, p.qp_solver, problem.quadratic_upper)
            convexifications += 1
            merit = problem.merit(Q, mu)
            accepted = False
            while trust >= p.min_trust_box_size and iterations < p.max_iterations:
                if p.max_time is not None and time.perf_counter() - t0 > p.max_time:
                    status = OptStatus.TIME_LIMIT  # (checked before each retry too: one QP can take long)
                    break
                sol = qp.solve(trust)
                iterations += 1
                if not sol.ok:  # never read as "no improvement predicted": that would be a convergence
                    history.append(IterationRecord(iterations, merit, np.nan, merit, trust, False, mu, sol.status, sol.iterations))
                    status = OptStatus.FAILED
                    break
                model_new = qp.model(sol.x)
                model_improve = merit - model_new
                if model_improve < p.min_approx_improve or model_improve < p.min_approx_improve_frac * abs(merit):
                    record = IterationRecord(iterations, merit, model_new, merit, trust, False, mu, sol.status, sol.iterations)
                    history.append(record)
                    converged = True
                    break
                new_merit = problem.merit(sol.x.reshape(L.T, L.n), mu)
                ratio = (merit - new_merit) / model_improve
                accepted = ratio > p.improve_ratio_threshold
                record = IterationRecord(iterations, merit, model_new, new_merit, trust, accepted, mu, sol.status, sol.iterations)
                history.append(record)
                if callback is not None:
                    callback(sol.x.reshape(L.T, L.n).copy(), record)
                if accepted:
                    x = sol.x
                    trust *= p.trust_expand_ratio
                    break
                trust *= p.trust_shrink_ratio
            if status in (OptStatus.FAILED, OptStatus.TIME_LIMIT):
                break
            if converged or trust < p.min_trust_box_size:
                converged = True
                break
        Q = x.reshape(L.T, L.n)
        if status in (OptStatus.TIME_LIMIT, OptStatus.FAILED):
            break
        violations = problem.max_violations(Q)
        if all(v <= p.cnt_tolerance for v in violations.values()):
            status = OptStatus.CONVERGED if converged else OptStatus.ITERATION_LIMIT
            break
        if not converged:
            status = OptStatus.ITERATION_LIMIT
            break
        worst = max(violations.values())
        if increase == p.max_merit_coeff_increases or worst > previous * (1.0 - p.min_violation_decrease):
            status = OptStatus.PENALTY_LIMIT
            break
        previous = worst
        mu *= p.merit_coeff_increase_ratio
        trust = max(trust, p.min_trust_box_size / p.trust_shrink_ratio * 1.5)
    Q = x.reshape(L.T, L.n).copy()
    return OptResult(
        Q,
        status,
        iterations,
        convexifications,
        problem.cost_values(Q),
        problem.max_violations(Q),
        mu,
        history,
        time.perf_counter() - t0,
        p.cnt_tolerance,
    )
