"""One convex subproblem of the SQP: the sparse QP over z = [x; slacks], solved by PIQP (or OSQP).

Building the QP is separate from solving it (as mink's ``build_ik``), so a test can inspect it.
Each hinge row g₀ + G (x − x₀) ≤ s gets one slack s ≥ 0 with cost w·s; each absolute-value row
gets one slack and two rows (±(g₀ + G (x − x₀)) ≤ s). The trust region is a box |x − x₀| ≤ Δ
intersected with the joint-limit bounds; changing Δ only changes the variable bounds, so the
solver's setup (PIQP's KKT structure and scaling, OSQP's factorization) is reused across the
trust-region loop of one convexification.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import piqp
import scipy.sparse as sp
from osqp.interface import OSQPException

from armopt.errors import InvalidInputError
from armopt.sco.terms import Penalty, Quadratic, Rows, penalty_value

#: OSQP settings: Tesseract's trajopt_sqp uses eps_abs 1e-4 / eps_rel 1e-6 with polish, adaptive
#: rho and warm start; here both tolerances are 1e-3 — on the Panda dev problems that halved plan
#: time with the same success. ADMM needs ~900 iterations on these LP-like QPs (a tail to 8000); at most
#: 400 are run, and the last iterate is used when they run out. That is safe by construction: the
#: SQP judges a step by the true merit against the convex model evaluated at the returned x (not
#: by OSQP's objective or slacks), and a poor step shrinks the trust region. Measured against 8000
#: (benchmarks/mbm.py, 8 waypoints): OSQP iterations −63 %, Panda dev joint goals 100 % both, paths
#: +2 %; Panda problems 11-100 (630, looked at for this choice, so no longer held out for the
#: Panda: README "Problem sets"): joint goals 100 → 99.7 %, pose goals 100 % both.
OSQP_SETTINGS = dict(eps_abs=1e-3, eps_rel=1e-3, polishing=True, adaptive_rho=True, warm_starting=True, verbose=False, max_iter=400)
#: QP backends with their own API here, setup reused across the trust-region loop: "piqp" and
#: "osqp"; any other solver ``qpsolvers`` has installed (e.g. "proxqp", "clarabel", "daqp",
#: "highs") goes through ``qpsolvers.solve_qp``, set up again for every solve.
NATIVE_SOLVERS = ("piqp", "osqp")
#: The SQP's QP backend. PIQP, a proximal interior-point method, solves these QPs exactly in ~15
#: iterations; OSQP's ADMM runs out of its 400 iterations on most of them (above). A QP PIQP does
#: not solve (numerical trouble: each is feasible by construction) is solved by OSQP instead.
#: Measured on the MotionBenchMaker dev problems of the four robots, side by side with OSQP in one run each
#: (benchmarks/qp_backends.py): the same successes (Fetch's move by a problem between runs with
#: either), half the CPU time per QP (Panda 2.95 → 1.45 ms, Baxter 5.8 → 3.1 ms), 5–16 % more QP
#: solves on Panda and UR5, and shorter motions: mean path −2 % (Panda) to −6 % (Baxter), mean
#: timed duration −1 % (UR5) to −14 % (Baxter).
DEFAULT_SOLVER = "piqp"
#: PIQP's settings: its defaults (eps_abs 1e-8, eps_rel 1e-9, max_iter 250), quiet.
PIQP_SETTINGS = dict(verbose=False)


def check_solver(name: object) -> str:
    """``name`` if it is "piqp", "osqp" or a backend ``qpsolvers`` has installed; otherwise InvalidInputError."""
    if name in NATIVE_SOLVERS:
        return str(name)
    import qpsolvers

    if not isinstance(name, str) or name not in qpsolvers.available_solvers:
        raise InvalidInputError(
            f"qp_solver must be 'piqp', 'osqp' or an installed qpsolvers backend {sorted(qpsolvers.available_solvers)}; got {name!r}"
        )
    return name


#: OSQP statuses whose iterate is a usable step: solved, or the last iterate of a budgeted run
#: (400 ADMM iterations; every step is judged by the true merit, see OSQP_SETTINGS).
USABLE_STATUSES = ("solved", "solved inaccurate", "maximum iterations reached")


@dataclass
class QPSolution:
    """A QP's solution: x (the start point when the solve failed), the solver's status, its
    iterations, and ``ok``: whether x is a solution (or a usable budgeted iterate) at all."""

    x: np.ndarray
    status: str
    iterations: int
    ok: bool = True


class ConvexQP:
    """The QP of one convexification at x₀.

    Args:
        x0: (N,) linearization point.
        quad: the summed quadratic costs.
        rows: (Rows, multiplier) pairs; each row's cost is multiplier × coeff × penalty.
        lower, upper: (N,) variable bounds (joint limits; equal where a variable is fixed).
    """

    def __init__(
        self,
        x0: np.ndarray,
        quad: Quadratic,
        rows: list[tuple[Rows, float]],
        lower: np.ndarray,
        upper: np.ndarray,
        solver: str = DEFAULT_SOLVER,
        P_upper: sp.coo_matrix | None = None,
    ):
        self.x0, self.quad, self.lower, self.upper = x0, quad, lower, upper
        self.solver = solver
        N = len(x0)
        self.rows = [(r, mult) for r, mult in rows if len(r)]
        # A NaN or inf in a linearization makes any backend's answer meaningless (OSQP refuses it,
        # others may return a "solved" point): such a QP fails before it reaches a solver.
        self.finite = bool(
            np.all(np.isfinite(quad.q))
            and np.all(np.isfinite(quad.P.data))
            and all(np.all(np.isfinite(r.G.data)) and np.all(np.isfinite(r.g0)) for r, _ in self.rows)
        )
        # A = [I_N 0; 0 I_M; G_k  −E_k ...] assembled from one set of COO triplets (E_k picks each
        # block's slacks; an ABS row block appears twice, as +G and −G, on the same slacks).
        blocks, ubs, weights = [], [], []
        n_slack = 0
        for r, mult in self.rows:
            m = len(r)
            rhs = r.G @ x0 - r.g0
            blocks.append((r.G, n_slack, m, 1.0, rhs))
            if r.penalty is Penalty.ABS:
                blocks.append((r.G, n_slack, m, -1.0, -rhs))
            weights.append(mult * r.coeff)
            n_slack += m
        M = n_slack
        ri, ci, vi = [np.arange(N + M)], [np.arange(N + M)], [np.ones(N + M)]
        row0 = N + M
        for G, offset, m, sign, rhs in blocks:
            Gc = G.tocoo()
            ri += [row0 + Gc.row, row0 + np.arange(m)]
            ci += [Gc.col, N + offset + np.arange(m)]
            vi += [sign * Gc.data, -np.ones(m)]
            ubs.append(rhs)
            row0 += m
        self.n_slack = M
        self.A = sp.csc_matrix((np.concatenate(vi), (np.concatenate(ri), np.concatenate(ci))), shape=(row0, N + M))
        self.u_rows = np.concatenate(ubs) if ubs else np.zeros(0)
        self.w = np.concatenate(weights) if weights else np.zeros(0)
        Pu = P_upper if P_upper is not None else sp.triu(quad.P, format="coo")
        self.P = sp.csc_matrix((Pu.data, (Pu.row, Pu.col)), shape=(N + M, N + M))
        self.c = np.concatenate([quad.q, self.w])
        self._osqp: osqp.OSQP | None = None
        self._piqp: piqp.SparseSolver | None = None

    def bounds(self, trust: float) -> tuple[np.ndarray, np.ndarray]:
        lo = np.maximum(self.lower, self.x0 - trust)
        hi = np.minimum(self.upper, self.x0 + trust)
        lo = np.minimum(lo, hi)  # a fixed variable outside the box stays fixed
        M = self.n_slack
        l = np.concatenate([lo, np.zeros(M), np.full(len(self.u_rows), -np.inf)])
        u = np.concatenate([hi, np.full(M, np.inf), self.u_rows])
        return l, u

    def solve(self, trust: float) -> QPSolution:
        if not self.finite:
            return QPSolution(self.x0.copy(), "non-finite QP data (NaN or inf in a linearization)", 0, ok=False)
        l, u = self.bounds(trust)
        if self.solver == "osqp":
            return self._solve_osqp(l, u)
        if self.solver != "piqp":
            return self._solve_qpsolvers(l, u)
        sol, x = self._solve_piqp(l, u)
        if sol.status == "solved":
            return sol
        # Every QP here is feasible by construction (each row has its own slack, the box is never
        # empty), so anything but "solved" is PIQP's numerical trouble: an infeasibility it reports
        # on steep rows (|G| ~ 1e3, its iterate then often nearly optimal), or an iteration limit
        # stalled at x0. OSQP solves the same QP, and of the two iterates the one with the lower
        # convex model is the step; a step the model does not improve on x0 is a failed QP (the SQP
        # would read it as "no improvement predicted", a convergence).
        fallback = self._solve_osqp(l, u)
        candidates = [(self.model(fallback.x), fallback.x, f"osqp {fallback.status}")] if fallback.ok else []
        if x is not None:
            candidates.append((self.model(x), x, f"piqp {sol.status}"))
        status = f"piqp: {sol.status}; osqp: {fallback.status}"
        if not candidates or min(c[0] for c in candidates) >= self.model(self.x0):
            return QPSolution(self.x0.copy(), status, sol.iterations, ok=False)
        _, best, label = min(candidates, key=lambda c: c[0])
        return QPSolution(best, f"{label} (of {status})", sol.iterations + fallback.iterations)

    def _solve_osqp(self, l: np.ndarray, u: np.ndarray) -> QPSolution:
        """OSQP, set up once (its factorization reused), then only l and u updated."""
        try:
            if self._osqp is None:
                # The built-in linear algebra, named: OSQP() alone probes for its CUDA and MKL modules
                # with a failing import on every construction (~0.4 ms, 4 % of a plan).
                self._osqp = osqp.OSQP(algebra="builtin")
                self._osqp.setup(self.P, self.c, self.A, l, u, **OSQP_SETTINGS)
            else:
                self._osqp.update(l=l, u=u)  # pass both: OSQP 1.1 drops a lone u after P/A updates
            res = self._osqp.solve(raise_error=False)  # the status is read below (unnamed, OSQP warns on every solve)
        except (ValueError, OSQPException) as exc:  # OSQP refuses the data (NaN in a linearization, ...)
            return QPSolution(self.x0.copy(), f"setup failed: {exc}", 0, ok=False)
        x = res.x[: len(self.x0)] if res.x is not None else None
        status = str(res.info.status)
        if x is None or not np.all(np.isfinite(x)) or status not in USABLE_STATUSES:
            return QPSolution(self.x0.copy(), status, int(res.info.iter), ok=False)
        return QPSolution(np.clip(x, np.minimum(l[: len(x)], u[: len(x)]), u[: len(x)]), status, int(res.info.iter))

    def _solve_piqp(self, l: np.ndarray, u: np.ndarray) -> tuple[QPSolution, np.ndarray | None]:
        """PIQP's sparse solver: min ½zᵀPz + cᵀz, G z ≤ h (the rows below A's identity block),
        l ≤ z ≤ u; set up once, then only the variable bounds change with the trust region. (PIQP
        reads P's upper triangle, which is what P holds. It reports bad data on stderr rather than
        raising; the shapes here are consistent by construction.) Returns the solution and, also
        when it is not "solved", PIQP's last iterate within the bounds (None if not finite)."""
        nz, n = self.A.shape[1], len(self.x0)
        solver = self._piqp
        try:
            if solver is None:
                solver = piqp.SparseSolver()
                for key, value in PIQP_SETTINGS.items():
                    setattr(solver.settings, key, value)
                solver.setup(self.P, self.c, None, None, self.A[nz:].tocsc(), None, u[nz:], l[:nz], u[:nz])
                self._piqp = solver
            else:
                solver.update(x_l=l[:nz], x_u=u[:nz])
            status = solver.solve()
        except (ValueError, TypeError, RuntimeError) as exc:
            return QPSolution(self.x0.copy(), f"setup failed: {exc}", 0, ok=False), None
        name = status.name.removeprefix("PIQP_").lower().replace("_", " ")
        iterations = int(solver.result.info.iter)
        x = np.asarray(solver.result.x)[:n]
        if not np.all(np.isfinite(x)):
            return QPSolution(self.x0.copy(), name, iterations, ok=False), None
        x = np.clip(x, np.minimum(l[:n], u[:n]), u[:n])
        return QPSolution(x, name, iterations, ok=status == piqp.PIQP_SOLVED), x

    def _solve_qpsolvers(self, l: np.ndarray, u: np.ndarray) -> QPSolution:
        import qpsolvers

        nz = self.A.shape[1]
        G = self.A[nz:]  # rows below the identity block: G z ≤ h
        P = (self.P + sp.triu(self.P, k=1).T).tocsc()
        dense = self.solver in ("daqp", "quadprog", "qpoases")
        args = (P.toarray(), self.c, G.toarray()) if dense else (P, self.c, G.tocsc())
        try:
            z = qpsolvers.solve_qp(*args, u[nz:], lb=l[:nz], ub=u[:nz], solver=self.solver)
        except (ValueError, qpsolvers.exceptions.QPError) as exc:
            return QPSolution(self.x0.copy(), f"failed: {exc}", 0, ok=False)
        n = len(self.x0)
        if z is None or not np.all(np.isfinite(z[:n])):
            return QPSolution(self.x0.copy(), "failed", 0, ok=False)
        return QPSolution(np.clip(z[:n], np.minimum(l[:n], u[:n]), u[:n]), "solved", 0)

    def model(self, x: np.ndarray) -> float:
        """The convex model's objective at x (penalties on the linearized rows, no slacks)."""
        value = 0.5 * float(x @ (self.quad.P @ x)) + float(self.quad.q @ x) + self.quad.c
        dx = x - self.x0
        for r, mult in self.rows:
            value += float(mult * (r.coeff @ penalty_value(r.g0 + r.G @ dx, r.penalty)))
        return value
