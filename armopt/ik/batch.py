"""Many IK targets at once: Levenberg–Marquardt vectorized across targets in numpy."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from armopt._validate import as_float_array
from armopt.errors import InvalidInputError
from armopt.ik.seeds import seed_table
from armopt.ik.solvers import IKOptions
from armopt.ik.target import masked_errors, pose_errors, residual_and_jacobian

#: Stored configurations tried as seeds per target before random ones.
NEAREST_SEEDS = 16
#: Rows left over when the batch hands them to the single-target solver: below this a batch
#: iteration (~0.45 ms of numpy overhead) costs more than that many single LM iterations (~28 µs each).
TAIL_ROWS = 8
#: LM iterations one seed gets in a batch before that row moves on to its next seed.
BATCH_SEED_ITERATIONS = 15


@dataclass
class BatchIKResult:
    """Outcome of :func:`solve_batch`, one row per target.

    Attributes:
        q: (k, n) solutions (the best configuration found where ``success`` is False), within limits.
        success: (k,) converged within the tolerances.
        position_error: (k,) [m]; orientation_error: (k,) [rad].
        iterations: (k,) LM iterations spent on each target over all its seeds.
        time: wall time [s].
    """

    q: np.ndarray
    success: np.ndarray
    position_error: np.ndarray
    orientation_error: np.ndarray
    iterations: np.ndarray
    time: float

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.success)) if len(self.success) else 1.0


def solve_batch(
    robot,
    targets,
    frame: str | None = None,
    *,
    seeds=None,
    weights=None,
    options: IKOptions | None = None,
    rng: np.random.Generator | int | None = 0,
    max_seeds: int = 50,
) -> BatchIKResult:
    """Solve IK for every target in ``targets`` (k, 4, 4) at ``frame``.

    All targets advance together: one batched FK + Jacobian (numpy, serial chain) and one batched
    n×n solve per iteration. Each target starts at the stored configuration nearest its pose; one
    that stalls moves on to its next seed (next-nearest, then random), up to ``max_seeds`` seeds.

    Args:
        seeds: (k, n) or (n,) first seeds (default: the middle of the limits).
        weights: (6,) or (k, 6) residual weights (see :class:`armopt.ik.PoseTarget`).

    Raises:
        InvalidInputError: targets not (k, 4, 4) rigid transforms, or bad seeds/weights.
    """
    t0 = time.perf_counter()
    opts = options or IKOptions()
    Tt = as_float_array(targets, "targets", (None, 4, 4))
    R = Tt[:, :3, :3]
    if not np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-6) or np.any(np.linalg.det(R) < 0):
        raise InvalidInputError("targets must be rigid transforms (orthonormal rotations with det +1)")
    k, n = len(Tt), robot.n
    fid = robot.frame_id(frame)
    W = np.broadcast_to(
        np.ones(6) if weights is None else as_float_array(weights, "weights", (6,) if np.ndim(weights) == 1 else (k, 6)), (k, 6)
    )
    if seeds is None:
        near = seed_table(robot, fid).nearest(Tt, k=NEAREST_SEEDS)  # (k, s, n)
        Q = near[:, 0].copy()
    else:
        S = robot.check_configuration(seeds, "seeds")
        Q = np.tile(S, (k, 1)) if S.ndim == 1 else S.copy()
        if Q.shape != (k, n):
            raise InvalidInputError(f"seeds must be ({robot.n},) or ({k}, {robot.n}); got {np.shape(seeds)}")
        near = Q[:, None]
    Q = np.clip(Q, robot.lower, robot.upper)
    gen = np.random.default_rng(rng)
    q, success, cost, iterations = _lm(robot, fid, Q, Tt, W, opts, near, gen, max_seeds)
    # The last few hard rows: per-row solves cost ~25 µs an iteration, a batch iteration ~0.5 ms.
    from armopt.ik import solve_ik

    for i in np.flatnonzero(~success):
        single = solve_ik(robot, Tt[i], frame, q0=q[i], weights=W[i], options=opts, rng=gen)
        iterations[i] += single.iterations
        if single.success:
            q[i], success[i] = single.q, True
    T = robot.chain.frame_poses(q, np.array([fid]))[:, 0]
    ep, er = pose_errors(T, Tt)
    pe, oe = masked_errors(ep, er, W)
    return BatchIKResult(q, success, pe, oe, iterations, time.perf_counter() - t0)


def _evaluate(robot, fid, Q, Tt, W):
    chain = robot.chain
    Tj = chain.joint_poses(Q)
    T = chain.frame_poses(Q, np.array([fid]), Tj)[:, 0]
    J = chain.point_jacobian(Tj, chain.frame_joint[fid], T[:, :3, 3])
    r, Jr = residual_and_jacobian(T, J, Tt, W)
    ep, er = r[:, :3] / np.where(W[:, :3] > 0, W[:, :3], 1.0), r[:, 3:] / np.where(W[:, 3:] > 0, W[:, 3:], 1.0)
    return r, Jr, ep, er


def _lm(robot, fid, Q, Tt, W, opts: IKOptions, near, gen, max_seeds: int):
    """LM on all rows at once. A row that stalls (λ too large) or spends ``BATCH_SEED_ITERATIONS``
    on one seed restarts at once from its next seed (nearest stored ones, then random), so the batch
    stays full instead of waiting on a few slow rows."""
    m, n = Q.shape
    r, J, ep, er = _evaluate(robot, fid, Q, Tt, W)
    cost = np.einsum("ij,ij->i", r, r)
    best_q, best_cost = Q.copy(), cost.copy()
    lam = np.full(m, opts.lm_damping)
    its = np.zeros(m, dtype=np.int64)
    seed_its = np.zeros(m, dtype=np.int64)
    seeds_used = np.ones(m, dtype=np.int64)
    conv = np.zeros(m, dtype=bool)
    eye = np.eye(n)
    for _ in range((opts.max_iterations or BATCH_SEED_ITERATIONS) * max_seeds):
        pe, oe = masked_errors(ep, er, W)
        conv = (pe <= opts.position_tolerance) & (oe <= opts.orientation_tolerance)
        exhausted = seeds_used > max_seeds
        act = np.flatnonzero(~conv & ~exhausted)
        if len(act) <= TAIL_ROWS:
            break  # the rest go to the single-target solver
        Ja, ra, Qa = J[act], r[act], Q[act]
        H = np.swapaxes(Ja, 1, 2) @ Ja + lam[act, None, None] * eye
        g = np.einsum("kij,ki->kj", Ja, ra)
        dq = -np.linalg.solve(H, g[..., None])[..., 0]
        # Active set, as in the single solver: hold joints that a step would push past their limit.
        blocked = ((Qa <= robot.lower + 1e-12) & (dq < 0)) | ((Qa >= robot.upper - 1e-12) & (dq > 0))
        rows = np.flatnonzero(blocked.any(axis=1))
        if len(rows):
            Jb = Ja[rows] * ~blocked[rows, None, :]
            Hb = np.swapaxes(Jb, 1, 2) @ Jb + lam[act[rows], None, None] * eye
            dq[rows] = -np.linalg.solve(Hb, np.einsum("kij,ki->kj", Jb, ra[rows])[..., None])[..., 0]
            dq[rows] *= ~blocked[rows]
        Qn = np.clip(Qa + dq, robot.lower, robot.upper)
        rn, Jn, epn, ern = _evaluate(robot, fid, Qn, Tt[act], W[act])
        cn = np.einsum("ij,ij->i", rn, rn)
        its[act] += 1
        seed_its[act] += 1
        better = cn < cost[act]
        acc = act[better]
        Q[acc], r[acc], J[acc], ep[acc], er[acc], cost[acc] = Qn[better], rn[better], Jn[better], epn[better], ern[better], cn[better]
        lam[acc] = np.maximum(lam[acc] / 3.0, 1e-12)
        lam[act[~better]] *= 4.0
        improved = cost < best_cost
        best_q[improved], best_cost[improved] = Q[improved], cost[improved]
        restart = act[(lam[act] > 1e6) | (seed_its[act] >= (opts.max_iterations or BATCH_SEED_ITERATIONS))]
        rp, ro = masked_errors(ep[restart], er[restart], W[restart])
        restart = restart[(rp > opts.position_tolerance) | (ro > opts.orientation_tolerance)]
        if len(restart):
            s = seeds_used[restart]
            fresh = gen.uniform(robot.lower, robot.upper, size=(len(restart), n))
            stored = s < near.shape[1]
            fresh[stored] = near[restart[stored], s[stored]]
            Q[restart] = fresh
            seeds_used[restart] += 1
            seed_its[restart] = 0
            lam[restart] = opts.lm_damping
            r[restart], J[restart], ep[restart], er[restart] = _evaluate(robot, fid, Q[restart], Tt[restart], W[restart])
            cost[restart] = np.einsum("ij,ij->i", r[restart], r[restart])
    pe, oe = masked_errors(ep, er, W)
    conv = (pe <= opts.position_tolerance) & (oe <= opts.orientation_tolerance)
    out = np.where(conv[:, None], Q, best_q)
    return out, conv, np.where(conv, cost, best_cost), its
