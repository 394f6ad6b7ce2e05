"""The pose residual and its Jacobian, shared by every IK solver.

For a target ``T_world_target`` at a frame f, with R_t, p_t the target's rotation and position:

.. math::  r(q) = w ⊙ [R_tᵀ (p_f(q) − p_t);\\; \\log(R_tᵀ R_f(q))]

Both errors are expressed in the target frame, so a weight of 0 on a component frees it: weights
``(1, 1, 1, 0, 0, 0)`` make a position-only target, ``(1, 1, 1, 1, 1, 0)`` leaves the rotation
about the target's z axis (the tool axis) free (to first order).

The Jacobian is exact: J = w ⊙ [R_tᵀ J_v;\\; J_l⁻¹(e) R_tᵀ J_ω], with J_l⁻¹ the inverse left Jacobian
of SO(3) at the orientation error e.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armopt._validate import as_float_array
from armopt.errors import InvalidInputError
from armopt.transforms import as_transform, pose_to_matrix, so3_log


@dataclass(frozen=True)
class PoseTarget:
    """Where a frame should be.

    Attributes:
        T_world_target: 4×4 target pose.
        weights: (6,) weights of the position (x, y, z) and orientation (x, y, z) errors, in the
            target frame; a 0 frees that component.
    """

    T_world_target: np.ndarray
    weights: np.ndarray

    @staticmethod
    def make(target: object, weights: object = None) -> PoseTarget:
        """From a 4×4 matrix or a ``(position, quaternion_wxyz)`` pair.

        Quaternions are normalized when their norm is within 1 % of 1, and rejected otherwise.
        """
        if isinstance(target, tuple | list) and len(target) == 2:
            T = pose_to_matrix(target[0], target[1])
        else:
            T = as_transform(target, "target")
        if weights is None:
            return PoseTarget(T, np.ones(6))
        w = as_float_array(weights, "weights", (6,))
        if w.min() < 0 or w.max() <= 0:
            raise InvalidInputError(f"weights must be 6 non-negative numbers, not all zero; got {w.tolist()}")
        return PoseTarget(T, w)


def _hat(v: np.ndarray) -> np.ndarray:
    """Skew matrices (..., 3, 3) of vectors (..., 3)."""
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1), np.stack([-v[..., 1], v[..., 0], z], -1)],
        -2,
    )


def left_jacobian_inverse(e: np.ndarray) -> np.ndarray:
    """J_l⁻¹(e) for rotation vectors e (..., 3): I − ½[e]× + (1/θ² − (1 + cos θ)/(2θ sin θ)) [e]×²."""
    theta = np.linalg.norm(e, axis=-1)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    coef = np.where(small, 1.0 / 12.0 + theta**2 / 720.0, 1.0 / t**2 - (1 + np.cos(t)) / (2 * t * np.sin(t)))
    E = _hat(e)
    return np.eye(3) - 0.5 * E + coef[..., None, None] * (E @ E)


def pose_errors(T: np.ndarray, T_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position error, orientation error) in the target frame for poses (..., 4, 4)."""
    Rt = T_target[..., :3, :3]
    ep = np.einsum("...ji,...j->...i", Rt, T[..., :3, 3] - T_target[..., :3, 3])
    er = so3_log(np.swapaxes(Rt, -1, -2) @ T[..., :3, :3])
    return ep, er


def residual_and_jacobian(T: np.ndarray, J: np.ndarray, T_target: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residual (..., 6) and its Jacobian (..., 6, n) from frame poses T and world Jacobians J [v; ω]."""
    ep, er = pose_errors(T, T_target)
    RtT = np.swapaxes(T_target[..., :3, :3], -1, -2)
    Jp = RtT @ J[..., :3, :]
    Jr = left_jacobian_inverse(er) @ (RtT @ J[..., 3:, :])
    r = np.concatenate([ep, er], axis=-1) * w
    return r, np.concatenate([Jp, Jr], axis=-2) * w[..., :, None]
