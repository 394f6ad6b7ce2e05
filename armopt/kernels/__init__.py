"""armopt's compiled inner loops (numba), one module per domain:

* :mod:`armopt.kernels.kinematics` — forward kinematics (:class:`ChainArrays`), armopt's only FK;
* :mod:`armopt.kernels.ik` — the IK residual, its Jacobian and the per-seed / batched solvers;
* :mod:`armopt.kernels.collision` — the collision checker's sphere bounds and continuous-check probes;
* :mod:`armopt.kernels.timing` — the spline timing's fit.

Arguments that belong together travel as NamedTuples of arrays (:class:`ChainArrays`,
:class:`~armopt.kernels.collision.LinkArrays`, …), read by name inside the kernels. numba's on-disk
cache is kept consistent across the modules by :mod:`armopt.kernels._jit`. Only the first import on
a machine pays the compilation (~15 s); :func:`warm_up` triggers it.
"""

from __future__ import annotations

import numpy as np

from armopt.kernels.collision import (
    LinkArrays,
    MotionArrays,
    ObstacleArrays,
    ProbeOutput,
    SphereTree,
    body_step,
    near_entries,
    point_distances,
    probe_bounds,
    refine_candidates,
    sphere_bounds,
    step_radii,
    support_points,
    swept_sphere_bounds,
    winding_number,
)
from armopt.kernels.ik import GAUSS_NEWTON, GRADIENT, LM, evaluate, lm_batch, solve_seed
from armopt.kernels.kinematics import ChainArrays, frame_poses, joint_poses, normal_jacobians, point_jacobian
from armopt.kernels.timing import jerk_parts, piece_ratios, rest_spline_coefficients, spline_coefficients, spline_fit

