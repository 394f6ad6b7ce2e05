"""IK for several frames at once (each arm of a two-armed group its own target).

Each attempt solves every frame alone first (the compiled single-frame solver, from the same
seed), takes for each frame the joints that move it from its own solution (the first frame wins
on joints that move several, such as a torso), then polishes the combined configuration with
Levenberg–Marquardt on the stacked residual of all frames, within the joint limits. For arms on
separate branches the per-frame solutions already combine into an exact one, and the polish
only confirms it; shared joints are what the polish is for.
"""

from __future__ import annotations

import numpy as np

from armopt.ik.solvers import IKOptions, Method, PoseProblem


def combine(robot, problems: list[PoseProblem], frame_ids: list[int], method: Method, seed: np.ndarray) -> np.ndarray:
    """Each frame's own solution from ``seed``, on the joints that move that frame (first frame wins)."""
    q = seed.copy()
    for problem, fid in zip(reversed(problems), reversed(frame_ids)):
        j = int(robot.chain.frame_joint[fid])
        if j < 0:
            continue
        moves = robot.chain.ancestors[j]
        q[moves] = problem.solve(method, seed).q[moves]
    return q


def stacked(problems: list[PoseProblem], q: np.ndarray):
    """Residual (6k,), Jacobian (6k, n) and per-frame (position, orientation) error norms at q."""
    rs, Js, errs = [], [], []
    for p in problems:
        r, J, ep, er = p.evaluate(q)
        rs.append(r)
        Js.append(J)
        errs.append((float(np.linalg.norm(ep * (p.w[:3] > 0))), float(np.linalg.norm(er * (p.w[3:] > 0)))))
    return np.concatenate(rs), np.vstack(Js), errs


def polish(robot, problems: list[PoseProblem], q0: np.ndarray, options: IKOptions, max_iterations: int = 50):
    """LM on all frames' residuals from q0. Returns (q, converged, cost, max position error,
    max orientation error, iterations)."""
    lower, upper = robot.lower, robot.upper
    q = np.clip(q0, lower, upper)
    r, J, errs = stacked(problems, q)
    cost = float(r @ r)
    lam = options.lm_damping
    it = 0
    while it < max_iterations:
        it += 1
        if all(pe <= options.position_tolerance and oe <= options.orientation_tolerance for pe, oe in errs):
            break
        g = J.T @ r
        H = J.T @ J
        step = np.linalg.solve(H + lam * (np.diag(np.diag(H)) + 1e-9 * np.eye(len(q))), -g)
        q_new = np.clip(q + step, lower, upper)
        r_new, J_new, errs_new = stacked(problems, q_new)
        c_new = float(r_new @ r_new)
        if c_new < cost:
            q, r, J, errs, cost = q_new, r_new, J_new, errs_new, c_new
            lam = max(lam / 3.0, 1e-12)
        else:
            lam *= 4.0
            if lam > 1e8:
                break
    ok = all(pe <= options.position_tolerance and oe <= options.orientation_tolerance for pe, oe in errs)
    return q, ok, cost, max(e[0] for e in errs), max(e[1] for e in errs), it
