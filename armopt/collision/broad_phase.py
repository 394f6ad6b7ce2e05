"""Broad phase: lower bounds on every body–obstacle and body–body distance from the bodies'
bounding spheres (compiled, :mod:`armopt.kernels.collision`). Pairs whose bound exceeds the query
distance are never passed to the narrow phase."""

from __future__ import annotations

import numpy as np

from armopt.collision.model import CollisionModel
from armopt.collision.obstacles import ObstacleSet
from armopt.kernels import collision as ck


def sphere_bounds(model: CollisionModel, obstacles: ObstacleSet, T: np.ndarray, cutoff: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Lower bounds at body poses T (K, L, 4, 4): (K, L, O) to the obstacles and (K, P) between
    the model's self pairs. Bounds beyond ``cutoff`` [m] may come from coarser spheres (a body's,
    or its link's, enclosing sphere: cheaper, still lower bounds above the cutoff)."""
    T = np.ascontiguousarray(T)
    K, L = T.shape[:2]
    d_obs = np.empty((K, L, len(obstacles)))
    d_self = np.empty((K, len(model.self_pairs)))
    ck.sphere_bounds(T, model.sphere_centers, model.sphere_radii, model.tree, obstacles.arrays, float(cutoff), d_obs, d_self)
    return d_obs, d_self


def swept_bounds(model: CollisionModel, obstacles: ObstacleSet, T: np.ndarray, cutoff: float = np.inf) -> np.ndarray:
    """Lower bounds (K − 1, L, O) of the distance from each body's swept hull between consecutive
    poses T (K, L, 4, 4) to each obstacle (coarser beyond ``cutoff`` [m], as :func:`sphere_bounds`)."""
    T = np.ascontiguousarray(T)
    K, L = T.shape[:2]
    d_obs = np.empty((max(K - 1, 0), L, len(obstacles)))
    ck.swept_sphere_bounds(T, model.sphere_centers, model.sphere_radii, model.tree, obstacles.arrays, float(cutoff), d_obs)
    return d_obs


def point_distances(obstacles: ObstacleSet, P: np.ndarray) -> np.ndarray:
    """Signed distances (N, O) from world points P (N, 3) to every obstacle [m]: the closed forms
    the bounds are built from (exact for primitives; for a mesh, to its bounding sphere)."""
    P = np.ascontiguousarray(P, dtype=float).reshape(-1, 3)
    out = np.empty((len(P), len(obstacles)))
    ck.point_distances(P, obstacles.arrays, out)
    return out
