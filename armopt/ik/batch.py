"""Many IK targets at once: Levenberg–Marquardt over the whole batch in one compiled loop."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from armopt import kernels
from armopt._validate import as_float_array
from armopt.errors import InvalidInputError
from armopt.ik.seeds import seed_table
from armopt.ik.solvers import IKOptions

#: Stored configurations tried as seeds per target before random ones. Only the nearest is looked
#: up for every target; the others only for the few targets it does not solve.
NEAREST_SEEDS = 16
#: LM iterations one seed gets in a batch before that row moves on to its next seed (measured on
#: 1000 random Panda targets: 15 left 2 unsolved after 50 seeds, 20 none, at the same speed).
BATCH_SEED_ITERATIONS = 20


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

    Every target runs the single-target LM (:mod:`armopt.kernels`) from its seeds in turn: first
    the stored configuration nearest its pose (or ``seeds``); a target that seed does not solve
    then gets the next-nearest stored ones, then random ones, up to ``max_seeds`` seeds in all.

    Args:
        seeds: (k, n) or (n,) first seeds (default: the stored configuration nearest each target).
        weights: (6,) or (k, 6) residual weights (see :class:`armopt.ik.PoseTarget`).
        max_seeds: seeds per target at most (≥ 1).

    Raises:
        InvalidInputError: targets not (k, 4, 4) rigid transforms, or bad seeds/weights.
    """
    t0 = time.perf_counter()
    opts = options or IKOptions()
    Tt = np.ascontiguousarray(as_float_array(targets, "targets", (None, 4, 4)))
    R = Tt[:, :3, :3]
    if not np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-6) or np.any(np.linalg.det(R) < 0):
        raise InvalidInputError("targets must be rigid transforms (orthonormal rotations with det +1)")
    if not isinstance(max_seeds, int) or max_seeds < 1:
        raise InvalidInputError(f"max_seeds must be a positive integer; got {max_seeds!r}")
    k, n = len(Tt), robot.n
    fid = robot.frame_id(frame)
    W = np.ascontiguousarray(
        np.broadcast_to(
            np.ones(6) if weights is None else as_float_array(weights, "weights", (6,) if np.ndim(weights) == 1 else (k, 6)), (k, 6)
        )
    )
    table = seed_table(robot, fid)
    if seeds is None:
        first = table.nearest(Tt, k=1)[:, 0]
    else:
        S = robot.check_configuration(seeds, "seeds")
        first = np.tile(S, (k, 1)) if S.ndim == 1 else S
        if first.shape != (k, n):
            raise InvalidInputError(f"seeds must be ({robot.n},) or ({k}, {robot.n}); got {np.shape(seeds)}")
    run = _Runner(robot, fid, Tt, W, opts)
    out = run(np.arange(k), first[:, None])
    q, success, pe, oe, iterations, cost = out
    # The targets the first seed did not solve: the next stored seeds, then random ones.
    todo = np.flatnonzero(~success)
    budget = max_seeds - 1
    if len(todo) and budget > 0:
        stored = table.nearest(Tt[todo], k=min(NEAREST_SEEDS, budget + 1))[:, 1:]
        gen = np.random.default_rng(rng)
        extra = gen.uniform(robot.lower, robot.upper, size=(len(todo), budget - stored.shape[1], n))
        spent = iterations[todo].copy()
        more = run(todo, np.concatenate([stored, extra], axis=1))
        better = more[1] | (more[5] < cost[todo])
        for arr, new in zip(out, more):
            arr[todo[better]] = new[better]
        iterations[todo] = spent + more[4]
    return BatchIKResult(q, success, pe, oe, iterations, time.perf_counter() - t0)


class _Runner:
    """Calls the compiled batch LM for some rows of the batch, each with its own seeds."""

    def __init__(self, robot, fid: int, Tt: np.ndarray, W: np.ndarray, opts: IKOptions):
        chain = robot.chain
        self.chain, self.fj, self.Fp = chain.kernel_arrays, int(chain.frame_joint[fid]), np.ascontiguousarray(chain.frame_placement[fid])
        self.Tt, self.W, self.opts, self.n = Tt, W, opts, robot.n
        self.lower, self.upper = np.ascontiguousarray(robot.lower), np.ascontiguousarray(robot.upper)

    def __call__(self, rows: np.ndarray, seeds: np.ndarray):
        m, o = len(rows), self.opts
        Q, conv, cost = np.empty((m, self.n)), np.empty(m, dtype=np.bool_), np.empty(m)
        pe, oe, its = np.empty(m), np.empty(m), np.empty(m, dtype=np.int64)
        kernels.lm_batch(
            np.ascontiguousarray(seeds, dtype=float),
            seeds.shape[1],
            self.chain,
            self.fj,
            self.Fp,
            np.ascontiguousarray(self.Tt[rows]),
            np.ascontiguousarray(self.W[rows]),
            self.lower,
            self.upper,
            o.position_tolerance,
            o.orientation_tolerance,
            o.lm_damping,
            o.max_iterations or BATCH_SEED_ITERATIONS,
            Q,
            conv,
            cost,
            pe,
            oe,
            its,
        )
        return Q, conv, pe, oe, its, cost