__all__ = [
    "GAUSS_NEWTON",
    "GRADIENT",
    "LM",
    "ChainArrays",
    "LinkArrays",
    "MotionArrays",
    "ObstacleArrays",
    "ProbeOutput",
    "SphereTree",
    "body_step",
    "evaluate",
    "frame_poses",
    "jerk_parts",
    "joint_poses",
    "lm_batch",
    "near_entries",
    "piece_ratios",
    "point_distances",
    "normal_jacobians",
    "point_jacobian",
    "probe_bounds",
    "refine_candidates",
    "solve_seed",
    "sphere_bounds",
    "rest_spline_coefficients",
    "spline_coefficients",
    "spline_fit",
    "step_radii",
    "support_points",
    "swept_sphere_bounds",
    "warm_up",
    "winding_number",
]


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel for the argument types armopt passes, on
    a one-joint chain, so that the first real solve does not pay for it (the service calls this in
    each worker at start)."""
    chain = ChainArrays(
        np.array([-1], dtype=np.int64),
        np.eye(3)[None].copy(),
        np.zeros((1, 3, 3)),
        np.zeros((1, 3, 3)),
        np.zeros((1, 3)),
        np.zeros((1, 3)),
        np.array([[0.0, 0.0, 1.0]]),
        np.array([True]),
        np.array([[True]]),
    )
    q, lo, hi, w = np.zeros(1), np.full(1, -1.0), np.ones(1), np.ones(6)
    Fp, RtT, pt = np.eye(4), np.eye(3), np.zeros(3)
    R, p, r, J, ep, er = np.empty((1, 3, 3)), np.empty((1, 3)), np.empty(6), np.empty((6, 1)), np.empty(3), np.empty(3)
    evaluate(q, chain, 0, Fp, RtT, pt, w, True, R, p, r, J, ep, er)
    for method in (LM, GAUSS_NEWTON, GRADIENT):
        solve_seed(method, q, chain, 0, Fp, RtT, pt, w, lo, hi, 1e-4, 1e-3, 1e-3, 0.5, 2, np.empty(0))
    Q, conv, cost, pe, oe, its = (
        np.empty((1, 1)),
        np.empty(1, dtype=np.bool_),
        np.empty(1),
        np.empty(1),
        np.empty(1),
        np.empty(1, dtype=np.int64),
    )
    lm_batch(np.zeros((1, 1, 1)), 1, chain, 0, Fp, np.eye(4)[None], w[None], lo, hi, 1e-4, 1e-3, 1e-3, 2, Q, conv, cost, pe, oe, its)
    W2, hh, cc = np.array([[0.0], [1.0]]), np.ones(1), np.empty((1, 4, 1))
    spline_fit(W2, False, np.zeros((2, 1), dtype=np.bool_), np.ones(1), np.ones(1), np.ones(1), hh, 1, 0.6, cc)
    W3 = np.array([[0.0], [1.0], [0.5]])
    for cuts in (np.array([0, 1, 2]), np.array([0, 2])):  # straight S-curves, the rest spline
        jerk_parts(W3, cuts, np.ones(1), np.ones(1), np.ones(1), 2, 2, 0.6)
    joint_poses(np.zeros((1, 1)), chain, np.empty((1, 1, 4, 4)))
    frame_poses(np.zeros((1, 1)), chain, np.zeros(1, dtype=np.int64), np.eye(4)[None], np.empty((1, 1, 4, 4)))
    point_jacobian(np.tile(np.eye(4), (1, 1, 1, 1)), chain, 0, np.zeros((1, 3)), np.empty((1, 6, 1)))
    zero = np.zeros(1, dtype=np.int64)
    normal_jacobians(np.tile(np.eye(4), (1, 1, 1, 1)), chain, zero, zero, np.zeros((1, 3)), np.ones((1, 3)), np.empty((1, 1)))
    one = np.ones((1, 1))
    links = LinkArrays(chain, np.zeros(1, dtype=np.int64), np.eye(4)[None], np.zeros((1, 1, 3)), one)
    obstacles = ObstacleArrays(np.eye(3)[None], np.zeros((1, 3)), np.zeros(1, dtype=np.int64), np.ones((1, 4)))
    no_pairs = np.zeros((0, 2), dtype=np.int64)
    motion = MotionArrays(no_pairs, one, one, np.zeros((1, 1)))
    out = ProbeOutput(np.empty((1, 1, 4, 4)), np.empty((1, 1, 1)), np.empty((1, 0)), np.empty((1, 1)), np.empty((1, 1)))
    tree = SphereTree(np.ones((1, 4)), np.ones((1, 4)), no_pairs, np.zeros(0, dtype=np.int64), np.zeros(1, dtype=np.int64))
    probe_bounds(np.zeros((1, 1)), one, links, tree, obstacles, motion, 0.15, out)
    T = np.tile(np.eye(4), (2, 1, 1, 1))
    sphere_bounds(T, links.sphere_centers, one, tree, obstacles, 0.05, np.empty((2, 1, 1)), np.empty((2, 0)))
    swept_sphere_bounds(T, links.sphere_centers, one, tree, obstacles, 0.05, np.empty((1, 1, 1)))
    point_distances(np.zeros((1, 3)), obstacles, np.empty((1, 1)))
    idx = np.zeros(1, dtype=np.int64)
    step_radii(np.ones((1, 1, 1)), np.ones((1, 0)), idx, one, np.ones((1, 0)), one, one, 1e-4, np.empty(1), np.empty(1))
    support_points(T, np.zeros((1, 3)), np.array([0, 1]), idx, idx, np.ones((1, 3)), np.empty((1, 3)), np.empty((1, 3)))
    near_entries(np.ones((1, 1, 1)), np.ones((1, 0)), 0.05, 1e-4, 24)
    refine_candidates(np.ones((1, 1, 1)), np.ones((1, 0)), one, np.ones((1, 0)), one, one, 1e-4, 0.05)
    body_step(0.1, 1.0, 1.0, 1.0)
    winding_number(np.eye(3), np.array([[0, 1, 2]], dtype=np.int64), np.zeros(3))
