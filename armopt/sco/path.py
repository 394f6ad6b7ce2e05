"""Path constraint term: a frame's pose error within per-axis tolerances at every free waypoint."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from armopt.ik.solvers import IKOptions, PoseProblem
from armopt.ik.target import PoseTarget
from armopt.sco.terms import Layout, Mode, Penalty, Rows


class PathPoseTerm:
    """|eᵢ(q_t)| ≤ tolᵢ for each finite component i of the pose error (position R_t⁻¹(p − p_t),
    orientation log(R_t⁻¹ R); target frame) at each waypoint t in ``waypoints``, linearized through
    the frame Jacobian like :class:`armopt.sco.PoseGoalTerm`: rows ±(e₀ + J δq) − tol ≤ 0, hinge.

    Args:
        layout: the variables' :class:`Layout`.
        robot: an :class:`armopt.Robot`.
        frame_id: the constrained frame's id (``robot.frame_id(name)``).
        targets: one 4×4 target pose for every waypoint, or a single one for all, (T_w, 4, 4) or (4, 4).
        tolerance: (6,) per-component tolerances [m, m, m, rad, rad, rad]; ``inf`` frees a component.
        waypoints: indices of the constrained waypoints (fixed ones, like the start, are left out).
        coeff: penalty coefficient [1/m or 1/rad]; mode: :class:`Mode`.
    """

    name = "path_pose"

    def __init__(
        self,
        layout: Layout,
        robot,
        frame_id: int,
        targets: np.ndarray,
        tolerance: np.ndarray,
        waypoints,
        coeff: float = 10.0,
        mode: Mode = Mode.CONSTRAINT,
        name: str | None = None,
    ):
        self.layout, self.coeff, self.mode = layout, coeff, mode
        if name is not None:
            self.name = name
        self.waypoints = np.asarray(list(waypoints), dtype=np.int64)
        targets = np.asarray(targets, dtype=float)
        if targets.ndim == 2:
            targets = np.broadcast_to(targets, (len(self.waypoints), 4, 4))
        opts = IKOptions()
        self.problems = [PoseProblem(robot, frame_id, PoseTarget(np.ascontiguousarray(T), np.ones(6)), opts) for T in targets]
        self.mask = np.isfinite(np.asarray(tolerance, dtype=float))
        self.tol = np.asarray(tolerance, dtype=float)[self.mask]

    def errors(self, Q: np.ndarray) -> np.ndarray:
        """(W, C) signed error components (the finite ones) at the constrained waypoints."""
        return np.array([p.evaluate(Q[t], jacobian=False)[0][self.mask] for p, t in zip(self.problems, self.waypoints)]).reshape(
            len(self.waypoints), -1
        )

    def violations(self, Q: np.ndarray) -> np.ndarray:
        return np.maximum(np.abs(self.errors(Q)) - self.tol, 0.0).ravel()

    def value(self, Q: np.ndarray) -> float:
        return float(self.coeff * self.violations(Q).sum())

    def convex(self, Q: np.ndarray) -> Rows:
        n, C = self.layout.n, len(self.tol)
        W = len(self.waypoints)
        if W == 0 or C == 0:
            return Rows(sp.csr_matrix((0, self.layout.size)), np.zeros(0), np.zeros(0), Penalty.HINGE)
        r_all, J_all = np.empty((W, C)), np.empty((W, C, n))
        for k, (p, t) in enumerate(zip(self.problems, self.waypoints)):
            r, J, _, _ = p.evaluate(Q[t])
            r_all[k], J_all[k] = r[self.mask], J[self.mask]
        # Rows: for waypoint k, component c: +e (row 2(kC + c)) and −e (row 2(kC + c) + 1).
        m = W * C
        vals = np.stack([J_all.reshape(m, n), -J_all.reshape(m, n)], axis=1).reshape(2 * m, n)
        cols = np.repeat(self.layout.index(self.waypoints[:, None], np.arange(n)[None]), 2 * C, axis=0)
        rows = np.repeat(np.arange(2 * m), n)
        G = sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(2 * m, self.layout.size))
        e = r_all.ravel()
        t = np.tile(self.tol, W)
        g0 = np.stack([e - t, -e - t], axis=1).ravel()
        return Rows(G, g0, np.full(2 * m, self.coeff), Penalty.HINGE)
